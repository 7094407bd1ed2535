"""Figures like the paper's Figs. 3–5, written as PNG with matplotlib's Agg renderer.

* ``plot_contact_foot_speed`` — Figs. 3 and 5: tangential speed of the contact foot over the steps
  of an episode, per method: mean over episodes and a percentile band, one panel per scenario.
  The input per method is the (N, T) array of ``woi.eval.metrics.contact_foot_speed`` (NaN where no
  foot is in contact or the episode has ended; those entries are left out of mean and band).
* ``plot_outcome_bars`` — Fig. 4: E_surv / E_succ / E_stuck per scenario and method, with the
  paper's values marked where it has them.
* ``plot_friction_estimate`` — the estimator's μ_est against the ground-truth μ_contact (and the
  predictor's μ_pred) over one episode.

Figures are built on ``matplotlib.figure.Figure`` directly (no pyplot state, no global backend
switch), which renders through Agg whatever backend the process has selected.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from woi.eval.metrics import ScenarioResult
from woi.eval.paper_numbers import method_label, paper_cell
from woi.eval.tables import scenario_order
from woi.utils.files import atomic_write

DPI = 120
OUTCOME_METRICS = (("E_surv", "survival"), ("E_succ", "success"), ("E_stuck", "stuck"))


def _colors(n: int) -> list:
    palette = [f"C{i}" for i in range(10)]
    return [palette[i % 10] for i in range(n)]


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    return path


def _grid(n: int, max_cols: int = 4) -> tuple[int, int]:
    cols = min(n, max_cols)
    return (n + cols - 1) // cols, cols


def band_stats(speed: np.ndarray, band: tuple[float, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-step (mean, low, high) over episodes of an (N, T) array with NaN gaps."""
    speed = np.asarray(speed, dtype=float)
    if speed.ndim != 2:
        raise ValueError(f"contact-foot speed must be (episodes, steps), got shape {speed.shape}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # steps with no contact anywhere: NaN
        mean = np.nanmean(speed, axis=0)
        low, high = np.nanpercentile(speed, band, axis=0)
    return mean, low, high


DEFAULT_BAND = (10.0, 90.0)   # percentiles of the contact-foot-speed band (Figs. 3/5)


@dataclass(frozen=True)
class SpeedBands:
    """Per-step (mean, low, high) of the contact-foot speed over `episodes` episodes: what Figs. 3/5
    plot, small enough to keep beside a results file so a later `woi eval` can redraw the figure."""

    mean: np.ndarray
    low: np.ndarray
    high: np.ndarray
    episodes: int
    band: tuple[float, float] = DEFAULT_BAND   # the percentiles `low` and `high` are


def speed_bands(speed: np.ndarray, band: tuple[float, float] = DEFAULT_BAND) -> SpeedBands:
    return SpeedBands(*band_stats(speed, band), episodes=int(np.asarray(speed).shape[0]),
                      band=(float(band[0]), float(band[1])))


def save_speed_bands(path: str | Path, bands: Mapping[str, SpeedBands]) -> Path:
    """`bands[scenario]` → one .npz (float32)."""
    arrays = {}
    for scenario, b in bands.items():
        for field in ("mean", "low", "high"):
            arrays[f"{scenario}|{field}"] = np.asarray(getattr(b, field), dtype=np.float32)
        arrays[f"{scenario}|episodes"] = np.array(b.episodes)
        arrays[f"{scenario}|band"] = np.array(b.band, dtype=np.float32)
    with atomic_write(path) as f:   # a file object: savez would append ".npz" to a temporary name
        np.savez_compressed(f, **arrays)
    return Path(path)


def load_speed_bands(path: str | Path) -> dict[str, SpeedBands]:
    with np.load(path) as z:
        scenarios = dict.fromkeys(k.rsplit("|", 1)[0] for k in z.files)
        return {sc: SpeedBands(z[f"{sc}|mean"], z[f"{sc}|low"], z[f"{sc}|high"], int(z[f"{sc}|episodes"]),
                               tuple(map(float, z[f"{sc}|band"])) if f"{sc}|band" in z.files else DEFAULT_BAND)
                for sc in scenarios}


def plot_contact_foot_speed(
    series: Mapping[str, Mapping[str, np.ndarray]] | Mapping[str, np.ndarray],
    path: str | Path,
    v_slip: float | None = None,
    band: tuple[float, float] = DEFAULT_BAND,
    title: str = "Tangential velocity of the contact foot",
) -> Path:
    """``series[scenario][method]`` (or ``series[method]`` for one panel) → one panel per scenario,
    x = step, y = tangential contact-foot speed (m/s): mean line and ``band`` percentile band.
    A value is an (episodes, steps) array or precomputed ``SpeedBands`` (whose own band must be
    ``band``: the title states one band for every curve)."""
    first = next(iter(series.values()), None)
    if first is None:
        raise ValueError("plot_contact_foot_speed: no data")
    if isinstance(first, (np.ndarray, SpeedBands)):
        series = {"": series}  # one unnamed panel
    methods: list[str] = []
    for per_method in series.values():
        methods += [m for m in per_method if m not in methods]
    color = dict(zip(methods, _colors(len(methods))))

    rows, cols = _grid(len(series))
    fig = Figure(figsize=(4.6 * cols, 3.3 * rows), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False, sharey=True)
    for ax, (scenario, per_method) in zip(axes.flat, series.items()):
        for method, speed in per_method.items():
            b = speed if isinstance(speed, SpeedBands) else speed_bands(speed, band)
            if b.band != tuple(band):
                raise ValueError(f"{method} on {scenario or 'the panel'}: its band is the {b.band} "
                                 f"percentiles, the plot's is {tuple(band)}")
            mean, low, high = b.mean, b.low, b.high
            steps = np.arange(1, mean.shape[0] + 1)
            label = f"{method_label(method)} (n={b.episodes})"
            ax.fill_between(steps, low, high, color=color[method], alpha=0.18, linewidth=0)
            ax.plot(steps, mean, color=color[method], linewidth=1.2, label=label)
        if v_slip is not None:
            ax.axhline(v_slip, color="0.3", linestyle="--", linewidth=0.9, label=f"v_slip = {v_slip:g} m/s")
        if scenario:
            ax.set_title(scenario, fontsize=10)
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
        ax.set_ylim(bottom=0.0)
    for ax in axes[:, 0]:
        ax.set_ylabel("tangential speed (m/s)")
    for ax in list(axes.flat)[len(series):]:
        ax.set_visible(False)
    axes.flat[0].legend(fontsize=8, loc="upper right")
    fig.suptitle(f"{title}: mean over episodes, band {band[0]:g}–{band[1]:g} percentile", fontsize=11)
    return _save(fig, path)


def plot_outcome_bars(
    results: Mapping[str, Mapping[str, ScenarioResult]],
    path: str | Path,
    methods: Sequence[str] | None = None,
    scenarios: Sequence[str] | None = None,
    show_paper: bool = True,
    title: str = "Survival, success and stuck rates",
) -> Path:
    """Three panels (E_surv, E_succ, E_stuck); x = scenario, grouped bars per method; the paper's
    value for a bar, where it has one, is drawn as a black tick."""
    methods = list(results) if methods is None else list(methods)
    scenarios = scenario_order(results) if scenarios is None else list(scenarios)
    if not methods or not scenarios:
        raise ValueError("plot_outcome_bars: no methods or no scenarios")
    x = np.arange(len(scenarios))
    width = 0.8 / len(methods)
    fig = Figure(figsize=(max(7.0, 1.1 * len(scenarios) * 1.6), 8.0), layout="constrained")
    axes = fig.subplots(len(OUTCOME_METRICS), 1, sharex=True)
    paper_drawn = False
    for ax, (metric, word) in zip(axes, OUTCOME_METRICS):
        for k, (method, c) in enumerate(zip(methods, _colors(len(methods)))):
            per = results.get(method, {})
            values = [getattr(per[s], metric) if s in per else np.nan for s in scenarios]
            offs = x - 0.4 + width * (k + 0.5)
            bars = ax.bar(offs, values, width * 0.92, color=c, label=method_label(method))
            # Values on the bars: a 0 % bar is otherwise invisible. Upright when many bars share a group.
            crowded = len(methods) > 4
            ax.bar_label(bars, fmt="%.0f" if crowded else "%.1f", fontsize=6 if crowded else 7, padding=1,
                         rotation=90 if crowded else 0)
            if show_paper:
                paper = [(paper_cell(method, s) or {}).get(metric, np.nan) for s in scenarios]
                if np.isfinite(paper).any():
                    ax.scatter(offs, paper, marker="_", s=160, color="black", linewidths=2,
                               zorder=3, label=None if paper_drawn else "paper (Tables 2-3)")
                    paper_drawn = True
        ax.set_ylabel(f"{metric} (%)\n{word}")
        ax.set_ylim(0, 112)
        ax.grid(axis="y", alpha=0.3)
    axes[-1].set_xticks(x, scenarios)
    axes[-1].set_xlabel("scenario")
    fig.suptitle(title, fontsize=11)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", fontsize=8, ncols=min(len(labels), 6))
    return _save(fig, path)


def plot_friction_estimate(
    path: str | Path,
    mu_contact: np.ndarray,
    mu_est: np.ndarray,
    mu_pred: np.ndarray | None = None,
    dt: float | None = None,
    title: str = "Friction estimate over one episode",
) -> Path:
    """μ_est (and μ_pred) against the ground-truth μ_contact over one episode's steps; x in seconds
    when ``dt`` is given, else in steps."""
    mu_contact = np.asarray(mu_contact, dtype=float)
    mu_est = np.asarray(mu_est, dtype=float)
    if mu_contact.ndim != 1 or mu_est.shape != mu_contact.shape:
        raise ValueError(
            f"mu_contact and mu_est must be 1-D of equal length, got {mu_contact.shape} and {mu_est.shape}"
        )
    if mu_pred is not None:
        mu_pred = np.asarray(mu_pred, dtype=float)
        if mu_pred.shape != mu_contact.shape:
            raise ValueError(f"mu_pred must have shape {mu_contact.shape}, got {mu_pred.shape}")
    steps = np.arange(1, mu_contact.shape[0] + 1)
    x = steps * dt if dt else steps
    fig = Figure(figsize=(8.0, 3.4), layout="constrained")
    ax = fig.subplots()
    ax.step(x, mu_contact, where="post", color="black", linewidth=1.6, label="μ_contact (ground truth)")
    ax.plot(x, mu_est, color="C0", linewidth=1.1, label="μ_est (estimator)")
    if mu_pred is not None:
        ax.step(x, mu_pred, where="post", color="C3", linewidth=1.1, linestyle="--",
                label="μ_pred (predictor)")
    err = np.nanmean(np.abs(mu_est - mu_contact))
    ax.set_title(f"{title} (mean |μ_est − μ_contact| = {err:.3f})", fontsize=10)
    ax.set_xlabel("time (s)" if dt else "step")
    ax.set_ylabel("friction coefficient μ")
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    return _save(fig, path)
