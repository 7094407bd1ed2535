"""Leave-one-source-out evaluation of the `backbone` predictor (frozen ImageNet EfficientNet-Lite0
features + a softmax surface head) on the real photos and the synthetic renders.

    python scripts/loso_backbone.py --real data_cache/real_photos/manifest.jsonl \
        --synth runs/synth/manifest.jsonl --out runs/loso_backbone [--final]

The backbone's pooled features are extracted once per image (cached in OUT/features_*.npz); each
fold then fits only the head, on the synthetic train split plus every real source but the held-out
one, and scores the held-out source: MAE, Spearman's ρ, per-surface MAE, slippery read ≤ 0.35 (raw /
low quantile / what the service publishes) and how far grippy surfaces read low. Each fold is also
scored on the synthetic test split. `--all-sources` adds the in-distribution figure (a 5-fold split
of the photos by image, so it is not generalisation), and `--final` fits the head on everything and
saves it as the candidate to ship (OUT/final). Results: OUT/loso.json, OUT/loso.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch

from woi.data.manifest import read_manifest
from woi.data.surfaces import SURFACES
from woi.perception.backbone import (
    BackboneConfig,
    HeadTrainConfig,
    extract_features,
    feature_columns,
    fit_head,
    head_dist,
    save_head,
)
from woi.perception.efficientnet_lite import WEIGHTS_SHA256, load_pretrained
from woi.perception.evaluate import LOSO_HEADER, loso_row, metrics
from woi.perception.service import ServiceConfig
from woi.utils.files import tee_log

SURFACE_MU = {s.name: s.mu for s in SURFACES}
UNSURE_SCALE = ServiceConfig().unsure_scale   # above this b the service publishes the low quantile


def features_of(manifest, rows, cfg: BackboneConfig, cache: Path, model, log) -> np.ndarray:
    """Pooled features of the rows' images, computed once and cached with the image list and config."""
    from woi.data.images import load_image

    key = json.dumps({**asdict(cfg), "images": [r.image for r in rows], "weights": WEIGHTS_SHA256})
    if cache.is_file():
        d = np.load(cache)
        if str(d["key"]) == key:
            return d["f"]
    t0 = time.time()
    out = []
    for i in range(0, len(rows), 256):
        imgs = np.stack([load_image(manifest.path_of(r), size=(cfg.image_size, cfg.image_size))
                         for r in rows[i:i + 256]])
        out.append(extract_features(model, imgs, cfg))
        log(f"  {cache.name}: {min(i + 256, len(rows))}/{len(rows)} images, {time.time() - t0:.0f}s")
    f = np.concatenate(out)
    cache.parent.mkdir(parents=True, exist_ok=True)
    np.savez(cache, f=f, key=np.array(key))
    return f


def packaged_features(cfg: BackboneConfig, model) -> tuple[np.ndarray, list]:
    """Features of the 48 ground views of viser's Poly Haven panoramas (a source no head is fitted on)."""
    from woi.data.manifest import ManifestRow
    from woi.data.packaged_photos import LICENCE, SOURCE_ID, ground_labels, ground_views

    imgs, surfaces, where = ground_views()
    mu = ground_labels(surfaces)
    rows = [ManifestRow(image=w, surface=s, mu=float(m), source_id=SOURCE_ID, licence=LICENCE, provenance=w)
            for w, s, m in zip(where, surfaces, mu)]
    return extract_features(model, imgs, cfg), rows


def score(head, f, rows):
    mu, b = head_dist(head, f)
    return metrics(mu, np.array([r.mu for r in rows]), [r.surface for r in rows],
                   source=[r.source_id for r in rows], scale=b, quantile=0.1,
                   image=[r.image for r in rows], unsure_scale=UNSURE_SCALE)


def summary(res) -> dict:
    d = res.to_dict()
    d["scale_median"] = float(np.median(res.scale))
    d["unsure_frac"] = res.service_safety["unsure_frac"]
    d["mean_pred_per_surface"] = {k: v["mean_pred"] for k, v in res.per_surface.items()}
    return d


def report_md(recs: list[dict]) -> str:
    return "\n".join([LOSO_HEADER, *(loso_row(r["fold"], r["result"], r["synth_test"]["mae"]) for r in recs)]) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--real", required=True, help="real-photo manifest (scripts/fetch_real_photos.py)")
    ap.add_argument("--synth", required=True, help="synthetic manifest with train/test splits (woi dataset synth)")
    ap.add_argument("--out", default="runs/loso_backbone")
    ap.add_argument("--image-size", type=int, default=BackboneConfig.image_size)
    ap.add_argument("--parts", default=",".join(BackboneConfig.parts), help="feature parts: head,s5,s6")
    ap.add_argument("--flip", action="store_true", help="average each image's features with its mirror image's")
    ap.add_argument("--l2", type=float, default=HeadTrainConfig.l2)
    ap.add_argument("--no-synth", action="store_true", help="fit the heads on real photos only")
    ap.add_argument("--all-sources", action="store_true", help="also the in-distribution figure (5-fold by image)")
    ap.add_argument("--final", action="store_true", help="fit a head on every source and save it to OUT/final")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log = tee_log(out / "log.txt")

    parts = tuple(p for p in args.parts.split(",") if p)
    full = BackboneConfig(image_size=args.image_size, parts=("head", "s5", "s6"), flip_average=args.flip)
    cfg = replace(full, parts=parts)
    hcfg = replace(HeadTrainConfig(), l2=args.l2)
    real, synth = read_manifest(args.real), read_manifest(args.synth)
    model = load_pretrained()
    # Features of every part are cached; a run with fewer parts takes its columns.
    tag = f"{full.image_size}{'' if full.flip_average else '_noflip'}"
    fr_all = features_of(real, real.rows, full, out / f"features_real_{tag}.npz", model, log)
    fs_all = features_of(synth, synth.rows, full, out / f"features_synth_{tag}.npz", model, log)
    cols = feature_columns(parts, full.parts)
    fr, fs = fr_all[:, cols], fs_all[:, cols]
    fp, prow = packaged_features(full, model)
    fp = fp[:, cols]
    srows = synth.rows
    s_train = np.array([r.split == "train" for r in srows])
    s_test = np.array([r.split == "test" for r in srows])
    test_rows = [r for r, t in zip(srows, s_test) if t]
    src = np.array([r.source_id for r in real.rows])
    sources = sorted(set(src))

    def fit(real_sel):
        rr = [r for r, k in zip(real.rows, real_sel) if k]
        fparts, surf, grp = [fr[real_sel]], [r.surface for r in rr], [f"{r.source_id}|{r.surface}" for r in rr]
        if not args.no_synth:
            st = [r for r, k in zip(srows, s_train) if k]
            fparts.insert(0, fs[s_train])
            surf = [r.surface for r in st] + surf
            grp = [f"synth|{r.surface}" for r in st] + grp
        return fit_head(np.concatenate(fparts), surf, SURFACE_MU, hcfg, groups=grp)

    recs = []
    for s in sources:
        t0 = time.time()
        head, names = fit(src != s)
        held = [r for r, k in zip(real.rows, src == s) if k]
        res = score(head, fr[src == s], held)
        syn = score(head, fs[s_test], test_rows)
        pk = score(head, fp, prow)
        rec = {"fold": s, "n_train_real": int((src != s).sum()), "surfaces": names, "fit_s": round(time.time() - t0, 1),
               "result": summary(res), "synth_test": {"mae": syn.mae, "n": syn.n}, "packaged": summary(pk)}
        res.write_predictions(out / f"{s}_predictions.csv")
        log(f"held out {s}: MAE {res.mae:.3f} rho {res.spearman:.3f} "
            f"mean pred {rec['result']['mean_pred_per_surface']}; synth test MAE {syn.mae:.4f}; "
            f"panorama views MAE {pk.mae:.3f} rho {pk.spearman:.2f}")
        recs.append(rec)
    pooled = sum(r["result"]["mae"] * r["result"]["n"] for r in recs) / sum(r["result"]["n"] for r in recs)
    log(f"held-out MAE over all photos (each scored by the fold that left its source out): {pooled:.3f}")
    result = {"args": vars(args), "config": asdict(cfg), "head": asdict(hcfg), "weights_sha256": WEIGHTS_SHA256,
              "folds": recs, "pooled_held_out_mae": pooled}
    if args.all_sources:
        rng = np.random.default_rng(0)
        k = rng.permutation(len(real.rows)) % 5
        mu, b = np.zeros(len(real.rows)), np.zeros(len(real.rows))
        for i in range(5):
            head, _ = fit(k != i)
            mu[k == i], b[k == i] = head_dist(head, fr[k == i])
        res = metrics(mu, np.array([r.mu for r in real.rows]), [r.surface for r in real.rows],
                      source=list(src), scale=b, quantile=0.1, unsure_scale=UNSURE_SCALE)
        result["in_distribution"] = summary(res)
        log(f"in-distribution (5-fold by image, every source in training): MAE {res.mae:.3f} rho {res.spearman:.3f}")
    if args.final:
        head, names = fit(np.ones(len(real.rows), bool))
        syn = score(head, fs[s_test], test_rows)
        pk = score(head, fp, prow)
        save_head(head, names, cfg, out / "final", {"synth_test_mae": syn.mae, "train_real": len(real.rows),
                                                    "packaged_views": summary(pk),
                                                    "head": asdict(hcfg), "weights_sha256": WEIGHTS_SHA256})
        pk.write_predictions(out / "final" / "packaged_views_predictions.csv")
        result["final"] = {"synth_test_mae": syn.mae, "packaged": summary(pk)}
        log(f"final head saved to {out / 'final'}: synth test MAE {syn.mae:.4f}; panorama views MAE {pk.mae:.3f} "
            f"rho {pk.spearman:.2f} per surface {summary(pk)['mean_pred_per_surface']}")
    (out / "loso.json").write_text(json.dumps(result, indent=2))
    md = report_md(recs)
    (out / "loso.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
