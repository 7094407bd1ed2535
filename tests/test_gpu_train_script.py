"""benchmarks/gpu_train.sh in its dry-run mode (tiny sizes, Warp's CPU device): the script that a lent
GPU runs must produce its figures and a loadable checkpoint end to end."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

pytest.importorskip("mujoco_warp", reason="mujoco-warp is not installed (the mujoco_warp backend is optional)")

from woi.rl.checkpoint import load_checkpoint  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow   # ~30 s with a warm Warp kernel cache, ~1.5 min cold (2 cores)
def test_gpu_train_dry_run_writes_figures_and_checkpoint(tmp_path):
    env = dict(os.environ, OUT=str(tmp_path / "out"))
    proc = subprocess.run(["bash", str(ROOT / "benchmarks" / "gpu_train.sh"), "--dry-run"], env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    out = tmp_path / "out"
    tp = json.loads((out / "warp_throughput.json").read_text())
    assert [r["envs"] for r in tp["warp"]] == [4, 8]
    assert all(r["env_steps_per_s"] > 0 and not r["overflow"] for r in tp["warp"])
    assert tp["reference_cpu"]["env_steps_per_s"] > 0 and all("ratio_vs_cpu" in r for r in tp["warp"])
    summary = json.loads((out / "gpu_train.json").read_text())
    assert summary["iterations"] == 2 and summary["env_steps"] == 2 * 4 * 8
    assert summary["backend"] == "mujoco_warp" and summary["world_size"] == 1
    assert summary["physics_steps_per_s_at_num_envs"] == tp["warp"][1]["env_steps_per_s"]
    ckpt = load_checkpoint(out / "run" / "checkpoints" / "latest.pt")
    assert ckpt["iteration"] == 2 and ckpt["preset"] == "cpu"
    assert not list((out / "run" / "checkpoints").glob("model_*.pt"))   # only latest.pt comes back
