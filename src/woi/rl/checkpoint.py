"""Checkpoints: written atomically (temp file + rename, so a kill mid-write leaves the previous file
intact) and loaded with clear errors (missing file, another preset or method than expected)."""

from __future__ import annotations

import os
from pathlib import Path

import torch

from woi.utils.files import atomic_write

CHECKPOINT_VERSION = 1
# The policy shipped with the package (cpu preset, WoI), trained on the project's 2-core machine.
SHIPPED_POLICY = Path(__file__).resolve().parents[1] / "checkpoints" / "cpu_woi.pt"


def save_checkpoint(state: dict, path: str | os.PathLike) -> None:
    with atomic_write(path) as f:
        torch.save(state, f)


def load_checkpoint(path: str | os.PathLike, expect_preset: str | None = None,
                    expect_method: str | None = None) -> dict:
    path = Path(path)
    if path.is_dir():
        latest = path / "checkpoints" / "latest.pt"
        path = latest if latest.exists() else path / "latest.pt"
    if not path.exists():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    state = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(state, dict) or "alg" not in state or "preset" not in state:
        raise ValueError(f"{path} is not a woi checkpoint (no 'alg'/'preset' entries)")
    if expect_preset is not None and state["preset"] != expect_preset:
        raise ValueError(f"checkpoint {path} was trained on preset {state['preset']!r}, "
                         f"but preset {expect_preset!r} was asked for")
    if expect_method is not None and state["method"] != expect_method:
        raise ValueError(f"checkpoint {path} is method {state['method']!r}, not {expect_method!r}")
    return state
