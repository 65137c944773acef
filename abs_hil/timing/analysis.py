"""The analysis of ``abs-hil timing``: the raw samples of both processes (s, on
CLOCK_MONOTONIC) → the report's measures (µs) and counts. docs/timing.md says
what each one means under each trigger.
"""

from __future__ import annotations

import math
from typing import Any

from .stats import summarize


def analyse(ecu: dict[str, Any], meta: dict[str, Any], peer: dict[str, Any], peer_meta: dict[str, Any], *,
            rate: float, trigger: str, settings: dict[str, Any]) -> dict[str, Any]:
    """The report from the raw samples (s) of both processes: ``ecu`` (the columns of
    ``record.STEP_COLUMNS``) and ``meta`` (``ecu_worker.run``'s), ``peer`` (``sent``,
    ``round_trip``, ``rx``) and ``peer_meta``. The samples themselves stay under
    ``_samples`` (µs) for the plots; they are not part of the JSON."""
    import numpy as np

    us = 1e6
    woke, sched = ecu["woke"], ecu["scheduled"]
    valve, rx, bus_ts = ecu["valve_sent"], ecu["sensor_rx"], ecu["sensor_bus"]
    compute = (ecu["write_end"] - woke) * us
    samples: dict[str, Any] = {
        "compute_us": compute,
        "read_us": (ecu["read_end"] - woke) * us,
        "update_us": (ecu["update_end"] - ecu["read_end"]) * us,
        "write_us": (ecu["write_end"] - ecu["update_end"]) * us,
        "period_us": np.diff(woke) * us,
    }
    if trigger == "timer":
        samples["wakeup_lateness_us"] = (woke - sched) * us
        # The frame's arrival: its bus timestamp where the bus gives one, else the ECU's drain.
        arrival = np.where(np.isfinite(bus_ts), bus_ts, rx)
        samples["sensor_age_us"] = (woke - arrival) * us
        samples["sensor_to_actuator_us"] = (valve - arrival) * us
        samples["sensor_to_actuator_ecu_only_us"] = (valve - rx) * us
        fresh_ratio = float(np.isfinite(rx).mean()) if rx.size else float("nan")
    else:
        samples["wakeup_lateness_us"] = (woke - bus_ts) * us      # delivery latency
        samples["bus_to_ecu_us"] = samples["wakeup_lateness_us"]
        samples["sensor_to_actuator_us"] = (valve - rx) * us
        fresh_ratio = 1.0
    window = meta.get("window") or [-math.inf, math.inf]
    if peer.get("sent") is not None and len(peer["sent"]):
        inside = (peer["sent"] >= window[0]) & (peer["sent"] <= window[1])
        rtt = peer["round_trip"][inside] * us
        # A valve frame answering a counter the peer has reused since (> 16 periods late)
        # pairs with the wrong send and comes out negative: not a round trip.
        aliased = rtt < 0
        samples["round_trip_us"] = np.where(aliased, np.nan, rtt)
        round_trip_aliased = int(aliased.sum())
    else:
        round_trip_aliased = 0
    report: dict[str, Any] = {
        "ticks": int(meta.get("ticks", len(woke))),
        "expected_ticks": round(rate * settings["seconds"]),
        "missed_deadlines": int(meta.get("missed_deadlines", 0)),
        "overruns": int(meta.get("overruns", 0)),
        "dropped_steps": int(meta.get("dropped", 0)),
        "fresh_sensor_ratio": fresh_ratio,
        "round_trip_aliased": round_trip_aliased,
        "peer_missed_deadlines": peer_meta.get("missed_deadlines"),
    }
    for key, values in samples.items():
        report[key] = summarize(values)
    report["settings"] = settings
    report["settings_applied"] = [f"ecu: {s}" for s in meta.get("settings_applied", [])] + \
        [f"peer: {s}" for s in peer_meta.get("settings_applied", [])]
    report["settings_refused"] = [f"ecu: {s}" for s in meta.get("settings_refused", [])] + \
        [f"peer: {s}" for s in peer_meta.get("settings_refused", [])]
    report["phase"] = meta.get("phase")
    spawned = meta.get("spawned")
    for key, event in (("startup_imports_s", "imported"), ("startup_ready_s", "ready"),
                       ("startup_to_first_valve_s", "first_valve")):
        report[key] = meta[event] - spawned if spawned is not None and meta.get(event) is not None else None
    report["ecu_peak_rss_mb"] = meta.get("peak_rss_mb")
    # Read in the ECU process before it imported numpy to write its samples.
    report["ecu_imported_numpy"] = meta.get("modules_numpy")
    report["ecu_imported_matplotlib"] = meta.get("modules_matplotlib")
    report["ecu_node"] = meta.get("node")
    report["_samples"] = samples
    return report
