"""The friction estimator (§3.3, eqs. 7–9): an LSTM over the window of estimator observations o_est
followed by an MLP regressing the current contact friction μ_est. Trained with MSE to μ_contact; its
output is detached before it reaches the action head (woi.models.actor)."""

from __future__ import annotations

import torch
import torch.nn as nn


class FrictionEstimator(nn.Module):
    def __init__(self, input_dim: int, hidden: int = 64, mlp_hidden: int = 32):
        super().__init__()
        self.lstm = nn.LSTM(input_dim, hidden, batch_first=True)
        self.mlp = nn.Sequential(nn.Linear(hidden, mlp_hidden), nn.ELU(), nn.Linear(mlp_hidden, 1))

    def forward(self, o_est: torch.Tensor) -> torch.Tensor:
        """o_est: (B, L, D), oldest first → μ_est (B, 1)."""
        out, _ = self.lstm(o_est)
        return self.mlp(out[:, -1])

    def loss(self, o_est: torch.Tensor, mu_contact: torch.Tensor) -> torch.Tensor:
        return (self(o_est) - mu_contact.reshape(-1, 1)).square().mean()
