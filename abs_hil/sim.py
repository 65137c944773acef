"""The closed loop without a bus: plant and controller stepped in one process,
faster than real time. The rig's lockstep clock reproduces it exactly.

The ECU is given the plant's sensor preset's reading (``plant_sim.sensors``): the exact
SensorReading (``ideal``) or the ProductionReading its core's measurement pipeline turns
into the controllers' input (``production``, ``ecu.estimation``). The trace holds the truth (ω, v,
x2, …) and what the ECU measured (``ecu_*``); after a lead-in its time is on the stop's
clock (negative before the brake onset) and the metrics count from the onset."""

from __future__ import annotations

import csv
import math
import time as _time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from abs_common.frames import SensorReading, SlipTargetHint, ValveCommand
from ecu.base import Controller
from ecu.core import EcuCore
from plant_sim.bench import HintSender
from plant_sim.model import Plant, Reading
from plant_sim.scenario import Scenario
from plant_sim.settings import build_plant

from .metrics import StopMetrics, stop_metrics

# One row per control step; the names are the CSV header and the Trace's fields.
TRACE_COLUMNS = (
    "time", "wheel_speed", "vehicle_speed", "chamber_pressure", "wheel_cylinder_pressure",
    "slip", "slip_target", "friction", "surface_code", "distance",
    "inlet_valve_duty", "outlet_valve_duty", "mode",
    "wheel_speed_target", "pressure_command", "z1", "z2", "d1_estimate", "d2_estimate", "theta_norm",
    "ecu_wheel_speed", "ecu_chamber_pressure", "ecu_vehicle_speed",
)
"""``wheel_speed``, ``vehicle_speed``, ``chamber_pressure``: the plant's truth. ``ecu_*``: what
the ECU's controller was given (the reading as the bus carries it, or the production
stand-in's estimates)."""


@dataclass
class Trace:
    """Per-step samples of a run (numpy arrays, one per TRACE_COLUMNS entry) and θ̂."""

    columns: dict[str, np.ndarray]
    theta: np.ndarray

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def write_csv(self, path: str | Path) -> None:
        with open(path, "w", newline="") as fh:
            writer = csv.writer(fh)
            theta_names = [f"theta_{i}" for i in range(self.theta.shape[1])] if self.theta.size else []
            writer.writerow([*TRACE_COLUMNS, *theta_names])
            stacked = np.column_stack([self.columns[c] for c in TRACE_COLUMNS] +
                                      ([self.theta] if self.theta.size else []))
            for row in stacked:
                writer.writerow([f"{x:.9g}" for x in row])


@dataclass
class RunResult:
    scenario: Scenario
    controller: str
    dt: float
    trace: Trace
    metrics: StopMetrics
    extra: dict = field(default_factory=dict)


class TraceRecorder:
    """Collects one row per step; cheap enough for the hot loop (one tuple a step)."""

    def __init__(self) -> None:
        self._rows: list[tuple] = []
        self._theta: list[tuple[float, ...]] = []

    def record(self, t: float, state: Sequence[float], truth, slip_target: float, command: ValveCommand,
               controller: Controller | EcuCore, measured: SensorReading | None) -> None:
        """One row: ``state`` the plant's (ω, v, x2, …), ``measured`` what the ECU used (None: nothing)."""
        d = controller.diagnostics()
        nan = math.nan
        m = (nan, nan, nan) if measured is None else (measured.wheel_speed, measured.chamber_pressure,
                                                       measured.vehicle_speed)
        self._rows.append((t, state[0], truth.vehicle_speed, state[2],
                           truth.wheel_cylinder_pressure, truth.slip, slip_target, truth.friction,
                           truth.surface_code, truth.distance, command.inlet_duty, command.outlet_duty,
                           int(command.mode), d.wheel_speed_target, d.pressure_command, d.z1, d.z2,
                           d.d1_estimate, d.d2_estimate, d.theta_norm, *m))
        self._theta.append(d.theta)

    def trace(self) -> Trace:
        if self._rows:
            data = np.array(self._rows, dtype=float)
        else:
            data = np.zeros((0, len(TRACE_COLUMNS)))
        columns = {name: data[:, i] for i, name in enumerate(TRACE_COLUMNS)}
        theta = np.array(self._theta, dtype=float) if self._theta and self._theta[0] else np.zeros((len(self._rows), 0))
        return Trace(columns, theta)


def offline_ecu(scenario: Scenario, dt: float = 1e-3, *, controller: str = "ndo", gains: str = "tuned",
                slip_target: str = "hint", delay_model: str | None = None,
                delay_nominal: float | None = None, information: str = "ecu",
                values: Mapping[str, Any] | None = None) -> EcuCore:
    """The ECU an offline run of ``scenario`` uses: what ``python -m ecu`` builds from the
    same choices (``ecu.config``), told the scenario's delay and stop speed, as the rig
    tells the ECU process. ``delay_model``/``delay_nominal``: the delay the ECU knows
    (``ecu.estimation.delay``; None: the sensor preset's model, the 0.02 s calibration value).
    ``information``: ``ecu`` (what the ECU process receives; the default, as in the ECU
    process) or ``oracle`` (smc, pi, lqr look the true surface's curve up by the hint among
    the table's and the scenario's, ``ecu.registry``); ``values``: parameters changed from
    the preset (the tuning protocol's candidates, ``ecu.registry.controller_params``).

    Raises:
        ConfigError: an unknown controller, gain preset, slip-target mode, delay model,
            information or key, or a bad dt.
    """
    from ecu.config import build_core, ecu_config
    from ecu.registry import make_controller

    settings = {"dt": dt, "clock": "lockstep", "stop_speed": scenario.stop_speed, "delay": scenario.plant.delay,
                "controller": controller, "gains": gains, "slip_target": slip_target, "delay_model": delay_model,
                **ecu_sensor_settings(scenario)}
    if delay_nominal is not None:
        settings["delay_nominal"] = delay_nominal
    config = ecu_config(settings)
    surfaces = [change.surface for change in scenario.plant.surfaces] if information == "oracle" else []
    return build_core(config, make_controller(controller, gains=gains, delay=config.known_delay,
                                              information=information, values=values, surfaces=surfaces))


def ecu_sensor_settings(scenario: Scenario) -> dict:
    """What the ECU is told about the scenario's sensors (EcuConfig's ``sensors`` and
    ``wheel_teeth``): the preset and the tone wheel's tooth count, as a production ECU's
    configuration knows them; nothing of the sensors' errors."""
    sensors = scenario.plant.sensors
    return {"sensors": sensors.preset, "wheel_teeth": sensors.wheel_teeth}


def scenario_core(controller: Controller, scenario: Scenario) -> EcuCore:
    """A bare controller in the pure ECU core the scenario needs, as ``offline_ecu`` builds it
    (``ecu.config.build_core``: the online slip-target estimator, and for the production
    preset the measurement pipeline with the scenario's tone wheel) around ``controller``,
    which keeps the delay its caller gave it."""
    from ecu.config import build_core, ecu_config

    return build_core(ecu_config({"stop_speed": scenario.stop_speed, "delay": scenario.plant.delay,
                                  **ecu_sensor_settings(scenario)}), controller)


def bus_quantisers(codec) -> dict:
    """run_offline keyword arguments that make it see what the bus does: the DBC's
    resolution on sensors, slip target and commands, and the hint's cycle."""
    return {
        "quantise_reading": codec.quantise,
        "quantise_command": codec.quantise,
        "quantise_slip_target": lambda value: codec.quantise(SlipTargetHint(value)).slip_target,
        "hint_cycle": codec.cycle_time("SlipTarget"),
    }


def run_offline(scenario: Scenario, ecu: EcuCore | Controller, dt: float = 1e-3, *,
                quantise_reading: Callable[[Reading], Reading] | None = None,
                quantise_command: Callable[[ValveCommand], ValveCommand] | None = None,
                quantise_slip_target: Callable[[float], float] | None = None,
                plant: Plant | None = None, hint_cycle: float | None = None, record: str = "full") -> RunResult:
    """Run one stop: at each step the ECU's pure core (``ecu.core.EcuCore``, the one the
    ECU process runs; a bare controller is wrapped in one) sees the plant's sensors and
    the bench's slip target (the true surface's λ_opt), and its command is held for dt.

    ``plant`` defaults to the scenario's (``plant_sim.settings.build_plant``). ``hint_cycle``
    (s): the bench's SlipTarget frames go out at that cycle and on change
    (plant_sim.bench), as on the bus; None hands the ECU the true λ_opt at every step.
    ``quantise_*`` reproduce what the bus does to values (DBC factor and range), so a
    lockstep run over the bus gives exactly these metrics.

    The run ends when the vehicle speed falls below ``scenario.stop_speed`` or at
    ``scenario.duration`` after the brake onset.

    ``record``: ``"full"`` records every column of ``TRACE_COLUMNS`` (plots, CSV, the
    acceptance tests); ``"metrics"`` only what the metrics need (time, slip, slip target,
    vehicle speed, distance, and the speed the ECU used), a fraction of the bookkeeping, for
    sweeps. The metrics are the same bits either way.
    """
    if record not in ("full", "metrics"):
        raise ValueError(f"record: expected 'full' or 'metrics', but got {record!r}")
    core = ecu if isinstance(ecu, EcuCore) else scenario_core(ecu, scenario)
    plant = build_plant(scenario) if plant is None else plant
    core.reset()
    recorder = TraceRecorder() if record == "full" else None
    lean: list[tuple[float, ...]] = []
    stop_speed = scenario.stop_speed
    steps = scenario.max_steps(dt)
    hints = HintSender(hint_cycle) if hint_cycle is not None else None
    reading = plant.reading()
    nan = math.nan
    last_hint: SlipTargetHint | None = None
    started = _time.perf_counter()
    for _ in range(steps):
        if plant.vehicle_speed < stop_speed:
            break
        surface = plant.surface
        t = plant.time
        if hints is None or hints.due(t, SlipTargetHint(surface.slip_target, surface.code)):
            target = surface.slip_target if quantise_slip_target is None else quantise_slip_target(surface.slip_target)
            if last_hint is None or last_hint.slip_target != target or last_hint.surface_code != surface.code:
                last_hint = SlipTargetHint(target, surface.code)
            core.hint(last_hint)
        seen = reading if quantise_reading is None else quantise_reading(reading)
        command = core.step(seen, dt)
        if quantise_command is not None:
            command = quantise_command(command)
        if recorder is not None:
            recorder.record(t, plant.state, plant.truth(), surface.slip_target, command, core, core.measured)
        else:
            measured = core.measured
            lean.append((*plant.metrics_row(), surface.slip_target,
                         nan if measured is None else measured.vehicle_speed))
        reading = plant.step(command, dt)
    wall = _time.perf_counter() - started
    trace = recorder.trace() if recorder is not None else _lean_trace(lean)
    final = plant.truth()
    metrics = stop_metrics(trace["time"], trace["slip"], trace["slip_target"], trace["vehicle_speed"],
                           trace["distance"], dt=dt, stop_speed=stop_speed,
                           surface_changes=scenario.surface_change_times, final_time=final.time,
                           final_distance=final.distance, final_speed=final.vehicle_speed, wall_time_s=wall)
    return RunResult(scenario, core.name, dt, trace, metrics, extra=vehicle_speed_errors(trace))


_LEAN_COLUMNS = ("time", "slip", "vehicle_speed", "distance", "slip_target", "ecu_vehicle_speed")


def _lean_trace(rows: list[tuple[float, ...]]) -> Trace:
    """The metrics' columns of a lean run (``run_offline(record="metrics")``)."""
    data = np.array(rows, dtype=float) if rows else np.zeros((0, len(_LEAN_COLUMNS)))
    return Trace({name: data[:, i] for i, name in enumerate(_LEAN_COLUMNS)}, np.zeros((len(rows), 0)))


ERROR_SPEED = 5.0
"""m/s: the vehicle speed error counts over the samples above it (the relative error of a
stopping car grows without bound)."""


def vehicle_speed_errors(trace: Trace) -> dict[str, float | None]:
    """``vehicle_speed_error_p95`` and ``_max``: |v̂ − v|/v over the samples from the brake onset
    (t ≥ 0) with v > ``ERROR_SPEED``, v̂ the speed the ECU's controller was given (0 with the
    ideal sensors, whose v is exact); None without such samples."""
    t = trace["time"]
    v = trace["vehicle_speed"]
    estimate = trace["ecu_vehicle_speed"]
    rows = (t >= 0.0) & (v > ERROR_SPEED) & np.isfinite(estimate)
    if not rows.any():
        return {"vehicle_speed_error_p95": None, "vehicle_speed_error_max": None}
    error = np.abs(estimate[rows] - v[rows]) / v[rows]
    return {"vehicle_speed_error_p95": float(np.percentile(error, 95)),
            "vehicle_speed_error_max": float(error.max())}
