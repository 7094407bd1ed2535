"""Observation terms of the paper (§3.1, eqs. 2, 3, 5, 7), each a small function of the physics state
and the task context, and the groups built from them.

The same functions build the observations in training, evaluation and deployment (woi.deploy fills
a SimState from the robot's LowState), so what the policy sees cannot drift between them.

Groups (rsl_rl observation groups, a TensorDict):
  policy     o_t proprioception (c, ω, g, q, q̇, a_{t-1}, τ, φ)                      (N, 11 + 4J)
  history    H_t past-state-picture: channels (q, q̇, τ) × joints (height) × time     (N, 3, J, L)
  mu_pred    μ_pred from the friction predictor                                     (N, 1)
  estimator  o_est window for the LSTM estimator: (ω, g, q, q̇, a_{t-1}, τ_dof, τ, φ)  (N, L_est, 8 + 5J)
  critic     o_t + μ_pred + privileged
  privileged (v, feet velocities, contact forces, feet heights, μ_contact)             (N, 18)
  mu_contact the estimator's target                                                  (N, 1)

τ vs τ_dof (the paper leaves them open): τ is the torque the motor applies (the PD law clipped at
the effort limit, what the robot reports as tau_est); τ_dof is the PD law's demand before
clipping. Where a joint saturates they differ, which tells the estimator about slipping feet.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch

from woi.envs.geometry import quat_rotate_inverse
from woi.sim.base import SimState

GRAVITY = torch.tensor([0.0, 0.0, -1.0])


@dataclass
class TaskContext:
    """What the observation terms need besides the physics state."""

    commands: torch.Tensor            # (N, 3) v_x, v_y, ω_z
    last_actions: torch.Tensor        # (N, J)
    gait_phase: torch.Tensor          # (N,) in [0, 1)
    default_joint_pos: torch.Tensor   # (J,)
    effort_limit: torch.Tensor        # (J,)
    mu_pred: torch.Tensor             # (N,)
    mu_contact: torch.Tensor          # (N,)
    command_scale: torch.Tensor       # (3,)
    ang_vel_scale: float
    joint_vel_scale: float
    lin_vel_scale: float
    body_weight: float                # N, to scale contact forces


# ---------------------------------------------------------------- proprioceptive terms
def velocity_command(s: SimState, c: TaskContext) -> torch.Tensor:
    return c.commands * c.command_scale


def base_ang_vel(s: SimState, c: TaskContext) -> torch.Tensor:
    return s.base_ang_vel * c.ang_vel_scale


def projected_gravity(s: SimState, c: TaskContext) -> torch.Tensor:
    return quat_rotate_inverse(s.base_quat, GRAVITY.expand(len(s.base_quat), 3))


def joint_pos(s: SimState, c: TaskContext) -> torch.Tensor:
    return s.joint_pos - c.default_joint_pos


def joint_vel(s: SimState, c: TaskContext) -> torch.Tensor:
    return s.joint_vel * c.joint_vel_scale


def last_action(s: SimState, c: TaskContext) -> torch.Tensor:
    return c.last_actions


def joint_torque(s: SimState, c: TaskContext) -> torch.Tensor:
    return s.joint_torque / c.effort_limit


def joint_torque_demand(s: SimState, c: TaskContext) -> torch.Tensor:
    return s.joint_torque_demand / c.effort_limit


def gait_phase(s: SimState, c: TaskContext) -> torch.Tensor:
    angle = 2.0 * torch.pi * c.gait_phase
    return torch.stack([torch.sin(angle), torch.cos(angle)], dim=-1)


# ---------------------------------------------------------------- privileged terms (critic only)
def base_lin_vel(s: SimState, c: TaskContext) -> torch.Tensor:
    return quat_rotate_inverse(s.base_quat, s.base_lin_vel) * c.lin_vel_scale


def feet_vel(s: SimState, c: TaskContext) -> torch.Tensor:
    return s.foot_vel.reshape(len(s.foot_vel), -1)


def feet_contact_force(s: SimState, c: TaskContext) -> torch.Tensor:
    return (s.foot_force / c.body_weight).reshape(len(s.foot_force), -1)


def feet_height(s: SimState, c: TaskContext) -> torch.Tensor:
    return s.foot_pos[..., 2]


def mu_contact(s: SimState, c: TaskContext) -> torch.Tensor:
    return c.mu_contact[:, None]


def mu_pred(s: SimState, c: TaskContext) -> torch.Tensor:
    return c.mu_pred[:, None]


ACTOR_TERMS = (velocity_command, base_ang_vel, projected_gravity, joint_pos, joint_vel, last_action,
               joint_torque, gait_phase)
ESTIMATOR_TERMS = (base_ang_vel, projected_gravity, joint_pos, joint_vel, last_action,
                   joint_torque_demand, joint_torque, gait_phase)
PRIVILEGED_TERMS = (base_lin_vel, feet_vel, feet_contact_force, feet_height, mu_contact)
HISTORY_CHANNELS = (joint_pos, joint_vel, joint_torque)


def actor_obs(s: SimState, c: TaskContext) -> torch.Tensor:
    return torch.cat([term(s, c) for term in ACTOR_TERMS], dim=-1)


def estimator_obs(s: SimState, c: TaskContext) -> torch.Tensor:
    return torch.cat([term(s, c) for term in ESTIMATOR_TERMS], dim=-1)


def privileged_obs(s: SimState, c: TaskContext) -> torch.Tensor:
    return torch.cat([term(s, c) for term in PRIVILEGED_TERMS], dim=-1)


def history_column(s: SimState, c: TaskContext) -> torch.Tensor:
    """One time column of the past-state-picture: (N, 3, J)."""
    return torch.stack([term(s, c) for term in HISTORY_CHANNELS], dim=1)


def actor_dim(num_joints: int) -> int:
    return 3 + 3 + 3 + 4 * num_joints + 2


def estimator_dim(num_joints: int) -> int:
    return 3 + 3 + 5 * num_joints + 2


def blank_state(num_joints: int) -> tuple[SimState, TaskContext]:
    """A one-env state and context of zeros (identity orientation) with `num_joints` joints."""
    z = torch.zeros
    s = SimState(base_pos=z(1, 3), base_quat=torch.tensor([[1.0, 0.0, 0.0, 0.0]]), base_lin_vel=z(1, 3),
                 base_ang_vel=z(1, 3), joint_pos=z(1, num_joints), joint_vel=z(1, num_joints),
                 joint_torque=z(1, num_joints), joint_torque_demand=z(1, num_joints), foot_pos=z(1, 2, 3),
                 foot_vel=z(1, 2, 3), foot_force=z(1, 2, 3), foot_contact=z(1, 2, dtype=torch.bool),
                 bad_contact=z(1, dtype=torch.bool), unstable=z(1, dtype=torch.bool), time=z(1))
    c = TaskContext(commands=z(1, 3), last_actions=z(1, num_joints), gait_phase=z(1),
                    default_joint_pos=z(num_joints), effort_limit=torch.ones(num_joints), mu_pred=z(1),
                    mu_contact=z(1), command_scale=torch.ones(3), ang_vel_scale=1.0, joint_vel_scale=1.0,
                    lin_vel_scale=1.0, body_weight=1.0)
    return s, c


def term_widths(terms, num_joints: int) -> list[int]:
    """The columns each of `terms` takes in a group for a robot with `num_joints` joints, found by evaluating
    the terms, so that what is built from them (column maps, mirrors) follows the terms as they change."""
    state = blank_state(num_joints)
    return [term(*state).shape[-1] for term in terms]


def column_map(terms, old_joints: int, new_joints: int) -> torch.Tensor:
    """Where each column of a group built from `terms` with `old_joints` joints lands in the same group
    built with `new_joints` (≥ old) joints, the new joints appended after the old ones in every
    per-joint term."""
    if new_joints < old_joints:
        raise ValueError(f"column_map widens only: {old_joints} -> {new_joints} joints")
    index, start = [], 0
    for old_w, new_w in zip(term_widths(terms, old_joints), term_widths(terms, new_joints)):
        index.append(torch.arange(old_w) + start)   # per-joint terms keep the old joints first
        start += new_w
    return torch.cat(index)


def add_sensor_noise(s: SimState, scale: dict[str, float], generator: torch.Generator) -> SimState:
    """A copy of the state with uniform sensor noise on what the robot's own sensors measure."""
    def noisy(x: torch.Tensor, amplitude: float) -> torch.Tensor:
        if amplitude <= 0:
            return x
        return x + amplitude * (2.0 * torch.rand(x.shape, generator=generator) - 1.0)

    gravity_noise = scale["gravity"]
    quat = s.base_quat
    if gravity_noise > 0:   # tilt the measured orientation slightly: small random rotation vector
        quat = quat + 0.5 * gravity_noise * (2.0 * torch.rand(quat.shape, generator=generator) - 1.0)
        quat = quat / quat.norm(dim=-1, keepdim=True)
    return replace(s, base_ang_vel=noisy(s.base_ang_vel, scale["ang_vel"]), base_quat=quat,
                   joint_pos=noisy(s.joint_pos, scale["joint_pos"]),
                   joint_vel=noisy(s.joint_vel, scale["joint_vel"]),
                   joint_torque=noisy(s.joint_torque, scale["torque"]))
