"""The online slip target: its pieces exact where they should be, and convergence near the peak."""

import numpy as np
import pytest

from abs_common.errors import ConfigError
from abs_common.frames import ValveCommand
from abs_common.params import SURFACES
from ecu.base import ControllerInput
from ecu.baselines import PressureLoop
from ecu.slip_estimator import FrictionObserver, SlipTargetEstimator, SlipTargetEstimatorParams
from plant_sim.config import PlantConfig, SurfaceChange
from plant_sim.model import Plant


def _braked_plant(surface, pressure, speed=20.0, steps=400):
    plant = Plant(PlantConfig(surfaces=(SurfaceChange(0.0, SURFACES[surface]),), initial_vehicle_speed=speed))
    loop = PressureLoop()
    observer = FrictionObserver()
    reading = plant.reading()
    errors = []
    for k in range(steps):
        observer.update(reading.wheel_speed, reading.chamber_pressure, reading.vehicle_speed, 1e-3)
        truth = plant.truth()
        if k > 150:
            errors.append(observer.friction - truth.friction)
        inlet, outlet = loop.step(pressure, reading.chamber_pressure, 1e-3)
        reading = plant.step(ValveCommand(inlet, outlet), 1e-3)
    return np.array(errors)


@pytest.mark.parametrize("surface,pressure", [("dry", 3.0e6), ("snow", 0.8e6)])
def test_friction_observer_reveals_the_true_friction(surface, pressure):
    errors = _braked_plant(surface, pressure)
    assert np.max(np.abs(errors)) < 0.01


def test_estimator_params_are_validated():
    with pytest.raises(ConfigError) as info:
        SlipTargetEstimatorParams(minimum=0.2, maximum=0.1)
    assert info.value.key == "slip_estimator.maximum"
    with pytest.raises(ConfigError) as info:
        SlipTargetEstimatorParams().with_values({"kappa": 1.0}, source="ecu.toml")
    assert info.value.key == "slip_estimator.kappa" and "ecu.toml" in str(info.value)
    assert SlipTargetEstimatorParams().with_values({"relative_slope": 1.0}).relative_slope == 1.0


def test_estimator_holds_its_initial_target_without_braking():
    est = SlipTargetEstimator()
    p = est.params
    targets = [est.update(ControllerInput(50.0, 0.0, 15.0, 0.9), 1e-3) for _ in range(500)]
    assert est.centre == p.initial
    assert set(np.round(targets, 9)) <= {round(p.initial + p.dither_amplitude, 9),
                                         round(p.initial - p.dither_amplitude, 9)}


def _core(controller: str, slip_target: str):
    from abs_hil.sim import offline_ecu
    from plant_sim.scenario import load_scenario

    return offline_ecu(load_scenario("paper"), controller=controller, slip_target=slip_target)


def test_slip_target_modes_are_checked():
    with pytest.raises(ConfigError) as info:
        _core("ndo", "oracle")
    assert info.value.key == "slip_target"


def test_estimate_mode_ignores_the_hint():
    from abs_common.frames import SensorReading, SlipTargetHint

    a, b = _core("pi", "estimate"), _core("pi", "estimate")
    b.hint(SlipTargetHint(0.5, 3))
    for k in range(100):
        reading = SensorReading(60.0 - 0.05 * k, 1e6, 20.0)
        assert a.step(reading, 1e-3) == b.step(reading, 1e-3)
    assert a.target_used == b.target_used != 0.5


@pytest.mark.slow
@pytest.mark.parametrize("surface", ["snow", "wet", "dry", "ice"])
def test_estimator_converges_near_the_friction_peak(surface):
    """NDO + online target on one clean surface from 55 km/h: while braking between 45 and
    15 km/h the friction is ≥ 90 % of the peak and the wheel's slip sits around the peak
    (the target itself may lead the slip: the NDO lags it on high μ). On dry it settles
    beyond the peak (≈ 0.24 for a peak at 0.18) where that curve is flat: measured, not
    designed (docs/baselines.md)."""
    from abs_hil.acceptance import single_surface_scenario
    from abs_hil.sim import offline_ecu, run_offline

    sc = single_surface_scenario(surface)
    result = run_offline(sc, offline_ecu(sc, slip_target="estimate"))
    tr = result.trace
    v = tr["vehicle_speed"]
    window = (v < 45 / 3.6) & (v > 15 / 3.6)
    slip_peak, mu_peak = SURFACES[surface].peak()
    slip = float(np.median(tr["slip"][window]))
    assert result.metrics.longest_lock_s == 0.0
    assert float(np.mean(tr["friction"][window])) >= 0.9 * mu_peak
    assert 0.4 * slip_peak <= slip <= 1.4 * slip_peak
    # far from the paper's λ_opt where that one wastes friction (snow, ice)
    if SURFACES[surface].friction(SURFACES[surface].slip_target) < 0.8 * mu_peak:
        assert slip > 2.0 * SURFACES[surface].slip_target
