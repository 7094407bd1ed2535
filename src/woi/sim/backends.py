"""Choosing a physics backend by name: native MuJoCo on CPU threads, or MuJoCo Warp."""

from __future__ import annotations

from woi.assets.scene import SceneConfig
from woi.sim.base import Backend
from woi.sim.mujoco_cpu import MujocoCpuBackend

BACKENDS = ("mujoco_cpu", "mujoco_warp")


def make_backend(cfg: SceneConfig, num_envs: int, backend: str = "mujoco_cpu", **kwargs) -> Backend:
    if backend == "mujoco_cpu":
        return MujocoCpuBackend(cfg, num_envs, **kwargs)
    if backend == "mujoco_warp":
        from woi.sim.mujoco_warp import MujocoWarpBackend  # noqa: PLC0415 — optional, wants a GPU
        return MujocoWarpBackend(cfg, num_envs, **kwargs)
    raise ValueError(f"unknown backend {backend!r}; choose one of {BACKENDS}")
