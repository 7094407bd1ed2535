"""Camera-in-the-loop sim2sim: the deployment runtime drives one native MuJoCo G1 while its head
camera, rendered offscreen over friction tiles textured per surface, feeds the 1 Hz predictor.

Why a separate simulator from training: training steps 256 model copies through `mujoco.rollout`
on a reduced collision model; deployment code must not depend on that. Here one MjModel/MjData is
stepped with `mujoco.mj_step` (the control step holds the PD targets for `decimation` substeps),
and the robot is seen only through what a real G1 gives the runtime: joint states, IMU, a camera.

Physics (`Sim2SimConfig.physics`):
- "policy": the policy's own scene (for the cpu preset: feet-only collision, dt 0.01 × 2) — the
  same MjModel as training, so a trajectory matches the training backend step for step;
- "full": the full-fidelity model as a sim2sim check — the same actuated joints, gains and
  default pose, but mjlab's full collision model with self-collision and dt 0.005 × 4 (the paper
  preset's physics), built with `scene.with_overrides`.

The floor: each tile keeps the scenario's exact μ for the physics and is *painted* with the
surface of the project's surface table whose nominal μ is nearest (1.0 → ceramic floor, 0.1 →
icy), with the procedural textures and materials the synthetic predictor dataset was rendered with
(`woi.data.synthetic.SurfaceLooks`), so the `cnn` predictor sees the kind of images it was
trained on. The robot's own body is hidden from the head camera by default: the dataset was
rendered without it (`Sim2SimConfig.camera_hides_robot`).

Time: by default the simulation is the clock (free-running, faster than real time): the camera
renders and the predictor service runs one synchronous cycle every `predictor_period_s` of
simulated time. With `realtime=True` the loop is held at the policy's rate on the wall clock by
`FixedRateLoop` and the predictor service runs in its background thread at 1 Hz on the newest
frame, as on the robot.

Predictors: `cnn` (the shipped image model) or `oracle` — the ground truth μ of the tile
0.5–1.0 m ahead of the base (the training oracle's lookahead, drawn per episode) with the noise
the policy was trained with (bias, Gaussian noise, dropout), through perception's
`GroundTruthPredictor`, so both go through the same service (the oracle's frames are blank: it renders
nothing, so it runs without OpenGL).
"""

from __future__ import annotations

import math
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace

import numpy as np
import torch

# isort: split
from woi.sim.render import Renderer, VideoWriter, overlay, side_by_side  # sets MUJOCO_GL before mujoco is imported

# isort: split

import mujoco  # noqa: E402

from woi.assets import g1, scene  # noqa: E402
from woi.assets.scene import SceneConfig  # noqa: E402
from woi.data.surfaces import SURFACES  # noqa: E402
from woi.data.synthetic import SurfaceLooks, SynthConfig  # noqa: E402
from woi.deploy.rate import RateConfig  # noqa: E402
from woi.deploy.runtime import ControlLoop, PolicyRuntime, RuntimeSpec, StepOutput  # noqa: E402
from woi.envs import observations as ob  # noqa: E402
from woi.envs.governor import SpeedGovernor  # noqa: E402
from woi.eval.config import EvalThresholds  # noqa: E402
from woi.eval.metrics import EpisodeMetrics, EpisodeRecorder, episode_metrics, tilt_from_projected_gravity  # noqa: E402
from woi.eval.runner import EVAL_DOMAIN_RAND  # noqa: E402
from woi.eval.scenarios import Scenario, parse_scenario  # noqa: E402
from woi.perception.base import CPU_IMAGE_BACKENDS  # noqa: E402
from woi.perception.service import FrictionService, LatestFrame, ServiceConfig  # noqa: E402
from woi.sim.base import SimState  # noqa: E402
from woi.sim.layout import ModelLayout  # noqa: E402

PHYSICS = ("policy", "full")
IMAGE_PREDICTORS = CPU_IMAGE_BACKENDS   # read the head camera; the oracle reads the true μ ahead
PREDICTORS = (*IMAGE_PREDICTORS, "oracle")

# Floors like the paper's real-world tests (§4.3), with the surface table's nominal μ so that each
# segment is painted as that surface: a tile floor, and patches of ice and of snow 1–3 m ahead. (The
# paper's wooden floor with a watered half has no "wet wood" look in the texture set, so it is not
# offered: any texture we picked would tell the predictor the wrong thing.)
REAL_WORLD_SCENES = {
    "tile_floor": Scenario("tile_floor", (0.97,)),
    "ice_patch": Scenario("ice_patch", (0.97, 0.10, 0.97), (1.0, 3.0)),
    "snow_patch": Scenario("snow_patch", (0.74, 0.22, 0.74), (1.0, 3.0)),
}


def scenario_named(name: str) -> Scenario:
    """A real-world scene by name, or any `woi eval` scenario ('mu=0.3', '1.0->0.1', ...)."""
    return REAL_WORLD_SCENES[name] if name in REAL_WORLD_SCENES else parse_scenario(name)


def full_fidelity(cfg: SceneConfig) -> SceneConfig:
    """`cfg` with mjlab's full collision model, self-collision, all foot capsules and dt 0.005 × 4
    (the paper preset's physics); actuated joints, gains and pose unchanged."""
    return scene.with_overrides(cfg, collision="full", self_collision=True, foot_capsules=(1, 2, 3, 4, 5, 6, 7),
                                timestep=0.005, decimation=4)


def surface_for_mu(mu: float) -> str:
    """The surface of the table whose nominal μ is nearest to `mu` (ties: the first listed)."""
    return min(SURFACES, key=lambda s: abs(s.mu - float(mu))).name


@dataclass(frozen=True)
class Sim2SimConfig:
    scenario: str = "1.0->0.1"
    episodes: int = 20
    physics: str = "full"
    command: tuple[float, float, float] = (1.0, 0.0, 0.0)    # paper §4: 1.0 m/s ahead
    predictor_period_s: float = 1.0                         # the paper's 1 Hz
    camera_size: int = 96                                   # the cnn predictor's input size
    camera_hides_robot: bool = True
    camera_hz: float = 10.0                                 # realtime mode: frames put in the mailbox
    texture_size: int = 256
    texture_seam_free: bool = False                         # round texture repeats to whole copies per tile
    truth_lookahead_m: float = 0.75                         # where μ_pred is scored: mid training lookahead
    sensor_noise: bool = True                               # the noise the policy trained with
    realtime: bool = False
    stop_on_fall: bool = True                               # end an episode at its first fall
    governor: SpeedGovernor | None = None   # friction-aware speed limit on the command (None: off)
    seed: int = 0
    thresholds: EvalThresholds = field(default_factory=EvalThresholds)

    def __post_init__(self) -> None:
        if self.physics not in PHYSICS:
            raise ValueError(f"Sim2SimConfig.physics must be one of {PHYSICS}, got {self.physics!r}")
        if self.episodes < 1:
            raise ValueError(f"Sim2SimConfig.episodes must be >= 1, got {self.episodes}")
        if not self.predictor_period_s > 0 or not self.camera_hz > 0:
            raise ValueError(f"predictor_period_s and camera_hz must be > 0, got {self.predictor_period_s}, "
                             f"{self.camera_hz}")
        if self.camera_size < 16:
            raise ValueError(f"Sim2SimConfig.camera_size must be >= 16, got {self.camera_size}")
        scenario_named(self.scenario)   # fail early on a bad name

    @property
    def episode_steps(self) -> int:
        return self.thresholds.episode_steps


# ---------------------------------------------------------------------------------- the simulator
class SimRobot:
    """One G1 in one MjModel: textured friction tiles, head camera, PD targets in, SimState out.

    `read()` returns the state as the training backend defines it (`woi.sim.mujoco_cpu`): base
    pose and velocities from qpos/qvel, angular velocity in the body frame, τ = the PD law at this
    state clipped at the effort limit, τ_dof the unclipped law, feet from the scene's sensors."""

    def __init__(self, cfg: SceneConfig, camera_size: int = 96, texture_size: int = 256,
                 tracking_size: tuple[int, int] | None = None, sensor_noise: dict | None = None,
                 camera_hides_robot: bool = True, seed: int = 0):
        self.cfg = cfg
        spec = scene.build_spec(cfg, visual=True)
        self.looks = SurfaceLooks(spec, texture_size)
        # A sun whose direction and strength are drawn per episode (set_lighting), as the dataset's.
        spec.worldbody.add_light(name="woi_sim_sun", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
                                 dir=[0.3, 0.2, -1.0], diffuse=[0.7, 0.7, 0.7], specular=[0.3, 0.3, 0.3],
                                 castshadow=False)
        m = spec.compile()
        for name, angle in zip(cfg.actuated_joints, cfg.default_joint_pos()):   # as scene.build_model
            m.qpos0[m.joint(name).qposadr[0]] = angle
        self.model, self.data = m, mujoco.MjData(m)
        self.sun = m.light("woi_sim_sun").id
        self.looks.bind(m)
        # The training backends' layout of this model (joint addresses, sensor slices, tiles, gains).
        lay = self.layout = ModelLayout.of(m, cfg)
        self.joint_names = lay.joint_names
        self.qpos_adr, self.qvel_adr = lay.qpos_adr, lay.qvel_adr
        self.tile_ids = lay.tile_ids
        self.tile_edges = cfg.tiles.boundaries()
        self.kp, self.kd, self.effort_limit = lay.nominal_kp, lay.nominal_kd, lay.effort_limit
        self._foot_force, self._foot_pos, self._foot_vel = lay.foot_force, lay.foot_pos, lay.foot_vel
        self._bad_contact = list(lay.bad_contact)
        self.sensor_noise = sensor_noise
        self.gen = torch.Generator().manual_seed(seed)
        self.targets = cfg.default_joint_pos().copy()
        self.tile_mu = np.full(len(self.tile_ids), cfg.tiles.default_mu)
        self.tile_surface = [surface_for_mu(cfg.tiles.default_mu)] * len(self.tile_ids)

        tiles = set(self.tile_ids.tolist())
        self._robot_geoms = np.array([g for g in range(m.ngeom) if g not in tiles])
        self.camera_hides_robot = camera_hides_robot
        self.head_cam = m.camera(scene.HEAD_CAMERA).id
        self.camera_size, self.tracking_size = camera_size, tracking_size
        # Renderers are (re)made after the floor is painted: a new GL context uploads every texture,
        # which avoids re-uploading into whichever of two contexts happens to be current.
        self.head: Renderer | None = None
        self.tracking: Renderer | None = None
        self.track_cam = mujoco.MjvCamera()
        self.track_cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        self.track_cam.trackbodyid = m.body(g1.BASE_BODY).id
        self.track_cam.distance, self.track_cam.elevation, self.track_cam.azimuth = 3.2, -18.0, 120.0
        self.reset()

    # -------------------------------------------------------------------------------- world
    def set_floor(self, tile_mu: np.ndarray, tex_seed: int, seam_free: bool = False) -> None:
        """Give every tile its μ and paint it with the nearest surface (textures drawn from tex_seed)."""
        tile_mu = np.asarray(tile_mu, dtype=np.float64).reshape(-1)
        if tile_mu.shape != (len(self.tile_ids),) or not np.all(np.isfinite(tile_mu)) or np.any(tile_mu < 0):
            raise ValueError(f"tile_mu must be {len(self.tile_ids)} finite values >= 0, got shape {tile_mu.shape}")
        surfaces = [surface_for_mu(mu) for mu in tile_mu]
        for k, name in enumerate(dict.fromkeys(surfaces)):
            self.looks.paint(name, tex_seed + 7919 * k, None, tile_length=self.cfg.tiles.length if seam_free else None)
        self._close_renderers()
        self.looks.assign(self.tile_ids, surfaces)
        self.model.geom_friction[self.tile_ids, 0] = tile_mu    # physics: the scenario's exact μ
        self.tile_mu, self.tile_surface = tile_mu.copy(), surfaces

    def set_lighting(self, seed: int, synth: SynthConfig = SynthConfig()) -> None:
        """Sun direction, strength, tint and ambient light drawn from the dataset's ranges."""
        rng = np.random.default_rng([seed, 23])
        el = math.radians(rng.uniform(*synth.light_elevation_deg))
        az = rng.uniform(0, 2 * math.pi)
        direction = [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), -math.sin(el)]
        tint = 1 + rng.uniform(-synth.colour_temp_jitter, synth.colour_temp_jitter) * np.array([1.0, 0.0, -1.0])
        diffuse = rng.uniform(*synth.light_diffuse)
        m = self.model
        for i in range(m.nlight):
            if i == self.sun:
                m.light_dir[i] = direction
                m.light_diffuse[i] = np.clip(diffuse * tint, 0, 1)
            else:   # the scene's own top light: off, the dataset was lit by the sun alone
                m.light_diffuse[i] = 0.0
                m.light_specular[i] = 0.0
                m.light_castshadow[i] = 0
        m.vis.headlight.ambient[:] = rng.uniform(*synth.ambient)
        m.vis.headlight.diffuse[:] = 0.15

    def mu_at(self, x: float) -> float:
        k = int(np.clip(np.searchsorted(self.tile_edges, x, side="right") - 1, 0, len(self.tile_ids) - 1))
        return float(self.tile_mu[k])

    def mu_ahead(self, distance: float) -> float:
        """μ of the tile `distance` m ahead of the base along its heading."""
        w, x, y, z = self.data.qpos[3:7]
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return self.mu_at(float(self.data.qpos[0]) + distance * math.cos(yaw))

    def contact_mu(self, s: SimState) -> float:
        """μ under the feet in contact (under the base in flight), as the env's μ_contact."""
        feet = s.foot_contact[0].numpy()
        xs = s.foot_pos[0, :, 0].numpy()
        if feet.any():
            return float(np.mean([self.mu_at(x) for x, c in zip(xs, feet) if c]))
        return self.mu_at(float(s.base_pos[0, 0]))

    # ------------------------------------------------------------------------------- physics
    def reset(self, base_pos=None, yaw: float = 0.0, joint_pos=None, base_lin_vel=None) -> None:
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[0:3] = base_pos if base_pos is not None else [0.0, 0.0, self.cfg.base_height]
        d.qpos[3:7] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        if joint_pos is not None:
            lo, hi = self.layout.joint_range.T
            d.qpos[self.qpos_adr] = np.clip(joint_pos, lo, hi)
        if base_lin_vel is not None:
            d.qvel[0:3] = base_lin_vel
        self.targets = d.qpos[self.qpos_adr].copy()
        d.ctrl[:] = self.targets
        mujoco.mj_forward(m, d)

    def send(self, targets: np.ndarray) -> None:
        """One control step: hold `targets` for `decimation` physics substeps."""
        t = np.asarray(targets, dtype=np.float64)
        if t.shape != (len(self.joint_names),):
            raise ValueError(f"targets must have shape ({len(self.joint_names)},), got {t.shape}")
        if np.all(np.isfinite(t)):
            self.targets = t.copy()
        self.data.ctrl[:] = self.targets
        for _ in range(self.cfg.decimation):
            mujoco.mj_step(self.model, self.data)

    def true_state(self) -> SimState:
        d = self.data
        q, qd = d.qpos[self.qpos_adr], d.qvel[self.qvel_adr]
        demand = self.kp * (self.targets - q) - self.kd * qd
        sens = d.sensordata
        foot_raw = np.stack([sens[sl] for sl in self._foot_force])           # (F, 4): found, force
        t = lambda x: torch.as_tensor(np.array(x, dtype=np.float32))[None]  # noqa: E731
        unstable = not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel)))
        return SimState(
            base_pos=t(d.qpos[0:3]), base_quat=t(d.qpos[3:7]), base_lin_vel=t(d.qvel[0:3]),
            base_ang_vel=t(d.qvel[3:6]), joint_pos=t(q), joint_vel=t(qd),
            joint_torque=t(np.clip(demand, -self.effort_limit, self.effort_limit)), joint_torque_demand=t(demand),
            foot_pos=t(np.stack([sens[sl] for sl in self._foot_pos])),
            foot_vel=t(np.stack([sens[sl] for sl in self._foot_vel])),
            foot_force=t(-foot_raw[:, 1:4]), foot_contact=torch.as_tensor(foot_raw[None, :, 0] > 0),
            bad_contact=torch.tensor([bool((sens[self._bad_contact] > 0).any())]),
            unstable=torch.tensor([unstable]), time=torch.tensor([float(d.time)], dtype=torch.float32))

    def read(self) -> SimState:
        """What the robot's sensors report: the true state with the training sensor noise."""
        s = self.true_state()
        if self.sensor_noise:
            s = ob.add_sensor_noise(s, self.sensor_noise, self.gen)
        return s

    # ------------------------------------------------------------------------------- cameras
    @contextmanager
    def _robot_hidden(self):
        m, ids = self.model, self._robot_geoms
        if not self.camera_hides_robot:
            yield
            return
        rgba, mat = m.geom_rgba[ids].copy(), m.geom_matid[ids].copy()
        m.geom_rgba[ids, 3] = 0.0
        m.geom_matid[ids] = -1
        try:
            yield
        finally:
            m.geom_rgba[ids], m.geom_matid[ids] = rgba, mat

    def render_head(self) -> np.ndarray:
        if self.head is None:
            self.head = Renderer(self.model, self.camera_size, self.camera_size)
        with self._robot_hidden():
            return self.head.render(self.data, self.head_cam)

    def render_tracking(self) -> np.ndarray:
        if self.tracking_size is None:
            raise RuntimeError("SimRobot was built without a tracking view (tracking_size=None)")
        if self.tracking is None:
            self.tracking = Renderer(self.model, *self.tracking_size)
        return self.tracking.render(self.data, self.track_cam)

    def camera_gaze_x(self) -> float:
        """x where the head camera's optical axis meets the floor (inf when it looks up)."""
        pos = self.data.cam_xpos[self.head_cam]
        fwd = -self.data.cam_xmat[self.head_cam].reshape(3, 3)[:, 2]
        return float(pos[0] - pos[2] / fwd[2] * fwd[0]) if fwd[2] < -1e-6 else math.inf

    def _close_renderers(self) -> None:
        for r in (self.head, self.tracking):
            if r is not None:
                r.close()
        self.head = self.tracking = None

    def close(self) -> None:
        self._close_renderers()


# ------------------------------------------------------------------------------------ predictors
class OracleTruth:
    """Ground truth for perception's GroundTruthPredictor: the μ of the tile `lookahead` m ahead of the
    base along its heading at the moment of the newest frame, with the training oracle's noise
    (bias + N(0, std), and with probability `dropout` the previous value is repeated)."""

    def __init__(self, robot: SimRobot, spec_meta: dict, seed: int = 0):
        self.robot = robot
        mu = spec_meta or {}
        self.lookahead_range = tuple(mu.get("lookahead_m", (0.5, 1.0)))
        self.std = float(mu.get("train_noise_std", 0.0))
        self.bias = float(mu.get("train_bias", 0.0))
        self.dropout = float(mu.get("train_dropout", 0.0))
        self.rng = np.random.default_rng([seed, 31])
        self.lookahead = float(np.mean(self.lookahead_range))
        self.last: float | None = None
        self.truth_at_frame = math.nan

    def new_episode(self) -> None:
        self.lookahead = float(self.rng.uniform(*self.lookahead_range))
        self.last = None

    def at_frame(self) -> None:
        """Record the truth when a frame is taken (the camera and the oracle see the same moment)."""
        self.truth_at_frame = self.robot.mu_ahead(self.lookahead)

    def __call__(self, images: np.ndarray) -> np.ndarray:
        if self.last is not None and self.rng.random() < self.dropout:
            value = self.last
        else:
            value = float(np.clip(self.truth_at_frame + self.bias + self.std * self.rng.normal(), 0.0, 1.0))
        self.last = value
        return np.full(len(images), value, dtype=np.float32)


class LoggedPredictor:
    """A predictor that logs every call: (simulated time, wall time, μ). The service calls it from
    its own thread in real-time mode; list.append is atomic under the GIL."""

    def __init__(self, predictor, sim_clock):
        import time  # noqa: PLC0415

        self.predictor, self.sim_clock, self._wall = predictor, sim_clock, time.monotonic
        self.calls: list[tuple[float, float, float]] = []

    def predict(self, images: np.ndarray) -> np.ndarray:
        mu = self.predictor.predict(images)
        self.calls.append((self.sim_clock(), self._wall(), float(np.asarray(mu).reshape(-1)[0])))
        return mu

    def predict_dist(self, images: np.ndarray):
        # The service reads the uncertainty through this, to publish a conservative μ when unsure.
        mu, scale = self.predictor.predict_dist(images)
        self.calls.append((self.sim_clock(), self._wall(), float(np.asarray(mu).reshape(-1)[0])))
        return mu, scale


def sim_predictor(name: str, robot: SimRobot, mu_meta: dict, seed: int = 0, checkpoint: str | None = None):
    """The predictor `name` (one of PREDICTORS) for the simulated robot, and the OracleTruth the oracle
    reads (None for the image predictors)."""
    from woi.perception.base import make_predictor  # noqa: PLC0415 — heavy backends lazily

    if name in IMAGE_PREDICTORS:
        return make_predictor(name, checkpoint=checkpoint), None
    if name == "oracle":
        truth = OracleTruth(robot, mu_meta, seed)
        return make_predictor("oracle", truth=truth, noise=False), truth
    raise ValueError(f"unknown sim2sim predictor {name!r}; choose one of {PREDICTORS}")


# ------------------------------------------------------------------------------------- episodes
@dataclass
class EpisodeTrace:
    """Per-tick record of one episode (for plots, the overlay and the tests)."""

    time: list[float] = field(default_factory=list)
    base_x: list[float] = field(default_factory=list)
    mu_pred: list[float] = field(default_factory=list)
    mu_est: list[float] = field(default_factory=list)
    mu_contact: list[float] = field(default_factory=list)
    mu_ahead: list[float] = field(default_factory=list)       # μ truth_lookahead_m ahead of the base
    mu_status: list[str] = field(default_factory=list)
    predictions: list[tuple[float, float, float]] = field(default_factory=list)  # (sim s, wall s, μ) per cycle

    def as_arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in asdict(self).items() if k != "mu_status"}


@dataclass
class Sim2SimResult:
    predictor: str
    scenario: str
    physics: str
    metrics: EpisodeMetrics
    traces: list[EpisodeTrace]
    service_cycles: int
    service_failures: int
    sim_seconds: float
    loop: dict                               # the last episode's LoopReport

    def summary(self) -> dict:
        r = self.metrics.summarize(self.scenario).to_dict()
        # Mean interval between predictor calls within an episode, in simulated and in wall time.
        sim_gaps = [np.diff([p[0] for p in t.predictions]) for t in self.traces]
        wall_gaps = [np.diff([p[1] for p in t.predictions]) for t in self.traces]
        gap = lambda parts: float(np.concatenate(parts).mean()) if sum(map(len, parts)) else math.nan  # noqa: E731
        r.update(predictor=self.predictor, physics=self.physics, service_cycles=self.service_cycles,
                 service_failures=self.service_failures, sim_seconds=round(self.sim_seconds, 2),
                 predictor_period_sim_s=gap(sim_gaps), predictor_period_wall_s=gap(wall_gaps),
                 mu_pred_mae=self.mu_pred_error())
        return r

    def mu_pred_error(self) -> float:
        """Mean |μ_pred − μ of the tile 0.5–1 m ahead| over all ticks (how well the predictor read
        the floor it was about to walk on; the oracle's own noise gives its floor)."""
        errs = [abs(p - a) for t in self.traces for p, a in zip(t.mu_pred, t.mu_ahead)]
        return float(np.mean(errs)) if errs else math.nan


class Sim2Sim:
    """A runtime (spec + policy backend) in the camera-in-the-loop simulation."""

    def __init__(self, spec: RuntimeSpec, policy, cfg: Sim2SimConfig, scene_cfg: SceneConfig,
                 predictor: str = "cnn", predictor_checkpoint: str | None = None, mu_meta: dict | None = None,
                 tracking_size: tuple[int, int] | None = None):
        if tuple(scene_cfg.actuated_joints) != spec.joint_names:
            raise ValueError(f"scene actuates {scene_cfg.actuated_joints}, the policy {spec.joint_names}")
        if abs(scene_cfg.control_dt - spec.control_dt) > 1e-9:
            raise ValueError(f"scene control dt {scene_cfg.control_dt} s != policy's {spec.control_dt} s")
        if abs(cfg.thresholds.dt - spec.control_dt) > 1e-9:
            raise ValueError(f"evaluation dt {cfg.thresholds.dt} s != policy's {spec.control_dt} s")
        self.cfg, self.spec = cfg, spec
        self.scene_cfg = full_fidelity(scene_cfg) if cfg.physics == "full" else scene_cfg
        self.robot = SimRobot(self.scene_cfg, cfg.camera_size, cfg.texture_size, tracking_size,
                              spec.sensor_noise if cfg.sensor_noise else None, cfg.camera_hides_robot, cfg.seed)
        self.runtime = PolicyRuntime(spec, policy, cfg.governor)
        self.predictor_name = predictor
        self.predictor, self.truth = sim_predictor(predictor, self.robot, mu_meta or {}, cfg.seed,
                                                    predictor_checkpoint)
        self.frames = LatestFrame()
        self.scenario = scenario_named(cfg.scenario)
        self.rng = np.random.default_rng([cfg.seed, 5])
        self.on_frame = None    # optional hook(image, robot) after every camera frame

    def _take_frame(self) -> None:
        # The oracle reads the floor, not the picture: unless a hook wants the frames, a blank one goes
        # through the mailbox instead (no render, so no OpenGL needed for oracle runs).
        if self.truth is not None and self.on_frame is None:
            image = np.zeros((self.cfg.camera_size, self.cfg.camera_size, 3), dtype=np.uint8)
        else:
            image = self.robot.render_head()
        if self.truth is not None:
            self.truth.at_frame()
        self.frames.put(image, float(self.robot.data.time))
        if self.on_frame is not None:
            self.on_frame(image, self.robot)

    def _reset_episode(self, episode: int) -> None:
        dr, cfg = EVAL_DOMAIN_RAND, self.cfg
        self.robot.set_floor(self.scenario.tile_mus(self.robot.tile_edges, 0.0),
                             tex_seed=cfg.seed * 100_003 + episode, seam_free=cfg.texture_seam_free)
        self.robot.set_lighting(cfg.seed * 100_003 + episode)
        noise = self.rng.uniform(-1, 1, len(self.spec.joint_names))
        j = self.scene_cfg.default_joint_pos() + dr.init_joint_noise * noise
        v = np.zeros(3)
        v[:2] = dr.init_base_vel * self.rng.uniform(-1, 1, 2)
        self.robot.reset(base_pos=[0.0, 0.0, self.scene_cfg.base_height], joint_pos=j, base_lin_vel=v)
        self.runtime.reset()
        if self.truth is not None:
            self.truth.new_episode()

    def run_episode(self, episode: int = 0, steps: int | None = None,
                    on_tick=None) -> tuple[EpisodeMetrics, EpisodeTrace, dict, FrictionService]:
        cfg, robot = self.cfg, self.robot
        steps = steps or cfg.episode_steps
        self._reset_episode(episode)
        sim_clock = lambda: float(robot.data.time)   # noqa: E731
        logged = LoggedPredictor(self.predictor, sim_clock)
        service = FrictionService(logged, self.frames, ServiceConfig(period_s=cfg.predictor_period_s),
                                  clock=time_clock() if cfg.realtime else sim_clock)
        recorder = EpisodeRecorder(cfg.thresholds, start_pos=robot.true_state().base_pos)
        trace = EpisodeTrace()
        period_ticks = max(1, int(round(cfg.predictor_period_s / self.spec.control_dt)))
        camera_ticks = max(1, int(round(1.0 / (cfg.camera_hz * self.spec.control_dt))))
        fell = [False]
        tick = [0]

        # The first prediction arrives before the robot walks (as in training and on the robot).
        self._take_frame()
        service.step()

        def after_tick(out: StepOutput) -> None:
            tick[0] += 1
            s = robot.true_state()
            gravity = ob.projected_gravity(s, None)
            recorder.record(base_pos=s.base_pos, fell=s.bad_contact | s.unstable, foot_vel=s.foot_vel,
                            foot_force_z=s.foot_force[..., 2], base_tilt=tilt_from_projected_gravity(gravity.numpy()))
            trace.time.append(sim_clock())
            trace.base_x.append(float(s.base_pos[0, 0]))
            trace.mu_pred.append(out.mu_pred)
            trace.mu_est.append(math.nan if out.mu_est is None else out.mu_est)
            trace.mu_contact.append(robot.contact_mu(s))
            trace.mu_ahead.append(robot.mu_ahead(cfg.truth_lookahead_m))
            if cfg.realtime:
                if tick[0] % camera_ticks == 0:
                    self._take_frame()
            elif tick[0] % period_ticks == 0:      # simulated time: one synchronous predictor cycle
                self._take_frame()
                service.step()
            height = float(s.base_pos[0, 2]) - cfg.thresholds.floor_height_m
            tilt = float(tilt_from_projected_gravity(gravity.numpy())[0])
            fell[0] = bool(s.bad_contact[0] or s.unstable[0]) or height < cfg.thresholds.fall_height_m \
                or tilt > cfg.thresholds.fall_tilt_rad
            if on_tick is not None:
                on_tick(out, self, trace)

        def friction():
            reading = service.read()
            trace.mu_status.append(reading.status)
            return reading

        loop = ControlLoop(self.runtime, robot, friction, lambda: np.asarray(cfg.command, dtype=np.float64),
                           RateConfig(hz=1.0 / self.spec.control_dt) if cfg.realtime else None, after_tick)
        if cfg.realtime:
            service.start()
        try:
            report = loop.run(ticks=steps, stop=(lambda: fell[0]) if cfg.stop_on_fall else None)
        finally:
            service.stop()
        trace.predictions = list(logged.calls)
        metrics = episode_metrics(recorder.batch(), cfg.thresholds)
        return metrics, trace, report.as_dict(), service

    def run(self, progress: bool = True) -> Sim2SimResult:
        from tqdm import tqdm  # noqa: PLC0415

        parts, traces = [], []
        cycles = failures = 0
        sim_seconds = 0.0
        report: dict = {}
        for ep in tqdm(range(self.cfg.episodes), desc=f"sim2sim {self.predictor_name} {self.cfg.scenario}",
                       unit="ep", disable=not progress):
            metrics, trace, report, service = self.run_episode(ep)
            parts.append(metrics)
            traces.append(trace)
            cycles += service.cycles
            failures += service.failures
            sim_seconds += len(trace.time) * self.spec.control_dt
        return Sim2SimResult(self.predictor_name, self.scenario.name, self.cfg.physics,
                             EpisodeMetrics.concat(parts), traces, cycles, failures, sim_seconds, report)

    def close(self) -> None:
        self.robot.close()


class EpisodeVideo:
    """An `on_tick` hook for `Sim2Sim.run_episode`: the tracking camera's view as a video, every frame
    marked with μ_contact, μ_pred and μ_est, optionally with the head camera beside it."""

    def __init__(self, path, control_dt: float, fps: float = 25.0, egocentric: bool = False,
                 max_frames: int | None = None):
        self.video = VideoWriter(path, control_dt, fps, max_frames)
        self.egocentric = egocentric

    @property
    def frames(self) -> int:
        return self.video.frames

    @property
    def fps(self) -> float:
        return self.video.fps

    def __call__(self, out: StepOutput, sim: Sim2Sim, trace: EpisodeTrace) -> None:
        if not self.video.due():
            return
        mu_est = "n/a" if out.mu_est is None else f"{out.mu_est:.2f}"
        lines = [f"t {trace.time[-1]:5.2f} s   x {trace.base_x[-1]:5.2f} m",
                 f"mu_contact {trace.mu_contact[-1]:.2f}",
                 f"mu_pred    {out.mu_pred:.2f}  ({sim.predictor_name}, {trace.mu_status[-1]})",
                 f"mu_est     {mu_est}"]
        frame = overlay(sim.robot.render_tracking(), lines)
        if self.egocentric:
            frame = side_by_side(frame, sim.robot.render_head())
        self.video.append(frame)

    def close(self) -> None:
        self.video.close()


def time_clock():
    import time  # noqa: PLC0415

    return time.monotonic


def build_sim2sim(checkpoint: str, cfg: Sim2SimConfig, predictor: str = "cnn", backend: str = "torch",
                  predictor_checkpoint: str | None = None, tracking_size: tuple[int, int] | None = None) -> Sim2Sim:
    """A Sim2Sim for a training checkpoint (the policy's scene comes from its config) or an
    exported .onnx (the scene is rebuilt from the preset with the exported gains and pose)."""
    from pathlib import Path  # noqa: PLC0415

    from woi.deploy.runtime import load_runtime_policy  # noqa: PLC0415
    from woi.rl.export import onnx_metadata, policy_metadata  # noqa: PLC0415

    path = Path(checkpoint)
    spec, policy = load_runtime_policy(path, backend)
    if path.suffix == ".onnx":
        meta = onnx_metadata(path)
        base = scene.scene_config(meta["preset"])
        scene_cfg = replace(base, timestep=meta["sim_dt"], decimation=meta["decimation"])
    else:
        loaded = policy.policy if hasattr(policy, "policy") else None
        if loaded is None:
            from woi.rl.policy import load_policy  # noqa: PLC0415

            loaded = load_policy(path)
        meta = policy_metadata(loaded)
        scene_cfg = loaded.exp.env.scene
    return Sim2Sim(spec, policy, cfg, scene_cfg, predictor, predictor_checkpoint, meta.get("mu_pred", {}),
                   tracking_size)
