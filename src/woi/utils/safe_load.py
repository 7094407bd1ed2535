"""Reading a torch file as data only (`torch.load(weights_only=True)`): its unpickler builds tensors,
dicts, lists, strings and numbers and refuses every other global, so a crafted file cannot run code
while it is read. Policy checkpoints and the predictor's weights both come through here."""

from __future__ import annotations

import json
import os
import pickle
import re
import warnings
from pathlib import Path

import torch


class UnreadableData(ValueError):
    """A file torch could not read as data; the message is the reason, in one line."""


def _reason(err: Exception) -> str:
    found = re.search(r"GLOBAL ([\w.]+)", str(err))
    if found:   # the pickle names a function or class to call: code, not data
        return (f"unpickling it would call {found.group(1)} (refused: a woi checkpoint holds only tensors, "
                "numbers and strings)")
    # torch's own boilerplate around the reason (how weights_only changed, where to file an issue)
    lines = [line.strip() for line in str(err).splitlines() if line.strip() and not line.strip().startswith(
        ("Weights only load failed", "Please file an issue", "Check the documentation"))]
    reason = lines[0].removeprefix("WeightsUnpickler error:").strip() if lines else type(err).__name__
    return f"torch cannot read it ({reason.split('. ')[0][:120]}); is it truncated, or another kind of file?"


def load_data_only(path: str | os.PathLike):
    """What the torch file at `path` holds, built from data alone; UnreadableData if it cannot be."""
    try:
        with warnings.catch_warnings():   # e.g. a pickle protocol torch does not write: the error says enough
            warnings.simplefilter("ignore")
            return torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, TypeError, AttributeError,
            KeyError, IndexError, OSError) as err:   # everything torch's reader raises on a bad file
        raise UnreadableData(_reason(err)) from err


def load_model_folder(path: str | os.PathLike, weights_name: str, what: str) -> tuple[dict, dict]:
    """A predictor folder's `config.json` (as a dict) and its weights file `weights_name` (data only);
    a missing file is FileNotFoundError and an unreadable one ValueError, each one line naming `what`."""
    path = Path(path)
    cfg_file, weights = path / "config.json", path / weights_name
    for f in (cfg_file, weights):
        if not f.is_file():
            raise FileNotFoundError(f"{what} incomplete: {f} not found")
    try:
        return json.loads(cfg_file.read_text()), load_data_only(weights)
    except UnreadableData as err:
        raise ValueError(f"{weights} is not a {what}: {err}") from err
