"""Evaluation metrics of the paper (§4, eqs. 10–13, and Table 1's T_trial) on recorded episodes.

Data contract — what the runner that steps the env must fill in
=================================================================
The runner records N episodes of one scenario for T ≤ ``EvalThresholds.episode_steps`` control
steps and hands an ``EpisodeBatch`` of numpy arrays (torch tensors: ``.cpu().numpy()``) to
``evaluate(batch, thresholds, scenario=name)`` — or calls ``EpisodeRecorder.record(...)`` once per
control step and takes ``recorder.batch()``:

* ``base_pos`` (N, T, 3) float — world position of the base (pelvis) **after** control step t
  (time (t+1)·dt), recorded *before* any auto-reset of that env, so the step on which an episode
  terminates holds the terminal state, not the next episode's first one. The floor is flat at
  ``EvalThresholds.floor_height_m``; robots start facing +x (the command's direction).
* ``fell`` (N, T) bool — the env's own termination-by-failure flag at step t (e.g. non-foot
  contact). Metrics OR it with the thresholds' height and tilt tests, so it may be all False when
  the env terminates on nothing else. After the first fall the episode is over: later steps are
  ignored whatever they hold (the runner may keep stepping the reset env).
* ``foot_vel`` (N, T, F, 3) float — world linear velocity of each foot (the sole / contact site).
* ``foot_contact`` (N, T, F) bool — vertical foot contact force > ``contact_force_n``; build it
  with ``contact_from_force(force_z, thresholds)`` so the threshold is the printed one.
* ``dt`` float — the control period (must equal ``thresholds.dt``, 0.02 s for 50 Hz; a sim dt
  here is an error).
* optional ``start_pos`` (N, 3) — base position at reset (time 0). Without it ``base_pos[:, 0]`` is
  the start, which loses one step (~2 cm at 1 m/s) of progress.
* optional ``alive_mask`` (N, T) bool — True on the steps that belong to the episode; must be a
  prefix (True… then False…). For episodes the runner stopped recording early.
* optional ``base_tilt`` (N, T) rad — angle of the body z axis from world up
  (``tilt_from_projected_gravity``); enables the tilt fall test.
* optional ``mu_contact``, ``mu_est``, ``mu_pred`` (N, T) — ground-truth contact friction, the
  estimator output and the predictor output; only plots use them.
* optional ``base_yaw`` (N, T) rad — heading of the base about world z (``woi.envs.geometry.yaw_of``
  of the base quaternion), any branch: it is unwrapped along the episode.
* optional ``gravity_xy`` (N, T, 2) — x and y of unit gravity in the body frame (projected gravity):
  +x when the base pitches forward (nose down), −x backward, +y when it rolls to its left. With
  ``base_yaw`` it enables the fall causes.

Definitions (the thresholds are ``EvalThresholds``; ``describe()`` prints them)
-------------------------------------------------------------------------------
* An episode ends at its first fall (env flag, base height < h_fall, or tilt > limit), else at
  its last recorded step. Its *alive* steps are those up to and including that end step.
* f_i (fell): a fall on any alive step.
* d_i: the furthest +x progress of the base from the start over the alive steps (for a fallen run,
  up to the moment of the fall). "Furthest" rather than "final" keeps eqs. 11 and 12 consistent:
  a run that crossed 5 m and slid back is a success, not stuck.
* success (eq. 11): d_i ≥ d_target within the time limit. Choice: with the default
  ``success_requires_survival=True`` a success must also not fall during the episode. The paper's
  Tables 2 and 3 have E_succ + E_stuck = E_surv in every cell (e.g. DWL 1.0→0.1: 0.8 + 46.5 = 47.3),
  which only holds if no fallen run counted as a success; with this choice every run is exactly one
  of fall / success / stuck. ``success_requires_survival=False`` counts a run that reached d_target
  before it fell (eq. 11 read literally).
* stuck (eq. 12): d_i < d_target and no fall.
* slip (eq. 13): a foot in contact whose horizontal (xy) speed exceeds v_slip, on an alive step.
  E_slip pools slip and contact counts over all feet, steps and episodes (the eq.'s ratio of sums);
  ``E_slip_episode_mean`` is the mean of the per-episode ratios, for comparison.
* T_stance (not in the paper; a gait diagnostic): contact time per touchdown, pooled over feet and
  episodes — foot-steps in contact × dt / the contact runs they form. It tells a tapping gait
  (short stances; the foot rarely comes to rest, so E_slip is high even on μ = 1.0) from a walking one.
* T_trial: time (t+1)·dt of the first step with progress ≥ d_target, mean over successful runs.
* Friction awareness (needs ``mu_contact`` and ``mu_est``): mean μ_est and its mean absolute error to
  μ_contact, pooled over alive steps with a foot in contact (the estimator regresses the friction under
  the stance feet). T_detect: for an episode that starts on high friction (μ_contact ≥ 0.5) and steps
  onto low friction (μ_contact < ``DETECT_MU``), the time from that first contact to the first step
  with μ_est < ``DETECT_MU`` (inf if it never comes, or if μ_est was already below it just before the
  contact: a flat low estimate detects nothing); the scenario reports the median.
* v_forward: mean +x speed of the base after the first ``SPEED_SKIP_S`` s (NaN for an episode that
  ends before twice that); the command-tracking figure.
* T_stance_median: the median length of a foot's contact run, pooled over feet and episodes (runs
  longer than ``STANCE_BINS`` steps count as that long).
* fall cause (needs ``base_yaw`` and ``gravity_xy``; one of ``FALL_CAUSES`` per fallen episode, read at
  its fall step): "yaw_spin" if the heading has turned more than ``fall_spin_rad`` from the first
  recorded step's (the robot walks straight ahead, so that much turn is a spin-out whatever it fell
  over to); else, if the body tilt (asin of |gravity_xy|) exceeds ``fall_direction_min_tilt_rad``,
  "forward" / "backward" when pitch is the larger part of the tilt (|g_x| ≥ |g_y|, by the sign of g_x),
  "sideways" when roll is; else "other" (fell nearly upright: a knee or the pelvis touching down, a
  collapse straight down). ``E_fall_<cause>`` are percent of all episodes, so they sum to E_fall.
* truncated: a run that neither fell nor lasted ``episode_steps`` steps; it is judged on the steps
  it has, and counted in ``ScenarioResult.n_truncated`` so a short recording is visible.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, fields

import numpy as np

from woi.eval.config import EvalThresholds

# μ below which a surface counts as slippery for T_detect: the upper end of the paper's low-friction cells.
DETECT_MU = 0.3
# v_forward skips the start (standing up from the reset, accelerating to the command).
SPEED_SKIP_S = 1.0
# Contact runs are histogrammed per episode in steps (2 s at 50 Hz), enough for any walking stance.
STANCE_BINS = 100
# Why a fallen episode fell (module docstring); EpisodeMetrics.fall_cause holds an index into this, -1: no fall.
FALL_CAUSES = ("yaw_spin", "forward", "backward", "sideways", "other")
FALL_SHORT = {"yaw_spin": "spin", "forward": "fwd", "backward": "back", "sideways": "side", "other": "other"}


class EpisodeBatchError(ValueError):
    """Recorded arrays that do not satisfy the data contract."""


def contact_from_force(force_z: np.ndarray, thresholds: EvalThresholds) -> np.ndarray:
    """Foot contact flags from vertical contact forces (N) with the configured threshold."""
    return np.asarray(force_z, dtype=float) > thresholds.contact_force_n


def tilt_from_projected_gravity(projected_gravity: np.ndarray) -> np.ndarray:
    """Base tilt (rad) from gravity in the body frame (…, 3); upright gives (0, 0, -1) → 0 rad."""
    g = np.asarray(projected_gravity, dtype=float)
    norm = np.linalg.norm(g, axis=-1)
    cos = np.clip(-g[..., 2] / np.maximum(norm, 1e-12), -1.0, 1.0)
    return np.arccos(cos)


def _first_true(mask: np.ndarray) -> np.ndarray:
    """Index of the first True along the last axis, -1 where there is none."""
    idx = np.argmax(mask, axis=-1)
    return np.where(mask.any(axis=-1), idx, -1)


@dataclass
class EpisodeBatch:
    """N recorded episodes of one scenario over T control steps (see the module docstring)."""

    base_pos: np.ndarray
    fell: np.ndarray
    foot_vel: np.ndarray
    foot_contact: np.ndarray
    dt: float
    start_pos: np.ndarray | None = None
    alive_mask: np.ndarray | None = None
    base_tilt: np.ndarray | None = None
    mu_contact: np.ndarray | None = None
    mu_est: np.ndarray | None = None
    mu_pred: np.ndarray | None = None
    base_yaw: np.ndarray | None = None
    gravity_xy: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.base_pos = np.asarray(self.base_pos, dtype=float)
        if self.base_pos.ndim != 3 or self.base_pos.shape[2] != 3:
            raise EpisodeBatchError(f"base_pos must be (N, T, 3), got shape {self.base_pos.shape}")
        n, t, _ = self.base_pos.shape
        if n < 1 or t < 1:
            raise EpisodeBatchError(f"base_pos holds no episode or no step: shape {self.base_pos.shape}")
        self.fell = self._bool("fell", self.fell, (n, t))
        self.foot_contact = self._bool("foot_contact", self.foot_contact, None)
        if self.foot_contact.ndim != 3 or self.foot_contact.shape[:2] != (n, t):
            raise EpisodeBatchError(
                f"foot_contact must be (N={n}, T={t}, F), got shape {self.foot_contact.shape}"
            )
        f = self.foot_contact.shape[2]
        self.foot_vel = np.asarray(self.foot_vel, dtype=float)
        if self.foot_vel.shape != (n, t, f, 3):
            raise EpisodeBatchError(
                f"foot_vel must be (N={n}, T={t}, F={f}, 3), got shape {self.foot_vel.shape}"
            )
        try:
            dt = float(self.dt)
        except (TypeError, ValueError):
            dt = math.nan
        if not (math.isfinite(dt) and dt > 0):
            raise EpisodeBatchError(f"dt={self.dt!r} must be a positive number of seconds")
        self.dt = dt
        if self.start_pos is not None:
            self.start_pos = np.asarray(self.start_pos, dtype=float)
            if self.start_pos.shape != (n, 3):
                raise EpisodeBatchError(f"start_pos must be (N={n}, 3), got {self.start_pos.shape}")
            if not np.isfinite(self.start_pos).all():
                raise EpisodeBatchError("start_pos holds NaN or inf")
        if self.alive_mask is not None:
            self.alive_mask = self._bool("alive_mask", self.alive_mask, (n, t))
            # A prefix: once False, never True again (no False→True step).
            bad = np.flatnonzero((~self.alive_mask[:, :-1] & self.alive_mask[:, 1:]).any(axis=1))
            if bad.size:
                raise EpisodeBatchError(
                    f"alive_mask must be True on a prefix of steps then False; episode {bad[0]} "
                    "becomes alive again after ending"
                )
            empty = np.flatnonzero(~self.alive_mask[:, 0])
            if empty.size:
                raise EpisodeBatchError(f"alive_mask: episode {empty[0]} has no alive step")
        for name in ("base_tilt", "mu_contact", "mu_est", "mu_pred", "base_yaw"):
            value = getattr(self, name)
            if value is not None:
                value = np.asarray(value, dtype=float)
                if value.shape != (n, t):
                    raise EpisodeBatchError(f"{name} must be (N={n}, T={t}), got {value.shape}")
                setattr(self, name, value)
        if self.gravity_xy is not None:
            self.gravity_xy = np.asarray(self.gravity_xy, dtype=float)
            if self.gravity_xy.shape != (n, t, 2):
                raise EpisodeBatchError(f"gravity_xy must be (N={n}, T={t}, 2), got {self.gravity_xy.shape}")

    @staticmethod
    def _bool(name: str, value, shape) -> np.ndarray:
        arr = np.asarray(value)
        if arr.dtype != bool:
            if not np.isin(arr, (0, 1)).all():
                raise EpisodeBatchError(f"{name} must be boolean (or 0/1), got values outside 0/1")
            arr = arr.astype(bool)
        if shape is not None and arr.shape != shape:
            raise EpisodeBatchError(f"{name} must have shape {shape}, got {arr.shape}")
        return arr

    @property
    def n_episodes(self) -> int:
        return self.base_pos.shape[0]

    @property
    def n_steps(self) -> int:
        return self.base_pos.shape[1]

    @property
    def n_feet(self) -> int:
        return self.foot_contact.shape[2]

    def start(self) -> np.ndarray:
        return self.base_pos[:, 0] if self.start_pos is None else self.start_pos


def _to_numpy(x) -> np.ndarray:
    """numpy view of a numpy array or a torch tensor (on any device) without importing torch."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


class EpisodeRecorder:
    """Fills an ``EpisodeBatch`` one control step at a time, for a runner stepping N envs together.

    Call ``record(...)`` after every control step with that step's state (before any auto-reset),
    then ``batch()``. Arrays may be numpy or torch. Foot contact comes from the vertical foot force
    and the thresholds' ``contact_force_n``, so the printed threshold is the one applied.
    """

    def __init__(self, thresholds: EvalThresholds, start_pos=None) -> None:
        self.thresholds = thresholds
        self.start_pos = None if start_pos is None else _to_numpy(start_pos).astype(float)
        self._steps: dict[str, list[np.ndarray]] = {}

    def record(self, base_pos, fell, foot_vel, foot_force_z, base_tilt=None, alive=None,
               mu_contact=None, mu_est=None, mu_pred=None, base_yaw=None, gravity_xy=None) -> None:
        if self.n_steps >= self.thresholds.episode_steps:
            raise EpisodeBatchError(
                f"recorded more than episode_steps={self.thresholds.episode_steps} steps"
            )
        items = {
            "base_pos": base_pos, "fell": fell, "foot_vel": foot_vel,
            "foot_contact": contact_from_force(_to_numpy(foot_force_z), self.thresholds),
            "base_tilt": base_tilt, "alive_mask": alive,
            "mu_contact": mu_contact, "mu_est": mu_est, "mu_pred": mu_pred,
            "base_yaw": base_yaw, "gravity_xy": gravity_xy,
        }
        if self._steps and {k for k, v in items.items() if v is not None} != set(self._steps):
            raise EpisodeBatchError("record(): give the same optional arrays on every step")
        for key, value in items.items():
            if value is not None:
                self._steps.setdefault(key, []).append(_to_numpy(value).copy())

    @property
    def n_steps(self) -> int:
        return len(self._steps.get("base_pos", []))

    def batch(self) -> EpisodeBatch:
        if not self.n_steps:
            raise EpisodeBatchError("EpisodeRecorder.batch(): nothing recorded")
        arrays = {k: np.stack(v, axis=1) for k, v in self._steps.items()}
        return EpisodeBatch(dt=self.thresholds.dt, start_pos=self.start_pos, **arrays)


def episode_extent(batch: EpisodeBatch, thresholds: EvalThresholds) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(alive (N,T), fell (N,), end_step (N,))``: the steps of each episode and how it ended."""
    n, t = batch.n_episodes, batch.n_steps
    recorded = np.ones((n, t), bool) if batch.alive_mask is None else batch.alive_mask
    height = batch.base_pos[..., 2] - thresholds.floor_height_m
    # NaN height compares False: a NaN state is caught by the finiteness check below, not as a fall.
    fall = batch.fell | (height < thresholds.fall_height_m)
    if batch.base_tilt is not None:
        fall = fall | (batch.base_tilt > thresholds.fall_tilt_rad)
    fall &= recorded
    first_fall = _first_true(fall)
    fell = first_fall >= 0
    last_recorded = recorded.sum(axis=1) - 1
    end_step = np.where(fell, first_fall, last_recorded)
    alive = np.arange(t)[None, :] <= end_step[:, None]
    return alive, fell, end_step


@dataclass
class EpisodeMetrics:
    """Per-episode outcomes; concatenate shards with ``concat`` before ``summarize``."""

    fell: np.ndarray  # (N,) bool
    end_step: np.ndarray  # (N,) int, last alive step
    distance: np.ndarray  # (N,) d_i, furthest +x progress (m)
    final_distance: np.ndarray  # (N,) progress at the end step (m)
    reached: np.ndarray  # (N,) bool, progress ≥ d_target on an alive step
    reach_time: np.ndarray  # (N,) s, first time progress ≥ d_target, NaN if never
    success: np.ndarray  # (N,) bool
    stuck: np.ndarray  # (N,) bool
    truncated: np.ndarray  # (N,) bool, neither fell nor lasted episode_steps
    slip_steps: np.ndarray  # (N,) int, foot-steps in contact and slipping
    contact_steps: np.ndarray  # (N,) int, foot-steps in contact
    contact_seconds: np.ndarray  # (N,) float, contact_steps × dt
    touchdowns: np.ndarray  # (N,) int, contact runs (a foot in contact at the first step starts one)
    forward_speed: np.ndarray | None = None   # (N,) m/s after SPEED_SKIP_S, NaN for a short episode
    stance_hist: np.ndarray | None = None     # (N, STANCE_BINS + 1) contact runs by length in steps
    mu_est_sum: np.ndarray | None = None      # (N,) Σ μ_est over alive stance steps
    mu_abs_err_sum: np.ndarray | None = None  # (N,) Σ |μ_est − μ_contact| over the same steps
    mu_steps: np.ndarray | None = None        # (N,) int, those steps
    detect_time: np.ndarray | None = None     # (N,) s; NaN: no high→low contact; inf: never detected
    fall_cause: np.ndarray | None = None      # (N,) int, index into FALL_CAUSES; -1: did not fall

    @classmethod
    def concat(cls, parts: list[EpisodeMetrics]) -> EpisodeMetrics:
        if not parts:
            raise ValueError("EpisodeMetrics.concat needs at least one part")
        def joined(name: str):
            values = [getattr(p, name) for p in parts]
            return None if any(v is None for v in values) else np.concatenate(values)
        return cls(**{f.name: joined(f.name) for f in fields(cls)})

    @property
    def n_episodes(self) -> int:
        return int(self.fell.shape[0])

    def summarize(self, scenario: str = "") -> ScenarioResult:
        n = self.n_episodes

        def pct(mask: np.ndarray) -> float:
            return 100.0 * float(np.count_nonzero(mask)) / n

        contacts = int(self.contact_steps.sum())
        slips = int(self.slip_steps.sum())
        has_contact = self.contact_steps > 0
        per_episode = self.slip_steps[has_contact] / self.contact_steps[has_contact]
        trial = self.reach_time[self.success]
        touchdowns = int(self.touchdowns.sum())
        return ScenarioResult(
            scenario=scenario,
            n_episodes=n,
            E_surv=pct(~self.fell),
            E_succ=pct(self.success),
            E_stuck=pct(self.stuck),
            E_slip=100.0 * slips / contacts if contacts else math.nan,
            E_slip_episode_mean=100.0 * float(per_episode.mean()) if per_episode.size else math.nan,
            E_fall=pct(self.fell),
            T_trial=float(trial.mean()) if trial.size else math.nan,
            T_trial_std=float(trial.std()) if trial.size else math.nan,
            mean_distance=float(self.distance.mean()),
            slip_steps=slips,
            contact_steps=contacts,
            n_truncated=int(np.count_nonzero(self.truncated)),
            T_stance=float(self.contact_seconds.sum() / touchdowns) if touchdowns else math.nan,
            **self._diagnostics(),
        )

    def _diagnostics(self) -> dict[str, float]:
        """The gait and friction-awareness figures of ScenarioResult that were recorded."""
        out: dict[str, float] = {}
        if self.forward_speed is not None:
            speed = self.forward_speed[np.isfinite(self.forward_speed)]
            out["v_forward"] = float(speed.mean()) if speed.size else math.nan
        if self.stance_hist is not None:
            counts = self.stance_hist.sum(axis=0)
            total = int(counts.sum())
            dt = float(self.contact_seconds.sum() / self.contact_steps.sum()) if total else math.nan  # the period
            # The length in steps of the middle contact run (bin i holds runs of i steps), in seconds.
            out["T_stance_median"] = float(np.searchsorted(np.cumsum(counts), total / 2) * dt) if total else math.nan
        if self.mu_steps is not None:
            steps = int(self.mu_steps.sum())
            out["mu_est_mean"] = float(self.mu_est_sum.sum() / steps) if steps else math.nan
            out["mu_est_mae"] = float(self.mu_abs_err_sum.sum() / steps) if steps else math.nan
        if self.detect_time is not None:
            crossed = self.detect_time[~np.isnan(self.detect_time)]
            out["T_detect_median"] = float(np.median(crossed)) if crossed.size else math.nan
            out["detected_pct"] = (100.0 * float(np.isfinite(crossed).mean())) if crossed.size else math.nan
        if self.fall_cause is not None:
            n = self.n_episodes
            for code, cause in enumerate(FALL_CAUSES):
                out[f"E_fall_{cause}"] = 100.0 * float(np.count_nonzero(self.fall_cause == code)) / n
        return out


def json_number(value):
    """A value as strict JSON can hold it: NaN → None (not measured), ±inf → "inf" / "-inf" (e.g. T_detect of a
    policy that never detects), anything else unchanged."""
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    return value


@dataclass
class ScenarioResult:
    """The paper's metrics for one method on one scenario; rates in percent, times in seconds."""

    scenario: str
    n_episodes: int
    E_surv: float
    E_succ: float
    E_stuck: float
    E_slip: float
    E_slip_episode_mean: float
    E_fall: float
    T_trial: float
    T_trial_std: float
    mean_distance: float
    slip_steps: int
    contact_steps: int
    n_truncated: int
    T_stance: float | None = None   # s; None in results written before it existed (tables: "–")
    # Gait and friction awareness (module docstring); None where not recorded or written before they existed.
    T_stance_median: float | None = None   # s
    v_forward: float | None = None         # m/s
    mu_est_mean: float | None = None
    mu_est_mae: float | None = None
    T_detect_median: float | None = None   # s; inf: fewer than half the crossings detected
    detected_pct: float | None = None      # % of high→low crossings whose μ_est fell below DETECT_MU
    # Falls by cause (FALL_CAUSES), % of all episodes (they sum to E_fall); None where not recorded.
    E_fall_yaw_spin: float | None = None
    E_fall_forward: float | None = None
    E_fall_backward: float | None = None
    E_fall_sideways: float | None = None
    E_fall_other: float | None = None

    @property
    def N(self) -> int:
        return self.n_episodes

    def to_dict(self) -> dict:
        """JSON-ready: NaN becomes None, ±inf the strings "inf" / "-inf" (JSON has neither); a field that was
        not measured (None) is left out."""
        out = {k: v for k, v in asdict(self).items() if v is not None}
        return {k: json_number(v) for k, v in out.items()}

    @classmethod
    def from_dict(cls, data: dict) -> ScenarioResult:
        names = {f.name for f in fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ValueError(f"ScenarioResult.from_dict: unknown keys {sorted(unknown)}")
        return cls(**{k: (math.nan if v is None else float(v) if v in ("inf", "-inf") else v)
                      for k, v in data.items()})


def episode_metrics(batch: EpisodeBatch, thresholds: EvalThresholds) -> EpisodeMetrics:
    """Per-episode outcomes of a batch under the given thresholds."""
    if abs(batch.dt - thresholds.dt) > 1e-9 * max(1.0, thresholds.dt):
        raise EpisodeBatchError(
            f"batch dt={batch.dt} s differs from the evaluation's control period "
            f"{thresholds.dt} s ({thresholds.control_hz:g} Hz); record one row per control step"
        )
    if batch.n_steps > thresholds.episode_steps:
        raise EpisodeBatchError(
            f"batch has T={batch.n_steps} steps, more than the episode length "
            f"{thresholds.episode_steps}; the time limit would not hold"
        )
    alive, fell, end_step = episode_extent(batch, thresholds)
    n = batch.n_episodes
    rows = np.arange(n)

    pos = batch.base_pos
    bad_pos = ~np.isfinite(pos).all(axis=2) & alive
    if bad_pos.any():
        i, t = np.argwhere(bad_pos)[0]
        raise EpisodeBatchError(f"base_pos is NaN/inf on an alive step (episode {i}, step {t})")

    progress = pos[..., 0] - batch.start()[:, None, 0]
    distance = np.where(alive, progress, -np.inf).max(axis=1)
    final_distance = progress[rows, end_step]
    reached_steps = alive & (progress >= thresholds.target_distance_m)
    reach_step = _first_true(reached_steps)
    reached = reach_step >= 0
    reach_time = np.where(reached, (reach_step + 1) * batch.dt, np.nan)
    if thresholds.success_requires_survival:
        success = reached & ~fell
    else:
        # Reached on or before the fall step (every alive step is ≤ the fall step).
        success = reached
    stuck = (distance < thresholds.target_distance_m) & ~fell
    truncated = ~fell & (end_step + 1 < thresholds.episode_steps)

    contact = batch.foot_contact & alive[:, :, None]
    speed = np.linalg.norm(batch.foot_vel[..., :2], axis=-1)
    bad_vel = contact & ~np.isfinite(speed)
    if bad_vel.any():
        i, t, j = np.argwhere(bad_vel)[0]
        raise EpisodeBatchError(
            f"foot_vel is NaN/inf for a foot in contact (episode {i}, step {t}, foot {j})"
        )
    with np.errstate(invalid="ignore"):
        slipping = contact & (speed > thresholds.slip_speed_mps)
    landed_before = np.zeros_like(contact)
    landed_before[:, 1:] = contact[:, :-1]

    return EpisodeMetrics(
        **_gait_and_friction(batch, alive, end_step, contact),
        fall_cause=fall_causes(batch, thresholds, fell, end_step),
        fell=fell,
        end_step=end_step.astype(int),
        distance=distance,
        final_distance=final_distance,
        reached=reached,
        reach_time=reach_time,
        success=success,
        stuck=stuck,
        truncated=truncated,
        slip_steps=slipping.sum(axis=(1, 2)).astype(int),
        contact_steps=contact.sum(axis=(1, 2)).astype(int),
        contact_seconds=contact.sum(axis=(1, 2)) * batch.dt,
        touchdowns=(contact & ~landed_before).sum(axis=(1, 2)).astype(int),
    )


def fall_causes(batch: EpisodeBatch, thresholds: EvalThresholds, fell: np.ndarray,
                end_step: np.ndarray) -> np.ndarray | None:
    """(N,) index into FALL_CAUSES of each fallen episode, read at its fall step (-1: did not fall); None
    without ``base_yaw`` and ``gravity_xy``. The rule is the module docstring's."""
    if batch.base_yaw is None or batch.gravity_xy is None:
        return None
    rows = np.arange(batch.n_episodes)
    # Unwrapping runs forward in time, so the steps after an episode's end cannot change its fall step.
    turned = np.unwrap(batch.base_yaw, axis=1)[rows, end_step] - batch.base_yaw[:, 0]
    gx, gy = batch.gravity_xy[rows, end_step, 0], batch.gravity_xy[rows, end_step, 1]
    tilted = np.hypot(gx, gy) > math.sin(thresholds.fall_direction_min_tilt_rad)
    code = FALL_CAUSES.index
    direction = np.where(np.abs(gx) >= np.abs(gy),
                         np.where(gx > 0, code("forward"), code("backward")), code("sideways"))
    cause = np.where(np.abs(turned) > thresholds.fall_spin_rad, code("yaw_spin"),
                     np.where(tilted, direction, code("other")))
    return np.where(fell, cause, -1).astype(int)


def _stance_histogram(contact: np.ndarray) -> np.ndarray:
    """(N, STANCE_BINS + 1): each episode's contact runs (over feet) by length in steps."""
    n, t, f = contact.shape
    padded = np.zeros((n, f, t + 2), dtype=np.int8)
    padded[:, :, 1:-1] = contact.transpose(0, 2, 1)
    edges = np.diff(padded, axis=2)
    starts, ends = np.nonzero(edges == 1), np.nonzero(edges == -1)   # row-major: the k-th start pairs the k-th end
    lengths = np.minimum(ends[2] - starts[2], STANCE_BINS)
    hist = np.zeros((n, STANCE_BINS + 1), dtype=np.int64)
    np.add.at(hist, (starts[0], lengths), 1)
    return hist


def _gait_and_friction(batch: EpisodeBatch, alive: np.ndarray, end_step: np.ndarray,
                       contact: np.ndarray) -> dict[str, np.ndarray]:
    """The per-episode diagnostics behind ScenarioResult's gait and friction-awareness figures."""
    n, t = batch.n_episodes, batch.n_steps
    rows = np.arange(n)
    skip = int(round(SPEED_SKIP_S / batch.dt))
    x = batch.base_pos[..., 0]
    long_enough = end_step >= 2 * skip
    span = np.maximum(end_step - (skip - 1), 1) * batch.dt
    speed = (x[rows, end_step] - x[rows, min(skip - 1, t - 1)]) / span
    out = {"forward_speed": np.where(long_enough, speed, np.nan), "stance_hist": _stance_histogram(contact)}
    if batch.mu_est is None or batch.mu_contact is None:
        return out
    stance = contact.any(axis=2) & np.isfinite(batch.mu_est)
    out["mu_steps"] = stance.sum(axis=1).astype(int)
    out["mu_est_sum"] = np.where(stance, batch.mu_est, 0.0).sum(axis=1)
    out["mu_abs_err_sum"] = np.where(stance, np.abs(batch.mu_est - batch.mu_contact), 0.0).sum(axis=1)
    # T_detect: from the first contact on low friction (after starting on high) to μ_est below DETECT_MU.
    low = alive & (batch.mu_contact < DETECT_MU)
    first_low = _first_true(low)
    crossed = (batch.mu_contact[:, 0] >= 0.5) & (first_low >= 0)
    after = alive & (np.arange(t)[None, :] >= first_low[:, None]) & (batch.mu_est < DETECT_MU)
    first_detect = _first_true(after)
    # An estimator already below DETECT_MU before the change never read the high friction: it detected nothing.
    read_high = batch.mu_est[rows, np.maximum(first_low - 1, 0)] >= DETECT_MU
    out["detect_time"] = np.where(crossed, np.where((first_detect >= 0) & read_high,
                                                    (first_detect - first_low) * batch.dt, np.inf), np.nan)
    return out


def evaluate(batch: EpisodeBatch, thresholds: EvalThresholds, scenario: str = "") -> ScenarioResult:
    """E_surv, E_succ, E_stuck, E_slip (percent), T_trial (s) and N for one scenario."""
    return episode_metrics(batch, thresholds).summarize(scenario)


def contact_foot_speed(
    batch: EpisodeBatch, thresholds: EvalThresholds, reduce: str = "mean"
) -> np.ndarray:
    """Tangential (xy) speed of the feet in contact per step, (N, T): the ``reduce`` ("mean" or
    "max") over the feet in contact; NaN where no foot is in contact or the episode has ended.
    This is the quantity of the paper's Figs. 3 and 5."""
    if reduce not in ("mean", "max"):
        raise ValueError(f"reduce={reduce!r}: expected 'mean' or 'max'")
    alive, _, _ = episode_extent(batch, thresholds)
    contact = batch.foot_contact & alive[:, :, None]
    speed = np.linalg.norm(batch.foot_vel[..., :2], axis=-1)
    masked = np.where(contact, speed, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows are the intended NaN
        return np.nanmean(masked, axis=2) if reduce == "mean" else np.nanmax(masked, axis=2)
