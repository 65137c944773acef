"""The wheel speed from edges (ecu/estimation/edges.py) on edge streams generated from a known ω(t)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_estimation_signals import AGE_LIMIT, edge_frames, edge_times, run_edges, tooth_pattern

from abs_common.errors import ConfigError
from ecu.estimation.edges import EdgeSpeedParams, ToothAngles, WheelSpeedFromEdges

DT = 1e-3
PITCH = 2.0 * math.pi / 48


def frames_for(speed, duration, pitches):
    return edge_frames(edge_times(speed, duration, pitches), DT, round(duration / DT))


def test_period_over_a_window_measures_a_constant_speed():
    frames = frames_for(lambda t: np.full_like(t, 134.2), 0.3, tooth_pattern(sigma=0.0))
    est = WheelSpeedFromEdges(EdgeSpeedParams(window=0.004, learn_samples=0))
    w = run_edges(est, frames)
    assert est.valid
    assert np.max(np.abs(w[5:] - 134.2)) < 134.2 * 2e-3 / 4 / 1.0      # 1 µs timer over ≥ 4 ms: < 0.05 %
    # The window holds the edges of the last 4 ms: the span is 4 ms at most plus one period.
    assert 0.004 - PITCH / 134.2 <= est.span <= 0.004 + 1e-9


def test_window_averages_the_pitch_error_down():
    frames = frames_for(lambda t: np.full_like(t, 134.2), 0.5, tooth_pattern(sigma=0.003))
    errors = {}
    for window in (0.0, 0.008):
        w = run_edges(WheelSpeedFromEdges(EdgeSpeedParams(window=window, learn_samples=0)), frames)
        errors[window] = float(np.std(w[50:] - 134.2) / 134.2)
    assert errors[0.0] > 0.002          # one period: the 0.3 % pitch error shows
    assert errors[0.008] < 0.5 * errors[0.0]


def test_revolution_averaging_cancels_a_repeating_pitch_error():
    pitches = tooth_pattern(sigma=0.003)
    frames = frames_for(lambda t: np.full_like(t, 134.2), 0.5, pitches)
    window = run_edges(WheelSpeedFromEdges(EdgeSpeedParams(window=0.004, learn_samples=0)), frames)
    revolution = run_edges(WheelSpeedFromEdges(EdgeSpeedParams(revolutions=1, learn_samples=0)), frames)
    after = 100                        # past the first revolution (47 ms)
    assert np.std(window[after:] - 134.2) / 134.2 > 1e-3
    # The timer only, except where the edge a revolution back fell in a frame with another
    # (N + 1 edges: one tooth's error over 49 pitches).
    assert np.median(np.abs(revolution[after:] - 134.2)) / 134.2 < 2e-5
    assert np.max(np.abs(revolution[after:] - 134.2)) / 134.2 < 3e-4


def test_learned_tooth_angles_remove_the_pitch_error_from_short_windows():
    frames = frames_for(lambda t: np.full_like(t, 134.2), 1.5, tooth_pattern(sigma=0.003))
    est = WheelSpeedFromEdges(EdgeSpeedParams(window=0.0, learn_samples=8))
    w = run_edges(est, frames)
    assert est.learned
    plain = run_edges(WheelSpeedFromEdges(EdgeSpeedParams(window=0.0, learn_samples=0)), frames)
    late = slice(1200, None)
    assert np.std(plain[late] - 134.2) / 134.2 > 0.002
    assert np.std(w[late] - 134.2) / 134.2 < 0.0008


def test_no_new_edge_holds_then_bounds_then_reads_standstill():
    # 60 rad/s, then the wheel all but stops at 0.2 s (1e-4 rad/s: no further edge).
    frames = frames_for(lambda t: np.where(t < 0.2, 60.0, 1e-4), 0.4, tooth_pattern(sigma=0.0))
    est = WheelSpeedFromEdges(EdgeSpeedParams(window=0.004, standstill_gap=0.05, learn_samples=0))
    w = run_edges(est, frames)
    last_edge = frames.time[-1] - frames.age[-1] if frames.age[-1] < AGE_LIMIT else None
    assert last_edge is None or last_edge < 0.2 + 1e-9
    i_edge = int(np.flatnonzero(np.diff(frames.count) != 0)[-1]) + 1      # the frame with the last edge
    t_edge = frames.time[i_edge] - frames.age[i_edge]
    held = w[i_edge]
    assert held == pytest.approx(60.0, rel=1e-3)
    ages = frames.time - t_edge
    after = np.arange(i_edge + 1, len(w))
    bound = PITCH / ages[after]
    expected = np.where(ages[after] >= 0.05, 0.0, np.minimum(held, bound))
    assert np.allclose(w[after], expected, rtol=1e-3, atol=1e-6)
    assert w[-1] == 0.0
    assert np.all(np.diff(w[after]) <= 1e-12)            # never rises without an edge


def test_low_speed_limit_reads_zero_below_pitch_over_the_gap():
    slow = 0.5 * PITCH / 0.05                          # half the slowest measurable speed
    frames = frames_for(lambda t: np.full_like(t, slow), 2.0, tooth_pattern(sigma=0.0))
    w = run_edges(WheelSpeedFromEdges(EdgeSpeedParams(standstill_gap=0.05, learn_samples=0)), frames)
    assert np.all(w[300:] == 0.0)
    fast = 2.0 * PITCH / 0.05
    frames = frames_for(lambda t: np.full_like(t, fast), 2.0, tooth_pattern(sigma=0.0))
    w = run_edges(WheelSpeedFromEdges(EdgeSpeedParams(standstill_gap=0.05, learn_samples=0)), frames)
    assert np.all(w[300:] > 0.0)                       # held, or bounded by pitch/age ≥ half its value
    assert np.median(w[300:]) == pytest.approx(fast, rel=1e-3)


def test_counter_wrap_and_several_edges_per_frame():
    # 200 rad/s: 1.5 edges a frame; 1 s: the 8-bit counter wraps five times.
    frames = frames_for(lambda t: np.full_like(t, 200.0), 1.0, tooth_pattern(sigma=0.0))
    assert (np.diff(frames.count) < 0).sum() >= 5
    assert set(np.diff(frames.count) % 256) >= {1, 2}
    est = WheelSpeedFromEdges(EdgeSpeedParams(window=0.004, learn_samples=0))
    w = run_edges(est, frames)
    assert np.max(np.abs(w[5:] - 200.0)) / 200.0 < 5e-4
    assert est.edges == pytest.approx(1.0 * 200.0 / PITCH, abs=2)


def test_decelerating_wheel_lags_by_half_the_window():
    a = -30.0
    frames = frames_for(lambda t: 134.2 + a * t, 0.5, tooth_pattern(sigma=0.0))
    est = WheelSpeedFromEdges(EdgeSpeedParams(window=0.004, learn_samples=0))
    w = run_edges(est, frames)
    truth = 134.2 + a * frames.time
    lag = float(np.mean((w - truth)[50:]) / -a)       # s
    assert 0.001 < lag < 0.003                         # ≈ window/2 plus half a frame's age


def test_first_frames_are_invalid_until_a_period_is_seen():
    est = WheelSpeedFromEdges(EdgeSpeedParams(learn_samples=0))
    assert est.update(10, 0.0002, 0.0) == 0.0 and not est.valid
    assert est.update(10, 0.0012, 0.001) == 0.0 and not est.valid
    w = est.update(11, 0.0001, 0.002)
    assert est.valid and w == pytest.approx(PITCH / 0.0021)      # edges at −0.2 ms and 1.9 ms


def test_tooth_angles_and_params_are_checked():
    angles = ToothAngles(4)
    angles.set_pitches([1.0, 1.0, 1.0, 2.0])
    assert angles.span(0, 4) == pytest.approx(2.0 * math.pi)
    assert angles.span(3, 4) == pytest.approx(2.0 * math.pi * 0.4)
    assert angles.span(1, 9) == pytest.approx(4.0 * math.pi)
    with pytest.raises(ConfigError, match="pitches"):
        angles.set_pitches([1.0, -1.0, 1.0, 1.0])
    with pytest.raises(ConfigError, match="tooth_count"):
        EdgeSpeedParams(tooth_count=2)
    with pytest.raises(ConfigError, match="standstill_gap"):
        EdgeSpeedParams(standstill_gap=0.1)
    with pytest.raises(ConfigError, match="tooth_count"):
        WheelSpeedFromEdges(EdgeSpeedParams(tooth_count=48), ToothAngles(43))


def test_a_gap_that_may_hide_a_counter_wrap_restarts_on_the_nominal_teeth():
    """A transport loss of 500 ms at 120 rad/s: 458 edges pass unseen, so the 8-bit count
    comes back aliased. Without the restart the edge numbers, and so the learned teeth, are
    off by the lost edges; with it the speed comes back right on the nominal tooth angles."""
    pitches = tooth_pattern(sigma=0.003)
    frames = frames_for(lambda t: np.full_like(t, 120.0), 1.5, pitches)
    keep = (frames.time < 0.8) | (frames.time >= 1.3)                 # the lost frames
    lossy = type(frames)(frames.time[keep], frames.count[keep], frames.age[keep])
    est = WheelSpeedFromEdges(EdgeSpeedParams(window=0.0, learn_samples=8))
    w = run_edges(est, lossy)
    assert EdgeSpeedParams().alias_gap == pytest.approx(0.5 * 256 * PITCH / 400.0)
    assert est.resyncs == 1 and not est.learned
    after = lossy.time >= 1.32
    assert np.max(np.abs(w[after] - 120.0)) / 120.0 < 0.02           # the nominal pitch error only
    # Told the wheel never turns faster than 0.5 rad/s, the estimator takes the gap (under its
    # 34 s alias_gap) for no wrap: it keeps the aliased edge numbers and the learned teeth.
    learned_then_lost = WheelSpeedFromEdges(EdgeSpeedParams(window=0.0, learn_samples=8, max_wheel_speed=0.5))
    w_alias = run_edges(learned_then_lost, lossy)
    assert learned_then_lost.resyncs == 0
    assert np.max(np.abs(w_alias[after] - 120.0)) > np.max(np.abs(w[after] - 120.0))
