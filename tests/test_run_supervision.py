"""``abs-hil run`` as a user meets it: the real command in a real process, its real
children (the python-can-remote server, the ECU, the plant), real signals. Each
reproduction of issue 12 must end with one clear line, a non-zero exit, the JSON
written, the log readable and nothing left running. Waits are bounded generously;
nothing is timed."""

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

pytestmark = pytest.mark.slow


def _children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(p) for p in text.split()]


def _descendants(pid: int) -> list[int]:
    out = []
    for child in _children(pid):
        out += [child, *_descendants(child)]
    return out


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _start_run(tmp_path: Path, *extra: str, **popen: object) -> subprocess.Popen[bytes]:
    """``abs-hil run paper`` in realtime on the loopback transport; its temporary folders in
    tmp_path/tmp (TMPDIR), so a test can see that none is left."""
    (tmp_path / "tmp").mkdir(exist_ok=True)
    stderr = open(tmp_path / "stderr.txt", "wb")
    return subprocess.Popen([sys.executable, "-m", "abs_hil.cli", "run", "paper", "--transport", "remote",
                             "--clock", "realtime", "--log", str(tmp_path / "ks.blf"), "--json",
                             str(tmp_path / "ks.json"), *extra], stdout=subprocess.PIPE, stderr=stderr,
                            env={**os.environ, "TMPDIR": str(tmp_path / "tmp")}, **popen)


def _wait_for_children(parent: subprocess.Popen[bytes], roles: tuple[str, ...],
                       timeout: float = 60.0) -> dict[str, int]:
    """The pids of the run's children by role, once all are up (and the plant has run a while)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert parent.poll() is None, "abs-hil run ended before its children were up"
        found = {}
        for pid in _descendants(parent.pid):
            line = _cmdline(pid)
            for role in roles:
                if f"-m {role}" in line or f"{role}.py" in line:
                    found[role] = pid
        if len(found) == len(roles):
            return found
        time.sleep(0.1)
    raise AssertionError(f"children {roles} did not all start")


def _wait_for_traffic(parent: subprocess.Popen[bytes], timeout: float = 60.0) -> None:
    """Listen on the run's own transport (its URL is the first line the command prints)
    until the ECU answers the plant: the stop is under way."""
    assert parent.stdout is not None
    line = parent.stdout.readline().decode()
    url = line.split("python-can-remote on ")[1].split()[0]
    bus = can.Bus(interface="remote", channel=url, ignore_config=True)
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = bus.recv(0.5)
            if msg is not None and msg.arbitration_id == 0x110:      # ValveCommand: the ECU is answering
                return
        raise AssertionError("no ValveCommand on the run's bus")
    finally:
        bus.shutdown()


def _finish(parent: subprocess.Popen[bytes], tmp_path: Path, pids: list[int]) -> tuple[int, str, dict]:
    code = parent.wait(120)
    stderr = (tmp_path / "stderr.txt").read_text(errors="replace")
    deadline = time.monotonic() + 30.0
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [p for p in pids if _alive(p)], "a child of abs-hil run is still running"
    summary = json.loads((tmp_path / "ks.json").read_text())
    assert list((tmp_path / "tmp").iterdir()) == [], "temporary folders left behind"
    return code, stderr, summary


def _assert_log_readable(tmp_path: Path, summary: dict) -> None:
    """The BLF is closed with its header and holds every frame the parent's logger saw."""
    frames = list(can.LogReader(str(tmp_path / "ks.blf")))
    assert len(frames) == sum(summary["frames"].values()) > 0


ROLES = ("abs_hil.remote_server", "ecu", "plant_sim")


def test_transport_loss_ends_the_run_with_one_line_and_nothing_left_running(tmp_path):
    parent = _start_run(tmp_path)
    pids = _wait_for_children(parent, ROLES)
    _wait_for_traffic(parent)
    os.kill(pids["abs_hil.remote_server"], signal.SIGKILL)
    code, stderr, summary = _finish(parent, tmp_path, list(pids.values()))
    assert code == 4
    assert len(stderr.encode()) < 100_000
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("abs-hil run: the transport") and "SIGKILL" in last, stderr[-2000:]
    assert summary["completed"] is False and "transport" in summary["reason"]
    _assert_log_readable(tmp_path, summary)


def test_a_sigkilled_ecu_is_a_failed_run_not_a_result(tmp_path):
    parent = _start_run(tmp_path)
    pids = _wait_for_children(parent, ROLES)
    _wait_for_traffic(parent)
    os.kill(pids["ecu"], signal.SIGKILL)
    code, stderr, summary = _finish(parent, tmp_path, list(pids.values()))
    assert code == 4
    last = stderr.strip().splitlines()[-1]
    assert "the ECU" in last and "SIGKILL" in last, stderr[-2000:]
    assert summary["completed"] is False and "ECU" in summary["reason"]
    _assert_log_readable(tmp_path, summary)


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_stopping_the_parent_stops_every_child_and_keeps_the_log_and_the_json(tmp_path, sig, code):
    parent = _start_run(tmp_path)
    pids = _wait_for_children(parent, ROLES)
    _wait_for_traffic(parent)
    parent.send_signal(sig)
    got, stderr, summary = _finish(parent, tmp_path, list(pids.values()))
    assert got == code
    assert stderr.strip().splitlines()[-1] == "abs-hil run: interrupted: the ECU and the plant were stopped"
    assert summary["completed"] is False
    _assert_log_readable(tmp_path, summary)


def test_ctrl_c_of_the_whole_process_group(tmp_path):
    """A terminal's Ctrl-C sends SIGINT to the foreground group: the parent's. Its children
    run in a group of their own, so the parent stops them in order."""
    parent = _start_run(tmp_path, process_group=0)
    pids = _wait_for_children(parent, ROLES)
    _wait_for_traffic(parent)
    os.killpg(parent.pid, signal.SIGINT)
    code, err, summary = _finish(parent, tmp_path, list(pids.values()))
    assert code == 130 and "Traceback" not in err
    assert summary["completed"] is False
    _assert_log_readable(tmp_path, summary)


def test_a_sigkilled_parent_leaves_no_child(tmp_path):
    parent = _start_run(tmp_path)
    pids = _wait_for_children(parent, ROLES)
    parent.send_signal(signal.SIGKILL)
    parent.wait(30)
    deadline = time.monotonic() + 60.0
    while any(_alive(p) for p in pids.values()) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [p for p in pids.values() if _alive(p)]
