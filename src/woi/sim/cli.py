"""`woi sim`: a short physics run of the G1 standing and stepping in place under PD on the friction
tiles, with a printed summary. It checks that the scene, the backend and the machine work; until a
trained policy ships it is the package's main job.

Open-loop PD cannot balance the G1 (it falls ~1.2 s after each reset): falls are expected and counted,
and fallen envs are reset, so the run stays on standing, stepping robots.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from tqdm import tqdm

from woi.assets import scene
from woi.sim import stepping
from woi.sim.base import MU_RANGE
from woi.sim.mujoco_cpu import MujocoCpuBackend

# The paper's evaluation μ (§4): each env gets one of them on all its tiles, round-robin.
PAPER_EVAL_MUS = (0.1, 0.2, 0.3, 0.5, 0.8, 1.0)


@dataclass(frozen=True)
class SimRunConfig:
    preset: str = "cpu"
    num_envs: int = 64
    seconds: float = 5.0                       # simulated seconds
    mus: tuple[float, ...] = PAPER_EVAL_MUS
    start_x_spread: float = 1.0                # m: envs start at x ∈ [−spread, spread], across tile edges
    seed: int = 0
    threads: int | None = None                 # MuJoCo threads (default: all cores)
    stepping: stepping.SteppingConfig = field(default_factory=stepping.SteppingConfig)

    def __post_init__(self) -> None:
        scene.scene_config(self.preset)       # raises with the list of presets
        if self.num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {self.num_envs}")
        if not self.seconds > 0:
            raise ValueError(f"seconds must be > 0, got {self.seconds}")
        bad = [m for m in self.mus if not MU_RANGE[0] <= m <= MU_RANGE[1]]
        if bad or not self.mus:
            raise ValueError(f"μ values must be in [{MU_RANGE[0]}, {MU_RANGE[1]}], got {list(self.mus)}")


def run(cfg: SimRunConfig, progress: bool = True) -> dict:
    """Simulate and return the summary (a JSON-ready dict)."""
    scene_cfg = scene.scene_config(cfg.preset)
    n = cfg.num_envs
    backend = MujocoCpuBackend(scene_cfg, n, nthread=cfg.threads)
    rng = np.random.default_rng(cfg.seed)
    env_mu = np.array([cfg.mus[i % len(cfg.mus)] for i in range(n)])
    backend.set_friction(torch.arange(n), torch.as_tensor(env_mu)[:, None].expand(n, backend.num_tiles))
    start_x = torch.as_tensor(rng.uniform(-cfg.start_x_spread, cfg.start_x_spread, n))
    pattern = stepping.SteppingPattern(scene_cfg, n, cfg.stepping, seed=cfg.seed)
    stepping.reset_to_default(backend, torch.arange(n), start_x)

    steps = max(1, round(cfg.seconds / scene_cfg.control_dt))
    heights = np.zeros((steps, n))
    contact = np.zeros((n, 2))           # control steps each foot touched the floor
    slip = np.zeros(n)                   # summed horizontal speed of feet in contact
    stance = np.zeros(n)                 # foot-steps in contact (for the slip mean)
    falls = np.zeros(n, dtype=np.int64)
    unstable = 0
    tiles_touched: dict[float, set[int]] = {float(m): set() for m in cfg.mus}
    state = backend.state()
    start = time.perf_counter()
    for k in tqdm(range(steps), desc=f"woi sim ({cfg.preset}, {n} envs)", unit="step",
                  disable=not progress, file=sys.stderr):
        state = backend.step(torch.as_tensor(pattern.targets(state.time)))
        heights[k] = state.base_pos[:, 2].numpy()
        touch = state.foot_contact.numpy()
        contact += touch
        speed = torch.linalg.vector_norm(state.foot_vel[..., :2], dim=-1).numpy()
        slip += (speed * touch).sum(axis=1)
        stance += touch.sum(axis=1)
        tile = scene_cfg.tiles.tile_index(state.foot_pos[..., 0]).numpy()
        for env, foot in zip(*np.nonzero(touch)):
            tiles_touched[float(env_mu[env])].add(int(tile[env, foot]))
        unstable += int(state.unstable.sum())
        down = stepping.fallen(state, cfg.stepping)
        if down.any():
            ids = torch.nonzero(down).reshape(-1)
            falls[ids.numpy()] += 1
            stepping.reset_to_default(backend, ids, start_x[ids])
            state = backend.state()
    wall = time.perf_counter() - start
    stepper = getattr(backend, "stepper", "-")
    backend.close()

    per_mu = []
    for m in cfg.mus:
        sel = env_mu == m
        if not sel.any():
            continue
        touched = sorted(tiles_touched[float(m)])
        per_mu.append({
            "mu": m, "envs": int(sel.sum()), "falls": int(falls[sel].sum()),
            "contact_left": round(float(contact[sel, 0].mean() / steps), 3),
            "contact_right": round(float(contact[sel, 1].mean() / steps), 3),
            "stance_slip_m_s": round(float(slip[sel].sum() / max(stance[sel].sum(), 1)), 4),
            "tiles": f"{touched[0]}-{touched[-1]}" if touched else "-",
        })
    return {
        "preset": cfg.preset, "envs": n, "sim_seconds": round(steps * scene_cfg.control_dt, 3),
        "control_dt": scene_cfg.control_dt, "control_steps": steps, "wall_s": round(wall, 2),
        "control_steps_per_s": round(n * steps / wall), "stepper": stepper,
        "base_height_min": round(float(heights.min()), 3), "base_height_mean": round(float(heights.mean()), 3),
        "falls": int(falls.sum()), "fall_height": cfg.stepping.fall_height, "unstable_steps": unstable,
        "contact_share_left": round(float(contact[:, 0].mean() / steps), 3),
        "contact_share_right": round(float(contact[:, 1].mean() / steps), 3),
        "per_mu": per_mu, "config": asdict(cfg),
    }


def format_summary(s: dict) -> str:
    lines = [
        f"woi sim — G1 '{s['preset']}' preset, open-loop PD stepping in place",
        f"  envs               {s['envs']}",
        f"  simulated          {s['sim_seconds']} s per env "
        f"({s['control_steps']} control steps of {s['control_dt']} s)",
        f"  speed              {s['control_steps_per_s']:,} control steps/s ({s['wall_s']} s wall, "
        f"{s['stepper']} stepper)",
        f"  base height        min {s['base_height_min']} m, mean {s['base_height_mean']} m",
        f"  falls              {s['falls']} (pelvis < {s['fall_height']} m; PD alone cannot balance, "
        f"a policy must), unstable steps {s['unstable_steps']}",
        f"  foot contact       left {s['contact_share_left']:.0%}, "
        f"right {s['contact_share_right']:.0%} of control steps",
        "  per μ (all tiles of an env at one μ):",
        "     μ    envs  falls  contact L/R   stance slip   tiles touched",
    ]
    for r in s["per_mu"]:
        lines.append(f"    {r['mu']:4.2f}  {r['envs']:4d}  {r['falls']:5d}   "
                     f"{r['contact_left']:4.0%} / {r['contact_right']:4.0%}"
                     f"   {r['stance_slip_m_s']:7.4f} m/s   {r['tiles']}")
    return "\n".join(lines)


def _main(args: argparse.Namespace) -> int:
    try:
        cfg = SimRunConfig(preset=args.preset, num_envs=args.envs, seconds=args.seconds,
                           mus=tuple(args.mu) if args.mu else PAPER_EVAL_MUS, seed=args.seed,
                           threads=args.threads)
    except ValueError as err:
        print(f"woi sim: {err}", file=sys.stderr)
        return 2
    summary = run(cfg, progress=not args.no_progress)
    print(json.dumps(summary, indent=2) if args.json else format_summary(summary))
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("sim", help="short G1 physics run (standing/stepping under PD) with a summary",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="cpu", help=f"scene preset: {', '.join(sorted(scene.SCENES))} (default cpu)")
    p.add_argument("--envs", type=int, default=64, help="number of envs (default 64)")
    p.add_argument("--seconds", type=float, default=5.0, help="simulated seconds (default 5)")
    p.add_argument("--mu", type=float, nargs="+",
                   help=f"tile μ values, one per env round-robin (default {PAPER_EVAL_MUS})")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, help="MuJoCo threads (default: all cores)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_main)
