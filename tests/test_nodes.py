"""The safe states of both nodes, on real python-can virtual buses (no mocks of python-can).

A test bus on the same virtual channel plays the peer: it sends frames (good and
bad) and reads what the node under test answers. The ECU is stepped frame by frame
through the frame trigger's own reactions (``EcuNode.poll`` / ``idle``) on a test
clock, or run in a thread on the real clock.
"""

from __future__ import annotations

import json
import logging
import signal
import subprocess
import sys
import threading
import time

import can
import pytest

from abs_common.codec import crc8_profile2, default_codec
from abs_common.frames import AbsMode, ValveCommand
from abs_common.wire import Dtc, EcuFault, PlantFault, PlantMode
from abs_hil.rig import open_transport
from ecu.node import EcuConfig, EcuNode
from ecu.registry import make_controller
from plant_sim.node import DEENERGISED, PlantNode, PlantNodeConfig
from plant_sim.scenario import load_scenario

from conftest import SHORT_SCENARIO, FakeClock as Clock

SHORT = str(SHORT_SCENARIO)
CODEC = default_codec()
READING = {"wheel_speed": 120.0, "chamber_pressure": 4e6, "vehicle_speed": 38.0}


def vbus(channel: str) -> can.BusABC:
    return can.Bus(interface="virtual", channel=channel, ignore_config=True)


@pytest.fixture
def rig(channel):
    """(ecu, peer bus, clock): an ECU on one virtual bus, the test's peer on another."""
    clock = Clock()
    peer = vbus(channel)
    ecu = EcuNode(vbus(channel), EcuConfig(recovery_frames=10), clock=clock)
    yield ecu, peer, clock
    ecu.bus.shutdown()
    peer.shutdown()


def sensor_frame(counter: int, **override) -> can.Message:
    modulus = CODEC.counter_modulus("PlantSensors")
    return CODEC.can_message("PlantSensors", CODEC.encode("PlantSensors", {**READING, **override}, counter % modulus))


def corrupt(msg: can.Message) -> can.Message:
    data = bytearray(msg.data)
    data[0] ^= 0x5A
    return CODEC.can_message(CODEC.name_of(msg.arbitration_id), bytes(data))


def deliver(ecu: EcuNode, clock: Clock, msg: can.Message | None, now: float) -> None:
    """Send ``msg`` on the peer side and let the ECU react as its frame trigger does."""
    clock.now = now
    if msg is not None:
        ecu.poll(ecu.bus.recv(1.0), now)
    else:
        ecu.idle(now)


def commands(peer: can.BusABC) -> list[tuple[ValveCommand, int, int]]:
    """Every ValveCommand the ECU sent so far: (command, counter, echo)."""
    out = []
    while (msg := peer.recv(0.0)) is not None:
        if msg.arbitration_id == CODEC.frame_id("ValveCommand"):
            decoded = CODEC.decode_message(msg)
            assert decoded.ok
            out.append((CODEC.valve_command(decoded), decoded.counter, decoded.values["sensor_counter_echo"]))
    return out


def status2(peer_frames: list[can.Message]) -> dict:
    frames = [m for m in peer_frames if m.arbitration_id == CODEC.frame_id("EcuStatus2")]
    return CODEC.decode_message(frames[-1]).values


def feed(ecu, peer, clock, counters, start=0.0):
    for i, counter in enumerate(counters):
        peer.send(sensor_frame(counter))
        deliver(ecu, clock, True, start + i * 1e-3)


# ---------------------------------------------------------------------------- ECU

def test_fresh_frames_give_active_commands_echoing_the_counter(rig):
    ecu, peer, clock = rig
    feed(ecu, peer, clock, range(5))
    sent = commands(peer)
    assert [c.mode for c, _, _ in sent] == [AbsMode.ACTIVE] * 5
    assert [echo for _, _, echo in sent] == [0, 1, 2, 3, 4]
    assert [counter for _, counter, _ in sent] == [0, 1, 2, 3, 4]
    assert ecu.fault_flags == 0 and ecu.dtc == 0


def test_one_bad_crc_frame_gives_a_degraded_step_on_the_last_valid_values(rig):
    ecu, peer, clock = rig
    feed(ecu, peer, clock, range(5))
    commands(peer)
    held = ecu.last_reading
    peer.send(corrupt(sensor_frame(5)))
    deliver(ecu, clock, True, 0.005)
    (command, _, echo), = commands(peer)
    assert command.mode is AbsMode.DEGRADED and ecu.mode is AbsMode.DEGRADED
    assert echo == 4 and ecu.last_reading == held
    assert ecu.health.errors["bad_crc"] == 1
    assert ecu.fault_flags & EcuFault.SENSOR_E2E and ecu.dtc == Dtc.SENSOR_INVALID
    feed(ecu, peer, clock, [6], start=0.006)                 # the next valid frame: ACTIVE again
    (command, _, _), = commands(peer)
    assert command.mode is AbsMode.ACTIVE and not ecu.fault_flags & EcuFault.SENSOR_E2E
    assert ecu.health.errors["skipped_counter"] == 1          # counter 5 never arrived valid


def test_out_of_range_frame_is_flagged_and_degraded(rig):
    ecu, peer, clock = rig
    feed(ecu, peer, clock, range(3))
    commands(peer)
    data = bytearray(sensor_frame(3).data)
    data[6] = data[7] = 0xFF                                   # vehicle_speed 655 m/s > DBC max
    data[0] = crc8_profile2(bytes(data), CODEC.data_id("PlantSensors"))
    peer.send(CODEC.can_message("PlantSensors", bytes(data)))
    deliver(ecu, clock, True, 0.003)
    (command, _, _), = commands(peer)
    assert command.mode is AbsMode.DEGRADED
    assert ecu.fault_flags & EcuFault.SENSOR_RANGE and ecu.health.errors["out_of_range"] == 1


def test_stale_sensors_hold_pressure_then_fail_safe_with_a_dtc_then_recover_after_a_valid_run(rig):
    ecu, peer, clock = rig
    feed(ecu, peer, clock, range(5))                             # last valid at 4 ms
    commands(peer)
    deliver(ecu, clock, None, 0.0069)                            # 2.9 ms: not yet stale
    assert commands(peer) == [] and ecu.mode is AbsMode.ACTIVE
    deliver(ecu, clock, None, 0.0071)                            # 3.1 ms > 3 × 1 ms cycle: detected
    (command, _, _), = commands(peer)
    assert (command.inlet_duty, command.outlet_duty, command.mode) == (0.0, 0.0, AbsMode.DEGRADED)
    assert ecu.mode is AbsMode.DEGRADED and ecu.dtc == Dtc.SENSOR_TIMEOUT
    assert ecu.fault_flags & EcuFault.SENSOR_TIMEOUT and ecu.health.errors["timeouts"] == 1
    deliver(ecu, clock, None, 0.015)
    assert commands(peer) == []                                  # the hold is sent once, not every wake-up
    deliver(ecu, clock, None, 0.0241)                            # 20.1 ms > failsafe_after: fail safe
    (command, _, _), = commands(peer)
    assert (command.inlet_duty, command.outlet_duty, command.mode) == (1.0, 0.0, AbsMode.FAILSAFE)
    assert ecu.mode is AbsMode.FAILSAFE and ecu.health.errors["timeouts"] == 1   # one gap, one timeout
    deliver(ecu, clock, None, 0.030)
    assert commands(peer) == []                                  # base braking sent once
    feed(ecu, peer, clock, range(5, 14), start=0.040)            # 9 valid frames: still FAILSAFE
    sent = commands(peer)
    assert all((c.inlet_duty, c.outlet_duty, c.mode) == (1.0, 0.0, AbsMode.FAILSAFE) for c, _, _ in sent)
    feed(ecu, peer, clock, [14], start=0.049)                    # the 10th: control again
    (command, _, _), = commands(peer)
    assert command.mode is AbsMode.ACTIVE and ecu.dtc == Dtc.SENSOR_TIMEOUT   # the DTC stays: most recent


def test_a_short_gap_costs_a_pressure_hold_not_a_hand_back_to_base_braking(rig):
    ecu, peer, clock = rig
    feed(ecu, peer, clock, range(5))                             # last valid at 4 ms
    commands(peer)
    deliver(ecu, clock, None, 0.0071)                            # stale: hold
    (command, _, _), = commands(peer)
    assert command.mode is AbsMode.DEGRADED
    feed(ecu, peer, clock, [5], start=0.012)                     # back after 8 ms (< 20 ms)
    (command, _, _), = commands(peer)
    assert command.mode is AbsMode.ACTIVE and ecu.mode is AbsMode.ACTIVE


def test_status_frame_reports_mode_dtc_and_counters(rig):
    ecu, peer, clock = rig
    feed(ecu, peer, clock, range(3))
    peer.send(corrupt(sensor_frame(3)))
    deliver(ecu, clock, True, 0.003)
    peer.send(can.Message(arbitration_id=0x555, data=b"\x00\x01", is_extended_id=False))
    deliver(ecu, clock, True, 0.0035)
    deliver(ecu, clock, None, 0.0071)
    for i in range(12):                                           # status goes out every 10 ms (GenMsgCycleTime)
        peer.send(sensor_frame(10 + i))
        deliver(ecu, clock, True, 0.0072 + i * 1e-3)
    frames = []
    while (m := peer.recv(0.0)) is not None:
        frames.append(m)
    values = status2(frames)
    assert values["dtc"] == Dtc.SENSOR_INVALID                    # the most recent: the out-of-order jump
    assert ecu.health.errors["timeouts"] == 1                     # the 3.6 ms gap before it was detected too
    assert values["e2e_errors"] >= 2                              # the bad CRC and the out-of-order jump
    assert values["unknown_frames"] == 1


def test_a_gap_longer_than_failsafe_after_enters_failsafe_even_if_the_loop_slept(rig):
    ecu, peer, clock = rig
    feed(ecu, peer, clock, range(3))
    commands(peer)
    feed(ecu, peer, clock, [3], start=0.030)                       # 28 ms later, no idle() in between
    (command, _, _), = commands(peer)
    assert command.mode is AbsMode.FAILSAFE and ecu.dtc == Dtc.SENSOR_TIMEOUT


class WrappedNdo:
    """The NDO behind a controller a test makes misbehave (its ``step``)."""

    name = "wrapped"

    def __init__(self) -> None:
        self.inner = make_controller("ndo")

    def step(self, measurement, dt):
        return self.inner.step(measurement, dt)

    def diagnostics(self):
        return self.inner.diagnostics()

    def reset(self):
        self.inner.reset()


class Exploding(WrappedNdo):
    name = "exploding"

    def __init__(self, bad) -> None:
        super().__init__()
        self.bad = bad
        self.calls = 0

    def step(self, measurement, dt):
        self.calls += 1
        if self.calls == 3:
            if self.bad == "raise":
                raise ZeroDivisionError("boom")
            return ValveCommand(float("nan"), 0.0)
        return self.inner.step(measurement, dt)


@pytest.mark.parametrize("bad", ["raise", "nan"])
def test_an_exception_in_the_step_is_logged_and_answered_with_base_braking(channel, caplog, bad):
    clock = Clock()
    peer = vbus(channel)
    ecu = EcuNode(vbus(channel), EcuConfig(), controller=Exploding(bad), clock=clock)
    try:
        with caplog.at_level(logging.ERROR, logger="abs_hil.ecu"):
            feed(ecu, peer, clock, range(4))
        sent = commands(peer)
        assert sent[2][0] == ValveCommand(1.0, 0.0, AbsMode.FAILSAFE)
        assert ecu.exceptions == 1 and ecu.dtc == Dtc.INTERNAL_EXCEPTION and ecu.fault_flags & EcuFault.EXCEPTION
        assert "controller step failed" in caplog.text and "step" in caplog.text
    finally:
        ecu.bus.shutdown()
        peer.shutdown()


def test_close_sends_base_braking(channel):
    peer = vbus(channel)
    with EcuNode(vbus(channel), EcuConfig()) as ecu:
        pass
    (command, _, _), = commands(peer)
    assert command == ValveCommand(1.0, 0.0, AbsMode.FAILSAFE)
    assert ecu.bus._is_shutdown
    peer.shutdown()


def test_ecu_thread_on_the_real_clock_goes_failsafe_within_the_timeout(channel):
    peer = vbus(channel)
    ecu = EcuNode(vbus(channel), EcuConfig())
    stop = threading.Event()
    thread = threading.Thread(target=ecu.run, args=(stop,), daemon=True)
    thread.start()
    try:
        for i in range(20):
            peer.send(sensor_frame(i))
            time.sleep(0.001)
        deadline = time.monotonic() + 2.0
        got = []
        while time.monotonic() < deadline:
            msg = peer.recv(0.1)
            if msg is not None and msg.arbitration_id == CODEC.frame_id("ValveCommand"):
                command = CODEC.valve_command(CODEC.decode_message(msg))
                got.append((time.monotonic(), command))
                if command.mode is AbsMode.FAILSAFE:
                    break
        assert got[-1][1] == ValveCommand(1.0, 0.0, AbsMode.FAILSAFE)
        assert ecu.dtc == Dtc.SENSOR_TIMEOUT
    finally:
        stop.set()
        thread.join(2)
        ecu.close()
        peer.shutdown()


def test_ecu_loop_survives_a_failing_frame_logger(channel, caplog):
    peer = vbus(channel)

    def logger(msg):
        raise OSError("disk full")

    ecu = EcuNode(vbus(channel), EcuConfig(), clock=Clock(), on_frame=logger)
    try:
        peer.send(sensor_frame(0))
        ecu.poll(ecu.bus.recv(1.0), 0.0)
        assert ecu.exceptions == 1 and "frame logger failed" in caplog.text
    finally:
        ecu.bus.shutdown()
        peer.shutdown()


def test_status_frames_follow_the_dbc_cycle_time_at_any_step(channel):
    """EcuStatus1/2 every 10 ms (GenMsgCycleTime) whatever the step: at dt = 5 ms a frame
    every second step; in lockstep the plant's repeats do not count as steps."""
    clock = Clock()
    peer = vbus(channel)
    ecu = EcuNode(vbus(channel), EcuConfig(dt=0.005), clock=clock)
    try:
        for k in range(40):                                          # 200 ms at 5 ms
            peer.send(sensor_frame(k))
            deliver(ecu, clock, True, k * 0.005)
        frames = []
        while (m := peer.recv(0.0)) is not None:
            frames.append(m.arbitration_id)
        assert frames.count(CODEC.frame_id("ValveCommand")) == 40
        assert frames.count(CODEC.frame_id("EcuStatus1")) == 20 == frames.count(CODEC.frame_id("EcuStatus2"))
    finally:
        ecu.bus.shutdown()
        peer.shutdown()


def test_lockstep_repeats_are_answered_but_do_not_advance_the_status_cycle(channel):
    clock = Clock()
    peer = vbus(channel)
    # The same synthetic reading every frame: a frozen sensor the plausibility checks would
    # (rightly) reject; this test is about the repeats' answers.
    ecu = EcuNode(vbus(channel), EcuConfig(clock="lockstep", plausibility=False), clock=clock)
    try:
        from abs_common.frames import SlipTargetHint

        peer.send(CODEC.can_message("SlipTarget", CODEC.encode_slip_target(SlipTargetHint(0.05, 1), 0)))
        deliver(ecu, clock, True, 0.0)                               # the bench's hint comes first
        for k in range(25):                                          # each frame twice: a plant re-send
            for _ in range(2):
                peer.send(sensor_frame(k))
                deliver(ecu, clock, True, k * 1.0)                   # wall time means nothing in lockstep
        frames = []
        while (m := peer.recv(0.0)) is not None:
            frames.append(m.arbitration_id)
        assert frames.count(CODEC.frame_id("ValveCommand")) == 50    # every repeat answered
        assert frames.count(CODEC.frame_id("EcuStatus1")) == 3       # steps 0, 10, 20
        assert ecu.mode is AbsMode.ACTIVE
    finally:
        ecu.bus.shutdown()
        peer.shutdown()


class Slow(WrappedNdo):
    """A controller whose step takes 3 ms (a 1 ms deadline cannot be met)."""

    name = "slow"

    def step(self, measurement, dt):
        time.sleep(0.003)
        return self.inner.step(measurement, dt)


@pytest.mark.parametrize("trigger", ["frame", "timer"])
def test_overruns_set_the_overrun_flag_and_dtc_and_count_on_the_status_frame(channel, trigger):
    peer = vbus(channel)
    ecu = EcuNode(vbus(channel), EcuConfig(trigger=trigger, failsafe_after=1.0, plausibility=False),
                  controller=Slow())                                         # plausibility off: a frozen reading
    stop = threading.Event()
    thread = threading.Thread(target=ecu.run, args=(stop,), daemon=True)
    thread.start()
    try:
        for k in range(60):
            peer.send(sensor_frame(k))
            time.sleep(0.002)
        statuses = []
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and len(statuses) < 2:
            msg = peer.recv(0.1)
            if msg is not None and msg.arbitration_id == CODEC.frame_id("EcuStatus2"):
                statuses.append(CODEC.decode_message(msg).values)
    finally:
        stop.set()
        thread.join(5)
        ecu.close()
        peer.shutdown()
    assert ecu.supervisor.overruns > 0 and ecu.summary()["overruns"] == ecu.supervisor.overruns
    assert ecu.dtc is Dtc.LOOP_OVERRUN or ecu.dtc is Dtc.SENSOR_TIMEOUT   # the most recent of the two
    assert any(s["loop_overruns"] > 0 for s in statuses)
    assert any(int(s["fault_flags"]) & EcuFault.OVERRUN for s in statuses)


def test_a_replay_flood_of_the_last_frame_cannot_keep_the_ecu_active(channel):
    """The genuine sender stops; its last frame is re-sent back to back. The copies carry
    no new alive counter, so the data age: DEGRADED (hold), then FAILSAFE, each sent once,
    and no copy is answered with a fresh command (issue 12, case 2)."""
    peer = vbus(channel)
    ecu = EcuNode(vbus(channel), EcuConfig())
    stop = threading.Event()
    thread = threading.Thread(target=ecu.run, args=(stop,), daemon=True)
    thread.start()
    try:
        for k in range(10):                    # back to back: no test-side sleep a loaded machine stretches
            peer.send(sensor_frame(k))
        replay = sensor_frame(9)
        flood_end = time.monotonic() + 0.5
        copies = 0
        while time.monotonic() < flood_end:
            peer.send(replay)
            copies += 1
        time.sleep(0.05)
        sent = commands(peer)
    finally:
        stop.set()
        thread.join(5)
        ecu.close()
        peer.shutdown()
    assert copies > 1000
    assert ecu.mode is AbsMode.FAILSAFE and ecu.dtc is Dtc.SENSOR_TIMEOUT
    assert ecu.health.errors["repeated_counter"] > 1000
    after = [c for c, _, _ in sent if c.mode is not AbsMode.ACTIVE]
    assert len(sent) <= 10 + 2                 # the genuine answers, a hold, base braking: not one per copy
    assert after[-1] == ValveCommand(1.0, 0.0, AbsMode.FAILSAFE)


def test_error_frames_are_counted_on_the_status_frame_and_in_the_summary(channel):
    """Crafted SocketCAN error frames (linux/can/error.h) on the ECU's supervised bus: counted
    by class, kept out of the data path, reported as EcuStatus2.bus_errors and in the JSON."""
    from abs_common.bus import SupervisedBus
    from abs_common.busstate import CAN_ERR_BUSOFF, CAN_ERR_PROT

    clock = Clock()
    peer = vbus(channel)
    ecu = EcuNode(SupervisedBus({"interface": "virtual", "channel": channel}), EcuConfig(), clock=clock)
    try:
        for _ in range(3):
            peer.send(can.Message(is_error_frame=True, arbitration_id=CAN_ERR_PROT, data=bytes(8)))
        peer.send(can.Message(is_error_frame=True, arbitration_id=CAN_ERR_BUSOFF, data=bytes(8)))
        for k in range(12):
            peer.send(sensor_frame(k))
            clock.now = k * 1e-3
            while (msg := ecu.bus.recv(0.05)) is not None:
                ecu.poll(msg, clock.now)
                if msg.arbitration_id == CODEC.frame_id("PlantSensors"):
                    break
        frames = []
        while (m := peer.recv(0.0)) is not None:
            frames.append(m)
        assert status2(frames)["bus_errors"] >= 4
        report = ecu.summary()["bus"]
        assert report["bus_errors_by_class"].get("protocol_error", 0) == 3 and report["bus_off_events"] == 1
        assert ecu.health.errors["unknown_id"] == 0          # error frames never reach the data path
    finally:
        ecu.close()
        peer.shutdown()


def test_a_lockstep_ecu_that_missed_the_first_hint_waits_for_the_plants_resend(channel):
    """The ECU joins the bus between the plant's first hint and its first sensor frame: it
    must not step on its default target (a deterministic run would differ from offline);
    the plant re-sends both, and the first step then has the bench's target."""
    from abs_common.frames import SlipTargetHint

    clock = Clock()
    peer = vbus(channel)
    ecu = EcuNode(vbus(channel), EcuConfig(clock="lockstep"), clock=clock)
    try:
        hint = CODEC.can_message("SlipTarget", CODEC.encode_slip_target(SlipTargetHint(0.05, 1), 0))
        peer.send(sensor_frame(0))
        deliver(ecu, clock, True, 0.0)
        assert commands(peer) == []                                   # not answered on the default target
        peer.send(hint)
        deliver(ecu, clock, True, 0.1)
        peer.send(sensor_frame(0))                                     # the plant's re-send, same counter
        deliver(ecu, clock, True, 0.1)
        (command, _, echo), = commands(peer)
        assert command.mode is AbsMode.ACTIVE and echo == 0 and ecu.core.slip_target == 0.05
    finally:
        ecu.close()
        peer.shutdown()


# -------------------------------------------------------------------------- plant

@pytest.fixture
def plant_rig(channel):
    clock = Clock()
    peer = vbus(channel)
    plant = PlantNode(vbus(channel), load_scenario(SHORT), PlantNodeConfig(clock="realtime"), clock=clock)
    yield plant, peer, clock
    plant.close()
    peer.shutdown()


def valve_frame(counter: int, inlet: float, outlet: float, echo: int = 0) -> can.Message:
    return CODEC.can_message("ValveCommand", CODEC.encode_valve_command(ValveCommand(inlet, outlet), counter, echo))


def test_plant_holds_a_stale_command_then_deenergises(plant_rig):
    plant, peer, clock = plant_rig
    reading = plant.plant.reading()
    timeouts_at = {}
    for step in range(26):
        clock.now = step * 1e-3

        def respond(step=step):
            if step < 3:
                peer.send(valve_frame(step, 0.2, 0.7))
        reading = plant.realtime_step(step, reading, clock.now, respond)
        timeouts_at[step] = plant.valve_timeouts
    # Commands at 0..2 ms. Older than 3 ms (from 6 ms): detected and counted, the duties
    # held; older than 20 ms (from 23 ms): de-energised, inlet open, outlet closed.
    trace = plant.trace()
    assert timeouts_at[5] == 0 and timeouts_at[6] == 1
    assert list(trace["inlet_valve_duty"][:23]) == [0.2] * 23
    assert list(trace["inlet_valve_duty"][23:]) == [1.0] * 3
    assert list(trace["outlet_valve_duty"][23:]) == [0.0] * 3
    assert plant.mode == PlantMode.VALVES_DEENERGISED and plant.valve_timeouts == 1
    assert plant.fault_flags & PlantFault.COMMAND_TIMEOUT
    assert plant.applied_command(0.0251) == DEENERGISED


def test_plant_ignores_bad_command_frames_and_counts_them(plant_rig):
    plant, peer, _ = plant_rig
    reading = plant.plant.reading()

    def respond():
        peer.send(valve_frame(0, 0.3, 0.3))
        peer.send(corrupt(valve_frame(1, 0.0, 1.0)))
        peer.send(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))
    plant.realtime_step(0, reading, 0.0, respond)
    assert plant.command == ValveCommand(0.3, 0.3)
    assert plant.health.errors["bad_crc"] == 1 and plant.health.errors["unknown_id"] == 1


# ---------------------------------------------------------------- logs survive (processes)


_CRASHING_ECU = """
import sys
import ecu.__main__ as m
from ecu.node import EcuNode
original = EcuNode.run
def run(self, stop, max_steps=None):
    # Exceptions inside a step are caught at the loop boundary; this one escapes the node.
    original(self, stop, max_steps=20)
    raise RuntimeError("injected: an exception escaping the node")
EcuNode.run = run
sys.exit(m.main(sys.argv[1:]))
"""


def _ecu_process(transport, log, summary, crash=False):
    args = [*transport.args, "--clock", "realtime", "--log", str(log), "--summary", str(summary)]
    cmd = [sys.executable, "-c", _CRASHING_ECU, *args] if crash else [sys.executable, "-m", "ecu", *args]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_ecu(peer, proc, timeout=30.0):
    """Send sensor frames until the ECU answers (it has started)."""
    deadline = time.monotonic() + timeout
    counter = 0
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.stderr.read()
        peer.send(sensor_frame(counter))
        counter += 1
        msg = peer.recv(0.05)
        while msg is not None:
            if msg.arbitration_id == CODEC.frame_id("ValveCommand"):
                return counter
            msg = peer.recv(0.0)
    raise AssertionError("the ECU did not answer")


@pytest.mark.slow
@pytest.mark.parametrize("how, suffix", [("SIGTERM", ".blf"), ("SIGINT", ".asc"), ("exception", ".blf"),
                                         ("peer SIGKILL", ".log")])
def test_ecu_log_survives(tmp_path, how, suffix):
    """Every frame the ECU received is in its log, readable by python-can to the last one."""
    log, summary = tmp_path / f"ecu{suffix}", tmp_path / "ecu.json"
    with open_transport(prefer="remote") as transport:
        peer = can.Bus(**transport.config, ignore_config=True)
        plant = None
        try:
            proc = _ecu_process(transport, log, summary, crash=how == "exception")
            sent = _wait_for_ecu(peer, proc)
            if how == "peer SIGKILL":
                plant = subprocess.Popen([sys.executable, "-m", "plant_sim", SHORT, *transport.args, "--clock",
                                          "realtime"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
                time.sleep(3.0)                      # the plant runs against the ECU for a while
                plant.send_signal(signal.SIGKILL)
                plant.wait(10)
                time.sleep(0.3)
            else:
                deadline = time.monotonic() + 20.0
                i = 0
                while (i < 200 or how == "exception") and proc.poll() is None and time.monotonic() < deadline:
                    peer.send(sensor_frame(sent + i))           # the crashing ECU stops after 20 steps
                    i += 1
                    time.sleep(0.0005)
            time.sleep(0.3)
            if how in ("SIGTERM", "SIGINT", "peer SIGKILL"):
                proc.send_signal(signal.SIGTERM if how != "SIGINT" else signal.SIGINT)
            code = proc.wait(20)
            stderr = proc.stderr.read()
        finally:
            peer.shutdown()
            if plant is not None and plant.poll() is None:
                plant.kill()
    if how == "exception":
        assert code != 0 and "injected" in stderr
    else:
        assert code == 0, stderr
    frames = list(can.LogReader(str(log)))
    received = json.loads(summary.read_text())["frames"]
    assert len(frames) == sum(received.values()) > 0
    assert frames[-1].arbitration_id in CODEC.frame_ids.values()


@pytest.mark.slow
def test_ecu_sigkilled_and_restarted_during_a_realtime_stop(tmp_path):
    """Two real processes: the ECU is SIGKILLed mid-stop (no safe command is sent), the
    plant de-energises its valves within the command timeout, a new ECU takes over."""
    with open_transport(prefer="remote") as transport:
        ecu_args = [sys.executable, "-m", "ecu", *transport.args, "--clock", "realtime"]
        first = subprocess.Popen(ecu_args, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        plant = subprocess.Popen([sys.executable, "-m", "plant_sim", "paper", *transport.args, "--clock", "realtime",
                                  "--summary", str(tmp_path / "plant.json"), "--trace", str(tmp_path / "t.npz")],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        second = None
        try:
            time.sleep(4.0)                 # start-up (imports) plus about a second of the stop
            first.send_signal(signal.SIGKILL)
            first.wait(10)
            second = subprocess.Popen(ecu_args, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
            assert plant.wait(60) == 0
        finally:
            for proc in (first, second, plant):
                if proc is not None and proc.poll() is None:
                    proc.send_signal(signal.SIGTERM)
                    proc.wait(10)
    summary = json.loads((tmp_path / "plant.json").read_text())
    assert summary["valve_timeouts"] >= 1                      # de-energised while no ECU was there
    import numpy as np

    trace = np.load(tmp_path / "t.npz")
    modes = trace["mode"]
    off = np.flatnonzero(modes == int(AbsMode.FAILSAFE))      # de-energised steps (recorded as FAILSAFE)
    assert off.size > 0
    assert (modes[off[0]:] == int(AbsMode.ACTIVE)).sum() > 100  # after it, the second ECU controlled again
    assert float(trace["final"][2]) < 1.0                       # the vehicle stopped
