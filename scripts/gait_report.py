"""Gait report of a policy on uniform μ: cadence, stance length, gait-clock agreement, how much a
planted foot moves, and how left/right symmetric the walk is. It explains E_slip: a foot counts as
slipping when it moves faster than v_slip while in contact, which a tapping gait does on any μ. Prints JSON.

Symmetry: `mirror_discrepancy` is the policy's mirror loss on its own states, mean (π(m(o)) − m(π(o)))²
over mean π(o)² (0: a symmetric policy); `leg_mean_angle_gap_rad` is, per leg joint, the left leg's mean
angle minus the mirrored right leg's (a limp shows as a gap in hip pitch and knee).

  python scripts/gait_report.py src/woi/checkpoints/cpu_woi.pt --mu 1.0 0.1
  python scripts/gait_report.py CKPT --mu 1.0 --impratio 10     # the same on an elliptic friction cone

Contact and slip follow `woi eval` (EvalThresholds: vertical foot force > 5 N, xy speed > 0.15 m/s).
The first `--skip` steps (the start from rest) are left out; runs cut by the window's ends are
counted in the contact shares but not in the stance and swing lengths.
"""

from __future__ import annotations

import argparse
import json

import mujoco
import numpy as np
import torch

from woi.envs.locomotion import LocomotionEnv
from woi.envs.symmetry import mirror_for
from woi.eval.config import EvalConfig, EvalThresholds
from woi.eval.metrics import contact_from_force
from woi.eval.runner import eval_env_config, use_scenario_field
from woi.eval.scenarios import Scenario
from woi.rl.policy import load_policy
from woi.rl.symmetry import augment


def runs_of(flags: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Starts and lengths of the True runs of a 1-D bool array that lie wholly inside it."""
    edges = np.diff(np.r_[0, flags.astype(int), 0])
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    inside = (starts > 0) & (ends < len(flags))
    return starts[inside], (ends - starts)[inside]


def record(policy, mu: float, envs: int, steps: int, impratio: float | None):
    env = LocomotionEnv(eval_env_config(policy.exp.env, EvalConfig(episodes=envs), envs))
    if impratio is not None:
        for model in env.sim.models:
            model.opt.cone, model.opt.impratio = mujoco.mjtCone.mjCONE_ELLIPTIC, impratio
    use_scenario_field(env, Scenario.uniform(mu))
    obs = env.reset_all()
    rec = {k: [] for k in ("force", "speed", "pos", "clock", "alive", "q", "mirror_sq", "action_sq")}
    mirror = mirror_for(tuple(env.sim.joint_names))
    alive = torch.ones(envs, dtype=torch.bool)
    with torch.no_grad():
        for _ in range(steps):
            actions = policy.act(augment(env, obs)[0])    # the states and their mirror images, in one batch
            actions, on_mirror = actions[:envs], actions[envs:]
            rec["mirror_sq"].append((on_mirror - mirror.actions(actions)).square().mean(dim=1).numpy())
            rec["action_sq"].append(actions.square().mean(dim=1).numpy())
            obs, _, dones, _ = env.step(actions)
            s = env.step_state
            rec["q"].append((s.joint_pos - env.default_joint_pos).numpy().copy())
            rec["force"].append(s.foot_force[..., 2].numpy().copy())
            rec["speed"].append(s.foot_vel[..., :2].norm(dim=-1).numpy().copy())
            rec["pos"].append(s.foot_pos[..., :2].numpy().copy())
            rec["clock"].append(env.clock_stance().numpy().copy())
            alive &= ~dones
            rec["alive"].append(alive.numpy().copy())
    env.close()
    return {**{k: np.stack(v) for k, v in rec.items()},   # (T, N, F), (T, N) or (T, N, J)
            "joint_names": list(env.sim.joint_names), "mirror": mirror}


def report(rec: dict, dt: float, skip: int, thresholds: EvalThresholds) -> dict:
    alive = rec["alive"][skip:, :, None]
    force, speed, pos, clock = (rec[k][skip:] for k in ("force", "speed", "pos", "clock"))
    contact = contact_from_force(force, thresholds) & alive
    considered = np.broadcast_to(alive, contact.shape)
    stance_len, swing_len, net, path = [], [], [], []
    for e in range(contact.shape[1]):
        steps_alive = int(alive[:, e, 0].sum())            # alive steps come first: stop at the fall
        for f in range(contact.shape[2]):
            c = contact[:steps_alive, e, f]
            starts, lengths = runs_of(c)
            stance_len += list(lengths)
            swing_len += list(runs_of(~c)[1])
            for t0, n in zip(starts, lengths):
                net.append(float(np.linalg.norm(pos[t0 + n - 1, e, f] - pos[t0, e, f])))
                path.append(float(speed[t0:t0 + n, e, f].sum() * dt))
    stance_len, swing_len = np.array(stance_len), np.array(swing_len)
    loaded = contact & (force > 200.0)

    def share(lo: int, hi: int) -> float:   # of all stance time, the part in stances of lo..hi steps
        inside = stance_len[(stance_len >= lo) & (stance_len <= hi)]
        return float(inside.sum() / stance_len.sum()) if stance_len.size else float("nan")

    return {
        "contact_share": float(contact.sum() / considered.sum()),
        "E_slip_%": float(100 * (contact & (speed > thresholds.slip_speed_mps)).sum() / max(contact.sum(), 1)),
        "clock_agreement": float(((contact == clock) & considered).sum() / considered.sum()),
        "contact_when_clock_stance": float((contact & clock).sum() / max((clock & considered).sum(), 1)),
        "contact_when_clock_swing": float((contact & ~clock).sum() / max((~clock & considered).sum(), 1)),
        "stance_median_s": float(np.median(stance_len) * dt) if stance_len.size else float("nan"),
        "swing_median_s": float(np.median(swing_len) * dt) if swing_len.size else float("nan"),
        "stance_time_share_by_length_steps": {"1-4": share(1, 4), "5-9": share(5, 9), "10-19": share(10, 19),
                                              "20+": share(20, 10**9)},
        "stance_foot_speed_median_mps": float(np.median(speed[contact])) if contact.any() else float("nan"),
        "loaded_foot_speed_median_mps": float(np.median(speed[loaded])) if loaded.any() else float("nan"),
        "net_travel_per_stance_median_m": float(np.median(net)) if net else float("nan"),
        "path_per_stance_median_m": float(np.median(path)) if path else float("nan"),
        "double_support_share": float((contact.all(axis=2) & alive[..., 0]).sum() / alive.sum()),
        "survived_share": float(rec["alive"][-1].mean()),
        **symmetry(rec, skip),
    }


def symmetry(rec: dict, skip: int) -> dict:
    alive = rec["alive"][skip:]
    q = rec["q"][skip:][alive]                                    # (alive steps, J)
    mean = torch.as_tensor(q.mean(axis=0))
    gap = (mean - rec["mirror"].actions(mean)).numpy()           # left minus mirrored right, and vice versa
    names = rec["joint_names"]
    legs = [i for i, n in enumerate(names) if n.startswith("left_") and ("hip" in n or "knee" in n or "ankle" in n)]
    return {
        "mirror_discrepancy": float(rec["mirror_sq"][skip:][alive].mean() / rec["action_sq"][skip:][alive].mean()),
        "leg_mean_angle_gap_rad": {names[i].removeprefix("left_").removesuffix("_joint"): round(float(gap[i]), 3)
                                   for i in legs},
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint")
    p.add_argument("--mu", type=float, nargs="+", default=[1.0])
    p.add_argument("--envs", type=int, default=8)
    p.add_argument("--steps", type=int, default=400, help="control steps per env (default 400 = 8 s)")
    p.add_argument("--skip", type=int, default=100, help="first steps left out (default 100)")
    p.add_argument("--impratio", type=float, default=None,
                   help="switch to an elliptic friction cone with this impratio (a contact-model check)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    args = p.parse_args(argv)
    if args.skip >= args.steps:
        p.error(f"--skip {args.skip} must be below --steps {args.steps}")
    torch.set_num_threads(args.threads)
    policy = load_policy(args.checkpoint)
    th = EvalConfig().thresholds
    out = {"checkpoint": args.checkpoint, "actor_sha256": policy.weights_sha256(), "method": policy.exp.method,
           "envs": args.envs, "steps": args.steps,
           "skip": args.skip, "impratio": args.impratio,
           "gait_clock": {"period_s": policy.exp.env.observations.gait_period_s,
                          "stance_fraction": policy.exp.env.observations.stance_fraction}}
    for mu in args.mu:
        rec = record(policy, mu, args.envs, args.steps, args.impratio)
        out[f"mu={mu}"] = report(rec, policy.exp.env.scene.control_dt, args.skip, th)
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
