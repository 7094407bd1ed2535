"""Choosing a physics backend by name: native MuJoCo on CPU threads, or MuJoCo Warp.

Light to import (the backends load lazily), so that command-line parsers can offer `BACKENDS`
without loading torch or a backend for `woi --help`."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from woi.assets.scene import SceneConfig
    from woi.sim.base import Backend

BACKENDS = ("mujoco_cpu", "mujoco_warp")


def make_backend(cfg: SceneConfig, num_envs: int, backend: str = "mujoco_cpu", **kwargs) -> Backend:
    # Each backend loads its physics library only when it is chosen.
    if backend == "mujoco_cpu":
        from woi.sim.mujoco_cpu import MujocoCpuBackend  # noqa: PLC0415
        return MujocoCpuBackend(cfg, num_envs, **kwargs)
    if backend == "mujoco_warp":
        from woi.sim.mujoco_warp import MujocoWarpBackend  # noqa: PLC0415 — optional, wants a GPU
        return MujocoWarpBackend(cfg, num_envs, **kwargs)
    raise ValueError(f"unknown backend {backend!r}; choose one of {BACKENDS}")
