"""Torch intra-op threads vs MuJoCo's rollout pool.

MuJoCo's rollout threads and torch's intra-op threads fight over the same cores: measured on the
2-core machine, small torch ops between rollout calls ran 20–50× slower with 2 torch threads than
with 1. So env stepping (and the policy inference during collection) runs torch on one thread and
the PPO update, which has no physics running beside it, on all of them.
"""

from __future__ import annotations

import contextlib
import os

import torch


@contextlib.contextmanager
def torch_threads(n: int):
    previous = torch.get_num_threads()
    if n != previous:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if n != previous:
            torch.set_num_threads(previous)


def all_cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
