"""scripts/gait_report.py's symmetry figures on hand-made recordings whose asymmetry is known."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from woi.assets import g1
from woi.envs.symmetry import Mirror

_SPEC = importlib.util.spec_from_file_location(
    "gait_report", Path(__file__).resolve().parents[1] / "scripts" / "gait_report.py")
gait_report = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(gait_report)


def _recording(q_mean: np.ndarray, mirror_sq: float) -> dict:
    steps, envs = 30, 2
    alive = np.ones((steps, envs), dtype=bool)
    alive[20:, 1] = False                                  # env 1 fell: its later steps do not count
    q = np.broadcast_to(q_mean, (steps, envs, len(q_mean))).copy()
    q[20:, 1] += 5.0
    return {"alive": alive, "q": q, "mirror_sq": np.full((steps, envs), mirror_sq),
            "action_sq": np.full((steps, envs), 2.0), "joint_names": list(g1.G1_LEG_JOINTS),
            "mirror": Mirror(g1.G1_LEG_JOINTS)}


def test_a_symmetric_walk_shows_no_gap_and_a_bent_right_knee_does():
    names = g1.G1_LEG_JOINTS
    q = np.zeros(len(names))
    q[names.index("left_hip_roll_joint")], q[names.index("right_hip_roll_joint")] = 0.1, -0.1   # mirror images
    out = gait_report.symmetry(_recording(q, 0.0), skip=5)
    assert out["mirror_discrepancy"] == 0.0
    assert all(v == 0.0 for v in out["leg_mean_angle_gap_rad"].values())
    q[names.index("right_knee_joint")] = 0.2
    out = gait_report.symmetry(_recording(q, 0.5), skip=5)
    assert out["mirror_discrepancy"] == 0.25
    assert out["leg_mean_angle_gap_rad"]["knee"] == -0.2 and out["leg_mean_angle_gap_rad"]["hip_roll"] == 0.0
    assert sorted(out["leg_mean_angle_gap_rad"]) == sorted(["hip_pitch", "hip_roll", "hip_yaw", "knee",
                                                            "ankle_pitch", "ankle_roll"])
