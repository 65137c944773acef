"""The rig on every transport it can reach: the same closed-loop tests on python-can's
in-process virtual bus, the python-can-remote loopback server with two real
processes, and SocketCAN vcan0 (inside the CI guest), as python-can's
back2back tests run one suite per interface."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from abs_common.bus import vcan_ready
from abs_common.codec import default_codec
from abs_hil.logplot import columns_from_log, decode_log
from abs_hil.rig import open_transport, run_on_bus
from abs_hil.sim import bus_quantisers, offline_ecu, run_offline
from plant_sim.scenario import load_scenario

SHORT = str(Path(__file__).parent / "data" / "short.toml")
METRIC_KEYS = ("slip_mae", "slip_mae_settled", "max_slip", "wheel_lock_s", "steps", "vehicle_stopped")


def offline_quantised(scenario: str, dt: float = 1e-3, sensors: str | None = None):
    """The offline run the rig must equal: the ECU of the one configuration path (offline_ecu:
    the delay model, the estimators of the sensor preset), the bus's resolution."""
    sc = load_scenario(scenario).with_sensors(sensors)
    return run_offline(sc, offline_ecu(sc, dt), dt, **bus_quantisers(default_codec()))


@pytest.fixture(scope="module")
def short_offline():
    return offline_quantised(SHORT)


@pytest.fixture(scope="module")
def short_production_offline():
    return offline_quantised(SHORT, sensors="production")


class RigContract:
    """What every transport must do. Subclasses name the transport."""

    kind: str

    @pytest.fixture
    def transport(self):
        with open_transport(prefer=self.kind) as t:
            yield t

    def test_lockstep_equals_offline_exactly(self, transport, short_offline, tmp_path):
        log = tmp_path / "run.blf"
        result = run_on_bus(SHORT, transport=transport, clock="lockstep", log_path=log)
        assert result.transport.kind == self.kind
        got = result.metrics.as_dict()
        want = short_offline.metrics.as_dict()
        for key in METRIC_KEYS:
            assert got[key] == want[key], key
        assert result.trace["slip"].tolist() == short_offline.trace["slip"].tolist()

    def test_production_lockstep_equals_offline_exactly(self, transport, short_production_offline, tmp_path):
        """The production preset (same seed) over the bus: the ProductionSensors frames and no
        PlantSensors, the ECU's stand-in on them, every metric and the slip trace as offline."""
        log = tmp_path / "run.blf"
        result = run_on_bus(SHORT, transport=transport, clock="lockstep", log_path=log, sensors="production")
        got = result.metrics.as_dict()
        want = short_production_offline.metrics.as_dict()
        for key in METRIC_KEYS:
            assert got[key] == want[key], key
        assert result.trace["slip"].tolist() == short_production_offline.trace["slip"].tolist()
        assert result.trace["time"][0] == -1.0                # the production preset's lead-in
        assert "PlantSensors" not in result.frames and result.frames["ProductionSensors"] >= got["steps"]
        assert result.as_dict()["e2e_errors"] == 0
        columns = columns_from_log(log, dt=1e-3)            # the log plots from the edges
        moving = columns["wheel_speed"][100:1000]
        assert abs(moving - 134.2).max() < 2.0

    def test_log_holds_every_frame_and_decodes_with_the_dbc(self, transport, short_offline, tmp_path):
        log = tmp_path / "run.log"          # candump format, by extension
        result = run_on_bus(SHORT, transport=transport, clock="lockstep", log_path=log)
        decoded = decode_log(log)
        steps = short_offline.metrics.steps
        assert decoded["PlantSensors"]["timestamp"].size == result.frames["PlantSensors"] >= steps
        assert decoded["ValveCommand"]["timestamp"].size >= steps
        assert decoded["unknown"]["count"][0] == 0
        assert result.as_dict()["e2e_errors"] == 0
        columns = columns_from_log(log, dt=1e-3)
        # The logged wheel speed is what the ECU saw: the offline trace quantised to 0.01 rad/s.
        logged = columns["wheel_speed"][:steps]
        offline = short_offline.trace["wheel_speed"]
        assert abs(logged - offline).max() <= 0.005 + 1e-9


class TestVirtual(RigContract):
    kind = "virtual"


@pytest.mark.slow
class TestRemote(RigContract):
    kind = "remote"


@pytest.mark.vcan
@pytest.mark.skipif(not vcan_ready("vcan0"), reason="no SocketCAN vcan0 here (runs inside the CI guest)")
class TestSocketcan(RigContract):
    kind = "socketcan"


@pytest.mark.slow
def test_paper_scenario_lockstep_over_two_processes_equals_offline():
    with open_transport(prefer="remote") as transport:
        result = run_on_bus("paper", transport=transport, clock="lockstep")
    offline = offline_quantised("paper")
    for key in (*METRIC_KEYS, "stop_distance_m", "stop_time_s"):
        assert result.metrics.as_dict()[key] == offline.metrics.as_dict()[key], key
    assert result.metrics.vehicle_stopped and result.metrics.wheel_lock_s == 0.0


@pytest.mark.slow
def test_realtime_run_completes_on_both_clocks_and_reports_its_timing():
    """Both sides on their own clocks. How close it comes to offline depends on the
    machine's load, so that is measured (README, docs/timing.md), not asserted here;
    what must hold anywhere: the run completes, every step is recorded, the loop
    statistics are reported, and no frame fails its E2E check."""
    with open_transport(prefer="remote") as transport:
        result = run_on_bus(SHORT, transport=transport, clock="realtime")
    offline = offline_quantised(SHORT)
    assert result.metrics.steps == offline.metrics.steps          # duration-bound: same number of steps
    assert result.plant["ended"] == "duration reached"
    assert result.as_dict()["e2e_errors"] == 0
    assert result.plant["missed_deadlines"] >= 0 and "overruns" in result.plant
    assert 0.0 < result.metrics.slip_mae < 1.0


def _node(module: str, *args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", module, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


@pytest.mark.slow
def test_start_order_does_not_matter_plant_first(tmp_path):
    """The plant starts first and re-sends its first frames until the ECU is up; the
    ECU, a second late, must still see the t = 0 slip target: the run equals offline."""
    import numpy as np

    with open_transport(prefer="remote") as transport:
        plant = _node("plant_sim", SHORT, *transport.args, "--clock", "lockstep", "--summary",
                      str(tmp_path / "plant.json"), "--trace", str(tmp_path / "trace.npz"))
        time.sleep(1.0)                      # the plant waits, re-sending its first frames
        ecu = _node("ecu", *transport.args, "--clock", "lockstep")
        try:
            assert plant.wait(60) == 0
        finally:
            ecu.send_signal(signal.SIGTERM)
            ecu.wait(10)
    summary = json.loads((tmp_path / "plant.json").read_text())
    offline = offline_quantised(SHORT)
    assert summary["steps"] == offline.metrics.steps
    assert summary["resends"] >= 1
    with np.load(tmp_path / "trace.npz") as trace:
        assert trace["slip"].tolist() == offline.trace["slip"].tolist()


@pytest.mark.slow
def test_missing_ecu_is_reported_not_a_hang(tmp_path):
    with open_transport(prefer="remote") as transport:
        plant = _node("plant_sim", SHORT, *transport.args, "--clock", "lockstep", "--peer-timeout", "1")
        _, err = plant.communicate(timeout=30)
    assert plant.returncode == 3
    assert "no ValveCommand answered" in err and "is the ECU running" in err


@pytest.mark.slow
def test_ecu_alone_reports_missing_plant_and_stops_cleanly_on_sigterm(tmp_path):
    with open_transport(prefer="remote") as transport:
        log = tmp_path / "ecu.asc"
        ecu = _node("ecu", *transport.args, "--summary", str(tmp_path / "ecu.json"), "--log", str(log),
                    env={**os.environ})
        time.sleep(3.5)                      # past the 2 s peer timeout
        ecu.send_signal(signal.SIGTERM)
        _, err = ecu.communicate(timeout=20)
    assert ecu.returncode == 0
    assert "no PlantSensors frame" in err
    summary = json.loads((tmp_path / "ecu.json").read_text())
    assert summary["steps"] == 0
    with can.LogReader(str(log)) as reader:   # the log was closed properly: python-can reads it
        assert list(reader) == []


# ------------------------------------------------- the in-process path (issue 10, defect 2)

def test_the_in_process_rig_honours_its_timeout():
    """The threads path ends at ``timeout`` with one clear error, as the process path does."""
    from abs_common.errors import RunFailed

    with open_transport(prefer="virtual") as transport:
        with pytest.raises(RunFailed, match="did not finish within 1 s") as failed:
            run_on_bus("paper", transport=transport, timeout=1.0)
    # It ended at the timeout, not after the stop: the partial result has fewer steps than the stop's 6216.
    partial = failed.value.result
    assert partial is not None and len(partial.trace["time"]) < 6216


def test_the_in_process_rig_builds_the_ecu_from_the_same_flags_as_the_process():
    """--max-steps (and every other ECU flag) reaches the in-process ECU: it stops after 50
    steps, so the lockstep plant is left without an answer and says so."""
    from abs_common.errors import RunFailed

    with open_transport(prefer="virtual") as transport:
        with pytest.raises(RunFailed, match="no ValveCommand answered") as failed:
            run_on_bus(SHORT, transport=transport, ecu_extra=["--max-steps", "50"],
                       plant_extra=["--peer-timeout", "0.5"])
    assert failed.value.exit_code == 3 and failed.value.result.ecu["steps"] == 50
