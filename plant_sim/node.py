"""The plant process shell: the emulated hydraulic unit and wheel on a CAN bus.

Each step publishes the bench's SlipTarget (cyclic and on change), the sensor frame
of the plant's sensor preset (PlantSensors for ``ideal``, ProductionSensors for
``production``: the DBC's SensorPreset) and, every 10 ms, PlantTruth and PlantStatus;
then it advances the plant by dt with the valve command it holds. Two clocks:

- ``lockstep``: the plant advances step k only when the ValveCommand answering
  PlantSensors k (``sensor_counter_echo``) has arrived; it re-sends the sensor
  frame if none comes within ``resend_after`` and gives up after ``peer_timeout``.
  A run is then deterministic at any speed and equals the offline sim.
- ``realtime``: time-triggered at dt on the plant's own monotonic clock; it applies
  the newest valid command, and a command stale beyond its timeout (3 cycles)
  de-energises the solenoids: inlet open, outlet closed, as real hardware does.

Both wait for the ECU's first command before the scenario starts, so the start
order of the two processes does not matter.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from array import array
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import numpy as np

from abs_common.codec import Codec, default_codec
from abs_common.bus import bus_report
from abs_common.errors import BusFault, CodecError, PeerMissing
from abs_common.frames import ProductionReading, SensorReading, SlipTargetHint, ValveCommand
from abs_common.health import FrameStatus
from abs_common.loop import CyclicSchedule, FixedRateLoop, LoopStats
from abs_common.process import ErrorLog
from abs_common.profile import BusProfile, build_profile
from abs_common.wire import AbsMode, PlantFault, PlantMode

from .bench import HintSender
from .model import Plant, Reading
from .scenario import Scenario
from .settings import CLOCKS, PlantNodeConfig, build_plant

__all__ = ["PlantNode", "PlantNodeConfig", "PeerMissing", "DEENERGISED", "CLOCKS", "TRACE_COLUMNS"]

log = logging.getLogger("abs_hil.plant")

# De-energised solenoids: inlet normally open, outlet normally closed.
DEENERGISED = ValveCommand(1.0, 0.0, AbsMode.FAILSAFE)
_COMMAND_TIMEOUT = int(PlantFault.COMMAND_TIMEOUT)
_COMMAND_E2E = int(PlantFault.COMMAND_E2E)
_SENSOR_SATURATED = int(PlantFault.SENSOR_SATURATED)
_EXCEPTION = int(PlantFault.EXCEPTION)

TRACE_COLUMNS = ("time", "wheel_speed", "vehicle_speed", "chamber_pressure", "wheel_cylinder_pressure",
                 "slip", "slip_target", "friction", "surface_code", "distance",
                 "inlet_valve_duty", "outlet_valve_duty", "mode")


class PlantNode:
    """One emulated plant on one bus; a context manager that shuts the bus down on exit."""

    def __init__(self, bus: can.BusABC, scenario: Scenario, config: PlantNodeConfig = PlantNodeConfig(), *,
                 codec: Codec | None = None, clock: Callable[[], float] = time.monotonic,
                 plant: Plant | None = None, on_frame: Callable[[can.Message, float], None] | None = None,
                 on_send: Callable[[can.Message], None] | None = None, profile: BusProfile | None = None) -> None:
        """``on_frame(msg, now)`` sees every received frame, ``on_send(msg)`` every frame
        just before it is sent (``abs-hil timing`` stamps them there). ``profile``: the bus
        profile (default: the one ``config.profile`` names)."""
        self.bus = bus
        self.on_frame = on_frame
        self.on_send = on_send
        self.scenario = scenario
        self.config = config
        self.codec = codec or default_codec()
        self.clock = clock
        self.plant = plant if plant is not None else build_plant(scenario)
        self.profile = profile if profile is not None else build_profile(config.profile, self.codec)
        self.health = self.profile.receive_health(("ValveCommand",), step=self.config.dt)
        self.command_timeout = self.health.timeout["ValveCommand"]
        self.hints = HintSender(self.codec.cycle_time("SlipTarget"))
        self._valve_id = self.codec.frame_id("ValveCommand")
        self._truth_due = CyclicSchedule(self.codec.cycle_time("PlantTruth"))
        self._status_due = CyclicSchedule(self.codec.cycle_time("PlantStatus"))
        self.sensor_frame = self.codec.sensor_frame(self.plant.config.sensors.preset)
        self._counter_modulus = {name: self.codec.counter_modulus(name) for name in (self.sensor_frame, "SlipTarget")}
        lo_hi = [self.codec.signal_range("PlantSensors", s) for s in ("wheel_speed", "chamber_pressure",
                                                                     "vehicle_speed")]
        self._sensor_max = tuple(hi for _, hi in lo_hi)
        self._accel_range = self.codec.signal_range("ProductionSensors", "longitudinal_acceleration")
        self.mode = PlantMode.WAITING
        self.fault_flags = 0
        self.valve_timeouts = 0
        self.resends = 0
        self.stale_echoes = 0
        self.bus_errors = 0
        self.exceptions = 0
        self._last_command_time = -math.inf
        self.steps = 0
        self.sensor_counter = 0
        self._next_counter = 0
        self.slip_counter = 0
        self._last_hint_frame: bytes | None = None
        self.command: ValveCommand = DEENERGISED
        self.loop_stats: LoopStats | None = None
        self.wall_time = math.nan
        self.ended = "not started"
        self._rows = {name: array("d") for name in TRACE_COLUMNS}
        self._errors = ErrorLog(log)
        self.sent: dict[str, int] = {}            # frames handed to the bus, by message
        self._closed = False

    def __enter__(self) -> PlantNode:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            try:
                self.bus.shutdown()
            except Exception:
                log.debug("bus shutdown failed", exc_info=True)

    # -- write --------------------------------------------------------------------------
    def _send(self, name: str, data: bytes) -> None:
        msg = self.profile.frame(name, data)
        self.sent[name] = self.sent.get(name, 0) + 1
        if self.on_send is not None:
            self.on_send(msg)
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            self.bus_errors += 1
            if self.bus_errors == 1 or self.bus_errors % 1000 == 0:
                log.warning("send failed (%d so far): %s", self.bus_errors, exc)

    def publish(self, reading: Reading, step: int) -> None:
        """SlipTarget (when due), the sensor frame with the next alive counter, and, every
        10 ms of steps, PlantTruth and PlantStatus."""
        plant = self.plant
        surface = plant.surface
        hint = SlipTargetHint(surface.slip_target, surface.code)
        if self.hints.due(plant.time, hint):
            self._last_hint_frame = self.codec.encode_slip_target(hint, self.slip_counter)
            self._send("SlipTarget", self._last_hint_frame)
            self.slip_counter = (self.slip_counter + 1) % self._counter_modulus["SlipTarget"]
        self.sensor_counter = self._next_counter
        self._next_counter = (self._next_counter + 1) % self._counter_modulus[self.sensor_frame]
        self._send_sensors(reading)
        t = plant.time
        if self._truth_due.due(t):
            self._send("PlantTruth", self.codec.encode_plant_truth(plant.truth()))
        if self._status_due.due(t):
            self._send_status()

    def _send_sensors(self, reading: Reading) -> None:
        if isinstance(reading, ProductionReading):
            lo, hi = self._accel_range
            a = reading.longitudinal_acceleration
            if not lo <= a <= hi:
                self.fault_flags |= _SENSOR_SATURATED
                reading = ProductionReading(reading.wheel_edge_count, reading.wheel_edge_age, reading.brake_pressure,
                                            lo if a < lo else hi)
            self._send(self.sensor_frame, self.codec.encode_production_reading(reading, self.sensor_counter))
            return
        w_max, p_max, v_max = self._sensor_max
        if reading.wheel_speed > w_max or reading.chamber_pressure > p_max or reading.vehicle_speed > v_max:
            self.fault_flags |= _SENSOR_SATURATED
            reading = SensorReading(min(reading.wheel_speed, w_max), min(reading.chamber_pressure, p_max),
                                    min(reading.vehicle_speed, v_max))
        self._send("PlantSensors", self.codec.encode_sensor_reading(reading, self.sensor_counter))

    def _send_status(self) -> None:
        codec = self.codec
        status = codec.saturate("PlantStatus", {
            "valve_timeouts": min(self.valve_timeouts, 255), "e2e_errors": min(self.health.e2e_errors, 255),
            "unknown_frames": min(self.health.errors["unknown_id"] + self.health.errors["wrong_length"], 255),
            "plant_mode": int(self.mode), "fault_flags": self.fault_flags})
        self._send("PlantStatus", codec.encode("PlantStatus", status))

    # -- read ---------------------------------------------------------------------------
    def _take(self, msg: can.Message, now: float) -> tuple[ValveCommand, int] | None:
        """A fresh, valid ValveCommand and its echo, or None (counted by the health monitor)."""
        if self.on_frame is not None:
            self.on_frame(msg, now)
        if msg.arbitration_id != self._valve_id:
            self.health.accept(msg, now)
            return None
        status, decoded = self.health.accept(msg, now)
        if status is not FrameStatus.FRESH or decoded is None:     # FRESH always carries its Decoded
            if status in (FrameStatus.BAD_CRC, FrameStatus.OUT_OF_ORDER, FrameStatus.OUT_OF_RANGE):
                self.fault_flags |= _COMMAND_E2E
            return None
        try:
            return self.codec.valve_command(decoded), int(decoded.values["sensor_counter_echo"])
        except CodecError:
            return None

    # -- record -------------------------------------------------------------------------
    def _record(self, reading: Reading, command: ValveCommand) -> None:
        truth = self.plant.truth()
        rows = self._rows
        w, _, x2, *_ = self.plant.state          # the true ω and x2 (the ideal preset's reading, bit for bit)
        for name, value in (("time", truth.time), ("wheel_speed", w),
                            ("vehicle_speed", truth.vehicle_speed), ("chamber_pressure", x2),
                            ("wheel_cylinder_pressure", truth.wheel_cylinder_pressure), ("slip", truth.slip),
                            ("slip_target", self.plant.surface.slip_target), ("friction", truth.friction),
                            ("surface_code", truth.surface_code), ("distance", truth.distance),
                            ("inlet_valve_duty", command.inlet_duty), ("outlet_valve_duty", command.outlet_duty),
                            ("mode", int(command.mode))):
            rows[name].append(value)

    def trace(self) -> dict[str, np.ndarray]:
        """Per-step samples (the same columns as the offline sim's plant side)."""
        return {name: np.frombuffer(values, dtype=float).copy() for name, values in self._rows.items()}

    def save_trace(self, path: str | Path) -> None:
        truth = self.plant.truth()
        np.savez(path, allow_pickle=False, **self.trace(),        # numbers and one string: nothing to pickle
                 final=np.array([truth.time, truth.distance, truth.vehicle_speed]),
                 dt=np.array(self.config.dt), stop_speed=np.array(self.scenario.stop_speed),
                 surface_changes=np.array(self.scenario.surface_change_times),
                 sensors=np.array(self.plant.config.sensors.preset))

    # -- loops --------------------------------------------------------------------------
    def _finished(self, step: int, max_steps: int) -> bool:
        if self.plant.truth().vehicle_speed < self.scenario.stop_speed:
            self.ended = "vehicle below stop speed"
            return True
        if step >= max_steps:
            self.ended = "duration reached"
            return True
        return False

    def run(self, stop: threading.Event) -> None:
        """Run the scenario to its end (or until ``stop``).

        Raises:
            PeerMissing: no ECU answered within ``peer_timeout``.
        """
        started = self.clock()
        try:
            if self.config.clock == "lockstep":
                self._run_lockstep(stop)
            else:
                self._run_realtime(stop)
        finally:
            self.wall_time = self.clock() - started
            self.mode = PlantMode.STOPPED

    def _await_command(self, echo: int, reading: Reading, stop: threading.Event) -> ValveCommand | None:
        """Lockstep: wait for the command answering sensor counter ``echo``, re-sending
        the sensor frame every ``resend_after`` and giving up after ``peer_timeout``.
        Both clocks run whether or not other frames keep arriving (a flood of unrelated
        frames must not stall a lost frame's re-send)."""
        clock, recv = self.clock, self.bus.recv
        cfg = self.config
        sent = clock()
        first = sent
        while not stop.is_set():
            msg = recv(cfg.resend_after / 4)
            now = clock()
            if msg is not None:
                taken = self._take(msg, now)
                if taken is not None:
                    command, got_echo = taken
                    if got_echo == echo:
                        return command
                    self.stale_echoes += 1
            if now - first > cfg.peer_timeout:
                raise PeerMissing(f"no ValveCommand answered {self.sensor_frame} {echo} within "
                                  f"{cfg.peer_timeout:g} s: is the ECU running on this bus?")
            if now - sent > cfg.resend_after:
                self.resends += 1
                if self.steps == 0 and self.resends % 20 == 1:
                    log.info("waiting for the ECU (%.1f s)", now - first)
                # The last hint goes again too, with its own counter: an ECU that started
                # late (or lost it) gets the slip target this step was meant to see; one that
                # has it sees a repeated counter and ignores it.
                if self._last_hint_frame is not None:
                    self._send("SlipTarget", self._last_hint_frame)
                self._send_sensors(reading)
                sent = now
        return None

    def _run_lockstep(self, stop: threading.Event) -> None:
        cfg = self.config
        plant = self.plant
        max_steps = self.scenario.max_steps(cfg.dt)
        reading = plant.reading()
        step = 0
        while not stop.is_set() and not self._finished(step, max_steps):
            try:
                self.publish(reading, step)
                command = self._await_command(self.sensor_counter, reading, stop)
                if command is None:
                    self.ended = "stopped"
                    break
                self.mode = PlantMode.RUNNING
            except (PeerMissing, BusFault):
                raise
            except can.CanError as exc:
                self._bus_error(exc)
                command = DEENERGISED
            except Exception:
                self._count_exception("lockstep step", step)
                command = DEENERGISED
            self.command = command
            self._record(reading, command)
            reading = plant.step(command, cfg.dt)
            step += 1
            self.steps = step

    def _run_realtime(self, stop: threading.Event) -> None:
        cfg = self.config
        max_steps = self.scenario.max_steps(cfg.dt)
        reading = self.plant.reading()
        # Wait for the ECU before the scenario's clock starts.
        self.publish(reading, 0)
        first = self._await_command(self.sensor_counter, reading, stop)
        if first is None:
            self.ended = "stopped"
            return
        self.command = first
        self.mode = PlantMode.RUNNING
        self._last_command_time = self.clock()
        loop = FixedRateLoop(cfg.dt, busy_wait=cfg.busy_wait, clock=self.clock, stop=stop)
        self.loop_stats = loop.stats
        step = 0
        for tick in loop:
            if self._finished(step, max_steps):
                tick.done()
                break
            reading = self.realtime_step(step, reading, tick.now)
            step += 1
            tick.done()

    # -- one realtime step (also driven by a simulated clock: abs_hil.faults) ------------
    def realtime_step(self, step: int, reading: Reading, now: float,
                      respond: Callable[[], None] | None = None) -> Reading:
        """One step of the realtime protocol: take the commands that arrived, apply the
        newest (held when older than its timeout, de-energised past ``deenergise_after``),
        publish this step's sensors, advance the plant. Never raises for a bad frame.

        ``respond``: a simulated peer that answers this step's sensor frame at once (the
        fault campaign steps the ECU there); the sensors then go out before the commands
        are taken, so the step applies the answer to its own frame, as lockstep does.
        """
        command = DEENERGISED
        try:
            if respond is not None:
                self.publish(reading, step)
                respond()
            recv = self.bus.recv
            while True:
                msg = recv(0.0)
                if msg is None:
                    break
                self.receive(msg, now)
            command = self.applied_command(now)
            if respond is None:
                self.publish(reading, step)
        except can.CanError as exc:
            self._bus_error(exc)
            command = DEENERGISED
        except BusFault:
            raise                     # the bus supervisor gave up: the process ends
        except Exception:
            self._count_exception("realtime step", step)
            command = DEENERGISED
        self._record(reading, command)
        reading = self._step_plant(command)
        self.steps = step + 1
        return reading

    def receive(self, msg: can.Message, now: float) -> None:
        """Take one received frame: a fresh valid ValveCommand becomes the held command."""
        taken = self._take(msg, now)
        if taken is not None:
            self.command = taken[0]
            self._last_command_time = now

    def applied_command(self, now: float) -> ValveCommand:
        """The command to apply now: the newest one; held (flagged, counted once) when
        older than its timeout; DEENERGISED when older than ``deenergise_after``."""
        # The receive health's timeout test (3 cycles, a 1e-6 margin against clock rounding).
        if self.health.stale("ValveCommand", now):
            if not self.fault_flags & _COMMAND_TIMEOUT:
                self.valve_timeouts += 1
                self.fault_flags |= _COMMAND_TIMEOUT
            age = now - self._last_command_time
            if age > max(self.config.deenergise_after, self.command_timeout) * (1.0 + 1e-6):
                if self.mode is not PlantMode.VALVES_DEENERGISED:
                    log.warning("valve command stale for %.1f ms: solenoids de-energised", age * 1e3)
                self.mode = PlantMode.VALVES_DEENERGISED
                return DEENERGISED
            return self.command
        self.fault_flags &= ~_COMMAND_TIMEOUT
        self.mode = PlantMode.RUNNING
        return self.command

    def restart_shell(self) -> None:
        """What a restart of the plant process does to what it sends and receives: alive
        counters from 0, a new receive health monitor and hint sender, no held command;
        the bus profile's freshness restored from its store (``BusProfile.restarted``).
        The emulated hydraulics and vehicle (``self.plant``) carry on, as hardware would."""
        self.profile = self.profile.restarted()
        self.health = self.profile.receive_health(("ValveCommand",), step=self.config.dt)
        self.hints = HintSender(self.codec.cycle_time("SlipTarget"))
        self.sensor_counter = self._next_counter = self.slip_counter = 0
        self._last_hint_frame = None
        self.command = DEENERGISED
        self._last_command_time = -math.inf
        self._truth_due.reset()
        self._status_due.reset()
        self.mode = PlantMode.WAITING

    def hold_deenergised(self, reading: Reading) -> Reading:
        """A step with the shell down (the plant process restarting): no frames, the
        solenoids de-energised, the hydraulics and vehicle carry on."""
        self._record(reading, DEENERGISED)
        self.steps += 1
        return self._step_plant(DEENERGISED)

    def _step_plant(self, command: ValveCommand) -> Reading:
        return self.plant.step(command, self.config.dt)

    def _bus_error(self, exc: Exception) -> None:
        self.bus_errors += 1
        if self.bus_errors == 1 or self.bus_errors % 1000 == 0:
            log.warning("bus error (%d so far): %s", self.bus_errors, exc)

    def _count_exception(self, where: str, context: object) -> None:
        """The loop boundary: log once with context (then counted); the step runs with
        de-energised valves."""
        self.exceptions += 1
        self.fault_flags |= _EXCEPTION
        self._errors.report(where, "%s failed (step %d, context %r): valves de-energised for this step", where,
                            self.steps, context)

    # -- report -------------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        stats = self.loop_stats
        truth = self.plant.truth()
        return {
            "steps": self.steps,
            "ended": self.ended,
            "clock": self.config.clock,
            "wall_time_s": self.wall_time,
            "sim_time_s": truth.time,
            "valve_timeouts": self.valve_timeouts,
            "resends": self.resends,
            "stale_echoes": self.stale_echoes,
            "sent": dict(self.sent),
            "bus_errors": self.bus_errors,
            "exceptions": self.exceptions,
            "fault_flags": self.fault_flags,
            "missed_deadlines": stats.missed_deadlines if stats else 0,
            "overruns": stats.overruns if stats else 0,
            "bus": bus_report(self.bus),
            **self.health.summary(),
        }
