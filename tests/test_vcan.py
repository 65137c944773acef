"""Real SocketCAN: the ECU and the plant as separate OS processes on vcan0 through
python-can's socketcan interface, with can-utils as the independent peer.

These run where vcan0 is up: inside the CI guest (tools/vcan-guest), or on a
machine where ``ip link add dev vcan0 type vcan && ip link set up vcan0`` was done.
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import time
from pathlib import Path

import can
import pytest

from abs_common.bus import vcan_ready
from abs_common.codec import default_codec
from abs_hil.rig import open_transport, run_on_bus

from test_rig import METRIC_KEYS, SHORT, offline_quantised

pytestmark = [
    pytest.mark.vcan,
    pytest.mark.skipif(not vcan_ready("vcan0"), reason="no SocketCAN vcan0 here (runs inside the CI guest)"),
]


def _tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        pytest.skip(f"{name} not found: apt-get install can-utils")
    return path


def test_paper_scenario_in_lockstep_on_vcan_equals_offline():
    with open_transport(prefer="socketcan") as transport:
        assert transport.kind == "socketcan"
        result = run_on_bus("paper", transport=transport, clock="lockstep")
    offline = offline_quantised("paper")
    for key in METRIC_KEYS + ("stop_distance_m",):
        assert result.metrics.as_dict()[key] == offline.metrics.as_dict()[key], key
    assert result.metrics.vehicle_stopped and result.metrics.wheel_lock_s == 0.0


def test_candump_capture_decodes_with_the_dbc(tmp_path):
    """can-utils' candump records the run; python-can reads its -L log; cantools decodes it."""
    capture = tmp_path / "candump.log"
    with open(capture, "w") as out:
        dump = subprocess.Popen([_tool("candump"), "-L", "vcan0"], stdout=out)
    try:
        time.sleep(0.3)
        with open_transport(prefer="socketcan") as transport:
            result = run_on_bus(SHORT, transport=transport, clock="lockstep")
        time.sleep(0.3)
    finally:
        dump.send_signal(signal.SIGINT)
        dump.wait(10)
    db = default_codec().database
    counts: dict[str, int] = {}
    sensors = []
    with can.LogReader(str(capture)) as reader:
        for msg in reader:
            message = db.get_message_by_frame_id(msg.arbitration_id)
            values = message.decode(msg.data)
            counts[message.name] = counts.get(message.name, 0) + 1
            if message.name == "PlantSensors":
                sensors.append(values["wheel_speed"])
    assert counts["PlantSensors"] == result.frames["PlantSensors"]
    assert counts["ValveCommand"] == result.frames["ValveCommand"]
    steps = result.metrics.steps
    assert sensors[:steps] == pytest.approx(result.trace["wheel_speed"].tolist(), abs=0.0051)


def test_cangen_flood_is_counted_and_ignored(tmp_path):
    """Random extended-ID frames flood vcan0 during a lockstep run: the ECU keeps its
    loop, counts what it does not know, and controls as well as without the flood.
    (Not bit-exact: under emulation a socket's receive queue can overflow in a flood
    and drop one of our frames too, which the lockstep protocol then re-sends or
    which costs one hint cycle.)"""
    flood = subprocess.Popen([_tool("cangen"), "vcan0", "-e", "-I", "r", "-L", "r", "-D", "r", "-g", "2"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        with open_transport(prefer="socketcan") as transport:
            result = run_on_bus(SHORT, transport=transport, clock="lockstep")
    finally:
        flood.terminate()
        flood.wait(10)
    offline = offline_quantised(SHORT)
    assert result.metrics.steps == offline.metrics.steps
    assert result.metrics.slip_mae == pytest.approx(offline.metrics.slip_mae, rel=0.05)
    assert result.metrics.wheel_lock_s == 0.0
    assert "errors" in result.ecu, f"the ECU wrote no summary: {result.ecu}"
    assert result.ecu["errors"]["unknown_id"] > 100
    assert result.plant["errors"]["unknown_id"] > 100


def test_the_bus_survives_vcan0_deleted_and_recreated():
    """The interface disappears under a running bus and comes back: the loss is
    counted, nothing escapes, and the supervised bus reopens and receives again."""
    from abs_common.bus import SupervisedBus

    ip = _tool("ip")
    probe = can.Message(arbitration_id=0x7AB, data=b"\x01", is_extended_id=False)
    sup = SupervisedBus({"interface": "socketcan", "channel": "vcan0"}, first_retry=0.001, max_retry=0.05)
    try:
        subprocess.run([ip, "link", "delete", "vcan0"], check=True)
        for _ in range(100):
            sup.recv(0.01)
            try:
                sup.send(probe)
            except can.CanError:
                pass
            if sup.down:
                break
        assert sup.down and sup.faults >= 1
    finally:
        subprocess.run([ip, "link", "add", "dev", "vcan0", "type", "vcan"], check=False)
        subprocess.run([ip, "link", "set", "up", "vcan0"], check=True)
    peer = can.Bus(interface="socketcan", channel="vcan0")
    try:
        deadline = time.monotonic() + 10
        while sup.down and time.monotonic() < deadline:
            sup.recv(0.01)
        assert not sup.down and sup.reopens >= 1
        got = None
        while got is None and time.monotonic() < deadline:
            peer.send(can.Message(arbitration_id=0x321, data=b"\x02", is_extended_id=False))
            got = sup.recv(0.2)
        assert got is not None and got.arbitration_id == 0x321
    finally:
        peer.shutdown()
        sup.shutdown()
