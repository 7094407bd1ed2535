"""Training schedules: a run's config overrides as a function of the iteration.

The shipped policies were not trained with one fixed config: they were resumed with `--set` overrides
added along the way. A baseline or an ablation compared with them in the paper's tables
should get the same budget *and* the same schedule, so the schedule is data here and
`woi train --schedule NAME` replays it for any method, stage by stage, resumable at any point.

Names say what a schedule is: `shipped_<checkpoint>` is the recipe of a policy the package ships
(src/woi/checkpoints/<checkpoint>.pt); the others are recipes to retrain or continue with.
`woi config schedules` lists them with their stages.
"""

from __future__ import annotations

import hashlib
import json
import sys
from dataclasses import dataclass
from itertools import pairwise

from woi.configs.presets import CPU_BASE_NETWORK_OVERRIDES, CPU_NETWORK_OVERRIDES, ROBOT_MODEL_VARIANT_OF


@dataclass(frozen=True)
class Stage:
    """Train up to iteration `until` with these `--set` overrides (on top of all earlier stages')."""

    until: int
    overrides: tuple[str, ...] = ()
    note: str = ""


# The stages of every shipped ablation (cpu_wo_vlm.pt, ...) and of the WoI policy shipped before cpu_woi.pt
# iteration for iteration: 5700 iterations × 256 envs × 24 steps = 35.0M env steps (33.5M at
# the end of stage 8). Today's cpu_woi.pt is WOI_CPU below, these stages first. Its PPO ran 5 epochs (the cpu
# preset's default then); `--set train.ppo.num_learning_epochs=2` trains the schedule on today's default.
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
    # the policy conditions on μ, so ice gains without losing μ ≥ 0.3.
    Stage(5700, ("env.friction.mu_range=[0.1,0.15]", "env.friction.curriculum_steps=0",
                 "env.friction.p_uniform=1", "env.friction.p_high_to_low=0", "env.friction.p_low_to_high=0",
                 "env.friction.p_random_tiles=0", "env.domain_rand.push_max_vel=0.3"),
          "ice stage: uniform mu in [0.1, 0.15], pushes up to 0.3 m/s"),
)

# The lineage of src/woi/checkpoints/cpu_dwl.pt. On DWL's μ ∈ [0.2, 2.0] from the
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
    about: str = ""                   # what it is, in one line (`woi train --help`, `woi config schedules`)
    # The shipped checkpoints (src/woi/checkpoints/) this is the recipe of, each with its --method.
    ships: tuple[str, ...] = ()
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


# The lineage of an earlier shipped WoI policy: the shipped w/o VLM
# ablation (cpu_wo_vlm.pt, its 5650 on SHIPPED_WOI_CPU) continued as WoI with the μ_pred input added
# (`woi widen --add-mu-pred`), so its stages start at 5650: the general mix again, so that μ_pred varies
# and is learned, then the ice stage for twice its first length. 6400 iterations = 39.3M env steps.
# The same stages continue any other method's run of SHIPPED_WOI_CPU to that budget (`--resume` from its 5650 or
# 5700): Table 3 at the shipped policy's budget.
WOI_FROM_WO_VLM_CPU: tuple[Stage, ...] = (
    Stage(5900, ("env.friction.mu_range=[0.1,1.0]", "env.friction.p_uniform=0.4", "env.friction.p_high_to_low=0.25",
                 "env.friction.p_low_to_high=0.15", "env.friction.p_random_tiles=0.2",
                 "env.domain_rand.push_max_vel=1.0", "train.eval_interval=0"),
          "the general mix (log-uniform mu in [0.1, 1.0], transitions, 1 m/s pushes) with mu_pred"),
    Stage(6400, ("env.friction.mu_range=[0.1,0.15]", "env.friction.p_uniform=1", "env.friction.p_high_to_low=0",
                 "env.friction.p_low_to_high=0", "env.friction.p_random_tiles=0", "env.domain_rand.push_max_vel=0.3"),
          "ice stage: uniform mu in [0.1, 0.15], pushes up to 0.3 m/s, 500 iterations"),
)

# The recipe of the cpu policy shipped before the friction-aware one (git show 3ddeeb5:src/woi/checkpoints/cpu_woi.pt):
# the cpu preset's WoI from scratch through SHIPPED_WOI_CPU's stages on the preset's 2 PPO epochs, then
# WOI_FROM_WO_VLM_CPU's general mix and ice stage: 6400 iterations = 39.3M env steps, ≈ 1.3 h here. That one
# branched its last 700 iterations off the 5700 (`--resume --reseed 1`), the best of three draws of them. Its
# ice-only last stage made it an ice specialist: μ_est 0.12–0.13 on every floor, 0.4 m/s everywhere.
WOI_CPU: tuple[Stage, ...] = (Stage(1050, (), "preset defaults: learns to stand"), *SHIPPED_WOI_CPU[1:],
                              *WOI_FROM_WO_VLM_CPU)

# WOI_CPU with its ice stage keeping a fifth of the episodes on high friction: four
# fifths on uniform μ ∈ [0.1, 0.15] as before, one fifth on uniform μ ∈ [0.6, 1.0]. On ice alone two of three
# fresh draws of the stage lost the walk on μ = 1.0 (22 and 31 % success, mean of its last 10 checkpoints); with
# the high-μ fifth four of four kept it (87–98 %), and ice gained or held. Single checkpoints still dip, so a
# retrain picks among the stage's (`woi select`); picked, ice is level with the ice-only stage's picks (≈ 85 % on
# μ = 0.1) and every pick walks on μ = 1.0.
# The ice stage's own overrides, then (later ones win) its floors split: the uniform type's range becomes the high
# fifth and the ice type draws the four fifths.
MIXED_ICE_STAGE = Stage(WOI_CPU[-1].until, (
    *WOI_CPU[-1].overrides, "env.friction.mu_range=[0.6,1.0]", "env.friction.distribution=uniform",
    "env.friction.p_ice=4.0", "env.friction.ice_range=[0.1,0.15]"),
    "ice stage, a fifth on high friction: 4/5 uniform mu in [0.1, 0.15], 1/5 in [0.6, 1.0], pushes up to 0.3 m/s")
WOI_CPU_MIXED_ICE: tuple[Stage, ...] = (*WOI_CPU[:-1], MIXED_ICE_STAGE)

# A friction-aware recipe: what the estimator fine-tunes of the shipped policy showed, built in from the start.
# The estimator reads 25 steps (0.5 s, more than a stride; 5 steps let it learn the range but shrink it toward the
# middle), the gait clock is paid enough to be followed (contact ×5.6: 0.42 s stances on high friction from
# scratch, where the preset's weight taps at 0.12 s), tracking is sharp and strong (the fine-tunes' speed), the
# speed target is capped by μ_contact once the walk is there (so slow on ice is no loss), and no stage is on
# one friction: the last keeps the general mix with an ice third, so μ_est and μ_pred stay informative.
AWARE_CPU: tuple[Stage, ...] = (
    Stage(1050, ("env.observations.estimator_history_length=25", "env.rewards.scales.contact=1.0"),
          "preset defaults, 25-step estimator window, gait clock x5.6: learns to stand"),
    # With the clock at ×5.6 the run stepped in place from here on, under the shipped recipe's wide tracking (σ 0.5)
    # and under sharp, strong tracking alike (0.1–0.8 m per episode at 1100–1900, where the shipped run walked
    # 2.7 m at 1800): the clock at half that weight once standing is learnt, and tracking sharp and strong.
    Stage(1825, ("env.rewards.scales.contact=0.5", "env.rewards.tracking_sigma=0.25",
                 "env.rewards.scales.tracking_lin_vel=2.0", "env.friction.curriculum_steps=120000"),
          "gait clock x2.8, sharp, strong velocity tracking; slower curriculum"),
    *SHIPPED_WOI_CPU[2:4],
    Stage(4050, ("env.rewards.scales.termination=-100", "train.eval_interval=300",
                 "env.rewards.safe_speed_per_mu=5.0"),
          "fall penalty; speed target capped at 5 x mu (0.5 m/s on ice)"),
    Stage(4700, ("train.ppo.entropy_coef=0.002",), "less action noise"),
    *SHIPPED_WOI_CPU[6:8],
    Stage(6400, ("env.friction.mu_range=[0.1,1.0]", "env.friction.distribution=uniform", "env.friction.p_uniform=0.4",
                 "env.friction.p_high_to_low=0.25", "env.friction.p_low_to_high=0.15",
                 "env.friction.p_random_tiles=0.2", "env.friction.p_ice=0.5", "env.friction.ice_range=[0.1,0.15]",
                 "env.friction.curriculum_steps=0", "env.domain_rand.push_max_vel=0.5"),
          "the general mix (uniform mu in [0.1, 1.0], transitions both ways) with an ice third, 0.5 m/s pushes"),
)

# The recipe of src/woi/checkpoints/cpu_woi.pt: cpu_woi_aware to 6400, then two short stages that lift ice with no
# single-friction stage. The cap at 4 × μ with half the episodes on ice holds the ice walk (63 → 92 % on μ = 0.1 at
# 100 episodes); yaw tracking doubled cuts the spin-outs that were most of its ice falls (4.6 → 3.0 % of episodes).
# Its 6950 ships, `woi select`'s pick of the stage's last four. No third stage: both tracking terms at 4.0 after it
# (the 29-DoF route's last stage) made it 1 s faster and 3–4 points worse on ice.
AWARE_FT4_STAGE = Stage(6700, ("env.rewards.safe_speed_per_mu=4.0", "env.friction.p_ice=1.0",
                               "train.eval_interval=0"), "speed cap 4 x mu (0.4 m/s on ice), half the episodes on ice")
AWARE_YAW_CPU: tuple[Stage, ...] = (
    *AWARE_CPU, AWARE_FT4_STAGE,
    Stage(6950, ("env.rewards.scales.tracking_ang_vel=3.0",), "yaw tracking x2: its ice falls were spin-outs"),
)

# cpu_woi_aware with legged_gym's air-time term from the moment walking is learnt: on the aware recipe the policy taps
# (0.10 s stances, 0.08 s swings), and as a fine-tune neither the clock, single stance nor this term moved it. At 10
# it still tapped at 2150 (0.14 s stances, 0.06 s swings on μ = 1.0); at 30 a tap costs about as much as tracking pays.
AWARE_AIR_TIME_CPU: tuple[Stage, ...] = (
    AWARE_CPU[0],
    Stage(AWARE_CPU[1].until, (*AWARE_CPU[1].overrides, "env.rewards.scales.feet_air_time=30.0"),
          AWARE_CPU[1].note + "; swings under 0.3 s cost at touchdown (feet_air_time)"),
    *AWARE_CPU[2:])

# The shipped recipe with the gait clock kept at x5.6 once standing is learnt, and the mirror loss from then on. The
# shipped recipe halves the clock at 1050 and the policy taps within 150 iterations (stances 0.40 -> 0.18 s on
# mu = 1.0); kept, stances stay 0.42-0.48 s with half the slip at 1400, and the mirror loss keeps the walk
# symmetric (the shipped policy's right knee is 0.2 rad more bent). Its first stage is the shipped recipe's.
CLOCK_CPU: tuple[Stage, ...] = (
    AWARE_CPU[0],
    Stage(AWARE_CPU[1].until,
          (*(o for o in AWARE_CPU[1].overrides if not o.startswith("env.rewards.scales.contact=")),
           "train.symmetry.mirror_loss_coeff=1.0"),
          "gait clock kept at x5.6, mirror loss; sharp, strong velocity tracking; slower curriculum"),
    *AWARE_YAW_CPU[2:])

# The shipped ablations were trained on the base network sizes (Table 3's); the cpu preset's WoI network is
# smaller since, so their recipe sets the base sizes back in its first stage (no-ops for the baselines' MLPs).
SHIPPED_CPU_ABLATIONS: tuple[Stage, ...] = (
    Stage(SHIPPED_WOI_CPU[0].until, (*SHIPPED_WOI_CPU[0].overrides, *CPU_BASE_NETWORK_OVERRIDES),
          SHIPPED_WOI_CPU[0].note + ", base network sizes"),
    *SHIPPED_WOI_CPU[1:])

# The LeggedGym-style baseline (src/woi/checkpoints/cpu_legged_gym.pt):
# the tracking settings the WoI run reached in its second stage, from the start, on 5 PPO epochs; its 2400
# ships (the best of four candidates on a walking evaluation).
SHIPPED_LEGGED_GYM_CPU: tuple[Stage, ...] = (
    Stage(2400, ("train.ppo.num_learning_epochs=5", "env.rewards.tracking_sigma=0.5",
                 "env.rewards.scales.tracking_lin_vel=1.5"),
          "LeggedGym-style: wider, stronger velocity tracking from the start, 5 PPO epochs"),
)

# The recipe of src/woi/checkpoints/paper_woi.pt, the first 29-DoF policy: cpu_woi_aware's 6400 fine-tuned 300
# iterations on the cpu preset (speed cap 4 × μ, half the episodes on ice: results/aware_s0/ft4_06700.pt), widened
# to the paper preset and continued with the same settings to 9000, then with yaw tracking doubled to 11850, then
# with speed tracking raised too to 14390, then with both tracking terms at 4.0 to 16150, which ships (`woi
# select`'s pick of the last stage's checkpoints). The first stage's overrides give the paper preset what the
# widened checkpoint carries from the cpu run: its network, envs, PPO and reward settings.
SHIPPED_PAPER_WOI: tuple[Stage, ...] = (
    Stage(9000, ("env.num_envs=256", "train.ppo.num_learning_epochs=2", "train.ppo.entropy_coef=0.002",
                 "train.max_iterations=3000", *CPU_NETWORK_OVERRIDES, "env.observations.estimator_history_length=25",
                 "env.friction.curriculum_start_low=0.6", "env.friction.p_ice=1.0", "env.domain_rand.push_max_vel=0.5",
                 "env.rewards.safe_speed_per_mu=4.0", "env.rewards.scales.tracking_lin_vel=2.0",
                 "env.rewards.scales.tracking_ang_vel=1.5", "env.rewards.scales.contact=0.5",
                 "env.rewards.scales.feet_slip=-0.3", "env.rewards.scales.termination=-300"),
          "the cpu fine-tune's network, envs, PPO and rewards on the 29-DoF robot"),
    Stage(11850, ("env.rewards.scales.tracking_ang_vel=3.0",), "yaw tracking x2: its ice falls were spin-outs"),
    Stage(14390, ("env.rewards.scales.tracking_lin_vel=3.0",), "speed tracking x1.5: it walked 0.63 m/s on μ = 0.5"),
    Stage(16150, ("env.rewards.scales.tracking_ang_vel=4.0", "env.rewards.scales.tracking_lin_vel=4.0"),
          "both tracking terms x4/3: staying up pays more, at the same speed-to-yaw balance"),
)

SCHEDULES: dict[str, Schedule] = {
    "shipped_cpu_woi": Schedule(
        "cpu", AWARE_YAW_CPU,
        "the shipped WoI policy's recipe: cpu_woi_aware, then the speed cap at 4 x mu with more ice, then yaw "
        "tracking x2, from scratch to 6950 (42.7M env steps)",
        ships=("cpu_woi.pt --method woi",)),
    "cpu_woi_ice": Schedule(
        "cpu", WOI_CPU,
        "the WoI policy shipped before the friction-aware one: an ice-only last stage, so it reads ice and walks "
        "0.4 m/s on every floor (to 6400)"),
    "shipped_cpu_ablations": Schedule(
        "cpu", SHIPPED_CPU_ABLATIONS,
        "the shipped ablations' recipe (base network, 5 PPO epochs, to 5700): Table 3 for any --method",
        ships=("cpu_wo_vlm.pt --method wo_vlm", "cpu_wo_estimator.pt --method wo_estimator",
               "cpu_wo_both.pt --method wo_both", "cpu_woi_1dcnn.pt --method woi_1dcnn",
               "cpu_woi_lstm.pt --method woi_lstm")),
    "shipped_cpu_dwl": Schedule(
        "cpu", SHIPPED_DWL_CPU, "the shipped DWL-style baseline's recipe: LeggedGym's μ range, then DWL's",
        ships=("cpu_dwl.pt --method dwl",)),
    "shipped_cpu_legged_gym": Schedule(
        "cpu", SHIPPED_LEGGED_GYM_CPU, "the shipped LeggedGym-style baseline's recipe, to 2400",
        ships=("cpu_legged_gym.pt --method legged_gym",)),
    "cpu_woi_mixed_ice": Schedule(
        "cpu", WOI_CPU_MIXED_ICE,
        "cpu_woi_ice with a fifth of its ice stage on high friction (surer on μ = 1.0 than cpu_woi_ice)"),
    "cpu_woi_aware": Schedule(
        "cpu", AWARE_CPU,
        "a friction-aware WoI from scratch: 25-step estimator, gait clock, mu-capped speed, no single-friction "
        "stage (to 6400)"),
    "cpu_woi_aware_air_time": Schedule(
        "cpu", AWARE_AIR_TIME_CPU,
        "an experiment, not a recipe to use: cpu_woi_aware with legged_gym's air-time term from 1050 (longer stances "
        "on high friction, more falls everywhere)"),
    "cpu_woi_clock": Schedule(
        "cpu", CLOCK_CPU,
        "an experiment: shipped_cpu_woi with the gait clock kept at x5.6 and the mirror loss from 1050 (to 6950)"),
    "shipped_paper_woi": Schedule(
        "paper", SHIPPED_PAPER_WOI,
        "the shipped 29-DoF policy's recipe: a friction-aware cpu fine-tune widened to the paper preset, "
        "6700 -> 16150",
        ships=("paper_woi.pt --method woi",), starts_at=6700,
        start_from="woi widen results/aware_s0/ft4_06700.pt --preset paper --run-dir RUN_DIR, then --resume"),
    "cpu_woi_from_wo_vlm": Schedule(
        "cpu", WOI_FROM_WO_VLM_CPU,
        "cpu_woi_ice's last 700 iterations, continuing a w/o VLM run (woi widen --add-mu-pred) or a "
        "run of the ablations' stages (--resume from its 5650 or 5700)",
        starts_at=5650,
        # The shipped cpu_wo_vlm.pt is a slim policy (no critic or optimiser); its full training checkpoint is
        # the file as committed before the slimming.
        start_from="git show 902fd21:src/woi/checkpoints/cpu_wo_vlm.pt > wo_vlm_full.pt; "
                   "woi widen wo_vlm_full.pt --add-mu-pred --run-dir RUN_DIR, then --resume"),
}

# Old names, kept for run dirs and commands that use them: a rename (the same schedule), or the ablations'
# stages on the preset's own network, which the shipped ablations' recipe replaced.
RENAMED = {"woi_cpu": "cpu_woi_ice", "shipped_dwl_cpu": "shipped_cpu_dwl",
           "woi_cpu_mixed_ice": "cpu_woi_mixed_ice", "woi_from_wo_vlm_cpu": "cpu_woi_from_wo_vlm"}
RETIRED = {"shipped_woi_cpu": (
    Schedule("cpu", SHIPPED_WOI_CPU, "the ablations' stages on the preset's own network"),
    "the shipped ablations' stages on the preset's own network (the lean one for WoI); the shipped ablations' "
    "recipe, with their base network, is shipped_cpu_ablations")}


def stages_digest(schedule: Schedule) -> str:
    """A short fingerprint of a schedule's stages: a run dir keeps it, so a resume notices a recipe that
    changed under the same name."""
    stages = [[s.until, list(s.overrides)] for s in schedule.stages]
    return hashlib.sha256(json.dumps([schedule.starts_at, stages]).encode()).hexdigest()[:12]


def schedule_with_stages(digest: str) -> str | None:
    """Today's name of the schedule whose stages have this fingerprint, if one has."""
    known = [*SCHEDULES.items(), *((name, schedule) for name, (schedule, _) in RETIRED.items())]
    return next((name for name, s in known if stages_digest(s) == digest), None)


def schedule_name_today(name: str) -> str:
    """The schedule's name today (an old name's new one)."""
    return RENAMED.get(name, name)


def get_schedule(name: str) -> Schedule:
    """The schedule called `name`; an old name still works, with a line on stderr saying what replaced it."""
    if name in RENAMED:
        print(f"note: schedule {name!r} is now called {RENAMED[name]!r}; the old name will go", file=sys.stderr)
        name = RENAMED[name]
    if name in RETIRED:
        schedule, note = RETIRED[name]
        print(f"note: schedule {name!r} is deprecated: {note}", file=sys.stderr)
        return schedule
    if name not in SCHEDULES:
        raise ValueError(f"unknown schedule {name!r}; choose one of {', '.join(SCHEDULES)} "
                         "(woi config schedules lists them)")
    return SCHEDULES[name]


def describe(name: str, schedule: Schedule) -> str:
    """The schedule, its stages and what it ships, as lines to print."""
    lines = [f"{name}: {schedule.about} (preset {schedule.preset}, to {schedule.stages[-1].until})"]
    if schedule.ships:
        lines.append("  ships: " + "; ".join(f"src/woi/checkpoints/{s}" for s in schedule.ships))
    if schedule.starts_at:
        lines.append(f"  continues a run at iteration {schedule.starts_at}: {schedule.start_from}")
    start = schedule.starts_at
    for stage in schedule.stages:
        lines.append(f"  {start:>5} -> {stage.until:<5} {stage.note}")
        if stage.overrides:
            lines.append("                 " + " ".join(stage.overrides))
        start = stage.until
    return "\n".join(lines)


def overrides_at(stages: tuple[Stage, ...], iteration: int) -> tuple[Stage, list[str]] | None:
    """(the stage that holds `iteration`, every override in force there), or None past the end.
    Overrides accumulate: a stage keeps the earlier stages' settings unless it sets them again."""
    in_force: list[str] = []
    for stage in stages:
        in_force.extend(stage.overrides)
        if iteration < stage.until:
            return stage, in_force
    return None
