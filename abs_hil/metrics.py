"""Metrics of a stop, computed the same way for the offline sim and the rig (from the
plant's trace): one implementation.

After a free-rolling lead-in (``[brake] onset_s``) the trace's time is on the stop's
clock, negative before the brake onset; every metric counts from the onset (t = 0):
the slip error and wheel lock over the rows from it, the stop time from it, the stop
distance from where the vehicle was at it."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from plant_sim.model import ONSET_TOLERANCE

LOCK_SPEED = 15.0 / 3.6          # m/s: wheel lock counts only above 15 km/h (R13-H)
LOCK_SLIP = 0.9                  # slip above which the wheel counts as locked
SETTLE_WINDOW = 0.05             # s excluded after each surface change for slip_mae_settled


@dataclass(frozen=True, slots=True)
class StopMetrics:
    """slip_mae: mean |λ − λ_opt| over the stop from the brake onset (λ_opt of the true surface).
    slip_mae_settled: the same without the 50 ms after each surface change.
    max_slip: the largest slip. stop_time_s / stop_distance_m: when and where the
    vehicle fell below the stop speed, from the brake onset (NaN if it did not within the duration).
    wheel_lock_s: time with v > 15 km/h and slip > 0.9. longest_lock_s: the longest
    such episode. wall_time_s and realtime_factor: simulated time / wall time.
    """

    slip_mae: float
    slip_mae_settled: float
    max_slip: float
    stop_time_s: float
    stop_distance_m: float
    wheel_lock_s: float
    longest_lock_s: float
    vehicle_stopped: bool
    steps: int
    wall_time_s: float
    realtime_factor: float

    def as_dict(self) -> dict[str, float | int | bool | None]:
        out: dict[str, float | int | bool | None] = {}
        for name in self.__slots__:
            value = getattr(self, name)
            out[name] = None if isinstance(value, float) and math.isnan(value) else value
        return out


def braking_rows(time: np.ndarray) -> np.ndarray:
    """The rows of a trace from the brake onset on (t ≥ 0 on the stop's clock)."""
    return np.asarray(time, dtype=float) > -ONSET_TOLERANCE


def stop_metrics(time: np.ndarray, slip: np.ndarray, slip_target: np.ndarray, vehicle_speed: np.ndarray,
                 distance: np.ndarray, *, dt: float, stop_speed: float, surface_changes: Sequence[float],
                 final_time: float, final_distance: float, final_speed: float,
                 wall_time_s: float = math.nan) -> StopMetrics:
    """Metrics from per-step samples taken while the ABS ran (v ≥ stop_speed).

    ``final_*`` describe the plant after the last step (where the run ended). Rows before
    the brake onset (t < 0) are left out; ``steps`` counts them all.
    """
    time = np.asarray(time, dtype=float)
    slip = np.asarray(slip, dtype=float)
    slip_target = np.asarray(slip_target, dtype=float)
    vehicle_speed = np.asarray(vehicle_speed, dtype=float)
    steps = int(time.size)
    sim_time = final_time
    onset_distance = None
    braking = braking_rows(time)
    if not braking.all():
        onset_distance = float(np.asarray(distance, dtype=float)[braking][0]) if braking.any() else final_distance
        sim_time = final_time - float(time[0])
        time, slip, slip_target, vehicle_speed = time[braking], slip[braking], slip_target[braking], \
            vehicle_speed[braking]
    error = np.abs(slip - slip_target)
    settled = np.ones(time.shape, dtype=bool)
    for change in surface_changes:
        settled &= ~((time >= change) & (time < change + SETTLE_WINDOW))
    locked = (np.asarray(vehicle_speed) > LOCK_SPEED) & (slip > LOCK_SLIP)
    longest = 0
    run = 0
    for flag in locked:
        run = run + 1 if flag else 0
        longest = max(longest, run)
    stopped = final_speed < stop_speed
    stop_distance = final_distance if onset_distance is None else final_distance - onset_distance
    return StopMetrics(
        slip_mae=float(error.mean()) if error.size else math.nan,
        slip_mae_settled=float(error[settled].mean()) if settled.any() else math.nan,
        max_slip=float(slip.max()) if slip.size else math.nan,
        stop_time_s=float(final_time) if stopped else math.nan,
        stop_distance_m=float(stop_distance) if stopped else math.nan,
        wheel_lock_s=float(locked.sum() * dt),
        longest_lock_s=float(longest * dt),
        vehicle_stopped=bool(stopped),
        steps=steps,
        wall_time_s=float(wall_time_s),
        realtime_factor=float(sim_time / wall_time_s) if wall_time_s and wall_time_s > 0 else math.nan,
    )
