"""Where the backend loses to the one-long-call limit (issue: ratio 0.85 at 256 envs): the same
snapshot of stepping robots (sim_throughput's) stepped six ways in one run, alternating. Prints JSON.

  A   one long rollout call, the per-env MjModels (the limit of sim_throughput.py)
  A1  one long call, a single MjModel shared by all envs
  B   one rollout call per control step, per-env models (rollout's default chunk size)
  B1  one call per control step, the shared model
  B2  as B with the rollout backend's chunk size (num_envs // (4 x threads))
  C   one call per control step of woi's native stepper (rollout's physics calls, plus a prefetch of
      the next env's model), per-env models
  C1  as C, each thread stepping one model of its own with the env's per-env arrays copied in (the default)
  D   MujocoCpuBackend.step on the native stepper (C1 plus the backend's Python: checks, SimState tensors)
  D0  MujocoCpuBackend.step on rollout (B2 plus the same Python)

A vs A1 and B vs B1 show what 256 distinct models cost (each call streams every env's ~94 kB model
through the cache once, a long call once per chunk); B1 vs A1 what the per-call barrier and setup
cost on their own; C vs B2 what the prefetch wins back; C1 vs C what the hot per-thread models win;
D vs C1 the backend's own Python.

  python benchmarks/sim_gap.py                 # 256 envs, all threads, cpu preset, 4 repeats
  python benchmarks/sim_gap.py --envs 64 --preset paper
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import mujoco
import mujoco.rollout
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
import sim_throughput as st  # noqa: E402  (the snapshot and the backend run are shared)

from woi.assets import scene  # noqa: E402
from woi.sim.mujoco_cpu import PER_ENV_FIELDS, MujocoCpuBackend  # noqa: E402
from woi.sim.native_step import NativeStepper  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", type=int, default=256)
    p.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    p.add_argument("--repeats", type=int, default=4)
    p.add_argument("--preset", default="cpu", choices=sorted(scene.SCENES))
    args = p.parse_args(argv)
    if min(args.envs, args.threads, args.repeats) < 1:
        p.error(f"envs, threads and repeats must be >= 1: {args}")
    torch.set_num_threads(1)
    cfg = scene.scene_config(args.preset)
    n = args.envs
    bench = st.BenchConfig(nthread=args.threads)
    backend = MujocoCpuBackend(cfg, n, nthread=args.threads, stepper="native")
    on_rollout = MujocoCpuBackend(cfg, n, nthread=args.threads, stepper="rollout")
    k = st.window_steps(cfg, bench)
    snap = st.make_snapshot(backend, bench, k, bench.seed)
    on_rollout.models = backend.models   # the same per-env models (μ, gains) as the snapshot's
    native = NativeStepper(backend.models, args.threads)
    native_hot = NativeStepper(backend.models, args.threads, per_env_fields=PER_ENV_FIELDS)
    pool = mujoco.rollout.Rollout(nthread=args.threads)
    dec, datas = cfg.decimation, backend.datas
    shared = [backend.models[0]] * n
    nstate, nsens = snap.state.shape[1], backend.base_model.nsensordata

    def per_step(models, chunk_size=None):
        state = snap.state.copy()
        out_state, out_sens = np.zeros((n, dec, nstate)), np.zeros((n, dec, nsens))
        control = np.zeros((n, dec, snap.controls.shape[2]))
        extra = {} if chunk_size is None else {"chunk_size": chunk_size}
        start = time.perf_counter()
        for j in range(k):
            control[:] = snap.controls[:, j, None, :]
            pool.rollout(models, datas, state, control, skip_checks=True, nstep=dec,
                         state=out_state, sensordata=out_sens, **extra)
            state = out_state[:, -1].copy()
        return n * k / (time.perf_counter() - start)

    def per_step_native(native):
        state, out_state = snap.state.copy(), np.zeros_like(snap.state)
        out_sens, control = np.zeros((n, nsens)), np.zeros((n, dec, snap.controls.shape[2]))
        start = time.perf_counter()
        for j in range(k):
            control[:] = snap.controls[:, j, None, :]
            native.step(state, control, out_state, out_sens)
            state, out_state = out_state, state
        return n * k / (time.perf_counter() - start)

    ways = {
        "A_long_call": lambda: st.run_limit(backend, snap, pool)[0],
        "A1_long_call_shared_model": lambda: st.run_limit(backend, snap, pool, models=shared)[0],
        "B_per_step": lambda: per_step(backend.models),
        "B1_per_step_shared_model": lambda: per_step(shared),
        "B2_per_step_backend_chunk": lambda: per_step(backend.models, on_rollout.chunk_size),
        "C_native_per_step": lambda: per_step_native(native),
        "C1_native_hot_models": lambda: per_step_native(native_hot),
        "D_backend": lambda: st.run_backend(backend, snap)[0],
        "D0_backend_on_rollout": lambda: st.run_backend(on_rollout, snap)[0],
    }
    rates: dict[str, list[float]] = {w: [] for w in ways}
    for _ in range(args.repeats):
        for w, run in ways.items():
            rates[w].append(run())
    pool.close()
    native.close()
    native_hot.close()
    backend.close()
    on_rollout.close()
    best = {w: round(max(v)) for w, v in rates.items()}
    ref = best["A_long_call"]
    print(json.dumps({"preset": args.preset, "envs": n, "threads": args.threads, "repeats": args.repeats,
                      "control_steps_per_window": k, "rollout_backend_chunk_size": on_rollout.chunk_size,
                      "model_bytes": int(backend.base_model.nbuffer),
                      "best_control_steps_per_s": best,
                      "ratio_to_A": {w: round(b / ref, 3) for w, b in best.items()},
                      "load_avg_1min": os.getloadavg()[0]}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
