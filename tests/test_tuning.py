"""The tuning protocol (abs_hil/tuning.py): the same search space rules, objective and budget
for every controller, candidates run through the sweep engine on the tuning family."""

from __future__ import annotations

import json
import math

import pytest

from abs_common.errors import ConfigError
from abs_hil import tuning
from abs_hil.cli import main
from ecu.registry import FACTORIES, controller_params, preset_digest, presets


def test_every_controller_has_a_space_of_three_to_six_parameters_containing_its_tuned_preset():
    assert set(tuning.SPACES) == set(FACTORIES)
    for name, space in tuning.SPACES.items():
        assert 3 <= len(space) <= 6, name
        start = tuning.preset_values(name)
        for p in space:
            assert p.low < p.high and (not p.log or p.low > 0.0), (name, p.key)
            assert p.low <= start[p.key] <= p.high, (name, p.key, start[p.key])
            assert p.to_value(p.to_unit(start[p.key])) == pytest.approx(start[p.key], rel=1e-12)
        # every key is a real parameter: the preset with them all changed builds
        controller_params(name, values={p.key: p.to_value(0.3) for p in space})
        assert {"tuned", "family"} <= set(presets(name))


def test_the_objective_is_the_estimate_stop_ratio_plus_the_weighted_hint_slip_error():
    rows = [{"slip_target": "estimate", "status": "ok", "stop_ratio": 1.10, "slip_mae": 0.5, "longest_lock_s": 0.0},
            {"slip_target": "estimate", "status": "ok", "stop_ratio": None, "slip_mae": 0.5, "longest_lock_s": 0.1},
            {"slip_target": "hint", "status": "ok", "stop_ratio": 9.0, "slip_mae": 0.02, "longest_lock_s": 0.0},
            {"slip_target": "hint", "status": "error", "stop_ratio": None, "slip_mae": None}]
    out = tuning.objective(rows)
    assert out["stop_ratio_estimate"] == pytest.approx((1.10 + tuning.FAILED_RATIO) / 2)
    assert out["slip_mae_hint"] == pytest.approx((0.02 + 1.0) / 2)
    assert out["objective"] == pytest.approx(out["stop_ratio_estimate"] + tuning.SLIP_WEIGHT * out["slip_mae_hint"])
    assert out["failed"] == 2 and out["longest_lock_s"] == 0.1


def test_a_value_out_of_its_range_or_an_unknown_key_is_refused_by_name():
    with pytest.raises(ConfigError, match=r"pressure_loop\.bandwidth"):
        controller_params("smc", values={"pressure.bandwidth": -1.0})
    with pytest.raises(ConfigError, match=r"smc\.nope"):
        controller_params("smc", values={"nope": 1.0})
    with pytest.raises(ConfigError, match=r"pressure\.KEY"):
        controller_params("smc", values={"model.wheel_radius": 1.0})


def test_bad_options_are_refused_in_one_line(capsys, tmp_path):
    for extra, fragment in [(["nope"], "controllers"), (["ndo,ndo"], "each once"),
                            (["ndo", "--scenarios", "0"], "--scenarios"), (["ndo", "--budget", "3"], "--budget"),
                            (["ndo", "--sensors", "perfect"], "--sensors"),
                            (["ndo", "--time-limit", "nan"], "--time-limit")]:
        assert main(["tune", *extra, "--out", str(tmp_path / "t")]) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and fragment in lines[0], (extra, lines)


@pytest.mark.slow
def test_a_protocol_run_spends_its_budget_on_common_scenarios_and_keeps_the_best(tmp_path, capsys):
    out = tmp_path / "t"
    assert main(["tune", "pi", "--budget", "10", "--scenarios", "2", "--workers", "2", "--out", str(out)]) == 0
    result = json.loads((out / "pi" / "result.json").read_text())
    evaluations = [json.loads(line) for line in (out / "pi" / "evaluations.jsonl").read_text().splitlines()]
    # 4 stops a candidate (2 scenarios × 2 modes): two candidates fit into 10 stops, a third does not
    assert result["stops"] == 8 and len(evaluations) == 2 and result["budget"] == 10
    assert evaluations[0]["values"] == tuning.preset_values("pi")          # the first is the tuned preset
    assert result["tuned"]["objective"] == evaluations[0]["objective"]
    assert result["best"]["objective"] == min(e["objective"] for e in evaluations)
    assert all(math.isfinite(e["objective"]) and e["failed"] == 0 for e in evaluations)
    assert result["preset"].startswith("FAMILY = replace(TUNED, proportional=")
    assert result["seed"] == 20260113 and result["family"] == "tuning" and result["sensors"] == "ideal"
    assert all((e["scenarios"], e["sensors"]) == (2, "ideal") for e in evaluations)
    capsys.readouterr()

    # the same protocol again: refused without --resume, replayed with it (nothing run again)
    args = ["tune", "pi", "--budget", "10", "--scenarios", "2", "--workers", "1", "--out", str(out)]
    assert main(args) == 2
    assert "give --resume" in capsys.readouterr().err
    assert main([*args, "--resume"]) == 0
    again = [json.loads(line) for line in (out / "pi" / "evaluations.jsonl").read_text().splitlines()]
    assert [e["objective"] for e in again] == [e["objective"] for e in evaluations]
    assert all(e.get("replayed") for e in again)
    kept = out / "pi" / "evaluations.before-resume-1.jsonl"      # the earlier log, never lost
    assert [json.loads(line)["objective"] for line in kept.read_text().splitlines()] == \
        [e["objective"] for e in evaluations]
    # another protocol (sensors, scenarios) is refused in one line before any work
    for extra in (["--sensors", "production"], ["--scenarios", "1", "--budget", "10"], ["--time-limit", "60"]):
        capsys.readouterr()
        assert main([*args, "--resume", *extra]) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and "--resume" in lines[0] and "another --out" in lines[0], lines


def test_resume_reads_only_records_of_the_same_protocol_and_drops_a_torn_last_line(tmp_path):
    context = {"spec_hash": "h", "time_limit_s": 300.0}
    expected = tuning.protocol(context, 20, "ideal", "ndo")
    assert expected["base_digest"] == preset_digest("ndo", "tuned") != tuning.protocol(context, 20, "ideal",
                                                                                        "smc")["base_digest"]
    log = tmp_path / "evaluations.jsonl"
    record = {"candidate": 0, "values": {"k1": 110.0}, "objective": 1.08, **expected}
    log.write_text(json.dumps(record) + "\n" + json.dumps(record)[:30])
    assert tuning.earlier_records(log, expected) == [record]
    log.write_text(json.dumps({**record, "base_digest": "0000"}) + "\n")     # the tuned preset changed since
    with pytest.raises(ConfigError, match="--resume"):
        tuning.earlier_records(log, expected)
    log.write_text(json.dumps(record)[:30] + "\n" + json.dumps(record) + "\n")
    with pytest.raises(ConfigError, match=r"evaluations\.jsonl:1"):
        tuning.earlier_records(log, expected)


# --------------------------------------------------------------------------- the NDO's ablations

def _ndo_run(gains: str):
    from abs_hil.sim import offline_ecu, run_offline
    from plant_sim.scenario import load_scenario

    sc = load_scenario("jump-dry-snow")
    core = offline_ecu(sc, gains=gains)
    result = run_offline(sc, core)
    return core.controller, result


@pytest.mark.parametrize("gains, column", [("family-no-rbf", "theta_norm"), ("family-no-ndo1", "d1_estimate"),
                                           ("family-no-ndo2", "d2_estimate")])
def test_each_ablation_removes_its_part_and_nothing_else(gains, column):
    from ecu.ndo import ABLATIONS, PRESETS

    _, full = _ndo_run("family")
    _, ablated = _ndo_run(gains)
    assert full.trace[column].std() > 0.0                       # the part is at work in the full controller
    assert (ablated.trace[column] == 0.0).all()                 # and gone in the ablation
    changed = set(ABLATIONS[gains.removeprefix("family-")])
    same = [f for f in PRESETS["family"].__dataclass_fields__ if f not in changed]
    assert all(getattr(PRESETS[gains], f) == getattr(PRESETS["family"], f) for f in same)


def test_without_the_delay_compensator_its_correction_stays_zero():
    controller, result = _ndo_run("family-no-delay-comp")
    assert controller.compensator == 0.0
    # z1 = x1 − ω_opt exactly: the trace's z1 is the wheel speed minus its target
    assert (result.trace["z1"] == result.trace["wheel_speed"] - result.trace["wheel_speed_target"]).all()
    full, _ = _ndo_run("family")
    assert full.compensator != 0.0
