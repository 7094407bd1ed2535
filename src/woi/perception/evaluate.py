"""Evaluate a predictor on a manifest split: MAE / RMSE overall and per surface, and a plot of
predicted vs true μ (scatter, plus a confusion-style 2-D histogram)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from woi.data.surfaces import SURFACE_NAMES


@dataclass
class EvalResult:
    mae: float
    rmse: float
    n: int
    per_surface: dict[str, dict] = field(default_factory=dict)  # name → {mae, rmse, n, mu, mean_pred}
    pred: np.ndarray | None = None
    true: np.ndarray | None = None
    surface: list[str] | None = None

    def to_dict(self) -> dict:
        return {"mae": self.mae, "rmse": self.rmse, "n": self.n, "per_surface": self.per_surface}

    def table(self) -> str:
        lines = [f"{'surface':<14}{'n':>6}{'mu':>8}{'mean_pred':>11}{'MAE':>9}{'RMSE':>9}"]
        for name, d in self.per_surface.items():
            lines.append(f"{name:<14}{d['n']:>6d}{d['mu']:>8.3f}{d['mean_pred']:>11.3f}{d['mae']:>9.4f}{d['rmse']:>9.4f}")
        lines.append(f"{'all':<14}{self.n:>6d}{'':>8}{'':>11}{self.mae:>9.4f}{self.rmse:>9.4f}")
        return "\n".join(lines)


def metrics(pred: np.ndarray, true: np.ndarray, surface: list[str]) -> EvalResult:
    pred, true = np.asarray(pred, float), np.asarray(true, float)
    err = pred - true
    per = {}
    surf = np.asarray(surface)
    for name in SURFACE_NAMES:
        sel = surf == name
        if sel.any():
            per[name] = {
                "n": int(sel.sum()), "mu": float(true[sel].mean()), "mean_pred": float(pred[sel].mean()),
                "mae": float(np.abs(err[sel]).mean()), "rmse": float(np.sqrt((err[sel] ** 2).mean())),
            }
    mae, rmse = float(np.abs(err).mean()), float(np.sqrt((err**2).mean()))
    return EvalResult(mae, rmse, len(err), per, pred, true, list(surface))


def evaluate(predictor, manifest, split: str = "test", batch: int = 64, progress: bool = True) -> EvalResult:
    """Run `predictor` over every image of `split` (loaded with clear errors naming bad files)."""
    from tqdm import tqdm

    from woi.data.images import load_image

    rows = manifest.subset(split).rows if split != "all" else manifest.rows
    if not rows:
        raise ValueError(f"no rows in split {split!r}")
    preds = []
    for i in tqdm(range(0, len(rows), batch), desc=f"eval {split}", disable=not progress):
        chunk = rows[i:i + batch]
        imgs = [load_image(manifest.path_of(r)) for r in chunk]
        if len({im.shape for im in imgs}) > 1:  # mixed sizes: predict one by one
            preds += [float(predictor.predict(im)[0]) for im in imgs]
        else:
            preds += predictor.predict(np.stack(imgs)).tolist()
    return metrics(np.array(preds), np.array([r.mu for r in rows]), [r.surface for r in rows])


def plot(result: EvalResult, out_png: str | Path, title: str = "") -> Path:
    """Left: predicted vs true μ per image, coloured by surface. Right: confusion-style 2-D
    histogram of (true μ bin, predicted μ bin), rows normalised."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 5))
    surf = np.asarray(result.surface)
    cmap = plt.get_cmap("tab10")
    rng = np.random.default_rng(0)
    for k, name in enumerate(SURFACE_NAMES):
        sel = surf == name
        if sel.any():
            jitter = rng.uniform(-0.006, 0.006, sel.sum())  # separate surfaces sharing one μ
            a.scatter(result.true[sel] + jitter, result.pred[sel], s=8, alpha=0.5, color=cmap(k), label=name)
    a.plot([0, 1], [0, 1], "k--", lw=1)
    a.set(xlim=(0, 1), ylim=(0, 1), xlabel="true μ", ylabel="predicted μ",
          title=f"{title} MAE {result.mae:.3f} RMSE {result.rmse:.3f} (n={result.n})")
    a.legend(fontsize=7, loc="upper left")
    bins = np.linspace(0, 1, 21)
    h, _, _ = np.histogram2d(result.true, result.pred, bins=[bins, bins])
    h = h / np.maximum(h.sum(axis=1, keepdims=True), 1)
    im = b.imshow(h.T, origin="lower", extent=(0, 1, 0, 1), cmap="viridis", vmin=0, vmax=1)
    b.plot([0, 1], [0, 1], "w--", lw=1)
    b.set(xlabel="true μ (bin)", ylabel="predicted μ (bin)", title="row-normalised confusion of μ bins")
    fig.colorbar(im, ax=b, fraction=0.046)
    fig.tight_layout()
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png
