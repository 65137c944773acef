"""Opening buses, and the supervised bus: a real ``can.BusABC`` (filters, iteration,
Notifier, Logger) that survives its interface or transport going away, within a bound.

The transport-loss tests run at the real boundary: the python-can-remote loopback
server (``python -m abs_hil.remote_server``) as a child process, SIGKILLed under a
live bus and restarted on the same port.
"""

from __future__ import annotations

import errno
import itertools
import logging
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import can
import pytest

from abs_common.bus import BusWrapper, SupervisedBus, bus_report, open_bus, transport_lost
from abs_common.errors import BusFault, ConfigError

ROOT = Path(__file__).resolve().parents[1]


def frame(arbitration_id: int, data: bytes = b"\x01") -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)


class Failing(BusWrapper):
    """A real virtual bus whose next ``recv`` or ``send`` fails once with ``code``,
    as a vanished interface or a full queue does (SocketCAN's errors, which a
    virtual bus cannot produce; the real deletion runs in test_vcan.py)."""

    armed: int | None = None

    def _recv_internal(self, timeout):
        self._maybe_fail()
        return super()._recv_internal(timeout)

    def send(self, msg, timeout=None):
        self._maybe_fail()
        super().send(msg, timeout)

    def _maybe_fail(self):
        code, Failing.armed = Failing.armed, None
        if code is not None:
            raise can.CanOperationError("injected", code)


def failing_opener(settings):
    return Failing(open_bus(settings))


@pytest.fixture
def channel():
    return f"bus-test-{uuid.uuid4().hex[:8]}-x"


@pytest.fixture
def peer(channel):
    bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    yield bus
    bus.shutdown()


@pytest.fixture(autouse=True)
def disarm():
    Failing.armed = None
    yield
    Failing.armed = None


def virtual(channel, **kwargs):
    return SupervisedBus({"interface": "virtual", "channel": channel, "ignore_config": True}, **kwargs)


# ----------------------------------------------------------------------- the BusABC contract

def test_filters_apply_through_the_wrapper_and_reach_the_interface(channel, peer):
    with virtual(channel, can_filters=[{"can_id": 0x100, "can_mask": 0x700, "extended": False}]) as sup:
        assert isinstance(sup, can.BusABC)
        assert sup.wrapped.filters == sup.filters                   # handed to the interface
        for arbitration_id in (0x001, 0x123, 0x200, 0x1FF):
            peer.send(frame(arbitration_id))
        got = [m.arbitration_id for m in iter(lambda: sup.recv(0.05), None)]
        assert got == [0x123, 0x1FF]
        sup.set_filters(None)
        peer.send(frame(0x001))
        assert sup.recv(1.0).arbitration_id == 0x001


def test_iteration_notifier_and_logger_work_on_it(channel, peer, tmp_path):
    sup = virtual(channel)
    try:
        peer.send(frame(0x10))
        assert next(iter(sup)).arbitration_id == 0x10
        seen = can.BufferedReader()
        path = tmp_path / "log.asc"
        logger = can.Logger(str(path))
        notifier = can.Notifier(sup, [seen, logger], timeout=0.05)
        try:
            for i in range(5):
                peer.send(frame(0x20 + i, bytes([i])))
            got = [seen.get_message(1.0) for _ in range(5)]
        finally:
            notifier.stop()
        assert [m.arbitration_id for m in got] == [0x20, 0x21, 0x22, 0x23, 0x24]
        logged = list(can.LogReader(str(path)))
        assert [m.arbitration_id for m in logged] == [0x20, 0x21, 0x22, 0x23, 0x24]
    finally:
        sup.shutdown()


def test_shutdown_is_idempotent_and_final(channel):
    sup = virtual(channel)
    inner = sup.wrapped
    sup.shutdown()
    sup.shutdown()
    assert inner._is_shutdown and not sup.down and bus_report(sup)["state"] == "closed"
    with pytest.raises(can.CanOperationError, match="shut down"):
        sup.recv(0.0)
    with pytest.raises(can.CanOperationError, match="shut down"):
        sup.send(frame(0x1))


def test_no_file_descriptor_because_a_reopen_changes_it(channel):
    with virtual(channel) as sup:
        with pytest.raises(NotImplementedError):
            sup.fileno()
        assert sup.protocol is can.CanProtocol.CAN_20 and sup.state is can.BusState.ACTIVE


def test_an_fd_bus_says_so_and_carries_fd_frames(channel):
    fd = {"protocol": can.CanProtocol.CAN_FD}
    with virtual(channel, **fd) as sup, can.Bus(interface="virtual", channel=channel, **fd) as peer:
        assert sup.protocol is can.CanProtocol.CAN_FD
        peer.send(can.Message(arbitration_id=0x10, data=bytes(range(64)), is_fd=True, is_extended_id=False))
        got = sup.recv(1.0)
        assert got.is_fd and got.data == bytes(range(64))


# ----------------------------------------------------------------------- loss and reopen

def test_a_lost_interface_is_counted_and_the_bus_reopened_with_its_filters(channel, peer):
    filters = [{"can_id": 0x123, "can_mask": 0x7FF, "extended": False}]
    sup = virtual(channel, first_retry=0.0, opener=failing_opener, can_filters=filters)
    try:
        first = sup.wrapped
        Failing.armed = errno.ENODEV
        assert sup.recv(0.01) is None                          # the failure: no exception escapes
        assert sup.faults == 1 and sup.losses == 1 and first._is_shutdown
        assert sup.recv(0.0) is None and not sup.down and sup.reopens == 1
        assert sup.wrapped is not first and sup.wrapped.filters == filters
        peer.send(frame(0x321))
        peer.send(frame(0x123))
        got = sup.recv(1.0)
        assert got is not None and got.arbitration_id == 0x123   # the filter still holds
    finally:
        sup.shutdown()


def test_send_while_down_reports_at_once(channel):
    now = [0.0]
    sup = virtual(channel, opener=failing_opener, clock=lambda: now[0])
    try:
        Failing.armed = errno.ENETDOWN
        with pytest.raises(can.CanOperationError, match="send failed"):
            sup.send(frame(0x1))
        assert sup.down
        with pytest.raises(can.CanOperationError, match="down: frame not sent"):
            sup.send(frame(0x1))                               # before the retry is due
        assert sup.sends_while_down == 1
    finally:
        sup.shutdown()


def test_a_full_transmit_queue_is_reported_but_keeps_the_bus(channel):
    sup = virtual(channel, opener=failing_opener)
    try:
        Failing.armed = errno.ENOBUFS
        with pytest.raises(can.CanError, match="send failed") as info:
            sup.send(frame(0x1))
        assert info.value.error_code == errno.ENOBUFS
        assert not sup.down and sup.faults == 1 and sup.reopens == 0
        sup.send(frame(0x1))                                   # works again
    finally:
        sup.shutdown()


def test_receive_errors_in_a_row_count_as_a_lost_transport(channel):
    class AlwaysFailing(BusWrapper):
        def _recv_internal(self, timeout):
            raise can.CanOperationError("controller confused")     # no errno: one error at a time

    sup = virtual(channel, first_retry=10.0, max_retry=10.0, opener=lambda s: AlwaysFailing(open_bus(s)))
    try:
        assert [sup.recv(0.0) for _ in range(2)] == [None, None]
        assert sup.faults == 2 and not sup.down                   # one error at a time: counted
        assert sup.recv(0.0) is None
        assert sup.faults == 3 and sup.losses == 1 and sup.down   # max_consecutive_errors = 3 in a row
    finally:
        sup.shutdown()


def test_backoff_doubles_while_the_interface_stays_away_then_a_clear_bus_fault(channel, caplog):
    now = [0.0]
    attempts = []
    opened = [0]

    def opener(settings):
        opened[0] += 1
        if opened[0] > 1:                                      # every reopen fails
            attempts.append(now[0])
            raise BusFault("no such device")
        return Failing(open_bus(settings))

    sup = virtual(channel, first_retry=0.001, max_retry=0.004, give_up_after=0.02, clock=lambda: now[0],
                  opener=opener)
    caplog.set_level(logging.INFO)
    try:
        Failing.armed = errno.ENODEV
        sup.recv(0.0)
        with pytest.raises(BusFault) as info:
            for _ in range(1000):
                now[0] += 0.0005
                sup.recv(0.0)
        gaps = [round(b - a, 6) for a, b in itertools.pairwise(attempts)]
        assert gaps[:4] == [0.002, 0.004, 0.004, 0.004]        # doubled, then capped at max_retry
        assert attempts[-1] >= 0.02 and attempts[-2] < 0.02    # given up at the first attempt past the bound
        message = str(info.value)
        assert "virtual bus-test-" in message and "down for 0.02" in message
        assert f"{len(attempts)} reopen attempts failed" in message and "no such device" in message
        assert sup.failed and bus_report(sup)["state"] == "failed"
        with pytest.raises(BusFault, match="lost: down for"):   # and stays failed
            sup.send(frame(0x1))
        assert len(caplog.records) <= 3                        # lost, given up: not per attempt
    finally:
        sup.shutdown()


def test_attempt_bound(channel):
    now = [0.0]
    opened = [0]

    def opener(settings):
        opened[0] += 1
        if opened[0] > 1:
            raise BusFault("refused")
        return Failing(open_bus(settings))

    sup = virtual(channel, give_up_after=None, max_attempts=4, clock=lambda: now[0], opener=opener)
    try:
        Failing.armed = errno.ENODEV
        sup.recv(0.0)
        with pytest.raises(BusFault, match=r"4 reopen attempts failed \(limit: 4 attempts"):
            for _ in range(100):
                now[0] += 1.0
                sup.recv(0.0)
        assert sup.reopen_attempts == 4
    finally:
        sup.shutdown()


def test_what_counts_as_a_lost_transport():
    assert transport_lost(can.CanOperationError("x", errno.ENODEV))
    assert transport_lost(BrokenPipeError(errno.EPIPE, "Broken pipe"))
    assert transport_lost(ConnectionResetError())
    assert transport_lost(ValueError("file descriptor cannot be a negative integer"))
    assert not transport_lost(can.CanOperationError("x", errno.ENOBUFS))
    assert not transport_lost(can.CanOperationError("Transmit buffer full"))
    assert not transport_lost(OSError(errno.ENOBUFS, "No buffer space available"))


@pytest.mark.parametrize("key, value", [("first_retry", -1.0), ("max_retry", 0.0), ("give_up_after", float("nan")),
                                        ("max_attempts", 0), ("bus_off_wait", -0.1), ("log_every", 0)])
def test_bad_settings_name_the_key(channel, key, value):
    with pytest.raises(ConfigError, match=key):
        virtual(channel, **{key: value})


def test_opening_a_bus_that_cannot_exist_names_the_settings():
    with pytest.raises(BusFault, match=r"cannot open CAN bus .*socketcan.*no-such-if"):
        SupervisedBus({"interface": "socketcan", "channel": "no-such-if"})


# ----------------------------------------------------------------------- the real boundary

def start_server(port: int = 0) -> tuple[subprocess.Popen, int]:
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    proc = subprocess.Popen([sys.executable, "-m", "abs_hil.remote_server", "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    line = proc.stdout.readline()
    if not line.startswith("port "):
        proc.kill()
        raise AssertionError(f"remote server did not start: {proc.communicate()[1][-500:]}")
    return proc, int(line.split()[1])


@pytest.fixture
def server():
    procs = []

    def start(port=0):
        proc, got = start_server(port)
        procs.append(proc)
        return proc, got

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
        proc.wait(10)
        proc.stdout.close()
        proc.stderr.close()


class CountingBus(SupervisedBus):
    """The supervised bus, counting how often python-can's ``recv`` polls it."""

    polls = 0

    def _recv_internal(self, timeout):
        self.polls += 1
        return super()._recv_internal(timeout)


def test_a_killed_remote_server_is_a_bounded_bus_fault(server, caplog):
    proc, port = server()
    url = f"ws://127.0.0.1:{port}/"
    attempts = []

    def opener(settings):
        attempts.append(time.monotonic())
        return open_bus(settings)

    caplog.set_level(logging.INFO)
    sup = CountingBus({"interface": "remote", "channel": url}, give_up_after=1.0, opener=opener)
    peer = can.Bus(interface="remote", channel=url)
    try:
        peer.send(frame(0x55))
        assert sup.recv(5.0).arbitration_id == 0x55
        peer_sock = peer.socket
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        calls = sends_refused = 0
        fault = None
        while fault is None and calls < 10_000:
            calls += 1
            try:
                assert sup.recv(0.05) is None              # down: nothing received, nothing raised
                sup.send(frame(0x66))
            except can.CanOperationError:
                sends_refused += 1
            except BusFault as exc:
                fault = exc
        assert fault is not None, "the bus never gave up"
        assert sup.losses == 1 and sup.down and sends_refused >= 1
        # Nothing spins: python-can's recv polled the bus a bounded number of times per
        # call (it sleeps until the next attempt or its timeout): a count, not a timed assert.
        assert sup.polls <= 3 * calls + 2 * len(attempts)
        # The attempts followed the backoff (1 ms doubling, capped at 0.5 s) and ended
        # with the first attempt past the bound.
        gaps = [b - a for a, b in itertools.pairwise(attempts[1:])]
        schedule = [min(0.001 * 2 ** i, 0.5) for i in range(1, len(gaps) + 1)]
        assert all(gap >= want - 1e-3 for gap, want in zip(gaps, schedule, strict=True)), (gaps, schedule)
        assert len(attempts) - 1 <= 11                      # 1+2+…+512 ms, 0.5 s: past 1 s by the 11th
        message = str(fault)
        assert message.startswith(f"CAN bus remote {url} lost: down for ")
        assert f"{len(attempts) - 1} reopen attempts failed" in message and "Connection refused" in message
        # And the log stayed small whatever the number of calls.
        records = [r for r in caplog.records if r.levelno >= logging.INFO]
        assert calls > 10 and len(records) <= 5, [r.getMessage() for r in records]
    finally:
        sup.shutdown()
        peer_sock.close()
        can.BusABC.shutdown(peer)


def test_a_restarted_server_on_the_same_port_gets_the_bus_back(server, caplog):
    proc, port = server()
    url = f"ws://127.0.0.1:{port}/"
    caplog.set_level(logging.INFO)
    sup = SupervisedBus({"interface": "remote", "channel": url}, give_up_after=20.0)
    peer = None
    try:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        for _ in range(5):                                  # see the loss
            sup.recv(0.05)
            if sup.down:
                break
        assert sup.down
        server(port)                                        # back on the same port
        peer = can.Bus(interface="remote", channel=url)
        got = None
        for _ in range(400):                                # ≤ 20 s of 0.05 s waits
            try:
                peer.send(frame(0x77))
                sup.send(frame(0x78))
            except can.CanOperationError:
                pass                                        # still down: counted by the caller
            got = sup.recv(0.05)
            if got is not None:
                break
        assert got is not None and got.arbitration_id == 0x77 and sup.reopens == 1
        heard = peer.recv(5.0)
        while heard is not None and heard.arbitration_id != 0x78:
            heard = peer.recv(5.0)
        assert heard is not None                           # and frames flow the other way
        report = bus_report(sup)
        assert report["state"] == "error_active" and report["losses"] == 1 and report["down_s"] > 0
        records = [r for r in caplog.records if r.levelno >= logging.INFO]
        assert len(records) <= 5, [r.getMessage() for r in records]
    finally:
        sup.shutdown()
        if peer is not None:
            peer.shutdown()


def test_a_notifier_on_a_dying_bus_reports_the_bus_fault_without_spinning(server):
    """A listener that handles the error keeps python-can's Notifier reading: the
    given-up bus then raises again on each call, but only after sleeping its timeout."""
    proc, port = server()
    sup = SupervisedBus({"interface": "remote", "channel": f"ws://127.0.0.1:{port}/"}, give_up_after=0.2)
    errors = []
    done = threading.Event()

    class Listener(can.Listener):
        def on_message_received(self, msg):
            pass

        def on_error(self, exc):
            errors.append((time.monotonic(), exc))
            if len(errors) == 4:
                done.set()

    notifier = can.Notifier(sup, [Listener()], timeout=0.05)
    try:
        proc.send_signal(signal.SIGKILL)
        assert done.wait(30), f"the Notifier saw {len(errors)} errors"
    finally:
        notifier.stop()
        sup.shutdown()
    assert all(isinstance(exc, BusFault) for _, exc in errors[:4])
    gaps = [b - a for (a, _), (b, _) in itertools.pairwise(errors[:4])]
    assert all(gap >= 0.05 - 1e-3 for gap in gaps), gaps      # each repeat slept the Notifier's timeout
