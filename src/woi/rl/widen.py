"""Warm-start a preset with more actuated joints from a trained checkpoint (e.g. `cpu` → `cpu_waist`).

Training the 13-DoF `cpu_waist` from scratch costs the whole 32M-step schedule again; its first 12
joints are the `cpu` preset's, in the same order. So the trained weights carry over: every weight on
an old input or output keeps its value, every weight on a new joint's input or output starts at zero
(the new joint's action starts at its default angle), and the counters, curriculum step, curve and
Adam moments continue. What cannot carry over exactly is the past-state-picture CNN: the picture
gains a row, so its pooling sees one more joint and z^H shifts; the fine-tune has to absorb that.
"""

from __future__ import annotations

import contextlib
import io
import math
import tempfile
from dataclasses import replace

import torch

from woi.assets.scene import scene_config
from woi.envs import observations as ob
from woi.rl.policy import experiment_from_checkpoint


class _ColumnMaps:
    """Where the old entries of each widened vector land, looked up by its (old width, new width)."""

    def __init__(self, old_j: int, new_j: int):
        self.policy = ob.column_map(ob.ACTOR_TERMS, old_j, new_j)
        self.grow = ob.actor_dim(new_j) - ob.actor_dim(old_j)
        estimator = ob.column_map(ob.ESTIMATOR_TERMS, old_j, new_j)
        self.fixed = {(ob.estimator_dim(old_j), ob.estimator_dim(new_j)): estimator,
                      (old_j, new_j): torch.arange(old_j)}   # actions: the old joints first

    def lookup(self, key: tuple[int, int]) -> torch.Tensor | None:
        if key in self.fixed:
            return self.fixed[key]
        # The critic's input and the actor's latent both start with o_t; what follows has fixed width.
        if key[0] >= len(self.policy) and key[1] - key[0] == self.grow:
            return torch.cat([self.policy, torch.arange(len(self.policy), key[0]) + self.grow])
        return None

    def __repr__(self) -> str:
        return f"{sorted(self.fixed)} and o_t-first vectors (+{self.grow})"


def _widen(name: str, old: torch.Tensor, like: torch.Tensor, maps: _ColumnMaps, fill: float = 0.0) -> torch.Tensor:
    """`old` put into a tensor shaped like `like` along the one dim where their shapes differ."""
    if old.shape == like.shape:
        return old.clone()
    dims = [d for d in range(old.dim()) if old.shape[d] != like.shape[d]] if old.dim() == like.dim() else []
    index = maps.lookup((old.shape[dims[0]], like.shape[dims[0]])) if len(dims) == 1 else None
    if index is None:
        raise ValueError(f"cannot widen {name}: shape {tuple(old.shape)} -> {tuple(like.shape)} "
                         f"is not one of the widened inputs/outputs: {maps}")
    out = torch.full_like(like, fill)
    where = [slice(None)] * old.dim()
    where[dims[0]] = index
    out[tuple(where)] = old
    return out


def _widen_module(old_sd: dict, new_sd: dict, maps: _ColumnMaps) -> dict:
    out = {}
    for name, like in new_sd.items():
        # New normaliser entries: mean 0, variance 1 (the raw feature), so zero weights see a sane scale.
        # A new joint's action noise: the old joints' mean (0 would mean no exploration, and log 0).
        fill = 1.0 if name.endswith(("_var", "_std")) else 0.0
        if name.endswith("std_param"):
            fill = float(old_sd[name].mean())
        out[name] = _widen(name, old_sd[name], like, maps, fill)
    return out


def _widen_optimizer(old_opt: dict, new_opt: dict, new_params: list, maps: _ColumnMaps) -> dict:
    """Adam's moments widened like their parameters (zero for the new entries), the old rates kept."""
    state = {}
    for i, moments in old_opt["state"].items():
        state[i] = {k: (_widen(f"optimizer state {k} of param {i}", v, new_params[i], maps)
                        if torch.is_tensor(v) and v.dim() > 0 else v) for k, v in moments.items()}
    groups = [dict(g_old, params=g_new["params"]) for g_old, g_new in zip(old_opt["param_groups"],
                                                                         new_opt["param_groups"], strict=True)]
    return {"state": state, "param_groups": groups}


def widen_checkpoint(old: dict, preset: str) -> dict:
    """A checkpoint of `preset` that continues `old` (a checkpoint of a preset with fewer joints)."""
    from woi.rl.trainer import Trainer, experiment_dict  # noqa: PLC0415 — builds an env

    exp = experiment_from_checkpoint(old)
    old_joints = exp.env.scene.actuated_joints
    exp.preset, exp.env.scene = preset, scene_config(preset)
    new_joints = exp.env.scene.actuated_joints
    if new_joints[:len(old_joints)] != old_joints or len(new_joints) == len(old_joints):
        raise ValueError(f"preset {preset!r} must actuate {old['preset']!r}'s joints first and more after them; "
                         f"it actuates {new_joints}")
    with tempfile.TemporaryDirectory() as tmp:   # an untrained run of the new preset gives the shapes
        small = replace(exp, env=replace(exp.env, num_envs=2))
        with contextlib.redirect_stdout(io.StringIO()):   # rsl_rl prints the models
            trainer = Trainer(small, tmp, quiet=True)
        template = trainer.state_dict()
        new_params = [p for group in trainer.alg.optimizer.param_groups for p in group["params"]]
        aux = trainer.alg.aux_optimizer
        new_aux = [p for group in aux.param_groups for p in group["params"]] if aux is not None else []
        trainer.close()
    maps = _ColumnMaps(len(old_joints), len(new_joints))
    alg_old, alg_new = old["alg"], template["alg"]
    alg = dict(alg_new)
    for key in ("actor_state_dict", "critic_state_dict"):
        alg[key] = _widen_module(alg_old[key], alg_new[key], maps)
    alg["optimizer_state_dict"] = _widen_optimizer(alg_old["optimizer_state_dict"], alg_new["optimizer_state_dict"],
                                                   new_params, maps)
    if "aux_optimizer_state_dict" in alg_old:
        alg["aux_optimizer_state_dict"] = _widen_optimizer(
            alg_old["aux_optimizer_state_dict"], alg_new["aux_optimizer_state_dict"], new_aux, maps)
    carried = {k: old[k] for k in ("iteration", "env_steps", "wall_seconds", "common_step_counter", "history", "rng")}
    # The best-score bookkeeping restarts: the old preset's best is not a score of this policy.
    return {**template, **carried, "alg": alg, "experiment": experiment_dict(exp), "best_score": -math.inf,
            "widened_from": {"preset": old["preset"], "iteration": old["iteration"]}}
