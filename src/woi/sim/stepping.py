"""An open-loop stepping-in-place PD target around the default pose, and the fall/reset rule that
goes with it.

Used where the robot must stand and step without a policy: the `woi sim` smoke run and
benchmarks/sim_throughput.py (contact count changes the physics cost ~2×, so speed must be measured
on standing, stepping robots, not on robots lying on the floor). Open-loop PD cannot balance the G1:
it falls ~1.2 s after a reset, so envs whose pelvis drops below `fall_height` are reset.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from woi.assets.scene import SceneConfig
from woi.sim.base import Backend


@dataclass(frozen=True)
class SteppingConfig:
    amplitude: float = 0.1      # rad of hip pitch at full lift (knee bends 2×, ankle pitch 1× to keep the sole flat)
    frequency: float = 1.0      # Hz: one left and one right lift per period
    fall_height: float = 0.6    # m: a pelvis below this is a fall (standing height ≈ 0.79 m)

    def __post_init__(self) -> None:
        if not 0.0 <= self.amplitude <= 0.5:
            raise ValueError(f"SteppingConfig.amplitude must be in [0, 0.5] rad, got {self.amplitude}")
        if self.frequency <= 0:
            raise ValueError(f"SteppingConfig.frequency must be > 0 Hz, got {self.frequency}")
        if self.fall_height <= 0:
            raise ValueError(f"SteppingConfig.fall_height must be > 0 m, got {self.fall_height}")


class SteppingPattern:
    """PD targets q(t) = default + lift: the left leg lifts on the positive half of a sine, the right
    leg on the negative half; each env has its own phase so that the batch is not in lock-step."""

    def __init__(self, scene_cfg: SceneConfig, num_envs: int, cfg: SteppingConfig = SteppingConfig(),
                 seed: int = 0) -> None:
        self.cfg = cfg
        self.default = scene_cfg.default_joint_pos()
        self.phase = np.random.default_rng(seed).uniform(0.0, 2 * np.pi, num_envs)
        joints = scene_cfg.actuated_joints
        # per-joint gain on each leg's lift signal: hip pitch −1, knee +2, ankle pitch −1
        shape = {"hip_pitch": -1.0, "knee": 2.0, "ankle_pitch": -1.0}
        self.left = np.array([next((v for f, v in shape.items() if f in j), 0.0) if j.startswith("left") else 0.0
                              for j in joints])
        self.right = np.array([next((v for f, v in shape.items() if f in j), 0.0) if j.startswith("right") else 0.0
                               for j in joints])

    def targets(self, time: np.ndarray | torch.Tensor) -> np.ndarray:
        """PD targets (N, J) at each env's time since its reset (N,)."""
        t = time.detach().cpu().numpy() if isinstance(time, torch.Tensor) else np.asarray(time)
        s = np.sin(2 * np.pi * self.cfg.frequency * t.astype(np.float64) + self.phase)
        lift_l, lift_r = np.maximum(s, 0.0), np.maximum(-s, 0.0)
        a = self.cfg.amplitude
        return self.default + a * (lift_l[:, None] * self.left + lift_r[:, None] * self.right)


def reset_to_default(backend: Backend, env_ids, x=None) -> None:
    """Put the selected envs standing in the default pose, facing +x, at x (one per env; default 0)."""
    ids = torch.as_tensor(env_ids, dtype=torch.long).reshape(-1)
    if ids.numel() == 0:
        return
    cfg = backend.cfg
    n = ids.numel()
    pos = torch.tensor([[0.0, 0.0, cfg.base_height]]).repeat(n, 1)
    if x is not None:
        pos[:, 0] = torch.as_tensor(x, dtype=torch.float32).reshape(n)
    backend.reset(ids, pos,
                  torch.tensor([[1.0, 0.0, 0.0, 0.0]]).expand(n, 4),
                  torch.as_tensor(cfg.default_joint_pos()).expand(n, -1))


def fallen(state, cfg: SteppingConfig) -> torch.Tensor:
    """Envs to reset: pelvis below the fall height, a non-foot body on the floor, or unstable."""
    return (state.base_pos[:, 2] < cfg.fall_height) | state.bad_contact | state.unstable
