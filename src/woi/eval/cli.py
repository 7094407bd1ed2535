"""`woi eval`: the paper's scenario suite on one or more checkpoints → tables (Markdown, CSV, JSON)
and plots (Figs. 3–5 style) in an output folder."""

from __future__ import annotations

import argparse
import functools
import json
import math
from pathlib import Path

from tqdm import tqdm

from woi.configs.presets import PRESETS
from woi.eval.config import EvalConfig, EvalThresholds
from woi.eval.paper_numbers import canonical_method
from woi.rl.checkpoint import SHIPPED_POLICY
from woi.utils.args import thread_count
from woi.utils.files import refuse_existing


def _speed_bands_path(out: Path, method: str) -> Path:
    """Where `woi eval` keeps a method's contact-foot-speed bands, beside its results_<method>.json."""
    return out / f"foot_speed_{method}.npz"


def _eval(args: argparse.Namespace) -> int:
    cfg = EvalConfig.from_args(args)          # bad scenarios / μ fail here, before any simulation
    if args.tables_only:
        if args.checkpoints:
            raise SystemExit("--tables-only evaluates nothing: drop the checkpoints "
                             f"({' '.join(args.checkpoints)})")
        out = Path(args.out)
        files = sorted(out.glob("results_*.json"))
        if not files:
            raise SystemExit(f"--tables-only: no results_*.json in {out}")
        _check_protocol(out, cfg)
        return _write_tables_and_plots(out, cfg, traces={})
    from woi.rl.policy import load_policy  # noqa: PLC0415 — heavy imports after argument checks
    checkpoints = args.checkpoints or [str(SHIPPED_POLICY)]
    policies = [load_policy(c, expect_preset=args.preset) for c in checkpoints]
    keys = [canonical_method(p.exp.method) or p.exp.method for p in policies]   # results_<key>.json
    for policy, path in zip(policies, checkpoints):
        policy.exp.env.commands.check_command(cfg.command, path)
    if args.command_sweep:
        return _command_sweep(args, cfg, policies, checkpoints, keys)
    out = Path(args.out)
    metas = [_run_metadata(policy, path, cfg, args.num_envs) for policy, path in zip(policies, checkpoints)]
    _check_protocol(out, cfg, replaced=set(keys))
    _check_results_kept(out, keys, metas, checkpoints, force=args.force)
    from woi.eval.runner import evaluate_policy  # noqa: PLC0415

    out.mkdir(parents=True, exist_ok=True)
    print(cfg.describe())
    traces = {}
    for policy, meta, key in zip(policies, metas, keys):
        results_path, bands_path = out / f"results_{key}.json", _speed_bands_path(out, key)
        results, bands = _earlier_scenarios(results_path, bands_path, meta, key)
        if results:
            print(f"{results_path}: keeping {', '.join(results)} of an earlier evaluation of the same checkpoint "
                  "under the same protocol")

        save = functools.partial(_save_scenario, results_path, bands_path, key, meta, results, bands)
        traces[key] = evaluate_policy(policy, cfg, num_envs=args.num_envs, nthread=args.threads,
                                      on_scenario=save)   # each scenario is saved as it finishes
    return _write_tables_and_plots(out, cfg, traces)


def _command_sweep(args: argparse.Namespace, cfg: EvalConfig, policies, checkpoints, keys) -> int:
    """`--command-sweep`: each policy on cfg's scenarios at each forward command → command_sweep_<key>.md/json."""
    from woi.eval.sweep import command_sweep, save_sweep, sweep_markdown  # noqa: PLC0415
    out = Path(args.out)
    for policy, path in zip(policies, checkpoints):
        for vx in args.command_sweep:
            policy.exp.env.commands.check_command((vx, *cfg.command[1:]), path)
    _refuse_shared_outputs(keys, checkpoints, lambda key: out / f"command_sweep_{key}.json")
    refuse_existing(*(out / f"command_sweep_{k}.{ext}" for k in keys for ext in ("json", "md")), force=args.force)
    print(cfg.describe())
    for policy, path, key in zip(policies, checkpoints, keys):
        rows = command_sweep(policy, cfg, args.command_sweep, num_envs=args.num_envs, nthread=args.threads)
        paths = save_sweep(out, key, _run_metadata(policy, path, cfg, args.num_envs), rows)
        print(sweep_markdown(f"{key} ({path})", rows))
        print(json.dumps({k: str(v) for k, v in paths.items()}))
    return 0


def _run_metadata(policy, path, cfg: EvalConfig, num_envs: int) -> dict:
    """What a results file records about its run: the checkpoint, its weights and the protocol."""
    return {"checkpoint": str(path), "preset": policy.exp.preset, "method": policy.exp.method,
            "env_steps": policy.checkpoint.get("env_steps"), "iteration": policy.checkpoint.get("iteration"),
            "wall_seconds": policy.checkpoint.get("wall_seconds"),   # of training, the whole lineage
            "actor_sha256": policy.weights_sha256(), "eval": cfg.to_dict(),
            "num_envs": num_envs}   # the draw of each episode depends on it


def _identity(meta: dict) -> tuple:
    """A results file's run and protocol (everything but its scenario list): files that agree on it
    join up; any other is another evaluation."""
    m = json.loads(json.dumps(meta))    # tuples as lists, as the file holds them
    protocol = {k: v for k, v in m.get("eval", {}).items() if k != "scenarios"}
    if "thresholds" in protocol:        # a file from before a threshold existed: that threshold at its default
        protocol["thresholds"] = EvalThresholds.completed(protocol["thresholds"])
    run = tuple(m.get(k) for k in ("checkpoint", "actor_sha256", "preset", "method", "env_steps", "iteration",
                                   "num_envs"))
    return run, protocol


def _refuse_shared_outputs(keys: list[str], checkpoints: list[str], output_of) -> None:
    """Two checkpoints of one method in a call would write the same file (`output_of(key)`): refuse."""
    seen: dict[str, str] = {}
    for key, path in zip(keys, checkpoints):
        if key in seen:
            raise SystemExit(f"{seen[key]} and {path} are both method {key}: they would share "
                             f"{output_of(key)}; evaluate them into separate --out folders")
        seen[key] = path


def _check_results_kept(out: Path, keys: list[str], metas: list[dict], checkpoints: list[str], force: bool) -> None:
    """Refuse (before any simulation) to replace a method's results file that holds another checkpoint's
    or protocol's evaluation, unless `force`; and two checkpoints of one method in a call, which would
    share one results file."""
    from woi.eval.tables import results_metadata  # noqa: PLC0415
    _refuse_shared_outputs(keys, checkpoints, lambda key: out / f"results_{key}.json")
    for key, meta in zip(keys, metas):
        results_path = out / f"results_{key}.json"
        if force or not results_path.exists():
            continue
        earlier = results_metadata(results_path)[0]
        if _identity(earlier) != _identity(meta):
            raise SystemExit(f"{results_path} holds the evaluation of {earlier.get('checkpoint')} "
                             f"({earlier.get('eval', {}).get('episodes')} episodes per scenario) under another "
                             "checkpoint or protocol: pass --force to replace it, or choose another --out")


def _save_scenario(results_path: Path, bands_path: Path, key: str, meta: dict, results: dict, bands: dict,
                   name: str, run) -> None:
    """Add one finished scenario to the method's results file and speed bands, and print its row."""
    from woi.eval import plots, tables  # noqa: PLC0415
    from woi.eval.metrics import FALL_CAUSES, FALL_SHORT  # noqa: PLC0415
    results[name] = r = run.metrics.summarize(name)
    bands[name] = plots.speed_bands(run.foot_speed)
    tables.save_results(results_path, {key: results}, {**meta, "eval": {**meta["eval"], "scenarios": list(results)}})
    plots.save_speed_bands(bands_path, bands)
    line = (f"{key:>14} {name:>10}: surv {r.E_surv:5.1f}  succ {r.E_succ:5.1f}  stuck {r.E_stuck:5.1f}  "
            f"slip {r.E_slip:5.2f}  T_trial {r.T_trial:5.2f} s  stance {r.T_stance_median:4.2f} s  "
            f"v {r.v_forward:4.2f} m/s")
    if r.mu_est_mean is not None and math.isfinite(r.mu_est_mean):
        line += f"  mu_est {r.mu_est_mean:4.2f} (MAE {r.mu_est_mae:4.2f})"
        if r.T_detect_median is not None and not math.isnan(r.T_detect_median):
            line += f"  T_detect {r.T_detect_median:4.2f} s"
    if r.E_fall_yaw_spin is not None:
        line += "  falls: " + " / ".join(f"{FALL_SHORT[c]} {getattr(r, f'E_fall_{c}'):.1f}" for c in FALL_CAUSES)
    tqdm.write(line + f"  (N={r.N})")


def _earlier_scenarios(results_path: Path, bands_path: Path, meta: dict, key: str) -> tuple[dict, dict]:
    """The results and contact-foot-speed bands already in `results_path` / `bands_path` when they come
    from the same checkpoint under the same protocol (everything but the scenario list): this call adds
    its scenarios beside them (an interrupted or split suite joins up) and replaces those it repeats.
    Anything else there is replaced (with --force only: _check_results_kept). Each call draws from the
    seed afresh, so a scenario's episodes depend on which scenarios ran before it in its call: a split
    suite is another draw of equal standing, not the one-call suite's numbers."""
    from woi.eval import plots, tables  # noqa: PLC0415

    if not results_path.exists():
        return {}, {}
    earlier_meta, _ = tables.results_metadata(results_path)
    if _identity(earlier_meta) != _identity(meta):
        print(f"{results_path}: replacing the evaluation of {earlier_meta.get('checkpoint')} "
              f"({earlier_meta.get('eval', {}).get('episodes')} episodes per scenario) made under another "
              "checkpoint or protocol")
        return {}, {}
    results = tables.load_results(results_path).get(key, {})
    bands = plots.load_speed_bands(bands_path) if bands_path.exists() else {}
    return results, {name: b for name, b in bands.items() if name in results}


def _check_protocol(out: Path, cfg: EvalConfig, replaced: set[str] = frozenset()) -> None:
    """The tables join every results_*.json in `out` under one protocol (thresholds, speed governor):
    refuse a file that used another (before any simulation), unless this call is about to replace it."""
    from woi.eval.tables import results_metadata  # noqa: PLC0415
    for f in sorted(out.glob("results_*.json")):
        if f.stem.removeprefix("results_") in replaced:
            continue
        used_eval = results_metadata(f)[0].get("eval", {})
        used = used_eval.get("thresholds")
        if used is not None and EvalThresholds.completed(used) != cfg.thresholds.to_dict():
            raise SystemExit(f"{f} was evaluated with thresholds {used}, not {cfg.thresholds.to_dict()}: "
                             "pass the same threshold flags, or write to another --out")
        for label, keys, flags in (("pushes (interval s, max m/s)", ("push_interval_s", "push_max_vel"), "--push"),
                                   ("speed governor (K, min speed)", ("speed_governor", "speed_governor_min"),
                                    "governor flags")):
            used_values = tuple(used_eval.get(k, 0.0) for k in keys)   # absent: written before the option existed
            wanted = tuple(getattr(cfg, k) for k in keys)
            if used_values != wanted:
                raise SystemExit(f"{f} was evaluated with {label} = {used_values}, not {wanted}: a table joins one "
                                 f"protocol; pass the same {flags}, or write to another --out")


def _write_tables_and_plots(out: Path, cfg: EvalConfig, traces: dict) -> int:
    """Tables 2/3, the outcome bars and the contact-foot-speed plot from every results_*.json in `out`
    (each method's latest evaluation, wherever it was run); friction-estimate plots for the methods
    evaluated in this call (`traces`)."""
    from woi.eval import plots, tables  # noqa: PLC0415
    result_files = sorted(out.glob("results_*.json"))
    all_results = tables.load_results(*result_files)
    note = tables.budget_note(*result_files)
    if cfg.speed_governor > 0:   # _check_protocol made every file agree with cfg
        note = f"{cfg.governor_note()} {note}"
    paths = tables.write_table2(out, all_results, cfg.thresholds, note=note)
    if any(m in all_results for m in ("wo_vlm", "wo_estimator", "wo_both", "woi_1dcnn", "woi_lstm")):
        paths.update({f"table3_{k}": v for k, v in
                      tables.write_table3(out, all_results, cfg.thresholds, note=note).items()})
    plots.plot_outcome_bars(all_results, out / "outcomes.png")
    speeds: dict[str, dict] = {}       # the methods of the tables: each results_M.json's foot_speed_M.npz
    for f in result_files:
        method = f.stem.removeprefix("results_")
        npz = _speed_bands_path(out, method)
        if not npz.exists():
            print(f"note: {npz} is missing (evaluated before woi wrote it); {method} is left out of "
                  "the contact-foot-speed plot until it is evaluated again")
            continue
        for name, bands in plots.load_speed_bands(npz).items():
            speeds.setdefault(name, {})[method] = bands
    if speeds:
        plots.plot_contact_foot_speed(speeds, out / "contact_foot_speed.png", v_slip=cfg.thresholds.slip_speed_mps)
    for key, runs in traces.items():
        name = next((n for n in runs if "->" in n), next(iter(runs)))
        t = runs[name].trace
        if not all(v != v for v in t["mu_est"]):   # the method has an estimator
            plots.plot_friction_estimate(out / f"friction_estimate_{key}_{name.replace('->', '_to_')}.png",
                                         t["mu_contact"], t["mu_est"], t["mu_pred"], dt=cfg.thresholds.dt,
                                         title=f"{key}: friction over one {'fallen' if t['fell'] else 'surviving'} "
                                               f"episode of {name}")
    print(json.dumps({k: str(v) for k, v in paths.items()}, indent=1))
    return 0


def register(sub) -> None:
    p = sub.add_parser("eval", help="the paper's scenario suite → Table 2/3-style tables and plots")
    p.add_argument("checkpoints", nargs="*", default=[],
                   help=f"checkpoint files or run directories (default: the shipped {SHIPPED_POLICY.name})")
    # Not results/: that folder holds the committed tables, which scripts/make_results.sh regenerates.
    p.add_argument("--out", default="runs/eval",
                   help="output folder (default runs/eval); its results_*.json join in the tables, and a "
                        "method's file gains the scenarios of a later call on the same checkpoint and protocol "
                        "(each scenario is saved as it finishes)")
    p.add_argument("--num-envs", type=int, default=100, help="episodes simulated in parallel")
    p.add_argument("--threads", type=thread_count, default=None,
                   help="MuJoCo threads (default: all cores; 1 beside a training run). The results do not "
                        "depend on it")
    p.add_argument("--preset", choices=PRESETS, default=None,
                   help="refuse checkpoints of another preset")
    p.add_argument("--force", action="store_true",
                   help="replace a method's results file in --out that holds another checkpoint's or protocol's "
                        "evaluation, or an earlier --command-sweep's files (default: refuse, before simulating)")
    p.add_argument("--tables-only", action="store_true",
                   help="evaluate nothing: rewrite the tables and plots of --out from its results_*.json "
                        "(e.g. after copying in a method's results from another machine)")
    p.add_argument("--command-sweep", type=float, nargs="+", default=None, metavar="VX",
                   help="instead of the tables: each scenario at each forward command VX (m/s), reporting the "
                        "mean forward speed against it (command_sweep_<method>.md/json in --out); "
                        "e.g. --command-sweep 0.3 0.5 0.7 1.0 --scenarios mu=1.0")
    EvalConfig.add_arguments(p)
    p.set_defaults(func=_eval)
