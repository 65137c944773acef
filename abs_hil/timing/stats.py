"""The statistics of ``abs-hil timing``: percentiles, histogram bins and the tick
phase that sits just after the sensor frames' arrivals.

``summarize`` and ``log_bins`` run in the parent (numpy, imported inside them);
``phase_start`` runs in the ECU process, before its measured window, in plain
Python: the ECU process must not import numpy before its measurement ends.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

STATS_KEYS = ("min", "p50", "p99", "p999", "max")


def summarize(samples: Any) -> dict[str, float | int | None]:
    """min, p50, p99, p999 (p99.9), max, mean and n of the finite values of
    ``samples``; percentiles interpolate linearly (numpy's default). All None
    (n = 0) when nothing is finite."""
    import numpy as np

    x = np.asarray(samples, dtype=float).ravel()
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {**dict.fromkeys(STATS_KEYS), "mean": None, "n": 0}
    p50, p99, p999 = np.percentile(x, [50.0, 99.0, 99.9])
    return {"min": float(x.min()), "p50": float(p50), "p99": float(p99), "p999": float(p999),
            "max": float(x.max()), "mean": float(x.mean()), "n": int(x.size)}


def log_bins(values: Any, per_decade: int = 20) -> Any:
    """Logarithmic histogram bin edges covering the positive finite ``values``."""
    import numpy as np

    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x) & (x > 0)]
    lo = max(float(x.min()) if x.size else 0.1, 1e-2)
    hi = max(float(x.max()) if x.size else 1.0, lo * 10)
    decades = math.log10(hi) - math.log10(lo)
    return np.logspace(math.log10(lo), math.log10(hi) + 1e-9, max(int(decades * per_decade), 10) + 1)


def phase_start(rx_times: Sequence[float], period: float, offset: float, after: float,
                quantile: float = 0.9) -> tuple[float, dict[str, Any]]:
    """The first tick time ≥ ``after`` on a grid whose phase sits ``offset`` s
    plus the ``quantile`` of the arrival jitter after the sensor frames' mean
    arrival phase (a frame later than the tick waits a whole period, so the
    quantile trades the typical age against that tail).

    Returns (start, info) with the measured phase and jitter, µs.
    """
    if len(rx_times) < 10:
        return after, {"aligned": False, "reason": f"only {len(rx_times)} sensor frames seen"}
    angles = [2 * math.pi * ((t % period) / period) for t in rx_times]
    mean = math.atan2(sum(map(math.sin, angles)), sum(map(math.cos, angles)))
    phase = (mean / (2 * math.pi) % 1.0) * period
    dev = sorted(((t - phase + period / 2) % period) - period / 2 for t in rx_times)
    jitter = dev[min(len(dev) - 1, int(quantile * len(dev)))]
    target = phase + max(jitter, 0.0) + offset
    start = math.floor(after / period) * period + (target % period)
    while start < after:
        start += period
    return start, {"aligned": True, "arrival_phase_us": phase * 1e6, "arrival_jitter_us": jitter * 1e6,
                   "quantile": quantile, "offset_us": offset * 1e6, "tick_phase_us": (start % period) * 1e6}
