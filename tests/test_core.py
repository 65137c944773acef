"""The ECU's pure core: the stop-speed rule, the slip target it chooses, and the fall
back to its own estimate when the bench's hint is lost (issue 17, item 3)."""

from __future__ import annotations

import numpy as np
import pytest

from abs_common.frames import SensorReading, SlipTargetHint
from abs_common.params import SURFACES
from abs_common.wire import AbsMode
from abs_hil.sim import offline_ecu
from plant_sim.scenario import load_scenario
from plant_sim.settings import build_plant


def _drive(core, scenario, *, lost: tuple[float, float] | None, steps: int = 3500, dt: float = 1e-3):
    """The plant and the core in a loop, the hint fresh except in ``lost``; returns the
    per-step target the controller was given and the pressure command ᾱ1."""
    plant = build_plant(scenario)
    core.reset()
    reading = plant.reading()
    targets, commands = [], []
    for k in range(steps):
        t = k * dt
        surface = plant.surface
        fresh = lost is None or not lost[0] <= t < lost[1]
        if fresh:
            core.hint(SlipTargetHint(surface.slip_target, surface.code))
        command = core.step(reading, dt, hint_fresh=fresh)
        targets.append(core.target_used)
        commands.append(core.diagnostics().pressure_command)
        reading = plant.step(command, dt)
    return np.array(targets), np.array(commands)


def test_below_the_stop_speed_the_core_is_passive():
    core = offline_ecu(load_scenario("paper"))
    command = core.step(SensorReading(2.0, 1e6, 0.5), 1e-3)
    assert (command.inlet_duty, command.outlet_duty, command.mode) == (1.0, 0.0, AbsMode.PASSIVE)


def test_a_lost_hint_falls_back_to_the_warm_estimate_and_back_without_a_step():
    """Snow from 0 s, dry from 2 s: the hint lost 1.0–1.5 s (on snow). The target moves to the
    estimate and back at no more than switch_rate per second; elsewhere it is the hint."""
    scenario = load_scenario("paper")
    core = offline_ecu(scenario)
    targets, _ = _drive(core, scenario, lost=(1.0, 1.5))
    assert core.fallbacks == 1
    steps = np.abs(np.diff(targets))
    limit = core.switch_rate * 1e-3 + 1e-12
    surface_change = 2000                                         # the hint's own step (snow → dry) at 2 s
    around = np.r_[990:1700]
    assert steps[around].max() <= limit                           # no step at either switch
    assert steps[around].max() > 0.5 * limit                      # the target did move to the estimate
    assert np.all(targets[1200:1500] != SURFACES["snow"].slip_target)   # on the estimate while lost
    assert np.all(targets[1800:surface_change] == SURFACES["snow"].slip_target)  # back on the hint
    assert steps[surface_change - 1] > limit                      # a change of surface is the hint's, not ours


def test_with_a_fresh_hint_the_background_estimate_changes_nothing():
    scenario = load_scenario("paper")
    with_estimator = offline_ecu(scenario)
    plain = type(with_estimator)(with_estimator.controller.__class__(with_estimator.controller.params),
                                 stop_speed=scenario.stop_speed)
    a, _ = _drive(with_estimator, scenario, lost=None, steps=1500)
    b, _ = _drive(plain, scenario, lost=None, steps=1500)
    assert a.tolist() == b.tolist() and with_estimator.fallbacks == 0


@pytest.mark.parametrize("rate", [0.0, -1.0])
def test_switch_rate_must_be_positive(rate):
    from abs_common.errors import ConfigError
    from ecu.core import EcuCore
    from ecu.registry import make_controller

    with pytest.raises(ConfigError):
        EcuCore(make_controller("ndo"), switch_rate=rate)


@pytest.mark.parametrize("sensors", ["ideal", "production"])
def test_the_lean_trace_gives_the_same_metrics_bit_for_bit(sensors):
    """``run_offline(record="metrics")`` (sweeps, sim without --csv/--plot) records a few
    columns only; the metrics and the speed-error figures must be the full run's bits."""
    from abs_hil.sim import run_offline

    scenario = load_scenario("tests/data/short.toml").with_sensors(sensors)
    full = run_offline(scenario, offline_ecu(scenario), record="full")
    lean = run_offline(scenario, offline_ecu(scenario), record="metrics")
    a, b = full.metrics.as_dict(), lean.metrics.as_dict()
    for key in a:
        if key not in ("wall_time_s", "realtime_factor"):
            assert repr(a[key]) == repr(b[key]), key
    assert repr(full.extra) == repr(lean.extra)
    for name in lean.trace.columns:
        assert full.trace[name].tobytes() == lean.trace[name].tobytes(), name


# -- an ECU started (or restarted) during a stop, production sensors --------------------------

def _short_production():
    return load_scenario("tests/data/short.toml").with_sensors("production")


def test_an_ecu_restarted_on_a_locked_wheel_probes_and_resumes_control():
    """The ECU killed for 0.1 s on snow (the plant's valves de-energised: the wheel locks),
    then a new one (``reset``) started during the stop: it has no lead-in and the locked
    wheel says v̂ = 0. It probes at once, below the stop speed, anchors v̂ near the truth
    and hands over to the controller: the wheel is locked no longer."""
    from abs_common.frames import BASE_BRAKING
    from abs_hil.metrics import LOCK_SLIP, LOCK_SPEED

    scenario = _short_production()
    core = offline_ecu(scenario)
    plant = build_plant(scenario)
    core.reset()
    reading = plant.reading()
    kill, restart, dt = 0.1, 0.2, 1e-3
    rows = []            # after the restart: (t, v, slip, v̂, command, override is None, anchors)
    lock_at_restart = None
    for _ in range(scenario.max_steps(dt)):
        t = plant.time
        if kill <= t < restart:
            command = BASE_BRAKING
        else:
            if lock_at_restart is None and t >= restart:
                lock_at_restart = plant.truth().slip
                core.reset()                                    # the new ECU
            command = core.step(reading, dt)
            if t >= restart:
                truth = plant.truth()
                pipeline = core.pipeline
                rows.append((t, truth.vehicle_speed, truth.slip, core.measured.vehicle_speed, command,
                             pipeline.override is None, pipeline.releases.anchored))
        reading = plant.step(command, dt)
    assert lock_at_restart is not None and lock_at_restart > 0.99          # locked when the ECU starts
    dumps = [k for k, r in enumerate(rows) if r[4].outlet_duty == 1.0]
    assert dumps, "the restarted ECU never released the locked wheel"
    first = dumps[0]
    anchored = next(k for k, r in enumerate(rows) if r[6] > 0)
    assert rows[first][0] - restart < 0.01                                 # the probe comes at once,
    assert rows[first][3] < scenario.stop_speed                            # while v̂ says standstill,
    probe = rows[first:anchored]
    assert all(r[4].outlet_duty == 1.0 and r[4].mode is AbsMode.ACTIVE for r in probe)    # and dumps
    after = rows[anchored:]
    assert len(after) > 100
    errors = np.array([abs(r[3] - r[1]) / r[1] for r in after])
    assert errors.max() < 0.02                                              # v̂ found
    assert all(r[5] and r[4].mode is AbsMode.ACTIVE for r in after)        # the controller's commands
    locked = np.array([r[2] > LOCK_SLIP and r[1] > LOCK_SPEED for r in rows])
    assert locked.sum() * dt < 0.2 and not locked[-300:].any()


STANDSTILL_GRADES = (0.0, 15.0, -15.0)


@pytest.mark.parametrize("case", [*(f"standing on {g:+.0f} %" for g in STANDSTILL_GRADES), "sliding", "rolling"])
def test_an_ecu_started_with_the_brake_on_probes_only_when_the_vehicle_evidently_moves(case):
    """Generated frames (1 s, the brake held at 4 MPa, the sensors' offset, bias and noise):
    a car standing on a level road or on a 15 % grade either way (the wheel still, the
    accelerometer at g·sin θ + bias) keeps its brake: PASSIVE, never a release. A car sliding
    on a locked wheel (2.8 m/s², snow) or with its wheel turning at 6 m/s is evidently moving:
    the ECU probes at once."""
    from test_estimation_signals import AGE_LIMIT, Frame, edge_frames, edge_times, tooth_pattern

    rng = np.random.default_rng(3)
    n, dt, bias = 1000, 1e-3, 0.1
    if case.startswith("standing"):
        grade = float(case.split()[2]) / 100.0
        accel = 9.81 * grade / np.sqrt(1.0 + grade * grade) + bias
    else:
        accel = (-2.8 if case == "sliding" else 0.0) + bias
    if case == "rolling":
        edges = edge_frames(edge_times(lambda tt: np.full_like(tt, 20.0), n * dt, tooth_pattern()), dt, n)
        counts, ages = edges.count, edges.age
    else:
        counts, ages = np.full(n, 17), np.full(n, AGE_LIMIT)
    pressure = 4e6 + 30e3 + 20e3 * rng.standard_normal(n)
    accels = accel + 0.05 * rng.standard_normal(n)
    core = offline_ecu(_short_production())
    commands = [core.step(Frame(int(c), float(a), float(p), float(m)), dt)
                for c, a, p, m in zip(counts, ages, pressure, accels, strict=True)]
    releases = core.pipeline.releases
    assert core.pipeline.braking                                            # the brake was recognised
    if case.startswith("standing"):
        assert releases.count == 0 and all(c.outlet_duty == 0.0 for c in commands)
        assert all(c.mode is AbsMode.PASSIVE for c in commands)
    else:
        first = next(k for k, c in enumerate(commands) if c.outlet_duty == 1.0)
        # At once: the brake is recognised on the fifth frame; a wheel at 20 rad/s gives its
        # speed at its second edge, 13 ms (an edge every 6.5 ms).
        assert first < (6 if case == "sliding" else 20) and releases.count >= 1
        assert commands[first].mode is AbsMode.ACTIVE
