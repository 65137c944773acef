"""The codec: golden bytes, the generated path against cantools for every message,
strict encoding, and a decoder that reports instead of raising.

The "cantools" parametrisation runs the same tests on ``codec_oracle.OracleCodec``,
a Codec on cantools' own encode/decode and cantools.autosar's CRC: the generated
functions are proven byte-equal to cantools' for every message."""

from __future__ import annotations

import math

import can
import cantools
import cantools.autosar
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from abs_common.codec import (SCHEMA, Codec, Decoded, FrameLengthError, FrameSpec, UnknownFrameError,
                              crc8_profile2, default_codec)
from abs_common.codec.generate import compile_fast, layout_of
from abs_common.errors import CodecError
from abs_common.frames import BASE_BRAKING, AbsMode, PlantTruth, SensorReading, SlipTargetHint, ValveCommand
from abs_common.wire import SurfaceCode
from codec_oracle import OracleCodec, fd_and_extended_copy

FAST = Codec()
SLOW = OracleCodec()
DB = FAST.database
MESSAGES = sorted(SCHEMA)


@pytest.fixture(params=[True, False], ids=["fast", "cantools"])
def codec(request):
    return FAST if request.param else SLOW


def cantools_encode(name: str, values: dict, counter: int | None) -> bytes:
    """The reference: cantools' strict encode plus cantools.autosar's profile 2 CRC."""
    message = DB.get_message_by_name(name)
    data = dict(values)
    if counter is not None:
        data[f"{name}_CRC"] = 0
        data[f"{name}_Counter"] = counter
    payload = message.encode(data, strict=True)
    if counter is not None:
        payload = bytes(cantools.autosar.apply_profile2_crc(payload, message.dbc.attributes["E2EDataID"].value))
    return payload


# ------------------------------------------------------------------ golden bytes

GOLDEN = [
    ("PlantSensors", {"wheel_speed": 0, "chamber_pressure": 0, "vehicle_speed": 0}, 0, "9e00000000000000"),
    ("PlantSensors", {"wheel_speed": 134.2, "chamber_pressure": 7.5e6, "vehicle_speed": 40.26}, 5,
     "b2056c344c1dba0f"),
    ("PlantSensors", {"wheel_speed": 600, "chamber_pressure": 25e6, "vehicle_speed": 100}, 15, "4f0f60eaa8611027"),
    ("ProductionSensors", {"wheel_edge_count": 0, "wheel_edge_age": 0.065535, "brake_pressure": 0,
                           "longitudinal_acceleration": 0}, 0, "ce00f0ff0f000000"),
    ("ProductionSensors", {"wheel_edge_count": 137, "wheel_edge_age": 0.000523, "brake_pressure": 655 * 25e6 / 4095,
                           "longitudinal_acceleration": -7.654}, 7, "ac97b820f0281ae2"),
    ("ProductionSensors", {"wheel_edge_count": 255, "wheel_edge_age": 0, "brake_pressure": 25e6,
                           "longitudinal_acceleration": -32.768}, 15, "bdff0f00f0ff0080"),
    ("ValveCommand", {"inlet_valve_duty": 1.0, "outlet_valve_duty": 0.0, "ecu_mode": 3, "sensor_counter_echo": 0},
     0, "3430e80300"),
    ("ValveCommand", {"inlet_valve_duty": 0.25, "outlet_valve_duty": 0.6, "ecu_mode": 1, "sensor_counter_echo": 5},
     6, "d416fa6059"),
    ("ValveCommand", {"inlet_valve_duty": 0.0, "outlet_valve_duty": 1.0, "ecu_mode": 2, "sensor_counter_echo": 15},
     15, "4d2f00a0ff"),
    ("SlipTarget", {"slip_target": 0.0, "surface": 0}, 0, "f3000000"),
    ("SlipTarget", {"slip_target": 0.16, "surface": 3}, 9, "c539a000"),
    ("SlipTarget", {"slip_target": 1.0, "surface": 5}, 15, "845fe803"),
    ("EcuStatus1", {"z1": 0, "z2": 0, "d1_estimate": 0, "d2_estimate": 0}, None, "0000000000000000"),
    ("EcuStatus1", {"z1": -12.34, "z2": 1.5e6, "d1_estimate": -250.5, "d2_estimate": 1.2e9}, None,
     "2efbdc0537f6e02e"),
    ("EcuStatus1", {"z1": -320, "z2": 32e6, "d1_estimate": 3200, "d2_estimate": -3.2e9}, None, "0083007d007d0083"),
    ("EcuStatus2", {"theta_norm": 0, "loop_overruns": 0, "fault_flags": 0, "dtc": 0, "e2e_errors": 0,
                    "unknown_frames": 0, "bus_errors": 0}, None, "0000000000000000"),
    ("EcuStatus2", {"theta_norm": 123.4, "loop_overruns": 7, "fault_flags": 0b1000_0001, "dtc": 1, "e2e_errors": 3,
                    "unknown_frames": 255, "bus_errors": 9}, None, "d20407810103ff09"),
    ("PlantTruth", {"slip": 0, "friction": 0, "surface": 0, "wheel_cylinder_pressure": 0, "vehicle_distance": 0},
     None, "0000000000000000"),
    ("PlantTruth", {"slip": 0.1234, "friction": -0.85, "surface": 3, "wheel_cylinder_pressure": 6.2e6,
                    "vehicle_distance": 42.42}, None, "d2842b0f0e461202"),
    ("PlantTruth", {"slip": 1, "friction": 2, "surface": 5, "wheel_cylinder_pressure": 25e6,
                    "vehicle_distance": 5000}, None, "1027f4156a1824f4"),
    ("PlantStatus", {"valve_timeouts": 0, "e2e_errors": 0, "unknown_frames": 0, "plant_mode": 0, "fault_flags": 0},
     None, "00000000"),
    ("PlantStatus", {"valve_timeouts": 2, "e2e_errors": 17, "unknown_frames": 255, "plant_mode": 2,
                     "fault_flags": 0b0001}, None, "0211ff12"),
]


def test_golden_table_covers_every_message():
    assert {row[0] for row in GOLDEN} == set(SCHEMA)


@pytest.mark.parametrize("name, values, counter, expected", GOLDEN,
                         ids=[f"{row[0]}-{i}" for i, row in enumerate(GOLDEN)])
def test_golden_bytes(codec, name, values, counter, expected):
    payload = codec.encode(name, values, counter)
    assert payload.hex() == expected
    assert payload == cantools_encode(name, values, counter)
    decoded = codec.decode(codec.frame_id(name), bytes.fromhex(expected))
    assert decoded.name == name and decoded.ok
    assert decoded.counter == counter
    assert decoded.crc_ok is (None if counter is None else True)
    for key, value in values.items():
        assert decoded.values[key] == pytest.approx(value, abs=1e-9 * max(1.0, abs(value)))


# ------------------------------------------------- generated path == cantools

def _signal_values(name: str):
    """A strategy of in-range physical values for every signal ``encode`` takes."""
    message = DB.get_message_by_name(name)
    fields = {}
    for signal_name in FAST.signals(name):
        signal = message.get_signal_by_name(signal_name)
        lo, hi = signal.minimum, signal.maximum
        conv = signal.conversion
        if conv.scale == 1 and conv.offset == 0:
            fields[signal_name] = st.integers(int(lo), int(hi))
        else:
            on_grid = st.integers(round((lo - conv.offset) / conv.scale), round((hi - conv.offset) / conv.scale)) \
                .map(lambda r, c=conv: r * c.scale + c.offset)
            half_step = on_grid.map(lambda v, c=conv: v + c.scale / 2)       # rounding ties
            anywhere = st.floats(lo, hi, allow_nan=False, allow_infinity=False)
            fields[signal_name] = st.one_of(anywhere, on_grid, half_step).filter(lambda v, a=lo, b=hi: a <= v <= b)
    return st.fixed_dictionaries(fields)


def _counter(name: str):
    return st.integers(0, 15) if FAST.is_protected(name) else st.none()


@pytest.mark.slow
@pytest.mark.parametrize("name", MESSAGES)
@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_fast_bytes_equal_cantools_bytes(name, data):
    values = data.draw(_signal_values(name))
    counter = data.draw(_counter(name))
    expected = cantools_encode(name, values, counter)
    assert FAST.encode(name, values, counter) == expected
    assert SLOW.encode(name, values, counter) == expected


@pytest.mark.slow
@pytest.mark.parametrize("name", MESSAGES)
@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_round_trip_within_half_a_scale_step(name, data):
    values = data.draw(_signal_values(name))
    counter = data.draw(_counter(name))
    message = DB.get_message_by_name(name)
    for codec in (FAST, SLOW):
        decoded = codec.decode(message.frame_id, codec.encode(name, values, counter))
        assert decoded.ok and decoded.counter == counter
        for key, value in values.items():
            scale = message.get_signal_by_name(key).conversion.scale
            assert abs(decoded.values[key] - value) <= scale / 2 * (1 + 1e-6), key


@pytest.mark.parametrize("name", MESSAGES)
@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_arbitrary_payloads_decode_without_exception(name, data):
    message = DB.get_message_by_name(name)
    payload = data.draw(st.binary(min_size=message.length, max_size=message.length))
    fast = FAST.decode(message.frame_id, payload)
    slow = SLOW.decode(message.frame_id, bytearray(payload))       # python-can hands over bytearrays
    assert fast == slow
    assert fast.values == message.decode(payload, decode_choices=False)
    if FAST.is_protected(name):
        assert fast.crc_ok == cantools.autosar.check_profile2_crc(payload, FAST.data_id(name))
        assert fast.counter == payload[1] & 0x0F
    else:
        assert fast.crc_ok is None and fast.counter is None
    # in_range agrees with what the strict encoder accepts.
    data_values = {k: fast.values[k] for k in FAST.signals(name)}
    try:
        FAST.encode(name, data_values, 0 if FAST.is_protected(name) else None)
        accepted = True
    except CodecError:
        accepted = False
    assert fast.in_range == accepted
    assert (FAST.out_of_range(fast) == ()) == fast.in_range


@pytest.mark.parametrize("name", ["PlantSensors", "ValveCommand", "SlipTarget"])
@settings(max_examples=100, deadline=None)
@given(data=st.data())
def test_any_single_bit_flip_is_reported_as_a_crc_mismatch(name, data):
    values = data.draw(_signal_values(name))
    payload = bytearray(FAST.encode(name, values, data.draw(st.integers(0, 15))))
    bit = data.draw(st.integers(0, 8 * len(payload) - 1))
    payload[bit // 8] ^= 1 << (bit % 8)
    for codec in (FAST, SLOW):
        decoded = codec.decode(codec.frame_id(name), payload)
        assert decoded.crc_ok is False and not decoded.ok


@settings(max_examples=500, deadline=None)
@given(payload=st.binary(min_size=2, max_size=8), data_id=st.integers(0, 255))
def test_table_crc_equals_cantools_autosar(payload, data_id):
    assert crc8_profile2(payload, data_id) == cantools.autosar.compute_profile2_crc(payload, data_id)


def test_generated_code_handles_motorola_signed_and_offset_signals(tmp_path):
    """The generator against cantools on layouts the rig's DBC does not use."""
    text = """VERSION ""
BU_: A B
BO_ 1 Mixed: 8 A
 SG_ be_unsigned : 7|12@0+ (0.5,-100) [-100|1947.5] "x" B
 SG_ be_signed : 11|9@0- (0.25,0) [-64|63.75] "x" B
 SG_ le_signed : 26|13@1- (3,7) [-12281|12292] "x" B
 SG_ le_bit : 39|1@1+ (1,0) [0|1] "x" B
 SG_ be_wide : 47|16@0+ (1,0) [0|65535] "x" B
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;
BA_DEF_DEF_ "GenMsgCycleTime" 10;
"""
    db = cantools.database.load_string(text, database_format="dbc", strict=True)
    layouts = tuple(layout_of(m) for m in db.messages)
    compiled = compile_fast(layouts)[0]
    message = db.messages[0]

    @settings(max_examples=500, deadline=None)
    @given(payload=st.binary(min_size=8, max_size=8))
    def check(payload):
        decoded = compiled.decode(payload)
        reference = message.decode(payload, decode_choices=False)
        assert decoded.values == reference
        data = dict(reference)
        assert compiled.encode_map(data, None) == message.encode(data, strict=True)

    check()


def test_rounding_is_cantools_rounding():
    """Ties and near-ties on every scaled signal give cantools' raw values."""
    for name in MESSAGES:
        message = DB.get_message_by_name(name)
        for signal_name in FAST.signals(name):
            signal = message.get_signal_by_name(signal_name)
            scale = signal.conversion.scale
            for raw in (0, 1, 2, 3, 7, 500, 999):
                for frac in (0.5, 0.4999999999, 0.5000000001, -0.5):
                    value = (raw + frac) * scale + signal.conversion.offset
                    if not signal.minimum <= value <= signal.maximum:
                        continue
                    values = {**FAST.start_values(name), signal_name: value}
                    counter = 3 if FAST.is_protected(name) else None
                    assert FAST.encode(name, values, counter) == cantools_encode(name, values, counter), \
                        (name, signal_name, value)


# --------------------------------------------------------------- strict encode

def _out_of_range_cases():
    for name in MESSAGES:
        message = DB.get_message_by_name(name)
        for signal_name in FAST.signals(name):
            signal = message.get_signal_by_name(signal_name)
            step = signal.conversion.scale
            yield name, signal_name, signal.maximum + step
            yield name, signal_name, signal.minimum - step


@pytest.mark.parametrize("name, signal_name, value", list(_out_of_range_cases()))
def test_out_of_range_raises_naming_message_and_signal(codec, name, signal_name, value):
    values = {**codec.start_values(name), signal_name: value}
    counter = 0 if codec.is_protected(name) else None
    with pytest.raises(CodecError, match=f'signal "{signal_name}" value .* in message "{name}", but got') as info:
        codec.encode(name, values, counter)
    with pytest.raises(cantools.database.EncodeError) as reference:
        cantools_encode(name, values, counter)
    assert str(info.value) == str(reference.value)        # cantools' words exactly


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, "1.0", None, b"\x01"])
def test_non_numbers_raise_naming_the_signal(codec, bad):
    values = {"wheel_speed": bad, "chamber_pressure": 0.0, "vehicle_speed": 0.0}
    with pytest.raises(CodecError, match='signal "wheel_speed"'):
        codec.encode("PlantSensors", values, 0)


def test_just_beyond_max_within_cantools_tolerance_is_accepted(codec):
    values = {"slip_target": 1.0 + 1e-12, "surface": 0}
    assert codec.encode("SlipTarget", values, 0) == cantools_encode("SlipTarget", values, 0)


def test_missing_and_extra_signals_raise(codec):
    with pytest.raises(CodecError, match="missing vehicle_speed"):
        codec.encode("PlantSensors", {"wheel_speed": 1.0, "chamber_pressure": 0.0}, 0)
    with pytest.raises(CodecError, match="codec fills the E2E CRC and counter"):
        codec.encode("PlantSensors", {"wheel_speed": 1.0, "chamber_pressure": 0.0, "vehicle_speed": 0.0,
                                      "PlantSensors_Counter": 1}, 0)
    with pytest.raises(CodecError, match="wheel_sped"):
        codec.encode("PlantSensors", {"wheel_sped": 1.0, "chamber_pressure": 0.0, "vehicle_speed": 0.0}, 0)
    with pytest.raises(CodecError, match="no message 'Nope'"):
        codec.encode("Nope", {}, None)


@pytest.mark.parametrize("counter", [-1, 16, 3.0, None, "1"])
def test_bad_alive_counter_raises(codec, counter):
    with pytest.raises(CodecError, match='alive counter of message "SlipTarget"'):
        codec.encode("SlipTarget", {"slip_target": 0.1, "surface": 1}, counter)


def test_counter_on_unprotected_message_raises(codec):
    with pytest.raises(CodecError, match="no E2E alive counter"):
        codec.encode("PlantStatus", dict.fromkeys(codec.signals("PlantStatus"), 0), 1)


def test_counter_modulus_is_the_dbc_counter_width(codec):
    for name in MESSAGES:
        message = DB.get_message_by_name(name)
        if codec.is_protected(name):
            width = message.get_signal_by_name(f"{name}_Counter").length
            assert codec.counter_modulus(name) == 1 << width == 16 == codec.frame_spec(name).counter_modulus
        else:
            with pytest.raises(CodecError, match="no E2E alive counter"):
                codec.counter_modulus(name)
            assert codec.frame_spec(name).counter_modulus is None


def test_the_counter_range_follows_the_modulus(codec):
    modulus = codec.counter_modulus("SlipTarget")
    codec.encode("SlipTarget", {"slip_target": 0.1, "surface": 1}, modulus - 1)
    with pytest.raises(CodecError, match=f"0..{modulus - 1}, but got {modulus}"):
        codec.encode("SlipTarget", {"slip_target": 0.1, "surface": 1}, modulus)


# ------------------------------------------------------- the receive contract

def test_unknown_id_raises_unknown_frame_error(codec):
    with pytest.raises(UnknownFrameError):
        codec.decode(0x7FF, bytes(8))
    assert issubclass(UnknownFrameError, CodecError)


@pytest.mark.parametrize("name", MESSAGES)
def test_wrong_length_raises_frame_length_error(codec, name):
    message = DB.get_message_by_name(name)
    for length in (0, message.length - 1, message.length + 1):
        if 0 <= length <= 8 and length != message.length:
            with pytest.raises(FrameLengthError, match=name):
                codec.decode(message.frame_id, bytes(length))
    assert issubclass(FrameLengthError, CodecError)


def test_out_of_range_frame_is_reported_not_raised(codec):
    payload = bytearray(codec.encode_valve_command(BASE_BRAKING, 0, 0))
    payload[1] |= 0xF0                                   # ecu_mode 15: not a mode
    payload[0] = cantools.autosar.compute_profile2_crc(bytes(payload), codec.data_id("ValveCommand"))
    decoded = codec.decode(codec.frame_id("ValveCommand"), payload)
    assert decoded.crc_ok is True and decoded.in_range is False and not decoded.ok
    assert codec.out_of_range(decoded) == ("ecu_mode",)
    with pytest.raises(CodecError, match="ecu_mode"):
        codec.valve_command(decoded)


def test_decode_message_checks_the_frame_kind(codec):
    data = codec.encode_sensor_reading(SensorReading(10.0, 1e6, 3.0), 4)
    msg = codec.can_message("PlantSensors", data)
    assert msg.arbitration_id == 0x100 and not msg.is_extended_id
    assert codec.decode_message(msg).counter == 4
    for bad in (can.Message(arbitration_id=0x100, data=data, is_extended_id=True),
                can.Message(arbitration_id=0x100, is_remote_frame=True, dlc=8, is_extended_id=False),
                can.Message(arbitration_id=0x100, is_error_frame=True, is_extended_id=False)):
        with pytest.raises(UnknownFrameError):
            codec.decode_message(bad)


def test_an_fd_frame_with_a_classical_message_id_is_unknown(codec):
    data = codec.encode_sensor_reading(SensorReading(10.0, 1e6, 3.0), 4)
    with pytest.raises(UnknownFrameError):
        codec.decode_message(can.Message(arbitration_id=0x100, data=data, is_extended_id=False, is_fd=True))


def test_frame_specs_come_from_the_dbc(codec):
    assert set(codec.frame_specs) == set(MESSAGES)
    for name in MESSAGES:
        message = DB.get_message_by_name(name)
        spec = codec.frame_spec(name)
        assert isinstance(spec, FrameSpec) and spec.name == name
        assert (spec.frame_id, spec.length, spec.is_extended_id, spec.is_fd) == \
            (message.frame_id, message.length, message.is_extended_frame, message.is_fd)
        assert spec.bitrate_switch is False                # classical frames never switch
        assert spec.cycle_time == message.cycle_time / 1000 == codec.cycle_time(name)
        assert spec.data_id == codec.data_id(name)
    with pytest.raises(CodecError, match="no message 'Nope'"):
        codec.frame_spec("Nope")


@pytest.mark.parametrize("name", MESSAGES)
def test_can_message_is_the_frame_the_dbc_describes(codec, name):
    values = codec.start_values(name)
    data = codec.encode(name, values, 3 if codec.is_protected(name) else None)
    msg = codec.can_message(name, data, timestamp=12.5)
    spec = codec.frame_spec(name)
    assert (msg.arbitration_id, msg.is_extended_id, msg.is_fd, msg.bitrate_switch) == \
        (spec.frame_id, spec.is_extended_id, spec.is_fd, spec.bitrate_switch)
    assert bytes(msg.data) == data and msg.dlc == spec.length and msg.timestamp == 12.5
    assert not msg.is_remote_frame and not msg.is_error_frame
    assert codec.decode_message(msg).name == name
    with pytest.raises(CodecError, match="no message 'Nope'"):
        codec.can_message("Nope", data)


def _attributes(msg: can.Message) -> tuple:
    return (msg.timestamp, msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.is_error_frame,
            msg.channel, msg.dlc, bytes(msg.data), msg.is_fd, msg.is_rx, msg.bitrate_switch,
            msg.error_state_indicator)


@pytest.mark.parametrize("positional", [True, False], ids=["positional", "keywords"])
def test_can_message_equals_the_message_built_with_keywords(tmp_path, monkeypatch, positional):
    """Both ways of building the frame (by position where python-can's order is the
    expected one, else by keyword) give python-can's own message, every attribute."""
    from abs_common.codec import runtime

    assert runtime._POSITIONAL            # python-can 4.x: the quick way is the one in use
    monkeypatch.setattr(runtime, "_POSITIONAL", positional)
    codec = Codec(fd_and_extended_copy(tmp_path))
    for name in MESSAGES:
        spec = codec.frame_spec(name)
        data = bytes(range(spec.length))
        expected = can.Message(timestamp=3.25, arbitration_id=spec.frame_id, is_extended_id=spec.is_extended_id,
                               data=data, is_fd=spec.is_fd, bitrate_switch=spec.bitrate_switch)
        assert _attributes(codec.can_message(name, data, timestamp=3.25)) == _attributes(expected), name


def test_frame_kind_extended_and_fd_as_the_dbc_says(tmp_path):
    codec = Codec(fd_and_extended_copy(tmp_path))
    kinds = {name: codec.frame_spec(name)[3:6] for name in MESSAGES}
    assert kinds["PlantTruth"] == (True, False, False)
    assert kinds["EcuStatus1"] == (False, True, True)
    assert kinds["EcuStatus2"] == (False, True, False)
    assert all(kind == (False, False, False) for name, kind in kinds.items()
               if name not in ("PlantTruth", "EcuStatus1", "EcuStatus2"))
    for name in ("PlantTruth", "EcuStatus1", "EcuStatus2"):
        values = FAST.start_values(name)
        data = codec.encode(name, values)
        assert data == FAST.encode(name, values)              # the kind changes the frame, not the payload
        msg = codec.can_message(name, data)
        assert (msg.is_extended_id, msg.is_fd, msg.bitrate_switch) == kinds[name]
        assert codec.decode_message(msg).name == name
        wrong = can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=not msg.is_extended_id,
                            is_fd=msg.is_fd)
        with pytest.raises(UnknownFrameError):
            codec.decode_message(wrong)
        if msg.is_fd:
            classical = can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=False)
            with pytest.raises(UnknownFrameError):
                codec.decode_message(classical)


def test_decoded_is_cheap_and_immutable():
    decoded = FAST.decode(0x100, bytes(8))
    assert isinstance(decoded, Decoded) and isinstance(decoded, tuple)
    with pytest.raises(AttributeError):
        decoded.crc_ok = True


# ----------------------------------------------------------- frames helpers

def test_sensor_reading_round_trip(codec):
    reading = SensorReading(wheel_speed=134.2, chamber_pressure=7.5e6, vehicle_speed=40.26)
    decoded = codec.decode(codec.frame_id("PlantSensors"), codec.encode_sensor_reading(reading, 7))
    assert decoded.counter == 7 and decoded.ok
    assert codec.sensor_reading(decoded) == reading


def test_valve_command_round_trip_with_echo(codec):
    command = ValveCommand(inlet_duty=0.25, outlet_duty=0.6, mode=AbsMode.ACTIVE)
    decoded = codec.decode(codec.frame_id("ValveCommand"), codec.encode_valve_command(command, 2, 9))
    assert codec.valve_command(decoded) == command
    assert decoded.values["sensor_counter_echo"] == 9 and decoded.counter == 2
    assert isinstance(codec.valve_command(decoded).mode, AbsMode)


def test_slip_target_round_trip(codec):
    hint = SlipTargetHint(slip_target=0.08, surface_code=SurfaceCode.WET)
    decoded = codec.decode(codec.frame_id("SlipTarget"), codec.encode_slip_target(hint, 1))
    assert codec.slip_target_hint(decoded) == hint
    assert codec.slip_target_hint(decoded).surface_code is SurfaceCode.WET


def test_plant_truth_encode(codec):
    truth = PlantTruth(time=1.0, slip=0.1234, friction=-0.85, surface_code=3, surface_name="dry",
                       wheel_cylinder_pressure=6.2e6, caliper_momentum=0.0, caliper_displacement=0.0,
                       distance=42.42, vehicle_speed=20.0)
    assert codec.encode_plant_truth(truth).hex() == "d2842b0f0e461202"


def test_helpers_reject_the_wrong_frame(codec):
    decoded = codec.decode(codec.frame_id("SlipTarget"), codec.encode_slip_target(SlipTargetHint(0.1, 1), 0))
    with pytest.raises(CodecError, match="ValveCommand"):
        codec.valve_command(decoded)


def test_helpers_raise_codec_error_out_of_range(codec):
    with pytest.raises(CodecError, match="inlet_valve_duty"):
        codec.encode_valve_command(ValveCommand(1.2, 0.0), 0, 0)
    with pytest.raises(CodecError, match="wheel_speed"):
        codec.encode_sensor_reading(SensorReading(-1.0, 0.0, 0.0), 0)


@settings(max_examples=200, deadline=None)
@given(w=st.floats(0, 600), p=st.floats(0, 25e6), v=st.floats(0, 100),
       inlet=st.floats(0, 1), outlet=st.floats(0, 1), mode=st.sampled_from(list(AbsMode)))
def test_quantise_is_the_bus_and_idempotent(w, p, v, inlet, outlet, mode):
    reading = SensorReading(w, p, v)
    q = FAST.quantise(reading)
    assert q == SLOW.quantise(reading)
    assert FAST.quantise(q) == q
    assert abs(q.wheel_speed - w) <= 0.005 + 1e-9 and abs(q.chamber_pressure - p) <= 500 + 1e-6
    assert abs(q.vehicle_speed - v) <= 0.005 + 1e-9
    command = ValveCommand(inlet, outlet, mode)
    qc = FAST.quantise(command)
    assert qc == SLOW.quantise(command) and FAST.quantise(qc) == qc
    assert abs(qc.inlet_duty - inlet) <= 0.0005 + 1e-12 and qc.mode is mode
    hint = SlipTargetHint(inlet, 3)
    assert FAST.quantise(hint) == SLOW.quantise(hint)


def test_quantise_rejects_what_the_bus_cannot_carry():
    with pytest.raises(CodecError, match="wheel_speed"):
        FAST.quantise(SensorReading(700.0, 0.0, 0.0))
    with pytest.raises(CodecError):
        FAST.quantise(3.0)


# ------------------------------------------------------------------ accessors

def test_ids_and_periods_come_from_the_dbc(codec):
    assert dict(codec.frame_ids) == {m.name: m.frame_id for m in DB.messages}
    assert codec.frame_id("ValveCommand") == 0x110 and codec.name_of(0x110) == "ValveCommand"
    assert codec.cycle_time("PlantSensors") == 0.001 and codec.cycle_time("EcuStatus1") == 0.01
    assert codec.message("PlantTruth").frame_id == 0x400
    assert codec.signal_range("EcuStatus1", "z1") == (-320, 320)
    with pytest.raises(CodecError):
        codec.message("Nope")
    with pytest.raises(UnknownFrameError):
        codec.name_of(0x7FF)
    with pytest.raises(TypeError):
        codec.frame_ids["X"] = 1


def test_start_values(codec):
    start = codec.start_values("ValveCommand")
    assert start == {"ecu_mode": 3, "inlet_valve_duty": 1.0, "outlet_valve_duty": 0.0, "sensor_counter_echo": 0}


def test_saturate(codec):
    out = codec.saturate("EcuStatus1", {"z1": 1e9, "z2": math.nan, "d1_estimate": -1e9, "d2_estimate": 5.0})
    assert out == {"z1": 320, "z2": 0, "d1_estimate": -3200, "d2_estimate": 5.0}
    codec.encode("EcuStatus1", out)
    with pytest.raises(CodecError):
        codec.saturate("EcuStatus1", {"nope": 1.0})


def test_default_codec_is_shared_and_generated():
    assert default_codec() is default_codec() and type(default_codec()) is Codec
    assert "def decode_" in default_codec().generated_source("ValveCommand")


def test_generated_source_is_available():
    source = FAST.generated_source("PlantSensors")
    assert "def encode_" in source and "def decode_" in source
    assert SLOW.generated_source("PlantSensors") == ""            # the oracle generates nothing


def test_plant_truth_is_saturated_into_the_dbc_range_not_rejected():
    from abs_common.codec import default_codec
    from abs_common.frames import PlantTruth

    codec = default_codec()
    truth = PlantTruth(time=1.0, slip=1.5, friction=-3.0, surface_code=3, surface_name="dry",
                       wheel_cylinder_pressure=4e7, caliper_momentum=0.0, caliper_displacement=0.0,
                       distance=1e6, vehicle_speed=10.0)
    values = codec.decode(codec.frame_id("PlantTruth"), codec.encode_plant_truth(truth)).values
    assert values["slip"] == codec.signal_range("PlantTruth", "slip")[1]
    assert values["friction"] == codec.signal_range("PlantTruth", "friction")[0]
    assert values["wheel_cylinder_pressure"] == codec.signal_range("PlantTruth", "wheel_cylinder_pressure")[1]
    assert values["vehicle_distance"] == codec.signal_range("PlantTruth", "vehicle_distance")[1]
