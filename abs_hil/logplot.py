"""Reading a rig log back: python-can's reader (BLF, ASC, candump .log by extension),
decoded with the DBC through cantools, into columns for the plot and for checks."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import can
import numpy as np

from abs_common.codec import default_codec

# Signals the Figures 4–8 panels need, by message.
_WANTED = {
    "PlantSensors": ("wheel_speed", "chamber_pressure", "vehicle_speed"),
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
                values = message.decode(msg.data, decode_choices=False, scaling=True)
            except (KeyError, ValueError, Exception):  # noqa: B014  (unknown IDs, bad lengths)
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


def columns_from_log(path: str | Path, *, dt: float | None = None) -> dict[str, Any]:
    """Columns named as the offline trace (abs_hil.sim.TRACE_COLUMNS) on the time base
    of the sensor frames, time 0 at the first sensor frame.

    ``dt``: for a lockstep log, whose timestamps are wall time at whatever speed the
    run went, put the k-th sensor frame at k·dt (simulated time) instead.
    """
    log = decode_log(path)
    sensors = log.get("PlantSensors")
    if sensors is None or sensors["timestamp"].size == 0:
        raise ValueError(f"{path}: no PlantSensors frames in the log")
    counter = sensors.get("PlantSensors_Counter")
    if counter is not None and counter.size > 1:
        # A re-sent frame (the same alive counter again: the lockstep plant asking once
        # more) carries the same step: keep the first of each run.
        keep = np.concatenate(([True], np.diff(counter) != 0))
        sensors = {k: v[keep] for k, v in sensors.items()}
    t_abs = sensors["timestamp"]
    t0 = t_abs[0]
    cols: dict[str, Any] = {"time": t_abs - t0 if dt is None else np.arange(t_abs.size) * dt}
    for name in ("wheel_speed", "chamber_pressure", "vehicle_speed"):
        cols[name] = sensors[name]
    for message, signals in _WANTED.items():
        if message == "PlantSensors" or message not in log:
            continue
        table = log[message]
        for signal in signals:
            target = {"vehicle_distance": "distance", "ecu_mode": "mode"}.get(signal, signal)
            cols[target] = _on(table["timestamp"], table[signal], t_abs)
    if "slip_target" in cols and "vehicle_speed" in cols:
        cols["wheel_speed_target"] = (1.0 - cols["slip_target"]) * cols["vehicle_speed"] / 0.3
    return cols


def plot_log(path: str | Path, out: str | Path, *, title: str = "", dt: float | None = None,
             surface_changes: tuple[float, ...] = ()) -> Path:
    """The Figures 4–8 panels drawn from a rig log (``dt``: see columns_from_log)."""
    from .plot import plot_run

    return plot_run(columns_from_log(path, dt=dt), out, title=title or f"{Path(path).name}",
                    surface_changes=surface_changes)
