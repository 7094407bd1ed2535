"""Throughput of the batched MuJoCo CPU backend against the machine's limit, measured in one run from
the same states. Prints JSON.

For each preset and env count:
  (a) limit    — the same per-env models and states stepped by `mujoco.rollout` in one long call of
                 K control steps (decimation × K substeps) on all threads, no Python in between;
  (b) backend  — `MujocoCpuBackend.step` called once per control step, as training does, returning
                 its SimState tensors (on its default stepper, woi's native one where it builds; the JSON
                 names it; `WOI_STEPPER=rollout` measures the backend on mujoco.rollout);
  (c) ratio    — (b) / (a), target ≥ 0.85 at 256 envs: best of (b) over best of (a), and the median
                 of the ratios of back-to-back (a, b) pairs (robust to load from other processes).
Plus (d) a Python ThreadPoolExecutor around the GIL-free `mujoco.mj_step` at 256 envs (the
alternative the backend did not choose), and the speedups of the cpu preset's fidelity trades.

The states: every env is reset to the default pose at a random moment of a warm-up of stepping-in-
place under PD (woi.sim.stepping) on random per-tile μ ∈ [0.1, 1.0], so the robots are standing and
stepping at ages spread over (0, warmup] when the window starts; the measured window (K control
steps) ends before they would fall (~1.2 s after a reset). The JSON reports the contacts per env and
the share of robots still up at the end of the window, so the realism of the states can be checked.

  python benchmarks/sim_throughput.py            # full: 64/256/1024 envs, both presets (~3–5 min on 2 cores)
  python benchmarks/sim_throughput.py --quick    # < 1 min
  WOI_STEPPER=rollout python benchmarks/sim_throughput.py --presets cpu --envs 256   # the backend on rollout
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field

import mujoco
import mujoco.rollout
import numpy as np
import torch
from tqdm import tqdm

from woi.assets import scene
from woi.sim import stepping
from woi.sim.mujoco_cpu import MujocoCpuBackend

STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS


@dataclass(frozen=True)
class BenchConfig:
    presets: tuple[str, ...] = ("cpu", "paper")
    env_counts: tuple[int, ...] = (64, 256, 1024)
    window_s: float = 0.3          # simulated seconds per measured window (K = window_s / control_dt)
    warmup_s: float = 0.5          # spread of the robots' ages at the window's start
    repeats: int = 4               # (a) and (b) alternate this many times (short windows, many pairs:
                                   # on a shared machine the load changes from second to second)
    threadpool_envs: int = 256
    fidelity_envs: int = 256
    chunk_sizes: tuple[int, ...] = ()   # extra backend chunk sizes to try at 256 envs (empty: none)
    nthread: int = field(default_factory=lambda: os.cpu_count() or 1)
    seed: int = 0
    mu_range: tuple[float, float] = (0.1, 1.0)


# ---------------------------------------------------------------- states
@dataclass
class Snapshot:
    state: np.ndarray      # (N, nstate) FULLPHYSICS
    sens: np.ndarray       # (N, nsensordata)
    targets: np.ndarray    # (N, J) last PD targets
    controls: np.ndarray   # (N, K, J) the PD targets of the K control steps of the window


def make_snapshot(backend: MujocoCpuBackend, bench: BenchConfig, steps: int, seed: int) -> Snapshot:
    """Standing/stepping states with ages spread over (0, warmup_s], and the window's targets."""
    rng = np.random.default_rng(seed)
    n = backend.num_envs
    lo, hi = bench.mu_range
    backend.set_friction(torch.arange(n), torch.as_tensor(rng.uniform(lo, hi, (n, backend.num_tiles))))
    pattern = stepping.SteppingPattern(backend.cfg, n, seed=seed)
    # start positions spread over 4 tiles, so a realistic share of feet stands across a tile edge
    start_x = torch.as_tensor(rng.uniform(-1.0, 1.0, n))
    stepping.reset_to_default(backend, torch.arange(n), start_x)
    warm = max(1, round(bench.warmup_s / backend.cfg.control_dt))
    reset_at = rng.integers(0, warm, n)
    state = backend.state()
    for k in range(warm):
        again = torch.nonzero(torch.as_tensor(reset_at == k) | stepping.fallen(state, pattern.cfg)).reshape(-1)
        stepping.reset_to_default(backend, again, start_x[again])
        state = backend.step(torch.as_tensor(pattern.targets(backend.state().time)))
    # the backend keeps its physics state in these arrays; copying them is what makes (a) and (b)
    # start from identical states
    t0 = backend._state[:, 0].copy()
    dt = backend.cfg.control_dt
    controls = np.stack([pattern.targets(t0 + k * dt) for k in range(1, steps + 1)], axis=1)
    return Snapshot(backend._state.copy(), backend._sens.copy(), backend._targets.copy(), controls)


def contacts_per_env(backend: MujocoCpuBackend, snap: Snapshot, sample: int = 32) -> float:
    data = mujoco.MjData(backend.base_model)
    counts = []
    for i in range(min(sample, backend.num_envs)):
        mujoco.mj_setState(backend.models[i], data, snap.state[i], STATE_SPEC)
        mujoco.mj_forward(backend.models[i], data)
        counts.append(data.ncon)
    return float(np.mean(counts))


# ---------------------------------------------------------------- the three ways of stepping
def run_limit(backend: MujocoCpuBackend, snap: Snapshot, pool: mujoco.rollout.Rollout, models=None):
    """(a) one rollout call over the whole window (on the backend's per-env models unless `models`)."""
    dec = backend.cfg.decimation
    n, k, nu = snap.controls.shape
    control = np.ascontiguousarray(np.repeat(snap.controls, dec, axis=1))
    out_state = np.zeros((n, k * dec, snap.state.shape[1]))
    out_sens = np.zeros((n, k * dec, backend.base_model.nsensordata))
    start, cpu0 = time.perf_counter(), time.process_time()
    pool.rollout(backend.models if models is None else models, backend.datas, snap.state.copy(), control,
                 skip_checks=True, nstep=k * dec, state=out_state, sensordata=out_sens)
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu0
    return n * k / elapsed, out_state[:, -1], n * k / cpu


def run_backend(backend: MujocoCpuBackend, snap: Snapshot):
    """(b) the backend, one control step per call, as training calls it."""
    backend._state[:] = snap.state
    backend._sens[:] = snap.sens
    backend._targets[:] = snap.targets
    backend._unstable[:] = False
    controls = torch.as_tensor(snap.controls)
    n, k, _ = snap.controls.shape
    start, cpu0 = time.perf_counter(), time.process_time()
    for j in range(k):
        state = backend.step(controls[:, j])
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu0
    return n * k / elapsed, backend._state.copy(), state, n * k / cpu


def run_threadpool(backend: MujocoCpuBackend, snap: Snapshot, nthread: int) -> float:
    """(d) a ThreadPoolExecutor over chunks of envs, each thread calling mj_step (which releases
    the GIL) decimation times per env, then copying qpos/qvel/sensordata into batch arrays."""
    m0 = backend.base_model
    n, k, _ = snap.controls.shape
    datas = [mujoco.MjData(m0) for _ in range(n)]
    for i, d in enumerate(datas):
        mujoco.mj_setState(backend.models[i], d, snap.state[i], STATE_SPEC)
    qpos, qvel, sens = np.zeros((n, m0.nq)), np.zeros((n, m0.nv)), np.zeros((n, m0.nsensordata))
    chunks = np.array_split(np.arange(n), nthread * 4)
    dec = backend.cfg.decimation

    def work(ids, targets):
        for i in ids:
            d, m = datas[i], backend.models[i]
            d.ctrl[:] = targets[i]
            for _ in range(dec):
                mujoco.mj_step(m, d)
            qpos[i], qvel[i], sens[i] = d.qpos, d.qvel, d.sensordata

    with ThreadPoolExecutor(nthread) as ex:
        start = time.perf_counter()
        for j in range(k):
            targets = snap.controls[:, j]
            list(ex.map(work, chunks, [targets] * len(chunks)))
            _ = (torch.as_tensor(qpos, dtype=torch.float32), torch.as_tensor(qvel, dtype=torch.float32),
                 torch.as_tensor(sens, dtype=torch.float32))
        elapsed = time.perf_counter() - start
    return n * k / elapsed


# ---------------------------------------------------------------- measurements
def window_steps(cfg: scene.SceneConfig, bench: BenchConfig) -> int:
    return max(1, round(bench.window_s / cfg.control_dt))


def measure(cfg: scene.SceneConfig, n: int, bench: BenchConfig, chunk_size: int | None = None,
            with_backend: bool = True) -> dict:
    backend = MujocoCpuBackend(cfg, n, nthread=bench.nthread, chunk_size=chunk_size)
    k = window_steps(cfg, bench)
    snap = make_snapshot(backend, bench, k, bench.seed)
    pool = mujoco.rollout.Rollout(nthread=bench.nthread)
    limits, rates, cpu_limits, cpu_rates = [], [], [], []
    final_a = final_b = None
    for _ in range(bench.repeats):
        rate, final_a, per_cpu = run_limit(backend, snap, pool)
        limits.append(rate)
        cpu_limits.append(per_cpu)
        if with_backend:
            rate, final_b, last, per_cpu = run_backend(backend, snap)
            rates.append(rate)
            cpu_rates.append(per_cpu)
    pool.close()
    up = float((final_a[:, 1 + 2] > stepping.SteppingConfig().fall_height).mean())   # qpos z of the base
    result = {
        "envs": n, "control_steps_per_window": k, "decimation": cfg.decimation, "stepper": backend.stepper,
        "chunk_size": backend.chunk_size,
        "contacts_per_env": round(contacts_per_env(backend, snap), 1),
        "share_up_at_window_end": round(up, 3),
        "limit_steps_per_s": round(max(limits)), "limit_median": round(statistics.median(limits)),
    }
    if with_backend:
        # Same start, same controls; the paths differ only where MuJoCo's solver warm start does: one
        # rollout call carries it from substep to substep, the backend's per-step calls start each
        # control step cold (rollout returns no warm start), and 10 Newton iterations do not always
        # converge in contact-rich states (with 100 iterations the paths agree to 1e-6 m).
        nq = backend.base_model.nq
        dq = np.abs(final_a[:, 1:1 + nq] - final_b[:, 1:1 + nq]).max(axis=1)
        result.update({"backend_steps_per_s": round(max(rates)), "backend_median": round(statistics.median(rates)),
                       "ratio": round(max(rates) / max(limits), 3),
                       # (a) and (b) alternate, so each pair saw about the same load from other processes
                       "ratio_median_of_pairs": round(statistics.median(b / a for a, b in zip(limits, rates)), 3),
                       # per CPU-second of this process (all threads): insensitive to other processes'
                       # load, but blind to threads idling while Python runs, so an upper bound
                       "cpu_time_ratio_median_of_pairs": round(statistics.median(
                           b / a for a, b in zip(cpu_limits, cpu_rates)), 3),
                       "final_qpos_diff_median": float(f"{np.median(dq):.2g}"),
                       "final_qpos_diff_max": float(f"{dq.max():.2g}"),
                       "unstable_envs": int(last.unstable.sum())})
    backend.close()
    return result


def _limit_setup(cfg: scene.SceneConfig, n: int, bench: BenchConfig):
    backend = MujocoCpuBackend(cfg, n, nthread=bench.nthread)
    snap = make_snapshot(backend, bench, window_steps(cfg, bench), bench.seed)
    return backend, snap, mujoco.rollout.Rollout(nthread=bench.nthread)


FIDELITY_VARIANTS = {
    # each restores one of the cpu preset's trades to the full-fidelity setting
    "full_collision": dict(collision="full", self_collision=True),
    "dt_0.005x4": dict(timestep=0.005, decimation=4),
    "7_foot_capsules": dict(foot_capsules=(1, 2, 3, 4, 5, 6, 7)),
    "all_three": dict(collision="full", self_collision=True, timestep=0.005, decimation=4,
                      foot_capsules=(1, 2, 3, 4, 5, 6, 7)),
}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="64 and 256 envs, 1 repeat, short windows (< 1 min)")
    p.add_argument("--envs", type=int, nargs="+", help="env counts (default 64 256 1024)")
    p.add_argument("--presets", nargs="+", choices=sorted(scene.SCENES), help="default: cpu paper")
    p.add_argument("--window", type=float, help="simulated seconds per measured window (default 0.3)")
    p.add_argument("--repeats", type=int, help="alternating repeats of (a) and (b) (default 4)")
    p.add_argument("--chunk-sizes", type=int, nargs="*", default=[], help="backend chunk sizes to try at 256 envs")
    p.add_argument("--threads", type=int, help="threads (default: all cores)")
    p.add_argument("--no-fidelity", action="store_true", help="skip the cpu preset's fidelity-trade speedups")
    p.add_argument("--no-threadpool", action="store_true", help="skip the ThreadPoolExecutor alternative")
    args = p.parse_args(argv)

    bench = BenchConfig()
    if args.quick:
        bench = BenchConfig(env_counts=(64, 256), window_s=0.1, warmup_s=0.2, repeats=1)
    overrides = {k: v for k, v in dict(
        env_counts=tuple(args.envs) if args.envs else None, presets=tuple(args.presets) if args.presets else None,
        window_s=args.window, repeats=args.repeats, chunk_sizes=tuple(args.chunk_sizes) or None,
        nthread=args.threads).items() if v is not None}
    bench = BenchConfig(**{**asdict(bench), **overrides})
    if bench.repeats < 1 or bench.window_s <= 0 or min(bench.env_counts) < 1:
        p.error(f"repeats, window and env counts must be positive: {bench}")
    torch.set_num_threads(1)   # torch only converts arrays here; keep the cores for MuJoCo

    jobs = [(pr, n) for pr in bench.presets for n in bench.env_counts]
    out: dict = {"machine": {"cpus": os.cpu_count(), "threads": bench.nthread, "python": platform.python_version(),
                             "mujoco": mujoco.__version__, "torch": torch.__version__,
                             "loadavg_1min_at_start": round(os.getloadavg()[0], 2)},
                 "config": asdict(bench), "presets": {}}
    t_start = time.perf_counter()
    with tqdm(total=len(jobs), desc="throughput", file=sys.stderr) as bar:
        for pr, n in jobs:
            bar.set_postfix_str(f"{pr} {n} envs")
            out["presets"].setdefault(pr, []).append(measure(scene.scene_config(pr), n, bench))
            bar.update()

    if bench.chunk_sizes:
        sweep = {}
        for pr in bench.presets:
            for cs in tqdm(bench.chunk_sizes, desc=f"chunk sizes {pr}", file=sys.stderr):
                r = measure(scene.scene_config(pr), 256, bench, chunk_size=cs)
                sweep.setdefault(pr, []).append({k: r[k] for k in (
                    "chunk_size", "limit_steps_per_s", "backend_steps_per_s", "ratio", "ratio_median_of_pairs",
                    "cpu_time_ratio_median_of_pairs")})
        out["chunk_size_sweep_256_envs"] = sweep

    if not args.no_threadpool:
        tp = {}
        for pr in bench.presets:
            cfg = scene.scene_config(pr)
            backend = MujocoCpuBackend(cfg, bench.threadpool_envs, nthread=bench.nthread)
            snap = make_snapshot(backend, bench, window_steps(cfg, bench), bench.seed)
            pool = mujoco.rollout.Rollout(nthread=bench.nthread)
            limits, rates = [], []
            for _ in range(bench.repeats):      # alternate, so each pair sees about the same load
                limits.append(run_limit(backend, snap, pool)[0])
                rates.append(run_threadpool(backend, snap, bench.nthread))
            # (wall time only: the pool's threads wait on the GIL between mj_step calls, which CPU time hides)
            pool.close()
            backend.close()
            tp[pr] = {"envs": bench.threadpool_envs, "threadpool_steps_per_s": round(max(rates)),
                      "limit_steps_per_s": round(max(limits)),
                      "ratio_median_of_pairs": round(statistics.median(r / a for a, r in zip(limits, rates)), 3)}
        out["threadpool_mj_step"] = tp

    if not args.no_fidelity:
        n = bench.fidelity_envs
        base = _limit_setup(scene.CPU_SCENE, n, bench)
        fid = {"envs": n, "cpu_preset_contacts_per_env": round(contacts_per_env(base[0], base[1]), 1),
               "variants": {}}
        for name, change in tqdm(FIDELITY_VARIANTS.items(), desc="fidelity trades", file=sys.stderr):
            var = _limit_setup(scene.with_overrides(scene.CPU_SCENE, **change), n, bench)
            base_rates, var_rates, base_cpu, var_cpu = [], [], [], []
            for _ in range(bench.repeats):      # alternate preset and variant: pairs share the load
                rate, _, per_cpu = run_limit(*base)
                base_rates.append(rate)
                base_cpu.append(per_cpu)
                rate, _, per_cpu = run_limit(*var)
                var_rates.append(rate)
                var_cpu.append(per_cpu)
            fid["variants"][name] = {
                "change": change, "limit_steps_per_s": round(max(var_rates)),
                "cpu_preset_limit_steps_per_s": round(max(base_rates)),
                "contacts_per_env": round(contacts_per_env(var[0], var[1]), 1),
                "speedup_of_the_trade": round(statistics.median(b / v for b, v in zip(base_rates, var_rates)), 2),
                # the same per CPU-second: both sides keep all threads busy, so this is the load-robust figure
                "speedup_cpu_time": round(statistics.median(b / v for b, v in zip(base_cpu, var_cpu)), 2)}
            var[0].close()
            var[2].close()
        base[0].close()
        base[2].close()
        out["cpu_fidelity_trades"] = fid

    out["machine"]["loadavg_1min_at_end"] = round(os.getloadavg()[0], 2)
    out["wall_s"] = round(time.perf_counter() - t_start, 1)
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
