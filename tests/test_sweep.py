"""``abs-hil sweep`` on real Dask clusters: an embedded LocalCluster of two worker processes
(one per module, shared), and a scheduler and two workers started as separate processes
(``python -m dask scheduler`` / ``python -m dask worker``, as the README's ``dask scheduler``
and ``dask worker``). Every cell becomes a row: a cell that raises, a cell over its time
limit and a SIGKILLed worker each end as rows, never a lost sweep; an interrupted sweep
keeps its rows and ``--resume`` skips them and refuses rows of another spec.
Statistics (summary) and the rows files are checked against plain numpy on the rows."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from abs_common.errors import ConfigError
from abs_hil.cli import main
from abs_hil.sweep import rows as rowfile
from abs_hil.sweep.cells import ROW_COLUMNS, Cell
from abs_hil.sweep.runner import open_client, run_cells, warm_up
from ecu.registry import preset_digest
from abs_hil.sweep.summary import BOOTSTRAP_RESAMPLES, bootstrap_mean, describe, paired_difference, summarise
from plant_sim.family import load_family, write_family
from plant_sim.scenario import resolve

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
CONTEXT = {"dt": 1e-3, "time_limit_s": 60.0, "family": "test", "spec_hash": "test", "seed": 0,
           "project_version": "test", "project_commit": "test"}


def sweep_cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "abs_hil.cli", "sweep", *args], capture_output=True, text=True,
                          timeout=timeout, env=ENV, cwd=ROOT)


def alive(pid: int) -> bool:
    """The process runs (a zombie waiting for its reaper does not)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def wait_for(condition, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout:g} s: {what}")
        time.sleep(0.05)


@pytest.fixture(scope="module")
def client():
    """An embedded LocalCluster of two single-threaded worker processes (open_client's default path)."""
    with open_client(None, 2) as c:
        warm_up(c)
        yield c


@pytest.fixture(scope="module")
def texts(tmp_path_factory) -> dict[str, str]:
    folder = tmp_path_factory.mktemp("family")
    paths = write_family(load_family("evaluation"), 6, folder)
    out = {p.name: p.read_text() for p in paths}
    out["paper.toml"] = resolve("paper").read_text()
    return out


# --------------------------------------------------------------------------- the command

@pytest.mark.slow
def test_a_small_sweep_returns_every_row_with_its_metrics_and_provenance(client, tmp_path):
    out = tmp_path / "out"
    done = sweep_cli("evaluation", "--count", "3", "--controllers", "ndo,rule", "--slip-target", "hint,estimate",
                     "--scheduler", client.scheduler.address, "--workers", "2", "--out", str(out),
                     "--json", str(tmp_path / "s.json"), "--plot", str(tmp_path / "s.png"))
    assert done.returncode == 0, done.stderr
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary == json.loads((out / "summary.json").read_text())
    runs = summary["runs"]
    assert len(runs) == 12 and summary["failed"] == 0 and summary["workers"] == 2
    assert {(r["scenario_file"], r["controller"], r["slip_target"]) for r in runs} == {
        (f"evaluation-{i:05d}.toml", c, m) for i in range(3) for c in ("ndo", "rule") for m in ("hint", "estimate")}
    assert summary["stops_per_second"] == pytest.approx(summary["rows_computed"] / summary["wall_time_s"])
    spec = load_family("evaluation")
    for r in runs:
        assert r["status"] == "ok" and r["error"] is None and r["sensors"] == "ideal" and r["information"] == "ecu"
        assert r["stop_ratio"] == r["stop_distance_m"] / r["ideal_stop_distance_m"] and r["stop_ratio"] > 1.0
        assert r["spec_hash"] == spec.digest and r["family"] == "evaluation" and r["seed"] == spec.seed
        assert r["project_version"] and r["project_commit"] and r["worker"].startswith("tcp://")
        assert (out / "scenarios" / r["scenario_file"]).is_file()
    table = rowfile.read_table(out / "rows.parquet")
    assert len(table) == 12 and list(table[0]) == list(ROW_COLUMNS)
    assert sorted(map(rowfile.row_key, table)) == sorted(map(rowfile.row_key, runs))
    assert (tmp_path / "s.png").stat().st_size > 10_000

    cells = {(c["controller"], c["slip_target"]): c for c in summary["summary"]}
    assert set(cells) == {(c, m) for c in ("ndo", "rule") for m in ("hint", "estimate")}
    for (controller, mode), cell in cells.items():
        assert cell["sensors"] == "ideal" and cell["information"] == "ecu" and cell["n"] == 3
        mine = [r for r in runs if r["controller"] == controller and r["slip_target"] == mode]
        for metric in ("slip_mae", "stop_ratio", "longest_lock_s"):
            values = np.array([r[metric] for r in mine])
            stats = cell[metric]
            assert stats["mean"] == pytest.approx(values.mean()) and stats["median"] == pytest.approx(np.median(values))
            assert stats["p5"] == pytest.approx(np.percentile(values, 5))
            assert stats["p95"] == pytest.approx(np.percentile(values, 95)) and stats["worst"] == values.max()
        ndo = {r["scenario_file"]: r["stop_ratio"] for r in runs
               if r["controller"] == "ndo" and r["slip_target"] == mode}
        paired = cell["paired_vs_ndo"]
        difference = np.mean([r["stop_ratio"] - ndo[r["scenario_file"]] for r in mine])
        assert paired["mean_difference"] == pytest.approx(difference) and paired["n"] == 3
        assert paired["ci95_low"] <= paired["mean_difference"] <= paired["ci95_high"]


def test_bad_options_are_refused_in_one_line_before_any_work(capsys, tmp_path):
    cases = [
        (["--controllers", "ndo,foo"], "--controllers: expected comma-separated controllers from ndo, rule"),
        (["--controllers", "smc:paper"], "smc:paper: a preset of smc: tuned, family"),
        (["--controllers", "ndo,ndo:tuned"], "each once"),
        (["--gains", "nope"], "--gains: expected a preset name"),
        (["--slip-target", "hint,hint"], "--slip-target"),
        (["--sensors", "ideal,lidar"], "--sensors: expected comma-separated names from ideal, production"),
        (["--count", "0"], "--count: expected an integer in [1, 100000]"),
        (["--workers", "0"], "--workers"),
        (["--time-limit", "0"], "--time-limit"),
        (["--plot", str(tmp_path / "x.gif")], "--plot: expected a file ending in .png"),
    ]
    for extra, fragment in cases:
        assert main(["sweep", "evaluation", "--out", str(tmp_path / "o"), *extra]) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and fragment in lines[0], (extra, lines)
    assert main(["sweep", "no-such-family"]) == 2
    assert "evaluation, tuning or an existing family spec" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


# --------------------------------------------------------------------------- failures become rows

def test_a_cell_that_raises_is_a_row_with_its_error(client, texts):
    first = "evaluation-00000.toml"
    cells = [Cell(first, "no-such-controller", "hint", "ideal"), Cell(first, "ndo", "hint", "ideal"),
             Cell("broken.toml", "ndo", "hint", "ideal")]
    result = run_cells(client, cells, {**texts, "broken.toml": "this is [not toml"}, CONTEXT, dt=1e-3,
                       time_limit=60.0)
    rows = {(r["scenario_file"], r["controller"]): r for r in result.rows}
    assert len(rows) == 3
    bad = rows[(first, "no-such-controller")]
    assert bad["status"] == "error" and bad["error"].startswith("ConfigError: controller: expected one of ndo")
    assert bad["ideal_stop_distance_m"] > 0 and bad["stop_ratio"] is None
    assert rows[(first, "ndo")]["status"] == "ok"
    broken = rows[("broken.toml", "ndo")]
    assert broken["status"] == "error" and "TOMLDecodeError" in broken["error"]


@pytest.mark.slow
def test_a_cell_over_its_time_limit_is_a_row_with_its_error_and_the_next_cell_runs(client, texts):
    """The paper's 6 s stop takes far more than 20 ms; its child is killed, the next cell gets a new one."""
    cells = [Cell("paper.toml", c, "hint", "ideal") for c in ("ndo", "rule")]
    result = run_cells(client, cells, texts, CONTEXT, dt=1e-3, time_limit=0.02)
    assert [r["status"] for r in result.rows] == ["error", "error"]
    assert all(r["error"] == "CellTimeout: time limit of 0.02 s exceeded (the cell's process was killed)"
               for r in result.rows)
    again = run_cells(client, cells, texts, CONTEXT, dt=1e-3, time_limit=120.0)
    assert [r["status"] for r in again.rows] == ["ok", "ok"]


@pytest.mark.slow
def test_a_sigkilled_worker_loses_no_row(client, texts):
    workers = client.run(os.getpid)
    children = {address: info["child_pid"] for address, info in warm_up(client).items()}
    victim = sorted(workers)[0]
    cells = [Cell(name, c, "hint", "ideal") for name in sorted(texts) if name.startswith("evaluation")
             for c in ("ndo", "rule")]
    killed = []

    def kill_once(row):
        if not killed:
            os.kill(workers[victim], signal.SIGKILL)
            killed.append(victim)

    result = run_cells(client, cells, texts, CONTEXT, dt=1e-3, time_limit=120.0, on_row=kill_once)
    assert killed and len(result.rows) == len(cells)
    assert sorted(rowfile.row_key(r) for r in result.rows) == sorted(c.key for c in cells)
    assert all(r["status"] == "ok" for r in result.rows), [r["error"] for r in result.rows]
    wait_for(lambda: not alive(children[victim]), 20, "the killed worker's cell process ended")
    client.wait_for_workers(2, timeout=120)


LONG_STOP = """name = "long"
duration = 600.0
[initial]
vehicle_speed = 100.0
[[surfaces]]
at = 0.0
name = "slick"
B = 5.0
C = 2.0
D = 0.05
E = 1.0
slip_target = 0.1
"""
"""A 200 s stop (100 m/s at μ 0.05): its cell runs for many seconds."""

PARENT = """
import sys
from abs_hil.sweep.child import CellProcess
cells = CellProcess()
cells.start()
print(cells.pid, flush=True)
cells.run({"scenario_file": "long.toml", "controller": "ndo", "slip_target": "hint", "sensors": "ideal",
           "information": "ecu", "scenario_toml": sys.argv[1], "dt": 1e-3}, 600.0)
"""


@pytest.mark.slow
def test_a_cell_process_ends_when_its_worker_is_sigkilled_mid_cell():
    """The child asks for SIGTERM on its parent's death: it does not finish a long cell for nobody."""
    parent = subprocess.Popen([sys.executable, "-c", PARENT, LONG_STOP], stdout=subprocess.PIPE, text=True,
                              env=ENV, cwd=ROOT)
    try:
        child = int(parent.stdout.readline())
        time.sleep(0.5)
        assert alive(child)
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
        wait_for(lambda: not alive(child), 10, "the cell process ended with its parent")
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
        parent.stdout.close()


# --------------------------------------------------------------------------- interrupted, resumed

@pytest.mark.slow
def test_an_interrupted_sweep_keeps_its_rows_and_resume_skips_them(client, tmp_path):
    out = tmp_path / "out"
    args = ["evaluation", "--count", "6", "--controllers", "ndo,rule", "--slip-target", "hint",
            "--scheduler", client.scheduler.address, "--out", str(out)]
    proc = subprocess.Popen([sys.executable, "-m", "abs_hil.cli", "sweep", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=ENV, cwd=ROOT)
    try:
        journal = out / "rows.jsonl"
        wait_for(lambda: journal.exists() and len(journal.read_text().splitlines()) >= 2, 180, "two rows")
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "--resume runs the rest" in err and err.strip().splitlines()[-1] == "abs-hil sweep: interrupted"
    kept = rowfile.read_journal(journal)
    assert 2 <= len(kept) < 12
    assert len(rowfile.read_table(out / "rows.parquet")) == len(kept)
    assert json.loads((out / "summary.json").read_text())["completed"] is False

    refused = sweep_cli(*args)
    assert refused.returncode == 2 and "give --resume" in refused.stderr

    resumed = sweep_cli(*args, "--resume")
    assert resumed.returncode == 0, resumed.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] and len(summary["runs"]) == 12 and summary["failed"] == 0
    assert summary["rows_resumed"] == len(kept) and summary["rows_computed"] == 12 - len(kept)
    lines = rowfile.read_journal(journal)
    assert lines[:len(kept)] == kept and len(lines) == 12

    other = sweep_cli("tuning", *args[1:], "--resume")
    assert other.returncode == 2
    message = other.stderr.strip().splitlines()
    assert len(message) == 1 and "--resume" in message[0] and "another spec" in message[0]

    # rule's preset "changed" since its rows were written: they are refused, none is lost
    text = journal.read_text()
    journal.write_text(text.replace(f'"gains_digest":"{preset_digest("rule", "tuned")}"', '"gains_digest":"0000"'))
    changed = sweep_cli(*args, "--resume")
    message = changed.stderr.strip().splitlines()
    assert changed.returncode == 2 and len(message) == 1, changed.stderr
    assert "rule:tuned" in message[0] and "has changed since" in message[0]
    assert len(rowfile.read_journal(journal)) == 12


# --------------------------------------------------------------------------- a separately started cluster

@contextmanager
def dask_cluster(folder: Path, workers: int = 2):
    """``dask scheduler`` on a free port of 127.0.0.1 and ``workers`` ``dask worker`` processes,
    each its own process; all stopped (SIGTERM, then SIGKILL) on every exit path."""
    procs: list[subprocess.Popen] = []
    logs = []
    try:
        scheduler_file = folder / "scheduler.json"
        log = open(folder / "scheduler.log", "w")
        logs.append(log)
        procs.append(subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port",
                                       "0", "--no-dashboard", "--scheduler-file", str(scheduler_file)],
                                      stdout=log, stderr=subprocess.STDOUT, env=ENV, cwd=folder))
        wait_for(lambda: scheduler_file.exists() and scheduler_file.stat().st_size > 0, 60, "the scheduler file")
        address = json.loads(scheduler_file.read_text())["address"]
        for i in range(workers):
            log = open(folder / f"worker-{i}.log", "w")
            logs.append(log)
            procs.append(subprocess.Popen([sys.executable, "-m", "dask", "worker", address, "--nthreads", "1",
                                           "--no-dashboard", "--name", f"w{i}"],
                                          stdout=log, stderr=subprocess.STDOUT, env=ENV, cwd=folder))
        yield address, procs
    finally:
        for proc in reversed(procs):
            if proc.poll() is None:
                proc.terminate()
        for proc in reversed(procs):
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for log in logs:
            log.close()


def descendants(pid: int) -> set[int]:
    import psutil

    try:
        return {p.pid for p in psutil.Process(pid).children(recursive=True)}
    except psutil.NoSuchProcess:
        return set()


@pytest.mark.slow
def test_a_sweep_on_a_separately_started_scheduler_and_two_workers_returns_every_row(tmp_path):
    out = tmp_path / "out"
    spawned: set[int] = set()
    with dask_cluster(tmp_path) as (address, procs):
        done = sweep_cli("tuning", "--count", "3", "--controllers", "ndo,pi", "--slip-target", "hint",
                         "--scheduler", address, "--workers", "2", "--out", str(out),
                         "--json", str(tmp_path / "s.json"))
        for proc in procs:
            spawned |= {proc.pid, *descendants(proc.pid)}
    assert done.returncode == 0, done.stderr
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["workers"] == 2 and len(summary["runs"]) == 6 and summary["failed"] == 0
    assert len({r["worker"] for r in summary["runs"]}) == 2
    assert summary["summary"][1]["controller"] == "pi" and summary["summary"][1]["paired_vs_ndo"]["n"] == 3
    wait_for(lambda: not any(alive(pid) for pid in spawned), 30, "every scheduler, worker and cell process ended")


# --------------------------------------------------------------------------- statistics and files

def test_the_summary_pairs_by_scenario_and_its_bootstrap_is_fixed():
    def row(file, controller, ratio, **more):
        return {"scenario_file": file, "controller": controller, "gains": "tuned", "slip_target": "hint",
                "sensors": "ideal",
                "information": "ecu", "status": "ok", "stop_ratio": ratio, "slip_mae": 0.01, "longest_lock_s": 0.0,
                **more}

    rows = [row("a", "ndo", 1.10), row("b", "ndo", 1.20), row("c", "ndo", 1.30), row("e", "ndo", None),
            row("b", "rule", 1.50), row("c", "rule", 1.40), row("d", "rule", 9.0), row("e", "rule", 1.3),
            row("a", "rule", None, status="error")]
    cells = summarise(rows, ["ndo", "rule"])
    ndo, rule = cells
    assert (ndo["controller"], ndo["n"], rule["n"], rule["failed"]) == ("ndo", 4, 4, 1)
    assert ndo["stop_ratio"]["non_finite"] == 1 and ndo["stop_ratio"]["worst_scenario"] == "c"
    assert rule["stop_ratio"]["worst"] == 9.0 and rule["stop_ratio"]["worst_scenario"] == "d"
    paired = rule["paired_vs_ndo"]      # b and c only: d has no NDO row, e no NDO ratio, a failed
    assert paired["n"] == 2 and paired["mean_difference"] == pytest.approx(((1.5 - 1.2) + (1.4 - 1.3)) / 2)
    assert ndo["paired_vs_ndo"]["mean_difference"] == 0.0
    assert summarise(rows, ["ndo", "rule"]) == cells
    differences = np.random.default_rng(1).normal(0.1, 0.05, 200)
    low, high = bootstrap_mean(differences)
    assert BOOTSTRAP_RESAMPLES >= 2000 and low < differences.mean() < high
    assert high - low == pytest.approx(2 * 1.96 * differences.std(ddof=1) / np.sqrt(200), rel=0.15)
    assert describe([], "stop_ratio")["mean"] is None and paired_difference({}, {"a": 1.0})["n"] == 0


def test_resume_refuses_rows_of_a_preset_whose_values_have_changed(tmp_path):
    path = tmp_path / "rows.jsonl"
    row = {"scenario_file": "a", "controller": "ndo", "gains": "family", "slip_target": "hint", "sensors": "ideal",
           "information": "ecu", "spec_hash": "h", "status": "ok", "gains_digest": preset_digest("ndo", "family")}
    older = {**row, "scenario_file": "b", "gains_digest": None}      # written before rows recorded the values
    path.write_text(json.dumps(row) + "\n")
    digests = {("ndo", "family"): preset_digest("ndo", "family"), ("rule", "tuned"): preset_digest("rule", "tuned")}
    assert rowfile.resume_rows(path, "h", "evaluation", digests) == [row]
    assert preset_digest("ndo", "family") != preset_digest("ndo", "tuned")
    assert preset_digest("ndo", "tuned", {"k1": 30.0}) != preset_digest("ndo", "tuned")
    path.write_text(json.dumps(row) + "\n" + json.dumps(older) + "\n")
    with pytest.raises(ConfigError, match=r"ndo:family .* written before rows recorded them"):
        rowfile.resume_rows(path, "h", "evaluation", digests)
    assert len(rowfile.resume_rows(path, "h", "evaluation", {("rule", "tuned"): "x"})) == 2


def test_a_journal_cut_short_by_a_kill_loses_only_its_last_line(tmp_path):
    path = tmp_path / "rows.jsonl"
    good = {"scenario_file": "a", "controller": "ndo", "gains": "tuned", "slip_target": "hint", "sensors": "ideal",
            "information": "ecu", "spec_hash": "h", "status": "ok"}
    path.write_text(json.dumps(good) + "\n" + json.dumps(good)[:20])
    assert rowfile.read_journal(path) == [good]
    path.write_text(json.dumps(good)[:20] + "\n" + json.dumps(good) + "\n")
    with pytest.raises(ConfigError, match=r"rows\.jsonl:1: expected a JSON row"):
        rowfile.read_journal(path)


# --------------------------------------------------------------------------- information and presets

@pytest.mark.slow
def test_oracle_rows_and_presets_are_cells_of_their_own_labelled_in_the_summary(client, tmp_path):
    out = tmp_path / "out"
    done = sweep_cli("evaluation", "--count", "2", "--controllers", "ndo,ndo:family-no-rbf,smc,rule",
                     "--slip-target", "hint", "--oracle", "--scheduler", client.scheduler.address,
                     "--out", str(out))
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "summary.json").read_text())
    keys = {(r["controller"], r["gains"], r["information"]) for r in summary["runs"]}
    # oracle rows only for the controllers that can use a known curve
    assert keys == {("ndo", "tuned", "ecu"), ("ndo", "family-no-rbf", "ecu"), ("smc", "tuned", "ecu"),
                    ("smc", "tuned", "oracle"), ("rule", "tuned", "ecu")}
    assert len(summary["runs"]) == 10 and summary["failed"] == 0 and summary["information"] == ["ecu", "oracle"]
    cells = {(c["controller"], c["gains"], c["information"]): c for c in summary["summary"]}
    for cell in cells.values():           # every cell against the same reference: ndo:tuned, ecu
        assert cell["paired_vs_ndo"]["reference"] == "ndo:tuned" and cell["paired_vs_ndo"]["n"] == 2
        assert cell["paired_slip_mae_vs_ndo"]["reference"] == "ndo:tuned"
    assert cells[("ndo", "tuned", "ecu")]["paired_vs_ndo"]["mean_difference"] == 0.0
    smc = {r["scenario_file"]: r for r in summary["runs"] if r["controller"] == "smc"
           and r["information"] == "ecu"}
    oracle = {r["scenario_file"]: r for r in summary["runs"] if r["information"] == "oracle"}
    assert all(oracle[f]["slip_mae"] != smc[f]["slip_mae"] for f in smc)
    assert "smc:tuned/hint/ideal (oracle)" in done.stdout and "ndo:family-no-rbf/hint/ideal" in done.stdout


def test_the_plot_and_the_tables_label_an_oracle_cell_alike():
    from abs_hil.compare import label
    from abs_hil.sweep.cli import cell_label
    from abs_hil.sweep.plot import _label

    cell = {"controller": "smc", "gains": "family", "slip_target": "hint", "sensors": "ideal", "information": "oracle"}
    assert _label(cell, ["gains", "information"]) == "smc (oracle)\nfamily"
    assert cell_label(cell) == "smc:family/hint/ideal (oracle)"
    assert label("smc", "family", "oracle") == "smc:family (oracle)"
    assert _label({**cell, "information": "ecu"}, ["information"]) == "smc"


def test_a_cell_with_values_runs_the_preset_with_them_changed(client, texts):
    first = "evaluation-00000.toml"
    cells = [Cell(first, "ndo", "hint", "ideal"), Cell(first, "ndo", "hint", "ideal", values=(("k1", 30.0),)),
             Cell(first, "ndo", "hint", "ideal", values=(("no_such_gain", 1.0),))]
    rows = run_cells(client, cells, texts, CONTEXT, dt=1e-3, time_limit=60.0).rows
    by_values = {r["slip_mae"]: r for r in rows if r["status"] == "ok"}
    assert len(by_values) == 2
    bad = [r for r in rows if r["status"] == "error"]
    assert len(bad) == 1 and "no_such_gain" in bad[0]["error"] and bad[0]["gains_digest"] is None
    assert {r["gains_digest"] for r in by_values.values()} == {preset_digest("ndo", "tuned"),
                                                                 preset_digest("ndo", "tuned", {"k1": 30.0})}


def test_a_production_cell_runs_the_production_sensors_and_its_row_says_so(client, texts):
    first = "evaluation-00000.toml"
    cells = [Cell(first, "ndo", "estimate", "ideal"), Cell(first, "ndo", "estimate", "production")]
    rows = run_cells(client, cells, texts, CONTEXT, dt=1e-3, time_limit=120.0).rows
    assert [r["status"] for r in rows] == ["ok", "ok"], rows
    by_sensors = {r["sensors"]: r for r in rows}
    assert set(by_sensors) == {"ideal", "production"}
    assert (by_sensors["ideal"]["delay_model"], by_sensors["production"]["delay_model"]) == ("exact", "nominal")
    assert by_sensors["ideal"]["stop_distance_m"] != by_sensors["production"]["stop_distance_m"]


def test_the_breakdown_pairs_each_cell_with_the_reference_per_condition_bin():
    from abs_hil.sweep.breakdown import breakdown, markdown

    def row(file, controller, gains, ratio, mae, info="ecu"):
        return {"scenario_file": file, "controller": controller, "gains": gains, "slip_target": "estimate",
                "sensors": "ideal", "information": info, "status": "ok", "stop_ratio": ratio, "slip_mae": mae,
                "longest_lock_s": 0.0}

    files = {"a": 0.2, "b": 0.5, "c": 0.9, "d": 0.95}           # lowest peak μ of each scenario
    rows = [row(f, "ndo", "family", 1.10, 0.02) for f in files]
    rows += [row("a", "smc", "family", 1.30, 0.03), row("b", "smc", "family", 1.15, 0.03),
             row("c", "smc", "family", 1.05, 0.01), row("d", "smc", "family", 1.06, 0.01)]
    conditions = {f: {"peak_friction_min": mu, "initial_speed": 25.0, "d1_fraction": 0.0, "d2_fraction": 0.0,
                      "surfaces": 1} for f, mu in files.items()}
    items = {it["cell"]: it for it in breakdown(rows, conditions, "ndo:family")}
    smc = items["smc:family"]
    assert smc["paired_stop_ratio"]["mean_difference"] == pytest.approx((0.2 + 0.05 - 0.05 - 0.04) / 4)
    bins = {e["bin"]: e for e in smc["by_condition"]["lowest peak μ"]}
    assert bins["< 0.3"]["n"] == 1 and bins["< 0.3"]["mean_difference"] == pytest.approx(0.2)
    assert bins["≥ 0.6"]["n"] == 2 and bins["≥ 0.6"]["mean_difference"] == pytest.approx(-0.045)
    assert "| smc:family | estimate | 4 |" in markdown(list(items.values()), "ndo:family")
