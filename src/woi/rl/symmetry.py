"""rsl_rl's symmetry hook for the G1 task: every PPO minibatch gets its left/right mirror appended
(augmentation), and/or the policy is penalised for acting differently on a mirrored state (mirror loss).
The mirror itself is woi.envs.symmetry's."""

from __future__ import annotations

import torch
from tensordict import TensorDict

from woi.envs.symmetry import mirror_for
from woi.models.actor import CACHED_FEATURES


def augment(env, obs: TensorDict | None = None, actions: torch.Tensor | None = None):
    """`data_augmentation_func` of rsl_rl's Symmetry: the batch followed by its mirror, along the batch
    axis. μ_est, cached by AuxiliaryPPO, is a friction and so its own mirror; a wider cached feature (the
    DWL-style latent) has no known mirror and is refused."""
    mirror = mirror_for(tuple(env.sim.joint_names))
    out_obs = out_actions = None
    if obs is not None:
        groups = {}
        for key in obs.keys():
            x = obs[key]
            if key == CACHED_FEATURES:
                if x.shape[-1] != 1:
                    raise ValueError(f"symmetry needs a mirror of the actor's cached features, width "
                                     f"{x.shape[-1]}: only WoI's μ_est (width 1) has one")
                mirrored = x
            else:
                mirrored = mirror.group(key, x)
            groups[key] = torch.cat([x, mirrored], dim=0)
        out_obs = TensorDict(groups, batch_size=[2 * obs.batch_size[0]])
    if actions is not None:
        out_actions = torch.cat([actions, mirror.actions(actions)], dim=0)
    return out_obs, out_actions
