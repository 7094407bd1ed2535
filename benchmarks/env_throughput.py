"""Throughput of the full locomotion env step against the bare physics backend, measured in one run.
Prints JSON.

  (a) env   — `LocomotionEnv.step`: PD targets → physics → commands, friction felt and seen, terminations,
              rewards (per term), resets of the finished envs, pushes, histories, observation groups;
  (b) bare  — `MujocoCpuBackend.step` of a second backend with the same scene and env count, fed the
              same PD targets the env computed from the same actions;
  (c) ratio — (a) / (b), target ≥ 0.7 at 256 envs on the `cpu` preset.

The action policy is fixed: zero actions (the default pose) plus small Gaussian noise, i.e. a robot
trying to stand. Open-loop, the G1 tips over after ~1–2 s, so the env resets a few robots every step:
the reset path (friction draw, domain randomisation, re-initialised histories) is part of what is
timed, at a rate above a trained policy's. The bare backend mirrors those resets (its envs are put in
the env's post-reset states, untimed), so both step physically similar robots — not fallen ones, which
are cheaper to simulate.

(a) and (b) are timed step by step in one loop, alternating which goes first, so the load of other
processes on this shared machine falls on both alike; the JSON gives the ratio of the totals and the
median of the ratios over blocks of steps, with the machine's load average.

  python benchmarks/env_throughput.py                               # cpu preset, 256 envs, 300 steps (~30 s on 2 cores)
  python benchmarks/env_throughput.py --preset paper --steps 100    # 29 DoF, ~7× slower physics (~1 min)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from dataclasses import asdict, dataclass

import mujoco
import numpy as np
import torch
from tqdm import tqdm

from woi.assets.scene import CPU_SCENE, PAPER_SCENE
from woi.envs.config import EnvConfig
from woi.envs.locomotion import LocomotionEnv
from woi.sim.mujoco_cpu import MujocoCpuBackend
from woi.utils.threads import torch_threads

TARGET_RATIO = 0.7


@dataclass(frozen=True)
class BenchConfig:
    preset: str = "cpu"
    num_envs: int = 256
    steps: int = 300              # measured control steps
    warmup: int = 20              # untimed steps first (thread pools, allocator, first resets)
    block: int = 25               # steps per block for the median-of-blocks ratio
    action_noise: float = 0.05    # std of the noise on the zero action
    nthread: int | None = None    # physics threads (None: all cores)
    seed: int = 0


def env_config(preset: str, num_envs: int, nthread: int | None, seed: int) -> EnvConfig:
    if preset == "cpu":
        return EnvConfig(scene=CPU_SCENE, num_envs=num_envs, nthread=nthread, seed=seed)
    if preset == "paper":
        return EnvConfig(scene=PAPER_SCENE, num_envs=num_envs, action_scale=0.25, nthread=nthread, seed=seed)
    raise ValueError(f"unknown preset {preset!r}; choose 'cpu' or 'paper'")


def mirror_resets(env: LocomotionEnv, bare: MujocoCpuBackend, ids: torch.Tensor) -> None:
    """Put the bare backend's envs `ids` in the env's post-reset states (same friction field too)."""
    s = env.state
    bare.set_friction(ids, env.field[ids])
    bare.reset(ids, s.base_pos[ids], s.base_quat[ids], s.joint_pos[ids], base_lin_vel=s.base_lin_vel[ids],
               base_ang_vel=s.base_ang_vel[ids], joint_vel=s.joint_vel[ids])


def run(bench: BenchConfig) -> dict:
    cfg = env_config(bench.preset, bench.num_envs, bench.nthread, bench.seed)
    env = LocomotionEnv(cfg)
    bare = MujocoCpuBackend(cfg.scene, bench.num_envs, nthread=bench.nthread)
    n, j = env.num_envs, env.num_actions
    mirror_resets(env, bare, torch.arange(n))
    gen = torch.Generator().manual_seed(bench.seed)
    total = bench.warmup + bench.steps
    env_times, bare_times, resets = [], [], []
    load_before = os.getloadavg()
    try:
        for k in tqdm(range(total), desc=f"env vs bare ({bench.preset}, {n} envs)", mininterval=2.0):
            actions = bench.action_noise * torch.randn(n, j, generator=gen)
            # The env's own PD targets for these actions (it clips, then scales around the default pose).
            targets = env.default_joint_pos + cfg.action_scale * actions.clamp(-cfg.action_clip, cfg.action_clip)
            dones = None
            for which in ((0, 1) if k % 2 == 0 else (1, 0)):
                if which == 0:
                    start = time.perf_counter()
                    _, _, dones, _ = env.step(actions)
                    t_env = time.perf_counter() - start
                else:
                    with torch_threads(1):      # as the env runs its torch ops beside the physics pool
                        start = time.perf_counter()
                        bare.step(targets)
                        t_bare = time.perf_counter() - start
            ids = dones.nonzero(as_tuple=False).flatten()
            if len(ids):
                mirror_resets(env, bare, ids)       # untimed bookkeeping of the reference
            if k >= bench.warmup:
                env_times.append(t_env)
                bare_times.append(t_bare)
                resets.append(len(ids))
    finally:
        env.close()
        bare.close()
    load_after = os.getloadavg()

    env_rate = n * len(env_times) / sum(env_times)
    bare_rate = n * len(bare_times) / sum(bare_times)
    blocks = [sum(bare_times[i:i + bench.block]) / sum(env_times[i:i + bench.block])
              for i in range(0, len(env_times) - bench.block + 1, bench.block)]
    ratio = env_rate / bare_rate
    return {
        "benchmark": "env_throughput",
        "config": asdict(bench),
        "env_steps_per_s": round(env_rate, 1),
        "bare_backend_steps_per_s": round(bare_rate, 1),
        "ratio": round(ratio, 3),
        "ratio_median_of_blocks": round(statistics.median(blocks), 3) if blocks else None,
        "ratio_blocks_min_max": [round(min(blocks), 3), round(max(blocks), 3)] if blocks else None,
        "target_ratio": TARGET_RATIO,
        "meets_target": ratio >= TARGET_RATIO,
        "env_overhead_ms_per_step": round(1e3 * (sum(env_times) - sum(bare_times)) / len(env_times), 2),
        "bare_ms_per_step": round(1e3 * sum(bare_times) / len(bare_times), 2),
        "resets_per_step": round(float(np.mean(resets)), 2),
        "mean_episode_steps": round(n / max(float(np.mean(resets)), 1e-9), 1),
        "num_joints": j,
        "control_dt": cfg.scene.control_dt,
        "machine": {
            "cpus": os.cpu_count(),
            "physics_threads": bench.nthread or os.cpu_count(),
            "loadavg_1min_before_after": [round(load_before[0], 2), round(load_after[0], 2)],
            "python": platform.python_version(),
            "torch": torch.__version__,
            "mujoco": mujoco.__version__,
        },
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    d = BenchConfig()
    p.add_argument("--preset", choices=("cpu", "paper"), default=d.preset)
    p.add_argument("--num-envs", type=int, default=d.num_envs)
    p.add_argument("--steps", type=int, default=d.steps)
    p.add_argument("--warmup", type=int, default=d.warmup)
    p.add_argument("--block", type=int, default=d.block)
    p.add_argument("--action-noise", type=float, default=d.action_noise)
    p.add_argument("--nthread", type=int, default=d.nthread)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--out", help="also write the JSON to this file")
    a = p.parse_args(argv)
    if a.steps < 1 or a.num_envs < 1 or a.block < 1:
        p.error(f"--steps, --num-envs and --block must be >= 1, got {a.steps}, {a.num_envs}, {a.block}")
    bench = BenchConfig(a.preset, a.num_envs, a.steps, a.warmup, a.block, a.action_noise, a.nthread, a.seed)
    result = run(bench)
    text = json.dumps(result, indent=2)
    print(text)
    if a.out:
        with open(a.out, "w") as f:
            f.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
