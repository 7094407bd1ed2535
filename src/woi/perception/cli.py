"""`woi predictor train|eval|fit-noise`.

Outputs never land inside the installed package unless asked: `train` writes to runs/predictor_<backend>
and `fit-noise` to runs/noise_model.json by default, and an existing output is kept unless --force.
`eval` takes a manifest or a folder of `<surface>/` images, and writes per-image predictions and the
per-surface / per-source tables beside its plot.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from woi.data.builders import IMAGE_SUFFIXES
from woi.perception.base import IMAGE_BACKENDS
from woi.utils.files import tee_log

RUNS = Path("runs")
IMAGE_FORMATS = ", ".join(sorted(s.lstrip(".") for s in IMAGE_SUFFIXES))


def _fresh_output(path: Path, force: bool, what: str) -> None:
    """Refuse to overwrite an existing output unless --force (a trained model is hours of work)."""
    exists = path.is_file() or (path.is_dir() and any(path.iterdir()))
    if exists and not force:
        raise FileExistsError(f"{what} {path} already exists; pass --force to overwrite it, or --out elsewhere")


def _train(args) -> int:
    from woi.data.manifest import read_manifest

    m = read_manifest(args.manifest)
    log = tee_log(args.log)
    out = Path(args.out) if args.out else RUNS / f"predictor_{args.backend}"
    if args.backend == "backbone":
        print("error: the backbone head is fitted by scripts/loso_backbone.py --final (frozen features, no "
              "training loop here)", file=sys.stderr)
        return 2
    if args.backend == "cnn":
        from woi.perception.cnn import CNNConfig, CNNTrainConfig, train_cnn

        _fresh_output(out, args.force, "checkpoint folder")
        cfg = CNNTrainConfig(epochs=args.epochs or CNNTrainConfig.epochs, time_cap_s=args.time_cap,
                             threads=args.threads, seed=args.seed)
        best = train_cnn(m, out, cfg, CNNConfig(uncertainty=args.uncertainty), log=log, init_checkpoint=args.init)
    elif args.backend == "qwen_lora":
        from woi.perception.qwen_lora import QwenLoraConfig, QwenTrainConfig, train_qwen_lora

        _fresh_output(out, args.force, "adapter folder")
        cfg = QwenLoraConfig(model=args.model, rank=args.rank, image_size=args.image_size, mode=args.mode,
                             local_files_only=args.local_files_only)
        tcfg = QwenTrainConfig(epochs=args.epochs or QwenTrainConfig.epochs, time_cap_s=args.time_cap, seed=args.seed,
                               batch_size=args.batch_size, max_steps=args.max_steps)
        best = train_qwen_lora(m, out, cfg, tcfg, log=log)
    else:
        print(f"error: training is not defined for backend {args.backend!r}", file=sys.stderr)
        return 2
    log(json.dumps(best))
    log(f"checkpoint: {out}")
    return 0


def _make(args):
    from woi.perception.base import make_predictor

    if args.backend == "cnn":
        return make_predictor("cnn", checkpoint=args.checkpoint)
    if args.backend == "backbone":
        from woi.perception.efficientnet_lite import BackboneWeightsMissing

        try:
            return make_predictor("backbone", checkpoint=args.checkpoint)
        except BackboneWeightsMissing as err:
            raise ValueError(str(err)) from err
    if args.backend == "qwen_lora":
        from woi.perception.qwen_lora import QwenLoraConfig

        if not args.checkpoint:
            raise ValueError("--backend qwen_lora needs --checkpoint ADAPTER_DIR: no LoRA adapter ships with woi "
                             "(train one with `woi predictor train --backend qwen_lora --out DIR`)")
        try:
            return make_predictor("qwen_lora", adapter=args.checkpoint, model=args.model,
                                  cfg=QwenLoraConfig(local_files_only=args.local_files_only))
        except ImportError as err:
            raise ValueError(f"--backend qwen_lora needs the optional packages transformers and peft ({err})") from err
        except OSError as err:  # the base model is neither a local folder nor reachable on the hub
            if isinstance(err, FileNotFoundError) and err.filename is None and "adapter" in str(err):
                raise
            first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise ValueError(f"cannot load the qwen_lora base model {args.model!r}: {first} (give --model a local "
                             "folder holding the weights, with --local-files-only)") from err
    raise ValueError(f"backend {args.backend!r} cannot be evaluated on images alone")


def _eval_manifest(args):
    """The manifest to score: --manifest, or --images DIR indexed in memory (nothing written there)."""
    from woi.data.builders import build_from_image_folder
    from woi.data.manifest import read_manifest

    if args.manifest:
        return read_manifest(args.manifest), Path(args.manifest).parent
    manifest, report = build_from_image_folder(args.images, progress=False)
    if report.bad:
        print(report.summary(), file=sys.stderr)
    return manifest, RUNS / "eval" / Path(args.images).resolve().name


def _eval(args) -> int:
    from woi.perception.evaluate import evaluate, plot, select_rows

    m, default_dir = _eval_manifest(args)
    rows, split = select_rows(m, args.split)
    if args.split == "auto":
        print(f"split: {split} ({len(rows)} images; pass --split to choose)")
    res = evaluate(_make(args), m, rows=rows, quantile=args.quantile)
    print(res.table())
    out_dir = Path(args.out_dir) if args.out_dir else default_dir
    stem = f"eval_{args.backend}_{split}"
    png = plot(res, args.plot or out_dir / f"{stem}.png", title=f"{args.backend} {split}")
    preds = res.write_predictions(args.predictions or out_dir / f"{stem}_predictions.csv")
    tables = Path(args.json) if args.json else out_dir / f"{stem}.json"
    tables.parent.mkdir(parents=True, exist_ok=True)
    tables.write_text(json.dumps(res.to_dict(), indent=2))
    print(f"plot: {png}\npredictions: {preds}\ntables (per surface, per source): {tables}")
    return 0


def _fit_noise(args) -> int:
    from woi.data.manifest import read_manifest
    from woi.envs.noise_model import fit_noise_model
    from woi.perception.evaluate import evaluate

    out = Path(args.out) if args.out else RUNS / "noise_model.json"
    _fresh_output(out, args.force, "noise model")
    m = read_manifest(args.manifest)
    res = evaluate(_make(args), m, split=args.split)
    model = fit_noise_model(res.pred, res.true, res.surface, outlier_threshold=args.outlier_threshold,
                            min_dropout=args.min_dropout, dropout_value=args.dropout_value,
                            fitted_on={"predictor": args.backend,
                                       "checkpoint": str(args.checkpoint or "woi/checkpoints/predictor_cnn (shipped)"),
                                       "manifest": str(args.manifest), "split": args.split, "n": res.n,
                                       "mae": res.mae, "rmse": res.rmse})
    out.parent.mkdir(parents=True, exist_ok=True)
    path = model.to_json(out)
    print(f"noise model ({res.n} {args.split} images, MAE {res.mae:.4f}, dropout {model.dropout:.4f}) → {path}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("predictor", help="train / evaluate friction predictors (cnn, backbone, qwen_lora)")
    sub = p.add_subparsers(dest="predictor_command", metavar="ACTION")

    def common(q, need_ckpt=True, manifest_required=True):
        q.add_argument("--backend", choices=IMAGE_BACKENDS, default="cnn")
        if manifest_required:
            q.add_argument("--manifest", required=True, help="dataset manifest (.jsonl or .csv)")
        q.add_argument("--model", default="Qwen/Qwen2.5-VL-7B-Instruct", help="qwen_lora base model id or path")
        q.add_argument("--local-files-only", action="store_true", help="qwen_lora: never download")
        if need_ckpt:
            q.add_argument("--checkpoint",
                           help="cnn / backbone checkpoint folder (default: the shipped one) / qwen_lora adapter "
                                "folder (required: none ships)")

    t = sub.add_parser("train", help="train a predictor on a manifest's train split (val for selection)")
    common(t, need_ckpt=False)
    t.add_argument("--out", help="checkpoint / adapter folder (default: runs/predictor_<backend>)")
    t.add_argument("--force", action="store_true", help="overwrite an existing --out")
    t.add_argument("--init", help="cnn: start from this checkpoint (fine-tune) instead of random weights")
    t.add_argument("--uncertainty", action="store_true",
                   help="cnn: also learn a per-image uncertainty (Laplace scale; the service's conservative μ)")
    t.add_argument("--epochs", type=int)
    t.add_argument("--time-cap", type=float, default=900.0, help="seconds of training before stopping")
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--rank", type=int, default=16, help="qwen_lora LoRA rank")
    t.add_argument("--image-size", type=int, default=224, help="qwen_lora square input side (multiple of 28)")
    t.add_argument("--mode", choices=("regression", "text"), default="regression", help="qwen_lora output mode")
    t.add_argument("--batch-size", type=int, default=4, help="qwen_lora batch size")
    t.add_argument("--max-steps", type=int, help="qwen_lora: stop after this many optimiser steps")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--log", help="also append the log to this file")
    t.set_defaults(func=_train)

    e = sub.add_parser("eval", help="MAE / RMSE / Spearman overall, per surface and per source; per-image "
                                    "predictions; a predicted-vs-true plot")
    common(e, manifest_required=False)
    src = e.add_mutually_exclusive_group(required=True)
    src.add_argument("--manifest", help="dataset manifest (.jsonl or .csv)")
    src.add_argument("--images", metavar="DIR",
                     help=f"a folder DIR/<surface>/[<source>/]IMAGE, scored directly (no manifest needed); "
                          f"image formats read: {IMAGE_FORMATS} (any case); <surface> is a name from "
                          "woi.data.surfaces (e.g. icy, dry_street, 'ceramic floor')")
    e.add_argument("--split", default="auto",
                   help="train / val / test / all, or auto (default): test if the set has one, else all")
    e.add_argument("--out-dir", help="where the plot, predictions and tables go (default: beside the manifest; "
                                     "runs/eval/<folder> for --images)")
    e.add_argument("--plot", help="PNG path (default: OUT_DIR/eval_<backend>_<split>.png)")
    e.add_argument("--predictions", help="per-image predictions, .csv or .jsonl (default: OUT_DIR/..._predictions.csv)")
    e.add_argument("--json", help="metrics and per-surface / per-source tables as JSON (default: OUT_DIR/....json)")
    e.add_argument("--quantile", type=float, default=0.1,
                   help="the conservative μ's quantile, scored for predictors that report an uncertainty")
    e.set_defaults(func=_eval)

    f = sub.add_parser("fit-noise", help="fit the oracle noise model to a predictor's errors")
    common(f)
    f.add_argument("--split", default="val")
    f.add_argument("--out", help="JSON path (default: runs/noise_model.json; the shipped "
                                 "woi/envs/noise_model.json is only replaced when named here)")
    f.add_argument("--force", action="store_true", help="overwrite an existing --out")
    f.add_argument("--outlier-threshold", type=float, default=0.15)
    f.add_argument("--min-dropout", type=float, default=0.0)
    f.add_argument("--dropout-value", type=float, default=0.1)
    f.set_defaults(func=_fit_noise)

    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])
