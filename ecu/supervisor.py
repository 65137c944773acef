"""The ECU's supervision: which mode it is in, what it must send instead of the
controller's command, and the fault flags and DTC it reports. Pure: no clock, no
bus; the node shell feeds it what receive health saw and asks it each step.

Modes (``abs_common.wire.AbsMode``)::

    PASSIVE    no sensor frame yet, or the reference speed below the stop speed:
               base braking (inlet open, outlet closed)
    ACTIVE     slip control on fresh sensor data
    DEGRADED   a step on the last valid values (one invalid or missing frame), or
               a pressure hold (both valves closed) while the sensor data are stale
               (older than their timeout: 3 cycles of PlantSensors)
    FAILSAFE   ABS off, base braking: sensor data stale beyond ``failsafe_after``,
               or an exception in a step; left after ``recovery_frames`` fresh
               frames in a row. A confirmed plausibility fault (``ecu.plausibility``,
               ``plausibility_fault``) latches it until the ECU restarts: a sensor that
               lies in well-formed frames is not trusted again on fresh frames

A fresh sensor frame is one with a new alive counter that passed every check
(``FrameStatus.FRESH``); a repeated or out-of-order counter never refreshes the
data. Staleness is judged by time (the age of the newest fresh frame), so a
caller that asks ``verdict`` on every pass of its loop sees it whatever else arrives.

Fault flags (``EcuFault``, the DBC's EcuStatus2.fault_flags bits) are "active now";
the DTC (``Dtc``) is the most recent one. In ``lockstep`` there are no wall-clock
timeouts (the plant waits for each command).
"""

from __future__ import annotations

import enum
import logging
from dataclasses import dataclass

from abs_common.health import FrameStatus, ReceiveHealth
from abs_common.params import require_int, require_range
from abs_common.wire import AbsMode, Dtc, EcuFault

log = logging.getLogger("abs_hil.ecu")

# Plain ints of the flag bits for the per-step path (IntFlag arithmetic costs ≈ 1 µs a call).
_SENSOR_TIMEOUT = int(EcuFault.SENSOR_TIMEOUT)
_SENSOR_E2E = int(EcuFault.SENSOR_E2E)
_SENSOR_RANGE = int(EcuFault.SENSOR_RANGE)
_SENSOR_ANY = _SENSOR_TIMEOUT | _SENSOR_E2E | _SENSOR_RANGE
_HINT_TIMEOUT = int(EcuFault.SLIP_TARGET_TIMEOUT)
_HINT_E2E = int(EcuFault.SLIP_TARGET_E2E)
_OVERRUN = int(EcuFault.OVERRUN)
_BUS_ERROR = int(EcuFault.BUS_ERROR)
_EXCEPTION = int(EcuFault.EXCEPTION)

# A sensor frame that arrived but cannot be used.
INVALID = frozenset({FrameStatus.BAD_CRC, FrameStatus.OUT_OF_ORDER, FrameStatus.OUT_OF_RANGE,
                     FrameStatus.WRONG_LENGTH})


class Verdict(enum.Enum):
    """What the step sends: the controller's command, a pressure hold or base braking."""

    CONTROL = "control"
    HOLD = "pressure hold"
    BASE_BRAKING = "base braking"


@dataclass(frozen=True, slots=True)
class SupervisorConfig:
    """sensor_timeout: s after the newest fresh sensor frame before the data are stale
    (the DBC's 3 cycles). failsafe_after: s of staleness before FAILSAFE (at least the
    timeout). recovery_frames: fresh frames in a row that leave FAILSAFE. lockstep: no
    wall-clock timeouts."""

    sensor_timeout: float
    failsafe_after: float = 0.02
    recovery_frames: int = 10
    lockstep: bool = False

    def __post_init__(self) -> None:
        require_range("sensor_timeout", self.sensor_timeout, 0.0, 10.0, low_open=True)
        require_range("failsafe_after", self.failsafe_after, 0.0, 10.0)
        require_int("recovery_frames", self.recovery_frames, 1, 10_000)


class Supervisor:
    """The ECU's mode, fault flags and DTC, fed by receive health (``health``)."""

    def __init__(self, health: ReceiveHealth, config: SupervisorConfig, *, sensors: str = "PlantSensors",
                 hint: str = "SlipTarget") -> None:
        self.health = health
        self.config = config
        self.sensors = sensors
        self.hint = hint
        # A margin of a millionth against a simulated clock's rounding, as receive health's timeouts.
        self.failsafe_after = max(config.failsafe_after, config.sensor_timeout) * (1.0 + 1e-6)
        self.mode = AbsMode.PASSIVE
        self.flags = 0
        self.dtc = Dtc.NONE
        self.valid_run = 0
        self.holding = False           # a pressure hold was sent for the current gap
        self.has_reading = False
        self.fresh = False             # a fresh sensor frame since the last step
        self.exceptions = 0
        self.foreign_commands = 0
        self.bus_errors = 0
        self.overruns = 0
        self.latched = False           # a plausibility fault: FAILSAFE until the ECU restarts

    @property
    def fault_flags(self) -> EcuFault:
        return EcuFault(self.flags)

    @property
    def hint_stale(self) -> bool:
        """The bench's slip-target hint is older than its timeout (flagged by ``verdict``)."""
        return bool(self.flags & _HINT_TIMEOUT)

    # -- the read step ---------------------------------------------------------------
    def sensor_stale(self, now: float) -> bool:
        """True once the newest fresh sensor frame is older than its timeout (never in lockstep)."""
        return not self.config.lockstep and self.has_reading and self.health.stale(self.sensors, now)

    def sensor_age(self, now: float) -> float:
        return self.health.age(self.sensors, now)

    def sensor_frame(self, status: FrameStatus, now: float, *, gap: float, was_stale: bool, lost: bool) -> None:
        """A PlantSensors frame was checked (``status``). ``gap``: the age of the data before
        it; ``was_stale``: they were stale before it; ``lost``: its counter skipped frames.

        A fresh frame after a gap longer than ``failsafe_after`` enters FAILSAFE at once,
        even if the loop did not wake in the gap: the data were stale in between, so
        recovery needs a run of fresh frames.
        """
        if status is FrameStatus.FRESH:
            if was_stale and gap > self.failsafe_after:
                self.enter_failsafe(gap)
            self.holding = False
            if lost:
                self.flags |= _SENSOR_E2E        # frames were lost: flagged, the data are fresh
            self.has_reading = True
            self.fresh = True
            self.valid_run += 1
        elif status in INVALID:
            self.flags |= _SENSOR_RANGE if status is FrameStatus.OUT_OF_RANGE else _SENSOR_E2E
            self.dtc = Dtc.SENSOR_INVALID
            self.valid_run = 0

    def hint_frame(self, status: FrameStatus) -> None:
        if status is FrameStatus.FRESH:
            self.flags &= ~(_HINT_TIMEOUT | _HINT_E2E)
        elif status in INVALID:
            self.flags |= _HINT_E2E

    def foreign_command(self, frame_id: int) -> None:
        """A ValveCommand this ECU did not send: another node uses its ID."""
        self.foreign_commands += 1
        self.flags |= _BUS_ERROR
        if self.dtc is not Dtc.BUS_FAULT:
            self.dtc = Dtc.BUS_FAULT
            log.error("a ValveCommand frame this ECU did not send: another node uses its ID %#x", frame_id)

    def bus_error(self) -> None:
        self.bus_errors += 1
        self.flags |= _BUS_ERROR
        self.dtc = Dtc.BUS_FAULT

    def send_failed(self) -> None:
        self.bus_errors += 1
        self.flags |= _BUS_ERROR

    def exception(self) -> None:
        """An exception in a step or a callback: FAILSAFE, flag, DTC."""
        self.exceptions += 1
        self.flags |= _EXCEPTION
        self.dtc = Dtc.INTERNAL_EXCEPTION
        self.mode = AbsMode.FAILSAFE
        self.valid_run = 0

    def plausibility_fault(self, dtc: Dtc, check: str = "") -> None:
        """A sensor plausibility fault confirmed by the core (``ecu.plausibility``; ``check``: the
        confirming check's name): FAILSAFE, its DTC, latched until the ECU restarts (a new
        ``Supervisor``)."""
        if not self.latched:
            log.error("sensor implausible (%s%s): FAILSAFE (base braking) until the ECU restarts",
                      dtc.name.lower(), f": {check}" if check else "")
        self.latched = True
        self.dtc = dtc
        self.mode = AbsMode.FAILSAFE
        self.valid_run = 0

    def overrun(self, happened: bool) -> None:
        """A control step ended after its deadline (``happened``): counted, flagged while it
        lasts, DTC loop_overrun."""
        if happened:
            self.overruns += 1
            self.flags |= _OVERRUN
            self.dtc = Dtc.LOOP_OVERRUN
        else:
            self.flags &= ~_OVERRUN

    def enter_failsafe(self, age: float) -> None:
        """Sensor data stale beyond the timeout: FAILSAFE, DTC sensor_timeout, the valid run restarts."""
        if self.mode is not AbsMode.FAILSAFE:
            log.warning("sensor data stale for %.1f ms: FAILSAFE (base braking)", age * 1e3)
        self.flags |= _SENSOR_TIMEOUT
        self.dtc = Dtc.SENSOR_TIMEOUT
        self.mode = AbsMode.FAILSAFE
        self.valid_run = 0

    # -- the update step ---------------------------------------------------------------
    def idle_needs_step(self, now: float) -> bool:
        """With no new frame: must a step go out now? Once the data are stale, a pressure
        hold (sent once), then past ``failsafe_after`` base braking (sent once)."""
        if self.mode is AbsMode.FAILSAFE or not self.sensor_stale(now):
            return False
        return not (self.holding and self.sensor_age(now) <= self.failsafe_after)

    def verdict(self, now: float) -> Verdict:
        """The step's verdict from the data's freshness; flags and DTC follow. The hint's
        staleness is flagged too (the last hint is kept: it is a target, not a sensor)."""
        cfg = self.config
        health = self.health
        if self.latched:
            self.mode = AbsMode.FAILSAFE
            return Verdict.BASE_BRAKING
        if not cfg.lockstep and self.hint in health.last_valid and health.stale(self.hint, now):
            if not self.flags & _HINT_TIMEOUT:
                self.dtc = Dtc.SLIP_TARGET_TIMEOUT
            self.flags |= _HINT_TIMEOUT
        if not self.has_reading or self.sensor_stale(now):
            age = self.sensor_age(now)
            self.flags |= _SENSOR_TIMEOUT
            self.valid_run = 0
            if not self.has_reading:
                return Verdict.BASE_BRAKING
            if self.mode is AbsMode.FAILSAFE or age > self.failsafe_after:
                self.enter_failsafe(age)
                return Verdict.BASE_BRAKING
            if not self.holding:
                log.info("sensor data stale for %.1f ms: DEGRADED, pressure hold", age * 1e3)
            self.dtc = Dtc.SENSOR_TIMEOUT
            self.mode = AbsMode.DEGRADED
            self.holding = True
            return Verdict.HOLD
        if self.mode is AbsMode.FAILSAFE and self.valid_run < cfg.recovery_frames:
            return Verdict.BASE_BRAKING
        return Verdict.CONTROL

    def controlled(self, mode: AbsMode) -> None:
        """The controller's step ran in ``mode`` (ACTIVE on fresh data, DEGRADED on the
        last valid values, PASSIVE below the stop speed)."""
        self.mode = mode
        if self.fresh:
            self.flags &= ~_SENSOR_ANY

    def step_done(self) -> None:
        self.fresh = False

    def wait_before(self, now: float, default: float) -> float:
        """How long a frame-triggered loop may block in receive before the next staleness
        event (timeout, then ``failsafe_after``), s."""
        if self.config.lockstep or not self.has_reading or self.mode is AbsMode.FAILSAFE:
            return default
        next_event = self.failsafe_after if self.holding else self.health.timeout[self.sensors]
        return min(default, max(next_event - self.sensor_age(now), 0.0) + 1e-4)
