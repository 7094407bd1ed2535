"""`woi train`, `woi widen`, `woi slim`, `woi export` and `woi curves`."""

from __future__ import annotations

import argparse
import contextlib
import inspect
import io
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from woi.configs.presets import METHODS, PRESETS, experiment
from woi.envs.config import EnvConfig
from woi.rl.config import TrainConfig
from woi.rl.experiment import (
    ConfigError,
    Experiment,
    apply_overrides,
    experiment_dict,
    field_at,
    parse_value,
    set_field,
    validate,
    write_stage_config,
)
from woi.sim.backends import BACKENDS

DEFAULT_ITERATIONS = 1500
SCHEDULE_MARKER = "schedule.json"   # in a run dir: the --schedule it follows, checked on --resume
parse_override_value = parse_value  # how `--set` reads a value (the name schedules' tests use)
__all__ = ["apply_overrides", "parse_override_value", "TrainCommand", "register"]


@dataclass
class TrainCommand:
    """PPO training of a friction-aware G1 policy (or a baseline / ablation), stage by stage.

    Every config field (--env.*, --train.*) is a flag here, with its type and the default of the
    --preset/--method shown; `--set PATH=VALUE ...` sets the same fields by dotted path. Both apply on top
    of every stage of a --schedule and of a resumed run's own config (give them again when resuming), and
    are kept in the run's checkpoints. Reward terms the defaults leave out (feet_clearance, ...) are set with
    --set env.rewards.scales.NAME=VALUE. The run dir keeps each stage's resolved config in config/;
    `woi config show RUN_DIR` prints the latest."""

    preset: Literal[PRESETS] = "cpu"
    """robot model and physics: cpu (12 leg DoF, 2 CPU cores), cpu_waist (+ waist yaw), paper (29 DoF, GPU)"""
    method: Literal[METHODS] = "woi"
    """policy architecture, observations and friction range (paper Table 1 and its ablations)"""
    schedule: str | None = None
    """replay a recipe's overrides by iteration (listed above; `woi config schedules` shows their stages)"""
    iterations: int | None = None
    """PPO iterations to run (none: 1500; not with --schedule, which says where training stops)"""
    time_limit: float | None = None
    """stop after this many minutes (after at least one iteration; no new stage starts past it)"""
    num_envs: int | None = None
    """parallel envs (sets env.num-envs)"""
    steps_per_env: int | None = None
    """rollout steps per env and iteration (sets train.num-steps-per-env)"""
    lr: float | None = None
    """PPO learning rate (sets train.ppo.learning-rate)"""
    save_interval: int | None = None
    """iterations between checkpoints (sets train.save-interval)"""
    seed: int = 0
    """seed of a new run"""
    run_dir: str | None = None
    """default runs/<preset>_<method>_s<seed>"""
    resume: bool = False
    """continue the run in --run-dir from its latest checkpoint, on the config it saved"""
    reseed: int | None = None
    """with --resume: branch the run, drawing from this seed instead of the checkpoint's random state"""
    logger: Literal["tensorboard", "wandb"] | None = None
    """sets train.logger"""
    update_threads: int | None = None
    """torch threads for the PPO update (sets train.update-threads; 0: all cores; 1 beside another run)"""
    backend: Literal[BACKENDS] = "mujoco_cpu"
    """physics: native MuJoCo on CPU threads, or MuJoCo Warp (on the GPU when there is one)"""
    set: tuple[str, ...] = ()
    """PATH=VALUE ...: config fields by dotted path, type-checked (env.rewards.tracking_sigma=0.5 env.nthread=1)"""
    env: EnvConfig = field(default_factory=EnvConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


def _peek(argv: list[str], flag: str, default: str, choices) -> str:
    """The last value of `flag` in `argv` (to pick the defaults the help shows; tyro checks it)."""
    value = default
    for i, token in enumerate(argv):
        if token == flag and i + 1 < len(argv):
            value = argv[i + 1]
        elif token.startswith(flag + "="):
            value = token.split("=", 1)[1]
    return value if value in choices else default


def _one_line(text: str) -> str:
    """tyro's boxed error as one line: its message, what the flag expects, the flag it may have meant."""
    rows = [line.strip().strip("│╭╮╰╯").strip() for line in text.splitlines()]
    body, rest = [], []
    for i, row in enumerate(rows[1:], 1):
        if row and set(row) <= set("─ "):
            rest = rows[i + 1:]
            break
        if row:
            body.append(row)
    message = (" ".join(body) or (rows[-1] if rows else "bad arguments")).rstrip(".")
    hints = [r for r in rest if r and not set(r) <= set("─ ")]
    if "Argument helptext:" in hints and hints.index("Argument helptext:") + 1 < len(hints):
        message += f" (expected {hints[hints.index('Argument helptext:') + 1]})"
    if "Perhaps you meant:" in hints and hints.index("Perhaps you meant:") + 1 < len(hints):
        message += f" (perhaps {hints[hints.index('Perhaps you meant:') + 1]})"
    return message + "; `woi train --help` lists every option"


def _schedules_help() -> str:
    from woi.rl.schedule import SCHEDULES  # noqa: PLC0415
    return "Schedules (--schedule):\n" + "\n".join(f"  {name}: {s.about}" for name, s in SCHEDULES.items())


def parse_train_args(argv: list[str]) -> tuple[TrainCommand, list[str]]:
    """The command line as a TrainCommand (tyro), and the dotted paths of the config fields it gave as
    --env.* / --train.* flags. A bad value or unknown flag is one ConfigError line (WOI_DEBUG=1: tyro's own
    report); --help prints every field with its type and the preset's default, and exits."""
    import tyro  # noqa: PLC0415 — keeps `woi --help` fast

    if argv.count("--set") > 1:   # argparse-style: a second --set would replace the first without a word
        raise ConfigError(f"--set given {argv.count('--set')} times: give it once, followed by every PATH=VALUE")
    base = experiment(_peek(argv, "--preset", "cpu", PRESETS), _peek(argv, "--method", "woi", METHODS))
    default = TrainCommand(preset=base.preset, method=base.method, env=base.env, train=base.train)
    description = inspect.cleandoc(TrainCommand.__doc__) + "\n\n" + _schedules_help()
    kwargs = dict(default=default, args=argv, prog="woi train", description=description)
    if os.environ.get("WOI_DEBUG"):
        args = tyro.cli(TrainCommand, **kwargs)
    else:
        err = io.StringIO()
        try:
            with contextlib.redirect_stderr(err):
                args = tyro.cli(TrainCommand, **kwargs)
        except SystemExit as stop:
            if stop.code in (0, None):
                raise
            raise ConfigError(_one_line(err.getvalue())) from None
    given: list[str] = []
    parsed = Experiment(args.preset, args.method, args.env, args.train)
    for token in argv:
        if token == "--":
            break
        if not token.startswith(("--env.", "--train.")):
            continue
        parts = token[2:].split("=", 1)[0].replace("-", "_").split(".")
        path = ".".join(parts)
        if parts[-1].startswith("no_"):   # tyro's --x.no-flag for a bool field x.flag
            try:
                field_at(parsed, path)
            except ConfigError:
                path = ".".join([*parts[:-1], parts[-1][3:]])
        if path not in given:
            given.append(path)
    return args, given


def _check_counts(args: TrainCommand) -> None:
    """The shortcut flags' values, refused when they cannot be meant (a 0 is a value, not 'the default')."""
    for flag, value, low in (("--iterations", args.iterations, 1), ("--num-envs", args.num_envs, 1),
                             ("--steps-per-env", args.steps_per_env, 1), ("--save-interval", args.save_interval, 1),
                             ("--update-threads", args.update_threads, 0)):
        if value is not None and value < low:
            raise SystemExit(f"{flag} {value}: must be >= {low}")
    for flag, value in (("--lr", args.lr), ("--time-limit", args.time_limit)):
        if value is not None and not 0 < value < float("inf"):
            raise SystemExit(f"{flag} {value}: must be a number > 0")


def _load_latest(args: TrainCommand, latest: Path) -> dict:
    from woi.rl.checkpoint import load_checkpoint, require_training_checkpoint  # noqa: PLC0415
    return require_training_checkpoint(load_checkpoint(latest, args.preset, args.method), latest, "--resume")


def _experiment(args: TrainCommand, given: list[str], checkpoint: dict | None, overrides: list[str],
                source: str = "checkpoint") -> Experiment:
    """The run's config: its `checkpoint`'s when resuming (not today's defaults), else the preset's;
    then the shortcut flags, the stage's `overrides`, and the command line's config flags and `--set`."""
    if checkpoint is not None:
        from woi.rl.policy import experiment_from_checkpoint  # noqa: PLC0415
        exp = experiment_from_checkpoint(checkpoint, source)
        if args.reseed is not None:
            exp.train.seed = args.reseed
    else:
        exp = experiment(args.preset, args.method)
        exp.train.seed = args.seed
    shortcuts = {"env.num_envs": args.num_envs, "train.num_steps_per_env": args.steps_per_env,
                 "train.ppo.learning_rate": args.lr, "train.save_interval": args.save_interval,
                 "train.update_threads": args.update_threads, "train.logger": args.logger}
    for path, value in shortcuts.items():
        if value is not None:
            set_field(exp, path, value)
    apply_overrides(exp, overrides)
    parsed = Experiment(args.preset, args.method, args.env, args.train)
    for path in given:
        set_field(exp, path, field_at(parsed, path)[1])
    apply_overrides(exp, list(args.set))
    validate(exp)
    return exp


def _as_assignments(args: TrainCommand, given: list[str]) -> list[str]:
    """The config flags the command line gave, as `--set` would write them."""
    parsed = Experiment(args.preset, args.method, args.env, args.train)
    return [f"{path}={json.dumps(field_at(parsed, path)[1], separators=(',', ':'))}" for path in given]


def _train(namespace: argparse.Namespace) -> int:
    """Train stage by stage. A `--schedule` (woi.rl.schedule) supplies the stages and says where to
    stop; a plain run is one stage of `--iterations` more with no overrides. Resuming picks up inside
    the current stage. `--time-limit` (counted from the call's start) stops training after at least one
    iteration and starts no new stage once it has passed. `--set` and the config flags apply on top of
    every stage of this call (give them again when resuming)."""
    import time  # noqa: PLC0415

    from woi.eval.selection import PeriodicSelection  # noqa: PLC0415 — the command hands training its judge
    from woi.rl.schedule import Stage, overrides_at, schedule_name_today, schedule_with_stages, stages_digest  # noqa: PLC0415
    from woi.rl.trainer import Trainer  # noqa: PLC0415 — keeps `woi --help` fast

    args, given = parse_train_args(list(namespace.argv))
    _check_counts(args)
    run_dir = Path(args.run_dir or f"runs/{args.preset}_{args.method}_s{args.seed}")
    latest = run_dir / "checkpoints" / "latest.pt"
    if args.resume and not latest.exists():
        raise SystemExit(f"--resume: no checkpoint at {latest} (start the run without --resume, or give its --run-dir)")
    if not args.resume and latest.exists():
        raise SystemExit(f"{run_dir} already holds a run; pass --resume to continue it or choose --run-dir")
    name = schedule_name_today(args.schedule) if args.schedule else None
    marker = run_dir / SCHEDULE_MARKER
    record = json.loads(marker.read_text()) if args.resume and marker.exists() else {}
    followed, digest = record.get("schedule"), record.get("stages")
    schedule = _checked_schedule(args) if args.schedule else None
    # A schedule run resumed without its schedule would train past the end with its last settings; one
    # resumed under a name that now holds other stages (renamed, replaced) would change recipe mid-way.
    # The run dir keeps a fingerprint of the stages it began with; an older one only the name.
    if digest is not None and (schedule is None or stages_digest(schedule) != digest):
        now = schedule_with_stages(digest)
        raise SystemExit(f"{run_dir} began schedule {followed!r} on stages "
                         + (f"that are schedule {now!r}'s today: resume it with --schedule {now}" if now else
                            "that no schedule has today: continue it with --iterations and --set"))
    if digest is None and followed is not None and schedule_name_today(followed) != name:
        raise SystemExit(f"{run_dir} follows schedule {followed!r}: "
                         f"resume it with --schedule {schedule_name_today(followed)}")
    deadline = time.time() + args.time_limit * 60 if args.time_limit else None
    if args.reseed is not None and not args.resume:
        raise SystemExit(f"--reseed {args.reseed}: only with --resume (a new run takes --seed)")
    checkpoint = _load_latest(args, latest) if args.resume else None
    reseed = args.reseed is not None   # only the first stage of this call branches; later ones continue
    start = checkpoint["iteration"] if checkpoint is not None else 0
    stages = None
    if schedule is not None:
        if start < schedule.starts_at:
            raise SystemExit(f"schedule {args.schedule} continues a trained run at iteration {schedule.starts_at} "
                             f"({schedule.start_from}); this run is at {start}")
        stages = schedule.stages
    if stages is None:
        stages = (Stage(start + (DEFAULT_ITERATIONS if args.iterations is None else args.iterations)),)
    # Every stage's config is built (and checked) before anything is written to the run dir.
    for stage in stages:
        if stage.until > start:
            _experiment(args, given, checkpoint, overrides_at(stages, stage.until - 1)[1], str(latest))
    if schedule is not None:
        # Recorded once every check has passed, so that a resume without the schedule is refused.
        run_dir.mkdir(parents=True, exist_ok=True)
        marker.write_text(json.dumps({"schedule": followed or args.schedule, "stages": stages_digest(schedule)}))
    iteration = start
    while (found := overrides_at(stages, iteration)) is not None:
        stage, overrides = found
        exp = _experiment(args, given, checkpoint, overrides, str(latest))
        trainer = Trainer(exp, run_dir, resume=checkpoint is not None, backend=args.backend, checkpoint=checkpoint,
                          reseed=reseed, evaluate=PeriodicSelection.of(exp))
        reseed = False
        if trainer.is_main:
            index = stages.index(stage) + 1
            stem = f"stage_{index:02d}_until_{stage.until:05d}" if schedule is not None else \
                f"run_until_{stage.until:05d}"
            record = {"schedule": name, "stage": index if schedule is not None else None, "note": stage.note,
                      "overrides": overrides, "set": [*_as_assignments(args, given), *args.set],
                      "experiment": experiment_dict(exp)}
            write_stage_config(run_dir, stem, record, trainer.iteration)
        print(f"run dir: {run_dir}: iterations {trainer.iteration} -> {stage.until} "
              f"({trainer.env_steps} env steps so far)")
        if args.schedule:
            print(f"schedule {name}: {stage.note or 'next stage'} "
                  f"({' '.join(stage.overrides) or 'no new overrides'})")
        # learn() stops at the limit after at least one iteration, agreed across ranks
        left_s = None if deadline is None else max(deadline - time.time(), 0.0)
        trainer.learn(stage.until - trainer.iteration, time_limit_s=left_s)
        trainer.close()
        _print_done(trainer)
        if trainer.iteration < stage.until or trainer.interrupted:   # the checkpoint holds the place
            return 0
        iteration = trainer.iteration
        if iteration >= stages[-1].until:   # the last stage is done
            break
        if deadline is not None and time.time() >= deadline:
            print("time limit reached before the next stage; resume with the same command and --resume")
            return 0
        checkpoint = _load_latest(args, latest)
    print(f"{f'schedule {name}' if args.schedule else 'run'} complete at iteration {iteration}")
    return 0


def _checked_schedule(args: TrainCommand):
    """The `--schedule`, checked against the command line."""
    from woi.rl.schedule import get_schedule  # noqa: PLC0415

    if args.iterations is not None:
        raise SystemExit(f"--iterations {args.iterations} with --schedule {args.schedule}: "
                         "the schedule says where training stops; drop --iterations")
    schedule = get_schedule(args.schedule)
    if not schedule.fits(args.preset):
        raise SystemExit(f"schedule {args.schedule} is tuned for --preset {schedule.preset}, "
                         f"not {args.preset}")
    if args.num_envs or args.steps_per_env:
        print("note: --num-envs/--steps-per-env change the env steps per iteration: the schedule's "
              "stages (iterations) no longer match its budget in env steps")
    return schedule


def _print_done(trainer) -> None:
    last = trainer.history[-1] if trainer.history else {}
    print(f"done: iteration {trainer.iteration}, {trainer.env_steps} env steps, "
          f"{trainer.wall_seconds / 3600:.2f} h, mean reward {last.get('mean_reward', float('nan')):.3f}")


def _export(args: argparse.Namespace) -> int:
    from woi.rl.export import export_paths, export_policy  # noqa: PLC0415
    from woi.utils.files import refuse_existing  # noqa: PLC0415
    refuse_existing(*export_paths(args.checkpoint, args.out), force=args.force)
    paths = export_policy(args.checkpoint, args.out)
    for p in paths:
        print(p)
    return 0


def _curves(args: argparse.Namespace) -> int:
    from woi.rl.curve import load_history, plot_curves, window_means  # noqa: PLC0415
    labels = args.labels or [Path(src).stem if Path(src).is_file() else Path(src).name for src in args.sources]
    if len(labels) != len(args.sources):
        raise SystemExit(f"--labels: {len(labels)} labels for {len(args.sources)} runs")
    if len(set(labels)) != len(labels):
        raise SystemExit(f"--labels: {labels} has duplicates; name each run with --labels")
    histories = {label: load_history(src) for label, src in zip(labels, args.sources)}
    print(plot_curves(histories, args.out, x=args.x, smooth=args.smooth))
    if args.at:
        print(f"mean over the {args.window} iterations up to each: reward (episode length)")
        for label, history in histories.items():
            cells = [f"{r['iteration']}: {r['mean_reward']:.2f} ({r['mean_episode_length']:.0f})"
                     for r in window_means(history, args.at, args.window)]
            print(f"  {label}: " + ("; ".join(cells) or "none of these iterations reached"))
    return 0


def _widen(args: argparse.Namespace) -> int:
    from woi.rl.checkpoint import load_checkpoint, require_training_checkpoint, save_checkpoint  # noqa: PLC0415
    from woi.rl.curve import reset_curve  # noqa: PLC0415
    from woi.rl.schedule import SCHEDULES  # noqa: PLC0415
    from woi.rl.widen import add_mu_pred, widen_checkpoint  # noqa: PLC0415

    if (args.preset is None) == (not args.add_mu_pred):
        raise SystemExit("woi widen: give exactly one of --preset (more joints) and --add-mu-pred (the μ_pred input)")
    latest = Path(args.run_dir) / "checkpoints" / "latest.pt"
    if latest.exists():
        raise SystemExit(f"{args.run_dir} already holds a run; choose another --run-dir")
    old = require_training_checkpoint(load_checkpoint(args.checkpoint), args.checkpoint, "woi widen")
    if args.add_mu_pred:
        state = add_mu_pred(old)
        what = f"{old['method']} -> {state['method']} (μ_pred's weights start at zero)"
    else:
        state = widen_checkpoint(old, args.preset)
        what = f"widened to {args.preset} ({old['num_actions']} -> {state['num_actions']} actions)"
    save_checkpoint(state, latest)
    reset_curve(args.run_dir, _source_curve(Path(args.checkpoint), old))   # the new run continues the old one's curve
    resume = f"woi train --preset {state['preset']} --method {state['method']} --run-dir {args.run_dir} --resume"
    print(f"wrote {latest}: {old['preset']}/{old['method']} iteration {old['iteration']} {what}. Continue it with\n"
          f"  {resume} --iterations N")
    # a schedule written to continue a run from exactly this iteration (the shipped recipe's, say)
    for name, schedule in SCHEDULES.items():
        if schedule.starts_at and schedule.starts_at == state["iteration"] and schedule.fits(state["preset"]):
            print(f"  {resume} --schedule {name}    # or replay that recipe's stages")
    return 0


def _source_curve(checkpoint: Path, state: dict) -> list[dict]:
    """The training curve up to `state`'s iteration of the run that wrote `checkpoint` (its run dir's
    curve file when it lies in run_dir/checkpoints/, else a history the checkpoint itself holds)."""
    from woi.rl.curve import read_run_curve  # noqa: PLC0415
    rows = read_run_curve(checkpoint.parent.parent, upto=state["iteration"]) \
        if checkpoint.parent.name == "checkpoints" else []
    return rows or [r for r in state.get("history", []) if r["iteration"] <= state["iteration"]]


def _slim(args: argparse.Namespace) -> int:
    """A shipped policy from a training checkpoint: the actor, its normalisers, the config and counters."""
    from woi.rl.checkpoint import load_checkpoint, save_checkpoint, slim_checkpoint  # noqa: PLC0415
    from woi.rl.curve import write_curve_csv  # noqa: PLC0415

    source, out = Path(args.checkpoint), Path(args.out)
    for path in (out, *([Path(args.curve_csv)] if args.curve_csv else [])):
        if path.exists() and not args.force:
            raise SystemExit(f"{path} exists: pass --force to replace it, or choose another output")
    state = load_checkpoint(source)
    curve = _source_curve(source, state) if args.curve_csv else None
    if args.curve_csv and not curve:
        raise SystemExit(f"--curve-csv: {source} has no training curve (not in its run dir, not in the file)")
    policy = slim_checkpoint(state)
    save_checkpoint(policy, out)
    print(f"{out}: {policy['preset']}/{policy['method']} iteration {policy['iteration']}, "
          f"{out.stat().st_size / 1e3:.0f} KB (from {source.stat().st_size / 1e3:.0f} KB)")
    if curve:
        print(f"{write_curve_csv(curve, args.curve_csv)}: {len(curve)} iterations of its training curve")
    return 0


def register(sub) -> None:
    # Its options are TrainCommand's fields, parsed by tyro: "+" as argparse's prefix hands every token
    # after `train` (--help included) to tyro untouched.
    p = sub.add_parser("train", help="PPO training of a friction-aware G1 policy (or a baseline / ablation); "
                                     "`woi train --help` lists every config field", add_help=False, prefix_chars="+")
    p.add_argument("argv", nargs=argparse.REMAINDER)
    p.set_defaults(func=_train)

    w = sub.add_parser("widen", help="start a run from a trained checkpoint with more inputs and outputs: a preset "
                                     "with more joints (cpu -> cpu_waist), or the μ_pred input added (wo_vlm -> "
                                     "woi); the weights carry over")
    w.add_argument("checkpoint")
    w.add_argument("--preset", choices=PRESETS, default=None, help="the preset with more joints")
    w.add_argument("--add-mu-pred", action="store_true",
                   help="continue a run without the VLM's μ_pred input (wo_vlm, wo_both) as the method with it")
    w.add_argument("--run-dir", required=True)
    w.set_defaults(func=_widen)

    e = sub.add_parser("export", help="ONNX + TorchScript export of a policy checkpoint for deployment")
    e.add_argument("checkpoint")
    e.add_argument("--out", default="runs/export", help="output folder (default runs/export)")
    e.add_argument("--force", action="store_true", help="replace files an earlier export left in --out")
    e.set_defaults(func=_export)

    s = sub.add_parser("slim", help="a policy to ship from a training checkpoint: the actor's weights and "
                                    "normalisers, config and counters (no critic, optimiser or curve)")
    s.add_argument("checkpoint", help="a training checkpoint (a run dir's checkpoints/*.pt)")
    s.add_argument("out", help="the policy .pt to write")
    s.add_argument("--curve-csv", default=None, metavar="CSV",
                   help="also write the run's training curve (the plotted columns) here, e.g. beside its figure")
    s.add_argument("--force", action="store_true", help="replace an existing output (OUT may be CHECKPOINT)")
    s.set_defaults(func=_slim)

    c = sub.add_parser("curves", help="training curves of runs or checkpoints as one PNG, overlaid "
                                      "against env steps or wall-clock hours")
    c.add_argument("sources", nargs="+", help="run directories, curve files (.jsonl, .csv) or older checkpoints "
                                              "that hold their history")
    c.add_argument("-o", "--out", default="curves.png")
    c.add_argument("--x", choices=("env_steps", "hours"), default="env_steps")
    c.add_argument("--smooth", type=int, default=1, help="trailing mean over this many iterations")
    c.add_argument("--labels", nargs="+", help="legend names, one per source (default: their file names)")
    c.add_argument("--at", nargs="+", type=int, metavar="ITERATION",
                   help="also print each run's mean reward and episode length over the --window iterations "
                        "up to these iterations (e.g. a schedule's stage ends)")
    c.add_argument("--window", type=int, default=50, help="iterations per --at mean")
    c.set_defaults(func=_curves)
