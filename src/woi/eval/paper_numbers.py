"""The paper's reported numbers (Tables 1–3 of "Walking on Ice"), as data, to print beside ours.

Transcribed from ``shared/paper/walking-on-ice.txt`` and checked against the differences the text
quotes (e.g. "reduces slip rate by 4.91% from DWL's 5.55%" at μ = 0.3: 5.55 − 0.64 = 4.91; "51.0%
higher survival … 46.5% lower stuck" for 1.0→0.1: 98.3 − 47.3, 46.5 − 0.0). One quoted difference
does not match the table: for μ = 0.5 the text says WoI reduces slip by 5.47 % against DWL, the
table gives 6.77 − 1.28 = 5.49; the table's values are kept.

Methods are keyed by the names ``woi train --method`` uses (``canonical_method`` maps the paper's
labels onto them); scenarios by ``woi.eval.scenarios`` names; each cell is
``(E_surv, E_succ, E_stuck, E_slip)`` in percent over 1000 episodes.
"""

from __future__ import annotations

import re

METRICS = ("E_surv", "E_succ", "E_stuck", "E_slip")

# Display names as the paper prints them.
METHOD_LABELS = {
    "leggedgym": "LeggedGym",
    "dwl": "DWL",
    "woi": "WoI",
    "wo_vlm": "w/o VLM",
    "wo_estimator": "w/o Estimator",
    "wo_both": "w/o Both",
    "woi_1dcnn": "WoI_1D-CNN",
    "woi_lstm": "WoI_LSTM",
}

_ALIASES = {
    "leggedgym": "leggedgym",
    "dwl": "dwl",
    "woi": "woi",
    "woiours": "woi",
    "woi2dcnn": "woi",
    "woi2dcnnours": "woi",
    "wovlm": "wo_vlm",
    "woestimator": "wo_estimator",
    "woboth": "wo_both",
    "woi1dcnn": "woi_1dcnn",
    "woilstm": "woi_lstm",
}


def canonical_method(name: str) -> str | None:
    """The paper's method key for a label such as "WoI (Ours)", "w/o VLM", "woi_lstm"; None if the
    paper has no such method (a method of ours without a paper counterpart)."""
    key = re.sub(r"[^a-z0-9]", "", name.lower())
    return _ALIASES.get(key)


def method_label(name: str) -> str:
    key = canonical_method(name)
    return METHOD_LABELS[key] if key else name


# Table 2: LeggedGym, DWL and WoI on the eight scenarios.
TABLE2: dict[str, dict[str, tuple[float, float, float, float]]] = {
    "leggedgym": {
        "mu=0.1": (100.0, 0.0, 100.0, 0.24),
        "mu=0.2": (100.0, 55.1, 44.9, 0.11),
        "mu=0.3": (100.0, 71.3, 28.7, 0.11),
        "mu=0.5": (100.0, 88.1, 11.9, 0.17),
        "mu=0.8": (100.0, 89.4, 10.6, 0.19),
        "mu=1.0": (100.0, 75.9, 24.1, 0.20),
        "1.0->0.1": (100.0, 76.1, 23.9, 0.20),
        "1.0->0.3": (100.0, 76.7, 23.3, 0.20),
    },
    "dwl": {
        "mu=0.1": (70.6, 0.0, 70.6, 2.68),
        "mu=0.2": (93.3, 0.0, 93.3, 1.89),
        "mu=0.3": (100.0, 92.4, 7.6, 5.55),
        "mu=0.5": (100.0, 98.8, 1.2, 6.77),
        "mu=0.8": (100.0, 99.4, 0.6, 6.87),
        "mu=1.0": (100.0, 98.3, 1.7, 6.72),
        "1.0->0.1": (47.3, 0.8, 46.5, 4.64),
        "1.0->0.3": (100.0, 91.5, 8.5, 5.78),
    },
    "woi": {
        "mu=0.1": (100.0, 100.0, 0.0, 1.44),
        "mu=0.2": (100.0, 100.0, 0.0, 0.74),
        "mu=0.3": (100.0, 100.0, 0.0, 0.64),
        "mu=0.5": (100.0, 100.0, 0.0, 1.28),
        "mu=0.8": (100.0, 100.0, 0.0, 1.08),
        "mu=1.0": (100.0, 100.0, 0.0, 1.37),
        "1.0->0.1": (98.3, 98.3, 0.0, 1.44),
        "1.0->0.3": (100.0, 100.0, 0.0, 0.63),
    },
}

TABLE3_SCENARIOS = ("mu=0.3", "mu=0.8", "1.0->0.1", "1.0->0.3")

# Table 3(a): ablation on friction awareness.
TABLE3A: dict[str, dict[str, tuple[float, float, float, float]]] = {
    "woi": {
        "mu=0.3": (100.0, 100.0, 0.0, 0.64),
        "mu=0.8": (100.0, 100.0, 0.0, 1.08),
        "1.0->0.1": (98.3, 98.3, 0.0, 1.44),
        "1.0->0.3": (100.0, 100.0, 0.0, 0.63),
    },
    "wo_vlm": {
        "mu=0.3": (100.0, 100.0, 0.0, 0.62),
        "mu=0.8": (100.0, 100.0, 0.0, 0.72),
        "1.0->0.1": (93.5, 93.5, 0.0, 1.74),
        "1.0->0.3": (100.0, 100.0, 0.0, 0.66),
    },
    "wo_estimator": {
        "mu=0.3": (100.0, 100.0, 0.0, 1.14),
        "mu=0.8": (100.0, 100.0, 0.0, 1.06),
        "1.0->0.1": (97.7, 97.7, 0.0, 1.87),
        "1.0->0.3": (100.0, 100.0, 0.0, 1.08),
    },
    "wo_both": {
        "mu=0.3": (100.0, 100.0, 0.0, 0.86),
        "mu=0.8": (100.0, 100.0, 0.0, 0.56),
        "1.0->0.1": (99.9, 95.9, 4.0, 1.64),
        "1.0->0.3": (100.0, 100.0, 0.0, 0.64),
    },
}

# Table 3(b): ablation on the history encoder (WoI_2D-CNN is WoI itself).
TABLE3B: dict[str, dict[str, tuple[float, float, float, float]]] = {
    "woi": TABLE3A["woi"],
    "woi_1dcnn": {
        "mu=0.3": (100.0, 100.0, 0.0, 1.43),
        "mu=0.8": (100.0, 100.0, 0.0, 0.82),
        "1.0->0.1": (94.6, 94.6, 0.0, 1.58),
        "1.0->0.3": (100.0, 100.0, 0.0, 1.23),
    },
    "woi_lstm": {
        "mu=0.3": (100.0, 100.0, 0.0, 0.24),
        "mu=0.8": (100.0, 100.0, 0.0, 1.52),
        "1.0->0.1": (95.4, 95.4, 0.0, 2.45),
        "1.0->0.3": (100.0, 100.0, 0.0, 0.21),
    },
}

# Table 1: mean time to finish a trial (s) and success rate (%); None where the paper prints "-".
# PPE, FSL, DLSG and MRCNN are other papers' systems (quadruped / wheeled) that woi does not build.
TABLE1_T_TRIAL: dict[str, float | None] = {
    "ppe": None,
    "fsl": 20.0,
    "dlsg": 69.8,
    "mrcnn": 60.0,
    "leggedgym": 20.0,
    "dwl": 10.0,
    "woi": 6.1,
}
TABLE1_SUCCESS: dict[str, float | None] = {
    "ppe": None,
    "fsl": 100.0,
    "dlsg": None,
    "mrcnn": None,
    "leggedgym": 100.0,
    "dwl": 100.0,
    "woi": 100.0,
}
# Table 1's training friction range R_friction (None: no domain randomisation / not provided).
TRAINING_FRICTION_RANGE: dict[str, tuple[float, float] | None] = {
    "leggedgym": (0.50, 1.25),
    "dwl": (0.20, 2.00),
    "woi": (0.10, 1.00),
}


def paper_cell(method: str, scenario: str) -> dict[str, float] | None:
    """The paper's four metrics for a method on a scenario, from Table 2 or else Table 3; None
    where the paper has no such cell. (Where both tables hold WoI they agree.)"""
    key = canonical_method(method)
    if key is None:
        return None
    for table in (TABLE2, TABLE3A, TABLE3B):
        cell = table.get(key, {}).get(scenario)
        if cell is not None:
            return dict(zip(METRICS, cell))
    return None


def paper_t_trial(method: str) -> float | None:
    key = canonical_method(method)
    return TABLE1_T_TRIAL.get(key) if key else None
