"""Clocks for the vehicle loop: real time with deadline statistics, and accelerated lockstep.

Simulation time always advances by exactly one period per tick (so a run is reproducible step by step);
the clocks differ only in how they pace wall time. Real time: tick k is due at start + k * period; a tick
whose work ends after the next tick's due time has missed its deadline. If the loop falls more than
``resync_after`` periods behind, the schedule is rebased instead of bursting to catch up (counted).
Lockstep: no deadlines; optional pacing at ``speed`` x real time, or as fast as possible.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field

import numpy as np

from px4mix.errors import ConfigError
from px4mix.mavlink.modes import ClockMode

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ClockStats:
    mode: ClockMode
    ticks: int
    sim_s: float
    wall_s: float
    missed_deadlines: int
    resyncs: int
    late_p50_s: float  # lateness of tick start vs its due time
    late_p99_s: float
    late_max_s: float
    work_p99_s: float  # time spent in a tick (between wake-up and the next wait)

    @property
    def missed_fraction(self) -> float:
        return self.missed_deadlines / self.ticks if self.ticks else 0.0

    @property
    def speed(self) -> float:
        """Simulated seconds per wall second."""
        return self.sim_s / self.wall_s if self.wall_s > 0 else float("inf")

    def as_dict(self) -> dict:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["mode"] = self.mode.value
        d["missed_fraction"] = self.missed_fraction
        d["speed"] = self.speed
        return d


@dataclass
class _Samples:
    """Bounded record of per-tick timings (keeps the last ``cap`` ticks for percentiles)."""

    cap: int = 200_000
    late: list = field(default_factory=list)
    work: list = field(default_factory=list)
    late_max: float = 0.0

    def add(self, late: float, work: float) -> None:
        self.late_max = max(self.late_max, late)
        if len(self.late) >= self.cap:
            del self.late[: self.cap // 2]
            del self.work[: self.cap // 2]
        self.late.append(late)
        self.work.append(work)

    def pct(self, which: str, q: float) -> float:
        v = getattr(self, which)
        return float(np.percentile(v, q)) if v else 0.0


class _BaseClock:
    mode: ClockMode

    def __init__(self, period_s: float):
        if not (period_s > 0 and np.isfinite(period_s)):
            raise ConfigError(f"clock period must be > 0 s, got {period_s}")
        self.period_s = float(period_s)
        self.ticks = 0
        self._wall0: float | None = None
        self._wake = 0.0
        self._samples = _Samples()
        self.missed_deadlines = 0
        self.resyncs = 0

    @property
    def now_s(self) -> float:
        """Simulation time of the current tick."""
        return self.ticks * self.period_s

    def start(self) -> None:
        self._wall0 = time.perf_counter()
        self._wake = self._wall0

    def wall_elapsed_s(self) -> float:
        return 0.0 if self._wall0 is None else time.perf_counter() - self._wall0

    def stats(self) -> ClockStats:
        return ClockStats(
            mode=self.mode,
            ticks=self.ticks,
            sim_s=self.now_s,
            wall_s=self.wall_elapsed_s(),
            missed_deadlines=self.missed_deadlines,
            resyncs=self.resyncs,
            late_p50_s=self._samples.pct("late", 50),
            late_p99_s=self._samples.pct("late", 99),
            late_max_s=self._samples.late_max,
            work_p99_s=self._samples.pct("work", 99),
        )


class RealTimeClock(_BaseClock):
    """Real time. ``rt_priority`` (1..99, opt-in) asks Linux for SCHED_FIFO for the calling thread, as PX4 SITL
    does for its own tasks, so a loaded machine delays the loop's wake-ups less; refused requests only warn."""

    mode = ClockMode.REALTIME

    def __init__(self, period_s: float, resync_after: int = 25, rt_priority: int | None = None):
        super().__init__(period_s)
        self.resync_after = resync_after
        if rt_priority is not None and not 1 <= rt_priority <= 99:
            raise ConfigError(f"--rt-priority must be 1..99, got {rt_priority}")
        self.rt_priority = rt_priority
        self.rt_active = False

    def start(self) -> None:
        if self.rt_priority is not None and not self.rt_active:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.rt_priority))
                self.rt_active = True
            except (AttributeError, PermissionError, OSError) as e:
                log.warning("SCHED_FIFO priority %d refused (%s); running with normal priority", self.rt_priority, e)
        super().start()

    def wait_next(self) -> None:
        """End the current tick and sleep until the next one is due."""
        if self._wall0 is None:
            self.start()
        now = time.perf_counter()
        work = now - self._wake
        self.ticks += 1
        due = self._wall0 + self.ticks * self.period_s
        if now > due:
            self.missed_deadlines += 1
            if now - due > self.resync_after * self.period_s:
                self._wall0 = now - self.ticks * self.period_s
                self.resyncs += 1
                due = now
        while True:
            remaining = due - time.perf_counter()
            if remaining <= 0:
                break
            # sleep most of the way, spin the last 0.3 ms: time.sleep overshoots by ~0.1 ms on Linux
            time.sleep(remaining - 3e-4) if remaining > 6e-4 else None
        self._wake = time.perf_counter()
        self._samples.add(max(0.0, self._wake - due), work)


class LockstepClock(_BaseClock):
    """Accelerated lockstep: ``speed`` x real time, or as fast as possible when ``speed`` is None."""

    mode = ClockMode.LOCKSTEP

    def __init__(self, period_s: float, speed: float | None = None):
        super().__init__(period_s)
        if speed is not None and not speed > 0:
            raise ConfigError(f"--speed must be > 0, got {speed}")
        self.speed = speed

    def wait_next(self) -> None:
        if self._wall0 is None:
            self.start()
        now = time.perf_counter()
        work = now - self._wake
        self.ticks += 1
        if self.speed is not None:
            due = self._wall0 + self.ticks * self.period_s / self.speed
            remaining = due - now
            if remaining > 2e-4:
                time.sleep(remaining)
        self._wake = time.perf_counter()
        self._samples.add(0.0, work)


Clock = RealTimeClock | LockstepClock
