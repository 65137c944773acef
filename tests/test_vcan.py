"""Real SocketCAN: the ECU and the plant as separate OS processes on vcan0 through
python-can's socketcan interface, with can-utils as the independent peer.

These run where vcan0 is up: inside the CI guest (tools/vcan-guest), or on a
machine where ``ip link add dev vcan0 mtu 72 type vcan && ip link set up vcan0`` was
done (MTU 72 lets the socket carry CAN FD frames; the guest sets it).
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
from abs_hil.logplot import columns_from_log, decode_log
from abs_hil.rig import open_transport, run_on_bus

from test_rig import METRIC_KEYS, SHORT, offline_quantised

pytestmark = [
    pytest.mark.vcan,
    pytest.mark.skipif(not vcan_ready("vcan0"), reason="no SocketCAN vcan0 here (runs inside the CI guest)"),
]

CANFD_MTU = 72   # the MTU that lets a socket carry CAN FD frames (tools/vcan-guest sets it)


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
    for key in (*METRIC_KEYS, "stop_distance_m"):
        assert result.metrics.as_dict()[key] == offline.metrics.as_dict()[key], key
    assert result.metrics.vehicle_stopped and result.metrics.wheel_lock_s == 0.0


def _vcan0_mtu() -> int:
    return int(Path("/sys/class/net/vcan0/mtu").read_text())


def test_a_can_fd_frame_crosses_vcan0_whole_and_classic_frames_still_work():
    """64 data bytes with bit-rate switch between two FD sockets; a classic frame
    between them too; a classic-only socket gets the classic frame and never the FD one."""
    assert _vcan0_mtu() == CANFD_MTU, (
        f"vcan0 has MTU {_vcan0_mtu()}, so it takes no CAN FD frames: "
        f"ip link set vcan0 down; ip link set vcan0 mtu {CANFD_MTU}; ip link set vcan0 up")
    only = [{"can_id": 0x5A5, "can_mask": 0x7FF, "extended": False}]
    sender = can.Bus(interface="socketcan", channel="vcan0", fd=True, ignore_config=True)
    receiver = can.Bus(interface="socketcan", channel="vcan0", fd=True, can_filters=only, ignore_config=True)
    classic = can.Bus(interface="socketcan", channel="vcan0", fd=False, can_filters=only, ignore_config=True)
    try:
        payload = bytes(range(7, 7 + 64))
        sender.send(can.Message(arbitration_id=0x5A5, is_extended_id=False, is_fd=True, bitrate_switch=True,
                                data=payload))
        got = receiver.recv(5.0)
        assert got is not None, "the CAN FD frame did not arrive"
        assert (got.is_fd, got.bitrate_switch, got.dlc, bytes(got.data)) == (True, True, 64, payload)
        assert not got.is_extended_id and not got.error_state_indicator

        sender.send(can.Message(arbitration_id=0x5A5, is_extended_id=False, data=b"\x11\x22\x33\x44\x55\x66\x77\x88"))
        for bus in (receiver, classic):
            got = bus.recv(5.0)
            assert got is not None, "the classic frame did not arrive"
            assert (got.is_fd, got.dlc, bytes(got.data)) == (False, 8, b"\x11\x22\x33\x44\x55\x66\x77\x88")
        assert classic.recv(0.2) is None   # the FD frame was not delivered to it first
    finally:
        for bus in (sender, receiver, classic):
            bus.shutdown()


def test_candump_capture_decodes_with_the_dbc(tmp_path):
    """can-utils' candump records the run; python-can reads its -L log; cantools decodes
    it, and the project's log reader (abs_hil.logplot) gives the run step by step.

    The lockstep plant re-sends a sensor frame, with the same alive counter, when the
    answer is late (often, in an emulated guest): such a repeat is the same step."""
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
    log = decode_log(capture)
    assert log["unknown"]["count"][0] == 0
    counts = {name: table["timestamp"].size for name, table in log.items() if name != "unknown"}
    assert counts["PlantSensors"] == result.frames["PlantSensors"]
    assert counts["ValveCommand"] == result.frames["ValveCommand"]
    by_step = columns_from_log(capture, dt=1e-3)["wheel_speed"]
    repeats = counts["PlantSensors"] - by_step.size
    resends, send_errors = result.plant["resends"], result.plant["bus_errors"]
    assert resends - send_errors <= repeats <= resends, "the repeats are the plant's re-sends"
    steps = result.metrics.steps
    assert by_step[:steps].tolist() == pytest.approx(result.trace["wheel_speed"].tolist(), abs=0.0051)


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
        subprocess.run([ip, "link", "add", "dev", "vcan0", "mtu", str(CANFD_MTU), "type", "vcan"], check=False)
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
