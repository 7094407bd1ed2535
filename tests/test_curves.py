"""Training curves: one run's or several overlaid (`woi curves`)."""

import json
import subprocess
import sys

import pytest

from woi.rl.checkpoint import CheckpointError
from woi.rl.curve import (
    CURVE_FILE,
    _smoothed,
    append_curve,
    load_history,
    panel_title,
    plot_curves,
    plotted_panels,
    window_means,
    write_curve_csv,
)


def _history(n: int, rate: float) -> list[dict]:
    return [{"iteration": i + 1, "env_steps": 6144 * (i + 1), "wall_seconds": (i + 1) / rate,
             "mean_reward": float(i), "mean_episode_length": 10.0 * i, "steps_per_s": 6144 * rate}
            for i in range(n)]


def test_trailing_mean():
    assert _smoothed([1.0, 3.0, 5.0, 7.0], 1) == [1.0, 3.0, 5.0, 7.0]
    assert _smoothed([1.0, 3.0, 5.0, 7.0], 2) == [1.0, 2.0, 4.0, 6.0]
    assert _smoothed([2.0, 4.0], 10) == [2.0, 3.0]


def test_history_from_run_dir_curve_files_and_checkpoints(tmp_path):
    (tmp_path / "run").mkdir()
    append_curve(tmp_path / "run", _history(2, 1.0))
    append_curve(tmp_path / "run", _history(3, 1.0)[2:])
    assert [r["iteration"] for r in load_history(tmp_path / "run")] == [1, 2, 3]
    assert load_history(tmp_path / "run" / CURVE_FILE) == _history(3, 1.0)
    (tmp_path / "old").mkdir()        # a run written while the curve was one JSON list
    (tmp_path / "old" / "curve.json").write_text(json.dumps(_history(4, 1.0)))
    assert len(load_history(tmp_path / "old")) == 4
    with pytest.raises(FileNotFoundError, match=f"without {CURVE_FILE}"):
        load_history(tmp_path)
    # a shipped policy holds no curve; its curve is kept beside its figure in results/
    with pytest.raises(CheckpointError, match="holds no training curve"):
        load_history("src/woi/checkpoints/cpu_woi.pt")
    # the shipped WoI's from-scratch run to 6400, every 5th iteration (its two short fine-tune stages kept none)
    shipped = load_history("results/aware_s0/training_curve.csv")
    assert len(shipped) == 1281 and shipped[-1]["iteration"] == 6400 and shipped[-1]["env_steps"] == 39_321_600
    assert {"mean_reward", "loss/estimator_mse", "Curriculum/mu_low", "wall_seconds"} <= set(shipped[-1])


def test_csv_keeps_the_plotted_columns_to_six_digits(tmp_path):
    rows = [{**r, "loss/value": 1.0, "Curriculum/mu_low": 0.1234567891} for r in _history(3, 3.0)]
    del rows[1]["Curriculum/mu_low"]               # not logged at one iteration: an empty cell
    back = load_history(write_curve_csv(rows, tmp_path / "c.csv"))
    assert [r["iteration"] for r in back] == [1, 2, 3] and all(type(r["env_steps"]) is int for r in back)
    assert "loss/value" not in back[0]                                   # not plotted: not kept
    assert back[0]["Curriculum/mu_low"] == 0.123457 and "Curriculum/mu_low" not in back[1]
    assert back[2]["wall_seconds"] == pytest.approx(1.0) and back[2]["mean_reward"] == 2.0


def _two_iteration_run(tmp_path):
    """A tiny legged_gym run of 2 iterations, a checkpoint each: its experiment and run dir."""
    from woi.configs.presets import experiment
    from woi.rl.trainer import Trainer

    exp = experiment("cpu", "legged_gym")
    exp.env.num_envs, exp.train.num_steps_per_env, exp.train.save_interval = 8, 4, 1
    run = tmp_path / "run"
    trainer = Trainer(exp, run, quiet=True)
    trainer.learn(2)
    trainer.close()
    return exp, run


def test_a_run_appends_one_curve_file_and_resume_drops_rows_past_its_checkpoint(tmp_path):
    from woi.rl.checkpoint import load_checkpoint
    from woi.rl.trainer import Trainer

    exp, run = _two_iteration_run(tmp_path)
    lines = (run / CURVE_FILE).read_text().splitlines()
    assert [json.loads(line)["iteration"] for line in lines] == [1, 2]     # appended, each row once
    sizes = [(run / "checkpoints" / f"model_{i:05d}.pt").stat().st_size for i in (1, 2)]
    assert abs(sizes[1] - sizes[0]) < 1000            # no curve inside: a checkpoint's size does not grow
    assert "history" not in load_checkpoint(run / "checkpoints" / "latest.pt")
    # a kill after the curve's append but before the checkpoint's rename, mid-way through a second row
    with open(run / CURVE_FILE, "a") as f:
        f.write(json.dumps({**json.loads(lines[-1]), "iteration": 3}) + "\n" + '{"iteration": 4, "env_')
    resumed = Trainer(exp, run, resume=True, quiet=True)
    assert [r["iteration"] for r in resumed.history] == [1, 2]
    resumed.learn(1)
    resumed.close()
    assert [r["iteration"] for r in load_history(run)] == [1, 2, 3]
    assert load_history(run)[:2] == [json.loads(line) for line in lines]


def test_overlay_writes_png_and_rejects_bad_axes(tmp_path):
    runs = {"fast": _history(50, 2.0), "slow": _history(50, 1.0)}
    out = plot_curves(runs, tmp_path / "c.png", x="hours", smooth=5)
    assert out.stat().st_size > 10_000 and out.read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(ValueError, match="'iterations'"):
        plot_curves(runs, tmp_path / "d.png", x="iterations")
    with pytest.raises(ValueError, match="smooth = 0"):
        plot_curves(runs, tmp_path / "d.png", smooth=0)


def test_the_mirror_loss_panel_appears_only_for_a_run_that_logged_it(tmp_path):
    plain = _history(5, 1.0)
    labels = [label for _, label in plotted_panels({"plain": plain})]
    assert "mirror loss (left/right symmetry)" not in labels and "mean episode reward" in labels
    mirrored = [{**r, "loss/symmetry": 0.1} for r in plain]
    labels = [label for _, label in plotted_panels({"plain": plain, "mirrored": mirrored})]
    assert labels[-1] == "mirror loss (left/right symmetry)"
    assert plot_curves({"mirrored": mirrored}, tmp_path / "m.png").stat().st_size > 10_000


def test_a_constant_panel_names_its_value_in_the_title():
    assert panel_title("lowest μ in the draw", {0.1}) == "lowest μ in the draw: 0.1 throughout"
    assert panel_title("lowest μ in the draw", {0.1, 0.6}) == "lowest μ in the draw"
    assert panel_title("env steps / s", set()) == "env steps / s"     # a panel no run logged


def test_cli_needs_one_label_per_run(tmp_path):
    append_curve(tmp_path / "a", _history(5, 1.0))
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


def test_a_resume_is_marked_and_rows_before_any_episode_ended_are_not_plotted(tmp_path):
    from woi.rl.curve import restarts
    rows = _history(6, 1.0)
    rows[0]["mean_episode_length"] = rows[0]["mean_reward"] = 0.0        # a fresh run: not a restart
    rows[3]["mean_episode_length"] = rows[4]["mean_episode_length"] = 0.0   # an unmarked resume at 4
    assert restarts(rows) == [4]
    rows[3]["mean_episode_length"] = 30.0
    rows[5]["restart"] = 1                                               # a marked one
    assert restarts(rows) == [5, 6]
    back = load_history(write_curve_csv(rows, tmp_path / "c.csv"))
    assert back[5]["restart"] == 1 and type(back[5]["restart"]) is int and "restart" not in back[4]
    assert restarts(back) == [5, 6]
    assert plot_curves({"run": rows}, tmp_path / "c.png").stat().st_size > 10_000


def test_a_resumed_run_marks_its_first_row_and_spreads_its_episodes(tmp_path):
    from woi.rl.trainer import Trainer

    exp, run = _two_iteration_run(tmp_path)
    resumed = Trainer(exp, run, resume=True, quiet=True)
    assert (resumed.env.episode_length_buf == 0).all()          # a new env: every episode at its start
    resumed.learn(1)
    assert len(set(resumed.env.episode_length_buf.tolist())) > 2   # spread, not a wave of time-outs
    resumed.learn(1)
    resumed.close()
    assert [r.get("restart") for r in load_history(run)] == [None, None, 1, None]
