"""Two ranks of `woi train` under torchrun on CPU (gloo): the run starts, the ranks stay in sync (same
actor parameters and observation statistics after the updates, although each rank steps its own envs
with its own seed), rank 0 alone writes the run directory, and both processes exit cleanly."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from woi.rl.checkpoint import load_checkpoint

TIMEOUT_S = 240   # a bound for a hang (a rank waiting in a collective), not a speed assertion


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _torchrun(tmp_path: Path, *train_args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, WOI_RANK_DUMP_DIR=str(tmp_path / "ranks"), OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", f"--master_port={_free_port()}",
           "-m", "woi.cli", "train", "--num-envs", "8", "--steps-per-env", "4", "--save-interval", "1",
           "--run-dir", str(tmp_path / "run"), *train_args]
    try:
        return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=TIMEOUT_S, cwd=tmp_path)
    except subprocess.TimeoutExpired as e:
        pytest.fail(f"torchrun did not finish within {TIMEOUT_S} s (hung collective?)\n{e.stdout}\n{e.stderr}")


def _same(a: dict, b: dict) -> list[str]:
    assert a.keys() == b.keys()
    return [k for k in a if not torch.equal(a[k], b[k])]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("dist")
    proc = _torchrun(tmp, "--iterations", "2")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-5000:]
    return tmp, proc


def test_two_ranks_train_and_stop_cleanly(run):
    tmp, proc = run
    assert proc.stdout.count("done: iteration 2") == 2, proc.stdout[-2000:]
    ckpts = sorted(p.name for p in (tmp / "run" / "checkpoints").iterdir())
    assert ckpts == ["latest.pt", "model_00001.pt", "model_00002.pt"]
    assert (tmp / "run" / "config.json").exists()


def test_ranks_hold_identical_policies_matching_rank0_checkpoint(run):
    tmp, _ = run
    r0 = torch.load(tmp / "ranks" / "rank0.pt", weights_only=False)
    r1 = torch.load(tmp / "ranks" / "rank1.pt", weights_only=False)
    assert r0["iteration"] == r1["iteration"] == 2
    assert _same(r0["actor"], r1["actor"]) == []        # parameters and normaliser statistics
    assert _same(r0["critic"], r1["critic"]) == []
    assert r0["actor_checksum"] == r1["actor_checksum"]
    ckpt = load_checkpoint(tmp / "run" / "checkpoints" / "latest.pt")
    assert _same(ckpt["alg"]["actor_state_dict"], r1["actor"]) == []
    # Training moved the policy away from its initialisation and the ranks saw different envs:
    # each rank's last rollout updated its own normaliser before the sync, so equal statistics mean
    # the sync happened (and the counts show both ranks collected the same amount).
    norm = [k for k in r0["actor"] if k.endswith("_mean")]
    assert norm and any(r0["actor"][k].abs().sum() > 0 for k in norm)


def test_time_limit_stops_both_ranks_together(tmp_path):
    # A budget of 6 ms: the loop stops after its first iteration. Rank 0 decides and broadcasts the
    # decision (the ranks' clocks can disagree by an iteration, and a rank left running would wait
    # alone in the next update's all-reduce); here both must stop at iteration 1 and exit.
    proc = _torchrun(tmp_path, "--iterations", "50", "--time-limit", "0.0001")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-5000:]
    assert proc.stdout.count("done: iteration 1,") == 2, proc.stdout[-2000:]
    r0 = torch.load(tmp_path / "ranks" / "rank0.pt", weights_only=False)
    r1 = torch.load(tmp_path / "ranks" / "rank1.pt", weights_only=False)
    assert _same(r0["actor"], r1["actor"]) == []
