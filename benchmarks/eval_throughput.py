"""Evaluation throughput: episodes/s of the scenario suite (policy inference + env + recording +
metrics) next to the bare env's rate (the same eval env stepped with zero actions), in the same run.

    python benchmarks/eval_throughput.py [--checkpoint CKPT] [--episodes 20] [--num-envs 20]

Prints JSON; `ratio` = suite env-steps/s ÷ bare env-steps/s (1.0 = evaluation costs nothing on top
of the physics). Without --checkpoint, the shipped policy is used.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from woi.envs.locomotion import LocomotionEnv
from woi.eval.config import EvalConfig
from woi.eval.runner import eval_env_config, evaluate_policy
from woi.rl.checkpoint import SHIPPED_POLICY
from woi.rl.policy import load_policy
from woi.utils.threads import torch_threads


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--checkpoint", default=str(SHIPPED_POLICY))
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--num-envs", type=int, default=20)
    ap.add_argument("--scenarios", nargs="+", default=["mu=1.0", "1.0->0.1"])
    args = ap.parse_args()
    torch.set_num_threads(1)
    policy = load_policy(args.checkpoint)
    cfg = EvalConfig(episodes=args.episodes, scenarios=tuple(args.scenarios))
    steps = cfg.thresholds.episode_steps

    t = time.perf_counter()
    evaluate_policy(policy, cfg, num_envs=args.num_envs, show_progress=False)
    suite_s = time.perf_counter() - t
    episodes = args.episodes * len(cfg.scenarios)

    env = LocomotionEnv(eval_env_config(policy.exp.env, cfg, min(args.num_envs, args.episodes)))
    actions = torch.zeros(env.num_envs, env.num_actions)
    bare_steps = 200
    with torch.inference_mode(), torch_threads(1):
        t = time.perf_counter()
        for _ in range(bare_steps):
            env.step(actions)
        bare_rate = bare_steps * env.num_envs / (time.perf_counter() - t)
    suite_rate = episodes * steps / suite_s
    print(json.dumps({
        "checkpoint": args.checkpoint, "method": policy.exp.method, "num_envs": env.num_envs,
        "episodes": episodes, "suite_seconds": round(suite_s, 2),
        "episodes_per_s": round(episodes / suite_s, 3),
        "suite_env_steps_per_s": round(suite_rate, 1), "bare_env_steps_per_s": round(bare_rate, 1),
        "ratio": round(suite_rate / bare_rate, 3),
    }, indent=2))


if __name__ == "__main__":
    main()
