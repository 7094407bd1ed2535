"""Checkpoints: written atomically (temp file + rename, so a kill mid-write leaves the previous file
intact) and read as data only, with one-line errors naming the file.

Reading is data only (woi.utils.safe_load), so a crafted file cannot run code while it is read. Which
classes to build from a checkpoint is decided by the code's own registries (woi.rl.policy), never by a
name the file holds.

Two kinds: a training checkpoint (a run dir's checkpoints/*.pt: the actor, critic, optimisers,
counters and random state, everything an exact resume needs) and a policy (`slim_checkpoint`, what
the package ships: the actor's weights and normalisers, the config and the counters the tables cite).
Neither holds the training curve; that is the run dir's curve file (woi.rl.curve).
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from woi.utils.files import atomic_write
from woi.utils.safe_load import UnreadableData, load_data_only

# 2: the training curve moved out of the checkpoint into the run dir; policies (slim) exist.
CHECKPOINT_VERSION = 2
# The policy shipped with the package (cpu preset, WoI), trained on the project's 2-core machine.
SHIPPED_POLICY = Path(__file__).resolve().parents[1] / "checkpoints" / "cpu_woi.pt"
# The 29-DoF policy (paper preset): the friction-aware cpu policy widened and trained on the paper physics.
SHIPPED_PAPER_POLICY = SHIPPED_POLICY.with_name("paper_woi.pt")

# What a policy keeps of a training checkpoint: enough to rebuild and run the actor, and to say which
# run, budget and config it came from (eval's tables cite method, preset, iteration and env steps).
POLICY_KEYS = ("version", "iteration", "env_steps", "wall_seconds", "common_step_counter", "experiment",
               "preset", "method", "obs_shapes", "num_actions", "rsl_cfg", "best_score", "lineage")
REQUIRED_KEYS = ("alg", "preset", "method", "experiment", "obs_shapes", "num_actions", "rsl_cfg")
TRAINING_KEYS = ("critic_state_dict", "optimizer_state_dict")   # in state["alg"] of a training checkpoint


class CheckpointError(ValueError):
    """A file that is not a readable woi checkpoint, or one of the wrong kind (one line, naming it)."""


def save_checkpoint(state: dict, path: str | os.PathLike) -> None:
    with atomic_write(path) as f:
        torch.save(state, f)


def read_checkpoint(path: str | os.PathLike) -> dict:
    """The checkpoint at `path` (a run dir: its latest), read as data only and checked to be woi's."""
    path = Path(path)
    if path.is_dir():
        latest = path / "checkpoints" / "latest.pt"
        path = latest if latest.exists() else path / "latest.pt"
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        state = load_data_only(path)
    except UnreadableData as err:
        raise CheckpointError(f"{path} is not a woi checkpoint: {err}") from err
    missing = [k for k in REQUIRED_KEYS if not isinstance(state, dict) or k not in state]
    if missing:
        raise CheckpointError(f"{path} is not a woi checkpoint: no {', '.join(map(repr, missing))} "
                              f"entr{'y' if len(missing) == 1 else 'ies'}")
    if not isinstance(state["alg"], dict) or "actor_state_dict" not in state["alg"]:
        raise CheckpointError(f"{path} is not a woi checkpoint: no actor weights (alg.actor_state_dict)")
    return state


def load_checkpoint(path: str | os.PathLike, expect_preset: str | None = None,
                    expect_method: str | None = None) -> dict:
    state = read_checkpoint(path)
    if expect_preset is not None and state["preset"] != expect_preset:
        raise CheckpointError(f"checkpoint {path} was trained on preset {state['preset']!r}, "
                              f"but preset {expect_preset!r} was asked for")
    if expect_method is not None and state["method"] != expect_method:
        raise CheckpointError(f"checkpoint {path} is method {state['method']!r}, not {expect_method!r}")
    return state


def is_training_checkpoint(state: dict) -> bool:
    """Whether `state` can continue training (critic and optimiser state), or is a policy only."""
    return all(k in state["alg"] for k in TRAINING_KEYS) and "rng" in state


def require_training_checkpoint(state: dict, path: str | os.PathLike, what: str) -> dict:
    """`state` if it is a training checkpoint; else one line saying that `what` needs one."""
    if not is_training_checkpoint(state):
        raise CheckpointError(f"{path} is a policy (actor weights and config only), and {what} needs a training "
                              "checkpoint with its critic and optimiser: a run dir's checkpoints/*.pt")
    return state


def slim_checkpoint(state: dict) -> dict:
    """The policy of a training checkpoint: the actor's weights (normalisers included), config and counters;
    no critic, optimiser, random state or curve. It acts exactly as the training checkpoint's actor."""
    policy = {k: state[k] for k in POLICY_KEYS if k in state}
    policy["version"] = CHECKPOINT_VERSION
    policy["alg"] = {"actor_state_dict": state["alg"]["actor_state_dict"]}
    return policy


def slim_file(source: str | os.PathLike, out: str | os.PathLike) -> dict:
    """Write the policy of checkpoint `source` to `out` (atomically; `out` may be `source`)."""
    policy = slim_checkpoint(read_checkpoint(source))
    save_checkpoint(policy, out)
    return policy
