"""pytest-benchmark figures: the sensor plausibility checks' cost per step (no timed asserts).

    pytest benchmarks/test_plausibility_bench.py --benchmark-enable

``plausibility_update[ideal]``: one ``PlausibilityMonitor.update`` (the ideal preset's
sample: jump, noise, stuck wheel, friction range, stuck pressure); ``[production]``: one
``update_edges`` (an edge-period sample each ms: jump, noise, edges overdue, stuck
accelerometer, friction range, stuck pressure). The samples are those of a braked wheel
(smooth, physical: no check fires), precomputed and replayed in order, one per round; the
monitor is reset when the replay wraps. The budget: 5 µs per step (issue 17).
"""

from __future__ import annotations

import itertools
import math

import pytest

from ecu.plausibility import PlausibilityMonitor

H = 1e-3
N = 2000
PITCH = 2.0 * math.pi / 48


def _samples() -> list[tuple[float, ...]]:
    rows = []
    for k in range(N):
        t = k * H
        w = 100.0 - 30.0 * t
        p = 3e6 + 0.5e6 * math.sin(2.0 * math.pi * 4.0 * t)
        rows.append((w, -30.0, p, p, 33.0 - 9.0 * t, 0.3, -3.0 + 0.01 * math.sin(7.0 * k), 0.5, 0.0))
    return rows


@pytest.mark.parametrize("preset", ["ideal", "production"])
def test_plausibility_update(bench, preset):
    rows = _samples()
    monitor = PlausibilityMonitor(pitch=PITCH if preset == "production" else 0.0)
    counter = itertools.count()

    if preset == "ideal":
        def one() -> int:
            k = next(counter) % N
            if k == 0:
                monitor.reset()
            w, a, p, pw, v, mu, _, di, do = rows[k]
            return monitor.update(H, w, a, p, pw, v, mu, di, do)
    else:
        def one() -> int:
            k = next(counter) % N
            if k == 0:
                monitor.reset()
            w, a, p, pw, _, mu, acc, di, do = rows[k]
            return monitor.update_edges(H, True, w, k * H, 0.2 * PITCH / w, a, p, pw, mu, acc, di, do)

    assert bench(one) == 0
