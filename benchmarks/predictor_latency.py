"""Per-image latency of the friction predictors, as JSON.

  python benchmarks/predictor_latency.py [--repeats 20] [--out latency.json] [--qwen-7b PATH_OR_ID]

Measures, in the same run: the shipped `cnn` and `backbone` (frozen EfficientNet-Lite0 + head) on CPU
at batch 1; the tiny randomly initialised
Qwen2.5-VL + LoRA config (real architecture classes, few layers) at batch 1; and a reference, a
plain torch float32 matmul of fixed size (512×512 @ 512×512) on the same CPU threads, so numbers
from different machines can be compared as ratios. Each latency is also given as a fraction of
the 1 s budget of the paper's 1 Hz predictor. With --qwen-7b (a local folder or hub id) and a GPU,
the 7B model is measured too; without a GPU it is skipped and the JSON says why.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import tempfile
import time
import warnings

import numpy as np
import torch

BUDGET_S = 1.0  # the paper runs the VLM at 1 Hz


def _time(fn, repeats: int, warmup: int = 2) -> dict:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return {"median_s": statistics.median(ts), "min_s": min(ts), "max_s": max(ts), "repeats": repeats}


def _with_ratios(d: dict, ref_s: float) -> dict:
    d["fraction_of_1s_budget"] = d["median_s"] / BUDGET_S
    d["ratio_to_reference_matmul"] = d["median_s"] / ref_s
    return d


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", help="also write the JSON here")
    ap.add_argument("--qwen-7b", help="local folder or hub id of Qwen2.5-VL-7B-Instruct (GPU only)")
    args = ap.parse_args()
    warnings.filterwarnings("ignore")
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (1, 96, 96, 3), dtype=np.uint8)

    a, b = torch.randn(512, 512), torch.randn(512, 512)
    ref = _time(lambda: a @ b, args.repeats * 5)
    ref_s = ref["median_s"]
    out: dict = {
        "machine": {"platform": platform.platform(), "processor": platform.processor(), "torch": torch.__version__,
                    "threads": args.threads, "cuda": torch.cuda.is_available()},
        "reference_matmul_512_f32": ref,
        "budget_s": BUDGET_S,
    }

    from woi.perception.base import make_predictor

    cnn = make_predictor("cnn")
    out["cnn_cpu_batch1"] = _with_ratios(_time(lambda: cnn.predict(image), args.repeats), ref_s)

    from woi.perception.efficientnet_lite import BackboneWeightsMissing

    try:
        bbp = make_predictor("backbone")
    except BackboneWeightsMissing as err:
        out["backbone_cpu_batch1"] = f"not measured: {err}"
    else:
        out["backbone_cpu_batch1"] = _with_ratios(_time(lambda: bbp.predict_dist(image), args.repeats), ref_s)
        out["backbone_cpu_batch1"]["config"] = {"image_size": bbp.cfg.image_size, "flip_average": bbp.cfg.flip_average}

    from woi.perception.qwen_lora import QwenLoraConfig, QwenLoraPredictor
    from woi.perception.qwen_tiny import TinyQwenConfig, build_tiny_qwen

    with tempfile.TemporaryDirectory() as d:
        build_tiny_qwen(d, TinyQwenConfig())
        cfg = QwenLoraConfig(model=d, rank=4, image_size=56, local_files_only=True, device="cpu")
        tiny = QwenLoraPredictor(cfg=cfg)
        tiny_s = _time(lambda: tiny.predict(image), max(3, args.repeats // 2))
        out["qwen_lora_tiny_cpu_batch1"] = _with_ratios(tiny_s, ref_s)
        out["qwen_lora_tiny_cpu_batch1"]["config"] = {"text_layers": 2, "hidden": 64, "vision_depth": 2,
                                                      "image_size": 56, "rank": 4}

    if args.qwen_7b and torch.cuda.is_available():
        cfg7 = QwenLoraConfig(model=args.qwen_7b, image_size=224)
        big = QwenLoraPredictor(cfg=cfg7)
        torch.cuda.synchronize()
        r = _time(lambda: (big.predict(image), torch.cuda.synchronize()), args.repeats)
        out["qwen_lora_7b_gpu_batch1"] = _with_ratios(r, ref_s)
        out["qwen_lora_7b_gpu_batch1"]["device"] = torch.cuda.get_device_name()
    else:
        out["qwen_lora_7b"] = ("not measured: " + ("no GPU on this machine" if not torch.cuda.is_available()
                               else "pass --qwen-7b PATH_OR_ID") + "; the weights cannot be downloaded here")

    text = json.dumps(out, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
