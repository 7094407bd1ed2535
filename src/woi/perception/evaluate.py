"""Evaluate a predictor on a manifest split: MAE / RMSE / Spearman's ρ overall, per surface and per
source, per-image predictions (CSV or JSONL), and a plot of predicted vs true μ (scatter, plus a
confusion-style 2-D histogram). With a predictor that reports an uncertainty the conservative μ (its
low quantile, what the friction service passes when unsure) is scored beside the raw μ: how often a
slippery surface (table μ ≤ 0.25) reads ≤ 0.35, and how much grippy surfaces lose."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from woi.data.surfaces import SURFACE_NAMES

SLIPPERY_MU = 0.25  # table μ at or below which a surface counts as slippery
SAFE_READING = 0.35  # a slippery surface read at or below this is handled safely
GRIPPY_MU = 0.5  # table μ at or above which reading low costs walking speed
MAX_SOURCE_ROWS = 50  # more distinct sources than this (rendered scenes): no per-source table


def spearman(pred, true) -> float:
    """Spearman's rank correlation (ties share their mean rank); NaN when either side is constant."""
    from scipy.stats import spearmanr

    pred, true = np.asarray(pred, float), np.asarray(true, float)
    if len(pred) < 2 or np.ptp(pred) == 0 or np.ptp(true) == 0:
        return float("nan")
    return float(spearmanr(pred, true).statistic)


def _group_stats(pred, true, sel) -> dict:
    err = pred[sel] - true[sel]
    return {"n": int(sel.sum()), "mu": float(true[sel].mean()), "mean_pred": float(pred[sel].mean()),
            "mae": float(np.abs(err).mean()), "rmse": float(np.sqrt((err ** 2).mean()))}


def safety(pred, true) -> dict:
    """Slippery surfaces read safely, and the speed cost on grippy ones (how far below the table μ)."""
    pred, true = np.asarray(pred, float), np.asarray(true, float)
    slip, grip = true <= SLIPPERY_MU, true >= GRIPPY_MU
    return {
        "slippery_n": int(slip.sum()),
        "slippery_safe_frac": float((pred[slip] <= SAFE_READING).mean()) if slip.any() else float("nan"),
        "grippy_n": int(grip.sum()),
        "grippy_mean_shortfall": (float(np.clip(true[grip] - pred[grip], 0, None).mean()) if grip.any()
                                  else float("nan")),
        "grippy_read_slippery_frac": float((pred[grip] <= SAFE_READING).mean()) if grip.any() else float("nan"),
    }


@dataclass
class EvalResult:
    mae: float
    rmse: float
    n: int
    per_surface: dict[str, dict] = field(default_factory=dict)  # name → {mae, rmse, n, mu, mean_pred}
    pred: np.ndarray | None = None
    true: np.ndarray | None = None
    surface: list[str] | None = None
    spearman: float = float("nan")
    per_source: dict[str, dict] = field(default_factory=dict)  # source → {n, mae, rmse, spearman, ...}
    safety: dict = field(default_factory=dict)  # slippery read safely, grippy shortfall (raw μ)
    scale: np.ndarray | None = None  # the predictor's uncertainty per image (NaN if it has none)
    conservative: np.ndarray | None = None  # the low quantile per image
    conservative_safety: dict = field(default_factory=dict)
    service: np.ndarray | None = None  # what the 1 Hz service publishes: the low quantile where unsure
    service_safety: dict = field(default_factory=dict)
    source: list[str] | None = None
    image: list[str] | None = None

    def to_dict(self) -> dict:
        d = {"mae": self.mae, "rmse": self.rmse, "spearman": self.spearman, "n": self.n,
             "per_surface": self.per_surface, "per_source": self.per_source, "safety": self.safety}
        if self.conservative_safety:
            d["conservative_safety"] = self.conservative_safety
            d["service_safety"] = self.service_safety
        return d

    def table(self) -> str:
        lines = [f"{'surface':<14}{'n':>6}{'mu':>8}{'mean_pred':>11}{'MAE':>9}{'RMSE':>9}"]
        for name, d in self.per_surface.items():
            lines.append(f"{name:<14}{d['n']:>6d}{d['mu']:>8.3f}{d['mean_pred']:>11.3f}{d['mae']:>9.4f}{d['rmse']:>9.4f}")
        lines.append(f"{'all':<14}{self.n:>6d}{'':>8}{'':>11}{self.mae:>9.4f}{self.rmse:>9.4f}"
                     f"   Spearman rho {self.spearman:.3f}")
        if len(self.per_source) > 1:
            lines.append("")
            lines.append(f"{'source':<34}{'n':>6}{'MAE':>9}{'RMSE':>9}{'rho':>8}")
            for name, d in self.per_source.items():
                lines.append(f"{name[:33]:<34}{d['n']:>6d}{d['mae']:>9.4f}{d['rmse']:>9.4f}{d['spearman']:>8.3f}")
        for label, sf in (("raw mu", self.safety), ("conservative mu", self.conservative_safety),
                          ("service mu (conservative where unsure)", self.service_safety)):
            if sf and sf["slippery_n"]:
                lines.append(f"{label}: slippery (mu <= {SLIPPERY_MU}) read <= {SAFE_READING} in "
                             f"{100 * sf['slippery_safe_frac']:.1f} % of {sf['slippery_n']}; grippy (mu >= "
                             f"{GRIPPY_MU}) read {sf['grippy_mean_shortfall']:.3f} low on average")
        return "\n".join(lines)

    def predictions(self) -> list[dict]:
        """One record per image: image, source, surface, true μ, predicted μ, error, uncertainty."""
        n = self.n
        out = []
        for i in range(n):
            rec = {"image": self.image[i] if self.image else "", "source": self.source[i] if self.source else "",
                   "surface": self.surface[i], "mu_true": float(self.true[i]), "mu_pred": float(self.pred[i]),
                   "error": float(self.pred[i] - self.true[i])}
            if self.scale is not None:
                rec["scale"] = float(self.scale[i])
                rec["mu_conservative"] = float(self.conservative[i])
                rec["mu_service"] = float(self.service[i])
            out.append(rec)
        return out

    def write_predictions(self, path: str | Path) -> Path:
        """Per-image predictions as CSV (.csv) or JSONL (.jsonl), by suffix."""
        import csv
        import json

        path = Path(path)
        recs = self.predictions()
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix == ".jsonl":
            path.write_text("".join(json.dumps(r) + "\n" for r in recs))
        elif path.suffix == ".csv":
            with path.open("w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=list(recs[0]) if recs else ["image"])
                w.writeheader()
                w.writerows(recs)
        else:
            raise ValueError(f"predictions file {path}: use a .csv or .jsonl suffix")
        return path


def metrics(pred: np.ndarray, true: np.ndarray, surface: list[str], source: list[str] | None = None,
            scale: np.ndarray | None = None, quantile: float = 0.1, image: list[str] | None = None,
            unsure_scale: float | None = None) -> EvalResult:
    pred, true = np.asarray(pred, float), np.asarray(true, float)
    err = pred - true
    surf = np.asarray(surface)
    per = {name: _group_stats(pred, true, surf == name) for name in SURFACE_NAMES if (surf == name).any()}
    per_source = {}
    # A rendered set names every scene a source: a per-source table is only kept for photo sets.
    if source is not None and len(set(source)) <= MAX_SOURCE_ROWS:
        src = np.asarray(source)
        for name in sorted(set(source)):
            sel = src == name
            d = _group_stats(pred, true, sel)
            d["spearman"] = spearman(pred[sel], true[sel])
            d["per_surface"] = {s: _group_stats(pred, true, sel & (surf == s)) for s in SURFACE_NAMES
                                if (sel & (surf == s)).any()}
            per_source[name] = d
    mae, rmse = float(np.abs(err).mean()), float(np.sqrt((err**2).mean()))
    res = EvalResult(mae, rmse, len(err), per, pred, true, list(surface), spearman(pred, true), per_source,
                     safety(pred, true), source=list(source) if source is not None else None, image=image)
    if scale is not None and np.isfinite(np.asarray(scale, float)).any():
        from woi.perception.base import conservative_mu

        res.scale = np.asarray(scale, float)
        res.conservative = conservative_mu(pred, res.scale, quantile)
        res.conservative_safety = safety(res.conservative, true)
        res.conservative_safety["quantile"] = quantile
        if unsure_scale is None:
            from woi.perception.service import ServiceConfig

            unsure_scale = ServiceConfig().unsure_scale
        unsure = np.isfinite(res.scale) & (res.scale > unsure_scale)
        res.service = np.where(unsure, res.conservative, pred)
        res.service_safety = {**safety(res.service, true), "unsure_scale": unsure_scale,
                              "unsure_frac": float(unsure.mean())}
    return res


LOSO_HEADER = ("| held-out source | n | MAE | Spearman ρ | per-surface MAE | slippery read ≤ 0.35 (raw / low quantile "
               "/ service) | grippy read low by (raw / low quantile / service) | unsure | synthetic test MAE |\n"
               "|---|---|---|---|---|---|---|---|---|")


def loso_row(fold: str, held_out: dict, synth_test_mae: float) -> str:
    """One leave-one-source-out fold as a markdown row: `held_out` is `metrics(...)` on the held-out source with
    the safety figures of the raw, conservative and service readings."""
    def pct(value):
        return "–" if value is None or np.isnan(value) else f"{100 * value:.0f} %"

    def num(value):
        return "–" if value is None or np.isnan(value) else f"{value:.3f}"

    readings = [held_out.get(k) or {} for k in ("safety", "conservative_safety", "service_safety")]
    safe = " / ".join(pct(r.get("slippery_safe_frac")) for r in readings)
    low = " / ".join(num(r.get("grippy_mean_shortfall")) for r in readings)
    unsure = held_out.get("unsure_frac", readings[2].get("unsure_frac"))
    rho = held_out["spearman"]
    per = ", ".join(f"{k} {v['mae']:.3f}" for k, v in held_out["per_surface"].items())
    return (f"| {fold} | {held_out['n']} | {held_out['mae']:.3f} | {'–' if np.isnan(rho) else f'{rho:.2f}'} | {per} | "
            f"{safe} | {low} | {pct(unsure)} | {synth_test_mae:.4f} |")


def select_rows(manifest, split: str):
    """The rows a split names: train / val / test, all, or auto (test if the manifest has one, else
    all: a photo set built with --no-split is scored whole)."""
    if split == "auto":
        split = "test" if manifest.subset("test").rows else "all"
    if split == "all":
        rows = manifest.rows
    else:
        rows = manifest.subset(split).rows
    if not rows:
        present = sorted({r.split or "(none)" for r in manifest.rows})
        raise ValueError(f"no rows in split {split!r}; the manifest's splits: {', '.join(present)} "
                         "(pass --split all to score every image)")
    return rows, split


def evaluate(predictor, manifest, split: str = "test", batch: int = 64, progress: bool = True,
             rows=None, quantile: float = 0.1) -> EvalResult:
    """Run `predictor` over every image of `split` (or the given rows), loaded with clear errors
    naming bad files. Images of one batch are resized to one shape first, so a folder of photos of
    mixed sizes still runs batched."""
    from tqdm import tqdm

    from woi.data.images import load_image

    if rows is None:
        rows, split = select_rows(manifest, split)
    dist = hasattr(predictor, "predict_dist")
    size = getattr(getattr(getattr(predictor, "model", None), "cfg", None), "image_size", None)
    preds, scales = [], []
    for i in tqdm(range(0, len(rows), batch), desc=f"eval {split}", disable=not progress):
        chunk = rows[i:i + batch]
        imgs = [load_image(manifest.path_of(r), size=(size, size) if size else None) for r in chunk]
        groups = [np.stack(imgs)] if len({im.shape for im in imgs}) == 1 else [im[None] for im in imgs]
        for g in groups:
            if dist:
                mu, b = predictor.predict_dist(g)
                scales += np.asarray(b, float).tolist()
            else:
                mu = predictor.predict(g)
            preds += np.asarray(mu, float).tolist()
    return metrics(np.array(preds), np.array([r.mu for r in rows]), [r.surface for r in rows],
                   source=[r.source_id for r in rows], scale=np.array(scales) if dist else None,
                   quantile=quantile, image=[str(manifest.path_of(r)) for r in rows])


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
