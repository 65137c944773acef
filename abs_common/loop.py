"""A fixed-rate loop: absolute deadlines on a monotonic clock, no drift.

The time-triggered nodes (the ECU's timer trigger, the plant's realtime clock)
iterate it::

    for tick in FixedRateLoop(0.001):
        inputs = node.read(tick.now)
        outputs = node.update(tick.now, inputs)
        node.write(outputs)
        tick.done()          # counts overruns

It keeps counters only, never a record per tick, so a bench run of any length
runs in constant memory; a caller that wants per-tick timestamps (``abs-hil
timing``) records them itself into storage it sized.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

Clock = Callable[[], float]


@dataclass(slots=True)
class LoopStats:
    """What the loop counts: ``ticks`` run; ``missed_deadlines``, deadlines skipped
    because the loop woke after the next one; ``overruns``, ticks whose work ended
    after the next deadline."""

    ticks: int = 0
    missed_deadlines: int = 0
    overruns: int = 0


@dataclass(slots=True)
class Tick:
    """One tick: ``index`` counts deadlines from 0 (skipped ones included); times are
    on the loop's clock, s."""

    index: int
    scheduled: float
    now: float
    loop: FixedRateLoop

    @property
    def lateness(self) -> float:
        """Wake-up lateness, actual − scheduled, s."""
        return self.now - self.scheduled

    def done(self) -> bool:
        """The tick's work is over; True if it overran (ended after the next deadline)."""
        return self.loop._tick_done(self)


class FixedRateLoop:
    """Ticks at ``start + k·period`` on a monotonic clock (absolute deadlines).

    Sleeps until ``busy_wait`` seconds before each deadline, then spins (a spin
    only pays off in a process with no other busy Python thread: the GIL). A tick
    that wakes after the *next* deadline skips the deadlines it missed (counted in
    ``stats.missed_deadlines``) rather than bursting to catch up. Iteration ends
    when ``stop`` (a threading.Event) is set, after ``max_ticks`` ticks, or at the
    first deadline at or after ``until`` (on the loop's clock). ``start``: the first
    deadline (default: the clock when iteration begins).

    Raises:
        ValueError: a period ≤ 0 or a negative busy wait.
    """

    def __init__(self, period: float, *, busy_wait: float = 0.0, clock: Clock = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep, stop: threading.Event | None = None,
                 max_ticks: int | None = None, start: float | None = None, until: float | None = None) -> None:
        if not period > 0.0:
            raise ValueError(f"period: expected a positive number of seconds, but got {period!r}")
        if busy_wait < 0.0:
            raise ValueError(f"busy_wait: expected ≥ 0 s, but got {busy_wait!r}")
        self.period = period
        self.busy_wait = busy_wait
        self.clock = clock
        self.sleep = sleep
        self.stop = stop if stop is not None else threading.Event()
        self.max_ticks = max_ticks
        self.until = until
        self.start = start
        self.stats = LoopStats()

    def __iter__(self) -> Iterator[Tick]:
        clock, period, spin = self.clock, self.period, self.busy_wait
        stop, stats, until = self.stop, self.stats, self.until
        start = clock() if self.start is None else self.start
        self.start = start
        index = 0
        while not stop.is_set() and (self.max_ticks is None or stats.ticks < self.max_ticks):
            deadline = start + index * period
            if until is not None and deadline >= until:
                return
            remaining = deadline - clock()
            if remaining > spin:
                self.sleep(remaining - spin)
            while clock() < deadline:
                pass
            now = clock()
            behind = int((now - deadline) / period)
            if behind >= 1:
                # Woke after the next deadline(s): skip them, keep the grid.
                stats.missed_deadlines += behind
                index += behind
                deadline = start + index * period
            stats.ticks += 1
            yield Tick(index, deadline, now, self)
            index += 1

    def _tick_done(self, tick: Tick) -> bool:
        if self.clock() > tick.scheduled + self.period:
            self.stats.overruns += 1
            return True
        return False


class CyclicSchedule:
    """When a cyclic frame is due: every ``cycle`` seconds of the caller's time base,
    first at the first call (the DBC's GenMsgCycleTime for status and truth frames).

    ``due(t)`` is True at most once per cycle; after a gap it resumes on the grid of
    its first send instead of bursting to catch up.
    """

    __slots__ = ("cycle", "_next")

    def __init__(self, cycle: float) -> None:
        if not cycle > 0.0:
            raise ValueError(f"cycle: expected a positive number of seconds, but got {cycle!r}")
        self.cycle = cycle
        self._next: float | None = None

    def due(self, t: float) -> bool:
        nxt = self._next
        if nxt is None:
            self._next = t + self.cycle
            return True
        # A millionth of a cycle's margin, so that steps × dt rounding (0.009999…) cannot decide it.
        if t < nxt - 1e-6 * self.cycle:
            return False
        missed = int((t - nxt) / self.cycle + 1e-6)
        self._next = nxt + (missed + 1) * self.cycle
        return True

    def reset(self) -> None:
        self._next = None
