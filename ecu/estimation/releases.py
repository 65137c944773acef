"""Spin-up releases: a brief, controlled pressure release that lets the braked wheel roll
freely, so that its speed anchors the vehicle reference speed again.

A slip controller that holds a constant slip never lets the wheel spin up, and between
anchors v̂ drifts with the integral of the accelerometer offset's error (what the lead-in
could not measure: an uphill grade, a slope its data did not show). When the filter's own
1σ relative to v̂ exceeds ``budget``, this layer (not the controller: every controller gets
the same releases) takes the valves for one release:

1. dump: inlet closed, outlet open (``RELEASE_COMMAND``); the controller is not stepped
   (its state waits: no integrator winds up on a wheel it does not command);
2. the wheel spins up once the wheel-cylinder pressure p_w = x2(t − T) has fallen. It rolls
   on the road when p_w (low-passed against the sensor's noise) has been below ``anchor_pressure``
   for ``low_time``
   (little brake torque left: 10 kPa leaves a slip of ≈ 0.3 % on ice, whose μ'(0) is 0.8,
   ≈ 0.08 % on snow, ≈ 0.01 % on asphalt) and it moves with the road,
   |Φ·ω' − v̂'| < ``rolling_acceleration``: a wheel that still slips by λ accelerates faster
   than the road by ≈ Φ²·F_z·μ'(0)·λ/J (≈ 1.8 m/s² per 0.1 % on snow, μ'(0) = 3; ≈ 11 m/s²
   on dry asphalt), and the paper's d1 moves a free wheel by up to Φ·10 = 3 m/s², so the
   test passes at a residual slip of ≈ 0.1–0.2 % on snow, less on asphalt;
3. anchor: Φ·ω is then the vehicle speed, variance ``anchor_sigma``² + (``anchor_relative``·v̂)²
   + (disturbance·``disturbance_time``)² (a free wheel's disturbance measured in the lead-in),
   if ω rests on a recent edge and lies within ``gate``·σ + ``gate_fraction``·v̂ of v̂;
4. restore: inlet open, outlet closed, until the chamber is back at ``restore_fraction`` of
   its pressure before the release (or ``restore_timeout``), so the controller resumes where
   it left off, with the pressure it had, on a wheel that rolls. The inlet's duty is the one
   that closes the gap in ``restore_time`` at the inlet's nominal rate (full duty fills
   0.25 MPa a millisecond: on ice, whose wheel holds at 0.4 MPa, a full-duty restore seen
   through the sensor's lag would overshoot to 1.8 MPa and lock the wheel). Then a hold
   (both valves closed) for ``hold`` s, about the line's delay, so the wheel feels the
   pressure and slips again before the controller, whose state waited through the release,
   takes over: handed a free-rolling wheel it would command a pressure far above the one it
   had (on ice 1.8 MPa, four times the holding pressure).

A release that finds no free rolling within ``timeout`` restores without an anchor. The
anchor test runs on every braking step: whenever p_w falls below ``anchor_pressure`` on its
own (a controller's dump, the rule-based ABS's every cycle, or a controller that let go of
a wheel it believed slipping), the wheel rolling with the road there is an anchor too, at no
cost; once per such episode (re-armed when p_w exceeds ``rearm_pressure``): an unbraked wheel
may drift off the road later (on an uphill grade it keeps its speed while the car slows).
Such an anchor is less sure than a release's (an oscillating wheel that still slips can pass
the test at a turning point): the filter weighs one far below v̂ at its gate and the
pipeline answers it with a release (``request``: whatever σ says; its dump anchors again).
No release below ``min_speed``, in the first ``settle`` seconds of braking, within
``min_interval`` of the last one, or after ``max_releases``. A probe (``probe``: an ECU that
starts braking with no lead-in, where v̂ is not known, docs/estimation.md) is a requested
release that the first two rules do not hold back: it dumps at once, whatever v̂ says, and
is asked for again after each release until an anchor comes. Every release's braking time
counts in the stop's metrics like any other (docs/estimation.md has the trade-off measured).

ω' is the difference of the measured ω over ``acceleration_span`` s, or 3 edge periods if
that is longer (a speed that changes only at edges does not look level between them, and
a few periods average the teeth's pitch errors where they are not learned yet). Known and
left as it is: the difference reaches one step further back than it divides by (the ring's
head holds the previous step's ω), so ω' reads (n + 1)/n high, about 10 % at the 10 ms
span. The rolling test's threshold was chosen with it; mending it changes every production
stop and wants that threshold chosen again on the tuning family (docs/estimation.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import ClassVar

from abs_common.frames import AbsMode, ValveCommand
from abs_common.params import Params, require_int, require_range

_RING = 64
"""Steps of ω the rolling test keeps (its longest span)."""

RELEASE_COMMAND = ValveCommand(0.0, 1.0, AbsMode.ACTIVE)
"""The dump phase of a release: inlet closed, outlet open."""

HOLD_COMMAND = ValveCommand(0.0, 0.0, AbsMode.ACTIVE)
"""The hold after the restore: both valves closed while the line delivers the pressure."""

RESTORE_COMMAND = ValveCommand(1.0, 0.0, AbsMode.ACTIVE)
"""The restore phase at full inlet (its duty is lowered to reach the pressure in ``restore_time``)."""


class ReleasePhase(IntEnum):
    IDLE = 0
    DUMP = 1
    RESTORE = 2
    HOLD = 3


@dataclass(frozen=True, slots=True)
class ReleaseParams(Params):
    """When and how to release (see the module docstring).

    max_releases: per stop (0: never). budget: relative 1σ of v̂ that asks for one.
    min_speed: m/s. settle: s of braking before the first. min_interval: s between two.
    anchor_pressure: Pa of p_w below which the wheel may roll freely, for at least low_time
    s (the true line delay may exceed the nominal one the estimate of p_w uses: 5 ms late
    on a dump from 0.4 MPa is 40 kPa, a slip of 1 % on ice). rearm_pressure: Pa of
    p_w above which a new low-pressure episode may anchor again. rolling_acceleration:
    m/s², the largest |Φ·ω' − v̂'| of a rolling wheel. acceleration_span: s. timeout: s,
    the longest dump. restore_fraction: of the pressure before the release. restore_time: s,
    the time the restore's inlet duty aims at. restore_timeout: s, the longest restore.
    hold: s, the hold after it. anchor_sigma (m/s), anchor_relative (–): the anchor's 1σ.
    gate, gate_fraction: an anchor farther from v̂ than gate·σ (σ of the difference) plus
    gate_fraction·v̂ is refused (a gross outlier; the rolling test is what rejects a wheel
    that still slips, and a v̂ that drifted by tens of per cent must still be caught).
    disturbance_time: s; a disturbance that moves a free wheel at a m/s² (RMS, measured in
    the lead-in) may have carried it a·disturbance_time off the road by the time it passes
    the rolling test (the wheel turns round above the road too): that is in the anchor's σ.
    probe_timeout: s, the longest dump of a probe (``SpinUpRelease.probe``), whose wheel may
    start locked under a full chamber: from the supply pressure the chamber empties in ≈ 0.1 s,
    p_w follows a line delay later, and a locked wheel spins up to 40 m/s on snow in ≈ 0.25 s.
    """

    _key_prefix: ClassVar[str] = "releases"

    max_releases: int = 3
    budget: float = 0.015
    min_speed: float = 8.0
    settle: float = 0.3
    min_interval: float = 0.5
    anchor_pressure: float = 1e4
    low_time: float = 0.01
    rearm_pressure: float = 2e5
    rolling_acceleration: float = 2.5
    acceleration_span: float = 0.01
    timeout: float = 0.2
    restore_fraction: float = 0.9
    restore_time: float = 0.01
    restore_timeout: float = 0.05
    hold: float = 0.025
    anchor_sigma: float = 0.01
    anchor_relative: float = 0.002
    gate: float = 4.0
    gate_fraction: float = 0.3
    disturbance_time: float = 0.01
    probe_timeout: float = 0.6

    def __post_init__(self) -> None:
        require_int("releases.max_releases", self.max_releases, 0, 1000)
        require_range("releases.budget", self.budget, 0.0, 1.0, low_open=True)
        require_range("releases.min_speed", self.min_speed, 0.0, 100.0)
        require_range("releases.settle", self.settle, 0.0, 100.0)
        require_range("releases.min_interval", self.min_interval, 0.0, 100.0)
        require_range("releases.anchor_pressure", self.anchor_pressure, 0.0, 2.5e7, low_open=True)
        require_range("releases.low_time", self.low_time, 0.0, 1.0)
        require_range("releases.rearm_pressure", self.rearm_pressure, self.anchor_pressure, 2.5e7)
        require_range("releases.rolling_acceleration", self.rolling_acceleration, 0.0, 1e3, low_open=True)
        require_range("releases.acceleration_span", self.acceleration_span, 0.0, 0.05, low_open=True)
        require_range("releases.timeout", self.timeout, 0.0, 10.0, low_open=True)
        require_range("releases.restore_fraction", self.restore_fraction, 0.0, 1.0)
        require_range("releases.restore_time", self.restore_time, 0.0, 1.0, low_open=True)
        require_range("releases.restore_timeout", self.restore_timeout, 0.0, 10.0)
        require_range("releases.hold", self.hold, 0.0, 1.0)
        require_range("releases.anchor_sigma", self.anchor_sigma, 0.0, 10.0, low_open=True)
        require_range("releases.anchor_relative", self.anchor_relative, 0.0, 1.0)
        require_range("releases.gate", self.gate, 0.0, 1000.0, low_open=True)
        require_range("releases.gate_fraction", self.gate_fraction, 0.0, 10.0)
        require_range("releases.disturbance_time", self.disturbance_time, 0.0, 10.0)
        require_range("releases.probe_timeout", self.probe_timeout, 0.0, 10.0, low_open=True)

    def anchor_variance(self, speed: float, disturbance: float = 0.0) -> float:
        """An anchor's variance at v̂ = ``speed`` with a free wheel disturbed at ``disturbance``
        m/s² (RMS): anchor_sigma² + (anchor_relative·v̂)² + (disturbance·disturbance_time)², m²/s²."""
        rel = self.anchor_relative * speed
        dist = disturbance * self.disturbance_time
        return self.anchor_sigma * self.anchor_sigma + rel * rel + dist * dist


class SpinUpRelease:
    """``update(...)`` once a braking step returns the release's valve command for this step,
    or None when the controller has the valves.

    After an ``update`` with ``anchor_ready``, ``anchor_speed`` and ``anchor_variance`` are the
    measurement for the reference speed. ``count`` releases so far, ``anchored`` anchors in
    all, ``spontaneous`` of them outside a release, ``time_released`` s with the valves;
    ``probing``: the release running now is a probe (``probe``).
    """

    __slots__ = (
        "_armed",
        "_dt",
        "_head",
        "_last_end",
        "_low_since",
        "_pressure_before",
        "_probe",
        "_requested",
        "_restore_started",
        "_same",
        "_started",
        "_steps",
        "_wheel",
        "anchor_ready",
        "anchor_speed",
        "anchor_variance",
        "anchored",
        "count",
        "disturbance",
        "params",
        "phase",
        "pressure_margin",
        "slip_sigma",
        "probing",
        "spontaneous",
        "time_released",
    )

    def __init__(self, params: ReleaseParams = ReleaseParams()) -> None:
        self.params = params
        self.reset()

    def reset(self) -> None:
        self.phase = ReleasePhase.IDLE
        self.count = 0
        self.anchored = 0
        self.spontaneous = 0
        self.time_released = 0.0
        self.anchor_ready = False
        self.anchor_speed = math.nan
        self.anchor_variance = math.nan
        self._started = -math.inf
        self._last_end = -math.inf
        self._restore_started = -math.inf
        self._pressure_before = 0.0
        self._wheel: list[float] = []      # ω over the last _RING steps
        self._steps: list[float] = []      # the step length (s) that ended at each of them
        self._same = 0                     # the newest steps of length _dt, this one included
        self._head = 0
        self._armed = False
        self._low_since = math.inf
        self._requested = False
        self._probe = False                # a probe is asked for until an anchor comes
        self.probing = False
        self._dt = -1.0
        self.disturbance = 0.0             # m/s², RMS; the lead-in's (the pipeline sets it)
        self.pressure_margin = 0.0         # Pa the pressure zero may be off (the pipeline sets it)
        self.slip_sigma = 0.0              # 1σ of the slip a free wheel may keep then (the pipeline sets it)

    @property
    def active(self) -> bool:
        return self.phase is not ReleasePhase.IDLE

    def update(self, braking_time: float, speed: float, sigma: float, wheel_speed: float, wheel_radius: float,
               wheel_cylinder_pressure: float, pressure: float, dt: float, edge_period: float = 0.0,
               road_acceleration: float = 0.0, fresh: bool = True,
               inlet_rate: float = math.inf) -> ValveCommand | None:
        """One braking step: ``braking_time`` s since the brake came on, v̂ and its 1σ (m/s),
        the measured ω (rad/s), Φ (m), p_w and the chamber pressure x2 (Pa), dt (s), the time
        between two edges at this speed (s), v̂' (m/s²); ``fresh``: ω rests on a recent edge
        (a held or bounded speed, a standstill reading, is no anchor); ``inlet_rate``: Pa/s the
        inlet fills at full duty now (the nominal g2(x2)), for the restore's duty."""
        p = self.params
        self.anchor_ready = False
        ring = self._wheel
        steps = self._steps
        if not ring:                                   # the first step: no history yet
            ring = self._wheel = [wheel_speed] * _RING
            steps = self._steps = [dt] * _RING
            self._dt = dt
            self._same = _RING
            self._head = 0
        elif dt == self._dt:
            self._same += 1
        else:                                          # a longer step (frames lost) or another rate
            self._dt = dt
            self._same = 1
        head = self._head
        span = p.acceleration_span
        if 3.0 * edge_period > span:
            span = 3.0 * edge_period
        n = int(span / dt + 0.999)
        n = 1 if n < 1 else (_RING - 1 if n >= _RING else n)
        if self._same >= n:
            elapsed = n * dt
        else:                                          # the span holds steps of other lengths
            elapsed = dt
            for k in range(n - 1):
                elapsed += steps[(head - k) % _RING]
        accel = (wheel_speed - ring[(head - n) % _RING]) / elapsed     # ω' over the span, rad/s²
        head = head + 1 if head + 1 < _RING else 0
        ring[head] = wheel_speed
        steps[head] = dt
        self._head = head

        phase = self.phase
        if phase is ReleasePhase.HOLD:
            if braking_time - self._restore_started >= p.hold:
                self._end(braking_time)
                return None
            self.time_released += dt
            return HOLD_COMMAND
        if phase is ReleasePhase.RESTORE:
            target = p.restore_fraction * self._pressure_before
            if pressure >= target or braking_time - self._restore_started >= p.restore_timeout:
                self.phase = ReleasePhase.HOLD
                self._restore_started = braking_time
                self.time_released += dt
                return HOLD_COMMAND
            self.time_released += dt
            return self._restore_command(target - pressure, inlet_rate)
        if wheel_cylinder_pressure > p.rearm_pressure:
            self._armed = True             # a new low-pressure episode may anchor once
        if wheel_cylinder_pressure < p.anchor_pressure + self.pressure_margin:
            if self._low_since > braking_time:
                self._low_since = braking_time
        else:
            self._low_since = math.inf
        if (self._armed and fresh and braking_time - self._low_since >= p.low_time - 1e-9
                and wheel_speed > 0.0):
            mismatch = wheel_radius * accel - road_acceleration
            innovation = wheel_radius * wheel_speed - speed
            variance = p.anchor_variance(speed, self.disturbance)
            if self.slip_sigma > 0.0:
                # The pressure zero is not known: the wheel may keep the slip the margin leaves.
                keep = self.slip_sigma * wheel_radius * wheel_speed
                variance += keep * keep
            limit = p.gate * math.sqrt(sigma * sigma + variance) + p.gate_fraction * speed
            if -p.rolling_acceleration < mismatch < p.rolling_acceleration and -limit <= innovation <= limit:
                # The brake torque is gone and the wheel moves with the road: it rolls on it.
                self._armed = False
                self._probe = False
                self.anchor_ready = True
                self.anchor_speed = wheel_radius * wheel_speed
                self.anchor_variance = variance
                self.anchored += 1
                if phase is ReleasePhase.IDLE:
                    self.spontaneous += 1
                    return None
                if self.probing:
                    # v̂ is known now: the controller takes the valves on a free wheel and an
                    # empty chamber, as at a brake onset (the pressure before the probe is the
                    # one that locked the wheel: restoring it would lock it again).
                    self._end(braking_time)
                    return None
                return self._restore(braking_time, dt, pressure, inlet_rate)
        if phase is ReleasePhase.IDLE:
            probe = self._probe
            if not (self.count < p.max_releases and (probe or (speed > p.min_speed and braking_time >= p.settle))
                    and braking_time - self._last_end >= p.min_interval
                    and (sigma > p.budget * speed or self._requested or probe)):
                return None
            self.phase = ReleasePhase.DUMP
            self.probing = probe
            self.count += 1
            self._started = braking_time
            self._pressure_before = pressure
            if self._requested or probe:
                # Asked for after a doubtful anchor, or a probe: this dump anchors (again), once
                # the wheel has been free for ``low_time`` within it.
                self._requested = False
                self._armed = True
                self._low_since = math.inf
        elif braking_time - self._started >= (p.probe_timeout if self.probing else p.timeout):
            return self._restore(braking_time, dt, pressure, inlet_rate)
        self.time_released += dt
        return RELEASE_COMMAND

    def request(self) -> None:
        """Release at the next step the rules allow, whatever σ says (an anchor far below v̂
        that may have been a wheel that still slips: the release's own anchor tells)."""
        self._requested = True

    def probe(self) -> None:
        """Release at once and until an anchor comes, whatever v̂, σ, ``min_speed`` and ``settle``
        say (``max_releases`` and ``min_interval`` still hold): the brake came on with no
        lead-in and the vehicle evidently moves, so the braked wheel's speed is only a lower
        bound of v; the release lets it spin up to the road and its anchor gives v̂."""
        self._probe = True

    def _restore(self, braking_time: float, dt: float, pressure: float, inlet_rate: float) -> ValveCommand:
        self.phase = ReleasePhase.RESTORE
        self._restore_started = braking_time
        self.time_released += dt
        return self._restore_command(self.params.restore_fraction * self._pressure_before - pressure, inlet_rate)

    def _restore_command(self, gap: float, inlet_rate: float) -> ValveCommand:
        """The inlet's duty that closes ``gap`` (Pa) in ``restore_time`` at ``inlet_rate`` (Pa/s)."""
        duty = gap / (inlet_rate * self.params.restore_time)
        if duty >= 1.0:
            return RESTORE_COMMAND
        return ValveCommand(duty if duty > 0.0 else 0.0, 0.0, AbsMode.ACTIVE)

    def _end(self, braking_time: float) -> None:
        self.phase = ReleasePhase.IDLE
        self.probing = False
        self._last_end = braking_time
