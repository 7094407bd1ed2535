"""The G1's left/right mirror (reflection through the robot's sagittal x-z plane) of the task's actions and
observation groups, for symmetry augmentation and a mirror loss (Mittal et al., ICRA 2024).

A joint maps to its partner on the other side (left_* ↔ right_*, the waist to itself); roll and yaw
joints change sign, pitch joints and the knee do not — the G1's MJCF gives both sides the same joint
axes. Vectors in the base frame keep x and z and negate y; angular velocities (pseudo-vectors) keep y
and negate x and z. The gait clock moves half a cycle, since the right leg runs half a cycle behind the
left. Each group's mirror is one gather and one sign per column, built from the same observation terms
that build the group (their widths from `observations.term_widths`).
"""

from __future__ import annotations

from functools import lru_cache

import torch

from woi.envs import observations as ob

_LINEAR = (1.0, -1.0, 1.0)        # a vector in the base frame: y flips
_ANGULAR = (-1.0, 1.0, -1.0)      # a pseudo-vector (angular velocity): x and z flip
_COMMAND = (1.0, -1.0, -1.0)      # (v_x, v_y, ω_z)


def joint_mirror(names: tuple[str, ...]) -> tuple[torch.Tensor, torch.Tensor]:
    """(index, sign) such that the mirrored joint vector is `q[..., index] * sign`."""
    position = {n: i for i, n in enumerate(names)}
    index, sign = [], []
    for name in names:
        partner = (name.replace("left_", "right_", 1) if name.startswith("left_")
                   else name.replace("right_", "left_", 1) if name.startswith("right_") else name)
        if partner not in position:
            raise ValueError(f"joint {name!r} has no mirror partner {partner!r} among the actuated joints")
        index.append(position[partner])
        sign.append(-1.0 if ("roll" in name or "yaw" in name) else 1.0)
    return torch.tensor(index), torch.tensor(sign)


def _term_mirror(term, joints: tuple[torch.Tensor, torch.Tensor]):
    """(index, sign) of one observation term's columns, relative to the term's first column."""
    j_index, j_sign = joints
    fixed = {ob.velocity_command: _COMMAND, ob.base_ang_vel: _ANGULAR, ob.projected_gravity: _LINEAR,
             ob.base_lin_vel: _LINEAR, ob.gait_phase: (-1.0, -1.0), ob.mu_contact: (1.0,), ob.mu_pred: (1.0,)}
    if term in fixed:
        signs = torch.tensor(fixed[term])
        return torch.arange(len(signs)), signs
    if term in (ob.joint_pos, ob.joint_vel, ob.last_action, ob.joint_torque, ob.joint_torque_demand):
        return j_index, j_sign
    if term in (ob.feet_vel, ob.feet_contact_force):   # (left xyz, right xyz): swap the feet, y flips
        return torch.tensor([3, 4, 5, 0, 1, 2]), torch.tensor(_LINEAR * 2)
    if term is ob.feet_height:
        return torch.tensor([1, 0]), torch.ones(2)
    raise ValueError(f"no mirror is defined for observation term {term.__name__!r}")


def group_mirror(terms, names: tuple[str, ...]) -> tuple[torch.Tensor, torch.Tensor]:
    """(index, sign) of a flat group built by concatenating `terms` for a robot with joints `names`."""
    joints = joint_mirror(names)
    index, sign, start = [], [], 0
    for term, width in zip(terms, ob.term_widths(terms, len(names))):
        i, s = _term_mirror(term, joints)
        if len(i) != width:
            raise ValueError(f"mirror of {term.__name__!r} has {len(i)} columns, the term {width}")
        index.append(i + start)
        sign.append(s)
        start += width
    return torch.cat(index), torch.cat(sign)


class Mirror:
    """The mirror of actions and of every observation group of `woi.envs.locomotion` for one robot."""

    def __init__(self, names: tuple[str, ...]):
        self.joints = joint_mirror(names)
        self.flat = {
            "policy": group_mirror(ob.ACTOR_TERMS, names),
            "critic": group_mirror(ob.ACTOR_TERMS + (ob.mu_pred,) + ob.PRIVILEGED_TERMS, names),
            "privileged": group_mirror(ob.PRIVILEGED_TERMS, names),
            "estimator": group_mirror(ob.ESTIMATOR_TERMS, names),   # per frame of its (N, L, D) window
        }

    def actions(self, a: torch.Tensor) -> torch.Tensor:
        index, sign = self.joints
        return a[..., index] * sign

    def group(self, key: str, x: torch.Tensor) -> torch.Tensor:
        """The mirror of group `key`: flat groups along their last axis, the past-state-picture
        (N, channels, joints, time) along its joint axis; μ_pred and μ_contact are their own mirror."""
        if key in self.flat:
            index, sign = self.flat[key]
            return x[..., index] * sign
        if key == "history":
            index, sign = self.joints
            return x[:, :, index, :] * sign[:, None]
        if key in ("mu_pred", "mu_contact"):
            return x
        raise ValueError(f"no mirror is defined for observation group {key!r}")


@lru_cache(maxsize=8)
def mirror_for(names: tuple[str, ...]) -> Mirror:
    return Mirror(names)
