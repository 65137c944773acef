"""Physical parameters of the quarter car and the EHB (Kwon & Yoo 2026, Tables 2 and 3).

Both the plant and the controller start from these nominal values. The plant may
be given different ones (model mismatch); the controller only ever knows these.

Paper symbols and the words used in code:

=========  ==========================  =========
symbol     field                       unit
=========  ==========================  =========
J          wheel_inertia               kg·m²
Φ          wheel_radius                m
m          quarter_mass                kg
g          gravity                     m/s²
k_p        brake_gain                  N·m/Pa
C_d1       inlet_discharge_coeff       –
C_d2       outlet_discharge_coeff      –
A_1        inlet_orifice_area          m²
A_2        outlet_orifice_area         m²
C_f        chamber_compliance          m⁵/N
ρ          fluid_density               kg/m³
A          piston_area                 m²
m_c        caliper_mass                kg
k_e        caliper_stiffness           N/m
R_d        caliper_damping             N/(m/s)
p0         supply_pressure             Pa
=========  ==========================  =========
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import Field, dataclass, fields, replace
from types import ModuleType
from typing import Any, ClassVar, TypeVar

from .errors import ConfigError
from .wire import SurfaceCode

_P = TypeVar("_P", bound="Params")


def require_range(key: str, value: object, low: float, high: float, *,
                  low_open: bool = False, source: str | None = None) -> float:
    """Return ``value`` as a float if it lies in [low, high] (or (low, high]).

    Raises:
        ConfigError: naming ``key`` and the expected range.
    """
    bracket = "(" if low_open else "["
    expected = f"a number in {bracket}{low:g}, {high:g}]"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(key, expected, value, source=source)
    number = float(value)
    if not math.isfinite(number) or number > high or number < low or (low_open and number == low):
        raise ConfigError(key, expected, value, source=source)
    return number


def require_int(key: str, value: object, low: int, high: int, *, source: str | None = None) -> int:
    """Return ``value`` if it is an integer (not a bool) in [low, high].

    Raises:
        ConfigError: naming ``key`` and the expected range.
    """
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ConfigError(key, f"an integer in [{low}, {high}]", value, source=source)
    return value


class Params:
    """Base of the frozen parameter dataclasses (``…Params``): ``with_values``.

    ``_key_prefix`` names the table in error messages (``smc.gain``); fields listed in
    ``_nested`` hold other parameter objects and cannot be set from plain values.
    """

    __slots__ = ()
    __dataclass_fields__: ClassVar[dict[str, Field[Any]]]   # for the type checker: each subclass is a dataclass
    _key_prefix: ClassVar[str] = ""
    _nested: ClassVar[frozenset[str]] = frozenset({"model", "delay", "pressure"})

    def with_values(self: _P, values: Mapping[str, Any], *, source: str | None = None) -> _P:
        """A copy with the given fields changed, validated as on construction.

        Raises:
            ConfigError: an unknown key (naming the known ones), or a value out of its range;
                the key carries the table's prefix and the message the ``source``.
        """
        prefix = f"{self._key_prefix}." if self._key_prefix else ""
        names = {f.name for f in fields(self)} - self._nested
        for key in values:
            if key not in names:
                raise ConfigError(f"{prefix}{key}", f"one of {', '.join(sorted(names))}", source=source)
        try:
            return replace(self, **dict(values))
        except ConfigError as exc:
            if source is None:
                raise
            raise ConfigError(exc.key, exc.expected, exc.got, source=source) from None


def magic_formula(slip: Any, B: float, C: float, D: float, E: float, xp: ModuleType = math) -> Any:
    """μ(λ) = D·sin(C·atan(Bλ − E·(Bλ − atan(Bλ)))), Pacejka's magic formula.

    The one implementation of the friction curve: ``slip`` (λ) a float with the default
    ``xp = math``, or an array with ``xp = numpy``. Finite for any finite slip. (The
    plant's wheel integrator inlines this expression in its RK4 stages for speed;
    tests/test_plant.py compares that copy with this one.)
    """
    b_slip = B * slip
    return D * xp.sin(C * xp.atan(b_slip - E * (b_slip - xp.atan(b_slip))))


def magic_formula_slope(slip: Any, B: float, C: float, D: float, E: float,
                        xp: ModuleType = math) -> tuple[Any, Any]:
    """(μ(λ), dμ/dλ) of the magic formula, analytic; floats or arrays as ``magic_formula``."""
    b_slip = B * slip
    phi = b_slip - E * (b_slip - xp.atan(b_slip))
    dphi = B - E * (B - B / (1.0 + b_slip * b_slip))
    arg = C * xp.atan(phi)
    return D * xp.sin(arg), D * xp.cos(arg) * C / (1.0 + phi * phi) * dphi


@dataclass(frozen=True, slots=True)
class ModelParams:
    """Quarter car + bond-graph EHB parameters (Table 2), SI units."""

    wheel_inertia: float = 0.6
    wheel_radius: float = 0.3
    quarter_mass: float = 400.0
    gravity: float = 9.81
    brake_gain: float = 3e-4
    inlet_discharge_coeff: float = 0.7
    outlet_discharge_coeff: float = 0.7
    inlet_orifice_area: float = 8e-7
    outlet_orifice_area: float = 8e-7
    chamber_compliance: float = 3.4e-13
    fluid_density: float = 850.0
    piston_area: float = 1.963e-3
    caliper_mass: float = 0.75
    caliper_stiffness: float = 3.37e7
    caliper_damping: float = 1.0e4
    supply_pressure: float = 1.5e7

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            low, high = _MODEL_RANGES[f.name]
            require_range(_FIELD_TO_SYMBOL[f.name], value, low, high, low_open=True)

    # Derived quantities, named as the paper's equations use them.
    @property
    def normal_force(self) -> float:
        """F_z = m·g, N."""
        return self.quarter_mass * self.gravity

    @property
    def inlet_gain(self) -> float:
        """C_d1·A_1/C_f·sqrt(2/ρ): g2(x2) = inlet_gain·sqrt(p0 − x2), Pa/s per sqrt(Pa)."""
        return (self.inlet_discharge_coeff * self.inlet_orifice_area / self.chamber_compliance
                * math.sqrt(2.0 / self.fluid_density))

    @property
    def outlet_gain(self) -> float:
        """C_d2·A_2/C_f·sqrt(2/ρ): g3(x2) = outlet_gain·sqrt(x2), Pa/s per sqrt(Pa)."""
        return (self.outlet_discharge_coeff * self.outlet_orifice_area / self.chamber_compliance
                * math.sqrt(2.0 / self.fluid_density))

    def with_overrides(self, overrides: Mapping[str, Any], *, source: str | None = None) -> ModelParams:
        """Return a copy with overrides given by paper symbol (``J``, ``k_p``, ``C_f``…)
        or by field name.

        Raises:
            ConfigError: unknown key, or a value out of its range.
        """
        changes: dict[str, float] = {}
        for key, value in overrides.items():
            name = SYMBOL_TO_FIELD.get(key, key)
            if name not in _MODEL_RANGES:
                known = ", ".join(sorted(SYMBOL_TO_FIELD))
                raise ConfigError(f"plant.{key}", f"one of {known}", source=source)
            low, high = _MODEL_RANGES[name]
            changes[name] = require_range(f"plant.{key}", value, low, high, low_open=True, source=source)
        return replace(self, **changes)


SYMBOL_TO_FIELD: dict[str, str] = {
    "J": "wheel_inertia",
    "Phi": "wheel_radius",
    "m": "quarter_mass",
    "g": "gravity",
    "k_p": "brake_gain",
    "C_d1": "inlet_discharge_coeff",
    "C_d2": "outlet_discharge_coeff",
    "A_1": "inlet_orifice_area",
    "A_2": "outlet_orifice_area",
    "C_f": "chamber_compliance",
    "rho": "fluid_density",
    "A": "piston_area",
    "m_c": "caliper_mass",
    "k_e": "caliper_stiffness",
    "R_d": "caliper_damping",
    "p0": "supply_pressure",
}
_FIELD_TO_SYMBOL = {v: k for k, v in SYMBOL_TO_FIELD.items()}

# Plausible ranges: wide enough for any real wheel and brake, narrow enough to
# catch a unit slip (mm for m, bar for Pa).
_MODEL_RANGES: dict[str, tuple[float, float]] = {
    "wheel_inertia": (0.0, 100.0),
    "wheel_radius": (0.05, 2.0),
    "quarter_mass": (10.0, 20000.0),
    "gravity": (1.0, 30.0),
    "brake_gain": (0.0, 1e-1),
    "inlet_discharge_coeff": (0.0, 1.0),
    "outlet_discharge_coeff": (0.0, 1.0),
    "inlet_orifice_area": (0.0, 1e-3),
    "outlet_orifice_area": (0.0, 1e-3),
    "chamber_compliance": (0.0, 1e-9),
    "fluid_density": (100.0, 3000.0),
    "piston_area": (0.0, 1e-1),
    "caliper_mass": (0.0, 100.0),
    "caliper_stiffness": (0.0, 1e12),
    "caliper_damping": (0.0, 1e9),
    "supply_pressure": (1e5, 5e7),
}

NOMINAL = ModelParams()


@dataclass(frozen=True, slots=True)
class Surface:
    """A road surface: Pacejka magic-formula coefficients and its slip target.

    μ(λ) = D·sin(C·atan(Bλ − E·(Bλ − atan(Bλ)))), λ_opt = ``slip_target``.
    ``code`` is the value of the DBC's surface signal (0 is "unknown/custom").
    """

    name: str
    B: float
    C: float
    D: float
    E: float
    slip_target: float
    code: int = SurfaceCode.UNKNOWN

    def __post_init__(self) -> None:
        key = f"surface {self.name!r}"
        require_range(f"{key}.B", self.B, 0.0, 100.0, low_open=True)
        require_range(f"{key}.C", self.C, 0.0, 5.0, low_open=True)
        require_range(f"{key}.D", self.D, 0.0, 2.0, low_open=True)
        require_range(f"{key}.E", self.E, -10.0, 1.0)
        require_range(f"{key}.slip_target", self.slip_target, 0.0, 1.0, low_open=True)

    def friction(self, slip: float) -> float:
        """μ(λ), the magic formula (``magic_formula``); finite for any finite slip."""
        friction: float = magic_formula(slip, self.B, self.C, self.D, self.E)
        return friction

    def friction_and_slope(self, slip: float) -> tuple[float, float]:
        """(μ(λ), dμ/dλ), analytic (``magic_formula_slope``)."""
        return magic_formula_slope(slip, self.B, self.C, self.D, self.E)

    def peak(self, samples: int = 2001) -> tuple[float, float]:
        """(slip, μ) at the friction peak on λ ∈ [0, 1], by dense search."""
        best = max(((i / (samples - 1), self.friction(i / (samples - 1))) for i in range(samples)),
                   key=lambda pair: pair[1])
        return best


# Table 3, plus ice (a common low-μ set: B=4, C=2, D=0.1, E=1, target at 0.05).
SURFACES: dict[str, Surface] = {
    "snow": Surface("snow", B=5.0, C=2.0, D=0.3, E=1.0, slip_target=0.05, code=SurfaceCode.SNOW),
    "wet": Surface("wet", B=12.0, C=2.3, D=0.82, E=1.0, slip_target=0.08, code=SurfaceCode.WET),
    "dry": Surface("dry", B=10.0, C=1.9, D=1.0, E=0.97, slip_target=0.16, code=SurfaceCode.DRY),
    "ice": Surface("ice", B=4.0, C=2.0, D=0.1, E=1.0, slip_target=0.05, code=SurfaceCode.ICE),
}
SURFACE_BY_CODE: dict[int, Surface] = {s.code: s for s in SURFACES.values()}


@dataclass(frozen=True, slots=True)
class DelaySchedule:
    """The hydraulic line's pure delay T(t) = mean + amplitude·sin(2π·frequency·t), s.

    The paper's T(t) = 0.02 + 0.005·sin(0.5·t): frequency = 0.5/(2π) Hz.
    """

    mean: float = 0.02
    amplitude: float = 0.005
    frequency: float = 0.5 / (2.0 * math.pi)

    def __post_init__(self) -> None:
        require_range("delay.mean", self.mean, 0.0, 0.5)
        require_range("delay.amplitude", self.amplitude, 0.0, self.mean)
        require_range("delay.frequency", self.frequency, 0.0, 100.0)

    def at(self, t: float) -> float:
        """T(t), s."""
        return self.mean + self.amplitude * math.sin(2.0 * math.pi * self.frequency * t)

    @property
    def maximum(self) -> float:
        return self.mean + self.amplitude


PAPER_DELAY = DelaySchedule()
