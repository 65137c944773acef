"""The sensor plausibility checks (ecu.plausibility) on synthetic signals: each fires on its
fault after its confirmation count, not on a clean signal, and not one sample early."""

from __future__ import annotations

import math
import random

import pytest

from abs_common.errors import ConfigError
from abs_common.frames import BASE_BRAKING, SensorReading
from abs_common.wire import Dtc
from ecu.config import build_core, ecu_config
from ecu.core import EcuCore
from ecu.plausibility import ACCELEROMETER, PRESSURE, WHEEL_SPEED, PlausibilityMonitor, PlausibilityParams
from ecu.registry import make_controller

H = 1e-3
PARAMS = PlausibilityParams()
DECEL = -30.0          # rad/s²: the clean wheel's steady deceleration

_RNG = random.Random(20261216)      # the accelerometer's noise: one fixed stream, reproducible


def clean(k: int) -> tuple[float, float, float, float, float]:
    """Sample k of a braked wheel: (ω, ω̇, x2, v, μ̂), smooth and physical."""
    t = k * H
    pressure = 3e6 + 0.5e6 * math.sin(2.0 * math.pi * 4.0 * t)
    return 100.0 + DECEL * t, DECEL, pressure, 33.0 + 0.3 * DECEL * t, 0.3


def run(monitor: PlausibilityMonitor, n: int, *, wheel=None, pressure=None, friction=None,
        duties: tuple[float, float] = (0.5, 0.0)) -> int | None:
    """Feed n samples (``wheel``/``pressure``/``friction``: k, value → the faulty value);
    the index of the sample that confirmed a fault, or None."""
    for k in range(n):
        w, a, p, v, mu = clean(k)
        if wheel is not None:
            w = wheel(k, w)
        if pressure is not None:
            p = pressure(k, p)
        if friction is not None:
            mu = friction(k, mu)
        if monitor.update(H, w, a, p, p, v, mu, *duties):
            return k
    return None


def test_a_clean_braked_wheel_is_plausible():
    monitor = PlausibilityMonitor()
    assert run(monitor, 3000) is None
    assert monitor.fault == 0 and monitor.check == ""


def test_a_step_is_confirmed_after_jump_cycles_samples():
    monitor = PlausibilityMonitor()
    assert run(monitor, 1000, wheel=lambda k, w: w + 10.0 * (k >= 500)) == 500 + PARAMS.jump_cycles - 1
    assert monitor.fault == WHEEL_SPEED and monitor.check == "wheel speed jump"


def test_a_single_spike_is_no_jump_but_an_outlier_the_noise_check_confirms():
    # The jump check forgives it (the next sample is back inside the envelope); the
    # innovations' anti-correlation sees the outlier.
    monitor = PlausibilityMonitor(PARAMS.with_values({"noise_threshold": 1.0}))
    assert run(monitor, 1000, wheel=lambda k, w: w + 10.0 * (k == 500)) is None
    monitor = PlausibilityMonitor()
    assert run(monitor, 1000, wheel=lambda k, w: w + 10.0 * (k == 500)) == 500 + PARAMS.noise_cycles
    assert monitor.check == "wheel speed noise"


def test_a_step_within_the_innovation_bound_is_plausible():
    # 2 rad/s in one sample is inside jump_rate·dt + allowance (3.5 rad/s at 100 rad/s).
    monitor = PlausibilityMonitor()
    assert run(monitor, 1000, wheel=lambda k, w: w + 2.0 * (k >= 500)) is None


def test_noise_is_confirmed_within_twenty_samples():
    rng = random.Random(3)
    monitor = PlausibilityMonitor()
    found = run(monitor, 1000, wheel=lambda k, w: w + (rng.gauss(0.0, 1.0) if k >= 500 else 0.0))
    assert found is not None and 500 + PARAMS.noise_cycles - 1 <= found < 520
    assert monitor.fault == WHEEL_SPEED and monitor.check in ("wheel speed noise", "wheel speed jump")


def test_noise_needs_noise_cycles_above_the_threshold():
    # One fewer confirmation than it takes: the same noise is not yet a fault.
    rng = random.Random(3)
    first = PlausibilityMonitor()
    found = run(first, 1000, wheel=lambda k, w: w + (rng.gauss(0.0, 1.0) if k >= 500 else 0.0))
    assert first.check == "wheel speed noise"
    rng = random.Random(3)
    slower = PlausibilityMonitor(PARAMS.with_values({"noise_cycles": PARAMS.noise_cycles + 1}))
    later = run(slower, 1000, wheel=lambda k, w: w + (rng.gauss(0.0, 1.0) if k >= 500 else 0.0))
    assert later is None or later > found


def test_a_stuck_wheel_speed_is_confirmed_after_frozen_cycles_samples():
    monitor = PlausibilityMonitor()
    stuck = clean(500)[0]
    found = run(monitor, 1000, wheel=lambda k, w: stuck if k >= 500 else w)
    assert found == 500 + PARAMS.frozen_cycles
    assert monitor.fault == WHEEL_SPEED and monitor.check == "wheel speed stuck"


def test_a_held_wheel_speed_at_a_crawl_is_no_verdict():
    # The same frozen wheel below frozen_min_speed (the car crawling to a stop).
    monitor = PlausibilityMonitor()
    for k in range(1000):
        w = 10.0 if k >= 500 else 12.0 - 0.004 * k
        assert monitor.update(H, w, 0.0, 1e6 + 1e3 * (k % 7), 1e6, 4.0 - 0.001 * k, 0.3, 0.0, 0.0) == 0


def test_a_wheel_that_holds_its_speed_while_the_vehicle_does_too_is_plausible():
    monitor = PlausibilityMonitor()
    for _ in range(1000):
        assert monitor.update(H, 50.0, 0.0, 3e6 + _RNG.random(), 3e6, 16.0, 0.3, 0.5, 0.0) == 0


def test_a_stuck_pressure_with_the_inlet_open_is_confirmed():
    monitor = PlausibilityMonitor()
    found = run(monitor, 1000, pressure=lambda k, p: 3e6 if k >= 500 else p, duties=(1.0, 0.0))
    assert found == 500 + PARAMS.pressure_frozen_cycles
    assert monitor.fault == PRESSURE and monitor.check == "pressure stuck"


def test_a_steady_pressure_with_the_valves_closed_is_plausible():
    monitor = PlausibilityMonitor()
    assert run(monitor, 1000, pressure=lambda k, p: 3e6 if k >= 500 else p, duties=(0.0, 0.0)) is None


def test_a_friction_estimate_out_of_range_is_confirmed_after_friction_cycles():
    monitor = PlausibilityMonitor()
    found = run(monitor, 1000, friction=lambda k, mu: -0.8 if k >= 500 else mu)
    assert found == 500 + PARAMS.friction_cycles - 1
    assert monitor.fault == PRESSURE and monitor.check == "friction estimate out of range"
    shorter = PlausibilityMonitor()
    assert run(shorter, 1000, friction=lambda k, mu: -0.8 if 500 <= k < 500 + PARAMS.friction_cycles - 1
               else mu) is None


def test_a_locked_wheel_with_high_pressure_is_no_friction_verdict():
    # ω = 0, p_w = 10 MPa: μ̂ = k_p·p_w/(F_z·Φ) ≈ 2.5, but the brake holds a locked wheel
    # with less than k_p·p_w: no balance, no verdict.
    monitor = PlausibilityMonitor()
    for k in range(500):
        assert monitor.update(H, 0.0, 0.0, 10e6 + 1e3 * (k % 5), 10e6, 20.0 - 0.009 * k, 2.5, 1.0, 0.0) == 0


def test_a_pressure_held_near_the_supply_is_no_stuck_verdict():
    # A de-energised plant (inlet open) sits near p0 whatever the ECU commands.
    monitor = PlausibilityMonitor()
    assert run(monitor, 1000, pressure=lambda k, p: 14.9e6 if k >= 500 else p, duties=(0.0, 1.0)) is None
    monitor = PlausibilityMonitor()
    assert run(monitor, 1000, pressure=lambda k, p: 5e6 if k >= 500 else p, duties=(0.0, 1.0)) is not None


def test_a_wheel_that_locks_and_spins_up_after_a_long_gap_is_no_jump():
    # The last sample before the gap decelerates at 4000 rad/s²; 100 ms later the wheel spins
    # up at 12 rad/s: the prediction is a standing wheel, not −370 rad/s.
    monitor = PlausibilityMonitor()
    monitor._p_max_now = 12e6            # the brake pressure that allows the deceleration
    t = 0.0
    w = 60.0
    for _ in range(10):
        t += 1e-3
        w -= 4.0
        monitor._wheel_sample(t, w, -4000.0)
    monitor._wheel_sample(t + 0.1, 12.0, 150.0)
    monitor._wheel_sample(t + 0.11, 18.0, 600.0)
    assert monitor.fault == 0


# -- the production preset: edges ------------------------------------------------------------

PITCH = 2.0 * math.pi / 48


def edges(monitor: PlausibilityMonitor, n: int, speed, *, stop_at: int | None = None,
          accel=lambda k: 0.0) -> int | None:
    """A tone wheel turning at speed(t) (rad/s), sampled each ms; edges stop at sample
    ``stop_at``. The index of the sample that confirmed a fault, or None."""
    angle = 0.0
    last_edge = 0.0
    previous_edge = -math.inf
    for k in range(n):
        t = (k + 1) * H
        w = speed(t)
        angle += w * H
        new = False
        if angle >= PITCH and (stop_at is None or k < stop_at):
            angle -= PITCH
            previous_edge, last_edge = last_edge, t - angle / w
            new = True
        period = last_edge - previous_edge
        edge_speed = PITCH / period if new and math.isfinite(period) and period > 0 else 0.0
        age = t - last_edge
        if monitor.update_edges(H, new, edge_speed, 0.5 * (last_edge + previous_edge), min(age, 0.065535),
                                0.0, 3e6, 3e6, 0.3, accel(k), 0.0, 0.0):
            return k
    return None


def test_edges_of_a_turning_wheel_are_plausible():
    assert edges(PlausibilityMonitor(pitch=PITCH), 2000, lambda t: 100.0, accel=lambda k: _RNG.random()) is None


def test_edges_that_stop_while_the_wheel_turns_are_confirmed_within_a_few_milliseconds():
    monitor = PlausibilityMonitor(pitch=PITCH)
    found = edges(monitor, 2000, lambda t: 100.0, stop_at=1000, accel=lambda k: _RNG.random())
    assert found is not None and 1000 <= found <= 1000 + 10
    assert monitor.check == "wheel edges stopped" and monitor.fault == WHEEL_SPEED


def test_edges_that_stop_at_a_crawl_are_no_verdict():
    # At 5 rad/s the wheel can stop within a pitch under the brake: no edge is owed.
    monitor = PlausibilityMonitor(pitch=PITCH)
    assert edges(monitor, 2000, lambda t: 5.0, stop_at=1000, accel=lambda k: _RNG.random()) is None


def test_a_stuck_accelerometer_is_confirmed_after_accel_frozen_cycles():
    monitor = PlausibilityMonitor(pitch=PITCH)
    found = edges(monitor, 2000, lambda t: 100.0, accel=lambda k: -3.0 if k >= 1000 else _RNG.random())
    assert found == 1000 + PARAMS.accel_frozen_cycles
    assert monitor.fault == ACCELEROMETER


# -- latching, parameters, the core ------------------------------------------------------------

def test_a_fault_latches_until_reset():
    monitor = PlausibilityMonitor()
    run(monitor, 600, wheel=lambda k, w: w + 10.0 * (k >= 500))
    assert monitor.fault == WHEEL_SPEED
    w, a, p, v, mu = clean(0)
    assert monitor.update(H, w, a, p, p, v, mu, 0.5, 0.0) == WHEEL_SPEED
    monitor.reset()
    assert monitor.fault == 0 and run(monitor, 1000) is None


def test_the_dtcs_are_the_dbcs():
    assert (WHEEL_SPEED, PRESSURE, ACCELEROMETER) == (Dtc.WHEEL_SPEED_IMPLAUSIBLE, Dtc.PRESSURE_IMPLAUSIBLE,
                                                      Dtc.ACCELEROMETER_IMPLAUSIBLE)


@pytest.mark.parametrize("key, value", [("jump_rate", -1.0), ("noise_cycles", 0), ("friction_max", 9.0)])
def test_a_bad_parameter_is_one_config_error_naming_it(key, value):
    with pytest.raises(ConfigError, match=rf"plausibility\.{key}"):
        PARAMS.with_values({key: value})


def test_config_switches_and_validates_the_checks():
    assert build_core(ecu_config({})).plausibility is not None
    assert build_core(ecu_config({"plausibility": False})).plausibility is None
    with pytest.raises(ConfigError, match="plausibility"):
        ecu_config({"plausibility": "yes"})
    with pytest.raises(ConfigError, match=r"plausibility\.jump_rate"):
        ecu_config({"plausibility_params": {"jump_rate": 0.0}})
    core = build_core(ecu_config({"plausibility_params": {"jump_cycles": 4}}))
    assert core.plausibility is not None and core.plausibility.params.jump_cycles == 4


def test_the_core_latches_failsafe_on_a_confirmed_fault_until_reset():
    core = build_core(ecu_config({}))
    reading = SensorReading(100.0, 3e6, 33.0)
    outs = [core.step(SensorReading(100.0 - 0.03 * k, 3e6 + 1e3 * k, 33.0 - 0.01 * k), H) for k in range(200)]
    assert all(out.mode.name == "ACTIVE" for out in outs) and core.fault == 0
    core.step(SensorReading(100.0 - 0.03 * 200 + 10.0, 3e6, 33.0 - 2.0), H)
    out = core.step(SensorReading(100.0 - 0.03 * 201 + 10.0, 3e6, 33.0 - 2.01), H)
    assert core.fault == Dtc.WHEEL_SPEED_IMPLAUSIBLE and out == BASE_BRAKING
    assert core.step(reading, H) == BASE_BRAKING          # latched, whatever arrives
    core.reset()
    assert core.fault == 0 and core.step(reading, H).mode.name == "ACTIVE"


def test_a_repeated_reading_is_not_a_sample():
    # samples = 0 (the node's step on the last values): the checks skip it, so a run of
    # them is no stuck wheel.
    core = build_core(ecu_config({}))
    for k in range(100):
        core.step(SensorReading(100.0 - 0.03 * k, 3e6 + 1e3 * k, 33.0 - 0.01 * k), H)
    frozen = SensorReading(97.0, 3.1e6, 32.0)
    for _ in range(200):
        core.step(frozen, H, samples=0)
    assert core.fault == 0 and core.plausibility is not None and core.plausibility.samples == 100


def test_plausibility_needs_the_estimator():
    with pytest.raises(ConfigError, match="plausibility"):
        EcuCore(make_controller("ndo"), None, plausibility=PlausibilityMonitor())


def test_after_a_gap_the_supervisor_bridged_the_checks_start_afresh():
    # 10 sample periods without a step (a hold, then base braking: the wheel slowed by
    # 40 rad/s meanwhile): a resync, no jump; the same change within one period is one.
    def stop(gap: int) -> int:
        core = build_core(ecu_config({}))
        for k in range(100):
            core.step(SensorReading(100.0 - 0.03 * k, 3e6 + 1e3 * k, 33.0 - 0.01 * k), H)
        for k in range(5):
            core.step(SensorReading(57.0 - 0.03 * k, 3e6, 32.0 - 0.01 * k), H, samples=gap if k == 0 else 1)
        return core.fault
    assert stop(10) == 0
    assert stop(1) == Dtc.WHEEL_SPEED_IMPLAUSIBLE
