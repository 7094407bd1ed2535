"""The LSTM kernel choice on the CPU, shared by the friction estimator and the LSTM history encoder.

torch runs nn.LSTM on the CPU through oneDNN (mkldnn) when it may. For these small LSTMs that is the
faster kernel without gradients but the slower one with them: forward + backward of the estimator's
LSTM (68 → 32, 10 steps) on a 1536-sample minibatch took 42–46 ms with oneDNN and 26–29 ms with
torch's native kernel on the 2-core CPU, while acting on 256 envs took 2.0 ms with oneDNN and 3.3 ms
without (session 28). So the update runs the native kernel and everything without gradients (acting,
evaluation, deployment, export) keeps oneDNN's, the kernel every committed evaluation ran. The two
agree to float rounding (~1e-7).
"""

from __future__ import annotations

import torch
import torch.nn as nn


def lstm_outputs(lstm: nn.LSTM, seq: torch.Tensor) -> torch.Tensor:
    """The LSTM's output sequence (B, L, H) for a batch-first `seq` (B, L, D), zero initial state."""
    if seq.device.type == "cpu" and torch.is_grad_enabled():
        with torch.backends.mkldnn.flags(enabled=False):
            return lstm(seq)[0]
    return lstm(seq)[0]
