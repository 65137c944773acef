"""Sensor plausibility: is what the ECU measures something a braked wheel can do?

Pure floats, one ``update`` per fresh sensor sample (no clock, no I/O). The ECU's core
(``ecu.core.EcuCore``) runs it on every braking step after the slip-target estimator
(whose friction observer gives μ̂, the filtered wheel acceleration ω̇_f and the delayed
pressure p_w) and before the controller; a confirmed fault (``fault``, a ``Dtc`` value)
latches the core in FAILSAFE (base braking) and the node's supervisor puts the DTC on the
bus (docs/safe-states.md). The checks only read: without a fault the controller's numbers
are those of a core without them, bit for bit.

The wheel (x1' = μ·F_z·Φ/J − (k_p/J)·p_w + d1, ω = x1, Φ the wheel radius, J its inertia,
F_z = m·g, k_p the brake gain, p_w = x2(t − T) the delayed chamber pressure, |d1| ≤ d̄):
with 0 ≤ μ ≤ μ_max and the nominal J, k_p, F_z known to a relative ``model_margin`` m,

    −(1 + m)·k_p·p_hi/J − d̄  ≤  ω'  ≤  (1 + m)·μ_max·F_z·Φ/J + d̄          (1)

p_hi the largest measured pressure over the last 128–256 samples (longer than any delay T
plus the oldest edge age the production frame carries).
Checks, each confirmed by a count of samples in a row (``PlausibilityParams``):

jump (wheel speed)
    The innovation e = ω − max(ω_a + ω̇_a·(t − t_a), 0) of a sample against the prediction from
    the anchor a (the last plausible sample, its friction estimate's ω̇_f) must stay within
    ``jump_rate``·(t − t_a) + the measurement's allowance. ω' − ω̇_f = (F_z·Φ·(μ − μ̂) −
    k_p·(p_w − p̂_w))/J + d1 − d̂1 is bounded by (1)'s width in the worst case; the friction
    estimate follows the torque balance within its filter's time, so ``jump_rate`` (3000
    rad/s², the friction term's full range plus twice d̄, about twice the largest |ω' − ω̇_f|
    of the shipped no-fault runs) bounds it in practice. ``jump_cycles`` samples in a row
    outside: a step or a spike that stays (a single outlier is forgiven: the next sample is
    back inside the grown envelope).
noise (wheel speed)
    White measurement noise n makes successive one-step innovations anti-correlated
    (e_k = n_k − n_(k−1) + …, so E[e_k·e_(k−1)] = −σ²) where a wheel's own dynamics make
    them of one sign for many steps. Each innovation is scaled by its bound (``jump_rate``·Δt
    + the allowance, Δt the time since the previous sample; clipped to ±1, so that one outlier
    weighs as one), and the exponential average of
    −ẽ_k·ẽ_(k−1) (weight ``noise_weight``) above ``noise_threshold`` (``edge_noise_threshold``
    on the production preset's edge periods) for ``noise_cycles`` samples.
stuck (wheel speed)
    The same ω for ``frozen_cycles`` samples, the wheel turning (ω > ``min_wheel_speed``),
    the vehicle faster than ``frozen_min_speed``, while its speed changed by more than
    ``frozen_min_change``·Φ: a rolling wheel follows the vehicle. A braked wheel *can* hold
    its speed within the bus's 0.01 rad/s for a while when its slip rises slowly (the
    evaluation family has such holds of up to 41 samples above 5 m/s), so the count is
    set above them and inside the 50 ms target: a thin margin (docs/plausibility.md).
edges overdue (production preset: the tone wheel)
    From the speed ω_e of the last edge period, the wheel decelerating at most at (1)'s
    lower bound a must turn one more pitch 2π/N (with ``edge_margin``) by
    t = (ω_e − sqrt(ω_e² − 2·a·P))/a, if ω_e² > 2·a·P (else it may stop first: no verdict).
    An edge older than that for ``edge_cycles`` cycles: the edges stopped while the wheel turns.
friction range (pressure)
    μ̂ = (J·ω̇_f + k_p·p_w)/(F_z·Φ) must lie in [−δ, (1 + m)·μ_max + δ], δ = ``friction_margin``
    + m·k_p·p_w/(F_z·Φ) + d̄·J/(F_z·Φ), for ``friction_cycles`` samples in a row, while the
    wheel turns (ω > ``min_wheel_speed``) and has turned for 64 samples (the observer's
    filter settled): a pressure offset moves μ̂ by k_p·Δp/(F_z·Φ). A locked wheel is
    excluded: the brake then holds it with less than k_p·p_w, the balance does not apply.
    Either sensor can cause it; the wheel's own checks fire first on a wheel fault, so it
    is the pressure's DTC.
stuck (pressure)
    The same pressure for ``pressure_frozen_cycles`` samples while the valves' flow
    (x2' = D1·g2·sqrt(p0 − x2) − D2·g3·sqrt(x2) + d2, |d2| ≤ ``pressure_disturbance``·g2·
    sqrt(p0 − 4 MPa), with the command that acted on each sample) says it moved by more
    than ``pressure_min_change``, the pressure above ``pressure_min`` (below it the driver may
    not brake: no flow reaches the chamber whatever the valves) and below
    ``pressure_ceiling``·p0 (a plant that de-energised its valves sits near p0 and applies
    the ECU's commands only once it takes them again).
stuck (accelerometer, production preset)
    The same reading for ``accel_frozen_cycles`` samples: a live accelerometer's noise is
    larger than its 1 mm/s² step.

The confirming check's name is ``check``; ``confirmed_at`` its sample time (s, own count).
"""

from __future__ import annotations

import math

from abs_common.wire import Dtc

from .plausibility_params import DEFAULT_PLAUSIBILITY, PlausibilityParams

__all__ = ["ACCELEROMETER", "PRESSURE", "WHEEL_SPEED", "PlausibilityMonitor", "PlausibilityParams"]

WHEEL_SPEED = int(Dtc.WHEEL_SPEED_IMPLAUSIBLE)
PRESSURE = int(Dtc.PRESSURE_IMPLAUSIBLE)
ACCELEROMETER = int(Dtc.ACCELEROMETER_IMPLAUSIBLE)

_BUCKET = 128
"""Samples in each half of the pressure maximum's window (128 ms at 1 ms: longer than any
delay plus the longest edge age the frame carries, 65.5 ms)."""
_WARMUP = 64
"""Samples before the friction range is judged (the observer's filter settles in 4τ = 32 ms)."""


class PlausibilityMonitor:
    """The checks of the module docstring on one wheel. ``pitch``: the tone wheel's 2π/N (rad)
    for the production preset's edge check (0: none). After ``update``/``update_edges``:
    ``fault`` (0 or the Dtc value of the confirmed fault; it stays until ``reset``),
    ``check`` (its name), ``confirmed_at`` (s)."""

    def __init__(self, params: PlausibilityParams = DEFAULT_PLAUSIBILITY, pitch: float = 0.0) -> None:
        self.params = params
        self.pitch = pitch
        model = params.model
        m = params.model_margin
        inertia = model.wheel_inertia
        grip = model.normal_force * model.wheel_radius           # F_z·Φ, N·m per unit μ
        self._brake = (1.0 + m) * model.brake_gain / inertia    # (1 + m)·k_p/J, rad/s² per Pa
        self._accel_high = (1.0 + m) * params.friction_max * grip / inertia + params.disturbance_bound
        self._friction_scale = model.brake_gain / grip           # k_p/(F_z·Φ), per Pa
        self._friction_high = (1.0 + m) * params.friction_max
        self._friction_slack = params.friction_margin + params.disturbance_bound * inertia / grip
        self._model_margin = m
        self._d_bar = params.disturbance_bound
        self._radius = model.wheel_radius
        self._jump_rate = params.jump_rate
        self._allowance = params.speed_allowance
        self._relative = params.relative_allowance
        self._jump_cycles = params.jump_cycles
        self._noise_threshold = params.edge_noise_threshold if pitch > 0.0 else params.noise_threshold
        self._pressure_min = params.pressure_min
        self._pressure_max = params.pressure_ceiling * model.supply_pressure
        self._noise_weight = params.noise_weight
        self._noise_cycles = params.noise_cycles
        self._frozen_cycles = params.frozen_cycles
        self._frozen_change = params.frozen_min_change * model.wheel_radius
        self._frozen_speed = params.frozen_min_speed
        self._min_wheel = params.min_wheel_speed
        self._edge_angle = pitch * (1.0 + params.edge_margin)
        self._edge_cycles = params.edge_cycles
        self._friction_cycles = params.friction_cycles
        self._pressure_cycles = params.pressure_frozen_cycles
        self._pressure_change = params.pressure_min_change
        self._accel_cycles = params.accel_frozen_cycles
        self._supply = model.supply_pressure
        self._inlet = (1.0 - m) * model.inlet_gain
        self._outlet = (1.0 - m) * model.outlet_gain
        self._d2_bar = params.pressure_disturbance * model.inlet_gain * math.sqrt(max(model.supply_pressure - 4e6, 0.0))
        self.reset()

    def reset(self) -> None:
        """A new stop (or a restarted ECU): every count, the latched fault too."""
        self.fault = 0
        self.check = ""
        self.confirmed_at = math.nan
        self.time = 0.0
        self.samples = 0
        self._p_max_now = 0.0            # the pressure maximum's two buckets
        self._p_max_before = 0.0
        self._bucket_left = _BUCKET
        self.resync()

    def resync(self) -> None:
        """Start the evidence afresh (not a latched fault): after a gap in which the ECU's
        commands were not in force (the supervisor held the pressure or braked on its own),
        the checks' history of samples and commands says nothing about the next one."""
        # The wheel-speed samples: the anchor (last plausible) and the previous one.
        self._has_anchor = False
        self._anchor_confirmed = False   # a sample inside its envelope has followed the anchor
        self._anchor_t = self._anchor_w = self._anchor_a = 0.0
        self._prev_t = self._prev_w = self._prev_a = self._prev_e = 0.0
        self._jump_out = 0
        self._noise = 0.0
        self._noise_run = 0
        self._frozen_w = math.nan
        self._frozen_v = 0.0
        self._frozen_run = 0
        self._edge_run = 0
        self._edge_speed = 0.0           # the period speed the newest edge gave (0: below the low-speed limit)
        self._friction_run = 0
        self._rolling = 0                # samples in a row with the wheel turning (not locked)
        self._pressure_prev = math.nan
        self._pressure_run = 0
        self._pressure_moved = 0.0
        self._accel_prev = math.nan
        self._accel_run = 0

    # -- the entry points ------------------------------------------------------------------
    def update(self, h: float, wheel_speed: float, wheel_acceleration: float, pressure: float,
               wheel_cylinder_pressure: float, vehicle_speed: float, friction: float,
               inlet_duty: float, outlet_duty: float) -> int:
        """One fresh sample of the ideal preset, ``h`` s after the previous one: ω (rad/s),
        the friction observer's ω̇_f (rad/s²), the measured x2 and the delayed p_w (Pa), v
        (m/s), μ̂, and the valve duties that acted over the sample's step. Returns ``fault``."""
        if self.fault:
            return self.fault
        t = self.time + h
        self.time = t
        self.samples += 1
        self._wheel_sample(t, wheel_speed, wheel_acceleration)
        if self.fault:
            return self.fault
        # stuck: the same speed to the bit while the vehicle's speed moved.
        if wheel_speed == self._frozen_w:
            self._frozen_run += 1
            if (self._frozen_run >= self._frozen_cycles and wheel_speed > self._min_wheel
                    and vehicle_speed > self._frozen_speed
                    and abs(vehicle_speed - self._frozen_v) > self._frozen_change):
                return self._confirm(WHEEL_SPEED, "wheel speed stuck", t)
        else:
            self._frozen_w = wheel_speed
            self._frozen_v = vehicle_speed
            self._frozen_run = 0
        self._rolling = self._rolling + 1 if wheel_speed > self._min_wheel else 0
        return self._pressure(h, t, pressure, wheel_cylinder_pressure, friction, inlet_duty, outlet_duty)

    def update_edges(self, h: float, new_edge: bool, edge_speed: float, edge_time: float, edge_age: float,
                     wheel_acceleration: float, pressure: float, wheel_cylinder_pressure: float,
                     friction: float, acceleration: float, inlet_duty: float, outlet_duty: float) -> int:
        """One fresh sample of the production preset, ``h`` s after the previous one:
        ``new_edge`` (the frame brought an edge), the last edge period's speed ω_e (rad/s)
        and the middle of its window (s, on the pipeline's time base, which starts at the first
        frame; ``time`` here starts at the first braking sample: only differences of edge times
        are used, so the two never mix), the newest
        edge's age (s), ω̇_f, x2 and p_w (Pa), μ̂, the accelerometer (m/s²), the duties.
        Returns ``fault``."""
        if self.fault:
            return self.fault
        t = self.time + h
        self.time = t
        self.samples += 1
        if new_edge:
            self._edge_speed = edge_speed
            if edge_speed > 0.0:
                self._wheel_sample(edge_time, edge_speed, wheel_acceleration)
                if self.fault:
                    return self.fault
        # edges overdue: the wheel, slowing at most at (1)'s bound from the speed its newest
        # edge gave, must have turned a pitch.
        w = self._edge_speed
        if self._edge_angle > 0.0 and w > self._min_wheel:
            decel = self._brake * self._p_max() + self._d_bar
            w0 = w - 0.5 * decel * self.pitch / w          # the period's mean is half a pitch old
            reach = w0 * w0 - 2.0 * decel * self._edge_angle
            if w0 > 0.0 and reach > 0.0:
                latest = (w0 - math.sqrt(reach)) / decel if decel > 0.0 else self._edge_angle / w0
                if edge_age > latest:
                    self._edge_run += 1
                    if self._edge_run >= self._edge_cycles:
                        return self._confirm(WHEEL_SPEED, "wheel edges stopped", t)
                else:
                    self._edge_run = 0
            else:
                self._edge_run = 0
        # accelerometer stuck.
        if acceleration == self._accel_prev:
            self._accel_run += 1
            if self._accel_run >= self._accel_cycles:
                return self._confirm(ACCELEROMETER, "accelerometer stuck", t)
        else:
            self._accel_prev = acceleration
            self._accel_run = 0
        turning = self._edge_speed > self._min_wheel and edge_age * self._min_wheel < self.pitch
        self._rolling = self._rolling + 1 if turning else 0
        return self._pressure(h, t, pressure, wheel_cylinder_pressure, friction, inlet_duty, outlet_duty)

    # -- pieces -------------------------------------------------------------------------------
    def _wheel_sample(self, t: float, w: float, a: float) -> None:
        """jump and noise on one wheel-speed sample (t, ω, ω̇_f); ω̇_f is held within (1) (an
        outlier the filter took in must not carry the predictions past what a wheel can do)."""
        if a > self._accel_high:
            a = self._accel_high
        else:
            low = -self._brake * self._p_max() - self._d_bar
            if a < low:
                a = low
        if not self._has_anchor:
            self._has_anchor = True
            self._anchor_t = self._prev_t = t
            self._anchor_w = self._prev_w = w
            self._anchor_a = self._prev_a = a
            self._prev_e = 0.0
            return
        allowance = self._allowance + self._relative * w
        span = t - self._anchor_t
        predicted = self._anchor_w + self._anchor_a * span
        e = w - (predicted if predicted > 0.0 else 0.0)          # a wheel does not turn backwards
        if abs(e) > self._jump_rate * span + allowance and self._anchor_confirmed:
            self._jump_out += 1
            if self._jump_out >= self._jump_cycles:
                self._confirm(WHEEL_SPEED, "wheel speed jump", t)
                return
        else:
            # Inside (or the anchor itself unconfirmed, the first sample after a start or a
            # resync, which may be the odd one): this sample is the anchor.
            self._anchor_confirmed = abs(e) <= self._jump_rate * span + allowance
            self._jump_out = 0
            self._anchor_t = t
            self._anchor_w = w
            self._anchor_a = a
        step = t - self._prev_t
        predicted = self._prev_w + self._prev_a * step
        e1 = (w - (predicted if predicted > 0.0 else 0.0)) / (self._jump_rate * step + allowance)
        if e1 > 1.0:                     # beyond its bound: the jump check's, one outlier counts once
            e1 = 1.0
        elif e1 < -1.0:
            e1 = -1.0
        noise = self._noise + self._noise_weight * (-e1 * self._prev_e - self._noise)
        self._noise = noise
        if noise > self._noise_threshold:
            self._noise_run += 1
            if self._noise_run >= self._noise_cycles:
                self._confirm(WHEEL_SPEED, "wheel speed noise", t)
                return
        else:
            self._noise_run = 0
        self._prev_t = t
        self._prev_w = w
        self._prev_a = a
        self._prev_e = e1

    def _p_max(self) -> float:
        before = self._p_max_before
        now = self._p_max_now
        return now if now > before else before

    def _pressure(self, h: float, t: float, p: float, p_w: float, friction: float, inlet: float,
                  outlet: float) -> int:
        """The pressure maximum's window, the friction range, the pressure stuck."""
        if p > self._p_max_now:
            self._p_max_now = p
        self._bucket_left -= 1
        if self._bucket_left <= 0:
            self._p_max_before = self._p_max_now
            self._p_max_now = p
            self._bucket_left = _BUCKET
        if self._rolling > _WARMUP:
            slack = self._friction_slack + self._model_margin * self._friction_scale * (p_w if p_w > 0.0 else 0.0)
            if friction < -slack or friction > self._friction_high + slack:
                self._friction_run += 1
                if self._friction_run >= self._friction_cycles:
                    return self._confirm(PRESSURE, "friction estimate out of range", t)
            else:
                self._friction_run = 0
        if p == self._pressure_prev and self._pressure_min < p < self._pressure_max:
            head = self._supply - p
            flow = inlet * self._inlet * math.sqrt(head if head > 0.0 else 0.0) \
                - outlet * self._outlet * math.sqrt(p if p > 0.0 else 0.0)
            moved = (flow if flow > 0.0 else -flow) - self._d2_bar
            if moved > 0.0:
                self._pressure_moved += moved * h
            self._pressure_run += 1
            if self._pressure_run >= self._pressure_cycles and self._pressure_moved > self._pressure_change:
                return self._confirm(PRESSURE, "pressure stuck", t)
        else:
            self._pressure_prev = p
            self._pressure_run = 0
            self._pressure_moved = 0.0
        return 0

    def _confirm(self, dtc: int, check: str, t: float) -> int:
        self.fault = dtc
        self.check = check
        self.confirmed_at = t
        return dtc
