"""The plant's sensors: what the ECU is given each step, by preset (``[sensors]`` of a scenario).

``ideal`` (the default of every shipped scenario but ``paper-production``)
    The paper's setup: the exact wheel speed ω, chamber pressure x2 and vehicle speed v
    (``SensorReading``, the PlantSensors frame). On a bench this is a test vehicle with
    an optical ground-speed sensor and laboratory transducers.
``production``
    What a production ABS ECU has (``ProductionReading``, the ProductionSensors frame),
    deterministic from ``seed``; every parameter a key of ``[sensors]``:

    - **wheel speed**: an active sensor on a tone wheel of ``wheel_teeth`` teeth. The
      pitch of tooth i is (2π/N)·(1 + ε_i), ε_i drawn once from N(0, ``tooth_pitch_error``)
      and made zero-mean over the wheel (so the teeth close the circle: the relative
      pitch errors have σ·√(1 − 1/N) and repeat every revolution); the first edge is at a
      random angle within the first pitch. An edge is where the wheel angle θ (the
      plant's RK4 state, θ' = ω) reaches a tooth: its time is found on the cubic Hermite
      θ(t) through the wheel's sub-step ends (slopes ω), then latched by a capture timer
      of ``edge_timer_us`` (tick = floor(t / resolution), from the run's start). A sample
      gives the edge count modulo 256 and the age of the newest edge in timer ticks
      (saturating at the frame's 0.065535 s: no edge for that long, or none yet).
    - **pressure**: x2 through a first-order lag ``pressure_lag_s``, plus
      ``pressure_offset_pa`` and white noise N(0, ``pressure_noise_pa``), then an ADC of
      ``pressure_adc_bits`` over 0–25 MPa (round to nearest, clipped to its codes).
    - **acceleration**: the specific force a_x + g·sin θ_road (what a longitudinal
      accelerometer measures; −μ·g·cos θ_road while the vehicle moves), averaged over
      the sample period (a decimating sensor: (v1 − v0)/dt + g·sin θ_road exactly),
      through a first-order lag ``accel_lag_s``, plus ``accel_bias`` and N(0, ``accel_noise``).

Lags: the exact discretisation of y' = (x − y)/τ for x linear between samples (first-
order hold), so a ramp lags by exactly τ at any dt. The noise comes from numpy's
PCG64 seeded from ``seed`` (one stream per sensor), drawn in blocks and used one per
step, so a run is the same offline and over any bus. Nothing here is told to the ECU.

The wire limits (count modulus, age maximum, the pressure range) are the DBC's
(``wire_limits``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any, NamedTuple

import numpy as np

from abs_common.errors import ConfigError
from abs_common.frames import SENSOR_PRESETS, ProductionReading
from abs_common.params import require_int, require_range

__all__ = ["SENSOR_PRESETS", "PRESET_ONSET", "SENSOR_KEYS", "SensorsConfig", "WireLimits", "wire_limits",
           "FirstOrderLag", "ToneWheel", "ProductionSensors", "hermite_crossing"]

PRESET_ONSET: Mapping[str, float] = {"ideal": 0.0, "production": 1.0}
"""s: the brake onset (free-rolling lead-in) a preset gets when the scenario gives none."""

TWO_PI = 2.0 * math.pi
_NOISE_BLOCK = 4096


@dataclass(frozen=True, slots=True)
class SensorsConfig:
    """The ``[sensors]`` table: the preset, and the production sensors' parameters.

    wheel_teeth: teeth on the tone wheel. tooth_pitch_error: relative σ of a tooth's pitch.
    edge_timer_us: the capture timer's resolution, µs. pressure_adc_bits: ADC bits over
    0–25 MPa. pressure_noise_pa: σ, Pa. pressure_offset_pa: Pa. pressure_lag_s: s.
    accel_noise: σ, m/s². accel_bias: m/s². accel_lag_s: s. seed: the noise and the
    tone wheel's errors. The keys apply to the production preset only (the ideal
    preset's sensors are exact).

    Raises:
        ConfigError: an unknown preset or a value out of its range, named ``sensors.KEY``.
    """

    preset: str = "ideal"
    wheel_teeth: int = 48
    tooth_pitch_error: float = 0.003
    edge_timer_us: int = 1
    pressure_adc_bits: int = 12
    pressure_noise_pa: float = 20e3
    pressure_offset_pa: float = 30e3
    pressure_lag_s: float = 2e-3
    accel_noise: float = 0.05
    accel_bias: float = 0.1
    accel_lag_s: float = 2e-3
    seed: int = 0

    def __post_init__(self) -> None:
        if self.preset not in SENSOR_PRESETS:
            raise ConfigError("sensors.preset", f"one of {', '.join(SENSOR_PRESETS)}", self.preset)
        # The 8-bit edge count must not wrap within a step: ≤ 100 teeth at 600 rad/s is
        # 9.5 edges/ms, 191 in the longest step (20 ms).
        require_int("sensors.wheel_teeth", self.wheel_teeth, 4, 100)
        require_range("sensors.tooth_pitch_error", self.tooth_pitch_error, 0.0, 0.05)
        require_int("sensors.edge_timer_us", self.edge_timer_us, 1, 1000)
        require_int("sensors.pressure_adc_bits", self.pressure_adc_bits, 8, 12)   # the frame's field: 12 bits
        require_range("sensors.pressure_noise_pa", self.pressure_noise_pa, 0.0, 1e6)
        require_range("sensors.pressure_offset_pa", self.pressure_offset_pa, -1e6, 1e6)
        require_range("sensors.pressure_lag_s", self.pressure_lag_s, 0.0, 0.1)
        require_range("sensors.accel_noise", self.accel_noise, 0.0, 5.0)
        require_range("sensors.accel_bias", self.accel_bias, -5.0, 5.0)
        require_range("sensors.accel_lag_s", self.accel_lag_s, 0.0, 0.1)
        require_int("sensors.seed", self.seed, 0, 2**63 - 1)

    @property
    def production(self) -> bool:
        return self.preset == "production"

    @classmethod
    def from_table(cls, table: Mapping[str, Any], *, source: str | None = None) -> SensorsConfig:
        """The ``[sensors]`` table of a scenario file.

        Raises:
            ConfigError: an unknown key, a key with the ideal preset, a bad value; the
                message names ``sensors.KEY`` (and the file).
        """
        if not isinstance(table, Mapping):
            raise ConfigError("sensors", "a table", table, source=source)
        for key in table:
            if key not in _FIELDS:
                raise ConfigError(f"sensors.{key}", f"one of {', '.join(_FIELDS)} (unknown key)", source=source)
        preset = table.get("preset", "ideal")
        if preset == "ideal":
            extra = sorted(set(table) - {"preset"})
            if extra:
                raise ConfigError(f"sensors.{extra[0]}", 'no sensor parameters with preset = "ideal" (its '
                                  'sensors are exact; they apply with preset = "production")', source=source)
        values = dict(table)
        for key in ("edge_timer_us", "wheel_teeth", "pressure_adc_bits", "seed"):
            value = values.get(key)
            if isinstance(value, float) and value.is_integer():
                values[key] = int(value)
        try:
            return cls(**values)
        except ConfigError as exc:
            raise exc.in_file(source) from None

    def to_table(self) -> dict[str, Any]:
        """The ``[sensors]`` table ``from_table`` reads back equal: the preset alone for
        ``ideal``, every key for ``production``."""
        if not self.production:
            return {"preset": self.preset}
        return {name: getattr(self, name) for name in _FIELDS}


_FIELDS = tuple(f.name for f in fields(SensorsConfig))
SENSOR_KEYS = _FIELDS[1:]
"""The keys of ``[sensors]`` besides ``preset``."""


class WireLimits(NamedTuple):
    """What the ProductionSensors frame can carry, from the DBC.

    edge_count_modulus: the count wraps modulo this. edge_age_max: s, the saturated age.
    pressure_full_scale: Pa, the sensor's (and the field's) upper end. acceleration_max: m/s².
    """

    edge_count_modulus: int
    edge_age_max: float
    pressure_full_scale: float
    acceleration_max: float


@functools.cache
def wire_limits() -> WireLimits:
    """The packaged DBC's ProductionSensors limits (``abs_common.codec``)."""
    from abs_common.codec import default_codec

    codec = default_codec()
    name = codec.sensor_frame("production")
    signal = codec.message(name).get_signal_by_name("wheel_edge_count")
    return WireLimits(1 << signal.length, float(codec.signal_range(name, "wheel_edge_age")[1]),
                      float(codec.signal_range(name, "brake_pressure")[1]),
                      float(codec.signal_range(name, "longitudinal_acceleration")[1]))


# --------------------------------------------------------------------------- building blocks

class FirstOrderLag:
    """y' = (x − y)/τ on samples of x, exact for x linear between samples (first-order hold):

        y1 = e·y0 + (1 − e)·x0 + (x1 − x0)·(1 − c),   e = exp(−dt/τ),  c = τ·(1 − e)/dt

    any dt > 0; τ = 0 passes x through. Starts settled at ``x0``."""

    __slots__ = ("tau", "y", "x", "_dt", "_e", "_c")

    def __init__(self, tau: float, x0: float) -> None:
        self.tau = tau
        self.y = x0
        self.x = x0
        self._dt = math.nan
        self._e = 0.0
        self._c = 0.0

    def step(self, x1: float, dt: float) -> float:
        """The output at the next sample, where the input is ``x1``."""
        if dt != self._dt:
            self._dt = dt
            self._e = math.exp(-dt / self.tau) if self.tau > 0.0 else 0.0
            self._c = self.tau * (1.0 - self._e) / dt
        e = self._e
        x0 = self.x
        y = e * self.y + (1.0 - e) * x0 + (x1 - x0) * (1.0 - self._c)
        self.y = y
        self.x = x1
        return y


def _noise(seed: Any, sigma: float) -> Iterator[float]:
    """N(0, σ) draws, one per ``next``, from numpy's PCG64 in blocks (the same sequence whatever
    the block boundaries)."""
    rng = np.random.Generator(np.random.PCG64(seed))
    while True:
        yield from (rng.standard_normal(_NOISE_BLOCK) * sigma).tolist()


def hermite_crossing(ta: float, tb: float, ya: float, yb: float, ma: float, mb: float, target: float) -> float:
    """The time in (ta, tb] at which the cubic Hermite through (ta, ya, slope ma) and
    (tb, yb, slope mb) reaches ``target`` (ya < target ≤ yb): Newton from the chord,
    kept inside a bisection bracket, to 1e-12 of the rise."""
    h = tb - ta
    dy = yb - ya
    a1 = h * ma
    a2 = 3.0 * dy - h * (2.0 * ma + mb)
    a3 = h * (ma + mb) - 2.0 * dy
    r = target - ya
    s = r / dy
    lo = 0.0
    hi = 1.0
    tol = 1e-12 * dy
    for _ in range(40):
        f = s * (a1 + s * (a2 + s * a3)) - r
        if -tol <= f <= tol:
            break
        if f > 0.0:
            hi = s
        else:
            lo = s
        d = a1 + s * (2.0 * a2 + 3.0 * s * a3)
        s_new = s - f / d if d > 0.0 else 0.5 * (lo + hi)
        if not lo < s_new < hi:
            s_new = 0.5 * (lo + hi)
        s = s_new
        if hi - lo < 1e-15:
            break
    return ta + s * h


class ToneWheel:
    """The tone wheel's edges from the wheel angle θ (rad, 0 at the run's start).

    ``count``: edges so far; ``last_edge``: the time of the newest, s (None before the first).
    ``offsets``: each tooth's edge angle within a revolution (the pitch errors, fixed).
    """

    __slots__ = ("teeth", "offsets", "phase", "count", "last_edge", "_next", "_rev", "_j")

    def __init__(self, teeth: int, pitch_error: float, rng: np.random.Generator) -> None:
        errors = rng.standard_normal(teeth) * pitch_error
        errors -= errors.mean()
        pitches = (TWO_PI / teeth) * (1.0 + errors)
        offsets = np.concatenate(([0.0], np.cumsum(pitches)[:-1]))
        self.teeth = teeth
        self.offsets: tuple[float, ...] = tuple(float(x) for x in offsets)
        self.phase = float(rng.uniform(0.0, 1.0)) * float(pitches[-1])   # the first edge: within a pitch
        self.count = 0
        self.last_edge: float | None = None
        self._rev = 0
        self._j = 0
        self._next = self.phase                                          # the next edge's angle

    def pitches(self) -> list[float]:
        """Each tooth's pitch, rad (offsets[i+1] − offsets[i]; the last closes the circle)."""
        offsets = self.offsets
        return [(offsets[i + 1] if i + 1 < self.teeth else TWO_PI) - offsets[i] for i in range(self.teeth)]

    def advance(self, knots: Sequence[tuple[float, float, float]]) -> None:
        """Find the edges over a step: ``knots`` are (t, θ, ω) at the step's start and each
        sub-step end (θ non-decreasing), the dense θ(t) being the cubic Hermite through them."""
        nxt = self._next
        if knots[-1][1] < nxt:
            return
        offsets = self.offsets
        teeth = self.teeth
        ta, ya, ma = knots[0]
        for k in range(1, len(knots)):
            tb, yb, mb = knots[k]
            while nxt <= yb:
                if nxt > ya:
                    t = hermite_crossing(ta, tb, ya, yb, ma, mb, nxt)
                else:
                    t = ta           # reached exactly at the knot (or the start of the run)
                self.count += 1
                self.last_edge = t
                j = self._j + 1
                if j == teeth:
                    j = 0
                    self._rev += 1
                self._j = j
                nxt = self.phase + self._rev * TWO_PI + offsets[j]
            ta, ya, ma = tb, yb, mb
        self._next = nxt


# --------------------------------------------------------------------------- the preset's sensors

class ProductionSensors:
    """The production preset's sensors on one plant: ``sample`` after each step.

    ``start``: the run's start time (the capture timer's zero), s. ``gravity``, ``grade_sin``:
    g and sin θ_road. ``x2``: the chamber pressure at the start; ``specific_force``: the
    accelerometer's input at the start, m/s².
    """

    __slots__ = ("config", "limits", "wheel", "start", "resolution", "g_sin", "pressure_lag", "accel_lag",
                 "_pressure_noise", "_accel_noise", "_lsb", "_codes", "_offset", "_bias", "_modulus", "_age_max",
                 "_counted", "_edge_tick", "last")

    def __init__(self, config: SensorsConfig, limits: WireLimits, *, start: float, gravity: float,
                 grade_sin: float, x2: float, specific_force: float) -> None:
        self.config = config
        self.limits = limits
        streams = np.random.SeedSequence(config.seed).spawn(3)
        self.wheel = ToneWheel(config.wheel_teeth, config.tooth_pitch_error, np.random.Generator(
            np.random.PCG64(streams[0])))
        self._pressure_noise = _noise(streams[1], config.pressure_noise_pa)
        self._accel_noise = _noise(streams[2], config.accel_noise)
        self.start = start
        self.resolution = config.edge_timer_us * 1e-6
        self.g_sin = gravity * grade_sin
        self.pressure_lag = FirstOrderLag(config.pressure_lag_s, x2)
        self.accel_lag = FirstOrderLag(config.accel_lag_s, specific_force)
        self._codes = (1 << config.pressure_adc_bits) - 1
        self._lsb = limits.pressure_full_scale / self._codes
        self._offset = config.pressure_offset_pa
        self._bias = config.accel_bias
        self._modulus = limits.edge_count_modulus
        self._age_max = limits.edge_age_max
        self._counted = 0                 # the edge count when the newest edge's tick was taken
        self._edge_tick = 0               # the capture timer's value at the newest edge
        self.last = self._reading(start, self.pressure_lag.y, self.accel_lag.y)

    def _reading(self, t: float, pressure: float, force: float) -> ProductionReading:
        wheel = self.wheel
        res = self.resolution
        count = wheel.count
        if not count:
            age = self._age_max
        else:
            start = self.start
            if count != self._counted:
                self._counted = count
                self._edge_tick = math.floor((wheel.last_edge - start) / res)      # type: ignore[operator]
            ticks = round((t - start) / res) - self._edge_tick
            age = ticks * res if ticks > 0 else 0.0
            if age > self._age_max:
                age = self._age_max
        code = round((pressure + self._offset + next(self._pressure_noise)) / self._lsb)
        codes = self._codes
        code = 0 if code < 0 else (codes if code > codes else code)
        return ProductionReading(count % self._modulus, age, code * self._lsb,
                                 force + self._bias + next(self._accel_noise))

    def sample(self, knots: Sequence[tuple[float, float, float]], t1: float, x2: float, v0: float, v1: float,
               dt: float) -> ProductionReading:
        """The reading at t1, the end of a step of ``dt`` from ``knots[0]``: the tone wheel
        over the step's dense θ(t), the chamber pressure x2(t1), the vehicle speed's change."""
        self.wheel.advance(knots)
        pressure = self.pressure_lag.step(x2, dt)
        force = self.accel_lag.step((v1 - v0) / dt + self.g_sin, dt)
        reading = self.last = self._reading(t1, pressure, force)
        return reading
