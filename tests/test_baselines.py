"""The baseline controllers: duties in range, the shared pieces exact where they should be,
and whole-scenario stops without lock."""

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from abs_common.errors import ConfigError
from abs_common.frames import ValveCommand
from abs_common.params import NOMINAL, PAPER_DELAY, SURFACES, DelaySchedule
from ecu.base import ControllerInput
from ecu.baselines import (CONTROLLERS, DelayPredictor, LqrParams, PiParams, PressureLoop, PressureLoopParams,
                           RuleBasedParams, SmcParams, SurfaceResolver, friction_and_slope)
from ecu.baselines.lqr import lqr_gain
from ecu.registry import BASELINES as REGISTERED_BASELINES
from ecu.registry import FACTORIES, make_controller
from ecu.slip_estimator import FrictionObserver
from plant_sim.config import PlantConfig, SurfaceChange
from plant_sim.model import Plant

BASELINES = ("rule", "smc", "pi", "lqr")

measurements = st.lists(
    st.tuples(st.floats(0.0, 200.0), st.floats(0.0, 1.5e7), st.floats(0.0, 60.0),
              st.sampled_from([0.05, 0.08, 0.16, 0.123, 0.0, 1.0])),
    min_size=1, max_size=60)


@pytest.mark.parametrize("name", BASELINES)
@settings(max_examples=40, deadline=None)
@given(seq=measurements)
def test_duties_always_in_range(name, seq):
    controller = make_controller(name)
    for w, p, v, target in seq:
        cmd = controller.step(ControllerInput(w, p, v, target), 1e-3)
        assert isinstance(cmd, ValveCommand)
        assert 0.0 <= cmd.inlet_duty <= 1.0 and 0.0 <= cmd.outlet_duty <= 1.0
        assert math.isfinite(cmd.inlet_duty) and math.isfinite(cmd.outlet_duty)
    d = controller.diagnostics()
    assert d.theta_norm == 0.0


@pytest.mark.parametrize("name", BASELINES)
def test_reset_forgets_the_stop(name):
    a = make_controller(name)
    b = make_controller(name)
    seq = [ControllerInput(130.0 - i * 0.1, 1e6 + i * 1e4, 40.0, 0.05) for i in range(50)]
    for m in seq:
        a.step(m, 1e-3)
    a.reset()
    assert [a.step(m, 1e-3) for m in seq] == [b.step(m, 1e-3) for m in seq]


def test_registry_knows_every_controller():
    assert set(FACTORIES) >= {"ndo", "rule", "smc", "pi", "lqr"}
    with pytest.raises(ConfigError):
        make_controller("guess")
    with pytest.raises(ConfigError) as info:
        make_controller("pi", gains="paper")
    assert info.value.key == "gains"


@pytest.mark.parametrize("name", BASELINES)
def test_registry_builds_each_baseline_from_the_table_told_the_delay(name):
    assert set(REGISTERED_BASELINES) == set(CONTROLLERS) == set(BASELINES)
    delay = DelaySchedule(0.03, 0.004, 1.0)
    controller = make_controller(name, delay=delay)
    assert controller.name == name
    assert controller.params.delay == delay
    assert type(controller) is type(CONTROLLERS[name](PAPER_DELAY))


@pytest.mark.parametrize("params, prefix, key", [
    (SmcParams(), "smc", "gain"), (PiParams(), "pi", "proportional"), (LqrParams(), "lqr", "slip_weight"),
    (RuleBasedParams(), "rule", "slip_threshold"), (PressureLoopParams(), "pressure_loop", "bandwidth"),
])
def test_params_with_values_name_the_table_in_the_key(params, prefix, key):
    assert params.with_values({key: 0.1}) == type(params)(**{key: 0.1})
    with pytest.raises(ConfigError) as info:
        params.with_values({"no_such_gain": 1.0}, source="ecu.toml")
    assert info.value.key == f"{prefix}.no_such_gain" and "ecu.toml" in str(info.value)
    with pytest.raises(ConfigError) as info:
        params.with_values({key: -1.0}, source="ecu.toml")
    assert info.value.key == f"{prefix}.{key}" and "ecu.toml" in str(info.value)
    with pytest.raises(ConfigError):
        params.with_values({"model": NOMINAL})       # nested parameter objects are not plain values


def test_friction_slope_is_the_derivative():
    for s in SURFACES.values():
        for lam in (0.01, 0.05, 0.2, 0.6):
            mu, slope = friction_and_slope(s, lam)
            assert mu == pytest.approx(s.friction(lam))
            numeric = (s.friction(lam + 1e-6) - s.friction(lam - 1e-6)) / 2e-6
            assert slope == pytest.approx(numeric, rel=1e-5, abs=1e-6)


@pytest.mark.parametrize("surface", sorted(SURFACES))
@pytest.mark.parametrize("speed", [0.75, 5.25, 30.25])
def test_lqr_gain_stabilises_the_linearised_model(surface, speed):
    """K from the CARE makes A − BK stable at the operating points the controller meets, and
    it is the optimum: any 5 % change of K raises the quadratic cost of a unit slip error."""
    prm = LqrParams()
    m = NOMINAL
    target = SURFACES[surface].slip_target
    mu, slope = SURFACES[surface].friction_and_slope(target)
    fz = m.normal_force
    a = (-slope * fz * (m.wheel_radius ** 2 / m.wheel_inertia + (1.0 - target) / m.quarter_mass)
         + mu * fz / m.quarter_mass) / speed
    b = m.wheel_radius / (m.wheel_inertia * speed)
    amat = np.array([[a, b, 0.0], [0.0, -1.0 / prm.pressure_lag, 0.0], [1.0, 0.0, 0.0]])
    bmat = np.array([[0.0], [1.0 / prm.pressure_lag], [0.0]])
    q = np.diag([prm.slip_weight, 0.0, prm.integral_weight])
    r = prm.torque_weight
    k = np.array(lqr_gain(a, b, prm))
    assert np.all(np.linalg.eigvals(amat - bmat @ k[None, :]).real < 0.0)
    linalg = pytest.importorskip("scipy.linalg")

    def cost(gain: np.ndarray) -> float:
        closed = amat - bmat @ gain[None, :]
        if np.any(np.linalg.eigvals(closed).real >= 0.0):
            return math.inf
        # J = x0ᵀ·X·x0 with closedᵀX + X·closed + Q + KᵀRK = 0, x0 = unit slip error
        x = linalg.solve_continuous_lyapunov(closed.T, -(q + r * np.outer(gain, gain)))
        return float(x[0, 0])

    best = cost(k)
    for i in range(3):
        for factor in (0.95, 1.05):
            other = k.copy()
            other[i] *= factor
            assert cost(other) > best


def _plant(surface="dry", speed=20.0, d2=()):
    return Plant(PlantConfig(surfaces=(SurfaceChange(0.0, SURFACES[surface]),), initial_vehicle_speed=speed, d2=d2))


def test_pressure_loop_tracks_a_step_within_30_ms():
    plant = _plant()
    loop = PressureLoop(model=NOMINAL)
    reading = plant.reading()
    trace = []
    for _ in range(60):
        inlet, outlet = loop.step(3.0e6, reading.chamber_pressure, 1e-3)
        assert 0.0 <= inlet <= 1.0 and 0.0 <= outlet <= 1.0
        reading = plant.step(ValveCommand(inlet, outlet), 1e-3)
        trace.append(reading.chamber_pressure)
    assert abs(trace[29] - 3.0e6) < 0.05e6
    assert max(trace) < 3.3e6
    assert abs(trace[-1] - 3.0e6) < 0.03e6


def test_delay_predictor_sees_the_wheel_one_delay_ahead():
    """With the true friction curve and no d1, the prediction from the ECU's x2 history
    matches the plant T(t) later."""
    plant = _plant("dry", 20.0)
    predictor = DelayPredictor(NOMINAL, PAPER_DELAY)
    surface = SURFACES["dry"]
    dt = 1e-3
    reading = plant.reading()
    predictions = {}
    actual = {}
    for k in range(400):
        t = k * dt
        predictor.push(reading.chamber_pressure, dt)
        if k >= 100 and k % 25 == 0:
            predictions[k] = predictor.predict(reading.wheel_speed, reading.vehicle_speed, t, dt,
                                               lambda lam: friction_and_slope(surface, lam))
        actual[k] = (reading.wheel_speed, reading.vehicle_speed)
        pressure = 2.5e6 + 0.8e6 * math.sin(2 * math.pi * 4 * t)
        inlet = 1.0 if reading.chamber_pressure < pressure else 0.0
        outlet = 0.0 if inlet else 0.3
        reading = plant.step(ValveCommand(inlet, outlet), dt)
    for k, (w_p, v_p, _) in predictions.items():
        ahead = k + round(PAPER_DELAY.at(k * dt) / dt)
        if ahead in actual:
            assert w_p == pytest.approx(actual[ahead][0], abs=0.25)
            assert v_p == pytest.approx(actual[ahead][1], abs=0.01)


def test_surface_resolver_tells_snow_from_ice_by_the_observed_friction():
    """Snow and ice share λ_opt = 0.05: the observer's μ̂ picks the curve."""
    resolver = SurfaceResolver()
    observer = FrictionObserver()
    plant = _plant("ice", 15.0)
    reading = plant.reading()
    loop = PressureLoop()
    chosen = None
    for _ in range(300):
        m = ControllerInput(reading.wheel_speed, reading.chamber_pressure, reading.vehicle_speed, 0.05)
        observer.update(m.wheel_speed, m.chamber_pressure, m.vehicle_speed, 1e-3)
        chosen = resolver.resolve(m, observer, 1e-3)
        inlet, outlet = loop.step(0.3e6, reading.chamber_pressure, 1e-3)
        reading = plant.step(ValveCommand(inlet, outlet), 1e-3)
    assert chosen is not None and chosen.name == "ice"
    assert resolver.resolve(ControllerInput(50.0, 1e6, 15.0, 0.16), observer, 1e-3).name == "dry"
    assert resolver.resolve(ControllerInput(50.0, 1e6, 15.0, 0.123), observer, 1e-3) is None


@pytest.mark.slow
@pytest.mark.parametrize("name", BASELINES)
def test_baseline_stops_the_paper_scenario_without_lock(name):
    from abs_hil.sim import run_offline
    from plant_sim.scenario import load_scenario

    sc = load_scenario("paper")
    result = run_offline(sc, make_controller(name, delay=sc.plant.delay))
    m = result.metrics
    assert m.vehicle_stopped
    assert m.wheel_lock_s == 0.0, f"{name}: locked {m.wheel_lock_s:.3f} s above 15 km/h"
    assert m.stop_distance_m < 175.0
    if name != "rule":
        assert m.slip_mae < 0.03


# --------------------------------------------------------------------------- information and presets

@pytest.mark.parametrize("name", BASELINES)
def test_by_default_a_baseline_knows_no_friction_curve_and_the_oracle_does(name):
    ecu = make_controller(name)
    oracle = make_controller(name, information="oracle")
    if name == "rule":                       # it uses no friction model at all
        assert not hasattr(ecu, "known_friction")
        return
    assert ecu.known_friction is False and oracle.known_friction is True
    # with the hint naming dry asphalt, only the oracle resolves a curve
    m = ControllerInput(80.0, 2e6, 25.0, 0.16, SURFACES["dry"].code)
    for _ in range(5):
        ecu.step(m, 1e-3)
        oracle.step(m, 1e-3)
    assert ecu.surface is None and oracle.surface == SURFACES["dry"]
    with pytest.raises(ConfigError) as info:
        make_controller(name, information="truth")
    assert info.value.key == "information"


def test_the_oracle_of_a_drawn_scenario_finds_its_own_curves_by_the_hint():
    from abs_common.params import Surface
    from abs_common.wire import SurfaceCode

    own = [Surface("a", 9.0, 1.9, 0.7, 0.9, 0.1234, SurfaceCode.CUSTOM),
           Surface("b", 20.0, 1.7, 0.2, 0.9, 0.0612, SurfaceCode.CUSTOM)]
    oracle = make_controller("smc", information="oracle", surfaces=own)
    for target, expected in ((0.1234, own[0]), (0.0612, own[1]), (0.16, SURFACES["dry"])):
        oracle.step(ControllerInput(80.0, 2e6, 25.0, target, SurfaceCode.CUSTOM), 1e-3)
        assert oracle.surface == expected
    # a code several known surfaces share names none of them
    assert SurfaceResolver(surfaces={"a": own[0], "b": own[1]}).resolve(
        ControllerInput(80.0, 2e6, 25.0, 0.3, SurfaceCode.CUSTOM), FrictionObserver(NOMINAL, PAPER_DELAY), 1e-3) is None


@pytest.mark.parametrize("name", BASELINES)
def test_each_baseline_has_its_tuned_and_family_presets(name):
    from ecu.baselines import PRESETS
    from ecu.registry import presets

    assert set(presets(name)) == {"tuned", "family"} == set(PRESETS[name])
    assert PRESETS[name]["tuned"] == type(PRESETS[name]["tuned"])()      # tuned: the class defaults
    built = make_controller(name, gains="family")
    assert built.params == replace(PRESETS[name]["family"], delay=PAPER_DELAY)


@pytest.mark.parametrize("a", [-300.0, -20.0, 0.0, 8.0, 60.0])
@pytest.mark.parametrize("b", [0.02, 1.0, 12.0])
def test_lqr_gain_from_the_hamiltonian_equals_scipys_care(a, b):
    from ecu.baselines.lqr import care_gain_scipy

    for params in (LqrParams(), LqrParams(slip_weight=3e4, integral_weight=1e5, pressure_lag=0.02)):
        assert lqr_gain(a, b, params) == pytest.approx(care_gain_scipy(a, b, params), rel=1e-9)
