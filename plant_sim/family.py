"""Scenario families: complete scenarios drawn from a seed and a family spec (TOML).

Scenario ``index`` of a family is drawn from its own random stream,
``numpy.random.default_rng([seed, index])``, so it does not depend on how many are drawn
(the first 10 of 500 are the 10 of a ``--count 10`` run). Every draw is a scenario dict
validated by the one scenario parser and written by the one writer
(``plant_sim.scenario.write_scenario``), so any drawn file runs alone: ``abs-hil sim FILE``.

What one scenario draws (ranges from the spec, uniform unless said):

- the initial vehicle speed (free rolling, x2(0) = 0.01 Pa);
- 1–4 surfaces, each from the Pacejka family by its peak: μ_peak (= D) and the slip λ_peak
  where μ peaks, with shape C and curvature E drawn until the curve is physical (B ≤ 100,
  locked-wheel friction μ(1) ≥ ``sliding_friction_min``·μ_peak, so μ ≥ 0 on [0, 1]);
  B follows from λ_peak exactly. Its slip target (the bench's hint and slip_mae's
  reference) is the slip at which μ first reaches 95 % of μ_peak. The surfaces change
  after ``segment`` seconds each;
- d1 and d2 as sums of sines: the count, a peak (Σ|amplitude|, an upper bound of the
  signal's peak) as a fraction of a reference, split by random weights, frequencies and
  phases (phase uniform on [0, 2π)). d1's reference is the largest braking torque the
  tyres can take over J, μ_peak,max·F_z·Φ/J (the paper bounds d1 at 5–10 % of the available
  braking torque); d2's is the inlet's g2 at 4 MPa (Remark 1: 10–15 % of the hydraulic
  capacity; the paper's scenario uses 10 %). Both on the nominal plant;
- the delay T(t): its mean, amplitude (a fraction of the mean) and frequency;
- plant mismatch: each listed parameter (paper symbol) times a factor in [1 − m, 1 + m].

Spec schema: every key is checked; ranges are ``[low, high]``, drawn uniformly. The
shipped specs (scenarios/families/tuning.toml, evaluation.toml) show every key with its
unit: top level ``name``, ``seed``, ``dt``, ``stop_speed``, ``duration_factor`` (duration =
last change + factor·v0/(g·smallest μ_peak), ≤ 600 s); ``[initial] vehicle_speed``;
``[surfaces] count, peak_friction (within 0.1–1.1), peak_slip (within 0.05–0.35), shape,
curvature, sliding_friction_min, segment``; ``[disturbances.d1]`` and ``[disturbances.d2]``
``sines, peak_fraction (d1 ≤ 0.10, d2 ≤ 0.15), frequency``; ``[delay] mean,
amplitude_fraction, frequency``; ``[mismatch]`` paper symbol = m; ``[sensors] preset``.

``[road] grade_percent`` (%, 100·tan θ, positive uphill; absent: level, as both shipped
families are) is drawn on a stream of its own (``[seed, index, 2]``), so a grade range
moves none of a scenario's other draws; a scenario's sensor noise seed comes from its name
(``scenario_sensor_seed``). docs/sweeps.md gives the reasons.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import brentq

from abs_common.errors import ConfigError
from abs_common.frames import SENSOR_PRESETS
from abs_common.params import NOMINAL, SYMBOL_TO_FIELD, Surface, require_range
from abs_common.wire import SurfaceCode

from .config import MAX_GRADE_PERCENT
from .scenario import Scenario, resolve_shipped, scenario_from_dict, shipped_files, write_scenario

GENERATOR_VERSION = 1
"""Part of every spec's hash: bump it when a change to the drawing makes other scenarios
from the same spec, so ``abs-hil sweep --resume`` refuses rows drawn the old way."""

PEAK_FRICTION_LIMITS = (0.1, 1.1)
PEAK_SLIP_LIMITS = (0.05, 0.35)
D1_PEAK_FRACTION_MAX = 0.10
"""The paper: d1 below 5–10 % of the maximum available braking torque."""
D2_PEAK_FRACTION_MAX = 0.15
"""Remark 1: d2 within 10–15 % of the nominal hydraulic system's capacity."""
D2_REFERENCE_PRESSURE = 4.0e6
"""Pa: d2's reference is the inlet's g2 at this chamber pressure (as the paper's d2)."""
SLIP_TARGET_FRACTION = 0.95
"""A drawn surface's slip target: the slip at which μ first reaches this fraction of its peak."""
MAX_DURATION = 600.0

_SHAPE_TRIES = 10_000
_TOP_KEYS = {"name", "seed", "dt", "stop_speed", "duration_factor", "initial", "surfaces", "disturbances",
             "delay", "mismatch", "sensors", "road"}


@dataclass(frozen=True, slots=True)
class Range:
    """A closed interval [low, high] drawn uniformly (a point if low == high)."""

    low: float
    high: float

    def draw(self, rng: np.random.Generator) -> float:
        return float(rng.uniform(self.low, self.high)) if self.high > self.low else self.low

    def clip(self, value: float) -> float:
        return min(max(value, self.low), self.high)

    def contains(self, other: Range) -> bool:
        return self.low <= other.low and other.high <= self.high


@dataclass(frozen=True, slots=True)
class IntRange:
    """Integers low…high inclusive, drawn uniformly."""

    low: int
    high: int

    def draw(self, rng: np.random.Generator) -> int:
        return int(rng.integers(self.low, self.high + 1))


@dataclass(frozen=True, slots=True)
class SinesSpec:
    """A disturbance as a sum of ``sines`` sines whose Σ|amplitude| is ``peak_fraction`` of a reference."""

    sines: IntRange
    peak_fraction: Range
    frequency: Range


@dataclass(frozen=True, slots=True)
class FamilySpec:
    """A validated family spec (see the module docstring for the keys and units).

    ``digest``: the spec's hash (``spec_hash``), in every row a sweep of it makes.
    ``source``: the file it was read from.
    """

    name: str
    seed: int
    dt: float
    stop_speed: float
    duration_factor: float
    vehicle_speed: Range
    surface_count: IntRange
    peak_friction: Range
    peak_slip: Range
    shape: Range
    curvature: Range
    sliding_friction_min: float
    segment: Range
    d1: SinesSpec
    d2: SinesSpec
    delay_mean: Range
    delay_amplitude_fraction: Range
    delay_frequency: Range
    mismatch: tuple[tuple[str, float], ...]
    sensors: str
    digest: str
    grade_percent: Range | None = None
    source: str | None = field(default=None, compare=False)


# --------------------------------------------------------------------------- finding and reading specs

def shipped_families() -> dict[str, Path]:
    """The family specs shipped in ``scenarios/families``, by name (``tuning``, ``evaluation``)."""
    return shipped_files("families")


def resolve_family(name_or_path: str | Path) -> Path:
    """The path of a family spec: an existing file, or the name of a shipped family.

    Raises:
        ConfigError: neither.
    """
    shipped = shipped_families()
    return resolve_shipped(name_or_path, shipped, "family",
                           f"{', '.join(sorted(shipped))} or an existing family spec file (TOML)",
                           exists=Path.is_file)


def load_family(name_or_path: str | Path) -> FamilySpec:
    """Read and validate a family spec.

    Raises:
        ConfigError: the file cannot be read or is not TOML, or a key is wrong; the message
            names the file, the key and what was expected.
    """
    path = resolve_family(name_or_path)
    source = str(path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("(file)", f"valid TOML ({exc})", source=source) from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError("(file)", f"a readable UTF-8 family spec ({exc})", source=source) from exc
    return family_from_dict(data, source=source)


def spec_hash(data: Mapping[str, Any]) -> str:
    """sha256 (16 hex digits) of the spec's content and GENERATOR_VERSION: comments, key
    order and layout do not change it; any value does."""
    canonical = json.dumps({"generator": GENERATOR_VERSION, "spec": data}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()[:16]


def family_from_dict(data: Mapping[str, Any], *, source: str | None = None) -> FamilySpec:
    """Validate a family spec given as the TOML's tables.

    Raises:
        ConfigError: an unknown, missing or out-of-range key, named.
    """
    try:
        return _parse(data, source)
    except ConfigError as exc:
        raise exc.in_file(source) from None


def _table(data: Mapping[str, Any], key: str, allowed: set[str]) -> Mapping[str, Any]:
    table = data.get(key, {})
    if not isinstance(table, Mapping):
        raise ConfigError(key, "a table", table)
    for name in table:
        if name not in allowed:
            raise ConfigError(f"{key}.{name}", f"one of {', '.join(sorted(allowed))} (unknown key)")
    return table


def _range(table: Mapping[str, Any], key: str, prefix: str, low: float, high: float) -> Range:
    full = f"{prefix}.{key}"
    value = table.get(key)
    if not isinstance(value, list) or len(value) != 2:
        raise ConfigError(full, f"[low, high] within [{low:g}, {high:g}] (required)", value)
    a = require_range(f"{full}[0]", value[0], low, high)
    b = require_range(f"{full}[1]", value[1], low, high)
    if b < a:
        raise ConfigError(full, "[low, high] with low ≤ high", value)
    return Range(a, b)


def _int_range(table: Mapping[str, Any], key: str, prefix: str, low: int, high: int) -> IntRange:
    full = f"{prefix}.{key}"
    value = table.get(key)
    if (not isinstance(value, list) or len(value) != 2
            or any(isinstance(v, bool) or not isinstance(v, int) for v in value)
            or not low <= value[0] <= value[1] <= high):
        raise ConfigError(full, f"[low, high], integers with {low} ≤ low ≤ high ≤ {high} (required)", value)
    return IntRange(int(value[0]), int(value[1]))


def _sines(data: Mapping[str, Any], key: str, max_fraction: float) -> SinesSpec:
    prefix = f"disturbances.{key}"
    table = data.get(key, {})
    if not isinstance(table, Mapping):
        raise ConfigError(prefix, "a table", table)
    for name in table:
        if name not in {"sines", "peak_fraction", "frequency"}:
            raise ConfigError(f"{prefix}.{name}", "one of frequency, peak_fraction, sines (unknown key)")
    return SinesSpec(sines=_int_range(table, "sines", prefix, 0, 8),
                     peak_fraction=_range(table, "peak_fraction", prefix, 0.0, max_fraction),
                     frequency=_range(table, "frequency", prefix, 0.0, 100.0))


def _parse(data: Mapping[str, Any], source: str | None) -> FamilySpec:
    for key in data:
        if key not in _TOP_KEYS:
            raise ConfigError(key, f"one of {', '.join(sorted(_TOP_KEYS))} (unknown key)")
    name = data.get("name")
    if not isinstance(name, str) or not name or not all(c.isalnum() or c in "-_" for c in name):
        raise ConfigError("name", "a non-empty name of letters, digits, - and _ (required)", name)
    seed = data.get("seed")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise ConfigError("seed", "an integer in [0, 2**63) (required)", seed)
    dt = require_range("dt", data.get("dt", 1e-3), 1e-4, 0.02)
    stop_speed = require_range("stop_speed", data.get("stop_speed", 1.0), 0.0, 50.0, low_open=True)
    duration_factor = require_range("duration_factor", data.get("duration_factor", 3.0), 1.0, 100.0)

    initial = _table(data, "initial", {"vehicle_speed"})
    vehicle_speed = _range(initial, "vehicle_speed", "initial", 0.0, 100.0)
    if vehicle_speed.low <= stop_speed:
        raise ConfigError("initial.vehicle_speed", f"speeds above stop_speed = {stop_speed:g} m/s",
                          [vehicle_speed.low, vehicle_speed.high])

    surfaces = _table(data, "surfaces", {"count", "peak_friction", "peak_slip", "shape", "curvature",
                                         "sliding_friction_min", "segment"})
    sliding = require_range("surfaces.sliding_friction_min", surfaces.get("sliding_friction_min", 0.4), 0.0, 1.0)
    surface_count = _int_range(surfaces, "count", "surfaces", 1, 16)
    peak_friction = _range(surfaces, "peak_friction", "surfaces", *PEAK_FRICTION_LIMITS)
    peak_slip = _range(surfaces, "peak_slip", "surfaces", *PEAK_SLIP_LIMITS)
    shape = _range(surfaces, "shape", "surfaces", 1.0, 5.0)
    curvature = _range(surfaces, "curvature", "surfaces", -10.0, 1.0)
    segment = _range(surfaces, "segment", "surfaces", 0.01, 60.0)

    disturbances = _table(data, "disturbances", {"d1", "d2"})
    d1 = _sines(disturbances, "d1", D1_PEAK_FRACTION_MAX)
    d2 = _sines(disturbances, "d2", D2_PEAK_FRACTION_MAX)

    delay = _table(data, "delay", {"mean", "amplitude_fraction", "frequency"})
    delay_mean = _range(delay, "mean", "delay", 0.0, 0.5)
    delay_amplitude = _range(delay, "amplitude_fraction", "delay", 0.0, 1.0)
    delay_frequency = _range(delay, "frequency", "delay", 0.0, 100.0)

    mismatch_table = _table(data, "mismatch", set(SYMBOL_TO_FIELD))
    mismatch = tuple((symbol, require_range(f"mismatch.{symbol}", value, 0.0, 0.5))
                     for symbol, value in mismatch_table.items())

    road = _table(data, "road", {"grade_percent"})
    grade = (_range(road, "grade_percent", "road", -MAX_GRADE_PERCENT, MAX_GRADE_PERCENT)
             if "grade_percent" in road else None)

    sensors_table = data.get("sensors", {})
    if isinstance(sensors_table, Mapping) and "seed" in sensors_table:
        raise ConfigError("sensors.seed", "no seed: each scenario's sensor seed comes from the family's seed and "
                          "the scenario's index")
    sensors = _table(data, "sensors", {"preset"}).get("preset", SENSOR_PRESETS[0])
    if sensors not in SENSOR_PRESETS:
        raise ConfigError("sensors.preset", f"one of {', '.join(SENSOR_PRESETS)}", sensors)

    spec = FamilySpec(name=name, seed=seed, dt=dt, stop_speed=stop_speed, duration_factor=duration_factor,
                      vehicle_speed=vehicle_speed, surface_count=surface_count, peak_friction=peak_friction,
                      peak_slip=peak_slip, shape=shape, curvature=curvature, segment=segment,
                      sliding_friction_min=sliding, d1=d1, d2=d2, delay_mean=delay_mean,
                      delay_amplitude_fraction=delay_amplitude, delay_frequency=delay_frequency,
                      mismatch=mismatch, sensors=sensors, grade_percent=grade, digest=spec_hash(data),
                      source=source)
    _check_shapes_feasible(spec)
    return spec


def _check_shapes_feasible(spec: FamilySpec) -> None:
    """Before any draw: at both ends of the peak-slip range some (C, E) of the ranges gives a physical curve."""
    shapes = np.linspace(spec.shape.low, spec.shape.high, 12)
    curvatures = np.linspace(spec.curvature.low, spec.curvature.high, 12)
    for slip in (spec.peak_slip.low, spec.peak_slip.high):
        if not any(pacejka_surface("check", 1.0, slip, float(c), float(e), spec.sliding_friction_min)
                   for c in shapes for e in curvatures):
            raise ConfigError("surfaces.shape", f"shape (C) and curvature (E) ranges that give, at peak slip "
                              f"{slip:g}, B ≤ 100 and μ(1) ≥ {spec.sliding_friction_min:g}·μ_peak (none does)",
                              [spec.shape.low, spec.shape.high])


# --------------------------------------------------------------------------- the Pacejka family by its peak

def _solve_phi(phi: float, E: float, upper: float) -> float | None:
    """x ≥ 0 with (1 − E)·x + E·atan(x) = φ (increasing in x for E ≤ 1), or None above ``upper``."""
    def f(x: float) -> float:
        return (1.0 - E) * x + E * math.atan(x) - phi

    if f(upper) < 0.0:
        return None
    return float(brentq(f, 0.0, upper, xtol=1e-15, rtol=4 * np.finfo(float).eps, maxiter=200))


def slip_at_fraction(B: float, C: float, E: float, fraction: float) -> float:
    """The smallest slip λ with μ(λ) = fraction·μ_peak on a curve with a peak (C > 1):
    C·atan(φ(λ)) = asin(fraction), φ(λ) = Bλ − E·(Bλ − atan(Bλ)); exact up to the root finder."""
    x = _solve_phi(math.tan(math.asin(fraction) / C), E, 1e12)
    if x is None:
        raise ValueError(f"no slip reaches {fraction:g} of the peak (B={B}, C={C}, E={E})")
    return x / B


def pacejka_surface(name: str, peak_friction: float, peak_slip: float, shape: float, curvature: float,
                    sliding_friction_min: float = 0.0) -> Surface | None:
    """The magic-formula surface with μ_peak = ``peak_friction`` (D) at λ = ``peak_slip``, shape C
    and curvature E, its slip target at SLIP_TARGET_FRACTION of the peak; None if the curve is not
    physical: no peak (C ≤ 1, or E = 1 with C too small), B > 100, or μ(1) < sliding_friction_min·μ_peak.

    At the peak C·atan(φ) = π/2, so B·λ_peak = x solves (1 − E)·x + E·atan(x) = tan(π/(2C)).
    """
    C, E = shape, curvature
    if C <= 1.0 or E > 1.0:
        return None
    x = _solve_phi(math.tan(math.pi / (2.0 * C)), E, 100.0 * peak_slip)
    if x is None or x <= 0.0:
        return None
    B = x / peak_slip
    phi_locked = (1.0 - E) * B + E * math.atan(B)
    sliding = math.sin(C * math.atan(phi_locked))
    if C * math.atan(phi_locked) > math.pi or sliding < sliding_friction_min:
        return None
    target = slip_at_fraction(B, C, E, SLIP_TARGET_FRACTION)
    return Surface(name=name, B=B, C=C, D=peak_friction, E=E, slip_target=target, code=SurfaceCode.CUSTOM)


# --------------------------------------------------------------------------- drawing

def _round(value: float, decimals: int, within: Range) -> float:
    return within.clip(round(value, decimals))


def _round_down(value: float, digits: int) -> float:
    """``value`` ≥ 0 cut (not rounded) to ``digits`` significant digits: never larger."""
    if value <= 0.0:
        return 0.0
    scale = 10.0 ** (digits - 1 - math.floor(math.log10(value)))
    return math.floor(value * scale) / scale


def d1_reference(peak_friction: float) -> float:
    """rad/s²: the wheel's largest braking torque the tyre takes, μ_peak·F_z·Φ, over J (nominal plant)."""
    return peak_friction * NOMINAL.normal_force * NOMINAL.wheel_radius / NOMINAL.wheel_inertia


def d2_reference() -> float:
    """Pa/s: the inlet's g2 at D2_REFERENCE_PRESSURE on the nominal plant (the hydraulic capacity)."""
    return NOMINAL.inlet_gain * math.sqrt(NOMINAL.supply_pressure - D2_REFERENCE_PRESSURE)


def _draw_sines(rng: np.random.Generator, spec: SinesSpec, reference: float) -> list[dict[str, float]]:
    count = spec.sines.draw(rng)
    if count == 0:
        return []
    peak = spec.peak_fraction.draw(rng) * reference
    weights = rng.uniform(0.05, 1.0, count)
    weights /= weights.sum()
    sines = []
    for weight in weights:
        frequency = _round(spec.frequency.draw(rng), 3, spec.frequency)
        phase = round(float(rng.uniform(0.0, 2.0 * math.pi)), 4)
        sines.append({"amplitude": _round_down(peak * float(weight), 5), "frequency": frequency, "phase": phase})
    return sines


def _draw_surface(rng: np.random.Generator, spec: FamilySpec, name: str) -> Surface:
    peak = _round(spec.peak_friction.draw(rng), 4, spec.peak_friction)
    slip = _round(spec.peak_slip.draw(rng), 4, spec.peak_slip)
    for _ in range(_SHAPE_TRIES):
        shape = _round(spec.shape.draw(rng), 4, spec.shape)
        curvature = _round(spec.curvature.draw(rng), 4, spec.curvature)
        surface = pacejka_surface(name, peak, slip, shape, curvature, spec.sliding_friction_min)
        if surface is not None:
            return surface
    raise ConfigError("surfaces.shape", f"shape and curvature ranges that give a physical curve at peak slip "
                      f"{slip:g} (none in {_SHAPE_TRIES} draws)", source=spec.source)


def scenario_dict(spec: FamilySpec, index: int) -> dict[str, Any]:
    """Scenario ``index`` of the family as the scenario file's tables (``scenario_from_dict`` reads it)."""
    if isinstance(index, bool) or not isinstance(index, int) or index < 0:
        raise ConfigError("index", "an integer ≥ 0", index)
    rng = np.random.default_rng([spec.seed, index])
    name = f"{spec.name}-{index:05d}"
    v0 = _round(spec.vehicle_speed.draw(rng), 2, spec.vehicle_speed)
    count = spec.surface_count.draw(rng)
    surfaces = [_draw_surface(rng, spec, f"{name}-s{k}") for k in range(count)]
    times = [0.0]
    for _ in range(count - 1):
        times.append(round(times[-1] + _round(spec.segment.draw(rng), 3, spec.segment), 3))
    largest = max(s.D for s in surfaces)
    d1 = _draw_sines(rng, spec.d1, d1_reference(largest))
    d2 = _draw_sines(rng, spec.d2, d2_reference())
    mean = _round(spec.delay_mean.draw(rng), 5, spec.delay_mean)
    amplitude = min(_round_down(spec.delay_amplitude_fraction.draw(rng) * mean, 4), mean)
    frequency = _round(spec.delay_frequency.draw(rng), 4, spec.delay_frequency)
    plant = {}
    for symbol, spread in spec.mismatch:
        factor = round(float(rng.uniform(1.0 - spread, 1.0 + spread)), 4)
        plant[symbol] = float(f"{getattr(NOMINAL, SYMBOL_TO_FIELD[symbol]) * factor:.6g}")
    smallest = min(s.D for s in surfaces)
    bound = times[-1] + spec.duration_factor * v0 / (NOMINAL.gravity * smallest)
    duration = min(MAX_DURATION, math.ceil(bound * 10.0) / 10.0)
    data: dict[str, Any] = {
        "name": name, "stop_speed": spec.stop_speed, "duration": duration,
        "initial": {"vehicle_speed": v0, "chamber_pressure": 0.01},
        "surfaces": [{"at": at, "name": s.name, "B": s.B, "C": s.C, "D": s.D, "E": s.E,
                      "slip_target": s.slip_target} for at, s in zip(times, surfaces, strict=True)],
        "disturbances": {"d1": d1, "d2": d2},
        "delay": {"mean": mean, "amplitude": amplitude, "frequency": frequency},
    }
    if plant:
        data["plant"] = plant
    if spec.grade_percent is not None:
        grade_rng = np.random.default_rng([spec.seed, index, 2])
        data["road"] = {"grade_percent": _round(spec.grade_percent.draw(grade_rng), 2, spec.grade_percent)}
    return apply_sensors_preset(data, spec.sensors)


def apply_sensors_preset(data: dict[str, Any], preset: str) -> dict[str, Any]:
    """A scenario's tables with the sensor preset written in: nothing for ``ideal`` (exact
    sensors, what the plant does without a ``[sensors]`` table), else ``[sensors]`` with the
    preset and the scenario's own noise seed (``scenario_sensor_seed``).

    Raises:
        ConfigError: a preset the plant does not know.
    """
    if preset not in SENSOR_PRESETS:
        raise ConfigError("sensors", f"one of {', '.join(SENSOR_PRESETS)}", preset)
    if preset != "ideal":
        data["sensors"] = {"preset": preset, "seed": scenario_sensor_seed(data["name"])}
    return data


def scenario_sensor_seed(name: str) -> int:
    """A scenario's sensor noise seed, from its name (a family's scenario is named by the
    family and its index): every scenario of a family has noise of its own, and the same
    scenario the same noise whichever way it gets the production preset (drawn so, or a
    sweep's ``--sensors production`` on an ideal family, ``with_family_sensors``)."""
    import hashlib

    return int.from_bytes(hashlib.blake2b(name.encode(), digest_size=8).digest(), "big") >> 1


def with_family_sensors(scenario: Scenario, preset: str) -> Scenario:
    """``scenario`` with sensor preset ``preset`` (``Scenario.with_sensors``); a change of
    preset gives it its own noise seed (``scenario_sensor_seed``).

    Raises:
        ConfigError: a preset the plant does not know.
    """
    if preset == scenario.sensor_preset:
        return scenario
    from dataclasses import replace

    changed = scenario.with_sensors(preset)
    sensors = replace(changed.plant.sensors, seed=scenario_sensor_seed(scenario.name))
    return replace(changed, plant=replace(changed.plant, sensors=sensors))


def draw_scenario(spec: FamilySpec, index: int) -> Scenario:
    """Scenario ``index`` of the family, validated by the scenario parser."""
    return scenario_from_dict(scenario_dict(spec, index), source=spec.source)


def draw_scenarios(spec: FamilySpec, count: int, *, start: int = 0) -> list[Scenario]:
    """Scenarios ``start`` … ``start + count − 1`` of the family."""
    return [draw_scenario(spec, index) for index in range(start, start + count)]


def scenario_file_name(scenario: Scenario) -> str:
    """The file a drawn scenario is written to: its name, ``.toml``."""
    return f"{scenario.name}.toml"


def write_family(spec: FamilySpec, count: int, folder: str | Path) -> list[Path]:
    """Draw ``count`` scenarios and write each as a complete scenario file in ``folder``
    (``plant_sim.scenario.write_scenario``; it loads back equal). Returns the paths.

    Raises:
        OSError: the folder cannot be written.
    """
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    return [write_scenario(s, out / scenario_file_name(s)) for s in draw_scenarios(spec, count)]
