"""A fixed-rate loop for the 50 Hz controller, with overrun counting and tick-jitter statistics.

Deadlines are absolute (t0 + k·period on `time.perf_counter`), so sleep overshoot never
accumulates into drift. Each wait sleeps until `spin` seconds before the deadline and busy-waits the
rest: OS sleeps overshoot by 0.05–1 ms, a spin of 0.5 ms takes that out at the cost of a little CPU.
The spin holds the GIL, so it is kept short: the DDS reader threads must still get to run.

When the work of a tick runs past its deadline the tick is an *overrun*: the next tick starts at
once. If it is late by a whole period or more, the missed deadlines are *skipped* (counted) and the
grid is re-anchored at "now" instead of firing a burst of catch-up ticks — a late policy command
is useless, a burst of them is harmful.

Jitter is |actual wake time − ideal deadline| per tick; `stats()` gives mean, p50, p99 and max over
the last `window` ticks. Clock and sleep are injectable, so tests run on a fake clock without sleeping.

    loop = FixedRateLoop(RateConfig(hz=50))
    loop.start()
    while running:
        ...one control tick...
        loop.wait()
    print(loop.stats())
"""

from __future__ import annotations

import collections
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class RateConfig:
    hz: float = 50.0           # control rate (paper §4.3: 50 Hz)
    spin: float = 0.0005       # s busy-waited before each deadline
    window: int = 10_000       # ticks kept for the jitter statistics (200 s at 50 Hz)

    def __post_init__(self) -> None:
        if not self.hz > 0:
            raise ValueError(f"RateConfig.hz must be > 0, got {self.hz}")
        if not 0 <= self.spin < 1.0 / self.hz:
            raise ValueError(f"RateConfig.spin must be in [0, period={1 / self.hz}), got {self.spin}")
        if self.window < 1:
            raise ValueError(f"RateConfig.window must be >= 1, got {self.window}")

    @property
    def period(self) -> float:
        return 1.0 / self.hz


@dataclass(frozen=True)
class TickInfo:
    index: int                 # tick number since start()
    ideal: float               # the deadline this tick was scheduled for
    actual: float              # when wait() returned
    overrun: bool              # the work before this wait ran past the deadline
    skipped: int               # whole deadlines dropped before this tick


@dataclass(frozen=True)
class JitterStats:
    ticks: int
    overruns: int
    skipped: int
    mean: float                # s, of |actual − ideal|
    p50: float
    p99: float
    max: float
    hz: float

    def as_dict(self) -> dict:
        return asdict(self)


class FixedRateLoop:
    def __init__(self, config: RateConfig | None = None,
                 clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], None] = time.sleep):
        self.config = config or RateConfig()
        self.clock = clock
        self.sleep = sleep
        self._next: float | None = None
        self.index = 0
        self.overruns = 0
        self.skipped = 0
        self._jitter: collections.deque[float] = collections.deque(maxlen=self.config.window)

    def start(self) -> float:
        """Anchor the grid: the first wait() returns one period from now."""
        now = self.clock()
        self._next = now + self.config.period
        self.index = 0
        self.overruns = 0
        self.skipped = 0
        self._jitter.clear()
        return now

    def wait(self) -> TickInfo:
        """Block until the next deadline (or return at once if it has passed)."""
        if self._next is None:
            raise RuntimeError("FixedRateLoop.wait() called before start()")
        period = self.config.period
        deadline = self._next
        now = self.clock()
        overrun = now > deadline
        skipped = 0
        if overrun:
            self.overruns += 1
            late = now - deadline
            if late >= period:
                # Drop the deadlines we slept through; this tick runs now on a fresh grid.
                skipped = int(late // period)
                self.skipped += skipped
                deadline = now
        else:
            coarse = deadline - self.config.spin - now
            if coarse > 0:
                self.sleep(coarse)
            while self.clock() < deadline:
                pass
        actual = self.clock()
        self._jitter.append(abs(actual - deadline))
        info = TickInfo(self.index, deadline, actual, overrun, skipped)
        self.index += 1
        self._next = deadline + period
        return info

    def stats(self) -> JitterStats:
        j = np.asarray(self._jitter, dtype=np.float64)
        if j.size == 0:
            nan = float("nan")
            return JitterStats(0, self.overruns, self.skipped, nan, nan, nan, nan, self.config.hz)
        return JitterStats(
            ticks=self.index, overruns=self.overruns, skipped=self.skipped,
            mean=float(j.mean()), p50=float(np.percentile(j, 50)), p99=float(np.percentile(j, 99)),
            max=float(j.max()), hz=self.config.hz)
