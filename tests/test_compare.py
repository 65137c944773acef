"""``abs-hil compare`` with equal information: every controller gets what the ECU receives
unless ``--oracle`` adds the known-friction variants, labelled in every table and JSON row."""

from __future__ import annotations

import pytest

from abs_hil import acceptance as acc
from abs_hil.cli import main


def _jump():
    """Wet → snow at 15 m/s: a surface change the oracle sees at once by the hint's code."""
    from plant_sim.scenario import load_scenario

    return load_scenario("jump-dry-snow")


def test_oracle_rows_are_separate_labelled_and_differ_from_the_equal_information_rows():
    from abs_hil.compare import compare, markdown

    comp = compare([_jump()], ["ndo", "smc"], ["hint"], acceptance=False, oracle=True)
    rows = comp.as_dict()["results"]
    seen = {(r["controller"], r["information"]): r for r in rows}
    # the NDO uses no surface knowledge: no oracle row for it
    assert set(seen) == {("ndo", "ecu"), ("smc", "ecu"), ("smc", "oracle")}
    ecu, oracle = seen[("smc", "ecu")], seen[("smc", "oracle")]
    assert ecu["slip_mae"] != oracle["slip_mae"]
    assert all(r["gains"] == "tuned" for r in rows)
    text = markdown(comp)
    assert "| jump-dry-snow | smc (oracle) | hint |" in text and "| jump-dry-snow | smc | hint |" in text


def test_by_default_no_controller_uses_the_surface_and_a_hint_code_changes_nothing():
    """With information = ecu, a baseline's stop is the same whether the hint names the surface
    (snow, code 1) or not (the same coefficients as a scenario's own surface, coded CUSTOM)."""
    from dataclasses import replace

    from abs_common.params import SURFACES
    from abs_common.wire import SurfaceCode
    from abs_hil.sim import offline_ecu, run_offline
    from ecu.registry import make_controller

    coded_scenario = acc.single_surface_scenario("snow", initial_speed=10.0, name="snow-10")
    own = replace(SURFACES["snow"], name="my-snow", code=SurfaceCode.CUSTOM)
    uncoded_scenario = acc.single_surface_scenario(own, initial_speed=10.0, name="snow-10")
    codes = {int(c) for c in run_offline(uncoded_scenario, offline_ecu(uncoded_scenario)).trace["surface_code"]}
    assert codes == {int(SurfaceCode.CUSTOM)}
    for name in ("smc", "pi", "lqr"):
        coded = run_offline(coded_scenario, offline_ecu(coded_scenario, controller=name)).metrics
        uncoded = run_offline(uncoded_scenario, offline_ecu(uncoded_scenario, controller=name)).metrics
        assert coded.slip_mae == uncoded.slip_mae and coded.stop_distance_m == uncoded.stop_distance_m, name
        oracle = run_offline(coded_scenario, offline_ecu(coded_scenario, controller=name, information="oracle"))
        assert oracle.metrics.slip_mae != coded.slip_mae, name
        assert make_controller(name, information="oracle").known_friction
        assert not make_controller(name).known_friction


def test_compare_refuses_oracle_over_the_bus_in_one_line(capsys):
    assert main(["compare", "paper", "--oracle", "--transport", "virtual", "--no-acceptance", "--quiet"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "--oracle" in lines[0] and "offline" in lines[0]


def test_compare_takes_a_preset_per_controller_and_names_it():
    from abs_hil.compare import compare, markdown

    comp = compare([acc.single_surface_scenario("wet", initial_speed=6.0, name="tiny")], ["ndo:paper", "ndo"],
                   ["hint"], acceptance=False)
    rows = comp.as_dict()["results"]
    assert [(r["controller"], r["gains"]) for r in rows] == [("ndo", "paper"), ("ndo", "tuned")]
    assert rows[0]["slip_mae"] != rows[1]["slip_mae"]
    assert "| tiny | ndo:paper | hint |" in markdown(comp)
    with pytest.raises(Exception, match="gains"):
        compare([acc.single_surface_scenario("wet", initial_speed=6.0)], ["smc:paper"], ["hint"], acceptance=False)


@pytest.mark.slow
def test_compare_with_production_sensors_runs_the_acceptance_stops_with_them():
    """--sensors production reaches the adhesion stops and the jump tests, not only the named scenarios."""
    from abs_hil.compare import compare, offline_runner

    seen = []

    def runner(scenario, controller, mode, dt, information="ecu"):
        seen.append((scenario.name, scenario.sensor_preset))
        return offline_runner(scenario, controller, mode, dt, information=information)

    sc = acc.single_surface_scenario("wet", initial_speed=6.0, name="tiny").with_sensors("production")
    compare([sc], ["ndo"], ["estimate"], runner=runner, sensors="production")
    assert len(seen) > 1 + len(acc.ADHESION_SURFACES)
    assert {preset for _, preset in seen} == {"production"}
