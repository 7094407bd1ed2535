"""A rolling window over the last L steps, newest last, kept as one tensor (no Python lists)."""

from __future__ import annotations

import torch


class History:
    """Rolling buffer of shape (N, *feature_shape, L): index -1 of the last axis is the newest step."""

    def __init__(self, num_envs: int, feature_shape: tuple[int, ...], length: int):
        if length < 1:
            raise ValueError(f"history length must be >= 1, got {length}")
        self.length = length
        self.buffer = torch.zeros(num_envs, *feature_shape, length)

    def push(self, value: torch.Tensor) -> None:
        """Append the newest step; the oldest drops out."""
        self.buffer = torch.cat([self.buffer[..., 1:], value.unsqueeze(-1)], dim=-1)

    def fill(self, env_ids: torch.Tensor, value: torch.Tensor) -> None:
        """After a reset, the whole window of those envs holds their current value."""
        self.buffer[env_ids] = value.unsqueeze(-1).expand(*value.shape, self.length)
