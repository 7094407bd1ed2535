"""Training schedules: a run's config overrides as a function of the iteration.

The shipped WoI policy was not trained with one fixed config: it was resumed across sessions with
`--set` overrides added along the way (TRAINING.md). A baseline or an ablation compared with it in
the paper's tables should get the same budget *and* the same schedule, so the schedule is data here
and `woi train --schedule NAME` replays it for any method, stage by stage, resumable at any point.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise

from woi.configs.presets import ROBOT_MODEL_VARIANT_OF


@dataclass(frozen=True)
class Stage:
    """Train up to iteration `until` with these `--set` overrides (on top of all earlier stages')."""

    until: int
    overrides: tuple[str, ...] = ()
    note: str = ""


# The recipe of every shipped ablation (cpu_wo_vlm.pt, ...) and of the WoI policy shipped until session 21
# (TRAINING.md, sessions 1, 2, 7, 9 and 11), iteration for iteration: 5700 iterations × 256 envs × 24 steps
# = 35.0M env steps (33.5M at the end of stage 8). Today's cpu_woi.pt is WOI_CPU below, these stages first.
# Its PPO ran 5 epochs (the cpu preset's default until item 44); `--set train.ppo.num_learning_epochs=2`
# trains the schedule on today's default.
SHIPPED_WOI_CPU: tuple[Stage, ...] = (
    Stage(1050, ("train.ppo.num_learning_epochs=5",), "preset defaults, 5 PPO epochs: learns to stand"),
    Stage(1825, ("env.rewards.tracking_sigma=0.5", "env.rewards.scales.tracking_lin_vel=1.5",
                 "env.friction.curriculum_steps=120000"), "wider, stronger velocity tracking; slower curriculum"),
    Stage(2400, ("env.friction.curriculum_steps=74000",), "the friction range reaches 0.1 sooner"),
    Stage(3900, ("env.friction.curriculum_steps=57600", "env.friction.distribution=log_uniform",
                 "env.rewards.scales.feet_slip=-0.3"), "full range, log-uniform μ, 3x slip penalty"),
    Stage(4050, ("env.rewards.scales.termination=-100", "train.eval_interval=150"), "fall penalty"),
    Stage(4700, ("train.ppo.entropy_coef=0.002", "train.eval_interval=100"), "less action noise"),
    Stage(5200, ("env.rewards.scales.tracking_ang_vel=1.5",), "yaw tracking x3: ice falls are spin-outs"),
    Stage(5450, ("env.rewards.scales.termination=-300",), "fall penalty x3"),
    # Every episode on ice, with pushes a third as strong (1 m/s pushes on ice are mostly unrecoverable):
    # the policy conditions on μ, so ice gains without losing μ ≥ 0.3 (TRAINING.md item 32).
    Stage(5700, ("env.friction.mu_range=[0.1,0.15]", "env.friction.curriculum_steps=0",
                 "env.friction.p_uniform=1", "env.friction.p_high_to_low=0", "env.friction.p_low_to_high=0",
                 "env.friction.p_random_tiles=0", "env.domain_rand.push_max_vel=0.3"),
          "ice stage: uniform mu in [0.1, 0.15], pushes up to 0.3 m/s"),
)

# The lineage of src/woi/checkpoints/cpu_dwl.pt (TRAINING.md items 40-41). On DWL's μ ∈ [0.2, 2.0] from the
# start neither the DWL-style nor the LeggedGym-style actor left the standing optimum; on LeggedGym's
# [0.5, 1.25] both walk by ~1000 iterations. So: LeggedGym's range until the gait is there, then DWL's.
SHIPPED_DWL_CPU: tuple[Stage, ...] = (
    Stage(2058, ("train.ppo.num_learning_epochs=5", "env.rewards.tracking_sigma=0.5",
                 "env.rewards.scales.tracking_lin_vel=1.5", "env.friction.mu_range=[0.5,1.25]"),
          "LeggedGym-style rewards and friction range, 5 PPO epochs: learns to walk"),
    # The curriculum's lower bound is linear in the global step from curriculum_start_low at step 0, so a
    # start of 2.0 over 59000 steps puts it at 0.49 at iteration 2058 (49392 steps) and at 0.2 by ~2458.
    Stage(5700, ("env.friction.mu_range=[0.2,2.0]", "env.friction.curriculum_start_low=2.0",
                 "env.friction.curriculum_steps=59000"), "DWL's range: μ up to 2.0 at once, down to 0.2 over 400 its"),
)


@dataclass(frozen=True)
class Schedule:
    """Stages for one preset: the overrides are tuned to its envs, steps per env and timestep."""

    preset: str
    stages: tuple[Stage, ...]
    # The iteration of the trained run it continues (0: it starts a run), with how to get that run.
    starts_at: int = 0
    start_from: str = ""

    def fits(self, preset: str) -> bool:
        """Whether `preset` may follow it: its own, or one that is a robot-model diff of it (cpu_waist
        is the cpu preset with the waist yaw unlocked: same envs, steps per env and timestep)."""
        return preset == self.preset or ROBOT_MODEL_VARIANT_OF.get(preset) == self.preset

    def __post_init__(self) -> None:
        ends = [s.until for s in self.stages]
        if not ends or ends[0] < 1 or any(b <= a for a, b in pairwise(ends)):
            raise ValueError(f"schedule stages must end at increasing iterations >= 1, got {ends}")


# The lineage of the WoI policy shipped from session 21 to 30 (TRAINING.md item 52): the shipped w/o VLM
# ablation (cpu_wo_vlm.pt, its 5650 on SHIPPED_WOI_CPU) continued as WoI with the μ_pred input added
# (`woi widen --add-mu-pred`), so its stages start at 5650: the general mix again, so that μ_pred varies
# and is learned, then the ice stage for twice its first length. 6400 iterations = 39.3M env steps.
# The same stages continue any other method's run of SHIPPED_WOI_CPU to that budget (`--resume` from its 5650 or
# 5700): Table 3 at the shipped policy's budget (TRAINING.md item 54).
WOI_FROM_WO_VLM_CPU: tuple[Stage, ...] = (
    Stage(5900, ("env.friction.mu_range=[0.1,1.0]", "env.friction.p_uniform=0.4", "env.friction.p_high_to_low=0.25",
                 "env.friction.p_low_to_high=0.15", "env.friction.p_random_tiles=0.2",
                 "env.domain_rand.push_max_vel=1.0", "train.eval_interval=0"),
          "the general mix (log-uniform mu in [0.1, 1.0], transitions, 1 m/s pushes) with mu_pred"),
    Stage(6400, ("env.friction.mu_range=[0.1,0.15]", "env.friction.p_uniform=1", "env.friction.p_high_to_low=0",
                 "env.friction.p_low_to_high=0", "env.friction.p_random_tiles=0", "env.domain_rand.push_max_vel=0.3"),
          "ice stage: uniform mu in [0.1, 0.15], pushes up to 0.3 m/s, 500 iterations"),
)

# The recipe of src/woi/checkpoints/cpu_woi.pt since session 31 (TRAINING.md items 62-63): the cpu preset's
# WoI from scratch through SHIPPED_WOI_CPU's stages on the preset's 2 PPO epochs, then WOI_FROM_WO_VLM_CPU's
# general mix and ice stage: 6400 iterations = 39.3M env steps, ≈ 1.3 h here. The shipped one branched
# its last 700 iterations off the 5700 (`--resume --reseed 1`), the best of three draws of them.
WOI_CPU: tuple[Stage, ...] = (Stage(1050, (), "preset defaults: learns to stand"), *SHIPPED_WOI_CPU[1:],
                              *WOI_FROM_WO_VLM_CPU)

# WOI_CPU with its ice stage keeping a fifth of the episodes on high friction (TRAINING.md items 45, 65): four
# fifths on uniform μ ∈ [0.1, 0.15] as before, one fifth on uniform μ ∈ [0.6, 1.0]. On ice alone two of three
# fresh draws of the stage lost the walk on μ = 1.0 (22 and 31 % success, mean of its last 10 checkpoints); with
# the high-μ fifth four of four kept it (87–98 %), and ice gained or held. Single checkpoints still dip, so a
# retrain picks among the stage's (`woi select`); picked, ice is level with the ice-only stage's picks (≈ 85 % on
# μ = 0.1) and every pick walks on μ = 1.0. The recipe to retrain with; WOI_CPU stays the shipped policy's.
# The ice stage's own overrides, then (later ones win) its floors split: the uniform type's range becomes the high
# fifth and the ice type draws the four fifths.
MIXED_ICE_STAGE = Stage(WOI_CPU[-1].until, (
    *WOI_CPU[-1].overrides, "env.friction.mu_range=[0.6,1.0]", "env.friction.distribution=uniform",
    "env.friction.p_ice=4.0", "env.friction.ice_range=[0.1,0.15]"),
    "ice stage, a fifth on high friction: 4/5 uniform mu in [0.1, 0.15], 1/5 in [0.6, 1.0], pushes up to 0.3 m/s")
WOI_CPU_MIXED_ICE: tuple[Stage, ...] = (*WOI_CPU[:-1], MIXED_ICE_STAGE)

SCHEDULES: dict[str, Schedule] = {"woi_cpu": Schedule("cpu", WOI_CPU),
                                  "woi_cpu_mixed_ice": Schedule("cpu", WOI_CPU_MIXED_ICE),
                                  "shipped_woi_cpu": Schedule("cpu", SHIPPED_WOI_CPU),
                                  "shipped_dwl_cpu": Schedule("cpu", SHIPPED_DWL_CPU),
                                  "woi_from_wo_vlm_cpu": Schedule(
                                      "cpu", WOI_FROM_WO_VLM_CPU, starts_at=5650,
                                      start_from="woi widen src/woi/checkpoints/cpu_wo_vlm.pt --add-mu-pred "
                                                 "--run-dir RUN_DIR, then --resume")}


def get_schedule(name: str) -> Schedule:
    if name not in SCHEDULES:
        raise ValueError(f"unknown schedule {name!r}; choose one of {sorted(SCHEDULES)}")
    return SCHEDULES[name]


def overrides_at(stages: tuple[Stage, ...], iteration: int) -> tuple[Stage, list[str]] | None:
    """(the stage that holds `iteration`, every override in force there), or None past the end.
    Overrides accumulate: a stage keeps the earlier stages' settings unless it sets them again."""
    in_force: list[str] = []
    for stage in stages:
        in_force.extend(stage.overrides)
        if iteration < stage.until:
            return stage, in_force
    return None
