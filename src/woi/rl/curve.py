"""The training curve of a run (curve.json, one row per iteration) as a PNG."""

from __future__ import annotations

import json
from pathlib import Path

# The auxiliary losses the actors report (woi.models.actor): the estimator's, or DWL's world model's,
# with the progress bar's short name.
AUX_LOSSES = {"estimator_mse": "est", "reconstruction_mse": "rec"}

PANELS = (
    ("mean_reward", "mean episode reward"),
    ("mean_episode_length", "mean episode length (steps)"),
    ("Episode/distance_x", "distance along +x per episode (m)"),
    (tuple(f"loss/{k}" for k in AUX_LOSSES), "auxiliary loss (estimator / world-model MSE)"),
    ("Curriculum/mu_low", "lowest μ in the draw"),
    ("steps_per_s", "env steps / s"),
)


def plot_curve(history: list[dict], path: str | Path, title: str = "") -> Path:
    from matplotlib.figure import Figure  # noqa: PLC0415

    fig = Figure(figsize=(12, 6.5), constrained_layout=True)
    axes = fig.subplots(2, 3).flatten()
    steps = [r["env_steps"] / 1e6 for r in history]
    for ax, (keys, label) in zip(axes, PANELS):
        keys = (keys,) if isinstance(keys, str) else keys   # the first key a method logs
        key = next((k for k in keys if history and k in history[-1]), keys[0])
        pts = [(s, r[key]) for s, r in zip(steps, history) if key in r]
        if pts:
            xs, ys = zip(*pts)
            ax.plot(xs, ys, lw=0.8)
        ax.set_title(label, fontsize=10)
        ax.set_xlabel("env steps (M)")
        ax.grid(alpha=0.3)
    if history:
        hours = history[-1]["wall_seconds"] / 3600
        fig.suptitle(f"{title}  —  {history[-1]['env_steps'] / 1e6:.1f}M steps, {hours:.2f} h", fontsize=11)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def plot_run(run_dir: str | Path, out: str | Path | None = None) -> Path:
    run_dir = Path(run_dir)
    history = json.loads((run_dir / "curve.json").read_text())
    return plot_curve(history, out or run_dir / "curve.png", title=run_dir.name)


def plot_checkpoint(checkpoint: str | Path, out: str | Path) -> Path:
    """The curve stored in a checkpoint's history (a shipped checkpoint has no run dir beside it)."""
    from woi.rl.checkpoint import load_checkpoint  # noqa: PLC0415

    state = load_checkpoint(checkpoint)
    return plot_curve(state["history"], out, title=f"{state['preset']}/{state['method']}")


if __name__ == "__main__":
    import sys

    if len(sys.argv) != 3:
        raise SystemExit("usage: python -m woi.rl.curve CHECKPOINT_OR_RUN_DIR OUT.png")
    src = Path(sys.argv[1])
    print(plot_run(src, sys.argv[2]) if (src / "curve.json").exists() else plot_checkpoint(src, sys.argv[2]))
