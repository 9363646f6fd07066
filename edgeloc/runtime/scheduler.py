"""Fixed-rate scheduling and per-stage timing for the loop."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from edgeloc.clock import Clock


class FixedRate:
    """Wake every ``period`` seconds on a fixed grid; late ticks skip slots, never pile up.

    ``wait()`` sleeps until the next grid slot after now and returns how many slots were
    missed since the previous call (0 when on time). A long stall therefore costs one late
    tick, not a burst of catch-up ticks (the lag is dropped, and counted).
    """

    def __init__(self, clock: Clock, period: float) -> None:
        if not period > 0:
            raise ValueError("period must be positive")
        self.clock = clock
        self.period = period
        self.start = clock.now()
        self.slot = 0
        self.ticks = 0
        self.overruns = 0
        self.missed_slots = 0

    def wait(self) -> int:
        now = self.clock.now()
        due = self.slot + 1
        current = math.floor((now - self.start) / self.period + 1e-9)
        missed = max(0, current - due + 1) if current >= due else 0
        self.slot = max(due, current + 1) if missed else due
        if missed:
            self.overruns += 1
            self.missed_slots += missed
        self.clock.sleep_until(self.start + self.slot * self.period)
        self.ticks += 1
        return missed

    @property
    def overrun_rate(self) -> float:
        return self.overruns / self.ticks if self.ticks else 0.0


@dataclass
class StageStats:
    count: int = 0
    total_s: float = 0.0
    max_s: float = 0.0
    last_s: float = 0.0

    @property
    def mean_ms(self) -> float:
        return 1e3 * self.total_s / self.count if self.count else 0.0


class _Timing:
    """One stage being timed: a plain context manager (a generator-based one costs a few
    microseconds per stage, a dozen stages a tick)."""

    __slots__ = ("name", "t0", "timer")

    def __init__(self, timer: StageTimer, name: str) -> None:
        self.timer = timer
        self.name = name
        self.t0 = 0.0

    def __enter__(self) -> None:
        self.t0 = self.timer.perf()

    def __exit__(self, *exc: object) -> None:
        dt = self.timer.perf() - self.t0
        s = self.timer.stages.get(self.name)
        if s is None:
            s = self.timer.stages[self.name] = StageStats()
        s.count += 1
        s.total_s += dt
        s.last_s = dt
        s.max_s = max(s.max_s, dt)


@dataclass
class StageTimer:
    """Wall time per named stage (perf_counter: real cost even in simulated time)."""

    perf: Callable[[], float] = time.perf_counter
    stages: dict[str, StageStats] = field(default_factory=dict)

    def stage(self, name: str) -> _Timing:
        return _Timing(self, name)

    def last_ms(self) -> dict[str, float]:
        return {k: round(v.last_s * 1e3, 3) for k, v in self.stages.items()}

    def summary(self) -> dict[str, dict[str, float]]:
        return {
            k: {"n": v.count, "mean_ms": round(v.mean_ms, 3), "max_ms": round(v.max_s * 1e3, 3)}
            for k, v in self.stages.items()
        }
