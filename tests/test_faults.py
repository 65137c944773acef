"""The fault injector at the bus boundary and the campaign's cases (short scenario)."""

from __future__ import annotations

import uuid
from pathlib import Path

import can
import pytest

from abs_common.codec import default_codec
from abs_common.faultinject import Fault, FaultyBus, InjectorNode
from abs_common.health import FrameStatus, ReceiveHealth
from abs_hil.faults import Case, default_cases, markdown, run_campaign, run_case
from abs_hil.sim import bus_quantisers, run_offline
from ecu.registry import make_controller
from plant_sim.scenario import load_scenario

CODEC = default_codec()
SHORT = str(Path(__file__).parent / "data" / "short.toml")
READING = {"wheel_speed": 120.0, "chamber_pressure": 4e6, "vehicle_speed": 38.0}


class Clock:
    now = 0.0

    def __call__(self):
        return self.now


@pytest.fixture
def pair():
    channel = f"inj-{uuid.uuid4().hex[:8]}-x"
    tx = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    rx = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    yield tx, rx
    tx.shutdown()
    rx.shutdown()


def send_sensors(bus, n, clock, start=0.0, **override):
    for i in range(n):
        clock.now = start + i * 1e-3
        bus.send(CODEC.can_message("PlantSensors", CODEC.encode("PlantSensors", {**READING, **override}, i % 16)))
        if isinstance(bus, FaultyBus):
            bus.pump(clock.now)


def received(rx):
    out = []
    while (m := rx.recv(0.0)) is not None:
        out.append(m)
    return out


def statuses(msgs):
    health = ReceiveHealth(CODEC, ("PlantSensors",))
    return [health.accept(m, i * 1e-3)[0] for i, m in enumerate(msgs)], health


def test_burst_drop_inside_the_window_only(pair):
    tx, rx = pair
    clock = Clock()
    bus = FaultyBus(tx, [Fault("drop", 0.003, 0.006)], clock)
    send_sensors(bus, 10, clock)
    assert len(received(rx)) == 7 and bus.stats.dropped == 3 and bus.stats.first_event == 0.003


def test_bad_crc_and_frozen_counter_are_what_health_sees(pair):
    tx, rx = pair
    clock = Clock()
    send_sensors(FaultyBus(tx, [Fault("bad_crc", 0.0, 0.005)], clock), 10, clock)
    got, health = statuses(received(rx))
    assert got[:5] == [FrameStatus.BAD_CRC] * 5 and health.errors["bad_crc"] == 5
    send_sensors(FaultyBus(tx, [Fault("frozen_counter", 0.0, 1.0)], clock), 5, clock)
    got, health = statuses(received(rx))
    assert got == [FrameStatus.FRESH] + [FrameStatus.REPEATED] * 4


def test_signal_faults_keep_e2e_valid(pair):
    tx, rx = pair
    clock = Clock()
    send_sensors(FaultyBus(tx, [Fault("offset", 0.0, 1.0, signal="wheel_speed", amount=10.0)], clock), 3, clock)
    for msg in received(rx):
        decoded = CODEC.decode_message(msg)
        assert decoded.ok and decoded.values["wheel_speed"] == pytest.approx(130.0)
    send_sensors(FaultyBus(tx, [Fault("out_of_range", 0.0, 1.0, signal="vehicle_speed")], clock), 2, clock)
    for msg in received(rx):
        decoded = CODEC.decode_message(msg)
        assert decoded.crc_ok and not decoded.in_range


def test_delay_holds_frames_until_due(pair):
    tx, rx = pair
    clock = Clock()
    bus = FaultyBus(tx, [Fault("delay", 0.0, 1.0, delay=0.002)], clock)
    send_sensors(bus, 1, clock)
    assert received(rx) == []
    bus.pump(0.002)
    assert len(received(rx)) == 1


def test_flood_and_rogue(pair):
    tx, rx = pair
    node = InjectorNode(tx, [Fault("flood", 0.0, 1.0, rate=5), Fault("rogue_valves", 0.0, 1.0)])
    node.emit(0.0, 3)
    msgs = received(rx)
    assert len(msgs) == 6
    rogue = [m for m in msgs if m.arbitration_id == CODEC.frame_id("ValveCommand")]
    assert len(rogue) == 1 and CODEC.decode_message(rogue[0]).ok


def test_unknown_fault_kind_is_a_config_error():
    with pytest.raises(ValueError, match="kind"):
        Fault("gremlins")


# ---------------------------------------------------------------------------- campaign

def test_fault_free_harness_equals_the_offline_quantised_run():
    scenario = load_scenario(SHORT)
    offline = run_offline(scenario, make_controller("ndo", delay=scenario.plant.delay), 1e-3,
                          **bus_quantisers(CODEC))
    row = run_case(SHORT, None)
    assert row["steps"] == offline.metrics.steps
    assert row["slip_mae"] == offline.metrics.slip_mae
    assert row["lost_frames"] == 0 and row["unlogged_frames"] == 0 and row["logged_frames"] >= 2 * row["steps"]


@pytest.mark.parametrize("case, mode, dtc", [
    (Case("burst", "", (Fault("drop", 0.2, 0.22),)), "FAILSAFE", "sensor_timeout"),
    (Case("crc", "", (Fault("bad_crc", 0.2, 0.25),)), "FAILSAFE", "sensor_timeout"),
    (Case("frozen", "", (Fault("frozen_counter", 0.2, 0.25),)), "FAILSAFE", "sensor_timeout"),
    (Case("one_bad", "", (Fault("bad_crc", 0.2, 0.2005),)), "DEGRADED", "sensor_invalid"),
    (Case("oor", "", (Fault("out_of_range", 0.2, 0.21, signal="vehicle_speed"),)), "DEGRADED", "sensor_timeout"),
    (Case("rogue", "", (Fault("rogue_valves", 0.2, 0.21),)), "ACTIVE", "bus_fault"),
    (Case("kill", "", kill_ecu=(0.2, 0.25)), "ACTIVE", "none"),
    (Case("plant", "", restart_plant=(0.2, 0.22)), "FAILSAFE", ("sensor_timeout", "slip_target_timeout")),
])
def test_each_fault_is_detected_within_three_cycles_with_the_safe_reaction(case, mode, dtc):
    row = run_case(SHORT, case)
    assert row["detected"] and row["detection_time_s"] <= 3e-3 + 1e-9
    assert row["mode"] == mode and row["dtc"] in ((dtc,) if isinstance(dtc, str) else dtc)
    assert row["unlogged_frames"] == 0
    if case.kill_ecu:
        assert row["plant_reaction"].startswith("valves de-energised")


def test_campaign_json_shape_and_markdown():
    cases = [Case("loss", "10 %", (Fault("drop", 0.2, 0.4, probability=0.1),))]
    result = run_campaign(SHORT, cases)
    (row,) = result["cases"]
    for key in ("name", "detected", "detection_time_s", "mode", "dtc", "slip_mae", "stop_distance_m",
                "wheel_lock_s", "vehicle_stopped", "lost_frames", "unlogged_frames"):
        assert key in row
    assert result["baseline"]["name"] == "baseline"
    assert "| loss |" in markdown(result)


def test_default_cases_have_unique_names():
    names = [c.name for c in default_cases()]
    assert len(names) == len(set(names)) >= 15


# ------------------------------------------------- floods, transport loss, a dead peer (issue 12)

def test_a_replay_flood_in_place_of_a_silent_sender_fails_safe_as_any_stale_data():
    """(a) The genuine sender silent, its last frame replayed 50 times a step: the copies
    refresh nothing, so DEGRADED within 3 cycles and FAILSAFE by 20 ms, as for a burst."""
    flood = run_case(SHORT, Case("flood", "", (Fault("drop", 0.2, 0.3), Fault("replay", 0.2, 0.3, rate=50)),
                                 forces_base_braking=True))
    burst = run_case(SHORT, Case("burst", "", (Fault("drop", 0.2, 0.3),), forces_base_braking=True))
    assert flood["detected"] and flood["detection_time_s"] <= 3e-3 + 1e-9
    assert "DEGRADED" in flood["modes_seen"] and flood["mode"] == "FAILSAFE"
    assert flood["dtc"] == "sensor_timeout" and flood["ecu"]["errors"]["repeated_counter"] >= 50 * 99
    assert flood["slip_mae"] == burst["slip_mae"] and flood["lost_frames"] == burst["lost_frames"] == 100


@pytest.mark.parametrize("rate", [50, 10])
def test_a_replay_flood_beside_the_genuine_sender_changes_nothing(rate):
    """(b) Back to back and at ten times the rate: the ECU acts on the genuine frames only."""
    baseline = run_case(SHORT, None)
    row = run_case(SHORT, Case("replay", "", (Fault("replay", 0.2, 0.6, rate=rate),)))
    assert row["detected"] and row["detection_time_s"] <= 3e-3 + 1e-9
    assert row["mode"] == "ACTIVE" and row["ecu"]["errors"]["repeated_counter"] >= rate * 399
    # The short scenario ends before the stop: the same slip error bit for bit is the stronger claim.
    assert row["slip_mae"] == baseline["slip_mae"] and row["wheel_lock_s"] == baseline["wheel_lock_s"]
    assert row["lost_frames"] == 0


def test_transport_loss_and_a_dead_ecu_are_detected_within_three_cycles():
    loss = run_case(SHORT, Case("loss", "", tuple(Fault("drop", 0.2, 0.3, target=name) for name in
                                                   ("PlantSensors", "SlipTarget", "PlantTruth", "PlantStatus",
                                                    "ValveCommand", "EcuStatus1", "EcuStatus2")),
                                forces_base_braking=True))
    dead = run_case(SHORT, Case("dead", "", kill_ecu=(0.2, float("inf")), forces_base_braking=True))
    for row in (loss, dead):
        assert row["detected"] and row["detection_time_s"] <= 3e-3 + 1e-9
        assert row["plant_reaction"].startswith("valves de-energised") and row["lost_frames"] > 0
        assert row["unlogged_frames"] == 0
    assert loss["mode"] == "FAILSAFE"


# -- the sensor plausibility cases (ecu.plausibility), both presets ------------------------------

_PLAUSIBILITY_CASES = {c.name: c for c in default_cases()}


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["paper", "paper-production"])
@pytest.mark.parametrize("name, dtc, limit", [
    ("stuck_wheel_speed_200ms", "wheel_speed_implausible", 0.05),
    ("sensor_step_+10rad/s", "wheel_speed_implausible", 0.003),
    ("sensor_noise_1rad/s", "wheel_speed_implausible", 0.02),
])
def test_wheel_speed_faults_are_detected_with_their_dtc_within_target(scenario, name, dtc, limit):
    row = run_case(scenario, _PLAUSIBILITY_CASES[name])
    assert row["dtc"] == dtc and row["mode"] == "FAILSAFE"
    assert row["dtc_time_s"] is not None and row["dtc_time_s"] <= limit + 1e-9
    from abs_hil.faults import _meets_targets

    assert _meets_targets(row) and row["vehicle_stopped"]


@pytest.mark.slow
@pytest.mark.parametrize("scenario, name, dtc", [
    ("paper-production", "stuck_accelerometer_200ms", "accelerometer_implausible"),
    ("paper-production", "stuck_pressure_200ms", "pressure_implausible"),
    ("paper", "pressure_offset_-3MPa", "pressure_implausible"),
])
def test_pressure_and_accelerometer_faults_get_their_dtc(scenario, name, dtc):
    row = run_case(scenario, _PLAUSIBILITY_CASES[name])
    assert row["dtc"] == dtc and row["mode"] == "FAILSAFE" and row["dtc_time_s"] <= 0.1


def test_an_accelerometer_case_is_skipped_on_the_ideal_bus_and_edge_faults_replace_wheel_speed_ones():
    from abs_hil.faults import case_for
    from plant_sim.scenario import load_scenario

    _, reason = case_for(_PLAUSIBILITY_CASES["stuck_accelerometer_200ms"], load_scenario("paper"))
    assert reason is not None and "no accelerometer" in reason
    production = load_scenario("paper-production")
    kinds = {name: case_for(_PLAUSIBILITY_CASES[name], production)[0].faults[0]
             for name in ("stuck_wheel_speed_200ms", "sensor_step_+10rad/s", "sensor_noise_1rad/s")}
    assert [f.kind for f in kinds.values()] == ["edge_stop", "edge_rate", "edge_jitter"]
    assert kinds["sensor_step_+10rad/s"].amount == 10.0
    assert kinds["sensor_noise_1rad/s"].amount == pytest.approx(3 * production.plant.sensors.tooth_pitch_error)
    assert all(f.target == "ProductionSensors" and f.start == 1.0 + production.plant.brake_onset
               for f in kinds.values())


def test_an_ecu_restarted_on_a_locked_wheel_resumes_control_with_production_sensors():
    """ecu_kill_restart in small (the short scenario, production sensors): killed for 0.1 s on
    snow the wheel locks under the de-energised valves; the new ECU has no lead-in and a
    locked wheel, probes and resumes control, where a dead one leaves the wheel locked."""
    restart = run_case(SHORT, Case("restart", "", kill_ecu=(0.1, 0.2), forces_base_braking=True),
                       sensors="production")
    dead = run_case(SHORT, Case("dead", "", kill_ecu=(0.1, float("inf")), forces_base_braking=True),
                    sensors="production")
    assert dead["longest_lock_s"] > 0.5                          # locked to the end of the run
    assert restart["longest_lock_s"] < 0.25                      # the kill, and the probe's dump
    assert restart["mode"] == "ACTIVE" and restart["unlogged_frames"] == 0
