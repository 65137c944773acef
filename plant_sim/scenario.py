"""Scenario files (TOML): what the road, the car and the disturbances do during one stop.

``load_scenario`` reads and checks one; ``write_scenario`` writes a ``Scenario`` back so
that it loads back equal (``load_scenario(write_scenario(s, path)) == s``; ``source`` is not
compared): a shipped surface by its name alone (it keeps its code), any other with all five
coefficients (code 5, "custom"), the ``[plant]`` overrides by paper symbol. A surface's
curve must give μ(λ) ≥ 0 for every slip λ in [0, 1] (checked on a dense grid).

Times (``at``, the disturbances' sines, the delay) are on the stop's clock: t = 0 is the
brake onset; a lead-in of ``onset_s`` runs before it, from t = −onset_s, on the first
surface. ``initial`` is the state at the run's start (the lead-in's start); ``duration``
bounds the stop after the onset (the run lasts onset_s + duration at most). Stop time,
distance and the slip error count from the onset.

Schema (every key is checked; an error names the file, the key and what was expected)::

    name = "paper"                 # text
    stop_speed = 1.0               # m/s: the run and the ABS end below it (default 1.0)
    duration = 10.0                # s: upper bound of the run

    [initial]
    vehicle_speed = 40.26          # m/s
    wheel_speed = 134.2            # rad/s, optional: default vehicle_speed/Φ (free rolling)
    chamber_pressure = 0.01        # Pa, optional (the paper's x2(0))

    [[surfaces]]                   # one table per change, in time order, the first at 0
    at = 0.0                       # s
    name = "snow"                  # snow, wet, dry (Table 3), ice; or a custom name with
    # B = 5.0, C = 2.0, D = 0.3, E = 1.0, slip_target = 0.05   (custom surfaces need all five;
    #                                 a known name may override any of them)

    [disturbances]                 # each a list of sines {amplitude, frequency (Hz), phase (rad)}
    d1 = [{amplitude = 10.0, frequency = 3.0, phase = 0.0}]   # rad/s², added to ω'
    d2 = []                                                    # Pa/s, added to x2'

    [delay]                        # T(t) = mean + amplitude·sin(2π·frequency·t), s
    mean = 0.02
    amplitude = 0.005
    frequency = 0.0796

    [plant]                        # overrides of plant parameters by paper symbol:
    k_p = 3.3e-4                   # the plant changes, the controller does not know (mismatch)

    [road]
    grade_percent = 0.0            # %, 100·tan θ, positive uphill (default 0: level)

    [brake]
    onset_s = 0.0                  # s of free rolling before the brake is applied (default: 0 with
                                   # the ideal sensors, 1.0 with the production ones)

    [sensors]                      # what the ECU is given (plant_sim.sensors)
    preset = "ideal"               # ideal (default: exact ω, x2, v) or production; with production
                                   # every parameter may be set: wheel_teeth, tooth_pitch_error,
                                   # edge_timer_us, pressure_adc_bits, pressure_noise_pa,
                                   # pressure_offset_pa, pressure_lag_s, accel_noise, accel_bias,
                                   # accel_lag_s, seed

"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

import argparse

import numpy as np
import tomli_w

from abs_common.errors import ConfigError
from abs_common.params import (NOMINAL, PAPER_DELAY, SURFACES, SYMBOL_TO_FIELD, DelaySchedule, Surface,
                               magic_formula, require_range)
from abs_common.wire import SurfaceCode

from .config import MAX_GRADE_PERCENT, PlantConfig, Sine, SurfaceChange
from .sensors import PRESET_ONSET, SENSOR_PRESETS, SensorsConfig

_TOP_KEYS = {"name", "stop_speed", "duration", "initial", "surfaces", "disturbances", "delay", "plant", "road",
             "brake", "sensors"}
_SURFACE_COEFFS = ("B", "C", "D", "E", "slip_target")
_FRICTION_GRID = np.linspace(0.0, 1.0, 10001)
"""λ where a surface's μ(λ) must be ≥ 0 (steps of 1e-4)."""


@dataclass(frozen=True, slots=True)
class Scenario:
    """A named stop: the plant's configuration plus when the run ends.

    ``source``: the file it was read from (for messages); not part of equality, so a
    scenario equals itself read back from a file ``write_scenario`` wrote.
    """

    name: str
    plant: PlantConfig
    stop_speed: float = 1.0
    duration: float = 10.0
    source: str | None = field(default=None, compare=False)

    @property
    def surface_change_times(self) -> tuple[float, ...]:
        return tuple(change.at for change in self.plant.surfaces[1:])

    def max_steps(self, dt: float) -> int:
        """Steps of ``dt`` in the whole run: the lead-in and ``duration`` after the onset."""
        return math.floor((self.plant.brake_onset + self.duration) / dt + 1e-9)

    @property
    def sensor_preset(self) -> str:
        return self.plant.sensors.preset

    def with_sensors(self, preset: str | None) -> Scenario:
        """This scenario with the sensor preset ``preset`` (None: as it is). A change of preset
        keeps the sensor parameters a production table gave; a production run of a scenario
        without a lead-in (onset 0) gets the production preset's (``PRESET_ONSET``).

        Raises:
            ConfigError: not a preset of SENSOR_PRESETS.
        """
        if preset is None or preset == self.sensor_preset:
            return self
        if preset not in SENSOR_PRESETS:
            raise ConfigError("--sensors", f"one of {', '.join(SENSOR_PRESETS)}", preset)
        from dataclasses import replace

        onset = self.plant.brake_onset
        if onset == 0.0:
            onset = PRESET_ONSET[preset]
        plant = replace(self.plant, sensors=replace(self.plant.sensors, preset=preset), brake_onset=onset)
        return replace(self, plant=plant)


def shipped_files(*folder: str) -> dict[str, Path]:
    """The TOML files shipped in the package ``scenarios`` (or its sub-folder ``folder``), by stem."""
    root = resources.files("scenarios").joinpath(*folder)
    return {Path(str(p)).stem: Path(str(p)) for p in root.iterdir() if str(p).endswith(".toml")}


def resolve_shipped(path_or_name: str | Path, shipped: Mapping[str, Path], key: str, expected: str, *,
                    exists: Callable[[Path], bool] = Path.exists) -> Path:
    """``path_or_name`` if ``exists`` says so, else the shipped file of that name.

    Raises:
        ConfigError: neither; the message names ``key`` and says ``expected``.
    """
    path = Path(path_or_name)
    if exists(path):
        return path
    if str(path_or_name) in shipped:
        return shipped[str(path_or_name)]
    raise ConfigError(key, expected, str(path_or_name))


def builtin_scenarios() -> dict[str, Path]:
    """The scenarios shipped with the package, by name (``paper`` …)."""
    return shipped_files()


def resolve(path_or_name: str | Path) -> Path:
    """A path to a scenario file, or the name of a shipped one."""
    shipped = builtin_scenarios()
    return resolve_shipped(path_or_name, shipped, "scenario",
                           f"an existing TOML file or one of {', '.join(sorted(shipped))}")


def load_scenario(path_or_name: str | Path) -> Scenario:
    """Read and validate a scenario file.

    Raises:
        ConfigError: the file is missing, a directory, unreadable, not UTF-8, not TOML,
            or a key is wrong; the message names the file, the key and what was expected.
    """
    path = resolve(path_or_name)
    source = str(path)
    if path.is_dir():
        raise ConfigError("(file)", "a scenario file (TOML), not a directory", source=source)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except UnicodeDecodeError as exc:
        raise ConfigError("(file)", f"a UTF-8 text file (TOML): byte {exc.object[exc.start]:#04x} at offset "
                          f"{exc.start} is not UTF-8", source=source) from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("(file)", f"valid TOML ({exc})", source=source) from exc
    except OSError as exc:
        raise ConfigError("(file)", f"a readable file ({exc.strerror})", source=source) from exc
    return scenario_from_dict(data, source=source)


def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    """The scenario as the TOML's tables, such that ``scenario_from_dict`` gives it back.

    Every value is written, defaults too, except ``initial.wheel_speed`` when it is free
    rolling (None) and the ``[plant]`` parameters equal to the nominal ones.

    Raises:
        ConfigError: a surface whose code the schema cannot express (neither its shipped
            code with its shipped coefficients nor the custom code).
    """
    pc = scenario.plant
    for i, change in enumerate(pc.surfaces):
        shipped = SURFACES.get(change.surface.name)
        if change.surface != shipped and change.surface.code != SurfaceCode.CUSTOM:
            raise ConfigError(f"surfaces[{i}].code", f"{SurfaceCode.CUSTOM} (custom) for a surface other than "
                              f"the shipped {', '.join(SURFACES)}: a scenario file cannot give it another code",
                              change.surface.code)
    initial: dict[str, Any] = {"vehicle_speed": pc.initial_vehicle_speed,
                               "chamber_pressure": pc.initial_chamber_pressure}
    if pc.initial_wheel_speed is not None:
        initial["wheel_speed"] = pc.initial_wheel_speed
    data: dict[str, Any] = {
        "name": scenario.name,
        "stop_speed": scenario.stop_speed,
        "duration": scenario.duration,
        "initial": initial,
        "surfaces": [{"at": change.at, **surface_entry(change.surface)} for change in pc.surfaces],
        "disturbances": {key: [{"amplitude": s.amplitude, "frequency": s.frequency, "phase": s.phase}
                               for s in sines] for key, sines in (("d1", pc.d1), ("d2", pc.d2))},
        "delay": {"mean": pc.delay.mean, "amplitude": pc.delay.amplitude, "frequency": pc.delay.frequency},
        "road": {"grade_percent": pc.grade_percent},
        "brake": {"onset_s": pc.brake_onset},
        "sensors": pc.sensors.to_table(),
    }
    symbol = {name: sym for sym, name in SYMBOL_TO_FIELD.items()}
    overrides = {symbol[f.name]: getattr(pc.params, f.name) for f in fields(pc.params)
                 if getattr(pc.params, f.name) != getattr(NOMINAL, f.name)}
    if overrides:
        data["plant"] = overrides
    return data


def surface_entry(surface: Surface) -> dict[str, Any]:
    """A ``[[surfaces]]`` table (without ``at``): a shipped surface by its name alone (it
    loads back with its code), any other by its name and all five coefficients (it loads
    back as a custom surface, code 5, whatever its ``code`` was)."""
    if SURFACES.get(surface.name) == surface:
        return {"name": surface.name}
    return {"name": surface.name, **{k: getattr(surface, k) for k in _SURFACE_COEFFS}}


def write_scenario(scenario: Scenario, path: str | Path) -> Path:
    """Write ``scenario`` as a TOML scenario file at ``path``; it loads back equal.

    Raises:
        ConfigError: the scenario holds what a file cannot say (see ``scenario_to_dict``),
            or a value the loader refuses (the message names the key).
        OSError: the file cannot be written.
    """
    data = scenario_to_dict(scenario)
    if scenario_from_dict(data) != scenario:   # every table is written; this only fails on a new field
        raise ConfigError("scenario", "a scenario the file format can express exactly (a field is not written)",
                          scenario.name)
    out = Path(path)
    out.write_text(tomli_w.dumps(data), encoding="utf-8")
    return out


def scenario_from_dict(data: Mapping[str, Any], *, source: str | None = None) -> Scenario:
    """Validate a scenario given as a dict (the TOML's tables)."""
    try:
        return _parse(data, source)
    except ConfigError as exc:
        raise exc.in_file(source) from None


def _table(data: Mapping[str, Any], key: str, source: str | None) -> Mapping[str, Any]:
    value = data.get(key, {})
    if not isinstance(value, Mapping):
        raise ConfigError(key, "a table", value, source=source)
    return value


def _check_keys(table: Mapping[str, Any], allowed: set[str], prefix: str, source: str | None) -> None:
    for key in table:
        if key not in allowed:
            raise ConfigError(f"{prefix}{key}", f"one of {', '.join(sorted(allowed))} (unknown key)", source=source)


def _parse(data: Mapping[str, Any], source: str | None) -> Scenario:
    _check_keys(data, _TOP_KEYS, "", source)
    name = data.get("name", Path(source).stem if source else "scenario")
    if not isinstance(name, str) or not name:
        raise ConfigError("name", "a non-empty string", name, source=source)
    stop_speed = require_range("stop_speed", data.get("stop_speed", 1.0), 0.0, 50.0, low_open=True, source=source)
    duration = require_range("duration", data.get("duration", 10.0), 0.0, 600.0, low_open=True, source=source)

    params = NOMINAL.with_overrides(_table(data, "plant", source), source=source)

    initial = _table(data, "initial", source)
    _check_keys(initial, {"vehicle_speed", "wheel_speed", "chamber_pressure"}, "initial.", source)
    if "vehicle_speed" not in initial:
        raise ConfigError("initial.vehicle_speed", "a speed in m/s (required)", source=source)
    vehicle_speed = require_range("initial.vehicle_speed", initial["vehicle_speed"], 0.0, 100.0,
                                  low_open=True, source=source)
    if vehicle_speed <= stop_speed:
        raise ConfigError("initial.vehicle_speed", f"a speed above stop_speed = {stop_speed:g} m/s",
                          vehicle_speed, source=source)
    wheel_speed = None
    if "wheel_speed" in initial:
        wheel_speed = require_range("initial.wheel_speed", initial["wheel_speed"], 0.0, 1000.0, source=source)
    chamber_pressure = require_range("initial.chamber_pressure", initial.get("chamber_pressure", 0.01),
                                     0.0, params.supply_pressure, source=source)

    surfaces = _parse_surfaces(data.get("surfaces"), duration, source)

    disturbances = _table(data, "disturbances", source)
    _check_keys(disturbances, {"d1", "d2"}, "disturbances.", source)
    d1 = _parse_sines(disturbances.get("d1", []), "disturbances.d1", 1e4, source)
    d2 = _parse_sines(disturbances.get("d2", []), "disturbances.d2", 1e10, source)

    delay_table = _table(data, "delay", source)
    _check_keys(delay_table, {"mean", "amplitude", "frequency"}, "delay.", source)
    try:
        delay = DelaySchedule(
            mean=delay_table.get("mean", PAPER_DELAY.mean),
            amplitude=delay_table.get("amplitude", PAPER_DELAY.amplitude),
            frequency=delay_table.get("frequency", PAPER_DELAY.frequency),
        )
    except ConfigError as exc:
        raise exc.in_file(source) from None

    sensors = SensorsConfig.from_table(data.get("sensors", {}), source=source)
    road = _table(data, "road", source)
    _check_keys(road, {"grade_percent"}, "road.", source)
    grade = require_range("road.grade_percent", road.get("grade_percent", 0.0), -MAX_GRADE_PERCENT,
                          MAX_GRADE_PERCENT, source=source)
    brake = _table(data, "brake", source)
    _check_keys(brake, {"onset_s"}, "brake.", source)
    onset = require_range("brake.onset_s", brake.get("onset_s", PRESET_ONSET[sensors.preset]), 0.0, 60.0,
                          source=source)

    plant = PlantConfig(params=params, surfaces=surfaces, d1=d1, d2=d2, delay=delay,
                        initial_vehicle_speed=vehicle_speed, initial_wheel_speed=wheel_speed,
                        initial_chamber_pressure=chamber_pressure, grade_percent=grade, brake_onset=onset,
                        sensors=sensors)
    return Scenario(name=name, plant=plant, stop_speed=stop_speed, duration=duration, source=source)


def _parse_surfaces(entries: Any, duration: float, source: str | None) -> tuple[SurfaceChange, ...]:
    if entries is None:
        raise ConfigError("surfaces", "at least one [[surfaces]] table", source=source)
    if not isinstance(entries, list) or not entries:
        raise ConfigError("surfaces", "a non-empty array of tables ([[surfaces]])", entries, source=source)
    changes: list[SurfaceChange] = []
    previous = -math.inf
    for i, entry in enumerate(entries):
        key = f"surfaces[{i}]"
        if not isinstance(entry, Mapping):
            raise ConfigError(key, "a table with at and name", entry, source=source)
        _check_keys(entry, {"at", "name", *_SURFACE_COEFFS}, f"{key}.", source)
        if "at" not in entry:
            raise ConfigError(f"{key}.at", "a time in s (required)", source=source)
        at = require_range(f"{key}.at", entry["at"], 0.0, duration, source=source)
        if i == 0 and at != 0.0:
            raise ConfigError(f"{key}.at", "0 (the first surface starts the run)", at, source=source)
        if at <= previous:
            raise ConfigError(f"{key}.at", f"a time after surfaces[{i-1}].at = {previous:g}", at, source=source)
        previous = at
        name = entry.get("name")
        if not isinstance(name, str) or not name:
            raise ConfigError(f"{key}.name", f"a surface name ({', '.join(SURFACES)}, or custom with "
                              "B, C, D, E, slip_target)", name, source=source)
        coeffs = {k: entry[k] for k in _SURFACE_COEFFS if k in entry}
        base = SURFACES.get(name)
        if base is None:
            missing = [k for k in _SURFACE_COEFFS if k not in coeffs]
            if missing:
                raise ConfigError(f"{key}.name", f"one of {', '.join(SURFACES)}, or a custom surface with "
                                  f"all of B, C, D, E, slip_target (missing {', '.join(missing)})", name,
                                  source=source)
            values = {**coeffs, "code": SurfaceCode.CUSTOM}
        else:
            values = {"B": base.B, "C": base.C, "D": base.D, "E": base.E, "slip_target": base.slip_target,
                      "code": base.code if not coeffs else SurfaceCode.CUSTOM, **coeffs}
        try:
            surface = Surface(name=name, **values)
        except ConfigError as exc:
            raise ConfigError(f"{key}.{exc.key.rsplit('.', 1)[-1]}", exc.expected, exc.got, source=source) from None
        if coeffs:
            _check_friction_curve(surface, key, source)
        changes.append(SurfaceChange(at, surface))
    return tuple(changes)


def _check_friction_curve(surface: Surface, key: str, source: str | None) -> None:
    """μ(λ) ≥ 0 on λ ∈ [0, 1]: a curve with C·atan(φ) past π brakes backwards at high slip."""
    mu = magic_formula(_FRICTION_GRID, surface.B, surface.C, surface.D, surface.E, xp=np)
    worst = int(np.argmin(mu))
    if mu[worst] < 0.0:
        raise ConfigError(key, f"B, C, D, E giving μ(λ) ≥ 0 for every slip λ in [0, 1] (these give "
                          f"μ({_FRICTION_GRID[worst]:.4g}) = {mu[worst]:.3g}; lower C or B)", source=source)


def _parse_sines(entries: Any, key: str, max_amplitude: float, source: str | None) -> tuple[Sine, ...]:
    if not isinstance(entries, list):
        raise ConfigError(key, "an array of {amplitude, frequency, phase} tables", entries, source=source)
    sines = []
    for i, entry in enumerate(entries):
        item = f"{key}[{i}]"
        if not isinstance(entry, Mapping):
            raise ConfigError(item, "a table {amplitude, frequency, phase}", entry, source=source)
        _check_keys(entry, {"amplitude", "frequency", "phase"}, f"{item}.", source)
        for required in ("amplitude", "frequency"):
            if required not in entry:
                raise ConfigError(f"{item}.{required}", "a number (required)", source=source)
        sines.append(Sine(
            amplitude=require_range(f"{item}.amplitude", entry["amplitude"], -max_amplitude, max_amplitude,
                                    source=source),
            frequency=require_range(f"{item}.frequency", entry["frequency"], 0.0, 500.0, source=source),
            phase=require_range(f"{item}.phase", entry.get("phase", 0.0), -100.0, 100.0, source=source),
        ))
    return tuple(sines)


# --------------------------------------------------------------------------- the --sensors flag

def add_sensors_argument(parser: argparse.ArgumentParser) -> None:
    """``--sensors ideal|production``: the one flag of every command that runs a scenario
    (sim, run, compare, faults, sweep, the plant process)."""
    parser.add_argument("--sensors", choices=SENSOR_PRESETS, default=None,
                        help="the sensor preset, overriding the scenario's [sensors] preset: ideal (exact "
                             "wheel speed, pressure and vehicle speed, the paper's setup) or production (tone-"
                             "wheel edges, a pressure ADC, an accelerometer, no vehicle speed; a scenario "
                             "without a lead-in gets 1 s of free rolling)")
