"""Training curves: one run's or several overlaid (`woi curves`)."""

import json
import subprocess
import sys

import pytest

from woi.rl.curve import _smoothed, load_history, plot_curves, window_means


def _history(n: int, rate: float) -> list[dict]:
    return [{"iteration": i + 1, "env_steps": 6144 * (i + 1), "wall_seconds": (i + 1) / rate,
             "mean_reward": float(i), "mean_episode_length": 10.0 * i, "steps_per_s": 6144 * rate}
            for i in range(n)]


def test_trailing_mean():
    assert _smoothed([1.0, 3.0, 5.0, 7.0], 1) == [1.0, 3.0, 5.0, 7.0]
    assert _smoothed([1.0, 3.0, 5.0, 7.0], 2) == [1.0, 2.0, 4.0, 6.0]
    assert _smoothed([2.0, 4.0], 10) == [2.0, 3.0]


def test_history_from_run_dir_and_checkpoint(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "curve.json").write_text(json.dumps(_history(3, 1.0)))
    assert [r["iteration"] for r in load_history(tmp_path / "run")] == [1, 2, 3]
    with pytest.raises(FileNotFoundError, match="without curve.json"):
        load_history(tmp_path)
    shipped = load_history("src/woi/checkpoints/cpu_woi.pt")
    assert shipped[-1]["iteration"] == 6400 and shipped[-1]["env_steps"] == 39_321_600


def test_overlay_writes_png_and_rejects_bad_axes(tmp_path):
    runs = {"fast": _history(50, 2.0), "slow": _history(50, 1.0)}
    out = plot_curves(runs, tmp_path / "c.png", x="hours", smooth=5)
    assert out.stat().st_size > 10_000 and out.read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(ValueError, match="'iterations'"):
        plot_curves(runs, tmp_path / "d.png", x="iterations")
    with pytest.raises(ValueError, match="smooth = 0"):
        plot_curves(runs, tmp_path / "d.png", smooth=0)


def test_cli_needs_one_label_per_run(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "curve.json").write_text(json.dumps(_history(5, 1.0)))
    cmd = [sys.executable, "-m", "woi.cli", "curves", str(tmp_path / "a"), str(tmp_path / "a"),
           "-o", str(tmp_path / "c.png")]
    dup = subprocess.run(cmd, capture_output=True, text=True)
    assert dup.returncode != 0 and "duplicates" in dup.stderr
    ok = subprocess.run(cmd + ["--labels", "x", "y", "--at", "5", "9", "--window", "2"], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    assert "  x: 5: 3.50 (35)" in ok.stdout and "9:" not in ok.stdout   # the mean of rewards 3 and 4; 9 not reached
    assert (tmp_path / "c.png").exists()


def test_window_means_skip_unreached_iterations():
    history = _history(100, 1.0)          # mean_reward = iteration - 1
    rows = window_means(history, [50, 100, 150], window=50)
    assert [r["iteration"] for r in rows] == [50, 100]    # 150 not reached: no partial mean
    assert rows[0]["mean_reward"] == pytest.approx(24.5) and rows[1]["mean_reward"] == pytest.approx(74.5)
    assert rows[1]["mean_episode_length"] == pytest.approx(745.0) and rows[1]["env_steps"] == 6144 * 100
    with pytest.raises(ValueError, match="window = 0"):
        window_means(history, [50], window=0)
