"""``rule``: the Bosch-style threshold ABS (wheel-acceleration and slip thresholds switch
pressure build, hold and dump; no model, no slip target)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import ClassVar

from abs_common.frames import AbsMode, ValveCommand
from abs_common.params import NOMINAL, PAPER_DELAY, DelaySchedule, ModelParams, Params, require_range

from ..base import ControllerDiagnostics, ControllerInput
from ..filters import CriticallyDampedLowPass
from ..history import PressureHistory


class RulePhase:
    """Phases of the Bosch-style cycle (numbers as in the Bosch description)."""

    BUILD = 1          # initial build at the driver's rate
    HOLD = 2           # −a reached: hold until the slip threshold or recovery
    DUMP = 3           # dump one portion (phase 8 too: a dump from step build)
    HOLD_REACCEL = 4   # hold while the wheel re-accelerates; dump again if it does not
    BUILD_FAST = 5     # +A exceeded: high friction, build fast
    HOLD_PLUS = 6      # hold while above +a
    STEP_BUILD = 7     # pulsed build until −a

    NAMES: ClassVar[dict[int, str]] = {1: "build", 2: "hold", 3: "dump", 4: "hold-reaccel", 5: "build-fast",
                                       6: "hold-plus", 7: "step-build"}


@dataclass(frozen=True, slots=True)
class RuleBasedParams(Params):
    """Thresholds and timing of the rule-based ABS (the wheel's angular acceleration α, rad/s²).

    decel_threshold: −a (negative); accel_threshold: +a; high_accel_threshold: +A;
    slip_threshold: λ1 (fixed; the logic does not use the slip target); dump_slip: the
    slip below which a −a crossing in step build does not dump (the disturbances and the
    pressure steps cross −a on a stable wheel); lock_slip: a slip that dumps from step
    build whatever α (a wheel locked at low speed shows α ≈ 0); initial_build_duty: inlet duty of the
    first build (the driver's pedal rate); step_build_duty, pulse_on, pulse_off: the
    pulsed build of phase 7 (inlet duty, s, s); fast_build_time: longest phase-5 build (s);
    dump_time, dump_duty: the longest dump portion (s, outlet duty); dump_fraction: a
    portion also ends when x2 falls to this fraction of its value at the portion's start;
    rebuild_fraction: step build opens the inlet fully up to this fraction of p_mem,
    then pulses; p_mem is the wheel-cylinder pressure when the cycle's first dump began
    (the pressure memory of pressure-sensing ABS units); observe_time: the hold after
    a dump before the logic judges its effect (≥ the line delay, s); filter_time_constant:
    τ of the wheel-acceleration filter F(s) = s/(τs + 1)² (s)."""

    _key_prefix: ClassVar[str] = "rule"

    decel_threshold: float = -40.0
    accel_threshold: float = 30.0
    high_accel_threshold: float = 200.0
    slip_threshold: float = 0.12
    dump_slip: float = 0.12
    lock_slip: float = 0.25
    initial_build_duty: float = 0.5
    step_build_duty: float = 0.25
    pulse_on: float = 0.002
    pulse_off: float = 0.016
    fast_build_time: float = 0.005
    dump_time: float = 0.025
    dump_duty: float = 1.0
    dump_fraction: float = 0.6
    rebuild_fraction: float = 0.9
    observe_time: float = 0.025
    filter_time_constant: float = 0.004
    model: ModelParams = NOMINAL
    delay: DelaySchedule = PAPER_DELAY

    def __post_init__(self) -> None:
        require_range("rule.decel_threshold", self.decel_threshold, -1e4, 0.0)
        require_range("rule.accel_threshold", self.accel_threshold, 0.0, 1e4)
        require_range("rule.high_accel_threshold", self.high_accel_threshold, self.accel_threshold, 1e5)
        require_range("rule.slip_threshold", self.slip_threshold, 0.0, 1.0, low_open=True)
        require_range("rule.dump_slip", self.dump_slip, 0.0, 1.0)
        require_range("rule.lock_slip", self.lock_slip, 0.0, 1.0, low_open=True)
        require_range("rule.initial_build_duty", self.initial_build_duty, 0.0, 1.0, low_open=True)
        require_range("rule.step_build_duty", self.step_build_duty, 0.0, 1.0, low_open=True)
        require_range("rule.pulse_on", self.pulse_on, 0.0, 1.0, low_open=True)
        require_range("rule.pulse_off", self.pulse_off, 0.0, 1.0)
        require_range("rule.fast_build_time", self.fast_build_time, 0.0, 1.0)
        require_range("rule.dump_time", self.dump_time, 0.0, 1.0, low_open=True)
        require_range("rule.dump_duty", self.dump_duty, 0.0, 1.0, low_open=True)
        require_range("rule.dump_fraction", self.dump_fraction, 0.0, 1.0)
        require_range("rule.rebuild_fraction", self.rebuild_fraction, 0.0, 1.5)
        require_range("rule.observe_time", self.observe_time, 0.0, 1.0)
        require_range("rule.filter_time_constant", self.filter_time_constant, 0.0, 1.0, low_open=True)




TUNED = RuleBasedParams()
"""``tuned``: the original tuning (docs/baselines.md: coordinate descent on the paper scenario
and its two mismatch variants)."""

FAMILY = replace(TUNED, decel_threshold=-79.69, accel_threshold=61.55, slip_threshold=0.1275, dump_fraction=0.3936,
                 rebuild_fraction=0.7329)
"""``family``: the tuning protocol on the tuning family (docs/tuning-protocol.md): ``abs-hil tune
rule --budget 2000 --scenarios 20`` from ``tuned``: 50 candidates, J 1.3900 (tuned) →
1.3300 (best, candidate 28), values to 4 significant digits."""

PRESETS: dict[str, RuleBasedParams] = {"tuned": TUNED, "family": FAMILY}


class RuleBasedController:
    """Bosch-style threshold ABS on inlet/outlet valves (see ``RulePhase``, ``RuleBasedParams``).

    Transitions (α: filtered wheel angular acceleration, λ: slip from the reference speed)::

        BUILD        α < −a                                → HOLD
        HOLD         λ > λ1                                → DUMP
                     α > −a (the wheel recovered)          → STEP_BUILD
        DUMP         dump_time over, or x2 ≤ dump_fraction·(x2 at the portion's start) → HOLD_REACCEL
        HOLD_REACCEL α > +A                                → BUILD_FAST
                     α > +a                                → (remember)
                     α back below +a after being above it  → STEP_BUILD
                     after observe_time, not above +a yet:
                         α < −a or λ > λ1                  → DUMP (another portion: low μ)
                         else                              → STEP_BUILD
        BUILD_FAST   α < +A or fast_build_time over        → HOLD_PLUS
        HOLD_PLUS    α < +a                                → STEP_BUILD
        STEP_BUILD   α < −a and λ > dump_slip, or λ > lock_slip → DUMP (phase 8: no λ1 criterion)

    The dump comes in portions and the logic waits ``observe_time`` for each one's effect,
    because the line delay T(t) ≈ 20 ms hides it that long. ``cycles`` counts dumps
    entered from a build or hold phase (one per control cycle).
    """

    name = "rule"

    def __init__(self, params: RuleBasedParams = RuleBasedParams()) -> None:
        self.params = params
        self._radius = params.model.wheel_radius
        self._history = PressureHistory(params.delay.maximum)
        self._filter = CriticallyDampedLowPass(params.filter_time_constant)   # α = F'(s)·ω
        self.reset()

    def reset(self) -> None:
        self.time = 0.0
        self.phase = RulePhase.BUILD
        self.cycles = 0
        self._phase_time = 0.0
        self._was_above = False
        self._filter.reset()
        self.wheel_acceleration = 0.0
        self.pressure_memory = math.nan
        self._dump_start = math.nan
        self._history.reset()
        self._internals = (math.nan, math.nan, math.nan, math.nan, math.nan, math.nan)

    def diagnostics(self) -> ControllerDiagnostics:
        return ControllerDiagnostics(*self._internals)

    def _enter(self, phase: int) -> None:
        if phase == RulePhase.DUMP and self.phase not in (RulePhase.DUMP, RulePhase.HOLD_REACCEL):
            self.cycles += 1
            self.pressure_memory = self._history.delayed(self.params.delay.at(self.time))
        if phase == RulePhase.DUMP:
            self._dump_start = self._history.newest()
        self.phase = phase
        self._phase_time = 0.0
        if phase == RulePhase.HOLD_REACCEL:
            self._was_above = False

    def step(self, measurement: ControllerInput, dt: float) -> ValveCommand:
        prm = self.params
        w = measurement.wheel_speed
        v = measurement.vehicle_speed
        x2 = measurement.chamber_pressure
        self._history.push(x2, dt)
        self._filter.update(w, dt)
        alpha = self._filter.derivative
        self.wheel_acceleration = alpha
        speed = v if v > 0.5 else 0.5
        slip = (v - self._radius * w) / speed
        minus_a = prm.decel_threshold
        plus_a = prm.accel_threshold
        plus_big = prm.high_accel_threshold
        lam1 = prm.slip_threshold
        ph = self.phase
        self._phase_time += dt
        if ph == RulePhase.BUILD:
            if alpha < minus_a:
                self._enter(RulePhase.HOLD)
        elif ph == RulePhase.HOLD:
            if slip > lam1:
                self._enter(RulePhase.DUMP)
            elif alpha > minus_a:
                self._enter(RulePhase.STEP_BUILD)
        elif ph == RulePhase.DUMP:
            if self._phase_time >= prm.dump_time or x2 <= prm.dump_fraction * self._dump_start:
                self._enter(RulePhase.HOLD_REACCEL)
        elif ph == RulePhase.HOLD_REACCEL:
            if alpha > plus_big:
                self._enter(RulePhase.BUILD_FAST)
            elif alpha > plus_a:
                self._was_above = True
            elif self._was_above:
                self._enter(RulePhase.STEP_BUILD)
            elif self._phase_time >= prm.observe_time:
                self._enter(RulePhase.DUMP if (alpha < minus_a or slip > lam1) else RulePhase.STEP_BUILD)
        elif ph == RulePhase.BUILD_FAST:
            if alpha < plus_big or self._phase_time >= prm.fast_build_time:
                self._enter(RulePhase.HOLD_PLUS)
        elif ph == RulePhase.HOLD_PLUS:
            if alpha < plus_a:
                self._enter(RulePhase.STEP_BUILD)
        elif ph == RulePhase.STEP_BUILD:
            if (alpha < minus_a and slip > prm.dump_slip) or slip > prm.lock_slip:
                self._enter(RulePhase.DUMP)
        ph = self.phase
        inlet = outlet = 0.0
        if ph == RulePhase.BUILD:
            inlet = prm.initial_build_duty
        elif ph == RulePhase.BUILD_FAST:
            inlet = 1.0
        elif ph == RulePhase.DUMP:
            outlet = prm.dump_duty
        elif ph == RulePhase.STEP_BUILD:
            if x2 < prm.rebuild_fraction * self.pressure_memory:
                inlet = 1.0
            else:
                period = prm.pulse_on + prm.pulse_off
                inlet = prm.step_build_duty if (self._phase_time % period) < prm.pulse_on else 0.0
        self.time += dt
        target = measurement.slip_target
        wheel_target = (1.0 - target) * v / self._radius
        self._internals = (wheel_target, math.nan, w - wheel_target, math.nan, math.nan, math.nan)
        return ValveCommand(inlet, outlet, AbsMode.ACTIVE)
