"""Scenario files: the shipped ones load, and every kind of mistake names the key."""

from __future__ import annotations

import math
import textwrap
from pathlib import Path

import pytest

from abs_common.errors import ConfigError
from abs_common.params import SURFACES
from plant_sim.scenario import builtin_scenarios, load_scenario, scenario_from_dict

MINIMAL = {"initial": {"vehicle_speed": 30.0}, "surfaces": [{"at": 0.0, "name": "dry"}]}


def test_paper_scenario_is_the_papers():
    sc = load_scenario("paper")
    assert sc.plant.initial_wheel_speed == 134.2
    assert sc.plant.initial_vehicle_speed == pytest.approx(0.3 * 134.2)
    assert [(c.at, c.surface.name) for c in sc.plant.surfaces] == [(0.0, "snow"), (2.0, "dry"), (4.0, "wet")]
    d1 = sc.plant.d1[0]
    assert (d1.amplitude, d1.frequency) == (10.0, 3.0)        # 10·sin(6πt)
    peak = sum(abs(s.amplitude) for s in sc.plant.d2)
    assert peak == pytest.approx(2.6809e7, rel=1e-4)           # 10 % of g2 at 4 MPa
    assert sc.plant.delay.at(math.pi) == pytest.approx(0.02 + 0.005 * math.sin(0.5 * math.pi))


@pytest.mark.parametrize("name", sorted(builtin_scenarios()))
def test_every_shipped_scenario_loads(name):
    assert load_scenario(name).name


def test_mismatch_scenarios_change_only_the_plant():
    plus = load_scenario("paper-mismatch-plus").plant.params
    assert plus.brake_gain == pytest.approx(3.3e-4) and plus.chamber_compliance == pytest.approx(3.06e-13)


def test_custom_surface_needs_all_coefficients_and_known_ones_can_be_overridden():
    sc = scenario_from_dict({**MINIMAL, "surfaces": [
        {"at": 0.0, "name": "gravel", "B": 8.0, "C": 1.5, "D": 0.6, "E": 0.5, "slip_target": 0.2},
        {"at": 1.0, "name": "dry", "slip_target": 0.12}]})
    gravel, dry = (c.surface for c in sc.plant.surfaces)
    assert gravel.code == 5 and dry.slip_target == 0.12 and dry.B == SURFACES["dry"].B
    with pytest.raises(ConfigError, match=r"surfaces\[0\]\.name.*missing C, D, E, slip_target"):
        scenario_from_dict({**MINIMAL, "surfaces": [{"at": 0.0, "name": "gravel", "B": 8.0}]})


@pytest.mark.parametrize("change, key, expected", [
    ({"stop_speed": -1}, "stop_speed", "a number in (0, 50]"),
    ({"duration": "long"}, "duration", "a number"),
    ({"colour": "red"}, "colour", "unknown key"),
    ({"initial": {}}, "initial.vehicle_speed", "required"),
    ({"initial": {"vehicle_speed": 30.0, "wheel_speed": -3}}, "initial.wheel_speed", "[0, 1000]"),
    ({"surfaces": []}, "surfaces", "non-empty"),
    ({"surfaces": [{"at": 1.0, "name": "dry"}]}, "surfaces[0].at", "0 (the first surface"),
    ({"surfaces": [{"at": 0.0, "name": "dry"}, {"at": 0.0, "name": "wet"}]}, "surfaces[1].at", "a time after"),
    ({"surfaces": [{"at": 0.0, "name": "lava"}]}, "surfaces[0].name", "snow, wet, dry, ice"),
    ({"surfaces": [{"at": 0.0, "name": "dry", "D": 7}]}, "surfaces[0].D", "(0, 2]"),
    ({"disturbances": {"d1": [{"frequency": 3.0}]}}, "disturbances.d1[0].amplitude", "required"),
    ({"disturbances": {"d3": []}}, "disturbances.d3", "unknown key"),
    ({"delay": {"mean": 0.01, "amplitude": 0.02}}, "delay.amplitude", "[0, 0.01]"),
    ({"plant": {"k_q": 1.0}}, "plant.k_q", "one of"),
    ({"plant": {"k_p": -1.0}}, "plant.k_p", "(0, 0.1]"),
])
def test_bad_values_name_the_file_the_key_and_what_was_expected(tmp_path, change, key, expected):
    import tomli_w

    path = tmp_path / "bad.toml"
    path.write_bytes(tomli_w.dumps({**MINIMAL, **change}).encode())
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {key}: expected"), message
    assert expected in message, message


def test_not_toml_and_missing_file(tmp_path):
    bad = tmp_path / "broken.toml"
    bad.write_text("name = 'x\n")
    with pytest.raises(ConfigError, match=r"broken\.toml: \(file\): expected valid TOML"):
        load_scenario(bad)
    with pytest.raises(ConfigError, match="scenario: expected an existing TOML file or one of"):
        load_scenario(tmp_path / "nope.toml")


def test_schema_documented_in_the_module_is_a_valid_scenario():
    import plant_sim.scenario as module
    import tomllib

    doc = module.__doc__.split("::", 1)[1]
    text = textwrap.dedent("\n".join(line for line in doc.splitlines()
                                     if not line.strip().startswith("# B =") and "custom surfaces" not in line))
    sc = scenario_from_dict(tomllib.loads(text))
    assert sc.name == "paper" and sc.plant.params.brake_gain == 3.3e-4
