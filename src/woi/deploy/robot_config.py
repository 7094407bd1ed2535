"""What the real G1 is, seen from the deployment side, and the plain data that crosses its interface.

`G1RobotConfig` holds, per joint in **Unitree's motor order** (the slot order of the hg
LowCmd_/LowState_ messages, which is also the joint order of mjlab's G1 MJCF): joint names, position
limits, effort limits, PD gains and the default standing pose. Sources:

- joint names and motor order: `woi.assets.g1.G1_JOINTS` (mjlab's `g1.xml`, "g1_29dof_rev_1_0");
- position limits: read from that MJCF with mujoco (`jnt_range`), never retyped;
- effort limits and gains: `woi.assets.g1.joint_spec`, i.e. mjlab 1.6.0 `g1_constants.py`
  (kp = armature·(2π·10 Hz)², kd = 2·2·armature·ω) for waist and arms, and unitree_rl_gym's
  g1_12dof gains for the legs (hip 100/2, knee 150/4, ankle 40/2) when `gains="unitree_rl_gym"`;
- default pose: unitree_rl_gym (hip_pitch −0.1, knee 0.3, ankle_pitch −0.2) or mjlab's knees-bent
  keyframe.

`RobotState` and `JointCommand` are the SDK-free arrays every robot interface (the DDS bridge, a
simulator) produces and consumes, so the safety layer and the runtime loop never see a DDS message.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from woi.assets import g1

# The hg LowCmd_/LowState_ messages have 35 motor slots; the 29-DoF G1 uses the first 29.
HG_MOTOR_SLOTS = 35

_POSES = {"unitree_rl_gym": g1.DEFAULT_POSE_RL_GYM, "mjlab": g1.DEFAULT_POSE_MJLAB}


def _array(values, name: str, n: int) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {arr.shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class G1RobotConfig:
    """Per-joint description of the G1, all arrays in motor order (read-only numpy arrays)."""

    joint_names: tuple[str, ...]
    q_min: np.ndarray          # rad, MJCF jnt_range lower bound
    q_max: np.ndarray          # rad, MJCF jnt_range upper bound
    effort_limit: np.ndarray   # N·m, mjlab g1_constants (ElectricActuator.effort_limit)
    kp: np.ndarray             # N·m/rad
    kd: np.ndarray             # N·m·s/rad
    default_q: np.ndarray      # rad, standing pose the start sequence ramps to
    gains_source: str = "unitree_rl_gym"
    pose_source: str = "unitree_rl_gym"
    control_dt: float = 0.02   # s, 50 Hz policy rate (unitree_rl_gym deploy: 0.02 s)
    motor_slots: int = HG_MOTOR_SLOTS

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        if n == 0 or n > self.motor_slots:
            raise ValueError(f"need 1..{self.motor_slots} joints, got {n}")
        for name in ("q_min", "q_max", "effort_limit", "kp", "kd", "default_q"):
            object.__setattr__(self, name, _array(getattr(self, name), name, n))
        if np.any(self.q_min >= self.q_max):
            bad = [self.joint_names[i] for i in np.flatnonzero(self.q_min >= self.q_max)]
            raise ValueError(f"q_min must be < q_max; not so for {bad}")
        if np.any(self.effort_limit <= 0) or np.any(self.kp < 0) or np.any(self.kd < 0):
            raise ValueError("effort limits must be > 0 and gains >= 0")
        outside = (self.default_q < self.q_min) | (self.default_q > self.q_max)
        if np.any(outside):
            bad = [self.joint_names[i] for i in np.flatnonzero(outside)]
            raise ValueError(f"default pose is outside the joint limits for {bad}")
        if self.control_dt <= 0:
            raise ValueError(f"control_dt must be > 0, got {self.control_dt}")

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    def index(self, names) -> np.ndarray:
        """Motor indices of joint `names` (e.g. the policy's actuated subset)."""
        lookup = {n: i for i, n in enumerate(self.joint_names)}
        missing = [n for n in names if n not in lookup]
        if missing:
            raise KeyError(f"unknown G1 joints {missing}")
        return np.array([lookup[n] for n in names], dtype=np.int64)


@lru_cache(maxsize=4)
def mjcf_joint_limits(xml_path: str | None = None) -> dict[str, tuple[float, float]]:
    """(lower, upper) of every limited hinge joint of the G1 MJCF, read with mujoco."""
    import mujoco

    path = Path(xml_path) if xml_path is not None else g1.g1_xml_path()
    model = mujoco.MjModel.from_xml_path(str(path))
    limits = {}
    for j in range(model.njnt):
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE and model.jnt_limited[j]:
            lo, hi = model.jnt_range[j]
            limits[model.joint(j).name] = (float(lo), float(hi))
    return limits


def g1_robot_config(gains: str = "unitree_rl_gym", pose: str = "unitree_rl_gym",
                    xml_path: str | None = None, control_dt: float = 0.02) -> G1RobotConfig:
    """The 29-DoF G1 in motor order. `gains`: "unitree_rl_gym" (legs as unitree_rl_gym, the rest as
    mjlab) or "mjlab" (all as mjlab); `pose`: "unitree_rl_gym" or "mjlab"."""
    if pose not in _POSES:
        raise ValueError(f"pose must be one of {sorted(_POSES)}, got {pose!r}")
    names = g1.G1_JOINTS
    limits = mjcf_joint_limits(xml_path)
    missing = [n for n in names if n not in limits]
    if missing:
        raise ValueError(f"the MJCF has no limited hinge joints named {missing}")
    specs = [g1.joint_spec(n, gains=gains) for n in names]
    return G1RobotConfig(
        joint_names=tuple(names),
        q_min=[limits[n][0] for n in names],
        q_max=[limits[n][1] for n in names],
        effort_limit=[s.effort_limit for s in specs],
        kp=[s.kp for s in specs],
        kd=[s.kd for s in specs],
        default_q=[g1.default_angle(n, _POSES[pose]) for n in names],
        gains_source=gains,
        pose_source=pose,
        control_dt=control_dt,
    )


@dataclass
class RobotState:
    """One low-level state sample, in motor order.

    `stamp` is when the sample was received, on the clock of whoever produced it (the bridge's
    injectable clock); the watchdog compares it with the same clock's "now".
    """

    q: np.ndarray              # (n,) rad
    dq: np.ndarray             # (n,) rad/s
    tau_est: np.ndarray        # (n,) N·m, the motors' torque estimate
    quat: np.ndarray           # (4,) IMU orientation (w, x, y, z), world ← body
    gyro: np.ndarray           # (3,) rad/s, body frame
    acc: np.ndarray = field(default_factory=lambda: np.zeros(3))  # (3,) m/s², body frame
    mode_machine: int = 0      # robot type/mode byte; must be echoed in LowCmd_
    tick: int = 0              # the robot's counter (ms on the G1)
    stamp: float = 0.0         # s, receive time

    def projected_gravity(self) -> np.ndarray:
        """Unit gravity direction in the body frame (the policy observation; (0, 0, −1) upright)."""
        w, x, y, z = self.quat
        # Third row of R(q) (world z-axis in the body frame), negated.
        return -np.array([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)])


@dataclass
class JointCommand:
    """Per-motor PD command, in motor order: tau = tau_ff + kp·(q − q_meas) + kd·(dq − dq_meas)."""

    q: np.ndarray
    dq: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    tau: np.ndarray

    @classmethod
    def pd(cls, q, kp, kd, dq=None, tau=None) -> JointCommand:
        q = np.asarray(q, dtype=np.float64)
        zeros = np.zeros_like(q)
        return cls(q=q.copy(), dq=zeros.copy() if dq is None else np.asarray(dq, float).copy(),
                   kp=np.broadcast_to(np.asarray(kp, float), q.shape).copy(),
                   kd=np.broadcast_to(np.asarray(kd, float), q.shape).copy(),
                   tau=zeros.copy() if tau is None else np.asarray(tau, float).copy())

    @classmethod
    def damping(cls, n: int, kd: float) -> JointCommand:
        """kp = 0, a pure velocity damper: the robot sags slowly instead of going limp or stiff."""
        z = np.zeros(n)
        return cls(q=z.copy(), dq=z.copy(), kp=z.copy(), kd=np.full(n, float(kd)), tau=z.copy())

    @classmethod
    def zero_torque(cls, n: int) -> JointCommand:
        z = np.zeros(n)
        return cls(q=z.copy(), dq=z.copy(), kp=z.copy(), kd=z.copy(), tau=z.copy())

    def copy(self) -> JointCommand:
        return JointCommand(self.q.copy(), self.dq.copy(), self.kp.copy(), self.kd.copy(),
                            self.tau.copy())
