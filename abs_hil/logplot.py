"""Reading a rig log back: python-can's reader (BLF, ASC, candump .log by extension),
decoded with the DBC through cantools, into columns for the plot and for checks.

A log of the production sensor preset has ProductionSensors instead of PlantSensors:
its frames are the time base, the wheel speed is read from the tone-wheel edges
(``wheel_speed_from_edges``), the pressure is the sensor's reading, and the vehicle
speed, which no frame carries, is Φ·ω/(1 − λ) with the truth's slip λ (PlantTruth,
while λ < 0.5)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, cast

import can
import numpy as np

from abs_common.codec import default_codec
from abs_common.params import NOMINAL

# Signals the Figures 4–8 panels need, by message.
_WANTED = {
    "PlantSensors": ("wheel_speed", "chamber_pressure", "vehicle_speed"),
    "ProductionSensors": ("wheel_edge_count", "wheel_edge_age", "brake_pressure", "longitudinal_acceleration"),
    "ValveCommand": ("inlet_valve_duty", "outlet_valve_duty", "ecu_mode"),
    "SlipTarget": ("slip_target",),
    "EcuStatus1": ("z1", "z2", "d1_estimate", "d2_estimate"),
    "EcuStatus2": ("theta_norm",),
    "PlantTruth": ("slip", "friction", "wheel_cylinder_pressure", "vehicle_distance"),
}


def decode_log(path: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """Per message name: its timestamps ("timestamp") and each signal, as arrays.

    Decoding uses cantools (the reference path): this is analysis, not the hot loop.
    Frames the DBC does not know are counted under "unknown".
    """
    db = default_codec().database
    columns: dict[str, dict[str, list[float]]] = {}
    unknown = 0
    with can.LogReader(str(path)) as reader:
        for msg in reader:
            try:
                message = db.get_message_by_frame_id(msg.arbitration_id)
                # numbers (decode_choices=False), by name (no container messages in the DBC)
                values = cast("dict[str, float]",
                              message.decode(bytes(msg.data), decode_choices=False, scaling=True))
            except (KeyError, ValueError, Exception):  # unknown IDs, bad lengths
                unknown += 1
                continue
            table = columns.setdefault(message.name, {"timestamp": []})
            table["timestamp"].append(msg.timestamp)
            for name, value in values.items():
                table.setdefault(name, []).append(float(value))
    out = {name: {k: np.asarray(v, dtype=float) for k, v in table.items()} for name, table in columns.items()}
    out["unknown"] = {"count": np.array([unknown])}
    return out


def _on(t_src: np.ndarray, y: np.ndarray, t: np.ndarray) -> np.ndarray:
    if t_src.size == 0:
        return np.full(t.shape, np.nan)
    return np.interp(t, t_src, y)


def wheel_speed_from_edges(time: np.ndarray, count: np.ndarray, age: np.ndarray, *, wheel_teeth: int = 48,
                           window: int = 4, age_max: float | None = None) -> np.ndarray:
    """ω (rad/s) at each sample from a capture unit's edge count (wrapping modulo 256) and
    edge age: each sample with new edges dates its newest edge at time − age; ω is the
    edges over the time between dated edges ``window`` dated edges apart (2π/N per edge),
    held between them; 0 before two; NaN-free. For plots (the ECU has its own estimator)."""
    time = np.asarray(time, dtype=float)
    count = np.asarray(count, dtype=float).astype(np.int64)
    age = np.asarray(age, dtype=float)
    new = np.concatenate(([0], np.mod(np.diff(count), 256)))
    if age_max is not None:
        new[age >= age_max] = 0
    cumulative = np.cumsum(new)
    dated = np.nonzero(new > 0)[0]
    out = np.zeros(time.shape)
    if dated.size < 2:
        return out
    t_edge = time[dated] - age[dated]
    c_edge = cumulative[dated]
    k = min(window, dated.size - 1)
    speed = (c_edge[k:] - c_edge[:-k]) * (2.0 * np.pi / wheel_teeth) / np.maximum(t_edge[k:] - t_edge[:-k], 1e-9)
    index = np.searchsorted(dated[k:], np.arange(time.size), side="right") - 1
    valid = index >= 0
    out[valid] = speed[index[valid]]
    return out


def columns_from_log(path: str | Path, *, dt: float | None = None, wheel_teeth: int = 48) -> dict[str, Any]:
    """Columns named as the offline trace (abs_hil.sim.TRACE_COLUMNS) on the time base
    of the sensor frames, time 0 at the first sensor frame.

    ``dt``: for a lockstep log, whose timestamps are wall time at whatever speed the
    run went, put the k-th sensor frame at k·dt (simulated time) instead. ``wheel_teeth``:
    the tone wheel's, for a production log.
    """
    log = decode_log(path)
    name = "PlantSensors" if "PlantSensors" in log else "ProductionSensors"
    sensors = log.get(name)
    if sensors is None or sensors["timestamp"].size == 0:
        raise ValueError(f"{path}: no PlantSensors or ProductionSensors frames in the log")
    counter = sensors.get(f"{name}_Counter")
    if counter is not None and counter.size > 1:
        # A re-sent frame (the same alive counter again: the lockstep plant asking once
        # more) carries the same step: keep the first of each run.
        keep = np.concatenate(([True], np.diff(counter) != 0))
        sensors = {k: v[keep] for k, v in sensors.items()}
    t_abs = sensors["timestamp"]
    t0 = t_abs[0]
    cols: dict[str, Any] = {"time": t_abs - t0 if dt is None else np.arange(t_abs.size) * dt}
    if name == "PlantSensors":
        for signal in ("wheel_speed", "chamber_pressure", "vehicle_speed"):
            cols[signal] = sensors[signal]
    else:
        codec = default_codec()
        cols["wheel_speed"] = wheel_speed_from_edges(
            cols["time"], sensors["wheel_edge_count"], sensors["wheel_edge_age"], wheel_teeth=wheel_teeth,
            age_max=codec.signal_range(name, "wheel_edge_age")[1])
        cols["chamber_pressure"] = sensors["brake_pressure"]
        cols["longitudinal_acceleration"] = sensors["longitudinal_acceleration"]
    for message, signals in _WANTED.items():
        if message in ("PlantSensors", "ProductionSensors") or message not in log:
            continue
        table = log[message]
        for signal in signals:
            target = {"vehicle_distance": "distance", "ecu_mode": "mode"}.get(signal, signal)
            cols[target] = _on(table["timestamp"], table[signal], t_abs)
    radius = NOMINAL.wheel_radius
    if "vehicle_speed" not in cols and "slip" in cols:
        slip = np.asarray(cols["slip"], dtype=float)
        with np.errstate(invalid="ignore", divide="ignore"):
            cols["vehicle_speed"] = np.where(slip < 0.5, radius * cols["wheel_speed"] / (1.0 - slip), np.nan)
    if "slip_target" in cols and "vehicle_speed" in cols:
        cols["wheel_speed_target"] = (1.0 - cols["slip_target"]) * cols["vehicle_speed"] / radius
    return cols


def plot_log(path: str | Path, out: str | Path, *, title: str = "", dt: float | None = None,
             surface_changes: tuple[float, ...] = (), wheel_teeth: int = 48, start: float = 0.0) -> Path:
    """The Figures 4–8 panels drawn from a rig log (``dt``, ``wheel_teeth``: see
    columns_from_log). ``start``: the first frame's time on the stop's clock (−onset after a
    lead-in), so the panels' time axis is the offline plot's."""
    from .plot import plot_run

    columns = columns_from_log(path, dt=dt, wheel_teeth=wheel_teeth)
    columns["time"] = columns["time"] + start
    return plot_run(columns, out, title=title or f"{Path(path).name}", surface_changes=surface_changes)
