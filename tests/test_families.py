"""Scenario families (plant_sim.family): deterministic from the seed, every drawn value in
its range, the 95 %-of-peak slip target, complete scenario files that load back equal and
run alone with ``abs-hil sim FILE``; the two shipped families found by name and disjoint;
bad specs refused with one line naming the key."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from abs_common.errors import ConfigError
from abs_common.params import NOMINAL, SURFACES, SYMBOL_TO_FIELD, magic_formula
from plant_sim.family import (D1_PEAK_FRACTION_MAX, D2_PEAK_FRACTION_MAX, SLIP_TARGET_FRACTION, FamilySpec, Range,
                              d1_reference, d2_reference, draw_scenario, draw_scenarios, family_from_dict,
                              load_family, pacejka_surface, resolve_family, shipped_families, spec_hash,
                              write_family)
from plant_sim.scenario import load_scenario

GRID = np.linspace(0.0, 1.0, 200_001)          # λ in steps of 5e-6
DRAWS = 150


def spec_data(name: str = "tuning") -> dict:
    with open(resolve_family(name), "rb") as fh:
        return tomllib.load(fh)


@pytest.fixture(scope="module", params=["tuning", "evaluation"])
def family(request) -> tuple[FamilySpec, list]:
    spec = load_family(request.param)
    return spec, draw_scenarios(spec, DRAWS)


def test_the_shipped_families_are_found_by_name():
    assert set(shipped_families()) == {"tuning", "evaluation"}
    for name in ("tuning", "evaluation"):
        spec = load_family(name)
        assert spec.name == name and Path(spec.source).name == f"{name}.toml"
    with pytest.raises(ConfigError, match="evaluation, tuning or an existing family spec"):
        load_family("no-such-family")


def test_a_scenario_depends_on_the_seed_and_its_index_only():
    spec = load_family("evaluation")
    again = load_family("evaluation")
    assert draw_scenarios(spec, 6) == draw_scenarios(again, 6)
    assert draw_scenarios(spec, 3, start=3) == draw_scenarios(spec, 6)[3:]
    assert draw_scenario(spec, 4) == draw_scenarios(spec, 10)[4]
    other = family_from_dict({**spec_data("evaluation"), "seed": 1})
    assert all(a.plant != b.plant for a, b in zip(draw_scenarios(spec, 5), draw_scenarios(other, 5), strict=True))
    assert len({s.plant for s in draw_scenarios(spec, 20)}) == 20


def test_the_two_families_are_disjoint_and_evaluation_reaches_beyond_tuning():
    tuning, evaluation = load_family("tuning"), load_family("evaluation")
    assert tuning.seed != evaluation.seed and tuning.digest != evaluation.digest
    ranges = ("vehicle_speed", "peak_friction", "peak_slip", "shape", "curvature", "segment", "delay_mean",
              "delay_amplitude_fraction", "delay_frequency")
    for name in ranges:
        wide, narrow = getattr(evaluation, name), getattr(tuning, name)
        assert wide.contains(narrow) and wide != narrow, name
    for d in ("d1", "d2"):
        wide, narrow = getattr(evaluation, d), getattr(tuning, d)
        assert wide.peak_fraction.contains(narrow.peak_fraction) and wide.peak_fraction != narrow.peak_fraction
    assert all(m_eval > m_tune for (_, m_eval), (_, m_tune) in zip(evaluation.mismatch, tuning.mismatch,
                                                                    strict=True))
    assert evaluation.peak_friction == Range(0.1, 1.1) and evaluation.peak_slip == Range(0.05, 0.35)
    plants = {s.plant for s in draw_scenarios(tuning, 50)}
    assert not plants & {s.plant for s in draw_scenarios(evaluation, 50)}


def inside(value: float, within: Range, tol: float = 1e-12) -> bool:
    return within.low - tol <= value <= within.high + tol


def test_every_drawn_value_lies_in_its_range(family):
    spec, scenarios = family
    counts = set()
    for scenario in scenarios:
        pc = scenario.plant
        assert inside(pc.initial_vehicle_speed, spec.vehicle_speed) and pc.initial_wheel_speed is None
        assert spec.surface_count.low <= len(pc.surfaces) <= spec.surface_count.high
        counts.add(len(pc.surfaces))
        for before, after in zip(pc.surfaces, pc.surfaces[1:], strict=False):
            assert inside(after.at - before.at, spec.segment, 2e-3)
        for change in pc.surfaces:
            s = change.surface
            mu = magic_formula(GRID, s.B, s.C, s.D, s.E, xp=np)
            peak = int(np.argmax(mu))
            assert inside(float(mu[peak]), spec.peak_friction, 1e-9)
            assert inside(float(GRID[peak]), spec.peak_slip, 1e-5)
            assert inside(s.C, spec.shape) and inside(s.E, spec.curvature) and 0.0 < s.B <= 100.0
            assert mu.min() >= 0.0 and mu[-1] >= spec.sliding_friction_min * mu[peak] - 1e-12
        largest = max(c.surface.D for c in pc.surfaces)
        for sines, sine_spec, reference, bound in ((pc.d1, spec.d1, d1_reference(largest), D1_PEAK_FRACTION_MAX),
                                                   (pc.d2, spec.d2, d2_reference(), D2_PEAK_FRACTION_MAX)):
            assert sine_spec.sines.low <= len(sines) <= sine_spec.sines.high
            total = sum(abs(x.amplitude) for x in sines)
            assert total <= sine_spec.peak_fraction.high * reference <= bound * reference
            assert all(inside(x.frequency, sine_spec.frequency) and 0.0 <= x.phase <= 2 * math.pi for x in sines)
        assert inside(pc.delay.mean, spec.delay_mean)
        assert 0.0 <= pc.delay.amplitude <= spec.delay_amplitude_fraction.high * pc.delay.mean + 1e-12
        assert inside(pc.delay.frequency, spec.delay_frequency)
        for symbol, spread in spec.mismatch:
            name = SYMBOL_TO_FIELD[symbol]
            factor = getattr(pc.params, name) / getattr(NOMINAL, name)
            assert 1.0 - spread - 1e-9 <= factor <= 1.0 + spread + 1e-9, symbol
        assert pc.surfaces[-1].at < scenario.duration <= 600.0
        assert scenario.stop_speed == spec.stop_speed
    assert counts == set(range(spec.surface_count.low, spec.surface_count.high + 1))


def test_d2_reference_is_the_inlet_at_4_mpa():
    """The paper's own d2 (scenarios/paper.toml) has Σ|amplitude| = 10 % of it (Remark 1)."""
    paper = load_scenario("paper")
    assert sum(s.amplitude for s in paper.plant.d2) / d2_reference() == pytest.approx(0.10, abs=2e-3)


def test_the_slip_target_is_where_friction_first_reaches_95_percent_of_its_peak(family):
    _, scenarios = family
    for scenario in scenarios[:40]:
        for change in scenario.plant.surfaces:
            s = change.surface
            mu = magic_formula(GRID, s.B, s.C, s.D, s.E, xp=np)
            first = int(np.argmax(mu >= SLIP_TARGET_FRACTION * mu.max()))
            assert GRID[first - 1] < s.slip_target <= GRID[first] + 1e-12
            assert s.friction(s.slip_target) == pytest.approx(SLIP_TARGET_FRACTION * s.D, rel=1e-9)


@pytest.mark.parametrize("name", ["dry", "wet", "snow"])
def test_the_family_by_its_peak_gives_back_table_3(name):
    """B found from the peak slip of a Table 3 curve is that curve's B."""
    table = SURFACES[name]
    mu = magic_formula(GRID, table.B, table.C, table.D, table.E, xp=np)
    peak_slip = float(GRID[int(np.argmax(mu))])
    drawn = pacejka_surface("x", table.D, peak_slip, table.C, table.E)
    assert drawn is not None and drawn.B == pytest.approx(table.B, rel=1e-4)


def test_unphysical_curves_are_not_drawn():
    assert pacejka_surface("x", 0.8, 0.1, 1.0, 1.0) is None          # C ≤ 1: no peak
    assert pacejka_surface("x", 0.8, 0.1, 1.5, 1.0) is None          # E = 1 needs C > 1.565 for a peak
    assert pacejka_surface("x", 0.8, 0.01, 2.0, 0.5) is None         # B > 100
    assert pacejka_surface("x", 0.8, 0.05, 2.4, 0.3, 0.4) is None    # μ(1) < 0.4·μ_peak


def test_drawn_files_load_back_equal(tmp_path):
    spec = load_family("evaluation")
    paths = write_family(spec, 5, tmp_path)
    assert [p.name for p in paths] == [f"evaluation-{i:05d}.toml" for i in range(5)]
    for i, path in enumerate(paths):
        assert load_scenario(path) == draw_scenario(spec, i)


def test_a_drawn_file_runs_alone_with_abs_hil_sim(tmp_path):
    """The file is the whole scenario: ``abs-hil sim FILE`` gives the metrics of the drawn one."""
    from abs_hil.sim import offline_ecu, run_offline

    spec = load_family("tuning")
    index = min(range(10), key=lambda i: draw_scenario(spec, i).plant.initial_vehicle_speed)
    path = write_family(spec, index + 1, tmp_path)[index]
    out = tmp_path / "sim.json"
    done = subprocess.run([sys.executable, "-m", "abs_hil.cli", "sim", str(path), "--json", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    metrics = json.loads(out.read_text())
    scenario = draw_scenario(spec, index)
    expected = run_offline(scenario, offline_ecu(scenario, spec.dt), spec.dt).metrics
    assert metrics["vehicle_stopped"] and metrics["slip_mae"] == expected.slip_mae
    assert metrics["stop_distance_m"] == expected.stop_distance_m


def test_the_spec_hash_follows_the_values_not_the_layout():
    data = spec_data("tuning")
    text = resolve_family("tuning").read_text()
    relaid = tomllib.loads("# another comment\n" + text.replace("# m/s", "# metres a second"))
    assert spec_hash(relaid) == spec_hash(data) == load_family("tuning").digest
    assert spec_hash({**data, "seed": data["seed"] + 1}) != spec_hash(data)


@pytest.mark.parametrize("change, key, fragment", [
    ({"surfaces": {"peak_friction": [0.05, 1.0]}}, "surfaces.peak_friction[0]", "[0.1, 1.1]"),
    ({"surfaces": {"peak_slip": [0.05, 0.5]}}, "surfaces.peak_slip[1]", "[0.05, 0.35]"),
    ({"surfaces": {"peak_slip": [0.3, 0.1]}}, "surfaces.peak_slip", "low ≤ high"),
    ({"surfaces": {"count": [0, 4]}}, "surfaces.count", "integers"),
    ({"surfaces": {"shape": [1.1, 1.3], "curvature": [1.0, 1.0]}}, "surfaces.shape", "none does"),
    ({"disturbances": {"d2": {"peak_fraction": [0.0, 0.2]}}}, "disturbances.d2.peak_fraction[1]", "[0, 0.15]"),
    ({"disturbances": {"d1": {"peak_fraction": [0.0, 0.11]}}}, "disturbances.d1.peak_fraction[1]", "[0, 0.1]"),
    ({"road": {"grade_percent": [0.0, 31.0]}}, "road.grade_percent[1]", "[-30, 30]"),
    ({"road": {"slope": [0.0, 1.0]}}, "road.slope", "unknown key"),
    ({"sensors": {"preset": "ideal", "seed": 3}}, "sensors.seed", "the family's seed and"),
    ({"sensors": {"preset": "lidar"}}, "sensors.preset", "one of ideal, production"),
    ({"mismatch": {"k_x": 0.1}}, "mismatch.k_x", "unknown key"),
    ({"initial": {"vehicle_speed": [0.5, 30.0]}}, "initial.vehicle_speed", "above stop_speed"),
    ({"seed": -1}, "seed", "[0, 2**63)"),
    ({"colour": "red"}, "colour", "unknown key"),
])
def test_a_bad_spec_is_refused_naming_the_key(change, key, fragment):
    data = spec_data("tuning")
    for table, value in change.items():
        if isinstance(value, dict) and isinstance(data.get(table), dict):
            merged = dict(data[table])
            for k, v in value.items():
                merged[k] = {**merged[k], **v} if isinstance(v, dict) and isinstance(merged.get(k), dict) else v
            data[table] = merged
        else:
            data[table] = value
    with pytest.raises(ConfigError) as info:
        family_from_dict(data, source="spec.toml")
    message = str(info.value)
    assert message.startswith(f"spec.toml: {key}: ") and fragment in message and "\n" not in message


def test_a_production_family_gives_each_scenario_noise_of_its_own_and_a_sweep_the_same():
    """Drawn with the production preset, scenarios carry distinct sensor seeds; switching an
    ideal family's scenario to production (a sweep's --sensors) gives it the same seed."""
    from dataclasses import replace

    from plant_sim.family import draw_scenario, load_family, with_family_sensors

    ideal = load_family("evaluation")
    production = replace(ideal, sensors="production")
    drawn = [draw_scenario(production, i) for i in range(3)]
    assert all(s.sensor_preset == "production" for s in drawn)
    assert len({s.plant.sensors.seed for s in drawn}) == 3
    switched = with_family_sensors(draw_scenario(ideal, 1), "production")
    assert switched.plant.sensors == drawn[1].plant.sensors
    assert draw_scenario(ideal, 1).sensor_preset == "ideal"


def test_a_grade_range_draws_a_grade_per_scenario_and_moves_no_other_draw():
    from dataclasses import replace

    from plant_sim.family import Range, draw_scenario, load_family

    level = load_family("evaluation")
    graded = replace(level, grade_percent=Range(-3.0, 3.0))
    grades = []
    for i in range(4):
        a, b = draw_scenario(level, i), draw_scenario(graded, i)
        assert a.plant.grade_percent == 0.0 and -3.0 <= b.plant.grade_percent <= 3.0
        grades.append(b.plant.grade_percent)
        assert replace(b, plant=replace(b.plant, grade_percent=0.0)) == a
    assert len(set(grades)) == 4

