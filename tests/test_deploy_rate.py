"""FixedRateLoop on a fake clock: deadlines, overruns, skipping and jitter statistics (no sleeping)."""

import numpy as np
import pytest

from woi.deploy.rate import FixedRateLoop, RateConfig


class FakeClock:
    """A clock whose sleep advances time by the request plus a fixed overshoot."""

    def __init__(self, overshoot: float = 0.0):
        self.t = 100.0
        self.overshoot = overshoot
        self.sleeps: list[float] = []
        self.reads = 0

    def now(self) -> float:
        self.reads += 1
        # Each read while spinning moves time by 1 µs, so the busy-wait terminates.
        self.t += 1e-6
        return self.t

    def sleep(self, dt: float) -> None:
        self.sleeps.append(dt)
        self.t += dt + self.overshoot

    def work(self, dt: float) -> None:
        self.t += dt


def make(overshoot=0.0, **kw):
    clock = FakeClock(overshoot)
    loop = FixedRateLoop(RateConfig(**kw), clock=clock.now, sleep=clock.sleep)
    return clock, loop


def test_ticks_land_on_an_absolute_grid_despite_sleep_overshoot():
    clock, loop = make(overshoot=0.0003, hz=50.0, spin=0.0005)
    t0 = loop.start()
    infos = []
    for _ in range(100):
        clock.work(0.004)
        infos.append(loop.wait())
    ideals = np.array([i.ideal for i in infos])
    # Deadlines stay on t0 + k·period: no drift from the 0.3 ms overshoot of every sleep.
    np.testing.assert_allclose(ideals, t0 + 0.02 * np.arange(1, 101), atol=1e-9)
    assert all(i.actual >= i.ideal for i in infos)
    assert loop.overruns == 0 and loop.skipped == 0
    # The sleep stops `spin` short of the deadline, so the overshoot is absorbed by the spin.
    assert max(clock.sleeps) < 0.02 - 0.004 - 0.0005 + 1e-6
    st = loop.stats()
    assert st.ticks == 100 and st.max < 1e-4


def test_overrun_runs_next_tick_at_once_and_keeps_grid():
    clock, loop = make(hz=50.0)
    t0 = loop.start()
    clock.work(0.025)          # 5 ms past the first deadline, less than a period
    info = loop.wait()
    assert info.overrun and info.skipped == 0
    assert info.ideal == pytest.approx(t0 + 0.02)
    assert info.actual - info.ideal == pytest.approx(0.005, abs=1e-4)
    clock.work(0.001)
    info2 = loop.wait()
    assert not info2.overrun
    assert info2.ideal == pytest.approx(t0 + 0.04)   # back on the original grid
    assert loop.overruns == 1


def test_long_stall_skips_deadlines_and_reanchors():
    clock, loop = make(hz=50.0)
    loop.start()
    clock.work(0.0751)         # the first deadline and 2 more pass
    info = loop.wait()
    assert info.overrun and info.skipped == 2 and loop.skipped == 2
    # Re-anchored: the next deadline is one period after this late tick, not a catch-up burst.
    clock.work(0.001)
    info2 = loop.wait()
    assert info.ideal == pytest.approx(info.actual, abs=1e-5)
    assert info2.ideal - info.ideal == pytest.approx(0.02)
    assert not info2.overrun


def test_jitter_statistics_match_injected_lateness():
    clock, loop = make(hz=100.0, spin=0.0)
    loop.start()
    lateness = [0.001 * (k % 5) for k in range(50)]   # 0..4 ms late
    for late in lateness:
        # Work that ends exactly `late` after the deadline (overrun) or well before it (no jitter).
        deadline = loop._next
        if late > 0:
            clock.t = deadline + late
        loop.wait()
    st = loop.stats()
    assert st.ticks == 50
    assert st.overruns == sum(1 for x in lateness if x > 0)
    assert st.max == pytest.approx(0.004, abs=1e-5)
    assert st.p50 == pytest.approx(np.percentile(lateness, 50), abs=1e-5)
    assert st.mean == pytest.approx(np.mean(lateness), abs=1e-5)


def test_bad_config_and_misuse_raise():
    with pytest.raises(ValueError, match="hz"):
        RateConfig(hz=0)
    with pytest.raises(ValueError, match="spin"):
        RateConfig(hz=50, spin=0.05)
    with pytest.raises(RuntimeError, match="start"):
        FixedRateLoop().wait()
    assert np.isnan(FixedRateLoop().stats().p99)
