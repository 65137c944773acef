"""One cell of a sweep: a (scenario, controller, gain preset, slip-target mode, sensors
preset, information) stop offline, and the row it becomes.

A cell's request is small: the scenario file's TOML text, the names of the cell and the
step. ``compute_cell`` runs it (in the worker's child process, ``abs_hil.sweep.child``)
through the one ECU builder (``abs_hil.sim.offline_ecu``) and the one offline runner;
``make_row`` adds the scenario's friction-peak ideal stop (``abs_hil.acceptance.ideal_stop``,
computed once per scenario by ``ideal_of``), the cell's parameters and its provenance.
"""

from __future__ import annotations

import functools
import math
import time
import tomllib
from dataclasses import dataclass
from typing import Any

from abs_common.errors import ConfigError
from ecu.registry import INFORMATION, preset_digest

KEY_COLUMNS = ("scenario_file", "controller", "gains", "slip_target", "sensors", "information")
"""A row's key: one row per cell (with the family spec's hash, the resume key)."""

METRIC_COLUMNS = ("slip_mae", "slip_mae_settled", "max_slip", "stop_time_s", "stop_distance_m",
                  "wheel_lock_s", "longest_lock_s", "vehicle_stopped", "steps", "run_wall_time_s",
                  "realtime_factor", "ideal_stop_distance_m", "ideal_stop_time_s", "stop_ratio")

SCENARIO_COLUMNS = ("scenario", "index", "initial_speed", "surfaces", "peak_friction_min", "peak_friction_max",
                    "delay_mean", "duration")

ROW_TYPES: dict[str, str] = {
    "scenario_file": "string", "controller": "string", "gains": "string", "slip_target": "string", "sensors": "string",
    "information": "string", "gains_digest": "string", "delay_model": "string", "status": "string",
    "error": "string",
    "slip_mae": "float", "slip_mae_settled": "float", "max_slip": "float", "stop_time_s": "float",
    "stop_distance_m": "float", "wheel_lock_s": "float", "longest_lock_s": "float", "vehicle_stopped": "bool",
    "steps": "int", "run_wall_time_s": "float", "realtime_factor": "float", "ideal_stop_distance_m": "float",
    "ideal_stop_time_s": "float", "stop_ratio": "float",
    "scenario": "string", "index": "int", "initial_speed": "float", "surfaces": "int",
    "peak_friction_min": "float", "peak_friction_max": "float", "delay_mean": "float", "duration": "float",
    "dt": "float", "time_limit_s": "float",
    "family": "string", "spec_hash": "string", "seed": "int", "project_version": "string",
    "project_commit": "string",
    "worker": "string", "cell_wall_time_s": "float", "cell_cpu_time_s": "float",
}
"""Every column of the rows table, in order, with its type (Parquet schema: abs_hil.sweep.rows)."""
ROW_COLUMNS = tuple(ROW_TYPES)


@dataclass(frozen=True, slots=True)
class Cell:
    """The names of one cell; ``scenario_file`` is the drawn scenario's file name, ``gains``
    the controller's preset (``ecu.registry.presets``). ``values``: parameters changed from the
    preset (the tuning protocol's candidates, ``abs_hil.tuning``; not part of the key: a
    tuning run's rows are not journaled)."""

    scenario_file: str
    controller: str
    slip_target: str
    sensors: str
    information: str = "ecu"
    gains: str = "tuned"
    values: tuple[tuple[str, float], ...] = ()

    @property
    def key(self) -> tuple[str, str, str, str, str, str]:
        return (self.scenario_file, self.controller, self.gains, self.slip_target, self.sensors, self.information)

    def as_dict(self) -> dict[str, str]:
        return dict(zip(KEY_COLUMNS, self.key, strict=True))


def cell_request(cell: Cell, scenario_toml: str, dt: float) -> dict[str, Any]:
    """What crosses to the child: the scenario's TOML text, the cell's names and values."""
    return {**cell.as_dict(), "values": dict(cell.values), "scenario_toml": scenario_toml, "dt": dt}


def _scenario(scenario_toml: str) -> Any:
    from plant_sim.scenario import scenario_from_dict

    return scenario_from_dict(tomllib.loads(scenario_toml))


def prepare() -> None:
    """Import what a cell runs (the plant, the offline runner, every controller), so that a
    child process is ready before its first cell's time limit starts."""
    import ecu.baselines
    import ecu.ndo
    import ecu.slip_estimator
    import plant_sim.family
    import plant_sim.settings

    from .. import sim

    del ecu, plant_sim, sim


def compute_cell(request: dict[str, Any]) -> dict[str, Any]:
    """Run one stop; ``{"metrics": {...}, "delay_model": …, "cpu_time_s": …}`` (the delay law
    the ECU was told, the sensor preset's: ``ecu.estimation.delay``; the child's CPU time for
    the cell: with the wall time it shows how much of a core the cell had), or
    ``{"error": "Type: message"}`` if it raised.
    The scenario runs with the cell's sensor preset (``plant_sim.family.with_family_sensors``:
    the scenario's own noise seed; a production run gets the preset's free-rolling lead-in,
    and every metric counts from the brake onset)."""
    started = time.process_time()
    try:
        from abs_common.frames import SENSOR_PRESETS
        from ecu.estimation.delay import default_delay_model

        from ..sim import offline_ecu, run_offline

        if request["sensors"] not in SENSOR_PRESETS:
            raise ValueError(f"sensors preset {request['sensors']!r} is not one of {', '.join(SENSOR_PRESETS)}")
        if request["information"] not in INFORMATION:
            raise ValueError(f"information {request['information']!r} is not one of {', '.join(INFORMATION)}")
        from plant_sim.family import with_family_sensors

        scenario = with_family_sensors(_scenario(request["scenario_toml"]), request["sensors"])
        dt = request["dt"]
        ecu = offline_ecu(scenario, dt, controller=request["controller"], gains=request.get("gains", "tuned"),
                          slip_target=request["slip_target"], information=request["information"],
                          values=request.get("values") or None)
        result = run_offline(scenario, ecu, dt, record="metrics")
        return {"metrics": result.metrics.as_dict(), "delay_model": default_delay_model(request["sensors"]),
                "cpu_time_s": time.process_time() - started}
    except Exception as exc:   # (a cell's failure is its row, whatever it is)
        return {"error": error_text(exc)}


def error_text(exc: BaseException) -> str:
    """One line: the exception's type and its message's first line."""
    message = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {message[0]}" if message else type(exc).__name__


def ideal_of(scenario_toml: str) -> dict[str, float]:
    """The scenario's friction-peak ideal stop (distance, time) and what the rows say of it."""
    from ..acceptance import ideal_stop

    scenario = _scenario(scenario_toml)
    ideal = ideal_stop(scenario)
    surfaces = [change.surface for change in scenario.plant.surfaces]
    return {"ideal_stop_distance_m": ideal.stop_distance_m, "ideal_stop_time_s": ideal.stop_time_s,
            "scenario": scenario.name, "initial_speed": scenario.plant.initial_vehicle_speed,
            "surfaces": len(surfaces), "peak_friction_min": min(s.peak()[1] for s in surfaces),
            "peak_friction_max": max(s.peak()[1] for s in surfaces), "delay_mean": scenario.plant.delay.mean,
            "duration": scenario.duration}


@functools.lru_cache(maxsize=256)
def _digest(controller: str, gains: str, values: tuple[tuple[str, float], ...]) -> str | None:
    """``preset_digest`` once per (controller, preset, values), not once per row; None for
    values the preset does not have (the cell's error says so)."""
    try:
        return preset_digest(controller, gains, dict(values) or None)
    except ConfigError:
        return None


def make_row(cell: Cell, *, outcome: dict[str, Any] | None, ideal: dict[str, Any] | None,
             context: dict[str, Any], worker: str | None = None, wall: float | None = None,
             error: str | None = None) -> dict[str, Any]:
    """The row of a cell: every ROW_COLUMNS key (None where unknown). ``gains_digest``: the
    hash of the preset's values (``ecu.registry.preset_digest``), what ``--resume`` checks.

    ``outcome``: compute_cell's answer. ``ideal``: ideal_of's. ``context``: dt, time_limit_s,
    family, spec_hash, seed, project_version, project_commit and the scenario's index.
    stop_ratio = stop distance / ideal stop distance (None if the vehicle did not stop).
    """
    row: dict[str, Any] = dict.fromkeys(ROW_COLUMNS)
    row.update(cell.as_dict())
    row["gains_digest"] = _digest(cell.controller, cell.gains, cell.values)
    row.update({k: context.get(k) for k in ("dt", "time_limit_s", "family", "spec_hash", "seed",
                                             "project_version", "project_commit", "index")})
    if ideal is not None:
        row.update(ideal)
    if outcome is not None and error is None:
        error = outcome.get("error")
        metrics = outcome.get("metrics") or {}
        for name, value in metrics.items():
            column = "run_wall_time_s" if name == "wall_time_s" else name
            if column in row:
                row[column] = value
        row["cell_cpu_time_s"] = outcome.get("cpu_time_s")
        row["delay_model"] = outcome.get("delay_model")
    distance, ideal_distance = row["stop_distance_m"], row["ideal_stop_distance_m"]
    if error is None and distance is not None and ideal_distance and math.isfinite(distance):
        row["stop_ratio"] = distance / ideal_distance
    row["status"] = "ok" if error is None else "error"
    row["error"] = error
    row["worker"] = worker
    row["cell_wall_time_s"] = wall
    return row
