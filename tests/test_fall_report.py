"""scripts/fall_report.py's summary on a hand-made recording with known fall steps and signals."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

_SPEC = importlib.util.spec_from_file_location(
    "fall_report", Path(__file__).resolve().parents[1] / "scripts" / "fall_report.py")
fall_report = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(fall_report)


def test_report_reads_the_signals_at_each_lead_time_before_a_fall():
    steps, dt, skip = 200, 0.02, 50
    t = np.arange(steps, dtype=float)[:, None]
    rec = {s: np.zeros((steps, 3)) for s in fall_report.SIGNALS}
    rec["abs_yaw_rate_radps"] = np.repeat(t, 3, axis=1)       # value = step index
    rec["abs_roll_rad"][:, 0] = 0.5                            # episode 0 falls sideways,
    rec["abs_pitch_rad"][:, 0] = 0.1
    rec["feet_in_contact"][:] = 2.0
    rec["stance_foot_speed_mps"][:, 1] = 1.0
    rec["stance_foot_speed_mps"][:100, 1] = np.nan             # NaN (no foot down) is left out
    fall = np.array([150, -1, 20])                             # ... 1 survives, 2 falls before `skip`
    out = fall_report.report(rec, fall, dt, skip)
    assert out["episodes"] == 3 and out["falls"] == 2
    assert out["falls_per_2s"][0] == 1 and out["falls_per_2s"][1] == 1   # at 0.4 s and 3.0 s
    before = out["fallers_before_the_fall"]
    assert before["1s"]["abs_yaw_rate_radps"] == pytest.approx(100)      # step 150 - 50
    assert before["0.02s"]["abs_yaw_rate_radps"] == pytest.approx(149)
    assert before["0.5s"]["abs_roll_rad"] == pytest.approx(0.5)          # only episode 0 counts
    assert out["survivors"]["abs_yaw_rate_radps"] == pytest.approx(np.mean(np.arange(skip, steps)))
    assert out["survivors"]["stance_foot_speed_mps"] == pytest.approx(1.0)
    assert out["last_step_tilt"] == {"roll_dominant": 1, "pitch_dominant": 0}
