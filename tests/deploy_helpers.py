"""Shared pieces of the deployment tests: a real (tiny) trained checkpoint and its export, made once
per test session under pytest's base temp folder and reused by every test file that asks."""

from __future__ import annotations

import fcntl
from pathlib import Path

import woi.sim.render  # noqa: F401 — choose the offscreen GL backend before anything imports mujoco


def _locked(base: Path, name: str, make) -> Path:
    base.mkdir(parents=True, exist_ok=True)
    with open(base / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        done = base / f"{name}.done"
        if not done.exists():
            make()
            done.write_text("ok")
    return base


def tiny_checkpoint(tmp_path_factory, preset: str = "cpu") -> Path:
    """A `preset`/woi checkpoint after one PPO iteration of 8 envs × 4 steps: the real network and
    config of the preset, untrained (deployment tests check plumbing, not walking)."""
    base = tmp_path_factory.getbasetemp() / ("woi_tiny_policy" if preset == "cpu" else f"woi_tiny_policy_{preset}")

    def make() -> None:
        from woi.configs.presets import experiment
        from woi.rl.trainer import Trainer

        exp = experiment(preset, "woi")
        exp.env.num_envs = 8
        exp.train.num_steps_per_env = 4
        exp.train.save_interval = 1
        Trainer(exp, base / "run", quiet=True).learn(1)

    _locked(base, "checkpoint", make)
    return base / "run" / "checkpoints" / "latest.pt"


def tiny_export(tmp_path_factory) -> list[Path]:
    """[onnx, torchscript, json] of `tiny_checkpoint`."""
    ckpt = tiny_checkpoint(tmp_path_factory)
    base = tmp_path_factory.getbasetemp() / "woi_tiny_export"

    def make() -> None:
        from woi.rl.export import export_policy

        export_policy(ckpt, base)

    _locked(base, "export", make)
    return [base / f"{ckpt.stem}{ext}" for ext in (".onnx", ".pt", ".json")]
