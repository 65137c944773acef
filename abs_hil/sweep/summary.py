"""Statistics of a sweep's rows: per cell (controller, gains, slip_target, sensors,
information) mean, median, p5, p95 and the worst case of each metric, and for each cell the
paired difference of stop_ratio and slip_mae to the reference NDO (by default ``ndo`` at its
first preset in the sweep, information ``ecu``: it uses no surface knowledge) with the same
slip_target and sensors, on the same scenarios, with a 95 % bootstrap interval (scipy's BCa,
a fixed seed, BOOTSTRAP_RESAMPLES resamples of the scenarios).

Only ok rows count; a metric's ``non_finite`` counts ok rows without a value (stop_ratio
of a vehicle that did not stop within the scenario's duration), which the statistics
leave out. Every metric here is worse when larger: ``worst`` is the largest value.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

CELL_COLUMNS = ("controller", "gains", "slip_target", "sensors", "information")
PAIRED_METRICS = ("stop_ratio", "slip_mae")
SUMMARY_METRICS = ("slip_mae", "stop_ratio", "longest_lock_s")
BASELINE = "ndo"
BOOTSTRAP_RESAMPLES = 4000
BOOTSTRAP_SEED = 13


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def describe(rows: Sequence[Mapping[str, Any]], metric: str) -> dict[str, Any]:
    """mean, median, p5, p95 (linear interpolation), worst (the largest) and its scenario file,
    over the rows' finite values of ``metric``; ``non_finite``: rows without one."""
    pairs = [(float(r[metric]), str(r["scenario_file"])) for r in rows if _finite(r.get(metric))]
    out: dict[str, Any] = {"mean": None, "median": None, "p5": None, "p95": None, "worst": None,
                           "worst_scenario": None, "non_finite": len(rows) - len(pairs)}
    if pairs:
        values = np.array([v for v, _ in pairs])
        worst = int(np.argmax(values))
        out.update(mean=float(values.mean()), median=float(np.median(values)),
                   p5=float(np.percentile(values, 5)), p95=float(np.percentile(values, 95)),
                   worst=float(values[worst]), worst_scenario=pairs[worst][1])
    return out


def bootstrap_mean(differences: np.ndarray, *, resamples: int = BOOTSTRAP_RESAMPLES,
                   seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """The 95 % bootstrap interval of the mean of ``differences`` (one per scenario):
    ``scipy.stats.bootstrap``, bias-corrected and accelerated (BCa), ``resamples`` resamples
    drawn from a generator seeded ``seed``. Differences that are all equal (one scenario, or a
    cell paired with itself) have no spread: the interval is that value."""
    from scipy.stats import bootstrap

    values = np.asarray(differences, dtype=float)
    if values.size < 2 or float(np.ptp(values)) == 0.0:
        mean = float(values.mean())
        return mean, mean
    result = bootstrap((values,), np.mean, n_resamples=resamples, confidence_level=0.95, method="BCa",
                       vectorized=True, rng=np.random.default_rng(seed))
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


def paired_difference(these: Mapping[str, float], baseline: Mapping[str, float]) -> dict[str, Any]:
    """mean(this − baseline) over the scenario files both have a finite value for, with its
    95 % bootstrap interval (paired: the scenarios are resampled, not the two sides apart)."""
    common = sorted(set(these) & set(baseline))
    out: dict[str, Any] = {"mean_difference": None, "ci95_low": None, "ci95_high": None, "n": len(common)}
    if common:
        differences = np.array([these[f] - baseline[f] for f in common])
        low, high = bootstrap_mean(differences)
        out.update(mean_difference=float(differences.mean()), ci95_low=low, ci95_high=high)
    return out


def _values(rows: Sequence[Mapping[str, Any]], metric: str) -> dict[str, float]:
    return {str(r["scenario_file"]): float(r[metric]) for r in rows if _finite(r.get(metric))}


def summarise(rows: Sequence[Mapping[str, Any]], controllers: Sequence[str] = (),
              order: Mapping[str, Sequence[str]] | None = None,
              reference_gains: str | None = None) -> list[dict[str, Any]]:
    """One object per cell: its five names, ``n`` (ok rows), ``failed``, an object per
    SUMMARY_METRICS entry, ``paired_vs_ndo`` (stop_ratio, this cell minus the reference NDO:
    ``ndo`` at ``reference_gains`` — default the first NDO preset in ``order["gains"]``, else in
    the rows — with information ``ecu`` and the same slip_target and sensors; None without its
    rows; it names the reference) and ``paired_slip_mae_vs_ndo`` (the same for slip_mae). Cells
    in the order of ``controllers`` and of ``order``'s lists (by column), then of first appearance."""
    groups: dict[tuple[Any, ...], list[Mapping[str, Any]]] = {}
    for row in rows:
        groups.setdefault(tuple(row[k] for k in CELL_COLUMNS), []).append(row)
    lists = {"controller": list(controllers), **{k: list(v) for k, v in (order or {}).items()}}
    seen = {key: i for i, key in enumerate(groups)}

    def rank(key: tuple[Any, ...]) -> tuple[int, ...]:
        names = [lists.get(column, []) for column in CELL_COLUMNS]
        return (*(n.index(v) if v in n else len(n) for n, v in zip(names, key, strict=True)), seen[key])

    keys = sorted(groups, key=rank)
    ok = {k: [r for r in groups[k] if r.get("status") == "ok"] for k in keys}
    if reference_gains is None:
        ndo_gains = [k[1] for k in keys if k[0] == BASELINE]
        reference_gains = ndo_gains[0] if ndo_gains else "tuned"
    out = []
    for key in keys:
        cell: dict[str, Any] = dict(zip(CELL_COLUMNS, key, strict=True))
        cell["n"] = len(ok[key])
        cell["failed"] = len(groups[key]) - len(ok[key])
        for metric in SUMMARY_METRICS:
            cell[metric] = describe(ok[key], metric)
        baseline = ok.get((BASELINE, reference_gains, key[2], key[3], "ecu"))
        for metric, name in zip(PAIRED_METRICS, ("paired_vs_ndo", "paired_slip_mae_vs_ndo"), strict=True):
            paired = (paired_difference(_values(ok[key], metric), _values(baseline, metric))
                      if baseline is not None else None)
            if paired is not None:
                paired["reference"] = f"{BASELINE}:{reference_gains}"
            cell[name] = paired
        out.append(cell)
    return out


def worst_cases(rows: Sequence[Mapping[str, Any]], count: int = 12) -> list[Mapping[str, Any]]:
    """The ok rows with the largest stop_ratio, those that did not stop first."""
    ok = [r for r in rows if r.get("status") == "ok"]
    return sorted(ok, key=lambda r: -(float(r["stop_ratio"]) if _finite(r.get("stop_ratio")) else math.inf))[:count]
