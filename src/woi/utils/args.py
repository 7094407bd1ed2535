"""argparse value types shared by the command-line tools (kept free of heavy imports: `woi --help`
loads every subcommand's parser)."""

from __future__ import annotations

import argparse


def thread_count(text: str) -> int:
    """The type of a `--threads` option: an int >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"--threads must be >= 1, got {value}")
    return value
