"""Fixed-rate loops: absolute deadlines on the monotonic clock, no drift.

The same ``for tick in loop:`` serves a time-triggered node (``FixedRateLoop``)
and a node paced by its peer (``FreeRunningLoop``: each tick starts at once, the
node's read step blocks on the bus, as the lockstep clock does)::

    for tick in FixedRateLoop(0.001):
        inputs = node.read(tick.now)
        outputs = node.update(tick.now, inputs)
        node.write(outputs)
        tick.done()          # records compute time and overruns
"""

from __future__ import annotations

import math
import threading
import time
from array import array
from dataclasses import dataclass
from typing import Callable, Iterator

Clock = Callable[[], float]


@dataclass(slots=True)
class Tick:
    """One tick: ``index`` counts from 0; times are on the loop's clock (s)."""

    index: int
    scheduled: float
    now: float
    loop: "FixedRateLoop | FreeRunningLoop"

    @property
    def lateness(self) -> float:
        """Wake-up lateness, actual − scheduled, s."""
        return self.now - self.scheduled

    def done(self) -> None:
        self.loop._tick_done(self)


class LoopStats:
    """Per-tick records, kept in compact arrays (a double per tick and field)."""

    def __init__(self) -> None:
        self.scheduled = array("d")
        self.woke = array("d")
        self.finished = array("d")
        self.missed_deadlines = 0     # ticks skipped because the loop woke after the next deadline
        self.overruns = 0             # ticks whose compute ran past the next deadline

    def __len__(self) -> int:
        return len(self.finished)


class FixedRateLoop:
    """Ticks at ``start + k·period`` on a monotonic clock (absolute deadlines).

    Sleeps until ``busy_wait`` seconds before each deadline, then spins (a spin
    only pays off in a process with no other busy Python thread: the GIL). A tick
    that wakes after the *next* deadline skips the deadlines it missed (counted in
    ``stats.missed_deadlines``) rather than bursting to catch up. Iteration ends
    when ``stop`` (a threading.Event) is set or after ``max_ticks``.
    """

    def __init__(self, period: float, *, busy_wait: float = 0.0, clock: Clock = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep, stop: threading.Event | None = None,
                 max_ticks: int | None = None, record: bool = True) -> None:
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
        self.record = record
        self.stats = LoopStats()
        self.start: float | None = None

    def __iter__(self) -> Iterator[Tick]:
        clock, period, spin = self.clock, self.period, self.busy_wait
        stop = self.stop
        start = clock()
        self.start = start
        index = 0
        while not stop.is_set() and (self.max_ticks is None or index < self.max_ticks):
            deadline = start + index * period
            remaining = deadline - clock()
            if remaining > spin:
                self.sleep(remaining - spin)
            while clock() < deadline:
                pass
            now = clock()
            behind = int((now - deadline) / period)
            if behind >= 1:
                # Woke after the next deadline(s): skip them, keep the grid.
                self.stats.missed_deadlines += behind
                index += behind
                deadline = start + index * period
            yield Tick(index, deadline, now, self)
            index += 1

    def _tick_done(self, tick: Tick) -> None:
        finished = self.clock()
        if finished > tick.scheduled + self.period:
            self.stats.overruns += 1
        if self.record:
            stats = self.stats
            stats.scheduled.append(tick.scheduled)
            stats.woke.append(tick.now)
            stats.finished.append(finished)


class FreeRunningLoop:
    """Each tick starts as soon as the last one is done; the node's read blocks
    on the bus (the lockstep clock: the plant waits for the ECU's command)."""

    def __init__(self, *, clock: Clock = time.monotonic, stop: threading.Event | None = None,
                 max_ticks: int | None = None, record: bool = True) -> None:
        self.period = math.nan
        self.clock = clock
        self.stop = stop if stop is not None else threading.Event()
        self.max_ticks = max_ticks
        self.record = record
        self.stats = LoopStats()

    def __iter__(self) -> Iterator[Tick]:
        index = 0
        while not self.stop.is_set() and (self.max_ticks is None or index < self.max_ticks):
            now = self.clock()
            yield Tick(index, now, now, self)
            index += 1

    def _tick_done(self, tick: Tick) -> None:
        if self.record:
            stats = self.stats
            stats.scheduled.append(tick.scheduled)
            stats.woke.append(tick.now)
            stats.finished.append(self.clock())
