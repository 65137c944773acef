"""The plant: a quarter car on a Pacejka tyre braked by an electro-hydraulic brake.

Kwon & Yoo 2026 (*Machines* 14(1) 123), eqs. 1–6, with the minus signs the printed
paper's text lost restored (docs/design-decisions.md: how they were checked).

State and symbols
=================

=========  =========================  =========================================
symbol     in code                    meaning, unit
=========  =========================  =========================================
x1 = ω     ``wheel_speed``            wheel angular speed, rad/s
v          ``vehicle_speed``          vehicle (quarter-car) speed, m/s
x2         ``chamber_pressure``       pressure in the valve chamber, Pa
x3         ``caliper_momentum``       momentum of the caliper piston, kg·m/s
x4         ``caliper_displacement``   displacement of the caliper piston, m
s          ``distance``               distance travelled, m
λ          ``slip``                   longitudinal slip, –
μ(λ)       ``friction``               tyre–road friction coefficient, –
p_w        ``wheel_cylinder_pressure`` pressure at the wheel cylinder, Pa
T(t)       ``config.delay.at(t)``     pure hydraulic line delay, s
D_v1/D_v2  ``inlet_duty/outlet_duty`` valve duty ratios, – (clipped to [0, 1])
=========  =========================  =========================================

Equations::

    λ    = (v − Φ·x1) / max(v, 0.1 m/s), clipped to [0, 1]
    μ    = D·sin(C·atan(Bλ − E·(Bλ − atan(Bλ))))          (surface at time t)
    p_w  = x2(t − T(t))         (x2(0) for t − T(t) < 0)
    x1'  =  μ·F_z·Φ/J − (k_p/J)·p_w + d1(t)               rad/s²
    v'   = −μ·g·cos θ_r − g·sin θ_r                         m/s²
    F_z  =  m·g·cos θ_r,   θ_r = atan(grade/100)            (the road's grade, positive uphill)
    s'   =  v                                               m/s
    x2'  = −A/(m_c·C_f)·x3 + q(x2, t)                        Pa/s
    x3'  =  A·x2 − (R_d/m_c)·x3 − k_e·x4                    N
    x4'  =  x3/m_c                                          m/s
    q    =  g2(x2)·D_v1 − g3(x2)·D_v2 + d2(t)               valve flow, Pa/s
    g2   =  inlet_gain·sqrt(p0 − x2),  g3 = outlet_gain·sqrt(x2)

Hardware limits the integrator enforces after every sub-step: x2 ∈ [0, p0];
ω ≥ 0 (a locked wheel stays at 0: with ω = 0 and a net braking torque the wheel
is held); v ≥ 0. The 0.1 m/s floor in the slip denominator keeps λ and the
stiffness finite as v → 0 (below it friction fades out as v/0.1).

**[choice]** The caliper starts at rest at its static position for x2(0):
x3(0) = 0, x4(0) = A·x2(0)/k_e (for the paper's x2(0) = 0.01 Pa that is
6·10⁻¹³ m, i.e. the paper's x4(0) = 0).

The brake onset (``PlantConfig.brake_onset``, a free-rolling lead-in): time runs on the
stop's clock, t = 0 at the onset, and the run starts at t = −brake_onset. Before the
onset the driver has not pressed the pedal: no supply pressure, so neither a valve
nor d2 moves the chamber, which holds x2(0) (the hydraulics are not advanced; the
dense history's first segment, the constant x2(0), covers the lead-in). The surfaces,
d1 and the delay T(t) run on the same clock from the run's start (the first surface
extends back over the lead-in). With no lead-in every step is the paper's, bit for bit.

Sensors (``PlantConfig.sensors``, plant_sim.sensors): the ideal preset returns the exact
``SensorReading``; the production preset integrates the wheel angle and returns the
``ProductionReading`` its sensor models make from the step (the state is the same bits
either way).

Discretisation (any dt in (0, 0.02] s, any delay with |dT/dt| < 0.5)
===================================================================

The hydraulics do not depend on the wheel, and the wheel sees the pressure only
through the delay, so a step first advances the hydraulics over the whole step,
recording the exact path of x2 as a dense history, then the wheel and vehicle,
which read p_w = x2(t − T(t)) from it (so dt may exceed the delay, even T = 0).

*Hydraulics: exponential collocation on the caliper modes.* The linear x2–x3–x4
block has eigenvalues 0 (the fluid volume x2 + (A/C_f)·x4, which only the valves
change) and s1,2 = −R_d/(2m_c) ± sqrt(R_d²/(4m_c²) − k_e/m_c − A²/(m_c·C_f))
(≈ −6667 ± 3950j rad/s; real for an overdamped caliper). In modal coordinates
x2 = u0 + Re(u1 + u2), u_j' = s_j·u_j + β_j·q (closed form, from the partial
fractions of the transfer function; β0 + β1 + β2 = 1), the linear part is solved
exactly, so the stiff caliper costs nothing and limits no step. The valve flow q
is taken as the quadratic in time through its values at the start, middle and
end of the sub-step (3-point Lobatto collocation, 4th order); the middle and end
values come from two fixed-point passes, each contracting by ≈ |∂q/∂x2|·h
(≈ 0.02 at 1 ms). Sub-step: h = dt/n, n = max(ceil(dt/1 ms),
ceil(dt·|∂q/∂x2|/0.1)) with x2 and p0 − x2 floored at 10 kPa in that slope (the
sqrt slopes are infinite at 0 and p0: near an empty or full chamber the rule
shortens the sub-step, and x2 is clipped to [0, p0] after it). The weights
e^{s h}, h·φ_k(s h) are cached per h. d2's slow terms (2π·f·dt ≤ 0.5) are
interpolated linearly over the step for q and the caliper modes, which forget
them within 0.15 ms; faster terms are evaluated at the collocation points (with
h ≤ 1/(2π·f)); the fluid volume, a neutral mode where errors would accumulate,
gets d2's exact integral at the end of each step.

*Wheel and vehicle: RK4 with stiffness-chosen sub-steps.* The slip dynamics have
one non-zero Jacobian eigenvalue, −μ'(λ)·(F_z·Φ²/J + g·(1 − λ))/v. Each stretch of
the step is cut into n = ceil(length·κ/θ_w) RK4 sub-steps, κ = max|μ'| over
λ ∈ [0, 1] on the current surface × (F_z·Φ²/J + g) / (the lowest speed the stretch
can reach, ≥ 0.1 m/s), θ_w = 0.6 (RK4 is stable to 2.78): one sub-step per 1 ms at
30 m/s on dry asphalt, ≈ 7 at 3 m/s. RK4 runs on ω̃ = ω − G(t), G the exact
antiderivative of the external acceleration −(k_p/J)·p_w + d1 (from the dense
history and the sines), so the pressure's fast caliper transients are integrated
exactly, not sampled. Stretches end at surface changes and where a valve change
that moves q by more than 1 MPa/s reaches the wheel (τ − T(τ) = its time), so
RK4 never steps across a kink of p_w; a sub-step in which the slip crosses its
clip at 0 is redone as two pieces split at the crossing. After every sub-step
ω ≥ 0 and v ≥ 0 are enforced.

Accuracy (tests/test_plant.py, dt = 1 ms, against scipy Radau at rtol 1e-10 on a
build/hold/dump pattern past the friction peak, with the paper's d1, d2, delay):
|Δx2| ≈ 2 Pa and |Δω| ≈ 3e-4 rad/s (tolerances 1 kPa, 1e-3 rad/s).
Cost (benchmarks/test_plant_bench.py; budget in docs/plant-step.md): about 10–15 µs per
1 ms step at speed, 5–10 μ(λ) evaluations; about 20–30 μ(λ) evaluations per step at 2–5 m/s.

Modules
=======

``plant_sim.hydraulics`` (caliper modes, collocation weights, ``Hydraulics.advance``),
``plant_sim.history`` (``LineDelay``: T, S and its inverse; ``PressureHistory``: the
dense x2 history and its lookups), ``plant_sim.wheel`` (``Wheel.advance``: RK4 with
stiffness-chosen sub-steps, the kink split; ``friction_slope_bound``), ``plant_sim.config``
(``SineSum``: d1 and d2). This module is the ``Plant`` façade and the reference RHS.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from abs_common.frames import PlantTruth, ProductionReading, SensorReading, ValveCommand
from abs_common.params import Surface

from .config import PlantConfig, sine_sum
from .history import MAX_DELAY_RATE, LineDelay, PressureHistory
from .hydraulics import CaliperModes, Hydraulics, caliper_modes, collocation_weights
from .sensors import ProductionSensors, WireLimits, wire_limits
from .wheel import MIN_SLIP_SPEED, Wheel, friction_slope_bound

__all__ = ["Plant", "Reading", "derivatives", "CaliperModes", "caliper_modes", "collocation_weights",
           "friction_slope_bound", "MIN_SLIP_SPEED", "MAX_STEP", "MAX_DELAY_RATE", "KINK_FLOW_JUMP",
           "ONSET_TOLERANCE"]

Reading = SensorReading | ProductionReading
"""What ``Plant.step`` returns: the sensor preset's reading."""

ONSET_TOLERANCE = 1e-6
"""s: a step starting this close before t = 0 starts at the onset (the lead-in's steps add up
to −1e-16 or so; any dt is ≥ 1e-4 s)."""

MAX_STEP = 0.02
"""s: the largest dt ``Plant.step`` accepts."""

KINK_FLOW_JUMP = 1e6
"""Pa/s: a duty change that moves the valve flow q by more than this splits the wheel's
RK4 where it arrives (0.3 % of a full inlet switch at 4 MPa; smaller jumps cost < 1e-5 rad/s)."""


# --------------------------------------------------------------------------- reference RHS

def derivatives(config: PlantConfig, t: float, state: Sequence[float], inlet_duty: float, outlet_duty: float,
                wheel_cylinder_pressure: float) -> list[float]:
    """The right-hand side [x1', v', x2', x3', x4', s'] at time t, for reference integrators.

    ``state`` is (x1, v, x2, x3, x4, distance); ``wheel_cylinder_pressure`` is p_w,
    which the caller takes from its own x2 history (x2(t − T(t))). Duties are
    clipped to [0, 1]; the sqrt arguments are floored at 0; a locked wheel
    (x1 ≤ 0 with x1' < 0) and a stopped vehicle (v ≤ 0) get zero rates, as in
    ``Plant``. The pressure clip of ``Plant`` is not applied, nor the lead-in's
    missing supply pressure (for t ≥ 0 only).
    """
    p = config.params
    x1, v, x2, x3, x4, _ = state
    cos_r = math.cos(config.grade_angle)
    sin_r = math.sin(config.grade_angle)
    d_in = min(max(inlet_duty, 0.0), 1.0)
    d_out = min(max(outlet_duty, 0.0), 1.0)
    surface = config.surface_at(t)
    slip = (v - p.wheel_radius * x1) / max(v, MIN_SLIP_SPEED)
    slip = min(max(slip, 0.0), 1.0)
    mu = surface.friction(slip)
    a = p.piston_area / (p.caliper_mass * p.chamber_compliance)
    dx1 = (mu * p.normal_force * cos_r * p.wheel_radius / p.wheel_inertia
           - p.brake_gain / p.wheel_inertia * wheel_cylinder_pressure + sine_sum(config.d1).at(t))
    if x1 <= 0.0 and dx1 < 0.0:
        dx1 = 0.0
    dv = -mu * p.gravity * cos_r - p.gravity * sin_r if v > 0.0 else 0.0
    flow = (p.inlet_gain * math.sqrt(max(p.supply_pressure - x2, 0.0)) * d_in
            - p.outlet_gain * math.sqrt(max(x2, 0.0)) * d_out + sine_sum(config.d2).at(t))
    dx2 = -a * x3 + flow
    dx3 = p.piston_area * x2 - p.caliper_damping / p.caliper_mass * x3 - p.caliper_stiffness * x4
    dx4 = x3 / p.caliper_mass
    return [dx1, dv, dx2, dx3, dx4, max(v, 0.0)]


# --------------------------------------------------------------------------- the plant

class Plant:
    """The emulated hardware: ``step(command, dt)`` advances it and returns the sensors.

    Pure: no clock, no I/O. ``time`` is the plant's own time, s since the start.
    A façade over ``Hydraulics`` (x2 and the caliper), the ``PressureHistory`` of x2
    they write, and the ``Wheel`` (ω, v, distance) that reads it through the
    ``LineDelay``.
    """

    __slots__ = ("config", "time", "_hydraulics", "_history", "_wheel", "_delay", "_last_duties", "_sensors",
                 "_braking")

    def __init__(self, config: PlantConfig, *, limits: WireLimits | None = None) -> None:
        """``limits``: what the production sensor frame carries (default: the DBC's,
        ``plant_sim.sensors.wire_limits``).

        Raises:
            ConfigError: a delay that changes too fast (``MAX_DELAY_RATE``).
        """
        self.config = config
        p = config.params
        start = config.start_time
        self.time = start
        d = config.delay
        self._delay = LineDelay(d)
        _, s1, s2 = caliper_modes(p).eigenvalues
        x2 = float(config.initial_chamber_pressure)
        self._history = PressureHistory(x2, self._delay, span=d.maximum + 2.0 * MAX_STEP,
                                        s1=s1, s2=s2, p0=p.supply_pressure, start_time=start)
        self._hydraulics = Hydraulics(p, sine_sum(config.d2), x2, self._history)
        v0 = float(config.initial_vehicle_speed)
        w0 = v0 / p.wheel_radius if config.initial_wheel_speed is None else float(config.initial_wheel_speed)
        sensors = config.sensors
        grade = config.grade_angle
        self._wheel = Wheel(p, config.surfaces, sine_sum(config.d1), self._delay, self._history, w0, v0,
                            grade_angle=grade, record_angle=sensors.production)
        self._last_duties: tuple[float, float] | None = None
        self._braking = start > -ONSET_TOLERANCE
        self._sensors: ProductionSensors | None = None
        if sensors.production:
            wheel = self._wheel
            force = -wheel.surface.friction(wheel.slip()) * p.gravity * math.cos(grade)
            self._sensors = ProductionSensors(sensors, limits if limits is not None else wire_limits(), start=start,
                                              gravity=p.gravity, grade_sin=math.sin(grade), x2=x2,
                                              specific_force=force)

    # ------------------------------------------------------------------ public

    @property
    def state(self) -> tuple[float, float, float, float, float, float]:
        """(x1, v, x2, x3, x4, distance) now."""
        x3, x4 = self._hydraulics.caliper()
        wheel = self._wheel
        return (wheel.w, wheel.v, self._hydraulics.x2, x3, x4, wheel.distance)

    @property
    def friction_evaluations(self) -> int:
        """μ(λ) evaluations so far (for the benchmark)."""
        return self._wheel.evaluations

    @property
    def hydraulic_substeps(self) -> int:
        """Hydraulic sub-steps so far (for the benchmark)."""
        return self._hydraulics.substeps

    @property
    def history_segments(self) -> int:
        """Segments in the dense x2 history (bounded: about (T_max + 2·MAX_STEP)/sub-step)."""
        return len(self._history)

    @property
    def surface(self) -> Surface:
        """The road surface under the wheel now."""
        return self._wheel.surface

    @property
    def braking(self) -> bool:
        """The brake onset has passed: the supply pressure is there."""
        return self._braking

    @property
    def wheel_angle(self) -> float:
        """θ of the wheel since the start, rad (integrated with the production sensors only; else 0)."""
        return self._wheel.angle

    def reading(self) -> Reading:
        """The sensors' newest sample (the one the last step returned, or the start's), without stepping."""
        sensors = self._sensors
        if sensors is not None:
            return sensors.last
        return SensorReading(self._wheel.w, self._hydraulics.x2, self._wheel.v)

    def truth(self) -> PlantTruth:
        """What no sensor measures, now."""
        x3, x4 = self._hydraulics.caliper()
        wheel = self._wheel
        slip = wheel.slip()
        s = wheel.surface
        return PlantTruth(
            time=self.time, slip=slip, friction=s.friction(slip), surface_code=s.code, surface_name=s.name,
            wheel_cylinder_pressure=self.wheel_cylinder_pressure(self.time), caliper_momentum=x3,
            caliper_displacement=x4, distance=wheel.distance, vehicle_speed=wheel.v,
        )

    def metrics_row(self) -> tuple[float, float, float, float]:
        """(time, slip, vehicle speed, distance) now: the truth a stop's metrics need, without
        building a PlantTruth (the offline runner's lean trace)."""
        wheel = self._wheel
        return self.time, wheel.slip(), wheel.v, wheel.distance

    @property
    def vehicle_speed(self) -> float:
        """v now, m/s (truth)."""
        return self._wheel.v

    def wheel_cylinder_pressure(self, t: float) -> float:
        """p_w(t) = x2(t − T(t)) from the history, for t in the last ~MAX_STEP of the run, Pa."""
        return self._history.x2_at(t - self.config.delay.at(t))

    def step(self, command: ValveCommand, dt: float) -> Reading:
        """Hold ``command`` for ``dt`` s (0 < dt ≤ MAX_STEP) and return the sensors after it
        (before the brake onset the command moves nothing: there is no supply pressure).

        Raises:
            ValueError: dt out of range, or a duty that is not a finite number.
        """
        if not 0.0 < dt <= MAX_STEP:
            raise ValueError(f"dt: expected a step in (0, {MAX_STEP}] s, but got {dt!r}")
        # Plain floats on the hot path (a numpy scalar would make every operation ~5× slower).
        dt = float(dt)
        d_in = float(command.inlet_duty)
        d_out = float(command.outlet_duty)
        if not (math.isfinite(d_in) and math.isfinite(d_out)):
            raise ValueError(f"valve duties: expected finite numbers, but got {d_in!r}, {d_out!r}")
        d_in = 0.0 if d_in < 0.0 else (1.0 if d_in > 1.0 else d_in)
        d_out = 0.0 if d_out < 0.0 else (1.0 if d_out > 1.0 else d_out)
        t0 = self.time
        t1 = t0 + dt
        hydraulics = self._hydraulics
        wheel = self._wheel
        if not self._braking:
            if t0 <= -ONSET_TOLERANCE:
                return self._lead_in_step(t0, t1, dt)
            self._braking = True
        last = self._last_duties
        if last is None:
            wheel.add_kink(t0)
        elif d_in != last[0] or d_out != last[1]:
            # The valve flow q jumps here, so x2' does: split the wheel's RK4 where this
            # reaches the wheel, unless the jump is too small to matter.
            x2 = hydraulics.x2
            jump = ((d_in - last[0]) * hydraulics.inlet_gain * math.sqrt(hydraulics.supply_pressure - x2)
                    - (d_out - last[1]) * hydraulics.outlet_gain * math.sqrt(x2))
            if jump > KINK_FLOW_JUMP or jump < -KINK_FLOW_JUMP:
                wheel.add_kink(t0)
        self._last_duties = (d_in, d_out)
        hydraulics.advance(t0, dt, d_in, d_out)
        sensors = self._sensors
        if sensors is None:
            wheel.advance(t0, t1)
            self.time = t1
            return SensorReading(wheel.w, hydraulics.x2, wheel.v)
        v0 = wheel.v
        wheel.advance(t0, t1)
        self.time = t1
        assert wheel.knots is not None
        return sensors.sample(wheel.knots, t1, hydraulics.x2, v0, wheel.v, dt)

    def _lead_in_step(self, t0: float, t1: float, dt: float) -> Reading:
        """A step before the onset: the chamber holds (no supply), the wheel rolls on."""
        wheel = self._wheel
        v0 = wheel.v
        wheel.advance(t0, t1)
        self.time = t1
        sensors = self._sensors
        if sensors is None:
            return SensorReading(wheel.w, self._hydraulics.x2, wheel.v)
        assert wheel.knots is not None
        return sensors.sample(wheel.knots, t1, self._hydraulics.x2, v0, wheel.v, dt)
