"""Choosing checkpoints by how they walk, not by training reward.

PPO's reward curve is a poor guide on this task: on the CPU run the reward kept rising while the
policy regressed from 8–10 m to 3 m in 20 s on μ = 1.0. So checkpoints are
ranked by a short evaluation of the paper's protocol on the scenarios that separate policies — high
friction, moderate, ice, and the step onto ice — on a seed other than the results' (seed 0), so the
draw that reports a policy is not the draw that chose it.

Used by training (`train.eval_interval`: `woi train` hands the trainer a `PeriodicSelection`, which
keeps checkpoints/best.pt) and by `woi select`, which ranks the checkpoints a run has already written.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from pathlib import Path

from woi.eval.config import EvalConfig
from woi.eval.metrics import ScenarioResult
from woi.utils.args import thread_count

SELECTION_SCENARIOS = ("mu=1.0", "mu=0.3", "mu=0.1", "1.0->0.1")


@dataclass(frozen=True)
class SelectionConfig:
    episodes: int = 16
    scenarios: tuple[str, ...] = SELECTION_SCENARIOS
    seed: int = 1          # not the results' seed (0)

    def eval_config(self) -> EvalConfig:
        return EvalConfig(episodes=self.episodes, scenarios=self.scenarios, seed=self.seed)


def selection_score(results: dict[str, ScenarioResult]) -> float:
    """Mean over scenarios of (E_succ + E_surv) / 2, in percent: success counts, and so does staying
    up where no policy succeeds yet (ice, early in training)."""
    if not results:
        raise ValueError("selection_score needs at least one scenario result")
    return sum((r.E_succ + r.E_surv) / 2 for r in results.values()) / len(results)


def score_policy(policy, cfg: SelectionConfig = SelectionConfig(), show_progress: bool = False,
                 nthread: int | None = None) -> tuple[float, dict[str, ScenarioResult]]:
    """Score a LoadedPolicy: (selection score, results by scenario). `nthread`: MuJoCo's threads."""
    from woi.eval.runner import evaluate_policy  # noqa: PLC0415 — heavy (the env)
    runs = evaluate_policy(policy, cfg.eval_config(), num_envs=cfg.episodes, show_progress=show_progress,
                           nthread=nthread)
    results = {name: run.metrics.summarize(name) for name, run in runs.items()}
    return selection_score(results), results


@dataclass(frozen=True)
class PeriodicSelection:
    """The trainer's periodic evaluation: the selection score of the current policy, with each
    scenario's E_succ / E_surv to log. `nthread`: MuJoCo's threads (the training's own)."""

    cfg: SelectionConfig = SelectionConfig()
    nthread: int | None = None

    @classmethod
    def of(cls, exp) -> PeriodicSelection:
        """The evaluation a training run of `exp` asks for: `train.eval_episodes` per scenario."""
        return cls(SelectionConfig(episodes=exp.train.eval_episodes), nthread=exp.env.nthread)

    def __call__(self, policy):
        from woi.rl.trainer import EvalReport  # noqa: PLC0415 — heavy (torch, the env); loaded by then

        score, results = score_policy(policy, self.cfg, nthread=self.nthread)
        scalars = {f"{name}/{key}": getattr(r, key) for name, r in results.items() for key in ("E_succ", "E_surv")}
        line = " ".join(f"{n} {r.E_succ:.0f}/{r.E_surv:.0f}" for n, r in results.items())
        return EvalReport(score, scalars, f"succ/surv %: {line}")


def mean_trial_time(results: dict[str, ScenarioResult]) -> float:
    """Mean T_trial (s) over the scenarios that had a success; inf when none had."""
    times = [r.T_trial for r in results.values() if not math.isnan(r.T_trial)]
    return sum(times) / len(times) if times else math.inf


def rank_key(row: dict) -> tuple:
    """`woi select`'s order: the higher score; at an equal score the quicker walker (the lower mean T_trial,
    a speed target the score cannot see); then the newer checkpoint."""
    trial = row["mean T_trial s"]
    return row["score"], -(math.inf if trial is None else trial), row["iteration"] or 0


def _finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None      # JSON has no infinity


def speed_summary(result: ScenarioResult) -> str:
    """T_trial and mean distance, e.g. "11.9s/7.9m": a checkpoint that stands or creeps at ~0.1 m/s
    shows here even where it still survives."""
    trial = "n/a" if math.isnan(result.T_trial) else f"{result.T_trial:.1f}s"
    return f"{trial}/{result.mean_distance:.1f}m"


def checkpoints_of(path: str | Path) -> list[Path]:
    """A run directory's numbered checkpoints in order (or the given files)."""
    path = Path(path)
    if path.is_file():
        return [path]
    folder = path / "checkpoints" if (path / "checkpoints").is_dir() else path
    found = sorted(folder.glob("model_*.pt"))
    if not found:
        raise FileNotFoundError(f"no model_*.pt checkpoints in {folder}")
    return found


def pick_checkpoints(runs: list[str | Path], last: int = 0, every: int = 1) -> dict[str, list[Path]]:
    """From each run on its own: its last `last` checkpoints (0: all), then every `every`-th counted
    back from the newest, so the newest is always among them."""
    if last < 0 or every < 1:
        raise ValueError(f"last = {last}, every = {every}: need last >= 0 and every >= 1")
    return {str(run): checkpoints_of(run)[-last if last else 0:][::-1][::every][::-1] for run in runs}


def mean_over_checkpoints(per_checkpoint: list[dict[str, ScenarioResult]]) -> dict:
    """A run's recipe measured over several of its checkpoints rather than one: the mean selection score
    and per-scenario mean E_succ / E_surv. One checkpoint's ice success swings by tens of points from
    one evaluation interval to the next, so one checkpoint compares recipes badly."""
    if not per_checkpoint:
        raise ValueError("mean_over_checkpoints needs at least one checkpoint's results")
    n = len(per_checkpoint)
    scenarios = list(per_checkpoint[0])
    return {"checkpoints": n,
            "score": round(sum(selection_score(r) for r in per_checkpoint) / n, 2),
            **{f"{sc} succ/surv": (f"{sum(r[sc].E_succ for r in per_checkpoint) / n:.1f}/"
                                   f"{sum(r[sc].E_surv for r in per_checkpoint) / n:.1f}") for sc in scenarios}}


def method_means_over_runs(by_method: dict[str, dict[str, list[dict[str, ScenarioResult]]]]) -> dict:
    """For each method given with two or more runs: the mean over all of its runs' checkpoints, and each
    run's own mean score. From-scratch runs of one method differ on ice by as much as methods do, so a
    method is compared by several runs, not one."""
    out = {}
    for method, runs in by_method.items():
        if len(runs) < 2:
            continue
        pooled = [r for results in runs.values() for r in results]
        out[method] = {"runs": len(runs), **mean_over_checkpoints(pooled),
                       "run_scores": [mean_over_checkpoints(results)["score"] for results in runs.values()]}
    return out


def _select(args: argparse.Namespace) -> int:
    cfg = SelectionConfig(episodes=args.episodes, seed=args.seed,
                          scenarios=tuple(args.scenarios) if args.scenarios else SELECTION_SCENARIOS)
    cfg.eval_config()                                   # bad scenarios fail before any simulation
    picks = pick_checkpoints(args.runs, last=args.last, every=args.every)
    from tqdm import tqdm  # noqa: PLC0415

    from woi.rl.policy import load_policy  # noqa: PLC0415
    rows, means = [], {}
    by_method: dict[str, dict[str, list]] = {}     # method -> run -> its checkpoints' results, of that method
    bar = tqdm(total=sum(len(paths) for paths in picks.values()), unit="ckpt", desc="select")
    for run, paths in picks.items():
        per_checkpoint = []
        for path in paths:
            policy = load_policy(path)
            score, results = score_policy(policy, cfg, nthread=args.threads)
            per_checkpoint.append(results)
            by_method.setdefault(policy.exp.method, {}).setdefault(run, []).append(results)
            rows.append({"checkpoint": str(path), "iteration": policy.checkpoint.get("iteration"),
                         "env_steps": policy.checkpoint.get("env_steps"), "score": round(score, 2),
                         **{f"{n} succ/surv": f"{r.E_succ:.0f}/{r.E_surv:.0f}" for n, r in results.items()},
                         **{f"{n} T_trial/dist": speed_summary(r) for n, r in results.items()},
                         "mean T_trial s": _finite_or_none(round(mean_trial_time(results), 2))})
            tqdm.write(" ".join(f"{k}={v}" for k, v in rows[-1].items()))
            bar.update()
        if len(paths) > 1:
            means[run] = mean_over_checkpoints(per_checkpoint)
    bar.close()
    for run, m in means.items():
        print(f"mean of {run}: " + " ".join(f"{k}={v}" for k, v in m.items()))
    method_means = method_means_over_runs(by_method)
    for method, m in method_means.items():
        print(f"mean of method {method}: " + " ".join(f"{k}={v}" for k, v in m.items()))
    best = max(rows, key=rank_key)
    print(f"best: {best['checkpoint']} (score {best['score']}; {cfg.episodes} episodes per scenario, seed {cfg.seed})")
    if args.json:
        Path(args.json).write_text(json.dumps({"config": vars(cfg) | {"scenarios": list(cfg.scenarios)},
                                               "rows": rows, "best": best, "run_means": means,
                                               "method_means": method_means}, indent=1))
    return 0


def register(sub) -> None:
    p = sub.add_parser("select", help="rank a run's checkpoints by a short walking evaluation")
    p.add_argument("runs", nargs="+", help="run directories or checkpoint files")
    p.add_argument("--episodes", type=int, default=SelectionConfig.episodes, help="episodes per scenario")
    p.add_argument("--scenarios", nargs="*", default=None,
                   help=f"scenarios (default: {' '.join(SELECTION_SCENARIOS)})")
    p.add_argument("--seed", type=int, default=SelectionConfig.seed, help="evaluation seed (results use 0)")
    p.add_argument("--last", type=int, default=0, help="only the last N checkpoints")
    p.add_argument("--every", type=int, default=1, help="every k-th checkpoint, counted back from the newest")
    p.add_argument("--json", default=None, help="write the ranking here")
    p.add_argument("--threads", type=thread_count, default=None,
                   help="MuJoCo threads (default: all cores; 1 beside a training run)")
    p.set_defaults(func=_select)

