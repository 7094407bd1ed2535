"""Where the feet slip: E_slip measured at the foot site (what `woi eval` uses, the paper's "tangential
velocity of the contact foot") against the sliding speed at the contact points themselves (the foot's
velocity at each contact point, weighted by its normal force), for feet under increasing load.
A foot that rolls over its heel or toe moves at the site without sliding; a foot that slides under
load does both. Prints JSON.

  python scripts/slip_report.py src/woi/checkpoints/cpu_woi.pt --scenario mu=1.0 --episodes 2

Runs in the camera-free sim2sim loop (one MjData, `mujoco.mj_step`), in the policy's own physics by
default (`--physics full` for the full-fidelity model), with the oracle μ_pred.
"""

from __future__ import annotations

import argparse
import json

import mujoco
import numpy as np

from woi.assets import g1
from woi.deploy.sim2sim import PHYSICS, Sim2SimConfig, build_sim2sim

HEAVIER_LOADS_N = (50.0, 150.0)   # beside eval's contact threshold; the G1 weighs ≈ 350 N


def contact_point_speed(model: mujoco.MjModel, data: mujoco.MjData, body: int, site: int) -> tuple[float, float, float]:
    """(normal force, site xy speed, force-weighted xy speed of the contact points) of one foot."""
    v6, f6 = np.zeros(6), np.zeros(6)
    mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_SITE, site, v6, 0)   # world frame: rot, lin
    omega, v_site, p_site = v6[:3], v6[3:], data.site_xpos[site]
    force, weighted = 0.0, np.zeros(3)
    for i in range(data.ncon):   # a handful of contacts: the cpu scene's feet have a few points each
        c = data.contact[i]
        if body not in (model.geom_bodyid[c.geom1], model.geom_bodyid[c.geom2]):
            continue
        mujoco.mj_contactForce(model, data, i, f6)
        fn = abs(f6[0])                                     # the contact frame's normal component
        weighted += fn * (v_site + np.cross(omega, c.pos - p_site))
        force += fn
    point = float(np.linalg.norm(weighted[:2] / force)) if force > 0 else float("nan")
    return force, float(np.linalg.norm(v_site[:2])), point


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint")
    p.add_argument("--scenario", default="mu=1.0")
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--physics", choices=PHYSICS, default="policy")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    sim = build_sim2sim(args.checkpoint, Sim2SimConfig(scenario=args.scenario, episodes=args.episodes,
                                                       physics=args.physics, seed=args.seed), predictor="oracle")
    model = sim.robot.model
    feet = [(model.body(b).id, model.site(s).id) for b, s in zip(g1.FOOT_BODIES, g1.FOOT_SITES)]
    rows: list[tuple[float, float, float]] = []

    def on_tick(_out, s, _trace) -> None:
        rows.extend(contact_point_speed(s.robot.model, s.robot.data, body, site) for body, site in feet)

    survived = 0
    for ep in range(args.episodes):
        metrics, *_ = sim.run_episode(ep, on_tick=on_tick)
        survived += int(not metrics.fell[0])
    sim.close()
    a = np.array(rows)
    thresholds = sim.cfg.thresholds          # the evaluation's contact force and v_slip
    v_slip = thresholds.slip_speed_mps
    out = {"checkpoint": args.checkpoint, "scenario": args.scenario, "episodes": args.episodes,
           "physics": args.physics, "survived": survived, "v_slip_mps": v_slip, "by_load": {}}
    for load in (thresholds.contact_force_n, *HEAVIER_LOADS_N):
        c = a[:, 0] > load
        out["by_load"][f"F_n>{load:g}N"] = {
            "foot_steps": int(c.sum()),
            "E_slip_site_%": round(100 * float(np.mean(a[c, 1] > v_slip)), 1),
            "E_slip_contact_points_%": round(100 * float(np.mean(a[c, 2] > v_slip)), 1),
            "median_speed_site_mps": round(float(np.median(a[c, 1])), 3),
            "median_speed_contact_points_mps": round(float(np.median(a[c, 2])), 3),
        }
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
