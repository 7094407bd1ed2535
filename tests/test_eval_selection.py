"""Checkpoint selection by a short walking evaluation: the score, the checkpoint listing, bad input."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import pytest

from woi.eval.metrics import ScenarioResult
from woi.eval.scenarios import ScenarioError
from woi.eval.selection import (
    SelectionConfig,
    checkpoints_of,
    mean_trial_time,
    rank_key,
    selection_score,
    speed_summary,
)


def result(name, succ, surv):
    return ScenarioResult(scenario=name, n_episodes=10, E_surv=surv, E_succ=succ, E_stuck=surv - succ,
                          E_slip=0.0, E_slip_episode_mean=0.0, E_fall=100 - surv, T_trial=8.0,
                          T_trial_std=0.0, mean_distance=5.0, slip_steps=0, contact_steps=1, n_truncated=0)


def test_score_is_the_mean_of_success_and_survival_over_scenarios():
    # (100 + 100) / 2 = 100 on high μ; (0 + 60) / 2 = 30 on ice → mean 65.
    assert selection_score({"mu=1.0": result("mu=1.0", 100, 100), "mu=0.1": result("mu=0.1", 0, 60)}) == 65.0
    # Staying up on ice beats falling there, at equal success elsewhere.
    up = {"a": result("a", 90, 90), "b": result("b", 0, 80)}
    down = {"a": result("a", 90, 90), "b": result("b", 0, 10)}
    assert selection_score(up) > selection_score(down)
    with pytest.raises(ValueError):
        selection_score({})


def test_speed_summary_tells_a_walk_from_a_creep():
    walk = result("mu=1.0", 100, 100)
    assert speed_summary(walk) == "8.0s/5.0m"
    creep = dataclasses.replace(walk, E_succ=0.0, T_trial=float("nan"), mean_distance=1.9)
    assert speed_summary(creep) == "n/a/1.9m"


def test_a_tie_on_score_goes_to_the_quicker_walker_then_the_newer():
    quick = {"a": dataclasses.replace(result("a", 98, 98), T_trial=6.6), "b": result("b", 100, 100)}
    slow = {"a": dataclasses.replace(result("a", 98, 98), T_trial=6.9), "b": result("b", 100, 100)}
    assert mean_trial_time(quick) == pytest.approx(7.3)
    nowhere = {"a": dataclasses.replace(result("a", 0, 50), T_trial=float("nan"))}
    assert mean_trial_time(nowhere) == float("inf")

    def row(it, results):
        return {"iteration": it, "score": selection_score(results), "mean T_trial s": mean_trial_time(results)}
    rows = [row(16150, quick), row(16446, slow)]
    assert max(rows, key=rank_key)["iteration"] == 16150
    assert max([row(16150, slow), row(16446, slow)], key=rank_key)["iteration"] == 16446
    assert max([row(1, quick), {"iteration": 2, "score": selection_score(quick), "mean T_trial s": None}],
               key=rank_key)["iteration"] == 1
    better = {"a": dataclasses.replace(result("a", 99, 99), T_trial=9.0), "b": result("b", 100, 100)}
    assert max(rows + [row(15000, better)], key=rank_key)["iteration"] == 15000


def test_checkpoints_of_lists_a_runs_numbered_checkpoints_in_order(tmp_path):
    ckpts = tmp_path / "run" / "checkpoints"
    ckpts.mkdir(parents=True)
    for name in ("model_00100.pt", "model_00025.pt", "latest.pt", "best.pt"):
        (ckpts / name).write_bytes(b"")
    assert [p.name for p in checkpoints_of(tmp_path / "run")] == ["model_00025.pt", "model_00100.pt"]
    assert checkpoints_of(ckpts / "best.pt") == [ckpts / "best.pt"]
    with pytest.raises(FileNotFoundError, match="no model_"):
        checkpoints_of(tmp_path)


def test_last_and_every_pick_from_each_run_on_its_own(tmp_path):
    from woi.eval.selection import pick_checkpoints
    for run, its in (("a", (100, 200, 300)), ("b", (50, 150, 250, 350))):
        ckpts = tmp_path / run / "checkpoints"
        ckpts.mkdir(parents=True)
        for it in its:
            (ckpts / f"model_{it:05d}.pt").write_bytes(b"")
    runs = [tmp_path / "a", tmp_path / "b"]

    def names(picks):
        return {Path(run).name: [p.stem[-3:] for p in paths] for run, paths in picks.items()}
    assert names(pick_checkpoints(runs, last=2)) == {"a": ["200", "300"], "b": ["250", "350"]}
    assert names(pick_checkpoints(runs, every=2)) == {"a": ["100", "300"], "b": ["150", "350"]}
    assert names(pick_checkpoints(runs, last=3, every=2)) == {"a": ["100", "300"], "b": ["150", "350"]}
    assert sum(len(v) for v in pick_checkpoints(runs).values()) == 7
    with pytest.raises(ValueError, match="every = 0"):
        pick_checkpoints(runs, every=0)


def test_bad_selection_scenario_fails_before_simulation():
    with pytest.raises(ScenarioError, match="mu=7"):
        SelectionConfig(scenarios=("mu=7",)).eval_config()


def test_mean_over_checkpoints_averages_score_and_rates():
    from woi.eval.selection import mean_over_checkpoints
    a = {"mu=1.0": result("mu=1.0", 100, 100), "mu=0.1": result("mu=0.1", 40, 60)}   # score (100 + 50) / 2 = 75
    b = {"mu=1.0": result("mu=1.0", 90, 90), "mu=0.1": result("mu=0.1", 60, 60)}     # score (90 + 60) / 2 = 75
    c = {"mu=1.0": result("mu=1.0", 80, 100), "mu=0.1": result("mu=0.1", 20, 20)}    # score (90 + 20) / 2 = 55
    m = mean_over_checkpoints([a, b, c])
    assert m == {"checkpoints": 3, "score": 68.33, "mu=1.0 succ/surv": "90.0/96.7", "mu=0.1 succ/surv": "40.0/46.7"}
    with pytest.raises(ValueError, match="at least one"):
        mean_over_checkpoints([])


def test_method_means_pool_a_methods_runs_and_keep_each_runs_score():
    from woi.eval.selection import method_means_over_runs
    a = {"mu=0.1": result("mu=0.1", 40, 60)}     # score 50
    b = {"mu=0.1": result("mu=0.1", 80, 80)}     # score 80
    c = {"mu=0.1": result("mu=0.1", 20, 20)}     # score 20
    got = method_means_over_runs({"woi": {"run1": [a, b], "run2": [c]}, "wo_vlm": {"run3": [a]}})
    assert set(got) == {"woi"}                   # one run of a method: nothing to pool
    assert got["woi"] == {"runs": 2, "checkpoints": 3, "score": 50.0, "mu=0.1 succ/surv": "46.7/53.3",
                          "run_scores": [65.0, 20.0]}


def test_woi_select_ranks_a_runs_checkpoints_and_averages_them(tmp_path):
    import json

    from woi.cli import main
    run = tmp_path / "run"
    assert main(["train", "--num-envs", "4", "--steps-per-env", "4", "--save-interval", "1", "--iterations", "2",
                 "--run-dir", str(run)]) == 0
    out = tmp_path / "select.json"
    assert main(["select", str(run), "--episodes", "2", "--scenarios", "mu=1.0", "--seed", "3", "--threads", "1",
                 "--json", str(out)]) == 0
    got = json.loads(out.read_text())
    assert [r["iteration"] for r in got["rows"]] == [1, 2]
    mean = got["run_means"][str(run)]
    assert mean["checkpoints"] == 2
    assert mean["score"] == round(sum(r["score"] for r in got["rows"]) / 2, 2)
    assert got["best"]["score"] == max(r["score"] for r in got["rows"])
    assert all(r["mean T_trial s"] is None or r["mean T_trial s"] > 0 for r in got["rows"])
    assert got["method_means"] == {}              # one run per method

    shutil.copytree(run, tmp_path / "run_b")      # a second run of the same method
    assert main(["select", str(run), str(tmp_path / "run_b"), "--episodes", "2", "--scenarios", "mu=1.0",
                 "--seed", "3", "--threads", "1", "--json", str(out)]) == 0
    pooled = json.loads(out.read_text())["method_means"]["woi"]
    assert pooled["runs"] == 2 and pooled["checkpoints"] == 4
    assert pooled["run_scores"] == [mean["score"], mean["score"]]   # same checkpoints, same seed
