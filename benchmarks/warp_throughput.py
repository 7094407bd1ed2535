"""Physics throughput of the MuJoCo Warp backend at several env counts, against the native CPU backend
measured in the same run on the same machine. Prints JSON (and writes it with --out).

Each measurement: build the backend (timed: includes Warp's kernel compile or cache load and, on CUDA,
the graph capture), warm up, then time `steps` control steps of stepping-in-place PD targets
(woi.sim.stepping's pattern, computed on the backend's device so the loop makes no host copies) with
fallen robots reset, as training would. Env steps/s = envs · steps / seconds. The reference is
`MujocoCpuBackend` on all CPU cores with the same loop; `ratio_vs_cpu` = warp / reference.

  python benchmarks/warp_throughput.py --preset paper --envs 1024 4096 8192          # on a GPU
  python benchmarks/warp_throughput.py --dry-run                                     # tiny, on CPU
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from dataclasses import asdict, dataclass

import torch
from tqdm import tqdm

from woi.assets import scene
from woi.sim import stepping
from woi.sim.base import Backend
from woi.sim.mujoco_cpu import MujocoCpuBackend


@dataclass(frozen=True)
class BenchConfig:
    preset: str = "paper"
    env_counts: tuple[int, ...] = (1024, 4096, 8192)
    steps: int = 200               # timed control steps per env count
    warmup: int = 20               # control steps before timing (first ones include lazy compiles)
    sim_device: str | None = None  # None: CUDA when present, else Warp's CPU device
    reference_envs: int = 256      # native CPU backend on all cores, same loop
    reference_steps: int = 50
    nconmax: int = 96
    njmax: int = 512

    def __post_init__(self) -> None:
        if self.steps < 1 or self.warmup < 0 or self.reference_steps < 1:
            raise ValueError("steps/warmup/reference_steps invalid: "
                             f"{self.steps}, {self.warmup}, {self.reference_steps}")
        if not self.env_counts or min(self.env_counts) < 1:
            raise ValueError(f"env_counts must be positive, got {self.env_counts}")


DRY_RUN = BenchConfig(preset="cpu", env_counts=(4, 8), steps=5, warmup=2, sim_device="cpu",
                      reference_envs=4, reference_steps=5)


class DeviceStepping:
    """SteppingPattern's targets as torch ops on the backend's device."""

    def __init__(self, backend: Backend, seed: int = 0) -> None:
        p = stepping.SteppingPattern(backend.cfg, backend.num_envs, seed=seed)
        t = lambda x: torch.as_tensor(x, dtype=torch.float32, device=backend.device)  # noqa: E731
        self.default, self.left, self.right, self.phase = t(p.default), t(p.left), t(p.right), t(p.phase)
        self.freq, self.amp = p.cfg.frequency, p.cfg.amplitude
        self.fall = stepping.SteppingConfig()

    def targets(self, time_s: torch.Tensor) -> torch.Tensor:
        s = torch.sin(2 * torch.pi * self.freq * time_s + self.phase)
        return self.default + self.amp * (s.clamp(min=0)[:, None] * self.left + (-s).clamp(min=0)[:, None] * self.right)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def run_loop(backend: Backend, steps: int) -> dict:
    pattern = DeviceStepping(backend)
    state = backend.state()
    resets = 0
    _sync(backend.device)
    t0 = time.perf_counter()
    for _ in range(steps):
        state = backend.step(pattern.targets(state.time))
        fallen = stepping.fallen(state, pattern.fall)
        ids = fallen.nonzero().flatten()
        if ids.numel():
            stepping.reset_to_default(backend, ids.cpu())
            resets += ids.numel()
    _sync(backend.device)
    seconds = time.perf_counter() - t0
    return {"seconds": seconds, "env_steps_per_s": backend.num_envs * steps / seconds,
            "resets_per_env_step": resets / (backend.num_envs * steps)}


def measure_warp(cfg: BenchConfig, n: int) -> dict:
    from woi.sim.mujoco_warp import MujocoWarpBackend, WarpConfig  # noqa: PLC0415
    scene_cfg = scene.scene_config(cfg.preset)
    t0 = time.perf_counter()
    backend = MujocoWarpBackend(scene_cfg, n, sim_device=cfg.sim_device,
                                warp_cfg=WarpConfig(nconmax=cfg.nconmax, njmax=cfg.njmax))
    build_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    warm = run_loop(backend, cfg.warmup) if cfg.warmup else {"seconds": 0.0}
    timed = run_loop(backend, cfg.steps)
    over = backend.overflow()
    row = {"envs": n, "device": str(backend.device), "cuda_graph": backend._graph is not None,
           "build_s": round(build_s, 2), "warmup_s": round(warm["seconds"], 2),
           "contacts_per_env": over["nacon"] / n, "max_constraint_rows": over["max_nefc"],
           "overflow": bool(over["contacts"] or over["constraints"]), **timed}
    if backend.device.type == "cuda":
        free, total = torch.cuda.mem_get_info(backend.device)
        row["gpu_mem_used_gib"] = round((total - free) / 2**30, 2)
    del backend
    return row


def measure_reference(cfg: BenchConfig) -> dict:
    backend = MujocoCpuBackend(scene.scene_config(cfg.preset), cfg.reference_envs)
    run_loop(backend, max(1, cfg.warmup // 4))
    row = {"envs": cfg.reference_envs, "nthread": backend.nthread, **run_loop(backend, cfg.reference_steps)}
    backend.close()
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", choices=("cpu", "paper"), default=BenchConfig.preset)
    ap.add_argument("--envs", type=int, nargs="+", default=list(BenchConfig.env_counts))
    ap.add_argument("--steps", type=int, default=BenchConfig.steps)
    ap.add_argument("--warmup", type=int, default=BenchConfig.warmup)
    ap.add_argument("--sim-device", default=None)
    ap.add_argument("--reference-envs", type=int, default=BenchConfig.reference_envs)
    ap.add_argument("--reference-steps", type=int, default=BenchConfig.reference_steps)
    ap.add_argument("--dry-run", action="store_true", help="tiny sizes on Warp's CPU device (tests the script)")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    args = ap.parse_args(argv)
    cfg = DRY_RUN if args.dry_run else BenchConfig(
        preset=args.preset, env_counts=tuple(args.envs), steps=args.steps, warmup=args.warmup,
        sim_device=args.sim_device, reference_envs=args.reference_envs, reference_steps=args.reference_steps)

    import mujoco_warp  # noqa: PLC0415
    import warp  # noqa: PLC0415
    result = {"config": asdict(cfg), "host": platform.node(), "cpu_count": os.cpu_count(),
              "gpu": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
              "versions": {"warp": warp.__version__, "mujoco_warp": getattr(mujoco_warp, "__version__", "?"),
                           "torch": torch.__version__, "python": sys.version.split()[0]},
              "warp": []}
    for n in tqdm(cfg.env_counts, desc="warp envs", file=sys.stderr):
        result["warp"].append(measure_warp(cfg, n))
    result["reference_cpu"] = measure_reference(cfg)
    ref = result["reference_cpu"]["env_steps_per_s"]
    for row in result["warp"]:
        row["ratio_vs_cpu"] = row["env_steps_per_s"] / ref
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
