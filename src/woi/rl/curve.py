"""Training curves (curve.json, one row per iteration) as PNGs: one run's, or several runs overlaid
against env steps or wall-clock hours (`woi curves`), e.g. to compare two recipes' learning per sample
and per hour."""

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
X_AXES = {"env_steps": ("env steps (M)", lambda r: r["env_steps"] / 1e6),
          "hours": ("wall-clock hours", lambda r: r["wall_seconds"] / 3600)}


def load_history(source: str | Path) -> list[dict]:
    """A run directory's curve.json, or the history stored in a checkpoint (a shipped one has no run dir)."""
    source = Path(source)
    if source.is_dir():
        curve = source / "curve.json"
        if not curve.exists():
            raise FileNotFoundError(f"{source} is a directory without curve.json: not a run directory")
        return json.loads(curve.read_text())
    from woi.rl.checkpoint import load_checkpoint  # noqa: PLC0415

    return load_checkpoint(source)["history"]


def _smoothed(ys: list[float], window: int) -> list[float]:
    """Trailing mean over `window` iterations (1: the raw values)."""
    out, total = [], 0.0
    for i, y in enumerate(ys):
        total += y
        if i >= window:
            total -= ys[i - window]
        out.append(total / min(i + 1, window))
    return out


def window_means(history: list[dict], at: list[int], window: int = 50,
                 keys: tuple[str, ...] = ("mean_reward", "mean_episode_length")) -> list[dict]:
    """Each key's mean over the `window` iterations up to each iteration in `at`: the figure TRAINING.md
    compares recipes by (one iteration's reward is too noisy). An iteration whose whole window the run
    has not reached is left out, so a shorter run does not report a partial mean."""
    if window < 1:
        raise ValueError(f"window = {window}: must be >= 1 (iterations)")
    rows = []
    for end in at:
        span = [r for r in history if end - window < r["iteration"] <= end]
        if len(span) == window:
            rows.append({"iteration": end, "env_steps": span[-1]["env_steps"],
                         **{k: sum(r[k] for r in span) / window for k in keys if k in span[-1]}})
    return rows


def plot_curves(histories: dict[str, list[dict]], path: str | Path, x: str = "env_steps", smooth: int = 1) -> Path:
    """Each run's curve in every panel, against `x` ("env_steps" or "hours"); a legend when there are several."""
    if x not in X_AXES:
        raise ValueError(f"x = {x!r}: choose one of {sorted(X_AXES)}")
    if smooth < 1:
        raise ValueError(f"smooth = {smooth}: must be >= 1 (iterations)")
    from matplotlib.figure import Figure  # noqa: PLC0415

    x_label, x_of = X_AXES[x]
    fig = Figure(figsize=(12, 6.5), constrained_layout=True)
    axes = fig.subplots(2, 3).flatten()
    for name, history in histories.items():
        for ax, (keys, _) in zip(axes, PANELS):
            keys = (keys,) if isinstance(keys, str) else keys   # the first key a method logs
            key = next((k for k in keys if history and k in history[-1]), keys[0])
            pts = [(x_of(r), r[key]) for r in history if key in r]
            if pts:
                xs, ys = zip(*pts)
                ax.plot(xs, _smoothed(list(ys), smooth), lw=0.8, label=name)
    for ax, (_, label) in zip(axes, PANELS):
        ax.set_title(label, fontsize=10)
        ax.set_xlabel(x_label)
        ax.grid(alpha=0.3)
    if len(histories) > 1:
        axes[0].legend(fontsize=8)
    ends = [f"{name}: {h[-1]['env_steps'] / 1e6:.1f}M steps, {h[-1]['wall_seconds'] / 3600:.2f} h"
            for name, h in histories.items() if h]
    fig.suptitle("  —  ".join(ends), fontsize=11)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def plot_curve(history: list[dict], path: str | Path, title: str = "") -> Path:
    """One run's curve (the trainer writes it to the run directory after every learn())."""
    return plot_curves({title or "run": history}, path)
