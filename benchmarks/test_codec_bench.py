"""pytest-benchmark figures for the codec (no timed asserts).

    pytest benchmarks/test_codec_bench.py --benchmark-enable [--benchmark-json FILE]

"fast" is ``Codec()`` (the functions generated from the DBC); "cantools" is the
oracle of the tests (``tests/codec_oracle.py``: cantools' ``Message.encode``/``decode``
and ``cantools.autosar``'s CRC behind the same API); the summary at the end of the
run lists cantools / fast for each pair. ``test_can_message`` compares
``Codec.can_message`` (frame kind from the DBC) with building the ``can.Message``
by hand as the nodes did, the cost each node pays per frame it sends.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import cantools.autosar
import pytest

from abs_common.codec import Codec, crc8_profile2, default_codec
from abs_common.frames import AbsMode, SensorReading, SlipTargetHint, ValveCommand
from abs_common.health import ReceiveHealth

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))     # the oracle lives with the tests
from codec_oracle import OracleCodec

CODECS: dict[str, Codec] = {"fast": default_codec(), "cantools": OracleCodec()}
READING = SensorReading(123.45, 7.5e6, 33.3)
COMMAND = ValveCommand(0.25, 0.6, AbsMode.ACTIVE)
HINT = SlipTargetHint(0.16, 3)
SAMPLES = {"PlantSensors": READING, "ValveCommand": COMMAND, "SlipTarget": HINT}
VALUES: dict[str, dict[str, Any]] = {
    "PlantSensors": {"wheel_speed": 123.45, "chamber_pressure": 7.5e6, "vehicle_speed": 33.3},
    "ValveCommand": {"inlet_valve_duty": 0.25, "outlet_valve_duty": 0.6, "ecu_mode": 1, "sensor_counter_echo": 5},
    "SlipTarget": {"slip_target": 0.16, "surface": 3},
}


def _encode(codec: Codec, name: str) -> Callable[[], bytes]:
    """The frames helper the nodes call for the message."""
    if name == "PlantSensors":
        return lambda: codec.encode_sensor_reading(READING, 5)
    if name == "ValveCommand":
        return lambda: codec.encode_valve_command(COMMAND, 5, 5)
    return lambda: codec.encode_slip_target(HINT, 5)


@pytest.mark.parametrize("name", list(SAMPLES))
@pytest.mark.parametrize("path", list(CODECS))
def test_encode(bench, path, name):
    bench(_encode(CODECS[path], name))


@pytest.mark.parametrize("name", list(SAMPLES))
@pytest.mark.parametrize("path", list(CODECS))
def test_encode_mapping(bench, path, name):
    """``Codec.encode(name, values, counter)``: the strict key check, then the same function."""
    codec = CODECS[path]
    bench(codec.encode, name, VALUES[name], 5)


@pytest.mark.parametrize("name", list(SAMPLES))
@pytest.mark.parametrize("path", list(CODECS))
def test_decode(bench, path, name):
    codec = CODECS[path]
    payload = _encode(codec, name)()
    bench(codec.decode, codec.frame_id(name), payload)


@pytest.mark.parametrize("name", list(SAMPLES))
@pytest.mark.parametrize("path", list(CODECS))
def test_round_trip(bench, path, name):
    codec = CODECS[path]
    encode = _encode(codec, name)
    frame_id = codec.frame_id(name)
    bench(lambda: codec.decode(frame_id, encode()))


@pytest.mark.parametrize("kind", ["SensorReading", "ValveCommand"])
def test_quantise(bench, kind):
    """What the offline simulation pays per value to reproduce the bus."""
    bench(default_codec().quantise, READING if kind == "SensorReading" else COMMAND)


@pytest.mark.parametrize("path", ["fast", "cantools"])
def test_crc(bench, path):
    """Profile 2 CRC over 7 bytes + data ID: the codec's table (fast) and cantools.autosar."""
    codec = default_codec()
    payload = codec.encode("PlantSensors", VALUES["PlantSensors"], 5)
    data_id = codec.data_id("PlantSensors")
    crc = crc8_profile2 if path == "fast" else cantools.autosar.compute_profile2_crc
    bench(crc, payload, data_id)


@pytest.mark.parametrize("how", ["direct", "codec"])
def test_can_message(bench, how):
    """A ValveCommand frame: ``can.Message(arbitration_id=…, data=…, is_extended_id=False)``
    as the nodes built it, against ``Codec.can_message`` (ID and kind from the DBC)."""
    codec = default_codec()
    data = codec.encode_valve_command(COMMAND, 5, 5)
    if how == "direct":
        frame_id = codec.frame_id("ValveCommand")
        bench(lambda: can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
    else:
        bench(codec.can_message, "ValveCommand", data)


def test_health_accept(bench):
    """ReceiveHealth.accept of a fresh PlantSensors frame (decode, CRC, counter modulo the DBC's)."""
    codec = default_codec()
    health = ReceiveHealth(codec, ("PlantSensors",))
    frames = [codec.can_message("PlantSensors", codec.encode_sensor_reading(READING, c))
              for c in range(codec.counter_modulus("PlantSensors"))]
    state = {"i": 0, "now": 0.0}

    def accept() -> None:
        state["i"] += 1
        state["now"] += 1e-3
        health.accept(frames[state["i"] % len(frames)], state["now"])

    bench(accept)
