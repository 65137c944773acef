"""Error frames decoded (the SocketCAN layout of linux/can/error.h), counted by class,
and the controller state they report followed by the supervised bus; crafted error
frames sent on a real python-can virtual bus."""

from __future__ import annotations

import logging
import uuid

import can
import pytest

from abs_common import busstate as bs
from abs_common.bus import SupervisedBus, bus_report, open_bus
from abs_common.busstate import BusErrorCounter, ControllerState, classify, decode_error_frame


def error_frame(arbitration_id: int, data: bytes = bytes(8)) -> can.Message:
    return can.Message(is_error_frame=True, arbitration_id=arbitration_id, data=data, is_extended_id=False)


def crtl(status: int) -> bytes:
    return bytes([0, status, 0, 0, 0, 0, 0, 0])


# ----------------------------------------------------------------------------- decoding

@pytest.mark.parametrize("bit, name", [(bs.CAN_ERR_TX_TIMEOUT, "tx_timeout"), (bs.CAN_ERR_LOSTARB, "lost_arbitration"),
                                       (bs.CAN_ERR_PROT, "protocol_error"), (bs.CAN_ERR_TRX, "transceiver"),
                                       (bs.CAN_ERR_ACK, "ack_missing"), (bs.CAN_ERR_BUSOFF, "bus_off"),
                                       (bs.CAN_ERR_BUSERROR, "bus_error"), (bs.CAN_ERR_RESTARTED, "restarted")])
def test_each_error_class_bit(bit, name):
    assert decode_error_frame(bit, bytes(8)).classes == (name,)


@pytest.mark.parametrize("status, name, state", [
    (bs.CAN_ERR_CRTL_RX_WARNING, "error_warning", ControllerState.WARNING),
    (bs.CAN_ERR_CRTL_TX_WARNING, "error_warning", ControllerState.WARNING),
    (bs.CAN_ERR_CRTL_RX_PASSIVE, "error_passive", ControllerState.PASSIVE),
    (bs.CAN_ERR_CRTL_TX_PASSIVE, "error_passive", ControllerState.PASSIVE),
    (bs.CAN_ERR_CRTL_ACTIVE, "error_active", ControllerState.ACTIVE),
    (bs.CAN_ERR_CRTL_RX_OVERFLOW, "rx_overflow", None),
    (0x00, "controller", None)])
def test_controller_status_byte(status, name, state):
    frame = decode_error_frame(bs.CAN_ERR_CRTL, crtl(status))
    assert frame.classes == (name,) and frame.state is state


def test_the_most_severe_state_in_one_frame_wins_and_counters_are_read():
    frame = decode_error_frame(bs.CAN_ERR_CRTL | bs.CAN_ERR_BUSOFF | bs.CAN_ERR_CNT,
                               bytes([0, bs.CAN_ERR_CRTL_TX_PASSIVE, 0, 0, 0, 0, 200, 3]))
    assert set(frame.classes) == {"bus_off", "error_passive"} and frame.state is ControllerState.BUS_OFF
    assert (frame.tx_errors, frame.rx_errors) == (200, 3)
    # Counters alone give the state by the ISO thresholds (96: warning, 128: passive).
    counters = bs.CAN_ERR_PROT | bs.CAN_ERR_CNT
    assert decode_error_frame(counters, bytes([0] * 6 + [96, 0])).state is ControllerState.WARNING
    assert decode_error_frame(counters, bytes([0] * 6 + [0, 128])).state is ControllerState.PASSIVE
    assert decode_error_frame(bs.CAN_ERR_PROT, bytes(8)).state is None


def test_an_error_frame_without_known_bits_and_short_data():
    assert decode_error_frame(0x000, b"").classes == ("unspecified",)
    assert decode_error_frame(bs.CAN_ERR_CRTL, b"\x00\x10").state is ControllerState.PASSIVE


def test_classify_wants_an_error_frame():
    with pytest.raises(ValueError, match="not an error frame"):
        classify(can.Message(arbitration_id=0x40, data=b"", is_extended_id=False))


def test_bus_off_is_one_event_and_left_only_by_a_restart():
    counter = BusErrorCounter()
    assert counter.observe(classify(error_frame(bs.CAN_ERR_CRTL, crtl(bs.CAN_ERR_CRTL_TX_WARNING)))) \
        is ControllerState.WARNING
    assert counter.observe(classify(error_frame(bs.CAN_ERR_BUSOFF))) is ControllerState.BUS_OFF
    assert counter.observe(classify(error_frame(bs.CAN_ERR_BUSOFF))) is None          # the same bus-off
    low_counters = error_frame(bs.CAN_ERR_PROT | bs.CAN_ERR_CNT, bytes([0] * 6 + [5, 5]))
    assert counter.observe(classify(low_counters)) is None and counter.state is ControllerState.BUS_OFF
    assert counter.observe(classify(error_frame(bs.CAN_ERR_RESTARTED))) is ControllerState.ACTIVE
    summary = counter.summary()
    assert summary["bus_off_events"] == 1 and summary["bus_off_recoveries"] == 1
    assert summary["bus_errors_by_class"] == {"bus_off": 2, "error_warning": 1, "restarted": 1,
                                              "protocol_error": 1}
    assert summary["error_frames"] == 5 and summary["state"] == "error_active"


# ----------------------------------------------------------------------------- on a bus

@pytest.fixture
def channel():
    return f"state-test-{uuid.uuid4().hex[:8]}-x"


@pytest.fixture
def peer(channel):
    bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    yield bus
    bus.shutdown()


def virtual(channel, **kwargs):
    return SupervisedBus({"interface": "virtual", "channel": channel, "ignore_config": True}, **kwargs)


def data(arbitration_id):
    return can.Message(arbitration_id=arbitration_id, data=b"\x01", is_extended_id=False)


def drain(bus):
    return list(iter(lambda: bus.recv(0.0), None))


def test_error_frames_are_counted_not_returned_and_frames_behind_them_are(channel, peer, caplog):
    caplog.set_level(logging.INFO)
    with virtual(channel, bus_off_wait=60.0) as sup:
        peer.send(data(0x100))
        peer.send(error_frame(bs.CAN_ERR_PROT | bs.CAN_ERR_BUSERROR))
        peer.send(error_frame(bs.CAN_ERR_CRTL, crtl(bs.CAN_ERR_CRTL_RX_PASSIVE)))
        peer.send(data(0x101))
        assert [m.arbitration_id for m in drain(sup)] == [0x100, 0x101]     # one drain: nothing held back
        assert sup.state is can.BusState.PASSIVE
        for _ in range(3):
            peer.send(error_frame(bs.CAN_ERR_BUSOFF))
        peer.send(data(0x102))
        assert [m.arbitration_id for m in drain(sup)] == [0x102]
        report = bus_report(sup)
        assert report["state"] == "bus_off" and sup.state is can.BusState.ERROR
        assert report["bus_off_events"] == 1 and report["error_frames"] == 5
        assert report["bus_errors_by_class"] == {"bus_off": 3, "error_passive": 1, "protocol_error": 1,
                                                 "bus_error": 1}
        peer.send(error_frame(bs.CAN_ERR_RESTARTED))
        assert drain(sup) == [] and bus_report(sup)["state"] == "error_active" and sup.reopens == 0
    bus_off_logs = [r for r in caplog.records if ": bus-off (from" in r.getMessage()]
    assert len(bus_off_logs) == 1                                         # reported once


def test_error_frames_can_be_passed_on_for_a_logger(channel, peer):
    with virtual(channel, pass_error_frames=True) as sup:
        peer.send(error_frame(bs.CAN_ERR_ACK))
        got = sup.recv(1.0)
        assert got is not None and got.is_error_frame and sup.errors.errors_by_class["ack_missing"] == 1


def test_a_bus_off_the_interface_does_not_restart_is_recovered_by_a_reopen(channel, peer):
    with virtual(channel, bus_off_wait=0.0, first_retry=0.0) as sup:
        first = sup.wrapped
        peer.send(error_frame(bs.CAN_ERR_BUSOFF))
        drain(sup)
        assert sup.errors.bus_off_events == 1
        for _ in range(5):
            sup.recv(0.0)
            if sup.reopens:
                break
        assert sup.reopens == 1 and sup.wrapped is not first and first._is_shutdown
        assert bus_report(sup)["state"] == "error_active" and sup.errors.bus_off_recoveries == 1
        peer.send(data(0x200))
        assert sup.recv(1.0).arbitration_id == 0x200


class ReportingBus(can.BusABC):
    """A virtual bus that reports a controller state, as ixxat's does (ERROR: bus-off):
    the test's stand-in for hardware that tells its state through ``bus.state``."""

    reported = can.BusState.ACTIVE

    def __init__(self, inner: can.BusABC) -> None:
        self.inner = inner
        super().__init__(channel=None)

    def _recv_internal(self, timeout):
        return self.inner.recv(timeout), True

    def send(self, msg, timeout=None):
        self.inner.send(msg, timeout)

    @property
    def state(self):
        return ReportingBus.reported

    def shutdown(self):
        super().shutdown()
        self.inner.shutdown()


def test_a_bus_off_the_interface_reports_through_its_state(channel):
    ReportingBus.reported = can.BusState.ACTIVE
    with virtual(channel, bus_off_wait=60.0, state_poll=0.0, opener=lambda s: ReportingBus(open_bus(s))) as sup:
        sup.recv(0.0)
        assert bus_report(sup)["state"] == "error_active"
        ReportingBus.reported = can.BusState.ERROR
        sup.recv(0.0)
        sup.recv(0.0)
        assert bus_report(sup)["state"] == "bus_off" and sup.errors.bus_off_events == 1
        ReportingBus.reported = can.BusState.ACTIVE
        sup.recv(0.0)
        assert bus_report(sup)["state"] == "error_active" and sup.errors.bus_off_recoveries == 1
        assert sup.reopens == 0
