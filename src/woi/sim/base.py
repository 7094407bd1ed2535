"""The small interface every physics backend implements, and the batched state it returns.

A backend owns N independent copies of the G1 friction scene. Per control step it takes PD targets
for the actuated joints, runs `decimation` physics substeps on every env and returns a `SimState`
of torch tensors. The environment (woi.envs) only sees this interface.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import torch

from woi.assets.scene import SceneConfig

# What every backend accepts and flags (part of the interface, so both backends share it).
MU_RANGE = (0.0, 2.0)          # accepted μ (the WoI training range is [0.1, 1.0])
MAX_JOINT_SPEED = 200.0        # rad/s: beyond this a state is treated as exploded


@dataclass
class SimState:
    """Batched physics state after a control step (world frame unless noted). N envs, J actuated
    joints, F = 2 feet (left, right)."""

    base_pos: torch.Tensor        # (N, 3)
    base_quat: torch.Tensor       # (N, 4) w, x, y, z
    base_lin_vel: torch.Tensor    # (N, 3) world frame
    base_ang_vel: torch.Tensor    # (N, 3) body frame (as an IMU gyro reads it)
    joint_pos: torch.Tensor       # (N, J)
    joint_vel: torch.Tensor       # (N, J)
    joint_torque: torch.Tensor    # (N, J) actuator torque the PD law applies at this state (clipped)
    joint_torque_demand: torch.Tensor  # (N, J) the PD law before clipping at the effort limit
    foot_pos: torch.Tensor        # (N, F, 3)
    foot_vel: torch.Tensor        # (N, F, 3)
    foot_force: torch.Tensor      # (N, F, 3) net contact force on each foot
    foot_contact: torch.Tensor    # (N, F) bool: the foot touches the floor
    bad_contact: torch.Tensor     # (N,) bool: a body other than the feet touches the floor
    unstable: torch.Tensor        # (N,) bool: NaN / exploding state this step (env must be reset)
    time: torch.Tensor            # (N,) simulated time since that env's reset


class Backend(ABC):
    """N envs of the friction scene, stepped together."""

    cfg: SceneConfig
    num_envs: int
    num_joints: int
    device: torch.device

    @abstractmethod
    def reset(self, env_ids: torch.Tensor, base_pos: torch.Tensor, base_quat: torch.Tensor,
              joint_pos: torch.Tensor, base_lin_vel: torch.Tensor | None = None,
              base_ang_vel: torch.Tensor | None = None, joint_vel: torch.Tensor | None = None) -> None:
        """Put the selected envs in the given states (velocities default to zero)."""

    @abstractmethod
    def set_friction(self, env_ids: torch.Tensor, tile_mu: torch.Tensor) -> None:
        """Set the μ of every floor tile of the selected envs: tile_mu is (len(env_ids), n_tiles)."""

    @abstractmethod
    def step(self, targets: torch.Tensor) -> SimState:
        """One control step: PD position targets (N, J) held for `decimation` substeps."""

    @abstractmethod
    def state(self) -> SimState:
        """The current state without stepping."""

    @abstractmethod
    def push(self, env_ids: torch.Tensor, delta_lin_vel: torch.Tensor) -> None:
        """Add a velocity change (len(env_ids), 3) to the base of the selected envs (a push)."""

    def close(self) -> None:  # noqa: B027 — optional hook
        """Release threads and buffers."""
