"""From what the sensors give to what the controllers use: ω, x2 and v̂ every step.

``IdealPipeline`` (the ``ideal`` sensor preset)
    The bench's exact ``SensorReading`` passes through unchanged (the same object: every
    figure of the ideal preset stays bit for bit).

``ProductionPipeline`` (the ``production`` preset: ``ProductionSensors`` frames)
    The lead-in, until the driver brakes (calibrated pressure above
    ``calibration.brake_pressure``):

    - the wheel speed from the edges (``edges``), learning the tooth angles;
    - the pressure sensor's zero (``calibration.PressureZero``);
    - the accelerometer's offset c and the wheel's reference speed from the free-rolling
      wheel (``calibration.AccelerometerOffset``), v̂ = that fit (or Φ·ω before it has
      enough data);
    - the reference-speed filter runs its prediction and μ̂·g measurement (the bias).

    At the brake: the fit's speed anchors the filter, its offset is a measurement of
    b + s, tooth learning stops. Then every step: ω from the edges, x2 = raw − zero, v̂
    from the filter (accelerometer, μ̂·g), and the spin-up releases (``releases``) when
    v̂'s uncertainty exceeds its budget, or when a controller's dump anchored far below v̂
    (``ReferenceSpeedEstimator.anchor``: doubted); an anchor at each.

    With no lead-in (an ECU started during a stop) there is no fit: v̂ is the braked wheel's
    Φ·ω, a lower bound, until the vehicle evidently moves (the wheel turns, or the car
    decelerates as no grade holds a standing one); then a probe release
    (``SpinUpRelease.probe``) lets the wheel spin up and its anchor gives v̂.

``measure(reading, dt)`` returns a ``SensorReading`` of the estimated quantities (ω̂, x̂2, v̂),
so the core hands every controller and the slip-target estimator the same values.
``braking`` (the lead-in is over), ``override`` (the valves are a release's this step) and
``probing`` (that release is a probe: v̂ is not known yet) tell the core what to do with
them. ``friction(...)``: the core passes μ̂ from the slip-target estimator's friction
observer after each step (the next step's μ̂·g).

Everything the pipeline knows is a constant the ECU is built with (``EstimationParams``:
teeth, the nominal wheel radius, sensor noise levels and the accelerometer's nominal
filter lag) or what it measured; never the scenario's truth.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol

from abs_common.errors import ConfigError
from abs_common.frames import SensorReading, ValveCommand
from abs_common.params import NOMINAL, ModelParams, Params, require_int, require_range

from ..filters import CriticallyDampedLowPass
from .calibration import AccelerometerOffset, CalibrationParams, PressureZero
from .edges import EdgeSpeedParams, WheelSpeedFromEdges
from .reference_speed import ReferenceSpeedEstimator, ReferenceSpeedParams
from .releases import ReleaseParams, SpinUpRelease


class EdgeReading(Protocol):
    """What the production frame carries (``abs_common.frames.ProductionReading``)."""

    wheel_edge_count: int
    wheel_edge_age: float
    brake_pressure: float
    longitudinal_acceleration: float


@dataclass(frozen=True, slots=True)
class EstimationParams(Params):
    """The production pipeline's constants and tuning.

    model: the nominal vehicle (Φ, J, k_p, m, g) the ECU is built with. wheel_speed,
    calibration, reference_speed, releases: each module's parameters. min_zero_samples:
    lead-in samples of the pressure zero before a brake can be recognised. friction_time_constant:
    τ of the low-pass the accelerometer passes for the μ̂·g measurement (the friction
    observer's, s). fit_guard: s, the lead-in fit takes each frame this much later,
    and the frames still waiting when the brake is recognised are dropped: the pressure
    rises (and is recognised) before the wheel slows, but a wheel that already slips must
    not weigh in at the end of the fit, where a block moves the slope most.
    A brake that comes on with no lead-in (an ECU started during a stop, docs/estimation.md):
    probe_sigma (m/s): 1σ of v̂ at the start, Φ·ω being a lower bound only (an anchor at any
    speed must pass the gate from there). probe_speed (m/s), probe_deceleration (m/s²): the
    vehicle evidently moves, and a probe release (``releases.SpinUpRelease.probe``) finds v̂,
    once its wheel turns faster than Φ·ω = probe_speed or the accelerometer (through the
    friction observer's low-pass) shows a deceleration above probe_deceleration, more than
    a grade gives a car that stands with its brake held (2 m/s²: a 20 % ramp).
    unlearned_zero (Pa), unlearned_slip (–): with the nominal pressure zero (no quiet
    samples to learn it) p_w may read high by the sensor's offset: the releases' anchor
    pressure rises by unlearned_zero, and an anchor's σ gains unlearned_slip of its speed,
    the slip that pressure may leave a free wheel (60 kPa: 0.5 % on snow, μ'(0) = 3).
    """

    _key_prefix: ClassVar[str] = "estimation"
    _nested: ClassVar[frozenset[str]] = frozenset({"model", "wheel_speed", "calibration", "reference_speed",
                                                    "releases"})

    model: ModelParams = NOMINAL
    wheel_speed: EdgeSpeedParams = field(default_factory=EdgeSpeedParams)
    calibration: CalibrationParams = field(default_factory=CalibrationParams)
    reference_speed: ReferenceSpeedParams = field(default_factory=ReferenceSpeedParams)
    releases: ReleaseParams = field(default_factory=ReleaseParams)
    min_zero_samples: int = 5
    friction_time_constant: float = 0.008
    pressure_time_constant: float = 0.003
    fit_guard: float = 0.01
    unseen_grade: float = 0.03
    lag_compensation: bool = True
    max_lag: float = 0.05
    probe_speed: float = 1.0
    probe_deceleration: float = 2.0
    probe_sigma: float = 25.0
    unlearned_zero: float = 5e4
    unlearned_slip: float = 0.005

    def __post_init__(self) -> None:
        require_int("estimation.min_zero_samples", self.min_zero_samples, 1, 1_000_000)
        require_range("estimation.friction_time_constant", self.friction_time_constant, 0.0, 1.0, low_open=True)
        require_range("estimation.fit_guard", self.fit_guard, 0.0, 1.0)
        require_range("estimation.pressure_time_constant", self.pressure_time_constant, 0.0, 1.0, low_open=True)
        require_range("estimation.unseen_grade", self.unseen_grade, 0.0, 10.0)
        require_range("estimation.max_lag", self.max_lag, 0.0, 1.0)
        require_range("estimation.probe_speed", self.probe_speed, 0.0, 100.0)
        require_range("estimation.probe_deceleration", self.probe_deceleration, 0.0, 100.0, low_open=True)
        require_range("estimation.probe_sigma", self.probe_sigma, 0.0, 1000.0, low_open=True)
        require_range("estimation.unlearned_zero", self.unlearned_zero, 0.0, 1e6)
        require_range("estimation.unlearned_slip", self.unlearned_slip, 0.0, 1.0)
        if not isinstance(self.lag_compensation, bool):
            raise ConfigError("estimation.lag_compensation", "true or false", self.lag_compensation)
        for name, kind in (("model", ModelParams), ("wheel_speed", EdgeSpeedParams),
                           ("calibration", CalibrationParams), ("reference_speed", ReferenceSpeedParams),
                           ("releases", ReleaseParams)):
            if not isinstance(getattr(self, name), kind):
                raise ConfigError(f"estimation.{name}", f"a {kind.__name__}", getattr(self, name))


class IdealPipeline:
    """The ideal preset: the reading is the measurement (the same object)."""

    braking = True
    override = None
    probing = False
    sigma = 0.0

    def reset(self) -> None:
        pass

    def measure(self, reading: Any, dt: float, samples: int = 1) -> SensorReading:
        return reading  # type: ignore[no-any-return]

    def friction(self, friction: float, wheel_cylinder_pressure: float = math.nan) -> None:
        pass


class ProductionPipeline:
    """The production preset's estimation (see the module docstring).

    After ``measure``: ``wheel_speed`` (rad/s), ``pressure`` (Pa), ``speed`` (v̂, m/s),
    ``sigma`` (1σ of v̂, m/s), ``braking``, ``override``, ``probing`` (the override is a probe
    release's: v̂ is not known yet), ``time`` (s: the frame's sample time on the ECU's own
    base, the sample periods counted from the first frame, 0), ``brake_time`` (s when the
    brake was recognised, NaN before).
    """

    def __init__(self, params: EstimationParams = EstimationParams()) -> None:
        self.params = params
        self.edges = WheelSpeedFromEdges(params.wheel_speed)
        self.zero = PressureZero()
        self.fit = AccelerometerOffset(self.edges.angles, params.model.wheel_radius, params.calibration)
        self.filter = ReferenceSpeedEstimator(params.reference_speed)
        self.releases = SpinUpRelease(params.releases)
        self._accel_lowpass = CriticallyDampedLowPass(params.friction_time_constant)
        self._pw_lowpass = CriticallyDampedLowPass(params.pressure_time_constant)
        self._supply = params.model.supply_pressure
        self._inlet_gain = params.model.inlet_gain
        self._radius = params.model.wheel_radius
        self._gravity = params.model.gravity
        self._brake = params.calibration.brake_pressure
        self._pitch = params.wheel_speed.pitch
        self._max_lag = params.max_lag
        self._lag_compensation = params.lag_compensation
        self._probe_speed = params.probe_speed
        self._probe_deceleration = params.probe_deceleration
        self.reset()

    def reset(self) -> None:
        self.edges.reset()
        self.zero.reset()
        self.fit.reset()
        self.filter.reset()
        self.releases.reset()
        self._accel_lowpass.reset()
        self._pw_lowpass.reset()
        self.time = 0.0                # s: the newest frame's sample time (own time base)
        self._started = False
        self._last: SensorReading | None = None
        self.braking = False
        self.override: ValveCommand | None = None    # the release's valves this step
        self.brake_time = math.nan
        self.wheel_speed = 0.0
        self.pressure = 0.0
        self.speed = 0.0
        self.sigma = math.inf
        self._accel_integral = 0.0
        self._high = 0                 # lead-in frames in a row with the pressure up
        self._pending: deque[tuple[float, int, float, float]] = deque()   # fit samples within the guard
        self._friction = math.nan
        self._wheel_cylinder_pressure = math.nan
        self._unknown = False          # braking with no lead-in, no probe, no anchor yet: v̂ not known

    @property
    def probing(self) -> bool:
        """The override is a probe release's (the brake came on with no lead-in, the vehicle
        moving): v̂ is not known until its anchor, so the core lets it have the valves even
        while v̂ is below the stop speed."""
        return self.releases.probing

    def friction(self, friction: float, wheel_cylinder_pressure: float = math.nan) -> None:
        """μ̂ (and p_w, Pa) of the friction observer after this step, for the next one."""
        self._friction = friction
        self._wheel_cylinder_pressure = wheel_cylinder_pressure

    def measure(self, reading: EdgeReading, dt: float, samples: int = 1) -> SensorReading:
        """One frame → (ω̂, x̂2, v̂) as a ``SensorReading``. ``samples``: the plant's sample
        periods (of ``dt``) since the previous frame (more than 1: frames were lost; 0: the
        same frame again, which changes nothing and gives the last estimates back)."""
        last = self._last
        if samples <= 0 and last is not None:
            return last
        if self._started:
            t = self.time + (samples if samples > 0 else 1) * dt
        else:
            t = 0.0
            self._started = True
        h = t - self.time if t > self.time else dt
        self.time = t
        w = self.edges.update(reading.wheel_edge_count, reading.wheel_edge_age, t)
        raw = reading.brake_pressure
        accel = reading.longitudinal_acceleration
        flt = self.filter
        radius = self._radius
        dt = h
        flt.predict(accel, dt)
        filtered = self._accel_lowpass.update(accel, dt)
        mu = self._friction
        if mu == mu:
            flt.friction(filtered, mu * self._gravity, dt)
        if not self.braking:
            zero = self.zero
            self._accel_integral += accel * dt
            need = self.params.min_zero_samples
            if raw - zero.zero > self._brake:
                # Pressure: the brake is on, after enough quiet samples for a zero, or after as
                # many high ones (an ECU started during a stop: the nominal zero stays).
                self._high += 1
                if zero.samples >= need or self._high >= need:
                    self._start_braking(t, w)
            else:
                self._high = 0
                zero.add(raw)
                edges = self.edges
                fit = self.fit
                pending = self._pending
                if edges.valid:
                    pending.append((t, edges.edges, edges.newest_edge_time, self._accel_integral))
                guard = self.params.fit_guard
                while pending and pending[0][0] <= t - guard:
                    fit.add(*pending.popleft())
                speed = fit.speed_at(t, self._accel_integral) if fit.ready else radius * w
                self.speed = speed
                self.sigma = flt.sigma
        if self.braking:
            rel = self.releases
            p_w = self._wheel_cylinder_pressure
            p_w = self._pw_lowpass.update(p_w, dt) if p_w == p_w else math.inf
            period = self._pitch / w if w > 0.0 else 1.0
            chamber = raw - self.zero.zero
            head = self._supply - chamber
            speed = flt.speed
            sigma = flt.sigma
            road = flt.accel
            if self._unknown:
                if radius * w > self._probe_speed or -filtered > self._probe_deceleration:
                    # v̂ is not known (no lead-in) and the vehicle evidently moves: the wheel
                    # turns, or the car decelerates as no grade holds one that stands with its
                    # brake on. A probe release lets the wheel spin up; its anchor gives v̂.
                    self._unknown = False
                    rel.probe()
                else:
                    # Not known, and no sign of motion: v̂ is the braked wheel's (the filter's
                    # integral from an offset no lead-in measured is no speed: on a hill it
                    # would grow and dump the brake of a car that stands).
                    speed = radius * w
            probing = rel.probing
            self.override = rel.update(t - self.brake_time, speed, sigma, w, radius, p_w, chamber, dt,
                                       period, road, reading.wheel_edge_age < 1.5 * period,
                                       self._inlet_gain * math.sqrt(head if head > 0.0 else 0.0))
            if rel.anchor_ready:
                self._unknown = False
                # A release's anchor (the override goes on with its restore, or a probe ends at
                # it) is trusted; a controller's dump far below v̂ is weighed at the gate and
                # asks for a release.
                flt.anchor(rel.anchor_speed, rel.anchor_variance, self.override is not None or probing)
                if flt.discounted:
                    rel.request()
                speed = flt.speed
                sigma = flt.sigma
                road = flt.accel
            self.speed = speed
            self.sigma = sigma
            if self._lag_compensation and w > 0.0:
                # The period measurement is the mean over its window, t_s − mid ago; a braked
                # wheel follows the road's deceleration, which the filter knows without the
                # edges' noise.
                lag = t - self.edges.mid
                if lag == lag:
                    lag = lag if lag < self._max_lag else self._max_lag
                    w += road / radius * lag
                    w = w if w > 0.0 else 0.0
        pressure = raw - self.zero.zero
        self.wheel_speed = w
        self.pressure = pressure
        out = self._last = SensorReading(w, pressure, self.speed)
        return out

    def _start_braking(self, t: float, wheel_speed: float) -> None:
        """The brake is on: the lead-in's fit anchors the filter; tooth learning stops."""
        self.braking = True
        self.brake_time = t
        self.edges.learning = False
        fit = self.fit
        flt = self.filter
        fit.finish()
        self.releases.disturbance = fit.disturbance
        if self.zero.samples < self.params.min_zero_samples:
            # The nominal zero (no quiet samples): p_w may read high by the sensor's offset.
            self.releases.pressure_margin = self.params.unlearned_zero
            self.releases.slip_sigma = self.params.unlearned_slip
        if fit.ready and math.isfinite(fit.offset_sigma):
            speed = fit.speed_at(t, self._accel_integral)
            offset_var = fit.offset_sigma ** 2
            speed_var = fit.speed_sigma_at(t) ** 2
            cov = fit.speed_offset_cov(t)
            # An uphill grade u may be hidden (the wheel kept its speed while the road slowed
            # for up to the whole lead-in): c is u higher and the speed u·T lower than the fit
            # says. (A downhill one the fit would have seen, but a spin-up can pass for one.)
            unseen = self.params.unseen_grade ** 2
            lead_in = t
            offset_var += unseen
            speed_var += unseen * lead_in * lead_in
            cov -= unseen * lead_in
            flt.initialise(speed, fit.offset, speed_var, cov, offset_var)
        else:
            # No lead-in to speak of (an ECU started during a stop): the wheel is all it has,
            # and a braked wheel is a lower bound of v only (it may slip, or be locked at 0):
            # v̂ starts there, with a σ that lets any anchor pass the gate, and as soon as the
            # vehicle evidently moves a probe release finds it (``measure``). The road is
            # level as far as anyone knows.
            p = self.params
            grade = p.calibration.grade_prior
            flt.initialise(self._radius * wheel_speed, flt.b, p.probe_sigma * p.probe_sigma, 0.0,
                           grade * grade + p.unseen_grade ** 2)
            self._unknown = True
