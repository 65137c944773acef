"""Tests of ecu.ndo: the NDO adaptive controller of Kwon & Yoo (2026).

Properties (hypothesis): the duties stay in [0, 1] and the state stays finite for any
input. Unit checks: guards, NDO 1's fixed point, the delay history, parameter
validation, reset. Closed loop (slow): the paper's scenario on the real plant.
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hypothesis import given, settings, strategies as st

import subprocess
import sys

import numpy as np

from abs_common.errors import ConfigError
from abs_common.params import NOMINAL, DelaySchedule
from ecu.base import ControllerInput
from ecu.ndo import PAPER_GAINS, PRESETS, TUNED_GAINS, NdoController, NdoParams, caliper_first_order_hold

G1 = -NOMINAL.brake_gain / NOMINAL.wheel_inertia          # rad/s² per Pa
P0 = NOMINAL.supply_pressure


def _finite_diagnostics(ctl: NdoController) -> bool:
    d = ctl.diagnostics()
    values = (d.wheel_speed_target, d.pressure_command, d.z1, d.z2, d.d1_estimate, d.d2_estimate, *d.theta)
    return all(math.isfinite(x) for x in values)


# -- duties in [0, 1] for any input -------------------------------------------------------

finite = st.floats(allow_nan=False, allow_infinity=False)
measurements = st.builds(ControllerInput, finite, finite, finite, finite)
plausible = st.builds(ControllerInput,
                      st.floats(0.0, 200.0), st.floats(0.0, P0), st.floats(0.0, 60.0), st.floats(0.0, 0.3))


@pytest.mark.slow
@settings(max_examples=150, deadline=None)
@given(preset=st.sampled_from(sorted(PRESETS)), dt=st.floats(1e-4, 2e-2),
       sequence=st.lists(st.one_of(measurements, plausible), min_size=1, max_size=60))
def test_duties_in_unit_interval_for_any_finite_input(preset, dt, sequence):
    ctl = NdoController(PRESETS[preset])
    for m in sequence:
        cmd = ctl.step(m, dt)
        assert 0.0 <= cmd.inlet_duty <= 1.0
        assert 0.0 <= cmd.outlet_duty <= 1.0
        assert cmd.inlet_duty == 0.0 or cmd.outlet_duty == 0.0      # never both valves at once
    assert _finite_diagnostics(ctl)


@settings(max_examples=50, deadline=None)
@given(sequence=st.lists(st.builds(ControllerInput, *[st.floats(allow_nan=True, allow_infinity=True)] * 4),
                         min_size=1, max_size=30))
def test_non_finite_inputs_are_clipped_too(sequence):
    ctl = NdoController()
    for m in sequence:
        cmd = ctl.step(m, 1e-3)
        assert 0.0 <= cmd.inlet_duty <= 1.0 and 0.0 <= cmd.outlet_duty <= 1.0
    assert _finite_diagnostics(ctl)


# -- guards -------------------------------------------------------------------------------

@pytest.mark.parametrize("preset", sorted(PRESETS))
@pytest.mark.parametrize("wheel_speed, pressure, speed", [
    (0.0, 0.0, 0.0),            # standstill, empty chamber: v → 0 and g3(x2) → 0
    (1e-9, 1e-12, 1e-9),
    (50.0, 0.0, 1e-6),          # a spinning wheel on a stopped car
    (0.0, 4e6, 0.0),            # locked at standstill under pressure
    (100.0, P0, 30.0),          # supply pressure: g2(x2) → 0
    (0.0, 1e-3, 40.0),          # locked wheel at speed, x2 → 0
])
def test_guards_give_finite_outputs(preset, wheel_speed, pressure, speed):
    ctl = NdoController(PRESETS[preset])
    for _ in range(200):
        cmd = ctl.step(ControllerInput(wheel_speed, pressure, speed, 0.16), 1e-3)
        assert math.isfinite(cmd.inlet_duty) and math.isfinite(cmd.outlet_duty)
        assert 0.0 <= cmd.inlet_duty <= 1.0 and 0.0 <= cmd.outlet_duty <= 1.0
    assert _finite_diagnostics(ctl)


def test_locked_wheel_at_speed_releases_pressure():
    ctl = NdoController()
    cmd = None
    for _ in range(5):
        cmd = ctl.step(ControllerInput(0.0, 4e6, 30.0, 0.16), 1e-3)
    assert cmd.outlet_duty == 1.0 and cmd.inlet_duty == 0.0


def test_rejects_a_non_positive_step():
    with pytest.raises(ConfigError) as info:
        NdoController().step(ControllerInput(100.0, 1e6, 30.0, 0.1), 0.0)
    assert info.value.key == "dt"


# -- NDO 1 converges to a constant disturbance ----------------------------------------------

def _wheel_on_a_dyno(params: NdoParams, d1, *, duration: float = 3.0, dt: float = 1e-3,
                     speed: float = 20.0, slip_target: float = 0.1, substeps: int = 20,
                     record=None) -> NdoController:
    """The controller on a wheel with no tyre force, at constant vehicle speed:

        x1' = −(k_p/J)·x2(t − T) + d1(t),   x2' = g2(x2)·D_v1 − g3(x2)·D_v2,

    T(t) the paper's delay (the controller is told the same); ``d1`` a constant or a
    function of t. Euler sub-steps of dt/substeps; x2(t − T) from the sub-step history.
    ``record(t, controller)`` is called after every control step."""
    disturbance = d1 if callable(d1) else (lambda t: d1)
    ctl = NdoController(params)
    h = dt / substeps
    x1, x2 = (1.0 - slip_target) * speed / NOMINAL.wheel_radius, 0.0
    history = [0.0]
    delay = params.delay
    t = 0.0
    for _ in range(round(duration / dt)):
        cmd = ctl.step(ControllerInput(x1, x2, speed, slip_target), dt)
        if record is not None:
            record(t, ctl)
        for _ in range(substeps):
            i = len(history) - 1 - delay.at(t) / h
            j = int(i)
            delayed = history[0] if i <= 0 else history[j] + (history[j + 1] - history[j]) * (i - j)
            x1 += h * (G1 * delayed + disturbance(t))
            flow = (NOMINAL.inlet_gain * math.sqrt(max(P0 - x2, 0.0)) * cmd.inlet_duty
                    - NOMINAL.outlet_gain * math.sqrt(max(x2, 0.0)) * cmd.outlet_duty)
            x2 = min(max(x2 + h * flow, 0.0), P0)
            history.append(x2)
            t += h
    return ctl


@pytest.mark.parametrize("d1", [150.0, 600.0])
def test_ndo1_converges_to_a_constant_disturbance(d1):
    # From D̂1 = r̂1 + ς1·z1 and r̂1' = −ς1·(θ̂ᵀR + g1·x2 + γ1·D̂1 + n1·s), with the wheel's
    # z1' = d1 + g1·x2 + n1·s (no tyre force, ω_opt constant; the delay drops out):
    #     D̂1' = ς1·(d1 − θ̂ᵀR − γ1·D̂1),
    # so γ1·D̂1 → d1 when θ̂ = 0 (η = 0), at the rate ς1·γ1.
    params = replace(TUNED_GAINS, eta=0.0, x3_estimate="ndo")
    ctl = _wheel_on_a_dyno(params, d1)
    d = ctl.diagnostics()
    assert params.gamma1 * d.d1_estimate == pytest.approx(d1, rel=0.01)
    # and the wheel holds the target with the pressure that cancels d1: g1·x2 = −d1
    assert d.z1 == pytest.approx(0.0, abs=0.05)
    assert ctl.delayed_pressure == pytest.approx(-d1 / G1, rel=0.01)


def test_ndo1_follows_a_disturbance_step_at_its_own_rate_whatever_the_delay():
    # The same equation holds through the transient: after a step of d1 at t0,
    # γ1·D̂1 − d1 decays as exp(−ς1·γ1·(t − t0)), although the pressure swings and the
    # delay compensator works meanwhile (the n1·s terms cancel the delay exactly).
    params = replace(TUNED_GAINS, eta=0.0, x3_estimate="ndo")
    t0, before, after = 1.0, 150.0, 600.0
    rate = params.varsigma1 * params.gamma1
    errors = []

    def record(t, ctl):
        if t >= t0 + 0.01:
            expected = after + (before - after) * math.exp(-rate * (t - t0))
            errors.append(abs(params.gamma1 * ctl.diagnostics().d1_estimate - expected))

    _wheel_on_a_dyno(params, lambda t: before if t < t0 else after, duration=1.5, record=record)
    assert max(errors) < 0.03 * (after - before)


def test_ndo1_and_network_together_converge_to_the_disturbance():
    # With the adaptive law on, the same fixed point holds for the sum γ1·D̂1 + θ̂ᵀR(ψ).
    d1 = 400.0
    ctl = _wheel_on_a_dyno(TUNED_GAINS, d1)
    d = ctl.diagnostics()
    psi = 1.0 - NOMINAL.wheel_radius * (d.z1 + d.wheel_speed_target + ctl.compensator) / 20.0
    approx = sum(w * r for w, r in zip(ctl.theta, ctl.regressor(psi), strict=True))
    assert any(abs(w) > 1e-3 for w in ctl.theta)          # the network did learn something
    assert TUNED_GAINS.gamma1 * d.d1_estimate + approx == pytest.approx(d1, rel=0.01)


# -- the delay history ----------------------------------------------------------------------

@pytest.mark.parametrize("dt", [1e-3, 7e-4, 2e-3])
@pytest.mark.parametrize("delay", [DelaySchedule(), DelaySchedule(0.02, 0.0, 0.0), DelaySchedule(0.03, 0.01, 2.0)])
def test_delay_history_returns_the_pressure_one_delay_ago(dt, delay):
    ctl = NdoController(replace(TUNED_GAINS, delay=delay))
    rate, x2_0 = 4e7, 1e5               # a ramp x2(t) = x2_0 + rate·t, Pa
    for k in range(int(0.3 / dt)):
        t = k * dt
        ctl.step(ControllerInput(100.0, x2_0 + rate * t, 30.0, 0.1), dt)
        lagged = t - delay.at(t)
        expected = x2_0 + rate * lagged if lagged > 0.0 else x2_0   # before the start: x2(0)
        assert ctl.delayed_pressure == pytest.approx(expected, rel=1e-9, abs=1e-3), (k, t)


def test_delay_history_survives_a_change_of_step():
    ctl = NdoController(replace(TUNED_GAINS, delay=DelaySchedule(0.02, 0.0, 0.0)))
    for _ in range(100):
        ctl.step(ControllerInput(100.0, 2e6, 30.0, 0.1), 1e-3)
    ctl.step(ControllerInput(100.0, 2e6, 30.0, 0.1), 2e-3)     # history refilled with the last x2
    assert ctl.delayed_pressure == pytest.approx(2e6)


# -- the caliper model copy (x3_estimate = "model") -------------------------------------------

@pytest.mark.parametrize("dt", [1e-4, 1e-3, 2e-3])
def test_caliper_first_order_hold_is_exact(dt):
    """(Φ, Γ0, Γ1) against an independent integration of x' = F·x + G·x2(t), x2 linear over the
    step (DOP853 at rtol 1e-13). The hand-written Taylor expm this replaced was off by
    1.3e-10 at 1 ms and 7.9e-8 at 2 ms."""
    integrate = pytest.importorskip("scipy.integrate")
    m = NOMINAL
    f = np.array([[-m.caliper_damping / m.caliper_mass, -m.caliper_stiffness], [1.0 / m.caliper_mass, 0.0]])
    g = np.array([m.piston_area, 0.0])
    columns = []
    for x0, u0, du in (((1.0, 0.0), 0.0, 0.0), ((0.0, 1.0), 0.0, 0.0), ((0.0, 0.0), 1.0, 0.0),
                       ((0.0, 0.0), 0.0, 1.0)):
        sol = integrate.solve_ivp(lambda t, x, u0=u0, du=du: f @ x + g * (u0 + du * t / dt), (0.0, dt), np.array(x0),
                                  method="DOP853", rtol=1e-13, atol=1e-30)
        columns.append(sol.y[:, -1])
    phi, gamma0, gamma1 = np.column_stack(columns[:2]), columns[2], columns[3]
    expected = (phi[0, 0], phi[0, 1], phi[1, 0], phi[1, 1], gamma0[0], gamma0[1], gamma1[0], gamma1[1])
    assert caliper_first_order_hold(m, dt) == pytest.approx(expected, rel=1e-10, abs=0.0)


def test_default_preset_imports_neither_scipy_nor_numpy():
    """The ECU's start-up: building the default NDO (x3 left to NDO 2) needs no scipy (≈ 0.2 s,
    28 MB) and no numpy; the model copy of the caliper (the paper preset) brings scipy in
    when the controller is built, not in its first step."""
    code = ("import sys, ecu.registry as r\n"
            "c = r.make_controller('ndo')\n"
            "print('scipy' in sys.modules, 'numpy' in sys.modules)\n"
            "c = r.make_controller('ndo', gains='paper')\n"
            "print('scipy' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "False", "True"]


# -- parameters -----------------------------------------------------------------------------

@pytest.mark.parametrize("key, value", [
    ("k1", -1.0), ("k2", 0.0), ("varsigma1", -0.1), ("eta", math.nan), ("n1", 0.0), ("n2", math.inf),
    ("tau", 0.0), ("rbf_width", -1.0), ("rbf_nodes", 0), ("rbf_nodes", 2.5), ("x3_estimate", "kalman"),
    ("min_pressure", 0.0), ("low_speed_margin", 1.5), ("gamma1", "3"), ("c", True),
])
def test_params_reject_a_bad_value_naming_the_key(key, value):
    with pytest.raises(ConfigError) as info:
        NdoParams(**{key: value})
    assert info.value.key == key
    assert key in str(info.value)


def test_with_values_names_an_unknown_key_and_the_source():
    with pytest.raises(ConfigError) as info:
        TUNED_GAINS.with_values({"k3": 1.0}, source="gains.toml")
    assert info.value.key == "k3" and "gains.toml" in str(info.value)
    with pytest.raises(ConfigError) as info:
        TUNED_GAINS.with_values({"k2": -5.0}, source="gains.toml")
    assert info.value.key == "k2" and "gains.toml" in str(info.value)
    assert TUNED_GAINS.with_values({"k2": 250.0}).k2 == 250.0


def test_paper_preset_is_the_printed_gains():
    p = PRESETS["paper"]
    assert p is PAPER_GAINS
    assert (p.k1, p.k2, p.gamma1, p.gamma2, p.varsigma1, p.varsigma2, p.eta, p.c, p.n1, p.n2, p.tau) == \
        (110.0, 80.0, 3.0, 1.0, 2.0, 5.0, 600.0, 0.001, 70.0, 70.0, 1e-4)
    assert (p.rbf_nodes, p.rbf_width, p.low_speed) == (5, 0.707, 0.0)


def test_reset_repeats_a_run_exactly():
    ctl = NdoController()
    inputs = [ControllerInput(120.0 - 0.05 * k, 1e4 * k, 40.0 - 0.01 * k, 0.05 if k < 150 else 0.16)
              for k in range(300)]
    first = [ctl.step(m, 1e-3) for m in inputs]
    ctl.reset()
    again = [ctl.step(m, 1e-3) for m in inputs]
    assert first == again


def test_low_speed_margin_lowers_the_target_only_below_low_speed():
    ctl = NdoController()
    ctl.step(ControllerInput(80.0, 1e6, 30.0, 0.08), 1e-3)
    assert ctl.diagnostics().wheel_speed_target == pytest.approx(0.92 * 30.0 / 0.3)
    ctl.reset()
    v = 0.5 * TUNED_GAINS.low_speed
    ctl.step(ControllerInput(5.0, 1e6, v, 0.08), 1e-3)
    lowered = 0.08 * (1.0 - TUNED_GAINS.low_speed_margin * 0.5)
    assert ctl.diagnostics().wheel_speed_target == pytest.approx((1.0 - lowered) * v / 0.3)


# -- closed loop on the real plant ----------------------------------------------------------

PAPER_SLIP_MAE = 0.0112          # Table 4 of the paper


@pytest.mark.slow
@pytest.mark.parametrize("scenario, dt, limit", [
    ("paper", 1e-3, PAPER_SLIP_MAE + 5e-4),
    ("paper", 2e-3, PAPER_SLIP_MAE + 5e-4),
    ("paper-mismatch-plus", 1e-3, 0.016),
    ("paper-mismatch-minus", 1e-3, 0.016),
])
def test_closed_loop_tracks_the_paper_scenario(scenario, dt, limit):
    model = pytest.importorskip("plant_sim.model")
    from abs_hil.sim import run_offline
    from plant_sim.scenario import load_scenario

    sc = load_scenario(scenario)
    result = run_offline(sc, NdoController(replace(TUNED_GAINS, delay=sc.plant.delay)), dt,
                         plant=model.Plant(sc.plant))
    m = result.metrics
    assert m.vehicle_stopped
    assert m.wheel_lock_s == 0.0
    assert m.slip_mae <= limit


@pytest.mark.slow
def test_paper_preset_shows_the_slow_leak_of_the_compensator():
    # With n1 = n2 = 70 the compensator's correction leaks at 1 s⁻¹: slip MAE ≈ 0.052.
    model = pytest.importorskip("plant_sim.model")
    from abs_hil.sim import run_offline
    from plant_sim.scenario import load_scenario

    sc = load_scenario("paper")
    m = run_offline(sc, NdoController(PAPER_GAINS), 1e-3, plant=model.Plant(sc.plant)).metrics
    assert 0.04 < m.slip_mae < 0.065
