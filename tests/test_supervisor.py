"""The ECU's supervision as a pure state machine, fed by a real receive-health monitor
with frames encoded by the real DBC codec (no bus, no clock: times are given)."""

from __future__ import annotations

import pytest

from abs_common.codec import default_codec
from abs_common.errors import ConfigError
from abs_common.health import FrameStatus, ReceiveHealth
from abs_common.wire import AbsMode, Dtc, EcuFault
from ecu.supervisor import Supervisor, SupervisorConfig, Verdict

CODEC = default_codec()
READING = {"wheel_speed": 120.0, "chamber_pressure": 4e6, "vehicle_speed": 38.0}


def make(**config) -> Supervisor:
    health = ReceiveHealth(CODEC, ("PlantSensors", "SlipTarget"))
    return Supervisor(health, SupervisorConfig(sensor_timeout=health.timeout["PlantSensors"], **config))


def sensor(sup: Supervisor, counter: int, now: float, *, corrupt: bool = False) -> FrameStatus:
    """One PlantSensors frame through health and the supervisor, as the node does it."""
    data = bytearray(CODEC.encode("PlantSensors", READING, counter % 16))
    if corrupt:
        data[0] ^= 0xFF
    skipped = sup.health.errors["skipped_counter"]
    was_stale, gap = sup.sensor_stale(now), sup.sensor_age(now)
    status, _ = sup.health.accept(CODEC.can_message("PlantSensors", bytes(data)), now)
    sup.sensor_frame(status, now, gap=gap, was_stale=was_stale, lost=sup.health.errors["skipped_counter"] != skipped)
    return status


def step(sup: Supervisor, now: float) -> Verdict:
    verdict = sup.verdict(now)
    if verdict is Verdict.CONTROL:
        sup.controlled(AbsMode.ACTIVE if sup.fresh else AbsMode.DEGRADED)
    sup.step_done()
    return verdict


def test_base_braking_until_the_first_fresh_frame_then_control():
    sup = make()
    assert step(sup, 0.0) is Verdict.BASE_BRAKING and sup.mode is AbsMode.PASSIVE
    sensor(sup, 0, 0.001)
    assert step(sup, 0.001) is Verdict.CONTROL and sup.mode is AbsMode.ACTIVE
    assert sup.fault_flags == EcuFault(0) and sup.dtc is Dtc.NONE


def test_stale_data_hold_then_fail_safe_then_recover_after_a_run_of_fresh_frames():
    sup = make(recovery_frames=5)
    for k in range(3):
        sensor(sup, k, k * 1e-3)
        step(sup, k * 1e-3)
    assert not sup.idle_needs_step(0.0049)                        # 2.9 ms old: fine
    assert sup.idle_needs_step(0.0051)                             # 3.1 ms > 3 cycles: a step goes out
    assert step(sup, 0.0051) is Verdict.HOLD and sup.mode is AbsMode.DEGRADED
    assert sup.dtc is Dtc.SENSOR_TIMEOUT and sup.fault_flags & EcuFault.SENSOR_TIMEOUT
    assert not sup.idle_needs_step(0.010)                         # the hold is sent once
    assert sup.idle_needs_step(0.0222)                             # 20.2 ms: fail safe
    assert step(sup, 0.0222) is Verdict.BASE_BRAKING and sup.mode is AbsMode.FAILSAFE
    assert not sup.idle_needs_step(0.05)
    verdicts = []
    for k in range(3, 9):
        sensor(sup, k, 0.05 + k * 1e-3)
        verdicts.append(step(sup, 0.05 + k * 1e-3))
    assert verdicts == [Verdict.BASE_BRAKING] * 4 + [Verdict.CONTROL] * 2   # the 5th fresh frame recovers
    assert sup.mode is AbsMode.ACTIVE and sup.dtc is Dtc.SENSOR_TIMEOUT     # the DTC is the most recent


def test_repeated_counters_never_refresh_the_data():
    """A replay of the newest frame (same alive counter) is not new data: the age runs on."""
    sup = make()
    sensor(sup, 7, 0.0)
    step(sup, 0.0)
    for k in range(1, 40):
        assert sensor(sup, 7, k * 5e-4) is FrameStatus.REPEATED
    assert sup.sensor_age(0.0195) == pytest.approx(0.0195)
    assert step(sup, 0.0195) is Verdict.HOLD
    assert step(sup, 0.0205) is Verdict.BASE_BRAKING and sup.mode is AbsMode.FAILSAFE


def test_an_invalid_frame_is_flagged_and_restarts_the_valid_run():
    sup = make(recovery_frames=3)
    sensor(sup, 0, 0.0)
    assert sensor(sup, 1, 0.001, corrupt=True) is FrameStatus.BAD_CRC
    assert sup.fault_flags & EcuFault.SENSOR_E2E and sup.dtc is Dtc.SENSOR_INVALID and sup.valid_run == 0
    assert step(sup, 0.001) is Verdict.CONTROL and sup.mode is AbsMode.ACTIVE   # the last valid values, once
    sensor(sup, 2, 0.002)                                                         # counter 1 never arrived valid
    assert sup.fault_flags & EcuFault.SENSOR_E2E                                  # lost frames stay flagged …
    step(sup, 0.002)
    assert not sup.fault_flags & EcuFault.SENSOR_E2E                              # … until a fresh step clears them


def test_a_fresh_frame_after_a_long_unwatched_gap_enters_failsafe_at_once():
    sup = make()
    sensor(sup, 0, 0.0)
    step(sup, 0.0)
    sensor(sup, 1, 0.030)                        # 30 ms later, nobody asked in between
    assert sup.mode is AbsMode.FAILSAFE and sup.health.errors["timeouts"] == 1
    assert step(sup, 0.030) is Verdict.BASE_BRAKING


def test_lockstep_has_no_wall_clock_timeouts():
    sup = make(lockstep=True)
    sensor(sup, 0, 0.0)
    assert step(sup, 5.0) is Verdict.CONTROL and not sup.idle_needs_step(5.0)


def test_exceptions_overruns_and_foreign_commands():
    sup = make()
    sensor(sup, 0, 0.0)
    sup.exception()
    assert sup.mode is AbsMode.FAILSAFE and sup.dtc is Dtc.INTERNAL_EXCEPTION and sup.exceptions == 1
    sup.overrun(True)
    assert sup.fault_flags & EcuFault.OVERRUN and sup.dtc is Dtc.LOOP_OVERRUN and sup.overruns == 1
    sup.overrun(False)
    assert not sup.fault_flags & EcuFault.OVERRUN and sup.overruns == 1
    sup.foreign_command(0x110)
    assert sup.fault_flags & EcuFault.BUS_ERROR and sup.dtc is Dtc.BUS_FAULT and sup.foreign_commands == 1


def test_a_stale_hint_is_flagged_once_with_its_dtc():
    sup = make()
    hint = CODEC.can_message("SlipTarget", CODEC.encode("SlipTarget", {"surface": 1, "slip_target": 0.05}, 0))
    status, _ = sup.health.accept(hint, 0.0)
    sup.hint_frame(status)
    for k in range(40):
        sensor(sup, k, k * 1e-3)
        step(sup, k * 1e-3)
    assert sup.fault_flags & EcuFault.SLIP_TARGET_TIMEOUT and sup.dtc is Dtc.SLIP_TARGET_TIMEOUT
    assert sup.mode is AbsMode.ACTIVE                     # the last hint is kept: a target, not a sensor


@pytest.mark.parametrize("bad", [dict(sensor_timeout=0.0), dict(sensor_timeout=0.003, recovery_frames=0),
                                 dict(sensor_timeout=0.003, failsafe_after=-1.0)])
def test_bad_supervisor_config_is_refused(bad):
    with pytest.raises(ConfigError):
        SupervisorConfig(**bad)


def test_a_plausibility_fault_latches_failsafe_whatever_fresh_frames_follow():
    sup = make(recovery_frames=3)
    sensor(sup, 0, 0.0)
    assert step(sup, 0.0) is Verdict.CONTROL
    sup.plausibility_fault(Dtc.WHEEL_SPEED_IMPLAUSIBLE)
    assert sup.mode is AbsMode.FAILSAFE and sup.dtc is Dtc.WHEEL_SPEED_IMPLAUSIBLE
    for k in range(1, 50):                       # far more than recovery_frames fresh frames
        sensor(sup, k, k * 1e-3)
        assert step(sup, k * 1e-3) is Verdict.BASE_BRAKING
    assert sup.mode is AbsMode.FAILSAFE and sup.latched


def test_without_the_latch_the_same_fresh_frames_leave_failsafe():
    # The contrast: an exception's FAILSAFE is left after recovery_frames fresh frames.
    sup = make(recovery_frames=3)
    sensor(sup, 0, 0.0)
    step(sup, 0.0)
    sup.exception()
    verdicts = []
    for k in range(1, 6):
        sensor(sup, k, k * 1e-3)
        verdicts.append(step(sup, k * 1e-3))
    assert verdicts[-1] is Verdict.CONTROL
