"""Opening buses, and the supervised bus that survives its interface going away."""

from __future__ import annotations

import errno
import uuid

import can
import pytest

from abs_common.bus import SupervisedBus
from abs_common.errors import BusFault


class Failing:
    """A real bus whose next call fails once with ``code``, as a vanished interface does."""

    def __init__(self, inner: can.BusABC, code: int) -> None:
        self.inner, self.code, self.armed = inner, code, True

    def _maybe_fail(self) -> None:
        if self.armed:
            self.armed = False
            raise can.CanOperationError("injected", self.code)

    def recv(self, timeout=None):
        self._maybe_fail()
        return self.inner.recv(timeout)

    def send(self, msg, timeout=None):
        self._maybe_fail()
        self.inner.send(msg, timeout)

    def shutdown(self):
        self.inner.shutdown()


@pytest.fixture
def channel():
    return f"bus-test-{uuid.uuid4().hex[:8]}-x"


def test_a_lost_interface_is_counted_and_the_bus_reopened(channel):
    sup = SupervisedBus({"interface": "virtual", "channel": channel}, first_retry=0.0)
    peer = can.Bus(interface="virtual", channel=channel)
    try:
        sup._bus = Failing(sup._bus, errno.ENODEV)
        assert sup.recv(0.01) is None                     # the failure: no exception escapes
        assert sup.down and sup.faults == 1
        with pytest.raises(can.CanError):                 # while down a send reports, does not hang
            sup._retry_at = float("inf")
            sup.send(can.Message(arbitration_id=0x1, data=b"x", is_extended_id=False))
        sup._retry_at = 0.0
        assert sup.recv(0.0) is None and not sup.down and sup.reopens == 1
        peer.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        got = sup.recv(1.0)
        assert got is not None and got.arbitration_id == 0x123
    finally:
        sup.shutdown()
        peer.shutdown()


def test_a_full_transmit_queue_is_reported_but_keeps_the_bus(channel):
    sup = SupervisedBus({"interface": "virtual", "channel": channel})
    try:
        sup._bus = Failing(sup._bus, errno.ENOBUFS)
        with pytest.raises(can.CanError, match="send failed"):
            sup.send(can.Message(arbitration_id=0x1, data=b"x", is_extended_id=False))
        assert not sup.down and sup.faults == 1 and sup.reopens == 0
        sup.send(can.Message(arbitration_id=0x1, data=b"x", is_extended_id=False))   # works again
    finally:
        sup.shutdown()


def test_backoff_doubles_while_the_interface_stays_away(channel, monkeypatch):
    import abs_common.bus as bus_module

    now = [0.0]
    sup = SupervisedBus({"interface": "virtual", "channel": channel}, first_retry=0.001, max_retry=0.004,
                        clock=lambda: now[0])
    sup._sleep = lambda s: now.__setitem__(0, now[0] + s)
    sup._bus = Failing(sup._bus, errno.ENETDOWN)
    sup.recv(0.0)
    attempts = []

    def refuse(settings):
        attempts.append(now[0])
        raise BusFault("no such device")

    monkeypatch.setattr(bus_module, "open_bus", refuse)
    for _ in range(12):
        sup.recv(0.01)
    gaps = [round(b - a, 6) for a, b in zip(attempts, attempts[1:])]
    assert gaps[:3] == [0.002, 0.004, 0.004]              # doubled, then capped at max_retry
    sup.shutdown()


def test_opening_a_bus_that_cannot_exist_names_the_settings():
    with pytest.raises(BusFault, match="cannot open CAN bus .*socketcan.*no-such-if"):
        SupervisedBus({"interface": "socketcan", "channel": "no-such-if"})
