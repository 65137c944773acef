"""The fixed-rate loop and the cyclic schedule, on a simulated clock."""

from __future__ import annotations

import tracemalloc

import pytest

from abs_common.loop import CyclicSchedule, FixedRateLoop


class SimClock:
    """A clock that sleeping advances (and each read advances by ``per_read``)."""

    def __init__(self, per_read: float = 0.0) -> None:
        self.now = 0.0
        self.per_read = per_read

    def __call__(self) -> float:
        self.now += self.per_read
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds


def _run(loop: FixedRateLoop, n: int) -> None:
    for i, tick in enumerate(loop):
        tick.done()
        if i + 1 >= n:
            break


def test_a_long_run_keeps_constant_memory():
    """A bench run of any length must not grow: the loop keeps counters, no per-tick record."""
    clock = SimClock()
    loop = FixedRateLoop(0.001, clock=clock, sleep=clock.sleep)
    ticks = iter(loop)
    for _ in range(1000):
        next(ticks).done()
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        for _ in range(100_000):
            next(ticks).done()
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert loop.stats.ticks == 101_000
    assert grown < 20_000, f"{grown} bytes more after 100 000 ticks"


def test_deadlines_are_absolute_and_missed_ones_are_skipped_and_counted():
    clock = SimClock()
    loop = FixedRateLoop(0.001, clock=clock, sleep=clock.sleep)
    scheduled = []
    for tick in loop:
        scheduled.append(round(tick.scheduled, 9))
        if tick.index == 3:
            clock.now += 0.0025          # this tick's work takes 2.5 periods
        tick.done()
        if len(scheduled) == 6:
            break
    # Woke at 5.5 ms: the 4 ms deadline is skipped (counted), the 5 ms one runs late.
    assert scheduled == [0.0, 0.001, 0.002, 0.003, 0.005, 0.006]
    assert loop.stats.missed_deadlines == 1 and loop.stats.overruns == 1


def test_until_and_max_ticks_end_the_loop():
    clock = SimClock()
    assert sum(1 for t in FixedRateLoop(0.001, clock=clock, sleep=clock.sleep, until=0.0105) if not t.done()) == 11
    clock = SimClock()
    assert sum(1 for t in FixedRateLoop(0.001, clock=clock, sleep=clock.sleep, max_ticks=7) if not t.done()) == 7


@pytest.mark.parametrize("bad", [dict(period=0.0), dict(period=0.001, busy_wait=-1.0)])
def test_bad_loop_settings_are_refused(bad):
    with pytest.raises(ValueError):
        FixedRateLoop(**bad)


@pytest.mark.parametrize("dt, expected", [(0.001, [0, 10, 20, 30]), (0.005, [0, 2, 4, 6]), (0.002, [0, 5, 10, 15])])
def test_cyclic_schedule_follows_the_cycle_time_not_the_step(dt, expected):
    schedule = CyclicSchedule(0.01)
    due = [k for k in range(round(0.04 / dt)) if schedule.due(k * dt)]
    assert due == expected


def test_cyclic_schedule_resumes_on_its_grid_after_a_gap():
    schedule = CyclicSchedule(0.01)
    assert schedule.due(0.0) and not schedule.due(0.005)
    assert schedule.due(0.0731)          # after a gap: once, not a burst
    assert not schedule.due(0.0799) and schedule.due(0.08)
