"""The ECU process shell: read → update → write around the pure core, on a CAN bus.

Two triggers, one loop body each:

- ``frame``: a step on each fresh sensor frame (the lockstep clock, and the
  lowest-latency real-time mode). In lockstep a repeated sensor frame (same alive
  counter: the plant asking again) is answered with the last command, without a
  new step. Every pass of the loop, whatever arrived, checks the age of the data
  (``idle``), so a flood of repeated or foreign frames cannot delay the check.
- ``timer``: time-triggered at dt on the ECU's own monotonic clock, as an ECU task
  runs; each tick uses the newest valid sensor frame.

The node is a thin shell: ``ecu.core.EcuCore`` computes the command from the
decoded sensor values; ``ecu.supervisor.Supervisor`` decides the mode (ACTIVE,
PASSIVE, DEGRADED, FAILSAFE), the fault flags and the DTC from what receive health
saw. An exception inside a step is caught here, logged once with a count, and
answered with the safe command: the loop never dies silently and never spins.

Hooks: ``on_frame`` sees every received frame (a logger); ``recorder`` gets each
control step's timestamps (``abs-hil timing``). The fault campaign drives the same
body (``poll``/``idle``) on a simulated clock.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from typing import Any, Protocol
from collections.abc import Callable

import can

from abs_common.codec import Codec, default_codec
from abs_common.bus import bus_error_frames, bus_report
from abs_common.errors import BusFault, CodecError
from abs_common.frames import BASE_BRAKING, PRESSURE_HOLD, ProductionReading, SensorReading, ValveCommand
from abs_common.health import FrameStatus
from abs_common.loop import CyclicSchedule, FixedRateLoop, LoopStats
from abs_common.process import ErrorLog
from abs_common.profile import BusProfile, build_profile
from abs_common.wire import AbsMode, Dtc, EcuFault

from .base import Controller
from .config import TRIGGERS, EcuConfig, build_core
from .core import EcuCore
from .supervisor import INVALID, Supervisor, SupervisorConfig, Verdict

__all__ = ["EcuNode", "EcuConfig", "StepRecorder", "TRIGGERS"]

log = logging.getLogger("abs_hil.ecu")


class StepRecorder(Protocol):
    """Receives each control step's timestamps (s, on the node's clock; ``sensor_bus``
    is the received frame's own timestamp, as python-can gives it, NaN if none)."""

    def step(self, scheduled: float, woke: float, read_end: float, update_end: float, write_end: float,
             sensor_rx: float, sensor_bus: float) -> None: ...


class EcuNode:
    """One ECU on one bus. ``run(stop)`` until ``stop`` is set; use as a context
    manager so that leaving it, by any path, sends base braking and shuts the bus down.

    ``controller`` (or a whole ``core``) overrides what ``config`` names; ``profile``
    (a restarted node's, with its freshness state) the bus profile ``config.profile`` names.
    """

    def __init__(self, bus: can.BusABC, config: EcuConfig = EcuConfig(), *, controller: Controller | None = None,
                 core: EcuCore | None = None, codec: Codec | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 on_frame: Callable[[can.Message], None] | None = None,
                 recorder: StepRecorder | None = None, profile: BusProfile | None = None) -> None:
        self.bus = bus
        self.config = config
        self.core = core if core is not None else build_core(config, controller)
        self.codec = codec or default_codec()
        self.clock = clock
        self.on_frame = on_frame
        self.recorder = recorder
        self.profile = profile if profile is not None else build_profile(config.profile, self.codec)
        # The sensor frame of the plant's sensor preset (the DBC's SensorPreset): PlantSensors or
        # ProductionSensors.
        self.sensor_frame = self.codec.sensor_frame(config.sensors)
        self.health = self.profile.receive_health((self.sensor_frame, "SlipTarget"), step=config.dt)
        self.sensor_timeout = self.health.timeout[self.sensor_frame]
        self.supervisor = Supervisor(self.health, SupervisorConfig(
            sensor_timeout=self.sensor_timeout, failsafe_after=config.failsafe_after,
            recovery_frames=config.recovery_frames, lockstep=config.lockstep), sensors=self.sensor_frame)
        codec_ = self.codec
        self._sensors_id = codec_.frame_id(self.sensor_frame)
        self._slip_id = codec_.frame_id("SlipTarget")
        self._valve_id = codec_.frame_id("ValveCommand")
        self._status = tuple((name, CyclicSchedule(codec_.cycle_time(name))) for name in ("EcuStatus1", "EcuStatus2"))
        self._counter_modulus = codec_.counter_modulus("ValveCommand")
        self.last_reading: SensorReading | ProductionReading | None = None
        self.last_sensor_counter = 0
        self.last_command: ValveCommand = BASE_BRAKING
        self.counter = 0
        self.frames_sent = 0
        self.writes = 0
        self.loop_stats: LoopStats | None = None
        self.first_command_time: float | None = None
        # s, sensor frame received → command sent; the newest 65 536 (a minute at 1 kHz),
        # so a long bench run does not grow without bound.
        self.sensor_to_command: deque[float] = deque(maxlen=1 << 16)
        self._sensor_rx_time = math.nan
        self._sensor_bus_time = math.nan
        # Production readings: the plant's sample periods since the last fresh frame the core
        # stepped on (the alive counter's steps; past its reach, the time's): the time base of
        # the core's measurement pipeline (ecu.estimation).
        self._samples = 0
        self._last_fresh = math.nan
        self._last_step_time = -math.inf
        self._hint_seen = False
        self._last_sensor_seen = clock()
        self._last_peer_report = clock()
        self._errors = ErrorLog(log)
        self._sent: dict[str, int] = {}           # frames handed to the bus, by message
        self._run_sent = self._sent
        self._closing_sent: dict[str, int] = {}   # the safe command sent by close()
        self._closed = False

    # -- what the supervisor knows, for callers and tests ------------------------------
    @property
    def mode(self) -> AbsMode:
        return self.supervisor.mode

    @property
    def fault_flags(self) -> EcuFault:
        return self.supervisor.fault_flags

    @property
    def dtc(self) -> Dtc:
        return self.supervisor.dtc

    @property
    def exceptions(self) -> int:
        return self.supervisor.exceptions

    @property
    def steps(self) -> int:
        return self.core.steps

    # -- context manager: safe state on every exit path --------------------------------
    def __enter__(self) -> EcuNode:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Send base braking once (FAILSAFE), then shut the bus down. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._sent = self._closing_sent        # the safe command on the way out is counted apart
        try:
            self._send_command(BASE_BRAKING, self.last_sensor_counter)
        except Exception:   # the bus may be gone: nothing more to do
            log.debug("could not send the safe command on close", exc_info=True)
        try:
            self.bus.shutdown()
        except Exception:
            log.debug("bus shutdown failed", exc_info=True)

    # -- read ---------------------------------------------------------------------------
    def handle(self, msg: can.Message, now: float) -> FrameStatus:
        """Decode and check one received frame; keep what is fresh. Never raises for a frame."""
        if self.on_frame is not None:
            try:
                self.on_frame(msg)
            except Exception:   # a failing logger must not stop the ECU
                self._exception("frame logger", "frame logger failed (frame %r): FAILSAFE", msg)
        sup = self.supervisor
        is_sensor = msg.arbitration_id == self._sensors_id
        if is_sensor:
            skipped_before = self.health.errors["skipped_counter"]
            was_stale = sup.sensor_stale(now)       # counts the timeout
            gap = sup.sensor_age(now)
        status, decoded = self.health.accept(msg, now)
        if msg.arbitration_id == self._valve_id and not msg.is_error_frame:
            sup.foreign_command(msg.arbitration_id)
            return status
        if is_sensor:
            sup.sensor_frame(status, now, gap=gap, was_stale=was_stale,
                             lost=self.health.errors["skipped_counter"] != skipped_before)
            if decoded is not None:
                self.last_sensor_counter = decoded.counter or 0
                self._last_sensor_seen = now
                if status is FrameStatus.FRESH:
                    self.last_reading = self.codec.reading(decoded)
                    samples = 1 + self.health.errors["skipped_counter"] - skipped_before
                    gap = now - self._last_fresh
                    if not self.config.lockstep and gap > (self.health.max_delta + 0.5) * self.config.dt:
                        samples = max(samples, round(gap / self.config.dt))
                    self._samples += samples
                    self._last_fresh = now
                    self._sensor_rx_time = now
                    self._sensor_bus_time = msg.timestamp
        elif msg.arbitration_id == self._slip_id:
            sup.hint_frame(status)
            if status is FrameStatus.FRESH and decoded is not None:
                self.core.hint(self.codec.slip_target_hint(decoded))
        return status

    def poll(self, msg: can.Message, now: float) -> None:
        """The frame trigger's reaction to one received frame: a step on a fresh sensor
        frame; in lockstep the last command again on a repeated one; a DEGRADED step
        (holding the last valid values) on an invalid one."""
        if self.config.lockstep and not self._hint_seen and msg.arbitration_id == self._sensors_id:
            # Lockstep is deterministic only if the first step sees the bench's first hint, which the
            # plant sends just before its first sensor frame: an ECU that joined between the two
            # lets this frame pass unanswered (unchecked, so its re-send counts as new); the plant
            # re-sends both.
            return
        status = self.handle(msg, now)
        if msg.arbitration_id == self._slip_id:
            self._hint_seen = self._hint_seen or status is FrameStatus.FRESH
            return
        if msg.arbitration_id != self._sensors_id:
            return
        if status is FrameStatus.FRESH:
            self._step(now, now, deadline=now + self.config.dt)
        elif status is FrameStatus.REPEATED:
            if self.config.lockstep:
                self._send_command(self.last_command, self.last_sensor_counter)
        elif status in INVALID and self.last_reading is not None and not self.config.lockstep \
                and now - self._last_step_time >= 0.5 * self.config.dt:
            self.write(self.update(now), now)

    def _step(self, scheduled: float, now: float, *, deadline: float | None) -> None:
        """update → write for one control step; with a ``deadline`` (not in lockstep) an
        overrun is counted when the write ends after it; a recorder gets the timestamps."""
        recorder = self.recorder
        if recorder is None and deadline is None:
            self.write(self.update(now), now)
            return
        clock = self.clock
        rx, bus_time = self._sensor_rx_time, self._sensor_bus_time
        read_end = clock() if recorder is not None else now
        command = self.update(now)
        update_end = clock() if recorder is not None else now
        self.write(command, now)
        write_end = clock()
        if deadline is not None and not self.config.lockstep:
            self.supervisor.overrun(write_end > deadline)
        if recorder is not None:
            recorder.step(scheduled, now, read_end, update_end, write_end, rx, bus_time if rx == rx else math.nan)

    def idle(self, now: float) -> None:
        """Between frames: once the sensor data are stale, a pressure hold (DEGRADED), then
        past ``failsafe_after`` FAILSAFE; each sent once."""
        if self.supervisor.idle_needs_step(now):
            self.write(self.update(now), now)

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
        """One control step from the newest sensor values; never raises (see the module doc)."""
        sup = self.supervisor
        self._last_step_time = now
        try:
            verdict = sup.verdict(now)
            if verdict is Verdict.BASE_BRAKING:
                command = BASE_BRAKING
            elif verdict is Verdict.HOLD:
                command = PRESSURE_HOLD
            else:
                reading = self.last_reading
                assert reading is not None          # the supervisor has seen a fresh frame
                # samples: the plant's sample periods since the last step (0: the last values again).
                out = self.core.step(reading, self.config.dt, hint_fresh=not sup.hint_stale, samples=self._samples)
                self._samples = 0
                if out.mode is AbsMode.FAILSAFE:
                    # A confirmed plausibility fault (ecu.plausibility): latched until a restart.
                    monitor = self.core.plausibility
                    sup.plausibility_fault(Dtc(self.core.fault), monitor.check if monitor is not None else "")
                    command = BASE_BRAKING
                elif out.mode is AbsMode.PASSIVE:
                    command = out
                    sup.controlled(AbsMode.PASSIVE)
                else:
                    mode = AbsMode.ACTIVE if sup.fresh else AbsMode.DEGRADED
                    command = out if out.mode is mode else ValveCommand(out.inlet_duty, out.outlet_duty, mode)
                    sup.controlled(mode)
        except Exception:
            self._exception("controller step", "controller step failed (step %d, context %r): FAILSAFE",
                            self.steps, (self.last_reading, self.core.slip_target))
            command = BASE_BRAKING
        sup.step_done()
        return command

    # -- write --------------------------------------------------------------------------
    def write(self, command: ValveCommand, now: float) -> None:
        """Send the valve command (answering the last sensor counter) and the status
        frames that are due by their GenMsgCycleTime."""
        self._send_command(command, self.last_sensor_counter)
        self.writes += 1
        if self.first_command_time is None:
            self.first_command_time = now
        if self._sensor_rx_time == self._sensor_rx_time:          # not NaN: this step answers a fresh frame
            self.sensor_to_command.append(self.clock() - self._sensor_rx_time)
            self._sensor_rx_time = math.nan
        # Lockstep runs on the plant's time (deterministic at any speed); otherwise on this clock.
        t = self.writes * self.config.dt if self.config.lockstep else now
        for name, schedule in self._status:
            if schedule.due(t):
                self._send_status(name)

    def _send_command(self, command: ValveCommand, echo: int) -> None:
        data = self.codec.encode_valve_command(command, self.counter, echo)
        self.counter = (self.counter + 1) % self._counter_modulus
        self._send("ValveCommand", data)
        self.last_command = command
        self.frames_sent += 1

    def _send(self, name: str, data: bytes) -> None:
        sent = self._sent
        sent[name] = sent.get(name, 0) + 1
        try:
            self.bus.send(self.profile.frame(name, data))
        except can.CanError as exc:
            self.supervisor.send_failed()
            n = self.supervisor.bus_errors
            if n == 1 or n % 1000 == 0:
                log.warning("send failed (%d so far): %s", n, exc)

    def _status_values(self, name: str) -> dict[str, float]:
        d = self.core.diagnostics()
        if name == "EcuStatus1":
            return {"z1": d.z1, "z2": d.z2, "d1_estimate": d.d1_estimate, "d2_estimate": d.d2_estimate}
        sup = self.supervisor
        errors = self.health.errors
        return {
            "theta_norm": d.theta_norm, "loop_overruns": sup.overruns % 256, "fault_flags": sup.flags,
            "dtc": int(sup.dtc), "e2e_errors": min(self.health.e2e_errors, 255),
            "unknown_frames": min(errors["unknown_id"] + errors["wrong_length"], 255),
            "bus_errors": min(sup.bus_errors + bus_error_frames(self.bus), 255)}

    def _send_status(self, name: str) -> None:
        try:
            self._send(name, self.codec.encode(name, self.codec.saturate(name, self._status_values(name))))
        except CodecError:
            self._errors.report("status frame", "status frame not sent")

    # -- loops --------------------------------------------------------------------------
    def run(self, stop: threading.Event, *, max_steps: int | None = None, until: float | None = None,
            start: float | None = None, trigger: str | None = None) -> None:
        """Run until ``stop`` is set, ``max_steps`` control steps in all (default: the
        config's) or, on the node's clock, ``until``. ``trigger`` overrides the config's
        (``abs-hil timing`` warms up frame-triggered); ``start``: the timer trigger's first
        deadline."""
        limit = max_steps if max_steps is not None else self.config.max_steps
        if (trigger or self.config.trigger) == "frame":
            self._run_frame_triggered(stop, limit, until)
        else:
            self._run_timer_triggered(stop, limit, until, start)

    def _run_frame_triggered(self, stop: threading.Event, max_steps: int | None, until: float | None) -> None:
        clock = self.clock
        recv = self.bus.recv
        sup = self.supervisor
        while not stop.is_set() and (max_steps is None or self.steps < max_steps):
            # Wake no later than the next staleness event, so it is seen within its time.
            wait = sup.wait_before(clock(), 0.05)
            msg = None
            try:
                msg = recv(wait)
                now = clock()
                if until is not None and now >= until:
                    return
                if msg is None:
                    self._report_missing_peer(now)
                else:
                    self.poll(msg, now)
                self.idle(now)            # freshness by time, on every pass
            except can.CanError as exc:
                self._bus_error(exc)
            except BusFault:
                raise                     # the bus supervisor gave up: the process ends
            except Exception:
                self._recover_from_exception("frame-triggered step", msg)

    def _run_timer_triggered(self, stop: threading.Event, max_steps: int | None, until: float | None,
                             start: float | None) -> None:
        loop = FixedRateLoop(self.config.dt, busy_wait=self.config.busy_wait, clock=self.clock, stop=stop,
                             start=start, until=until)
        self.loop_stats = loop.stats
        nan = math.nan
        for tick in loop:
            if max_steps is not None and self.steps >= max_steps:
                break
            now = tick.now
            try:
                self._sensor_rx_time = nan
                self.drain(now)
                if self.last_reading is None:
                    self._report_missing_peer(now)
                else:
                    self._step(tick.scheduled, now, deadline=None)
            except can.CanError as exc:
                self._bus_error(exc)
            except BusFault:
                raise                     # the bus supervisor gave up: the process ends
            except Exception:
                self._recover_from_exception("timer-triggered step", tick.index)
            self.supervisor.overrun(tick.done())

    def _bus_error(self, exc: Exception) -> None:
        self.supervisor.bus_error()
        n = self.supervisor.bus_errors
        if n == 1 or n % 1000 == 0:
            log.warning("bus error (%d so far): %s", n, exc)
        time.sleep(0.001)      # a dead bus must not spin the CPU

    def _exception(self, where: str, message: str, *args: object) -> None:
        self.supervisor.exception()
        self._errors.report(where, message, *args)

    def _recover_from_exception(self, where: str, context: object) -> None:
        """The loop boundary: log once with context, FAILSAFE, send base braking, back off; never re-raise."""
        self._exception(where, "%s failed (step %d, mode %s, context %r): FAILSAFE", where, self.steps,
                        self.mode.name, context)
        try:
            self._send_command(BASE_BRAKING, self.last_sensor_counter)
        except Exception:
            self._errors.report("safe command", "could not send base braking after the exception")
        time.sleep(0.001)      # an error on every pass must not spin the CPU

    def _report_missing_peer(self, now: float) -> None:
        if now - self._last_sensor_seen > self.config.peer_timeout and \
                now - self._last_peer_report > self.config.peer_timeout:
            self._last_peer_report = now
            log.warning("no %s frame for %.1f s: is the plant running on this bus?", self.sensor_frame,
                        now - self._last_sensor_seen)

    # -- report -------------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        stats = self.loop_stats
        sup = self.supervisor
        latencies = sorted(self.sensor_to_command)
        return {
            "steps": self.steps,
            "mode": sup.mode.name,
            "dtc": int(sup.dtc),
            "dtc_name": sup.dtc.name.lower(),
            "fault_flags": sup.flags,
            "exceptions": sup.exceptions,
            "foreign_commands": sup.foreign_commands,
            "bus_errors": sup.bus_errors,
            "frames_sent": self.frames_sent,
            "sent": dict(self._run_sent),
            "sent_on_close": dict(self._closing_sent),
            "missed_deadlines": stats.missed_deadlines if stats else 0,
            "overruns": sup.overruns,
            "sensor_to_command_p50_us": latencies[len(latencies) // 2] * 1e6 if latencies else None,
            "bus": bus_report(self.bus),
            **self.health.summary(),
        }
