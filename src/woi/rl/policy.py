"""Loading a trained policy from a checkpoint for evaluation, play, export and deployment."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, fields, is_dataclass, replace

import torch
from rsl_rl.utils import resolve_callable
from tensordict import TensorDict

from woi.configs.presets import Experiment, experiment
from woi.rl.checkpoint import load_checkpoint


@dataclass
class LoadedPolicy:
    actor: torch.nn.Module
    exp: Experiment
    checkpoint: dict

    @torch.no_grad()
    def act(self, obs: TensorDict) -> torch.Tensor:
        """Deterministic actions (the mean of the Gaussian)."""
        return self.actor(obs)

    @torch.no_grad()
    def estimate_friction(self, obs: TensorDict) -> torch.Tensor | None:
        fn = getattr(self.actor, "estimate_friction", None)
        return fn(obs) if fn else None

    def weights_sha256(self) -> str:
        """A digest of the actor's weights: tells two checkpoints apart that share a path, method and
        iteration (a retrained policy shipped under the same name)."""
        digest = hashlib.sha256()
        for name, value in sorted(self.actor.state_dict().items()):
            digest.update(name.encode())
            digest.update(value.detach().cpu().contiguous().numpy().tobytes())
        return digest.hexdigest()


def experiment_from_checkpoint(state: dict) -> Experiment:
    """The run's experiment: the defaults of its preset/method with the saved values overlaid (so a
    checkpoint keeps working when config fields are added later, and a resumed run keeps its config
    even when the code's defaults changed)."""
    exp = experiment(state["preset"], state["method"])
    exp.env = _merged(exp.env, state["experiment"]["env"])
    exp.train = _merged(exp.train, state["experiment"]["train"])
    return exp


def _merged(obj, values: dict):
    """A copy of dataclass `obj` (frozen or not) with the saved `values` (as `dataclasses.asdict`
    wrote them) put back: nested dataclasses recursively, JSON lists back to tuples; saved keys
    the dataclass no longer has are ignored."""
    changes = {}
    for f in fields(obj):
        if f.name not in values:
            continue
        cur, val = getattr(obj, f.name), values[f.name]
        if is_dataclass(cur) and isinstance(val, dict):
            changes[f.name] = _merged(cur, val)
        elif isinstance(cur, tuple) and isinstance(val, list):
            changes[f.name] = tuple(tuple(v) if isinstance(v, list) else v for v in val)
        else:
            changes[f.name] = val
    return replace(obj, **changes)


def load_policy(path, expect_preset: str | None = None, expect_method: str | None = None) -> LoadedPolicy:
    state = load_checkpoint(path, expect_preset, expect_method)
    exp = experiment_from_checkpoint(state)
    cfg = json.loads(json.dumps(state["rsl_cfg"]))
    shapes = state["obs_shapes"]
    obs = TensorDict({k: torch.zeros(1, *v) for k, v in shapes.items()}, batch_size=[1])
    actor_cfg = cfg["actor"]
    actor_class = resolve_callable(actor_cfg.pop("class_name"))
    actor = actor_class(obs, cfg["obs_groups"], "actor", state["num_actions"], **actor_cfg)
    actor.load_state_dict(state["alg"]["actor_state_dict"])
    actor.eval()
    return LoadedPolicy(actor, exp, state)
