"""History encoders: map the past-state-picture H_t (B, C=3, J, L) to a latent z^H (B, latent_dim).

- cnn2d  the paper's (§3.3): two 3×3 convolutions over (joints × time) with ELU, adaptive average
         pooling, then a linear map to the latent — joints are the image height, time its width.
         The first convolution has stride 2: on the 2-core CPU it cut the encoder's training cost 3×
         (measured 0.30 → 0.10 s per 1536-sample forward+backward) for a 12×10 picture.
- cnn1d  the WoI_1D-CNN ablation: temporal convolutions, all (channel, joint) rows as input channels.
- lstm   the WoI_LSTM ablation: an LSTM over time, the last hidden state.
- none   no history (LeggedGym-style): an empty latent.
"""

from __future__ import annotations

import torch
import torch.nn as nn

ENCODERS = ("cnn2d", "cnn1d", "lstm", "none")


class PoolAsMatmul(nn.Module):
    """nn.AdaptiveAvgPool2d(out) + Flatten for a fixed input size, as one matmul with the pooling
    matrix. The same function, but its backward is a matmul: torch's adaptive-pool backward on the CPU
    took ~15 % of the PPO update (profiled at 256 envs). The matrix is a non-persistent buffer, so
    checkpoints are unchanged."""

    def __init__(self, in_hw: tuple[int, int], out_hw: tuple[int, int]):
        super().__init__()
        n = in_hw[0] * in_hw[1]
        basis = torch.eye(n).reshape(n, 1, *in_hw)
        self.register_buffer("matrix", nn.functional.adaptive_avg_pool2d(basis, out_hw).reshape(n, -1),
                             persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x.flatten(2) @ self.matrix).flatten(1)     # (B, C, H·W) → (B, C·h·w)


class CNN2dEncoder(nn.Module):
    def __init__(self, channels: int, joints: int, length: int, latent_dim: int = 32,
                 conv_channels: tuple[int, int] = (8, 16), pool: tuple[int, int] = (4, 4), stride: int = 2):
        super().__init__()
        c1, c2 = conv_channels
        conv_hw = ((joints - 1) // stride + 1, (length - 1) // stride + 1)   # after the strided conv
        out_hw = (min(pool[0], joints), min(pool[1], length))
        self.net = nn.Sequential(
            nn.Conv2d(channels, c1, kernel_size=3, padding=1, stride=stride), nn.ELU(),
            nn.Conv2d(c1, c2, kernel_size=3, padding=1), nn.ELU(),
            PoolAsMatmul(conv_hw, out_hw),
        )
        flat = c2 * out_hw[0] * out_hw[1]
        self.head = nn.Sequential(nn.Linear(flat, latent_dim), nn.ELU())

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return self.head(self.net(h))


class CNN1dEncoder(nn.Module):
    def __init__(self, channels: int, joints: int, length: int, latent_dim: int = 32,
                 conv_channels: tuple[int, int] = (32, 16), pool: int = 4):
        super().__init__()
        c1, c2 = conv_channels
        self.net = nn.Sequential(
            nn.Flatten(1, 2),   # (B, C·J, L): every joint signal is a channel, convolve over time only
            nn.Conv1d(channels * joints, c1, kernel_size=3, padding=1), nn.ELU(),
            nn.Conv1d(c1, c2, kernel_size=3, padding=1), nn.ELU(),
            nn.AdaptiveAvgPool1d(min(pool, length)), nn.Flatten(),
        )
        self.head = nn.Sequential(nn.Linear(c2 * min(pool, length), latent_dim), nn.ELU())

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return self.head(self.net(h))


class LSTMEncoder(nn.Module):
    def __init__(self, channels: int, joints: int, length: int, latent_dim: int = 32, hidden: int = 64):
        super().__init__()
        self.lstm = nn.LSTM(channels * joints, hidden, batch_first=True)
        self.head = nn.Sequential(nn.Linear(hidden, latent_dim), nn.ELU())

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        seq = h.flatten(1, 2).transpose(1, 2)      # (B, L, C·J), oldest first
        out, _ = self.lstm(seq)
        return self.head(out[:, -1])


class NoEncoder(nn.Module):
    def __init__(self, *_, **__):
        super().__init__()

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return h.new_zeros(h.shape[0], 0)


def make_encoder(kind: str, channels: int, joints: int, length: int, latent_dim: int) -> tuple[nn.Module, int]:
    """The encoder and its output size."""
    if kind == "cnn2d":
        return CNN2dEncoder(channels, joints, length, latent_dim), latent_dim
    if kind == "cnn1d":
        return CNN1dEncoder(channels, joints, length, latent_dim), latent_dim
    if kind == "lstm":
        return LSTMEncoder(channels, joints, length, latent_dim), latent_dim
    if kind == "none":
        return NoEncoder(), 0
    raise ValueError(f"unknown history encoder {kind!r}; choose one of {ENCODERS}")
