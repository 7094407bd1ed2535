"""The Unitree G1 (29 DoF) robot: where its MJCF lives and the numbers that go with it.

The model itself comes from mjlab's asset zoo (`mjlab/asset_zoo/robots/unitree_g1/xmls/g1.xml`,
"g1_29dof_rev_1_0", 38 STL meshes). We locate the file through the installed package without
importing mjlab, whose import pulls in Warp and takes ~5 s.

Figures below are copied, with their source, from:
- mjlab 1.6.0 `g1_constants.py` — armature (reflected rotor inertia), effort limits, and its gains
  kp = armature·(2π·10 Hz)², kd = 2·ζ·armature·ω with ζ = 2.
- unitree_rl_gym `g1_config.py` (BSD-3-Clause) — the 12-DoF legs gains and default pose.
"""

from __future__ import annotations

import importlib.util
import math
import re
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

# Joint order of the MJCF, which is also the Unitree G1 29-DoF motor order of the LowCmd/LowState slots.
G1_JOINTS: tuple[str, ...] = (
    "left_hip_pitch_joint", "left_hip_roll_joint", "left_hip_yaw_joint",
    "left_knee_joint", "left_ankle_pitch_joint", "left_ankle_roll_joint",
    "right_hip_pitch_joint", "right_hip_roll_joint", "right_hip_yaw_joint",
    "right_knee_joint", "right_ankle_pitch_joint", "right_ankle_roll_joint",
    "waist_yaw_joint", "waist_roll_joint", "waist_pitch_joint",
    "left_shoulder_pitch_joint", "left_shoulder_roll_joint", "left_shoulder_yaw_joint",
    "left_elbow_joint", "left_wrist_roll_joint", "left_wrist_pitch_joint", "left_wrist_yaw_joint",
    "right_shoulder_pitch_joint", "right_shoulder_roll_joint", "right_shoulder_yaw_joint",
    "right_elbow_joint", "right_wrist_roll_joint", "right_wrist_pitch_joint", "right_wrist_yaw_joint",
)
G1_LEG_JOINTS: tuple[str, ...] = G1_JOINTS[:12]

FOOT_BODIES = ("left_ankle_roll_link", "right_ankle_roll_link")
FOOT_SITES = ("left_foot", "right_foot")
IMU_SITE = "imu_in_pelvis"
BASE_BODY = "pelvis"
TORSO_BODY = "torso_link"


def _reflected_inertia(rotor: tuple[float, float, float], gears: tuple[float, float, float]) -> float:
    """Reflected inertia of a two-stage planetary gearbox (as mjlab's helper computes it)."""
    r1, r2, r3 = rotor
    _, g2, g3 = gears
    return r1 * (g2 * g3) ** 2 + r2 * g3**2 + r3


# Motor families of the G1 (mjlab g1_constants.py, "Motor specs (from Unitree)").
ARMATURE = {
    "5020": _reflected_inertia((0.139e-4, 0.017e-4, 0.169e-4), (1, 1 + 46 / 18, 1 + 56 / 16)),
    "7520_14": _reflected_inertia((0.489e-4, 0.098e-4, 0.533e-4), (1, 4.5, 1 + 48 / 22)),
    "7520_22": _reflected_inertia((0.489e-4, 0.109e-4, 0.738e-4), (1, 4.5, 5)),
    "4010": _reflected_inertia((0.068e-4, 0.0, 0.0), (1, 5, 5)),
}
EFFORT = {"5020": 25.0, "7520_14": 88.0, "7520_22": 139.0, "4010": 5.0}

# Which motor drives each joint; "x2" = a parallel linkage of two 5020 motors (ankles, waist roll/pitch),
# treated by mjlab as twice the armature and effort of one 5020.
_JOINT_MOTOR = (
    (r".*_hip_pitch_joint|.*_hip_yaw_joint|waist_yaw_joint", "7520_14", 1),
    (r".*_hip_roll_joint|.*_knee_joint", "7520_22", 1),
    (r".*_ankle_(pitch|roll)_joint|waist_(pitch|roll)_joint", "5020", 2),
    (r".*_wrist_(pitch|yaw)_joint", "4010", 1),
    (r".*_(shoulder_.*|elbow|wrist_roll)_joint", "5020", 1),
)

_NATURAL_FREQ = 2.0 * math.pi * 10.0  # mjlab: 10 Hz
_DAMPING_RATIO = 2.0  # mjlab

# unitree_rl_gym g1_12dof: kp/kd by joint-name fragment.
_RL_GYM_GAINS = {"hip_yaw": (100.0, 2.0), "hip_roll": (100.0, 2.0), "hip_pitch": (100.0, 2.0),
                 "knee": (150.0, 4.0), "ankle": (40.0, 2.0)}


@dataclass(frozen=True)
class JointSpec:
    name: str
    armature: float
    effort_limit: float
    kp: float
    kd: float


def joint_spec(name: str, gains: str = "mjlab") -> JointSpec:
    """Armature, effort limit and PD gains of one joint. `gains` is "mjlab" or "unitree_rl_gym"
    (the latter only defines the 12 leg joints; other joints fall back to mjlab's gains)."""
    for pattern, motor, count in _JOINT_MOTOR:
        if re.fullmatch(pattern, name):
            armature = ARMATURE[motor] * count
            effort = EFFORT[motor] * count
            break
    else:
        raise KeyError(f"unknown G1 joint {name!r}")
    kp = armature * _NATURAL_FREQ**2
    kd = 2.0 * _DAMPING_RATIO * armature * _NATURAL_FREQ
    if gains == "unitree_rl_gym":
        for fragment, (kp_gym, kd_gym) in _RL_GYM_GAINS.items():
            if fragment in name:
                kp, kd = kp_gym, kd_gym
                break
    elif gains != "mjlab":
        raise ValueError(f"gains must be 'mjlab' or 'unitree_rl_gym', got {gains!r}")
    return JointSpec(name, armature, effort, kp, kd)


# Default standing poses (joint angles not listed are 0).
# unitree_rl_gym g1_12dof default pose (upper body at 0: its 12-DoF model has the arms fixed there).
DEFAULT_POSE_RL_GYM = {"hip_pitch": -0.1, "knee": 0.3, "ankle_pitch": -0.2}
# mjlab KNEES_BENT_KEYFRAME (used by mjlab's G1 velocity task).
DEFAULT_POSE_MJLAB = {"hip_pitch": -0.312, "knee": 0.669, "ankle_pitch": -0.363, "elbow": 0.6,
                      "left_shoulder_roll": 0.2, "right_shoulder_roll": -0.2, "shoulder_pitch": 0.2}


def default_angle(name: str, pose: dict[str, float]) -> float:
    """Angle of `name` in a pose given by name fragments (the most specific fragment wins)."""
    best, best_len = 0.0, -1
    for fragment, value in pose.items():
        if fragment in name and len(fragment) > best_len:
            best, best_len = value, len(fragment)
    return best


@lru_cache(maxsize=1)
def g1_xml_path() -> Path:
    """Path of the G1 MJCF shipped by the mjlab package (found without importing mjlab)."""
    spec = importlib.util.find_spec("mjlab")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError(
            "the G1 model comes from the mjlab package (pip install mjlab==1.6.0); it is not installed")
    path = Path(spec.submodule_search_locations[0]) / "asset_zoo/robots/unitree_g1/xmls/g1.xml"
    if not path.exists():
        raise FileNotFoundError(f"mjlab is installed but has no G1 model at {path}")
    return path
