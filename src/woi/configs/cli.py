"""`woi config show` (the resolved config of a checkpoint, a run dir, a saved config file or a preset) and
`woi config schedules` (the training recipes, with their stages and what they ship)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from woi.configs.presets import METHODS, PRESETS


def _newest_stage_config(run_dir: Path) -> Path | None:
    files = sorted((run_dir / "config").glob("*.json"), key=lambda p: p.stat().st_mtime)
    return files[-1] if files else None


def resolved_config(target: str | None, preset: str = "cpu", method: str = "woi") -> tuple[dict, str]:
    """(the experiment as plain data, a line saying where it came from and what was filled in) for a
    checkpoint, a run dir (its latest checkpoint, else its newest stage config), a saved config file
    (a run dir's config/*.json or config.json), or with no `target` the preset/method's defaults."""
    from woi.rl.experiment import experiment_dict, experiment_from_dict  # noqa: PLC0415

    if target is None:
        from woi.configs.presets import experiment  # noqa: PLC0415
        return experiment_dict(experiment(preset, method)), f"defaults of --preset {preset} --method {method}"
    path = Path(target)
    if path.is_dir():
        latest = path / "checkpoints" / "latest.pt"
        found = latest if latest.exists() else _newest_stage_config(path)
        if found is None and (path / "config.json").exists():
            found = path / "config.json"
        if found is None:
            raise FileNotFoundError(f"{path}: no checkpoints/latest.pt, config/*.json or config.json "
                                    "(not a woi run dir?)")
        path = found
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such checkpoint, run dir or config file")
    if path.suffix == ".json":
        try:
            saved = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"{path} is not JSON ({err.msg} at line {err.lineno})") from None
        saved = saved.get("experiment", saved) if isinstance(saved, dict) else saved
        what = f"{path}"
    else:
        from woi.rl.checkpoint import load_checkpoint  # noqa: PLC0415
        state = load_checkpoint(path)
        saved = state["experiment"]
        what = f"{path}: iteration {state.get('iteration')}, {state.get('env_steps')} env steps"
    exp, missing = experiment_from_dict(saved, str(path))
    if missing:
        what += "; not in the saved config, so the code's defaults: " + ", ".join(missing)
    return experiment_dict(exp), what


def _show(args: argparse.Namespace) -> int:
    config, source = resolved_config(args.target, args.preset, args.method)
    if args.set:
        from woi.rl.experiment import apply_overrides, experiment_dict, experiment_from_dict  # noqa: PLC0415
        exp, _ = experiment_from_dict(config, source)
        apply_overrides(exp, args.set)
        config = experiment_dict(exp)
        source += f"; with --set {' '.join(args.set)}"
    print(f"# {source}", file=sys.stderr)
    print(json.dumps(config, indent=2, default=str))
    return 0


def _schedules(args: argparse.Namespace) -> int:
    from woi.rl.schedule import RENAMED, RETIRED, SCHEDULES, describe  # noqa: PLC0415
    if args.name:
        from woi.rl.schedule import get_schedule, schedule_name_today  # noqa: PLC0415
        print(describe(schedule_name_today(args.name), get_schedule(args.name)))
        return 0
    print("\n\n".join(describe(name, schedule) for name, schedule in SCHEDULES.items()))
    print("\nold names: " + ", ".join(f"{old} -> {new}" for old, new in RENAMED.items())
          + "; " + "; ".join(f"{old}: {note}" for old, (_, note) in RETIRED.items()))
    return 0


def register(sub) -> None:
    c = sub.add_parser("config", help="show the resolved config of a checkpoint, run or preset; list the "
                                      "training schedules")
    actions = c.add_subparsers(dest="config_command", metavar="ACTION", required=True)
    s = actions.add_parser("show", help="the resolved config (JSON on stdout; where it came from on stderr)")
    s.add_argument("target", nargs="?", default=None,
                   help="a checkpoint (.pt), a run dir (its latest checkpoint, else its newest config/*.json) or "
                        "a saved config (.json); none: the --preset/--method defaults")
    s.add_argument("--preset", choices=PRESETS, default="cpu", help="with no target: the preset to show")
    s.add_argument("--method", choices=METHODS, default="woi", help="with no target: the method to show")
    s.add_argument("--set", nargs="+", metavar="PATH=VALUE", help="show it with these overrides (as woi train --set)")
    s.set_defaults(func=_show)
    sch = actions.add_parser("schedules", help="the training schedules (woi train --schedule): what each is, "
                                               "what it ships, its stages")
    sch.add_argument("name", nargs="?", help="one schedule (default: all)")
    sch.set_defaults(func=_schedules)
