"""What both worker processes of ``abs-hil timing`` share: the recorders that
write into preallocated ``array('d')`` columns, the wall-to-monotonic clock
offset, the real-time settings they apply, and the ``.npz`` they leave behind.

Nothing here imports numpy at module level: the ECU process imports it only in
``save_columns``, after its measurement (and its peak-RSS reading) is over.
"""

from __future__ import annotations

import math
import time
from array import array
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

#: The ECU's per-step columns (s, CLOCK_MONOTONIC), in the order of the .npz.
STEP_COLUMNS = ("scheduled", "woke", "read_end", "update_end", "write_end", "valve_sent", "sensor_rx",
                "sensor_bus")


def column(n: int) -> array[float]:
    """``n`` NaNs, preallocated (nothing allocated per step afterwards)."""
    return array("d", [math.nan]) * n


def wall_offset() -> float:
    """time.time() − time.monotonic(), from the tightest of a few samples (bus
    timestamps are on the wall clock, ours on the monotonic one)."""
    best, offset = math.inf, 0.0
    for _ in range(20):
        a = time.monotonic()
        w = time.time()
        b = time.monotonic()
        if b - a < best:
            best, offset = b - a, w - (a + b) / 2
    return offset


def bus_to_monotonic(timestamp: float, offset: float) -> float:
    """A python-can bus timestamp (wall clock) on the monotonic clock; NaN where the
    bus gave none (0 or a time that is not a wall-clock one)."""
    return timestamp - offset if timestamp > 1e9 else math.nan


class StepColumns:
    """``ecu.node.StepRecorder``: each control step's timestamps into columns sized
    once (``capacity`` steps; later steps are counted in ``dropped``, not stored).

    ``valve_sent``: when the ValveCommand went out, before the status frames that
    share the step's write. The node keeps sensor frame received → command sent in
    ``sensor_to_command`` (the newest last); pass that deque as ``sent_after_rx`` and a
    step that answers a fresh frame gets ``sensor_rx + sent_after_rx[-1]``, the
    clock the node read right after the send. A step without a fresh frame has none
    (NaN), as it has no sensor-to-actuator latency.
    """

    __slots__ = ("capacity", "n", "dropped", "_cols", "_sent_after_rx")

    def __init__(self, capacity: int, sent_after_rx: Sequence[float]) -> None:
        self.capacity = capacity
        self.n = 0
        self.dropped = 0
        self._cols = tuple(column(capacity) for _ in STEP_COLUMNS)
        self._sent_after_rx = sent_after_rx

    def step(self, scheduled: float, woke: float, read_end: float, update_end: float, write_end: float,
             sensor_rx: float, sensor_bus: float) -> None:
        k = self.n
        if k >= self.capacity:
            self.dropped += 1
            return
        c_sched, c_woke, c_read, c_update, c_write, c_valve, c_rx, c_bus = self._cols
        c_sched[k] = scheduled
        c_woke[k] = woke
        c_read[k] = read_end
        c_update[k] = update_end
        c_write[k] = write_end
        if sensor_rx == sensor_rx:                  # not NaN: the step answered a fresh frame
            c_valve[k] = sensor_rx + self._sent_after_rx[-1]
            c_rx[k] = sensor_rx
            c_bus[k] = sensor_bus
        self.n = k + 1

    def rx_times(self) -> list[float]:
        """The receive times of the fresh sensor frames recorded (phase alignment)."""
        return [t for t in self._cols[STEP_COLUMNS.index("sensor_rx")][:self.n] if t == t]

    def columns(self, offset: float) -> dict[str, array[float]]:
        """The recorded steps, by column; ``sensor_bus`` moved from the bus's wall clock
        to the monotonic one with ``offset`` (``wall_offset()``)."""
        out = {name: col[:self.n] for name, col in zip(STEP_COLUMNS, self._cols, strict=True)}
        out["sensor_bus"] = array("d", (bus_to_monotonic(t, offset) for t in out["sensor_bus"]))
        return out


class RoundTrips:
    """The peer's record: when it sent each PlantSensors counter (``sent``) and, for
    the ValveCommand that echoes it, the bus timestamp minus that (``round_trip``)
    and when the peer took it (``rx``); preallocated ``capacity`` answers."""

    def __init__(self, capacity: int, codec: Any, offset: float) -> None:
        self.capacity = capacity
        self.codec = codec
        self.offset = offset
        self.n = 0
        self._sent_at = [math.nan] * codec.counter_modulus("PlantSensors")
        self._valve_length = codec.frame_spec("ValveCommand").length   # fd-secoc: the authentic PDU
        self._cols = {name: column(capacity) for name in ("sent", "round_trip", "rx")}

    def sent(self, counter: int, now: float) -> None:
        self._sent_at[counter] = now

    def answer(self, msg: Any, rx: float) -> None:
        """A ValveCommand arrived: pair it with the send of the counter it echoes."""
        try:
            decoded = self.codec.decode(msg.arbitration_id, bytes(msg.data[:self._valve_length]))
            echo = int(decoded.values["sensor_counter_echo"])
            sent = self._sent_at[echo]
        except Exception:  # not ours to judge here: the ECU's health counts it
            return
        if sent != sent:
            return
        self._sent_at[echo] = math.nan
        n = self.n
        if n < self.capacity:
            cols = self._cols
            cols["sent"][n] = sent
            cols["round_trip"][n] = bus_to_monotonic(msg.timestamp, self.offset) - sent
            cols["rx"][n] = rx
            self.n = n + 1

    def columns(self) -> dict[str, array[float]]:
        return {name: col[:self.n] for name, col in self._cols.items()}


def rt_kwargs(cfg: Mapping[str, Any], cpu: int | None, priority_below: int = 0) -> dict[str, Any]:
    """``abs_common.rt.apply_realtime``'s arguments from a worker's settings; the
    priority ``priority_below`` levels under the one asked for (the peer: 1)."""
    priority = cfg.get("priority") if cfg.get("sched") else None
    if priority is not None:
        priority = max(1, int(priority) - priority_below)
    return {"sched": cfg.get("sched"), "priority": priority, "cpu": cpu,
            "timer_slack_ns": cfg.get("timer_slack_ns") or None, "lock_memory": cfg.get("lock_memory", True),
            "freeze_gc": cfg.get("freeze_gc", True)}


def save_columns(path: str | Path, columns: Mapping[str, array[float]]) -> None:
    """``numpy.savez`` of ``array('d')`` columns. Imports numpy: in the ECU process,
    call it only after the measurement."""
    import numpy as np

    arrays: dict[str, Any] = {name: np.frombuffer(values, dtype=np.float64) for name, values in columns.items()}
    np.savez(path, **arrays)
