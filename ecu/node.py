"""The ECU process shell: read → update → write around a controller, on a CAN bus.

Two triggers:

- ``frame``: a step on each new sensor frame (the lockstep clock, and the
  lowest-latency real-time mode). A repeated sensor frame (same alive counter: the
  plant asking again) is answered with the last command, without a new step.
- ``timer``: time-triggered at dt on the ECU's own monotonic clock, as an ECU
  task runs; each tick uses the newest valid sensor frame.

Modes: ACTIVE while the reference speed is above the stop speed; PASSIVE (base
braking) below it; DEGRADED while holding the last valid sensor values for a
missing/invalid frame; FAILSAFE (base braking, a DTC) once sensor data are stale
beyond the PlantSensors timeout, recovering after ``recovery_frames`` valid frames.
An exception inside a step is caught here, logged with context, and answered with
the safe command: the loop never dies silently.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable

import can

from abs_common.codec import Codec, default_codec
from abs_common.errors import CodecError
from abs_common.frames import BASE_BRAKING, PRESSURE_HOLD, AbsMode, SensorReading, ValveCommand
from abs_common.health import FrameStatus, ReceiveHealth
from abs_common.loop import FixedRateLoop, LoopStats
from abs_common.params import PAPER_DELAY, DelaySchedule, require_range

from .base import Controller, ControllerInput

log = logging.getLogger("abs_hil.ecu")

# Fault flag bits and DTCs, as the DBC's EcuStatus2 comment and VAL_ table define them.
FAULT_SENSOR_TIMEOUT = 1 << 0
FAULT_SENSOR_E2E = 1 << 1
FAULT_SENSOR_RANGE = 1 << 2
FAULT_SLIP_TARGET_TIMEOUT = 1 << 3
FAULT_SLIP_TARGET_E2E = 1 << 4
FAULT_OVERRUN = 1 << 5
FAULT_BUS_ERROR = 1 << 6
FAULT_EXCEPTION = 1 << 7
DTC_NONE, DTC_SENSOR_TIMEOUT, DTC_SENSOR_INVALID, DTC_SLIP_TARGET_TIMEOUT, DTC_LOOP_OVERRUN, \
    DTC_INTERNAL_EXCEPTION, DTC_BUS_FAULT = range(7)

TRIGGERS = ("frame", "timer")
# A sensor frame that arrived but cannot be used: the frame trigger answers it with a DEGRADED step.
_INVALID = frozenset({FrameStatus.BAD_CRC, FrameStatus.OUT_OF_ORDER, FrameStatus.OUT_OF_RANGE,
                      FrameStatus.WRONG_LENGTH})


@dataclass(frozen=True, slots=True)
class EcuConfig:
    """dt: control step, s. trigger: "frame" or "timer". stop_speed: below this
    reference speed (m/s) the ABS hands back to base braking. default_slip_target:
    used until the bench's first SlipTarget frame. delay: the known T(t).
    peer_timeout: seconds without a sensor frame before a missing plant is reported
    (again every ``peer_timeout``). recovery_frames: valid frames needed to leave
    FAILSAFE. busy_wait: timer trigger's spin before each deadline, s. lockstep:
    the plant waits for each command, so wall-clock timeouts do not apply (the
    frame trigger is implied); a missing plant is still reported. failsafe_after: s.
    Sensor data older than their timeout (3 cycles) are detected at once (flag, DTC
    sensor_timeout) and the ECU goes DEGRADED with both valves closed (pressure hold,
    the ABS hold phase); older than ``failsafe_after`` it fails safe (FAILSAFE, base
    braking, recovery after ``recovery_frames``). Short gaps from scheduling jitter on
    an ordinary PC then cost a hold, not a hand-back to base braking.
    """

    dt: float = 1e-3
    trigger: str = "frame"
    stop_speed: float = 1.0
    default_slip_target: float = 0.1
    delay: DelaySchedule = PAPER_DELAY
    peer_timeout: float = 2.0
    recovery_frames: int = 10
    busy_wait: float = 0.0
    status_every: int = 10
    lockstep: bool = False
    failsafe_after: float = 0.02

    def __post_init__(self) -> None:
        require_range("dt", self.dt, 0.0, 0.02, low_open=True)
        if self.trigger not in TRIGGERS:
            from abs_common.errors import ConfigError

            raise ConfigError("trigger", f"one of {', '.join(TRIGGERS)}", self.trigger)
        require_range("stop_speed", self.stop_speed, 0.0, 50.0)
        require_range("default_slip_target", self.default_slip_target, 0.0, 1.0, low_open=True)
        require_range("peer_timeout", self.peer_timeout, 0.0, 3600.0, low_open=True)
        require_range("busy_wait", self.busy_wait, 0.0, self.dt)
        require_range("failsafe_after", self.failsafe_after, 0.0, 10.0)
        if self.lockstep and self.trigger != "frame":
            from abs_common.errors import ConfigError

            raise ConfigError("trigger", "frame (lockstep steps on each sensor frame)", self.trigger)


class EcuNode:
    """One ECU on one bus. ``run(stop)`` until ``stop`` is set; use as a context
    manager so that leaving it, by any path, sends base braking and shuts the bus down.
    """

    def __init__(self, bus: can.BusABC, controller: Controller, config: EcuConfig = EcuConfig(), *,
                 codec: Codec | None = None, clock: Callable[[], float] = time.monotonic,
                 on_frame: Callable[[can.Message], None] | None = None) -> None:
        self.bus = bus
        self.controller = controller
        self.config = config
        self.codec = codec or default_codec()
        self.clock = clock
        self.on_frame = on_frame
        self.health = ReceiveHealth(self.codec, ("PlantSensors", "SlipTarget"), step=config.dt)
        self.sensor_timeout = self.health.timeout["PlantSensors"]
        self._failsafe_after = max(config.failsafe_after, self.sensor_timeout) * (1.0 + 1e-6)
        self._holding = False         # a pressure hold was sent for the current gap
        self._sensors_id = self.codec.frame_id("PlantSensors")
        self._slip_id = self.codec.frame_id("SlipTarget")
        self._valve_message = self.codec.message("ValveCommand")
        # State carried between steps.
        self.mode = AbsMode.PASSIVE
        self.slip_target = config.default_slip_target
        self.surface_code = 0
        self.last_reading: SensorReading | None = None
        self.last_sensor_counter = 0
        self.fresh = False
        self.last_command: ValveCommand = BASE_BRAKING
        self.counter = 0
        self.steps = 0
        self.fault_flags = 0
        self.dtc = DTC_NONE
        self.valid_run = 0
        self.exceptions = 0
        self.foreign_commands = 0      # ValveCommand frames with this ECU's ID that it did not send
        self.bus_errors = 0
        self.frames_sent = 0
        self.loop_stats: LoopStats | None = None
        self.first_command_time: float | None = None
        # s, sensor frame received → command sent; the newest 65 536 (a minute at 1 kHz),
        # so a long bench run does not grow without bound.
        self.sensor_to_command: deque[float] = deque(maxlen=1 << 16)
        self._sensor_rx_time = math.nan
        self._last_step_time = -math.inf
        self.slip_target_timeout = self.health.timeout["SlipTarget"]
        self._last_sensor_seen = clock()
        self._last_peer_report = clock()
        self._closed = False

    # -- context manager: safe state on every exit path --------------------------------
    def __enter__(self) -> "EcuNode":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Send base braking once (FAILSAFE), then shut the bus down. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._send_command(BASE_BRAKING, self.last_sensor_counter)
        except Exception:   # the bus may be gone: nothing more to do
            log.debug("could not send the safe command on close", exc_info=True)
        self.bus.shutdown()

    # -- read ---------------------------------------------------------------------------
    def handle(self, msg: can.Message, now: float) -> FrameStatus:
        """Decode and check one received frame; keep what is fresh. Never raises for a frame.

        A PlantSensors frame that arrives fresh after a gap longer than its timeout
        (outside lockstep) enters FAILSAFE at once, even if the loop did not wake in
        the gap: the data were stale in between, so recovery needs a run of valid frames.
        """
        if self.on_frame is not None:
            try:
                self.on_frame(msg)
            except Exception:   # a failing logger must not stop the ECU
                self._count_exception("frame logger", msg)
        skipped_before = self.health.errors["skipped_counter"]
        was_stale = msg.arbitration_id == self._sensors_id and not self.config.lockstep \
            and self.last_reading is not None and self.health.stale("PlantSensors", now)   # counts the timeout
        gap = self.health.age("PlantSensors", now)
        status, decoded = self.health.accept(msg, now)
        if msg.arbitration_id == self._valve_message.frame_id and not msg.is_error_frame:
            # Another node sends this ECU's ID: a rogue or misconfigured sender (or a second ECU).
            self.foreign_commands += 1
            self.fault_flags |= FAULT_BUS_ERROR
            if self.dtc != DTC_BUS_FAULT:
                self.dtc = DTC_BUS_FAULT
                log.error("a ValveCommand frame this ECU did not send: another node uses its ID %#x",
                          msg.arbitration_id)
            return status
        if decoded is None or status not in (FrameStatus.FRESH, FrameStatus.REPEATED):
            if status in (FrameStatus.BAD_CRC, FrameStatus.OUT_OF_ORDER, FrameStatus.OUT_OF_RANGE,
                          FrameStatus.WRONG_LENGTH):
                if msg.arbitration_id == self._sensors_id:
                    self.fault_flags |= FAULT_SENSOR_RANGE if status is FrameStatus.OUT_OF_RANGE else FAULT_SENSOR_E2E
                    self.dtc = DTC_SENSOR_INVALID
                    self.valid_run = 0
                elif msg.arbitration_id == self._slip_id:
                    self.fault_flags |= FAULT_SLIP_TARGET_E2E
            return status
        if decoded.name == "PlantSensors":
            self._last_sensor_seen = now
            self.last_sensor_counter = decoded.counter
            if status is FrameStatus.FRESH:
                if was_stale and gap > self._failsafe_after:
                    self._enter_failsafe(gap)
                self._holding = False
                if self.health.errors["skipped_counter"] != skipped_before:
                    self.fault_flags |= FAULT_SENSOR_E2E     # frames were lost: flagged, the data are fresh
                self.last_reading = self.codec.sensor_reading(decoded)
                self.fresh = True
                self.valid_run += 1
                self._sensor_rx_time = now
        elif decoded.name == "SlipTarget" and status is FrameStatus.FRESH:
            self.fault_flags &= ~(FAULT_SLIP_TARGET_TIMEOUT | FAULT_SLIP_TARGET_E2E)
            value = decoded.values["slip_target"]
            if value > 0.0:           # 0 is the start value: no hint yet
                self.slip_target = value
                self.surface_code = int(decoded.values["surface"])
        return status

    def poll(self, msg: can.Message, now: float) -> None:
        """The frame trigger's reaction to one received frame: a step on a fresh sensor
        frame; the last command again on a repeated one; a DEGRADED step (holding the
        last valid values) on an invalid one."""
        status = self.handle(msg, now)
        if msg.arbitration_id != self._sensors_id:
            return
        if status is FrameStatus.FRESH:
            self.write(self.update(now), now)
        elif status is FrameStatus.REPEATED:
            self._send_command(self.last_command, self.last_sensor_counter)
        elif status in _INVALID and self.last_reading is not None and not self.config.lockstep \
                and now - self._last_step_time >= 0.5 * self.config.dt:
            self.write(self.update(now), now)

    def idle(self, now: float) -> None:
        """The frame trigger's reaction to no frame: once the sensor data are stale, a
        pressure hold (DEGRADED), then past ``failsafe_after`` FAILSAFE; each sent once."""
        if not self.config.lockstep and self.last_reading is not None \
                and self.health.stale("PlantSensors", now) and self.mode is not AbsMode.FAILSAFE:
            if self._holding and self.health.age("PlantSensors", now) <= self._failsafe_after:
                return
            self.write(self.update(now), now)

    def _enter_failsafe(self, age: float) -> None:
        """Sensor data stale beyond the timeout: FAILSAFE, DTC sensor_timeout, the valid run restarts."""
        if self.mode is not AbsMode.FAILSAFE:
            log.warning("sensor data stale for %.1f ms: FAILSAFE (base braking)", age * 1e3)
        self.fault_flags |= FAULT_SENSOR_TIMEOUT
        self.dtc = DTC_SENSOR_TIMEOUT
        self.mode = AbsMode.FAILSAFE
        self.valid_run = 0

    def _count_exception(self, where: str, context: object) -> None:
        self.exceptions += 1
        self.fault_flags |= FAULT_EXCEPTION
        self.dtc = DTC_INTERNAL_EXCEPTION
        self.mode = AbsMode.FAILSAFE
        self.valid_run = 0
        log.exception("%s failed (step %d, mode %s, context %r): FAILSAFE", where, self.steps, self.mode.name,
                      context)

    def drain(self, now: float) -> None:
        """Handle every frame waiting on the bus (timer trigger)."""
        recv = self.bus.recv
        while True:
            msg = recv(0.0)
            if msg is None:
                return
            self.handle(msg, now)

    # -- update -------------------------------------------------------------------------
    def update(self, now: float) -> ValveCommand:
        """One control step from the newest sensor values; never raises.

        Stale sensor data (older than the PlantSensors timeout) → FAILSAFE and base
        braking; FAILSAFE holds until ``recovery_frames`` valid frames in a row; a
        step without a fresh frame holds the last valid values (DEGRADED).
        """
        cfg = self.config
        self._last_step_time = now
        try:
            stale = self.last_reading is None or (not cfg.lockstep and self.health.stale("PlantSensors", now))
            if not cfg.lockstep and "SlipTarget" in self.health.last_valid \
                    and self.health.stale("SlipTarget", now):
                if not self.fault_flags & FAULT_SLIP_TARGET_TIMEOUT:
                    self.dtc = DTC_SLIP_TARGET_TIMEOUT     # keep the last hint: it is a target, not a sensor
                self.fault_flags |= FAULT_SLIP_TARGET_TIMEOUT
            if stale:
                age = self.health.age("PlantSensors", now)
                self.fault_flags |= FAULT_SENSOR_TIMEOUT
                self.valid_run = 0
                if self.last_reading is None:
                    command = BASE_BRAKING
                elif self.mode is AbsMode.FAILSAFE or age > self._failsafe_after:
                    self._enter_failsafe(age)
                    command = BASE_BRAKING
                else:
                    if not self._holding:
                        log.info("sensor data stale for %.1f ms: DEGRADED, pressure hold", age * 1e3)
                    self.dtc = DTC_SENSOR_TIMEOUT
                    self.mode = AbsMode.DEGRADED
                    self._holding = True
                    command = PRESSURE_HOLD
            elif self.mode is AbsMode.FAILSAFE and self.valid_run < cfg.recovery_frames:
                command = BASE_BRAKING
            else:
                reading = self.last_reading
                if reading.vehicle_speed < cfg.stop_speed:
                    self.mode = AbsMode.PASSIVE
                    command = ValveCommand(1.0, 0.0, AbsMode.PASSIVE)
                else:
                    mode = AbsMode.ACTIVE if self.fresh else AbsMode.DEGRADED
                    out = self.controller.step(ControllerInput(reading.wheel_speed, reading.chamber_pressure,
                                                               reading.vehicle_speed, self.slip_target,
                                                               self.surface_code), cfg.dt)
                    if not (0.0 <= out.inlet_duty <= 1.0 and 0.0 <= out.outlet_duty <= 1.0):
                        raise ValueError(f"controller {self.controller.name} returned duties out of [0, 1]: {out!r}")
                    self.mode = mode
                    command = ValveCommand(out.inlet_duty, out.outlet_duty, mode) if out.mode is not mode else out
                    self.steps += 1
                if self.fresh:
                    self.fault_flags &= ~(FAULT_SENSOR_TIMEOUT | FAULT_SENSOR_E2E | FAULT_SENSOR_RANGE)
        except Exception:
            self._count_exception("controller step", (self.last_reading, self.slip_target))
            command = BASE_BRAKING
        self.fresh = False
        return command

    # -- write --------------------------------------------------------------------------
    def write(self, command: ValveCommand, now: float) -> None:
        """Send the valve command (answering the last sensor counter) and, every
        ``status_every`` steps, the status frames."""
        self._send_command(command, self.last_sensor_counter)
        if self.first_command_time is None:
            self.first_command_time = now
        if self._sensor_rx_time == self._sensor_rx_time:          # not NaN
            self.sensor_to_command.append(self.clock() - self._sensor_rx_time)
            self._sensor_rx_time = math.nan
        if self.frames_sent % self.config.status_every == 1:
            self._send_status()

    def _send_command(self, command: ValveCommand, echo: int) -> None:
        data = self.codec.encode_valve_command(command, self.counter, echo)
        self.counter = (self.counter + 1) & 0xF
        self._send(self._valve_message.frame_id, data)
        self.last_command = command
        self.frames_sent += 1

    def _send(self, frame_id: int, data: bytes) -> None:
        try:
            self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
        except can.CanError as exc:
            self.bus_errors += 1
            self.fault_flags |= FAULT_BUS_ERROR
            if self.bus_errors == 1 or self.bus_errors % 1000 == 0:
                log.warning("send failed (%d so far): %s", self.bus_errors, exc)

    def _send_status(self) -> None:
        codec = self.codec
        d = self.controller.diagnostics()
        try:
            s1 = codec.saturate("EcuStatus1", {"z1": d.z1, "z2": d.z2, "d1_estimate": d.d1_estimate,
                                               "d2_estimate": d.d2_estimate})
            overruns = self.loop_stats.overruns if self.loop_stats is not None else 0
            s2 = codec.saturate("EcuStatus2", {
                "theta_norm": d.theta_norm, "loop_overruns": overruns % 256, "fault_flags": self.fault_flags,
                "dtc": self.dtc, "e2e_errors": min(self.health.e2e_errors, 255),
                "unknown_frames": min(self.health.errors["unknown_id"] + self.health.errors["wrong_length"], 255)})
            self._send(codec.frame_id("EcuStatus1"), codec.encode("EcuStatus1", s1))
            self._send(codec.frame_id("EcuStatus2"), codec.encode("EcuStatus2", s2))
        except CodecError:
            log.exception("status frame not sent")

    # -- loops --------------------------------------------------------------------------
    def run(self, stop: threading.Event, *, max_steps: int | None = None) -> None:
        """Run until ``stop`` is set (or ``max_steps`` steps)."""
        if self.config.trigger == "frame":
            self._run_frame_triggered(stop, max_steps)
        else:
            self._run_timer_triggered(stop, max_steps)

    def _run_frame_triggered(self, stop: threading.Event, max_steps: int | None) -> None:
        clock = self.clock
        recv = self.bus.recv
        lockstep = self.config.lockstep
        while not stop.is_set() and (max_steps is None or self.steps < max_steps):
            # Wake no later than the sensor timeout, so staleness is seen within it.
            wait = 0.05
            if not lockstep and self.last_reading is not None and self.mode is not AbsMode.FAILSAFE:
                next_event = self._failsafe_after if self._holding else self.sensor_timeout
                wait = min(wait, max(next_event - self.health.age("PlantSensors", clock()), 0.0) + 1e-4)
            msg = None
            try:
                msg = recv(wait)
                now = clock()
                if msg is None:
                    self._report_missing_peer(now)
                    self.idle(now)
                else:
                    self.poll(msg, now)
            except can.CanError as exc:
                self._bus_error(exc)
            except Exception:
                self._recover_from_exception("frame-triggered step", msg)

    def _run_timer_triggered(self, stop: threading.Event, max_steps: int | None) -> None:
        loop = FixedRateLoop(self.config.dt, busy_wait=self.config.busy_wait, clock=self.clock, stop=stop,
                             max_ticks=max_steps)
        self.loop_stats = loop.stats
        for tick in loop:
            now = tick.now
            try:
                self.drain(now)
                if self.last_reading is None:
                    self._report_missing_peer(now)
                else:
                    self.write(self.update(now), now)
            except can.CanError as exc:
                self._bus_error(exc)
            except Exception:
                self._recover_from_exception("timer-triggered step", tick.index)
            tick.done()

    def _bus_error(self, exc: Exception) -> None:
        self.bus_errors += 1
        self.fault_flags |= FAULT_BUS_ERROR
        self.dtc = DTC_BUS_FAULT
        if self.bus_errors == 1 or self.bus_errors % 1000 == 0:
            log.warning("bus error (%d so far): %s", self.bus_errors, exc)
        time.sleep(0.001)      # a dead bus must not spin the CPU

    def _recover_from_exception(self, where: str, context: object) -> None:
        """The loop boundary: log with context, FAILSAFE, send base braking; never re-raise."""
        self._count_exception(where, context)
        try:
            self._send_command(BASE_BRAKING, self.last_sensor_counter)
        except Exception:
            log.exception("could not send base braking after the exception")

    def _report_missing_peer(self, now: float) -> None:
        if now - self._last_sensor_seen > self.config.peer_timeout and \
                now - self._last_peer_report > self.config.peer_timeout:
            self._last_peer_report = now
            log.warning("no PlantSensors frame for %.1f s: is the plant running on this bus?",
                        now - self._last_sensor_seen)

    # -- report -------------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        stats = self.loop_stats
        latencies = sorted(self.sensor_to_command)
        return {
            "steps": self.steps,
            "mode": self.mode.name,
            "dtc": self.dtc,
            "fault_flags": self.fault_flags,
            "exceptions": self.exceptions,
            "foreign_commands": self.foreign_commands,
            "bus_errors": self.bus_errors,
            "frames_sent": self.frames_sent,
            "missed_deadlines": stats.missed_deadlines if stats else 0,
            "overruns": stats.overruns if stats else 0,
            "sensor_to_command_p50_us": latencies[len(latencies) // 2] * 1e6 if latencies else None,
            **self.health.summary(),
        }
