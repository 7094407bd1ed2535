"""Leave-one-source-out training and evaluation of the CNN friction predictor on real + synthetic images.

    python scripts/loso_predictor.py --real data_cache/real_photos/manifest.jsonl \
        --synth runs/synth/manifest.jsonl --out runs/loso

For every source of the real set (a repository: see data/real_photos/sources.json) one model is
fine-tuned from --init on the synthetic train split plus every other real source, then scored on the
held-out source alone: MAE, Spearman's ρ, per-surface MAE, how often slippery surfaces read safely
(raw μ and the conservative low quantile), and how far grippy surfaces read low. Each model is also
scored on the synthetic test split, so the cost on rendered images is seen beside the gain on photos.
With --final a last model is trained on every real source (nothing held out) and saved as the
candidate to ship. Results go to OUT/loso.json and OUT/loso.md; checkpoints to OUT/<source>/.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from woi.data.manifest import read_manifest
from woi.perception.base import make_predictor
from woi.perception.cnn import (
    DEFAULT_CHECKPOINT,
    CNNConfig,
    CNNTrainConfig,
    calibrate_scale,
    load_checkpoint,
    load_rows,
    save_checkpoint,
    train_cnn,
)
from woi.perception.evaluate import LOSO_HEADER, loso_row, metrics
from woi.utils.files import tee_log


class Loaded:
    """A manifest's rows with their images loaded once at the model's input size (cached as .npz)."""

    def __init__(self, manifest, rows, size: int, cache: Path | None, desc: str):
        self.manifest, self.rows = manifest, rows
        if cache is not None and cache.is_file():
            d = np.load(cache)
            if len(d["x"]) == len(rows) and list(d["images"]) == [r.image for r in rows]:
                self.x = torch.from_numpy(d["x"])
                self.y = torch.tensor([r.mu for r in rows], dtype=torch.float32)
                return
        self.x, self.y, _ = load_rows(manifest, rows, size, desc=desc)
        if cache is not None:
            cache.parent.mkdir(parents=True, exist_ok=True)
            np.savez(cache, x=self.x.numpy(), images=np.array([r.image for r in rows]))

    def take(self, sel) -> tuple[torch.Tensor, torch.Tensor, list]:
        idx = np.flatnonzero(sel)
        return self.x[idx], self.y[idx], [self.rows[i] for i in idx]


def score(pred, x: torch.Tensor, rows, quantile: float, batch: int = 256):
    mus, bs = [], []
    for i in range(0, len(x), batch):
        mu, b = pred.predict_dist(x[i:i + batch].numpy())
        mus.append(mu)
        bs.append(b)
    return metrics(np.concatenate(mus), np.array([r.mu for r in rows]), [r.surface for r in rows],
                   source=[r.source_id for r in rows], scale=np.concatenate(bs), quantile=quantile,
                   image=[r.image for r in rows])


def calibrate(name, real: Loaded, syn_val: Loaded, holdout, src: Path, dst: Path, syn_test: Loaded, quantile,
              log, per_source: int = 600, seed: int = 0) -> dict:
    """Refit the fold model's uncertainty on data it may see (synthetic val + up to `per_source`
    photos of each training source, never the held-out one), save to dst, and score as `fold`."""
    rng = np.random.default_rng(seed)
    pick = np.zeros(len(real.rows), bool)
    for s in sorted({r.source_id for r in real.rows} - set(holdout)):
        idx = np.flatnonzero([r.source_id == s for r in real.rows])
        pick[rng.choice(idx, min(per_source, len(idx)), replace=False)] = True
    xr, yr, _ = real.take(pick)
    model = load_checkpoint(src)
    info = calibrate_scale(model, torch.cat([syn_val.x, xr]), torch.cat([syn_val.y, yr]))
    save_checkpoint(model, dst, {**json.loads((src / "metrics.json").read_text()), "calibration": info})
    log(f"{name}: uncertainty recalibrated on {info['n']} images, "
        f"NLL {info['nll_before']:.3f} → {info['nll_after']:.3f}")
    pred = make_predictor("cnn", checkpoint=dst)
    rec = {"fold": name, "held_out": sorted(holdout), "calibration": info}
    syn = score(pred, syn_test.x, syn_test.rows, quantile)
    rec["synth_test"] = {"mae": syn.mae, "rmse": syn.rmse, "n": syn.n, "scale_median": float(np.median(syn.scale)),
                         "service_safety": syn.service_safety}
    if holdout:
        xh, _, rh = real.take(~np.array([r.source_id not in holdout for r in real.rows]))
        res = score(pred, xh, rh, quantile)
        rec["held_out_result"] = res.to_dict()
        rec["held_out_result"]["scale_median"] = float(np.median(res.scale))
        res.write_predictions(dst / "held_out_predictions.csv")
    else:
        res = score(pred, real.x, real.rows, quantile)
        rec["real_in_training"] = res.to_dict()
        rec["real_in_training"]["scale_median"] = float(np.median(res.scale))
    (dst / "fold.json").write_text(json.dumps(rec, indent=2))
    return rec


def fold(name, real: Loaded, syn_train: Loaded, syn_test: Loaded, holdout, out: Path, tcfg, mcfg, init,
         quantile, log) -> dict:
    keep = np.array([r.source_id not in holdout for r in real.rows])
    xr, yr, rr = real.take(keep)
    x = torch.cat([syn_train.x, xr])
    y = torch.cat([syn_train.y, yr])
    groups = [f"synth|{r.surface}" for r in syn_train.rows] + [f"{r.source_id}|{r.surface}" for r in rr]
    t0 = time.time()
    train_cnn(None, out, tcfg, mcfg, log=log, train_data=(x, y, groups), init_checkpoint=init)
    train_s = time.time() - t0
    pred = make_predictor("cnn", checkpoint=out, threads=tcfg.threads)
    rec = {"fold": name, "held_out": sorted(holdout), "train_real": len(rr), "train_s": round(train_s)}
    syn = score(pred, syn_test.x, syn_test.rows, quantile)
    rec["synth_test"] = {"mae": syn.mae, "rmse": syn.rmse, "n": syn.n}
    if holdout:
        xh, _, rh = real.take(~keep)
        res = score(pred, xh, rh, quantile)
        rec["held_out_result"] = res.to_dict()
        res.write_predictions(out / "held_out_predictions.csv")
    else:
        res = score(pred, real.x, real.rows, quantile)
        rec["real_in_training"] = res.to_dict()
    (out / "fold.json").write_text(json.dumps(rec, indent=2))
    return rec


def report_md(recs: list[dict], baseline: dict | None) -> str:
    lines = [LOSO_HEADER, *(loso_row(r["fold"], r["held_out_result"], r["synth_test"]["mae"])
                            for r in recs if "held_out_result" in r)]
    if baseline:
        lines += ["", "Shipped predictor before this work, on the same images: " + ", ".join(
            f"{k} MAE {v['mae']:.3f} ρ {v['spearman']:.2f}" for k, v in baseline.items())]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--real", required=True, help="real-photo manifest (scripts/fetch_real_photos.py)")
    ap.add_argument("--synth", required=True, help="synthetic manifest with train/test splits (woi dataset synth)")
    ap.add_argument("--out", default="runs/loso")
    ap.add_argument("--init", default=str(DEFAULT_CHECKPOINT), help="checkpoint to fine-tune from")
    ap.add_argument("--holdout", action="append", default=[], help="only these sources (default: each in turn)")
    ap.add_argument("--final", action="store_true", help="also train on every real source (the ship candidate)")
    ap.add_argument("--no-folds", action="store_true", help="skip the held-out folds (with --final)")
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--samples-per-epoch", type=int, default=4000)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--time-cap", type=float, default=600.0, help="seconds per model")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--quantile", type=float, default=0.1, help="the conservative μ's quantile")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--calibrate", action="store_true",
                    help="refit the uncertainty of the folds already trained in OUT (to OUT/<fold>_cal) and rescore")
    args = ap.parse_args(argv)

    real, synth = read_manifest(args.real), read_manifest(args.synth)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log = tee_log(out / "log.txt")

    tcfg = replace(CNNTrainConfig(), epochs=args.epochs, samples_per_epoch=args.samples_per_epoch, lr=args.lr,
                   time_cap_s=args.time_cap, threads=args.threads, seed=args.seed, balance_groups=True,
                   crop_prob=0.5, select="last")
    mcfg = CNNConfig(uncertainty=True)
    sources = sorted({r.source_id for r in real.rows})
    todo = [] if args.no_folds else (args.holdout or sources)
    unknown = set(todo) - set(sources)
    if unknown:
        print(f"error: unknown source(s) {sorted(unknown)}; the real set has {sources}", file=sys.stderr)
        return 2
    size = mcfg.image_size
    cache = out / "cache"
    real_l = Loaded(real, real.rows, size, cache / "real.npz", "load real")
    syn_train = Loaded(synth, synth.subset("train").rows, size, cache / "synth_train.npz", "load synth train")
    syn_test = Loaded(synth, synth.subset("test").rows, size, cache / "synth_test.npz", "load synth test")
    if args.calibrate:
        syn_val = Loaded(synth, synth.subset("val").rows, size, cache / "synth_val.npz", "load synth val")
        recs = []
        for d in sorted(p for p in out.iterdir() if (p / "fold.json").is_file() and not p.name.endswith("_cal")):
            prev = json.loads((d / "fold.json").read_text())
            recs.append(calibrate(prev["fold"] + "_cal", real_l, syn_val, set(prev["held_out"]), d,
                                  out / (d.name + "_cal"), syn_test, args.quantile, log))
        (out / "loso_calibrated.json").write_text(json.dumps({"folds": recs}, indent=2))
        (out / "loso_calibrated.md").write_text(report_md(recs, None))
        print(report_md(recs, None))
        return 0
    base = make_predictor("cnn", checkpoint=args.init, threads=args.threads)
    base_res = score(base, real_l.x, real_l.rows, args.quantile)
    base_syn = score(base, syn_test.x, syn_test.rows, args.quantile)
    baseline = {k: {"mae": v["mae"], "spearman": v["spearman"], "n": v["n"]} for k, v in base_res.per_source.items()}
    log(f"baseline ({args.init}) on the real set: MAE {base_res.mae:.4f} rho {base_res.spearman:.3f}; "
        f"synth test MAE {base_syn.mae:.4f}; " + json.dumps(baseline))
    recs = []
    for s in todo:
        log(f"== fold: hold out {s}")
        rec = fold(s, real_l, syn_train, syn_test, {s}, out / s, tcfg, mcfg, args.init, args.quantile, log)
        h = rec["held_out_result"]
        log(f"held out {s}: MAE {h['mae']:.4f} rho {h['spearman']:.3f}; synth test MAE {rec['synth_test']['mae']:.4f}")
        recs.append(rec)
    if args.final:
        log("== final: every real source")
        rec = fold("final", real_l, syn_train, syn_test, set(), out / "final", tcfg, mcfg, args.init,
                   args.quantile, log)
        log(f"final: synth test MAE {rec['synth_test']['mae']:.4f}; real (in training) MAE "
            f"{rec['real_in_training']['mae']:.4f}")
        recs.append(rec)
    prev = json.loads((out / "loso.json").read_text()) if (out / "loso.json").exists() else {"folds": []}
    done = {r["fold"] for r in recs}
    merged = [r for r in prev["folds"] if r["fold"] not in done] + recs
    (out / "loso.json").write_text(json.dumps({"baseline": baseline, "args": vars(args), "folds": merged}, indent=2))
    (out / "loso.md").write_text(report_md(merged, baseline))
    print(report_md(merged, baseline))
    return 0


if __name__ == "__main__":
    sys.exit(main())
