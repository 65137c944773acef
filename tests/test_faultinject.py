"""The fault-injecting bus is a real ``can.BusABC``: python-can's filters, iteration,
Notifier, Logger and periodic sends work through it, and the faults apply to what
it sends (the faults themselves and the campaign are in test_faults.py)."""

from __future__ import annotations

import gc
import itertools
import time
import uuid

import can
import pytest

from abs_common.bus import SupervisedBus, bus_report
from abs_common.codec import default_codec
from abs_common.faultinject import Fault, FaultyBus

CODEC = default_codec()
SENSORS = CODEC.frame_id("PlantSensors")


class Clock:
    now = 0.0

    def __call__(self):
        return self.now


@pytest.fixture
def channel():
    return f"fib-{uuid.uuid4().hex[:8]}-x"


@pytest.fixture
def pair(channel):
    tx = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    rx = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    yield tx, rx
    tx.shutdown()
    rx.shutdown()


def sensors(counter: int = 0) -> can.Message:
    values = {"wheel_speed": 120.0, "chamber_pressure": 4e6, "vehicle_speed": 38.0}
    return CODEC.can_message("PlantSensors", CODEC.encode("PlantSensors", values, counter))


def plain(arbitration_id: int) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=b"\x01", is_extended_id=False)


def test_receive_side_filters_and_iteration_pass_through(pair):
    tx, rx = pair
    faulty = FaultyBus(rx, [], Clock())
    try:
        assert isinstance(faulty, can.BusABC) and faulty.bus is rx
        faulty.set_filters([{"can_id": SENSORS, "can_mask": 0x7FF, "extended": False}])
        assert rx.filters == faulty.filters                   # handed to the wrapped bus
        tx.send(plain(0x001))
        tx.send(sensors())
        assert next(iter(faulty)).arbitration_id == SENSORS
        assert faulty.recv(0.0) is None
    finally:
        faulty.shutdown()


def test_a_notifier_and_a_logger_see_what_arrives(pair, tmp_path):
    tx, rx = pair
    faulty = FaultyBus(rx, [], Clock())
    seen = can.BufferedReader()
    path = tmp_path / "faulty.blf"
    notifier = can.Notifier(faulty, [seen, can.Logger(str(path))], timeout=0.05)
    try:
        for i in range(3):
            tx.send(plain(0x10 + i))
        got = [seen.get_message(1.0) for _ in range(3)]
    finally:
        notifier.stop()
        faulty.shutdown()
    assert [m.arbitration_id for m in got] == [0x10, 0x11, 0x12]
    assert [m.arbitration_id for m in can.LogReader(str(path))] == [0x10, 0x11, 0x12]


def test_periodic_sends_go_through_the_faults(pair):
    tx, rx = pair
    clock = Clock()
    faulty = FaultyBus(tx, [Fault("drop", 0.0, 10.0)], clock)
    task = faulty.send_periodic(sensors(), 0.005)
    try:
        deadline = time.monotonic() + 10.0
        while faulty.stats.dropped < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        task.stop()
    assert faulty.stats.dropped >= 3 and rx.recv(0.0) is None   # every one dropped
    faulty.shutdown()


def test_shutdown_is_idempotent_and_closes_the_wrapped_bus(pair):
    tx, _ = pair
    faulty = FaultyBus(tx, [], Clock())
    faulty.shutdown()
    faulty.shutdown()
    assert tx._is_shutdown
    with pytest.raises(can.CanOperationError):
        faulty.send(plain(0x1))


def test_a_dropped_wrapper_leaves_the_wrapped_bus_open(pair):
    """The campaign makes short-lived wrappers around a bus that lives on: python-can's
    finaliser must not shut the wrapped bus down with the wrapper (it did, before
    BusWrapper.__del__)."""
    tx, rx = pair
    FaultyBus(tx, [], Clock())
    gc.collect()
    tx.send(plain(0x42))
    assert rx.recv(1.0).arbitration_id == 0x42


def test_faults_on_a_supervised_bus_and_its_report_through_the_wrapper(pair, channel):
    _, rx = pair
    clock = Clock()
    supervised = SupervisedBus({"interface": "virtual", "channel": channel, "ignore_config": True})
    faulty = FaultyBus(supervised, [Fault("duplicate", 0.0, 1.0)], clock)
    try:
        faulty.send(sensors())
        assert [m.arbitration_id for m in iter(lambda: rx.recv(0.05), None)] == [SENSORS, SENSORS]
        assert bus_report(faulty)["state"] == "error_active" and bus_report(faulty)["losses"] == 0
    finally:
        faulty.shutdown()
    assert supervised._is_shutdown


# -- the tone wheel's edge faults (ProductionSensors) ----------------------------------------

def _edge_run(pair, fault, speed=100.0, teeth=48, steps=400):
    """A wheel at ``speed`` rad/s: ProductionSensors frames each ms through a FaultyBus with
    ``fault``; the (count, age) pairs received, one per ms."""
    import math

    tx, rx = pair
    clock = Clock()
    bus = FaultyBus(tx, [fault], clock, codec=CODEC)
    pitch = 2 * math.pi / teeth
    out = []
    for k in range(steps):
        t = k * 1e-3
        clock.now = t
        edges = int(speed * t / pitch)
        age = round(t - edges * pitch / speed, 6)
        values = {"wheel_edge_count": edges % 256, "wheel_edge_age": age, "brake_pressure": 3e6,
                  "longitudinal_acceleration": -3.0}
        bus.send(CODEC.can_message("ProductionSensors", CODEC.encode("ProductionSensors", values, k % 16)))
        got = CODEC.decode(CODEC.frame_id("ProductionSensors"), bytes(rx.recv(1.0).data)).values
        out.append((int(got["wheel_edge_count"]), float(got["wheel_edge_age"])))
    return out


def _edges_in(pairs):
    return sum((b[0] - a[0]) % 256 for a, b in itertools.pairwise(pairs))


def test_edge_stop_freezes_the_count_while_the_age_grows(pair):
    out = _edge_run(pair, Fault("edge_stop", 0.1, 0.2, target="ProductionSensors"))
    inside = out[101:200]
    assert len({c for c, _ in inside}) == 1
    assert all(b[1] > a[1] or b[1] == 0.065535 for a, b in itertools.pairwise(inside))
    assert _edges_in(out[:100]) > 0 and _edges_in(out[201:]) > 0


def test_edge_rate_adds_the_edges_of_the_faster_wheel(pair):
    import math

    out = _edge_run(pair, Fault("edge_rate", 0.1, 0.3, target="ProductionSensors", amount=10.0, teeth=48))
    real = 0.2 * 100.0 / (2 * math.pi / 48)
    faster = _edges_in(out[100:300])
    assert faster == pytest.approx(real * 110.0 / 100.0, abs=2)


def test_edge_jitter_moves_edge_times_by_about_its_sigma(pair):
    clean = _edge_run(pair, Fault("edge_jitter", 10.0, 11.0, target="ProductionSensors", amount=0.009))
    jittered = _edge_run(pair, Fault("edge_jitter", 0.0, 1.0, target="ProductionSensors", amount=0.009))
    diffs = [abs(a[1] - b[1]) for a, b in zip(clean[10:], jittered[10:], strict=True) if a[0] == b[0]]
    period = 2 * 3.141592653589793 / 48 / 100.0
    assert [a[0] for a in clean] == [b[0] for b in jittered]
    assert 0.2 * 0.009 * period < sum(diffs) / len(diffs) < 3 * 0.009 * period


def test_an_edge_fault_on_another_frame_is_a_config_error():
    from abs_common.errors import ConfigError

    with pytest.raises(ConfigError, match="target"):
        Fault("edge_stop", target="PlantSensors")
