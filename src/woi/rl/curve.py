"""Training curves: the run dir's curve file (one JSON row per iteration, appended as the run goes, so a
run's disk grows with its length, not its square), a small CSV of the plotted columns for a curve kept
beside its figure in results/, and PNGs: one run's, or several runs overlaid against env steps or
wall-clock hours (`woi curves`), e.g. to compare two recipes' learning per sample and per hour."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

from woi.utils.files import atomic_write

CURVE_FILE = "curve.jsonl"      # in a run dir: one JSON object per line, one line per iteration
LEGACY_CURVE_FILE = "curve.json"   # runs written before the curve was appended: one JSON list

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
    ("loss/symmetry", "mirror loss (left/right symmetry)"),
)
# Panels on a log scale: the first iterations' MSE is ~50x the rest, and on a linear axis it flattens what follows.
LOG_PANELS = frozenset({"auxiliary loss (estimator / world-model MSE)"})
X_AXES = {"env_steps": ("env steps (M)", lambda r: r["env_steps"] / 1e6),
          "hours": ("wall-clock hours", lambda r: r["wall_seconds"] / 3600)}
# Set on a resumed run's first row: its envs all start over, so for an episode length its first episodes to end
# are the short ones and the reward and length panels dip without the policy having got worse.
RESTART_KEY = "restart"
# Episode panels: an iteration before any episode ended logs 0 for them, which is no measurement.
_EPISODE_KEYS = ("mean_reward", "mean_episode_length")


def _no_episode_ended(row: dict) -> bool:
    return row.get("mean_episode_length") == 0


# What a CSV curve keeps: the axes, every panel's columns (what `woi curves` plots and `--at` averages), restarts.
CSV_COLUMNS = ("iteration", "env_steps", "wall_seconds",
               *(k for keys, _ in PANELS for k in ((keys,) if isinstance(keys, str) else keys)), RESTART_KEY)
_INTEGER_COLUMNS = ("iteration", "env_steps", RESTART_KEY)


def append_curve(run_dir: str | Path, rows: list[dict]) -> None:
    """Add `rows` to the run dir's curve file, on disk before returning (the checkpoint written next
    must never count iterations the curve has not got)."""
    if not rows:
        return
    path = Path(run_dir) / CURVE_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a", encoding="utf-8") as f:
        f.write("".join(json.dumps(r) + "\n" for r in rows))
        f.flush()
        os.fsync(f.fileno())


def _read_jsonl(path: Path) -> tuple[list[dict], bool]:
    """The rows of a curve file, and whether it ended in a torn line (a kill mid-append)."""
    rows, torn = [], False
    lines = path.read_text(encoding="utf-8").splitlines()
    for i, line in enumerate(lines):
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            if i < len(lines) - 1:
                raise ValueError(f"{path}: line {i + 1} is not a JSON row of the training curve") from None
            torn = True
    return rows, torn


def read_run_curve(run_dir: str | Path, upto: int | None = None) -> list[dict]:
    """A run dir's curve (its curve file, or the whole-list file of older runs), the rows up to
    iteration `upto` when given; [] when the run dir has none."""
    run_dir = Path(run_dir)
    path, legacy = run_dir / CURVE_FILE, run_dir / LEGACY_CURVE_FILE
    if path.exists():
        rows, _ = _read_jsonl(path)
    elif legacy.exists():
        rows = json.loads(legacy.read_text())
    else:
        return []
    return rows if upto is None else [r for r in rows if r["iteration"] <= upto]


def reset_curve(run_dir: str | Path, rows: list[dict]) -> None:
    """Make the run dir's curve file hold exactly `rows` (on resume: the checkpoint's iterations, dropping
    rows a killed run appended after its last checkpoint), written atomically."""
    with atomic_write(Path(run_dir) / CURVE_FILE) as f:
        f.write("".join(json.dumps(r) + "\n" for r in rows).encode())


def write_curve_csv(history: list[dict], path: str | Path) -> Path:
    """The plotted columns of `history` as CSV (six significant digits; a column a run never logged is
    left out, an iteration without it is an empty cell)."""
    columns = [c for c in CSV_COLUMNS if any(c in r for r in history)]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as f:
        out = csv.writer(f)
        out.writerow(columns)
        for r in history:
            out.writerow(["" if c not in r else r[c] if c in _INTEGER_COLUMNS else f"{r[c]:.6g}" for c in columns])
    return path


def read_curve_csv(path: str | Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as f:
        return [{k: int(v) if k in _INTEGER_COLUMNS else float(v) for k, v in row.items() if v != ""}
                for row in csv.DictReader(f)]


def load_history(source: str | Path) -> list[dict]:
    """A training curve: a run directory's, a curve file (.jsonl, or .csv as kept in results/), or the
    history inside a checkpoint written before curves left checkpoints."""
    source = Path(source)
    if source.is_dir():
        if not (source / CURVE_FILE).exists() and not (source / LEGACY_CURVE_FILE).exists():
            raise FileNotFoundError(f"{source} is a directory without {CURVE_FILE}: not a run directory")
        return read_run_curve(source)
    if not source.is_file():
        raise FileNotFoundError(f"training curve not found: {source}")
    if source.suffix == ".csv":
        return read_curve_csv(source)
    if source.suffix == ".jsonl":
        return _read_jsonl(source)[0]
    from woi.rl.checkpoint import CheckpointError, read_checkpoint  # noqa: PLC0415

    state = read_checkpoint(source)
    if "history" not in state:
        raise CheckpointError(f"{source} holds no training curve (checkpoints leave it to their run dir): give "
                              f"the run dir, its {CURVE_FILE}, or a curve CSV (a shipped policy's is in results/)")
    return state["history"]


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
    """Each key's mean over the `window` iterations up to each iteration in `at`: the figure to compare
    recipes by (one iteration's reward is too noisy). An iteration whose whole window the run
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


def restarts(history: list[dict]) -> list[int]:
    """The iterations at which the run's envs all started over: a marked resume, or (curves written before
    resumes were marked) the first of a run of rows where no episode had ended, after the first row."""
    out = []
    for prev, r in zip(history, history[1:]):
        unmarked = _no_episode_ended(r) and not _no_episode_ended(prev)
        if r.get(RESTART_KEY) or unmarked:
            out.append(r["iteration"])
    return out


def panel_title(label: str, values: set) -> str:
    """A constant panel (a curriculum left off) says so in its title, not on an axis zoomed to ±0.5 %."""
    return f"{label}: {next(iter(values)):g} throughout" if len(values) == 1 else label


def _panel_keys(keys: str | tuple[str, ...]) -> tuple[str, ...]:
    """A panel's keys: one, or one per method (each plots the first it logs)."""
    return (keys,) if isinstance(keys, str) else keys


def plotted_panels(histories: dict[str, list[dict]]) -> list[tuple]:
    """The PANELS some run logged (the mirror loss exists only for runs trained with symmetry); all of the
    first six when none did, so that an empty figure still has its frame."""
    def logged(keys) -> bool:
        return any(k in r for h in histories.values() for r in h for k in _panel_keys(keys))

    return [p for p in PANELS if logged(p[0])] or list(PANELS[:6])


def plot_curves(histories: dict[str, list[dict]], path: str | Path, x: str = "env_steps", smooth: int = 1) -> Path:
    """Each run's curve in every panel, against `x` ("env_steps" or "hours"); a legend when there are several."""
    if x not in X_AXES:
        raise ValueError(f"x = {x!r}: choose one of {sorted(X_AXES)}")
    if smooth < 1:
        raise ValueError(f"smooth = {smooth}: must be >= 1 (iterations)")
    from matplotlib.figure import Figure  # noqa: PLC0415

    x_label, x_of = X_AXES[x]
    panels = plotted_panels(histories)
    cols = (len(panels) + 1) // 2
    fig = Figure(figsize=(4 * cols, 6.5), constrained_layout=True)
    axes = fig.subplots(2, cols).flatten()
    for ax in axes[len(panels):]:
        ax.set_axis_off()
    labelled = False   # the resume line's legend entry, once: whether any run has a resume
    panel_ys: list[set] = [set() for _ in panels]   # each panel's values over every run: is it constant?
    for name, history in histories.items():
        for ax, (keys, _), seen in zip(axes, panels, panel_ys):
            keys = _panel_keys(keys)
            key = next((k for k in keys if history and k in history[-1]), keys[0])   # the first a method logs
            pts = [(x_of(r), r[key]) for r in history
                   if key in r and not (key in _EPISODE_KEYS and _no_episode_ended(r))]
            if pts:
                xs, ys = zip(*pts)
                ax.plot(xs, _smoothed(list(ys), smooth), lw=0.8, label=name)
                seen.update(ys)
        by_iteration = {r["iteration"]: r for r in history}
        for it in restarts(history):
            for ax in axes[:len(panels)]:
                ax.axvline(x_of(by_iteration[it]), color="0.5", ls=":", lw=0.8,
                           label=None if labelled or ax is not axes[0] else "resume: every env starts over")
            labelled = True
    for ax, (_, label), ys in zip(axes, panels, panel_ys):
        ax.set_title(panel_title(label, ys), fontsize=10)
        ax.set_xlabel(x_label)
        if label in LOG_PANELS and ax.has_data():
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    if len(histories) > 1 or labelled:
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
