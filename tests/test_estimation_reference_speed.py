"""The vehicle reference speed (ecu/estimation/reference_speed.py), the spin-up releases
(releases.py) and the whole production pipeline (pipeline.py) on generated stops with a
known bias and grade."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_estimation_signals import synthetic_stop

from abs_common.errors import ConfigError
from ecu.estimation.pipeline import EstimationParams, IdealPipeline, ProductionPipeline
from ecu.estimation.reference_speed import ReferenceSpeedEstimator, ReferenceSpeedParams
from ecu.estimation.releases import HOLD_COMMAND, RELEASE_COMMAND, RESTORE_COMMAND, ReleaseParams, SpinUpRelease

DT = 1e-3


def test_predict_integrates_the_calibrated_accelerometer():
    est = ReferenceSpeedEstimator(ReferenceSpeedParams(accel_lag=0.0))
    est.reset(30.0)
    est.set_offset(0.2, 1e-10)
    for _ in range(1000):
        est.predict(-8.0 + 0.2, DT)
    assert est.speed == pytest.approx(22.0, abs=1e-6)
    assert est.offset == pytest.approx(0.2, abs=1e-6)


def test_the_accelerometer_lag_is_taken_back():
    lag = 0.002
    e = math.exp(-DT / lag)
    c = lag * (1.0 - e) / DT
    with_lag = ReferenceSpeedEstimator(ReferenceSpeedParams(accel_lag=lag))
    without = ReferenceSpeedEstimator(ReferenceSpeedParams(accel_lag=0.0))
    for est in (with_lag, without):
        est.reset(30.0)
        est.set_offset(0.0, 1e-12)
    measured = previous = a = 0.0
    v = 30.0
    for k in range(300):                   # a brake from 0 to −8 m/s² over 20 ms, then held
        a_old, a = a, -8.0 * min(1.0, (k + 1) * DT / 0.02)
        mean = 0.5 * (a + a_old)           # the step's Δv/dt, the sensor's input (as the plant's)
        v += mean * DT
        # the sensor's first-order lag, exact for its input linear between samples
        measured = e * measured + (1.0 - e) * previous + (mean - previous) * (1.0 - c)
        previous = mean
        with_lag.predict(measured, DT)
        without.predict(measured, DT)
    assert abs(without.speed - v) > 0.012            # the lag: 8 m/s² × 2 ms
    assert abs(with_lag.speed - v) < 0.002


def test_an_anchor_pulls_the_speed_and_shrinks_its_uncertainty():
    est = ReferenceSpeedEstimator()
    est.reset(20.0)
    before = est.sigma
    innovation = est.anchor(21.0, 0.01 ** 2)
    assert innovation == pytest.approx(1.0)
    assert est.speed == pytest.approx(21.0, abs=0.01)
    assert est.sigma < 0.02 < before
    assert est.anchors == 1


def test_two_anchors_reveal_an_offset_error():
    """The offset taken off is 0.05 m/s² wrong: two anchors 3 s apart see the drift."""
    est = ReferenceSpeedEstimator(ReferenceSpeedParams(accel_noise=0.0))
    est.reset(30.0)
    est.anchor(30.0, 1e-4)
    est.set_offset(0.05, 0.02 ** 2)       # the lead-in's estimate of an offset that is really 0
    v = 30.0
    for _ in range(3000):
        v -= 5.0 * DT
        est.predict(-5.0, DT)
    drift = est.speed - v
    assert drift == pytest.approx(-0.15, abs=0.01)
    est.anchor(v, 1e-4)
    assert abs(est.offset) < 0.01                     # the offset moved most of the way back
    assert abs(est.speed - v) < 0.01


def test_the_friction_measure_tells_bias_from_grade_without_moving_their_sum():
    precise = ReferenceSpeedParams(friction_sigma=0.05, friction_relative=0.0)
    for params, tolerance in ((precise, 0.02), (ReferenceSpeedParams(), 0.3)):
        est = ReferenceSpeedEstimator(params)
        est.reset(30.0)
        est.set_offset(0.3, 0.001 ** 2)       # c = b + s well known (the lead-in)
        for _ in range(2000):
            est.predict(-7.7, DT)             # a_m = −μ·g + b, b = 0.1, μ·g = 7.8
            est.friction(-7.7, 7.8, DT)
        assert est.bias == pytest.approx(0.1, abs=tolerance)
        assert est.grade == pytest.approx(0.2, abs=tolerance)
        assert est.offset == pytest.approx(0.3, abs=0.002)     # never the sum


def test_a_wrong_friction_measure_cannot_pull_a_known_offset():
    """μ̂ 10 % high (a k_p mismatch): the split of b and s suffers, c = b + s does not."""
    est = ReferenceSpeedEstimator()
    est.reset(30.0)
    est.set_offset(0.3, 0.005 ** 2)
    for _ in range(5000):
        est.predict(-7.7, DT)
        est.friction(-7.7, 7.8 * 1.1, DT)
    assert est.offset == pytest.approx(0.3, abs=0.01)


def test_friction_measure_switched_off():
    est = ReferenceSpeedEstimator(ReferenceSpeedParams(friction_sigma=math.inf, friction_relative=0.0))
    est.reset(30.0)
    for _ in range(200):
        est.friction(-7.7, 7.8, DT)
    assert est.bias == 0.0


# --------------------------------------------------------------------------- releases

def drive_release(rel, wheel, pressure, *, speed=20.0, sigma=1.0, start=1.0, chamber=None):
    """Run ``rel`` over arrays of ω and p_w from braking time ``start`` (chamber pressure x2:
    ``chamber`` or p_w); returns the commands (None: the controller's)."""
    chamber = pressure if chamber is None else chamber
    return [rel.update(start + k * DT, speed, sigma, w, 0.3, p, x2, DT, inlet_rate=3e8)
            for k, (w, p, x2) in enumerate(zip(wheel, pressure, chamber, strict=True))]


def test_a_release_dumps_anchors_at_free_rolling_and_restores():
    rel = SpinUpRelease(ReleaseParams(budget=0.005))
    n = 200
    t = np.arange(n) * DT
    # The chamber empties at once, p_w 20 ms later; the wheel spins up from 0.9·v/Φ to v/Φ
    # between 40 and 50 ms, then rolls with the road (−0.5 m/s²); the chamber refills after.
    pressure = np.where(t < 0.02, 4e6, np.maximum(4e6 - (t - 0.02) * 1.6e8, 0.0))
    chamber = np.where(t < 0.06, np.maximum(4e6 - t * 1.6e8, 0.0), np.minimum((t - 0.06) * 2.5e8, 4e6))
    wheel = np.interp(t, [0.0, 0.04, 0.05, 1.0], [0.9 * 20 / 0.3, 0.9 * 20 / 0.3, 20 / 0.3, (20 - 0.5) / 0.3])
    commands = drive_release(rel, wheel, pressure, sigma=0.2, chamber=chamber)   # 1 % of 20 m/s > 0.5 %
    assert commands[0] is RELEASE_COMMAND and rel.count == 1
    assert rel.anchored == 1
    restore = commands.index(RESTORE_COMMAND)
    assert 0.05 <= t[restore] <= 0.09                 # after the spin-up and 10 ms of p_w < 10 kPa
    assert rel.anchor_speed == pytest.approx(20.0, abs=0.02)
    hold = commands.index(HOLD_COMMAND, restore)
    assert chamber[hold] >= 0.9 * 4e6                 # back at the pressure the controller had
    back = commands.index(None, hold)
    assert t[back] - t[hold] == pytest.approx(0.025, abs=1.5e-3)   # held about the line's delay
    assert all(c is None for c in commands[back:])


@pytest.mark.parametrize("lost", [None, 0.058, 0.062, 0.066, 0.07])
def test_a_lost_frame_during_the_spin_up_is_no_anchor(lost):
    """A frame lost while the wheel still spins up (one step of 2·dt), or a step that differs
    from the last in its last bit (the times summed as the pipeline sums them: at 0.0625 s the
    sum crosses a power of two), keeps ω' over the span the stored steps really cover: the
    wheel is not taken for rolling with the road and anchors only once it rolls, at 20 m/s
    (before, the ring restarted at either and the spinning wheel anchored 6 % low)."""
    rel = SpinUpRelease(ReleaseParams(budget=0.005))
    time, step, anchor = 0.0, DT, None
    for k in range(200):
        if k:
            samples = 2 if lost is not None and abs(time + DT - lost) < DT / 2 else 1
            later = time + samples * DT
            time, step = later, later - time
        pressure = 4e6 if time < 0.02 else max(4e6 - (time - 0.02) * 1.6e8, 0.0)
        chamber = max(4e6 - time * 1.6e8, 0.0) if time < 0.09 else min((time - 0.09) * 2.5e8, 4e6)
        wheel = float(np.interp(time, [0.0, 0.05, 0.08, 1.0],
                                [0.9 * 20 / 0.3, 0.9 * 20 / 0.3, 20 / 0.3, (20 - 0.5) / 0.3]))
        rel.update(1.0 + time, 20.0, 0.2, wheel, 0.3, pressure, chamber, step, inlet_rate=3e8)
        if rel.anchor_ready:
            anchor = (time, rel.anchor_speed)
            break
    assert anchor is not None and anchor[0] >= 0.08 and anchor[1] == pytest.approx(20.0, abs=0.02), anchor


def test_no_release_within_the_budget_below_the_speed_or_early():
    n = 50
    wheel = np.full(n, 60.0)
    pressure = np.full(n, 4e6)
    assert all(c is None for c in drive_release(SpinUpRelease(), wheel, pressure, sigma=0.01))     # in budget
    assert all(c is None for c in drive_release(SpinUpRelease(), wheel, pressure, speed=5.0))      # too slow
    settle = round(ReleaseParams().settle / DT)
    early = drive_release(SpinUpRelease(), np.full(settle + 20, 60.0), np.full(settle + 20, 4e6), start=0.0)
    assert all(c is None for c in early[:settle])                  # none while the brake settles
    assert RELEASE_COMMAND in early[settle:]                       # and the settle time is what held it back


def test_a_release_without_free_rolling_times_out():
    rel = SpinUpRelease(ReleaseParams(timeout=0.1, max_releases=1, restore_timeout=0.02))
    n = 400
    chamber = np.where(np.arange(n) == 0, 4e6, 0.0)    # the chamber empties and is not refilled
    commands = drive_release(rel, np.full(n, 60.0), np.full(n, 4e6), chamber=chamber)   # no spin-up
    assert all(c is RELEASE_COMMAND for c in commands[:100])
    assert all(c is RESTORE_COMMAND for c in commands[100:120])      # the inlet, the gap being large
    assert all(c is HOLD_COMMAND for c in commands[121:145])
    assert all(c is None for c in commands[147:])
    assert rel.count == 1 and rel.anchored == 0


def test_the_restore_s_inlet_duty_closes_a_small_gap_without_overshoot():
    rel = SpinUpRelease(ReleaseParams(timeout=0.01, restore_timeout=0.05))
    n = 40
    chamber = np.where(np.arange(n) == 0, 4e5, 1e5)    # ice: 0.4 MPa before, 0.1 MPa after the dump
    commands = drive_release(rel, np.full(n, 60.0), np.full(n, 4e6), chamber=chamber)
    restore = [c for c in commands if c is not None and c.outlet_duty == 0.0 and c.inlet_duty > 0.0]
    assert restore and all(c.inlet_duty == pytest.approx((0.9 * 4e5 - 1e5) / (3e8 * 0.01)) for c in restore)


def test_a_controller_s_own_dump_is_an_anchor_once():
    rel = SpinUpRelease()
    n = 300
    t = np.arange(n) * DT
    pressure = np.where(t < 0.1, 2e6, 5e3)             # the controller lets go at 0.1 s
    wheel = np.full(n, 20.0 / 0.3)
    commands = drive_release(rel, wheel, pressure, sigma=0.01)
    assert all(c is None for c in commands)
    assert rel.anchored == 1 and rel.spontaneous == 1


def test_release_params_are_checked():
    with pytest.raises(ConfigError, match=r"releases\.budget"):
        ReleaseParams(budget=0.0)
    with pytest.raises(ConfigError, match=r"reference_speed\.accel_lag"):
        ReferenceSpeedParams(accel_lag=1.0)


# --------------------------------------------------------------------------- the pipeline on a generated stop

def run_pipeline(stop, params=None):
    pl = ProductionPipeline(params if params is not None else EstimationParams())
    speeds = []
    for f in stop.frames:
        m = pl.measure(f, DT)
        speeds.append(m.vehicle_speed)
        pl.friction(0.8 if pl.braking else 0.0, 4e6 if pl.braking else 0.0)   # the observer's μ̂ and p_w
    return pl, np.array(speeds)


@pytest.mark.parametrize("grade, bias, d1", [(0.0, 0.1, 10.0), (-2.0, 0.1, 10.0), (3.0, -0.2, 5.0),
                                             (0.0, 0.1, 0.0)])
def test_bounded_speed_error_on_a_stop_with_bias_and_grade(grade, bias, d1):
    stop = synthetic_stop(grade=grade, bias=bias, d1=d1, d1_frequency=2.3, seed=11)
    pl, speed = run_pipeline(stop)
    assert pl.braking and pl.brake_time == pytest.approx(stop.onset, abs=0.004)
    after = (stop.time > stop.onset) & (stop.vehicle_speed > 5.0)
    error = np.abs(speed - stop.vehicle_speed)[after] / stop.vehicle_speed[after]
    assert np.percentile(error, 95) < 0.012
    assert error.max() < 0.02


def test_uncalibrated_bias_gives_the_issue_s_seven_percent():
    """The physics the issue quotes: 0.1 m/s² of bias alone, uncalibrated, over the stop."""
    stop = synthetic_stop(grade=0.0, bias=0.1, d1=0.0, duration=4.5, seed=2)
    est = ReferenceSpeedEstimator()
    k0 = int(np.searchsorted(stop.time, stop.onset))
    est.reset(float(stop.vehicle_speed[k0]))
    est.set_offset(0.0, 1e-12)
    speed = []
    for f in stop.frames[k0:]:
        speed.append(est.predict(f.longitudinal_acceleration, DT))
    v = stop.vehicle_speed[k0:]
    sel = v > 5.0
    p95 = np.percentile(np.abs(np.array(speed) - v)[sel] / v[sel], 95)
    assert 0.02 < p95 < 0.15


def test_the_ideal_pipeline_passes_the_reading_through():
    reading = object()
    assert IdealPipeline().measure(reading, DT) is reading


def test_a_repeated_frame_changes_nothing_and_a_lost_one_advances_the_time_base():
    stop = synthetic_stop(grade=0.0, bias=0.1, d1=10.0, d1_frequency=3.0, seed=5)
    whole = ProductionPipeline()
    gappy = ProductionPipeline()
    out_whole = out_gappy = None
    for k, f in enumerate(stop.frames[:2500]):
        out_whole = whole.measure(f, DT)
        if k % 50 == 25:
            continue                                    # this frame is lost: the next counts 2
        samples = 2 if k % 50 == 26 else 1
        out_gappy = gappy.measure(f, DT, samples)
        assert gappy.measure(f, DT, 0) is out_gappy      # the same frame again: nothing new
    assert gappy.time == pytest.approx(whole.time)
    assert gappy.braking and whole.braking
    assert out_gappy.vehicle_speed == pytest.approx(out_whole.vehicle_speed, rel=2e-3)
    assert out_gappy.wheel_speed == pytest.approx(out_whole.wheel_speed, rel=2e-3)


def _braking_on_ice(est: ReferenceSpeedEstimator, speed: float, seconds: float) -> float:
    """``seconds`` of a car slowing at 0.96 m/s² on a level road, its accelerometer biased by
    0.05 m/s²; returns the true speed at the end (never below 0)."""
    for _ in range(round(seconds / DT)):
        est.predict(-0.96 + 0.05, DT)
        speed = max(speed - 0.96 * DT, 0.0)
    return speed


def test_a_slipping_wheel_taken_for_an_anchor_cannot_pull_the_speed_and_grade_down():
    # evaluation-00198 (μ_peak 0.10 from 35.3 m/s, production sensors): 5.8 s after the
    # lead-in's start, v̂ within 0.01 m/s of the truth, an oscillating wheel at 16 % slip
    # passed the rolling test at its turning point; the anchor took v̂ 4.7 m/s down and the
    # grade 0.64 m/s² up, three more did the same, and v̂ fell at 2.3 m/s² against the
    # accelerometer's 0.9 through 0 to −45 m/s (the ECU went passive at 20 m/s, the wheel locked).
    est = ReferenceSpeedEstimator()
    est.initialise(35.27, 0.05, 0.03 ** 2, -0.0009, 0.0009 + 0.03 ** 2)
    truth = _braking_on_ice(est, 35.27, 5.8)
    offset = est.offset
    assert est.speed == pytest.approx(truth, abs=0.05)
    for _ in range(4):                         # the wheel at 16 % slip, four times
        est.anchor(0.84 * truth, ReleaseParams().anchor_variance(0.84 * truth), trusted=False)
        assert est.discounted
        truth = _braking_on_ice(est, truth, 0.5)
    assert abs(est.speed - truth) < 1.5        # without the bounded influence: 5.4 m/s
    assert abs(est.offset - offset) < 0.2      # m/s², 2 % of grade; without: 0.72
    # The wheel locks (no anchors): v̂ falls as the accelerometer says, and stops at 0.
    before = est.speed
    _braking_on_ice(est, truth, 5.0)
    assert before - est.speed < 5.0 * (0.96 + 0.2)
    _braking_on_ice(est, truth, 40.0)
    assert est.speed == 0.0


def test_an_anchor_above_the_speed_counts_as_the_filter_weighs_it():
    # A braked wheel is never faster than the car: v̂ that drifted low is caught at once.
    est = ReferenceSpeedEstimator()
    est.initialise(20.0, 0.0, 0.05 ** 2, 0.0, 0.01 ** 2)
    est.anchor(22.0, 0.01 ** 2)
    assert est.speed == pytest.approx(21.92, abs=0.01)      # K = 0.05²/(0.05² + 0.01²)


def test_the_speed_never_goes_below_zero():
    est = ReferenceSpeedEstimator()
    est.initialise(1.0, 0.0, 0.01, 0.0, 0.01)
    for _ in range(2000):
        assert est.predict(-3.0, DT) >= 0.0
    assert est.speed == 0.0


def test_a_requested_release_dumps_within_the_budget_and_anchors_again():
    # A controller's dump anchored once (the episode is spent) on a free wheel at the road's
    # speed; the pipeline found the anchor doubtful and asks for a release: it dumps although
    # σ is within the budget, and anchors again on the same low-pressure episode.
    rel = SpinUpRelease()
    n = 40
    wheel = np.full(n, 20.0 / 0.3)
    low = np.zeros(n)
    drive_release(rel, np.full(5, 20.0 / 0.3), np.full(5, 4e6), sigma=0.01)     # armed
    first = drive_release(rel, wheel, low, sigma=0.01, start=1.1)
    assert all(c is None for c in first) and rel.anchored == 1 and rel.count == 0
    assert all(c is None for c in drive_release(rel, wheel, low, sigma=0.01, start=1.2))  # spent
    rel.request()
    commands = drive_release(rel, wheel, low, sigma=0.01, start=1.3)
    assert commands[0] == RELEASE_COMMAND and rel.count == 1
    assert rel.anchored == 2 and rel.spontaneous == 1
    dump = [c == RELEASE_COMMAND for c in commands]
    assert dump.index(False) == 11      # low_time (10 ms) inside the dump, then the restore


def _locked_wheel_spinning_up(n: int):
    """A probe from a full chamber: braking time, true v (30 m/s, −0.5 m/s² while the wheel
    is free), p_w (14 MPa, empty 0.02–0.12 s), the chamber (empty by 0.1 s) and ω: locked
    until p_w is gone, then up at 150 m/s² to the road (there at ≈ 0.32 s), rolling on it."""
    t = np.arange(n) * DT
    v = 30.0 - 0.5 * t
    pressure = np.interp(t, [0.0, 0.02, 0.12, 1.0], [14e6, 14e6, 0.0, 0.0])
    chamber = np.interp(t, [0.0, 0.1, 1.0], [14e6, 0.0, 0.0])
    wheel = np.minimum(np.maximum(150.0 * (t - 0.12), 0.0), v) / 0.3
    return t, v, pressure, chamber, wheel


def test_a_probe_dumps_at_once_from_an_unknown_speed_anchors_and_hands_over():
    # An ECU started during a stop on a locked wheel: v̂ = 0 (the wheel's), σ wide, braking
    # time 0. The ordinary rules hold a release back (below min_speed, within settle); the
    # probe dumps at once, past the ordinary timeout while the wheel spins up, anchors where
    # it rolls on the road and gives the valves back with no restore (that pressure locked
    # the wheel) and no hold.
    n = 500
    t, v, pressure, chamber, wheel = _locked_wheel_spinning_up(n)
    ordinary = SpinUpRelease()
    ordinary.request()
    assert all(c is None for c in drive_release(ordinary, wheel, pressure, speed=0.0, sigma=25.0, start=0.0,
                                                chamber=chamber))
    rel = SpinUpRelease()
    rel.probe()
    commands = drive_release(rel, wheel, pressure, speed=0.0, sigma=25.0, start=0.0, chamber=chamber)
    assert commands[0] is RELEASE_COMMAND and rel.count == 1 and rel.anchored == 1
    end = commands.index(None)
    assert all(c is RELEASE_COMMAND for c in commands[:end])          # a dump only: no restore, no hold
    assert all(c is None for c in commands[end:])
    assert 0.32 <= t[end] <= 0.36 and t[end] > ReleaseParams().timeout
    assert rel.anchor_speed == pytest.approx(v[end], abs=0.05)
    assert not rel.probing and rel.spontaneous == 0


def test_a_probe_keeps_to_max_releases_and_is_asked_for_again_until_an_anchor():
    _, _, pressure, chamber, wheel = _locked_wheel_spinning_up(500)
    never = SpinUpRelease(ReleaseParams(max_releases=0))
    never.probe()
    assert all(c is None for c in drive_release(never, wheel, pressure, speed=0.0, sigma=25.0, start=0.0,
                                                chamber=chamber))
    # The wheel never spins up (it stays locked): the probe times out, restores, holds, and
    # after min_interval probes again.
    rel = SpinUpRelease(ReleaseParams(probe_timeout=0.3))
    rel.probe()
    commands = drive_release(rel, np.zeros(1200), np.zeros(1200), speed=0.0, sigma=25.0, start=0.0,
                             chamber=np.where(np.arange(1200) == 0, 14e6, 0.0))
    assert all(c is RELEASE_COMMAND for c in commands[:300]) and commands[300] is not RELEASE_COMMAND
    assert rel.count == 2 and rel.anchored == 0 and rel.probing
    again = commands.index(RELEASE_COMMAND, 300)
    idle = commands.index(None)
    assert round((again - idle) * DT, 3) == ReleaseParams().min_interval


def test_probe_params_are_checked():
    with pytest.raises(ConfigError, match=r"estimation\.probe_deceleration"):
        EstimationParams(probe_deceleration=0.0)
    with pytest.raises(ConfigError, match=r"estimation\.probe_sigma"):
        EstimationParams(probe_sigma=-1.0)
    with pytest.raises(ConfigError, match=r"estimation\.unlearned_zero"):
        EstimationParams(unlearned_zero=-1.0)
    with pytest.raises(ConfigError, match=r"releases\.probe_timeout"):
        ReleaseParams(probe_timeout=0.0)
