"""Training throughput: env steps/s of PPO training (collection + update) next to the bare env's rate,
measured in the same run on the same preset, with the split between collection and update.

    python benchmarks/train_throughput.py [--preset cpu] [--method woi] [--iterations 3]
        [--set train.ppo.num_learning_epochs=3 ...]   # the same overrides as `woi train --set`

    python benchmarks/train_throughput.py --reference-method legged_gym   # and an MLP policy, same run
    python benchmarks/train_throughput.py --preset paper --reference-preset cpu   # 29 DoF against the cpu robot

Prints JSON; `ratio` = training steps/s ÷ bare env steps/s (target ≥ 0.6 on the cpu preset), the bare env stepped
for a rollout's worth of steps after each training iteration, so that the machine's drift reaches both. Beside it, the
same figures per CPU-second of the process (all threads, MuJoCo's pool included): how busy the cores were in
each phase, and `ratio_if_no_core_idled`, the ratio training would reach if it kept every core busy all the
time (its CPU work spread perfectly over the cores). That bound is what no overlap or scheduling can pass:
only less work per env step can. `--reference-method` measures a second method after the first, with the same
preset, overrides and iterations, and prints its figures under `reference`: how much of the gap to the target is the
policy network's (the LeggedGym-style MLP policy on the same trainer) rather than the training code's.
`--reference-preset` does the same with a second preset (and the first method, unless `--reference-method` names
another): what a robot's physics costs training, e.g. the 29-DoF `paper` preset against `cpu`.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import tempfile
import time

import torch

from woi.configs.presets import experiment
from woi.rl.cli import apply_overrides
from woi.rl.trainer import Trainer
from woi.utils.threads import all_cores, torch_threads


def step_bare_env(env, steps: int) -> tuple[float, float]:
    """(wall s, CPU s) of `steps` env steps with small random actions: the env with no policy or update."""
    actions = torch.zeros(env.num_envs, env.num_actions)
    with torch.inference_mode(), torch_threads(1):
        t, c = time.perf_counter(), time.process_time()
        for _ in range(steps):
            env.step(actions + 0.05 * torch.randn_like(actions))
        return time.perf_counter() - t, time.process_time() - c


def measure(preset: str, method: str, overrides: list[str], num_envs: int | None, iterations: int) -> dict:
    """Train `iterations` PPO iterations after a warm-up one, each followed by as many bare env steps."""
    exp = experiment(preset, method)
    apply_overrides(exp, overrides)
    if num_envs:
        exp.env.num_envs = num_envs
    with tempfile.TemporaryDirectory() as tmp:
        with contextlib.redirect_stdout(sys.stderr):         # rsl_rl prints the models: keep stdout JSON
            trainer = Trainer(exp, tmp, quiet=True)
        trainer.learn(1)                                     # warm-up iteration (allocations, first resets)
        # Each training iteration is followed by a rollout's worth of bare env steps, from the state training left:
        # the machine's speed drifts by tens of percent within a minute here, and interleaving puts the same drift
        # in both rates (WoI's ratio read 0.455-0.467 over four runs so, against 0.373-0.458 measured after).
        history, bare_wall, bare_cpu = [], 0.0, 0.0
        for _ in range(iterations):
            history += trainer.learn(1)[-1:]         # learn returns the whole run's history
            wall, cpu = step_bare_env(trainer.env, exp.train.num_steps_per_env)
            bare_wall, bare_cpu = bare_wall + wall, bare_cpu + cpu
    steps_per_iteration = exp.train.num_steps_per_env * exp.env.num_envs
    steps = steps_per_iteration * iterations                # trained, and stepped bare, alike
    env_rate, env_cpu_rate = steps / bare_wall, steps / bare_cpu
    cores = all_cores()
    collect = sum(r["collect_s"] for r in history)
    update = sum(r["update_s"] for r in history)
    collect_cpu = sum(r["collect_cpu_s"] for r in history)
    update_cpu = sum(r["update_cpu_s"] for r in history)
    train_rate = steps / (collect + update)
    train_cpu_rate = steps / (collect_cpu + update_cpu)
    return {
        "preset": preset, "method": method, "num_envs": exp.env.num_envs, "overrides": overrides,
        "learning_epochs": exp.train.ppo.num_learning_epochs, "mini_batches": exp.train.ppo.num_mini_batches,
        "steps_per_iteration": steps_per_iteration,
        "train_env_steps_per_s": round(train_rate, 1),
        "collection_env_steps_per_s": round(steps / collect, 1),
        "bare_env_steps_per_s": round(env_rate, 1),
        "ratio": round(train_rate / env_rate, 3),
        "collection_s_per_iteration": round(collect / len(history), 3),
        "update_s_per_iteration": round(update / len(history), 3),
        "update_fraction": round(update / (collect + update), 3),
        "cores": cores,
        "collection_core_use": round(collect_cpu / (collect * cores), 3),   # 1.0: every core busy throughout
        "update_core_use": round(update_cpu / (update * cores), 3),
        "bare_env_core_use": round(env_rate / (env_cpu_rate * cores), 3),
        "cpu_time_ratio": round(train_cpu_rate / env_cpu_rate, 3),
        # training's CPU work spread over every core with no idle time, against the bare env as measured
        "ratio_if_no_core_idled": round(train_cpu_rate * cores / env_rate, 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--method", default="woi")
    ap.add_argument("--reference-method", default=None, metavar="METHOD",
                    help="also measure this method (e.g. legged_gym) in the same run, after the first")
    ap.add_argument("--reference-preset", default=None, metavar="PRESET",
                    help="also measure this preset (e.g. cpu) in the same run, after the first")
    ap.add_argument("--num-envs", type=int, default=None)
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--set", nargs="+", default=[], metavar="PATH=VALUE", help="config overrides, as woi train")
    args = ap.parse_args()
    result = measure(args.preset, args.method, args.set, args.num_envs, args.iterations)
    if args.reference_method or args.reference_preset:
        ref = measure(args.reference_preset or args.preset, args.reference_method or args.method, args.set,
                      args.num_envs, args.iterations)
        result["reference"] = {k: ref[k] for k in ("preset", "method", "num_envs", "train_env_steps_per_s",
                                                   "bare_env_steps_per_s", "ratio",
                                                   "collection_s_per_iteration", "update_s_per_iteration",
                                                   "ratio_if_no_core_idled")}
        result["train_rate_vs_reference"] = round(result["train_env_steps_per_s"] / ref["train_env_steps_per_s"], 3)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
