"""`woi train` and `woi export`."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from woi.configs.presets import METHODS, PRESETS, experiment
from woi.sim.backends import BACKENDS

DEFAULT_ITERATIONS = 1500
SCHEDULE_MARKER = "schedule.json"   # in a run dir: the --schedule it follows, checked on --resume


def parse_override_value(raw: str):
    """A `--set` value: JSON where it parses (numbers, lists, true/null), else the bare string."""
    try:
        return json.loads(raw)
    except json.JSONDecodeError:
        return raw


def apply_overrides(exp, assignments: list[str]) -> None:
    """`--set env.rewards.tracking_sigma=0.5 env.rewards.scales.tracking_lin_vel=1.5`: change config
    fields by dotted path (values parsed as JSON, else taken as strings). Errors name the bad path."""
    from woi.envs import rewards as reward_terms  # noqa: PLC0415 — torch; keeps `woi --help` fast
    for item in assignments:
        if "=" not in item:
            raise SystemExit(f"--set {item!r}: expected PATH=VALUE")
        path, raw = item.split("=", 1)
        value = parse_override_value(raw)
        parts = path.split(".")
        obj = exp
        for part in parts[:-1]:
            obj = obj[part] if isinstance(obj, dict) else getattr(obj, part, None)
            if obj is None:
                raise SystemExit(f"--set {path}: no field {part!r}")
        last = parts[-1]
        if isinstance(obj, dict):
            # Reward scales may switch on an opt-in term the defaults leave out (feet_clearance, ...).
            known = set(obj) | (set(reward_terms.TERMS) if parts[-2:-1] == ["scales"] else set())
            if last not in known:
                raise SystemExit(f"--set {path}: no key {last!r}; keys: {sorted(known)}")
            obj[last] = value
            continue
        if not hasattr(obj, last):
            raise SystemExit(f"--set {path}: {type(obj).__name__} has no field {last!r}")
        if getattr(obj, "__dataclass_params__", None) is not None and obj.__dataclass_params__.frozen:
            raise SystemExit(f"--set {path}: {type(obj).__name__} is frozen (it defines the compiled model)")
        current = getattr(obj, last)
        setattr(obj, last, tuple(value) if isinstance(current, tuple) and isinstance(value, list) else value)


def _load_latest(args: argparse.Namespace, latest: Path) -> dict:
    from woi.rl.checkpoint import load_checkpoint  # noqa: PLC0415
    return load_checkpoint(latest, args.preset, args.method)


def _experiment(args: argparse.Namespace, checkpoint: dict | None, overrides: list[str]):
    """The run's config: its `checkpoint`'s when resuming (not today's defaults), else the preset's;
    then the command line's settings and `--set` overrides on top."""
    if checkpoint is not None:
        from woi.rl.policy import experiment_from_checkpoint  # noqa: PLC0415
        exp = experiment_from_checkpoint(checkpoint)
        if args.reseed is not None:
            exp.train.seed = args.reseed
    else:
        exp = experiment(args.preset, args.method)
        exp.train.seed = args.seed
    if args.num_envs:
        exp.env.num_envs = args.num_envs
    if args.steps_per_env:
        exp.train.num_steps_per_env = args.steps_per_env
    if args.lr:
        exp.train.ppo.learning_rate = args.lr
    if args.save_interval:
        exp.train.save_interval = args.save_interval
    if args.update_threads is not None:
        exp.train.update_threads = args.update_threads
    exp.train.logger = args.logger
    apply_overrides(exp, overrides)
    return exp


def _train(args: argparse.Namespace) -> int:
    """Train stage by stage. A `--schedule` (woi.rl.schedule) supplies the stages and says where to
    stop; a plain run is one stage of `--iterations` more with no overrides. Resuming picks up inside
    the current stage. `--time-limit` (counted from the call's start) stops training after at least one
    iteration and starts no new stage once it has passed. `--set` applies on top of every stage of
    this call (give it again when resuming)."""
    import time  # noqa: PLC0415

    from woi.rl.schedule import Stage, overrides_at  # noqa: PLC0415
    from woi.rl.trainer import Trainer  # noqa: PLC0415 — keeps `woi --help` fast

    run_dir = Path(args.run_dir or f"runs/{args.preset}_{args.method}_s{args.seed}")
    latest = run_dir / "checkpoints" / "latest.pt"
    if args.iterations is not None and args.iterations < 1:
        raise SystemExit(f"--iterations {args.iterations}: must be >= 1")
    if args.resume and not latest.exists():
        raise SystemExit(f"--resume: no checkpoint at {latest}")
    if not args.resume and latest.exists():
        raise SystemExit(f"{run_dir} already holds a run; pass --resume to continue it or choose --run-dir")
    marker = run_dir / SCHEDULE_MARKER
    followed = json.loads(marker.read_text())["schedule"] if args.resume and marker.exists() else None
    if followed is not None and followed != args.schedule:
        # A schedule run resumed without it would train past the schedule's end with its last settings.
        raise SystemExit(f"{run_dir} follows schedule {followed!r}: resume it with --schedule {followed}")
    schedule = _checked_schedule(args) if args.schedule else None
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
        # Recorded once every check has passed, so that a resume without the schedule is refused.
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / SCHEDULE_MARKER).write_text(json.dumps({"schedule": args.schedule}))
        stages = schedule.stages
    if stages is None:
        stages = (Stage(start + (DEFAULT_ITERATIONS if args.iterations is None else args.iterations)),)
    iteration = start
    while (found := overrides_at(stages, iteration)) is not None:
        stage, overrides = found
        exp = _experiment(args, checkpoint, overrides + list(args.set or []))
        trainer = Trainer(exp, run_dir, resume=checkpoint is not None, backend=args.backend, checkpoint=checkpoint,
                          reseed=reseed)
        reseed = False
        print(f"run dir: {run_dir}: iterations {trainer.iteration} -> {stage.until} "
              f"({trainer.env_steps} env steps so far)")
        if args.schedule:
            print(f"schedule {args.schedule}: {stage.note or 'next stage'} "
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
    print(f"{f'schedule {args.schedule}' if args.schedule else 'run'} complete at iteration {iteration}")
    return 0


def _checked_schedule(args: argparse.Namespace):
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
    from woi.rl.export import export_policy  # noqa: PLC0415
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
    from woi.rl.checkpoint import load_checkpoint, save_checkpoint  # noqa: PLC0415
    from woi.rl.schedule import SCHEDULES  # noqa: PLC0415
    from woi.rl.widen import add_mu_pred, widen_checkpoint  # noqa: PLC0415

    if (args.preset is None) == (not args.add_mu_pred):
        raise SystemExit("woi widen: give exactly one of --preset (more joints) and --add-mu-pred (the μ_pred input)")
    latest = Path(args.run_dir) / "checkpoints" / "latest.pt"
    if latest.exists():
        raise SystemExit(f"{args.run_dir} already holds a run; choose another --run-dir")
    old = load_checkpoint(args.checkpoint)
    if args.add_mu_pred:
        state = add_mu_pred(old)
        what = f"{old['method']} -> {state['method']} (μ_pred's weights start at zero)"
    else:
        state = widen_checkpoint(old, args.preset)
        what = f"widened to {args.preset} ({old['num_actions']} -> {state['num_actions']} actions)"
    save_checkpoint(state, latest)
    resume = f"woi train --preset {state['preset']} --method {state['method']} --run-dir {args.run_dir} --resume"
    print(f"wrote {latest}: {old['preset']}/{old['method']} iteration {old['iteration']} {what}. Continue it with\n"
          f"  {resume} --iterations N")
    # a schedule written to continue a run from exactly this iteration (the shipped recipe's, say)
    for name, schedule in SCHEDULES.items():
        if schedule.starts_at and schedule.starts_at == state["iteration"] and schedule.fits(state["preset"]):
            print(f"  {resume} --schedule {name}    # or replay that recipe's stages")
    return 0


def register(sub) -> None:
    p = sub.add_parser("train", help="PPO training of a friction-aware G1 policy (or a baseline / ablation)")
    p.add_argument("--preset", choices=PRESETS, default="cpu")
    p.add_argument("--method", choices=METHODS, default="woi")
    p.add_argument("--iterations", type=int, default=None,
                   help=f"PPO iterations to run (default {DEFAULT_ITERATIONS}; not with --schedule)")
    p.add_argument("--time-limit", type=float, default=None, help="stop after this many minutes")
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--steps-per-env", type=int, default=None)
    p.add_argument("--lr", type=float, default=None)
    p.add_argument("--save-interval", type=int, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--run-dir", default=None, help="default runs/<preset>_<method>_s<seed>")
    p.add_argument("--resume", action="store_true", help="continue the run in --run-dir from its latest checkpoint")
    p.add_argument("--reseed", type=int, default=None, metavar="SEED",
                   help="with --resume: branch the run, drawing from SEED instead of the checkpoint's random state")
    p.add_argument("--logger", choices=("tensorboard", "wandb"), default="tensorboard")
    p.add_argument("--set", nargs="+", metavar="PATH=VALUE",
                   help="override config fields, e.g. env.rewards.tracking_sigma=0.5 (kept in the run's checkpoints)")
    p.add_argument("--update-threads", type=int, default=None,
                   help="torch threads for the PPO update "
                        "(default 0: all cores; 1 when another process shares the cores, "
                        "with --set env.nthread=1 for its physics too)")
    p.add_argument("--schedule", default=None,
                   help="replay a schedule of overrides by iteration (woi.rl.schedule), e.g. woi_cpu: the "
                        "shipped WoI policy's, from scratch to 6400; woi_cpu_mixed_ice: the same with a fifth of "
                        "its last stage on high friction, the surer retrain; shipped_woi_cpu: the shipped ablations' "
                        "(to 5700), for budget- and recipe-matched baselines and ablations; "
                        "shipped_dwl_cpu: the DWL-style baseline's (with --method dwl); "
                        "woi_from_wo_vlm_cpu: woi_cpu's last 700 iterations, continuing a run of shipped_woi_cpu "
                        "(--resume from its 5650 or 5700) or the shipped w/o VLM one after woi widen --add-mu-pred; "
                        "--set applies on top of every stage of the call")
    p.add_argument("--backend", choices=BACKENDS, default="mujoco_cpu",
                   help="physics: native MuJoCo on CPU threads, or MuJoCo Warp (on the GPU when there is one)")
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
    e.add_argument("--out", default="exported")
    e.set_defaults(func=_export)

    c = sub.add_parser("curves", help="training curves of runs or checkpoints as one PNG, overlaid "
                                      "against env steps or wall-clock hours")
    c.add_argument("sources", nargs="+", help="run directories (curve.json) or checkpoints (their history)")
    c.add_argument("-o", "--out", default="curves.png")
    c.add_argument("--x", choices=("env_steps", "hours"), default="env_steps")
    c.add_argument("--smooth", type=int, default=1, help="trailing mean over this many iterations")
    c.add_argument("--labels", nargs="+", help="legend names, one per source (default: their file names)")
    c.add_argument("--at", nargs="+", type=int, metavar="ITERATION",
                   help="also print each run's mean reward and episode length over the --window iterations "
                        "up to these iterations (e.g. a schedule's stage ends)")
    c.add_argument("--window", type=int, default=50, help="iterations per --at mean")
    c.set_defaults(func=_curves)
