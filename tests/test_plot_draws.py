"""scripts/plot_draws.py: draws pooled per label from `woi eval` results files, and the plot written."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from woi.eval.metrics import ScenarioResult
from woi.eval.tables import save_results

_SPEC = importlib.util.spec_from_file_location(
    "plot_draws", Path(__file__).resolve().parents[1] / "scripts" / "plot_draws.py")
plot_draws = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(plot_draws)


def _results(path: Path, method: str, success: dict[str, float]) -> str:
    """A results file as `woi eval` writes it, with the given E_succ per scenario."""
    cells = {sc: ScenarioResult(scenario=sc, n_episodes=10, E_surv=v, E_succ=v, E_stuck=0.0, E_slip=40.0,
                                E_slip_episode_mean=40.0, E_fall=100 - v, T_trial=9.0, T_trial_std=0.3,
                                mean_distance=8.0, slip_steps=4, contact_steps=10, n_truncated=0)
             for sc, v in success.items()}
    save_results(path, {method: cells})
    return str(path)


def test_draws_of_one_label_are_pooled_and_the_plot_is_written(tmp_path):
    a1 = _results(tmp_path / "a1.json", "woi", {"mu=0.1": 90.0, "mu=1.0": 100.0})
    a2 = _results(tmp_path / "a2.json", "woi", {"mu=0.1": 80.0})                # a draw without mu=1.0
    b = _results(tmp_path / "b.json", "wo_vlm", {"mu=0.1": 70.0, "mu=1.0": 99.0})
    out = tmp_path / "plots" / "draws.png"
    summary = plot_draws.main([f"A={a1}", f"A={a2}", f"B={b}", "--scenarios", "mu=0.1", "mu=1.0", "--out", str(out)])
    assert summary["A"]["mu=0.1"] == {"draws": [90.0, 80.0], "mean": 85.0, "min": 80.0, "max": 90.0}
    assert summary["A"]["mu=1.0"]["draws"] == [100.0]                           # only the draw that has it
    assert summary["B"]["mu=0.1"]["mean"] == 70.0
    assert out.stat().st_size > 1000


def test_a_file_with_several_methods_or_a_missing_label_is_refused(tmp_path):
    both = tmp_path / "both.json"
    both.write_text(json.dumps({"metadata": {}, "results": {"woi": {}, "dwl": {}}}))
    with pytest.raises(ValueError, match="one method"):
        plot_draws.load_success(both)
    with pytest.raises(SystemExit):
        plot_draws.main([str(both)])
