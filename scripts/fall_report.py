"""Fall report of a policy on one scenario of the evaluation protocol: when its falls come, and what the
robot does in the second before one, against the episodes that survive. Prints JSON.

  python scripts/fall_report.py src/woi/checkpoints/cpu_woi.pt --scenario mu=0.1
  python scripts/fall_report.py CKPT --scenario 1.0->0.1 --episodes 200

For each lead time before a fall it gives the fallers' mean |roll|, |pitch|, |lateral velocity|,
forward velocity, |yaw rate|, the xy speed of the feet in contact, the feet in contact and the base
height; `survivors` gives the same over the survivors' steps after the start (`--skip`). A fall is
the env's termination (tilt or base height), as in `woi eval`; falls in the first `--skip` steps are
counted but left out of the lead-time means.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from woi.envs.geometry import quat_rotate_inverse
from woi.envs.locomotion import LocomotionEnv
from woi.envs.observations import GRAVITY
from woi.eval.config import EvalConfig
from woi.eval.metrics import contact_from_force
from woi.eval.runner import eval_env_config, use_scenario_field
from woi.eval.scenarios import parse_scenario
from woi.rl.policy import load_policy

SIGNALS = ("abs_roll_rad", "abs_pitch_rad", "abs_lateral_vel_mps", "forward_vel_mps", "abs_yaw_rate_radps",
           "stance_foot_speed_mps", "feet_in_contact", "base_height_m")
LEADS_S = (1.0, 0.5, 0.2, 0.1, 0.02)


def record(policy, scenario: str, episodes: int, nthread: int | None) -> tuple[dict, np.ndarray]:
    """The signals (T, N) of `episodes` parallel episodes, and each one's fall step (-1: survived)."""
    cfg = EvalConfig(episodes=episodes)
    env = LocomotionEnv(eval_env_config(policy.exp.env, cfg, episodes, nthread))
    use_scenario_field(env, parse_scenario(scenario))
    obs = env.reset_all()
    rec = {k: [] for k in SIGNALS}
    fall = np.full(episodes, -1)
    alive = np.ones(episodes, dtype=bool)
    with torch.inference_mode():
        for t in range(cfg.thresholds.episode_steps):
            obs, _, dones, _ = env.step(policy.act(obs))
            s = env.step_state
            g = quat_rotate_inverse(s.base_quat, GRAVITY.expand(episodes, 3)).numpy()   # gravity in the base frame
            contact = contact_from_force(s.foot_force[..., 2].numpy(), cfg.thresholds)
            speed = s.foot_vel[..., :2].norm(dim=-1).numpy()
            n_contact = contact.sum(axis=1)
            rec["abs_roll_rad"].append(np.abs(np.arctan2(g[:, 1], -g[:, 2])))
            rec["abs_pitch_rad"].append(np.abs(np.arctan2(-g[:, 0], -g[:, 2])))
            rec["abs_lateral_vel_mps"].append(np.abs(s.base_lin_vel[:, 1].numpy()))
            rec["forward_vel_mps"].append(s.base_lin_vel[:, 0].numpy().copy())
            rec["abs_yaw_rate_radps"].append(np.abs(s.base_ang_vel[:, 2].numpy()))
            rec["stance_foot_speed_mps"].append(np.where(n_contact > 0, (speed * contact).sum(axis=1)
                                                         / np.maximum(n_contact, 1), np.nan))
            rec["feet_in_contact"].append(n_contact.astype(float))
            rec["base_height_m"].append(s.base_pos[:, 2].numpy().copy())
            fell = env.step_terminated.numpy() & alive
            fall[fell] = t
            alive &= ~dones.numpy()
    env.close()
    return {k: np.stack(v) for k, v in rec.items()}, fall


def report(rec: dict, fall: np.ndarray, dt: float, skip: int) -> dict:
    steps = next(iter(rec.values())).shape[0]
    fallen = np.flatnonzero(fall >= 0)
    late = np.flatnonzero(fall >= skip)          # the falls the means look at
    out = {"episodes": int(fall.size), "falls": int(fallen.size),
           "fall_time_s_quantiles_10_50_90": (np.percentile(fall[fallen], [10, 50, 90]) * dt).round(2).tolist()
           if fallen.size else None,
           "falls_per_2s": np.histogram(fall[fallen] * dt, bins=np.arange(0, steps * dt + 2, 2))[0].tolist()}
    before = {}
    for lead in LEADS_S:
        k = int(round(lead / dt))
        idx = late[fall[late] >= k]
        before[f"{lead:g}s"] = {s: float(np.nanmean(rec[s][fall[idx] - k, idx])) if idx.size else None
                                for s in SIGNALS}
    out["fallers_before_the_fall"] = before
    survivors = fall < 0
    out["survivors"] = ({s: float(np.nanmean(rec[s][skip:, survivors])) for s in SIGNALS}
                        if survivors.any() else None)
    if late.size:
        roll, pitch = rec["abs_roll_rad"][fall[late], late], rec["abs_pitch_rad"][fall[late], late]
        out["last_step_tilt"] = {"roll_dominant": int((roll > pitch).sum()),
                                 "pitch_dominant": int((roll <= pitch).sum())}
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint")
    p.add_argument("--scenario", default="mu=0.1", help="one scenario, as woi eval takes it (default mu=0.1)")
    p.add_argument("--episodes", type=int, default=100, help="episodes, all in parallel (default 100)")
    p.add_argument("--skip", type=int, default=50, help="first steps left out of the means (default 50)")
    p.add_argument("--threads", type=int, default=1, help="torch and MuJoCo threads (default 1)")
    args = p.parse_args(argv)
    if args.episodes < 1 or args.threads < 1:
        p.error(f"--episodes ({args.episodes}) and --threads ({args.threads}) must be >= 1")
    parse_scenario(args.scenario)                     # a bad scenario fails before any simulation
    torch.set_num_threads(args.threads)
    policy = load_policy(args.checkpoint)
    rec, fall = record(policy, args.scenario, args.episodes, args.threads)
    out = {"checkpoint": args.checkpoint, "method": policy.exp.method, "scenario": args.scenario,
           **report(rec, fall, policy.exp.env.scene.control_dt, args.skip)}
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
