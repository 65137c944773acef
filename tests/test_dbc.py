"""The DBC: it loads strictly, every frame is fully specified, resolutions and
ranges meet the rig's needs, the bus load fits, and the schema check names what
a broken copy lacks."""

from __future__ import annotations

import logging
import math
import subprocess
import sys

import cantools
import pytest

from abs_common.busload import BUDGET_PERCENT, FrameBits, bus_load, frame_bits, worst_case_bits
from abs_common.codec import E2E_PROFILE, E2E_PROTECTED, SCHEMA, Codec, FrameKind
from abs_common.codec.schema import FD_LENGTHS
from abs_common.errors import DbcError
from abs_common.frames import BASE_BRAKING
from abs_common.params import SURFACES
from abs_common.wire import FLAG_TABLES, VALUE_TABLES, AbsMode, Dtc, EcuFault, PlantFault, PlantMode, SurfaceCode
from codec_oracle import fd_and_extended_copy
from dbc import dbc_path


def _start(signal):
    """Physical start value (GenSigStartValue is raw)."""
    return signal.conversion.raw_to_scaled(signal.raw_initial, decode_choices=False)


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(str(dbc_path()), strict=True)


def test_loads_strictly_without_warnings(caplog):
    with caplog.at_level(logging.DEBUG, logger="cantools"):
        cantools.database.load_file(str(dbc_path()), strict=True)
    assert [r for r in caplog.records if r.levelno >= logging.WARNING] == []


@pytest.mark.slow
def test_cantools_dump_is_clean():
    result = subprocess.run([sys.executable, "-m", "cantools", "dump", str(dbc_path())],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""
    for name in SCHEMA:
        assert f"Name:           {name}" in result.stdout


def test_nodes(db):
    assert sorted(node.name for node in db.nodes) == ["BENCH", "ECU", "PLANT"]


# name: (frame ID, DLC, cycle time ms, sender, receivers of the data signals)
FRAMES = {
    "PlantSensors": (0x100, 8, 1, "PLANT", {"ECU"}),
    "ValveCommand": (0x110, None, 1, "ECU", {"PLANT"}),
    "SlipTarget": (0x120, None, 10, "BENCH", {"ECU"}),
    "EcuStatus1": (0x300, None, 10, "ECU", None),
    "EcuStatus2": (0x301, None, 10, "ECU", None),
    "PlantTruth": (0x400, None, 10, "PLANT", None),
    "PlantStatus": (0x401, None, 10, "PLANT", None),
}


@pytest.mark.parametrize("name", FRAMES)
def test_frame_ids_periods_and_senders(db, name):
    frame_id, dlc, cycle, sender, receivers = FRAMES[name]
    message = db.get_message_by_name(name)
    assert message.frame_id == frame_id
    assert not message.is_extended_frame and frame_id < 0x800
    if dlc is not None:
        assert message.length == dlc
    assert message.cycle_time == cycle
    assert message.senders == [sender]
    if receivers is not None:
        for signal in message.signals:
            assert set(signal.receivers) == receivers, signal.name


def test_every_message_is_fully_specified(db):
    nodes = {node.name for node in db.nodes}
    for message in db.messages:
        assert message.cycle_time and message.cycle_time > 0, message.name
        assert message.send_type, message.name
        assert message.senders and set(message.senders) <= nodes, message.name
        assert message.comment, message.name
        for signal in message.signals:
            where = f"{message.name}.{signal.name}"
            assert signal.unit, where
            assert signal.minimum is not None and signal.maximum is not None, where
            assert signal.raw_initial is not None, where
            assert signal.minimum <= _start(signal) <= signal.maximum, where
            assert set(signal.receivers) <= nodes, where
            assert signal.byte_order == "little_endian", where


def test_dbc_matches_the_schema_exactly(db):
    """Every signal is one the code knows of (no undocumented extras)."""
    assert sorted(m.name for m in db.messages) == sorted(SCHEMA)
    for name, signals in SCHEMA.items():
        expected = set(signals)
        if name in E2E_PROTECTED:
            expected |= {f"{name}_CRC", f"{name}_Counter"}
        assert {s.name for s in db.get_message_by_name(name).signals} == expected, name


def test_smallest_dlc_that_fits(db):
    for message in db.messages:
        bits = sum(s.length for s in message.signals)
        if message.name == "PlantSensors":
            continue                        # fixed at 8 by the interface agreement
        assert message.length == math.ceil(bits / 8), message.name


# (message, signal): (unit, max scale, must cover [low, high], signed)
RANGES = {
    ("PlantSensors", "wheel_speed"): ("rad/s", 0.01, (0.0, 200.0), False),
    ("PlantSensors", "chamber_pressure"): ("Pa", 1000, (0.0, 20e6), False),
    ("PlantSensors", "vehicle_speed"): ("m/s", 0.01, (0.0, 100.0), False),
    ("ValveCommand", "inlet_valve_duty"): ("1", 0.001, (0.0, 1.0), False),
    ("ValveCommand", "outlet_valve_duty"): ("1", 0.001, (0.0, 1.0), False),
    ("SlipTarget", "slip_target"): ("1", 0.001, (0.0, 1.0), False),
    ("EcuStatus1", "z1"): ("rad/s", 0.01, (-300.0, 300.0), True),
    ("EcuStatus1", "z2"): ("Pa", 1000, (-25e6, 25e6), True),
    ("EcuStatus1", "d1_estimate"): ("rad/s^2", 0.1, (-3000.0, 3000.0), True),
    ("EcuStatus1", "d2_estimate"): ("Pa/s", 1e5, (-3e9, 3e9), True),
    ("EcuStatus2", "theta_norm"): ("rad/s^2", 0.1, (0.0, 3000.0), False),
    ("PlantTruth", "slip"): ("1", 1e-4, (0.0, 1.0), False),
    ("PlantTruth", "friction"): ("1", 0.001, (-1.0, 1.0), True),
    ("PlantTruth", "wheel_cylinder_pressure"): ("Pa", 1000, (0.0, 20e6), False),
    ("PlantTruth", "vehicle_distance"): ("m", 0.01, (0.0, 600.0), False),
}


@pytest.mark.parametrize("key", RANGES, ids=lambda k: ".".join(k))
def test_resolution_and_range(db, key):
    unit, max_scale, (low, high), signed = RANGES[key]
    signal = db.get_message_by_name(key[0]).get_signal_by_name(key[1])
    assert signal.unit == unit
    assert signal.conversion.offset == 0
    assert 0 < signal.conversion.scale <= max_scale
    assert signal.minimum <= low and signal.maximum >= high
    assert signal.is_signed == signed
    # The raw field can carry min and max.
    raw_lo = -(1 << (signal.length - 1)) if signed else 0
    raw_hi = (1 << (signal.length - 1)) - 1 if signed else (1 << signal.length) - 1
    assert raw_lo * signal.conversion.scale <= signal.minimum
    assert signal.maximum <= raw_hi * signal.conversion.scale + 1e-9


@pytest.mark.parametrize("name", E2E_PROTECTED)
def test_e2e_profile2_layout_and_attributes(db, name):
    message = db.get_message_by_name(name)
    crc = message.get_signal_by_name(f"{name}_CRC")
    counter = message.get_signal_by_name(f"{name}_Counter")
    assert (crc.start, crc.length, crc.is_signed) == (0, 8, False)
    assert (counter.start, counter.length, counter.is_signed) == (8, 4, False)
    assert message.dbc.attributes["E2EProfile"].value == E2E_PROFILE
    assert 0 <= message.dbc.attributes["E2EDataID"].value <= 255


def test_e2e_data_ids_are_distinct_and_only_on_control_frames(db):
    ids = {}
    for message in db.messages:
        profile = message.dbc.attributes.get("E2EProfile")
        if message.name in E2E_PROTECTED:
            ids[message.name] = message.dbc.attributes["E2EDataID"].value
        else:
            assert profile is None or profile.value == "", message.name
    assert len(set(ids.values())) == len(E2E_PROTECTED)


def test_small_fields(db):
    def sig(message, signal):
        return db.get_message_by_name(message).get_signal_by_name(signal)

    assert sig("ValveCommand", "ecu_mode").length == 4
    assert sig("ValveCommand", "sensor_counter_echo").length == 4
    assert sig("SlipTarget", "surface").length == 4
    assert sig("PlantTruth", "surface").length == 4
    assert sig("EcuStatus2", "dtc").length == 8
    assert sig("EcuStatus2", "fault_flags").length == len(EcuFault)
    assert sig("PlantStatus", "fault_flags").length == len(PlantFault)


def _table(db, message, signal):
    """The VAL_ table of a signal: raw value → description."""
    return {int(k): str(v) for k, v in db.get_message_by_name(message).get_signal_by_name(signal).choices.items()}


# Every enum of abs_common.wire and the signals whose VAL_ table it copies.
WIRE = [(AbsMode, [("ValveCommand", "ecu_mode")]), (PlantMode, [("PlantStatus", "plant_mode")]),
        (Dtc, [("EcuStatus2", "dtc")]), (EcuFault, [("EcuStatus2", "fault_flags")]),
        (PlantFault, [("PlantStatus", "fault_flags")]),
        (SurfaceCode, [("SlipTarget", "surface"), ("PlantTruth", "surface")])]


@pytest.mark.parametrize("enum_type, signals", WIRE, ids=[e.__name__ for e, _ in WIRE])
def test_wire_enums_equal_the_dbc_value_tables(db, enum_type, signals):
    """Every value and every name (the VAL_ description upper-cased), both ways."""
    for message, signal in signals:
        table = _table(db, message, signal)
        assert {m.value: m.name for m in enum_type} == {raw: text.upper() for raw, text in table.items()}
        assert (VALUE_TABLES | FLAG_TABLES)[(message, signal)] is enum_type
    assert {key for key, value in (VALUE_TABLES | FLAG_TABLES).items() if value is enum_type} == set(signals)


@pytest.mark.parametrize("flags, message", [(EcuFault, "EcuStatus2"), (PlantFault, "PlantStatus")])
def test_fault_flag_tables_name_one_bit_each(db, flags, message):
    """A flag's VAL_ entry is the value with only its bit set; the bits fill the signal from bit 0."""
    signal = db.get_message_by_name(message).get_signal_by_name("fault_flags")
    assert sorted(_table(db, message, "fault_flags")) == [1 << bit for bit in range(signal.length)]
    assert [m.value for m in flags] == [1 << bit for bit in range(signal.length)]
    assert signal.maximum == (1 << signal.length) - 1 == sum(m.value for m in flags)
    assert "VAL_" in signal.comment


def test_every_member_fits_its_signal_and_the_comment_names_the_enum(db):
    for (message, signal_name), enum_type in (VALUE_TABLES | FLAG_TABLES).items():
        signal = db.get_message_by_name(message).get_signal_by_name(signal_name)
        assert signal.minimum <= min(m.value for m in enum_type) <= max(m.value for m in enum_type) <= signal.maximum
        assert f"abs_common.wire.{enum_type.__name__}" in signal.comment, (message, signal_name)
    # Modes and surfaces: a value outside the table is out of range (Decoded.in_range is False).
    for key in (("ValveCommand", "ecu_mode"), ("PlantStatus", "plant_mode"), ("SlipTarget", "surface"),
                ("PlantTruth", "surface")):
        signal = db.get_message_by_name(key[0]).get_signal_by_name(key[1])
        assert signal.maximum == max(m.value for m in VALUE_TABLES[key])


def test_surface_codes_are_the_named_surfaces(db):
    assert {s.code: s.name for s in SURFACES.values()} == \
        {c.value: c.name.lower() for c in SurfaceCode if c not in (SurfaceCode.UNKNOWN, SurfaceCode.CUSTOM)}
    assert all(type(s.code) is SurfaceCode for s in SURFACES.values())


def test_valve_command_starts_at_base_braking(db):
    message = db.get_message_by_name("ValveCommand")
    start = {s.name: _start(s) for s in message.signals}
    assert start["inlet_valve_duty"] == BASE_BRAKING.inlet_duty
    assert start["outlet_valve_duty"] == BASE_BRAKING.outlet_duty
    assert start["ecu_mode"] == BASE_BRAKING.mode


def test_saturation_is_documented_on_diagnostic_frames(db):
    for name in ("EcuStatus1", "EcuStatus2", "PlantTruth", "PlantStatus"):
        assert "saturates" in db.get_message_by_name(name).comment


# ------------------------------------------------------------------ bus load

def test_frame_bits_formula():
    assert frame_bits(0) == 47 + 8          # floor(33 / 4) stuff bits
    assert frame_bits(8) == 135
    assert frame_bits(5) == 105
    assert frame_bits(8, extended=True) == 67 + 64 + (54 + 64 - 1) // 4
    assert frame_bits(8, fd=True) == 147
    assert frame_bits(64, extended=True, fd=True) == 736
    with pytest.raises(ValueError, match="classical CAN DLC"):
        frame_bits(9)
    with pytest.raises(ValueError, match="CAN FD length"):
        frame_bits(9, fd=True)


def _kernel_frame_bits(is_fd: bool, is_eff: bool, length: int) -> int:
    """The Linux kernel's can_frame_bits(is_fd, is_eff, bitstuffing=True, intermission=True,
    length) (include/linux/can/length.h), restated: an independent count of the same fields."""
    header = (41 if is_eff else 22) if is_fd else (39 if is_eff else 19)    # SOF to the end of DLC
    bits = header + 8 * length
    if is_fd:
        bits += (bits - 1) // 4                          # dynamic stuffing up to the data's end
        bits += 28 if length <= 16 else 33               # stuff count, CRC, delimiter, fixed stuff bits
    else:
        bits += 16                                       # CRC 15 and delimiter
        bits += bits // 4
    return bits + 9 + 3                                  # ACK slot and delimiter, EOF; intermission


@pytest.mark.parametrize("fd", [False, True], ids=["classical", "fd"])
@pytest.mark.parametrize("extended", [False, True], ids=["11-bit", "29-bit"])
def test_frame_bits_equal_the_kernels_count(fd, extended):
    lengths = sorted(FD_LENGTHS) if fd else range(9)
    for length in lengths:
        assert frame_bits(length, extended=extended, fd=fd) == _kernel_frame_bits(fd, extended, length), length
        switched = worst_case_bits(length, FrameKind(extended, fd, fd))
        assert switched.total == frame_bits(length, extended=extended, fd=fd)
        assert switched.data == 0 if not fd else switched.data > 8 * length


def test_bit_rate_switch_splits_the_frame_at_brs_and_the_crc_delimiter():
    # 17 arbitration bits + 4 stuff bits + CRC delimiter, ACK, EOF, intermission (13) nominal;
    # ESI, DLC, 64 data bits, 21 − 4 stuff bits, stuff count + CRC 17 + 6 fixed stuff bits at the data rate.
    assert worst_case_bits(8, FrameKind(False, True, True)) == FrameBits(34, 113)
    assert worst_case_bits(8, FrameKind(False, True, False)) == FrameBits(147, 0)
    assert worst_case_bits(8, FrameKind(False, False, False)) == FrameBits(135, 0)


@pytest.mark.parametrize("preset, sensors", [("ideal", "PlantSensors"), ("production", "ProductionSensors")])
def test_bus_load_fits_the_budget_at_500_kbit(preset, sensors):
    """Each sensor preset's frames (the DBC's SensorPreset): its own sensor frame, not the other's."""
    load = bus_load(preset=preset)
    assert load.percent(500_000) < BUDGET_PERCENT
    assert load.percent(1_000_000) < BUDGET_PERCENT / 2
    names = {m.name for m in load.messages}
    other = {"PlantSensors", "ProductionSensors"} - {sensors}
    assert names == set(SCHEMA) - other     # status and truth frames included
    fast = {m.name: m for m in load.messages}
    assert fast[sensors].period == fast["ValveCommand"].period == 0.001


def test_bus_load_counts_on_change_frames_at_their_minimum_gap(db):
    slip_target = {m.name: m for m in bus_load().messages}["SlipTarget"]
    delay = db.get_message_by_name("SlipTarget").dbc.attributes["GenMsgDelayTime"].value
    assert slip_target.period == min(10, delay) / 1000


def test_bus_load_refuses_an_unbounded_spontaneous_message(tmp_path):
    text = dbc_path().read_text(encoding="cp1252").replace('BA_ "GenMsgDelayTime" BO_ 288 10;\n', "")
    broken = tmp_path / "no_delay.dbc"
    broken.write_text(text, encoding="cp1252")
    with pytest.raises(DbcError, match=r"SlipTarget\.GenMsgDelayTime"):
        bus_load(broken)


def test_bus_load_counts_each_frame_as_its_dbc_kind(tmp_path):
    loads = {m.name: m for m in bus_load(fd_and_extended_copy(tmp_path)).messages}
    plain = {m.name: m for m in bus_load().messages}
    assert loads["PlantTruth"].kind == FrameKind(True, False, False)
    assert loads["PlantTruth"].bits_per_frame == frame_bits(8, extended=True) > plain["PlantTruth"].bits_per_frame
    assert loads["EcuStatus1"].bits == worst_case_bits(8, FrameKind(False, True, True))
    assert loads["EcuStatus2"].bits == worst_case_bits(8, FrameKind(False, True, False))
    for name in ("PlantSensors", "ValveCommand", "SlipTarget", "PlantStatus"):
        assert loads[name] == plain[name]
    # The data phase at 2 Mbit/s: EcuStatus1 (switching) takes less of the bus, EcuStatus2 does not.
    assert loads["EcuStatus1"].percent(500_000, 2_000_000) < loads["EcuStatus1"].percent(500_000)
    assert loads["EcuStatus2"].percent(500_000, 2_000_000) == loads["EcuStatus2"].percent(500_000)
    bits = loads["EcuStatus1"].bits
    assert loads["EcuStatus1"].percent(500_000, 2_000_000) == pytest.approx(
        100 * (bits.nominal / 500_000 + bits.data / 2_000_000) / 0.010)


def test_bus_load_refuses_a_classical_frame_longer_than_8_bytes(tmp_path):
    text = dbc_path().read_text(encoding="cp1252").replace("BO_ 1025 PlantStatus: 4 PLANT",
                                                           "BO_ 1025 PlantStatus: 12 PLANT")
    path = tmp_path / "long.dbc"
    path.write_text(text, encoding="cp1252")
    with pytest.raises(DbcError, match=r"PlantStatus\.DLC"):
        bus_load(path)
    with pytest.raises(DbcError, match="PlantStatus: at most 8 bytes in a classical CAN frame"):
        Codec(path)


def test_busload_command_prints_the_table():
    result = subprocess.run([sys.executable, "-m", "abs_common.busload"], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 0, result.stderr
    assert "| **total** |" in result.stdout and "500 kbit/s" in result.stdout


# -------------------------------------------------------------- schema check

def _copy_without(tmp_path, needle: str, name: str = "broken.dbc"):
    lines = dbc_path().read_text(encoding="cp1252").splitlines(keepends=True)
    kept = [line for line in lines if needle not in line]
    assert len(kept) < len(lines), needle
    path = tmp_path / name
    path.write_text("".join(kept), encoding="cp1252")
    return path


def test_schema_check_names_a_missing_signal(tmp_path):
    path = _copy_without(tmp_path, " vehicle_speed ")
    cantools.database.load_file(str(path), strict=True)      # still a valid DBC
    with pytest.raises(DbcError, match=r"missing signal PlantSensors\.vehicle_speed") as info:
        Codec(path)
    assert str(path) in str(info.value)


def test_schema_check_names_a_missing_message(tmp_path):
    text = dbc_path().read_text(encoding="cp1252")
    start = text.index("BO_ 1025 PlantStatus")
    text = text[:start] + text[text.index("\n\n", start):]          # the BO_ block and its SG_ lines
    text = "".join(line for line in text.splitlines(keepends=True) if " 1025 " not in line)
    path = tmp_path / "no_status.dbc"
    path.write_text(text, encoding="cp1252")
    with pytest.raises(DbcError, match="missing message PlantStatus"):
        Codec(path)


def test_schema_check_names_a_missing_e2e_attribute(tmp_path):
    path = _copy_without(tmp_path, 'BA_ "E2EProfile" BO_ 272 ')
    with pytest.raises(DbcError, match="ValveCommand: attribute E2EProfile"):
        Codec(path)


def test_schema_check_names_a_value_table_that_differs_from_its_enum(tmp_path):
    text = dbc_path().read_text(encoding="cp1252").replace('2 "DEGRADED"', '2 "DEGRADE"')
    path = tmp_path / "renamed.dbc"
    path.write_text(text, encoding="cp1252")
    with pytest.raises(DbcError, match=r"ValveCommand\.ecu_mode: the value table of abs_common\.wire\.AbsMode"):
        Codec(path)


def test_schema_check_names_a_missing_flag_table(tmp_path):
    path = _copy_without(tmp_path, "VAL_ 1025 fault_flags")
    with pytest.raises(DbcError, match=r"PlantStatus\.fault_flags: the value table of abs_common\.wire\.PlantFault"):
        Codec(path)


def test_schema_check_refuses_two_messages_on_one_frame_id(tmp_path):
    """An extended frame 0x100 beside the standard PlantSensors 0x100: the codec looks
    frames up by ID, so it must refuse rather than decode one as the other."""
    extended = 0x100 | 0x80000000
    text = dbc_path().read_text(encoding="cp1252")
    text = text.replace("BO_ 272 ValveCommand: 5 ECU",
                        f'BO_ {extended} Extra: 1 ECU\n SG_ e : 0|8@1+ (1,0) [0|255] "-" PLANT\n\n'
                        "BO_ 272 ValveCommand: 5 ECU")
    text = text.replace('BA_ "GenMsgCycleTime" BO_ 272 1;', f'BA_ "GenMsgCycleTime" BO_ 272 1;\n'
                                                          f'BA_ "GenMsgCycleTime" BO_ {extended} 10;')
    path = tmp_path / "same_id.dbc"
    path.write_text(text, encoding="cp1252")
    cantools.database.load_file(str(path), strict=True)      # a valid DBC
    with pytest.raises(DbcError, match=r"Extra: a frame ID of its own \(0x100 is also PlantSensors"):
        Codec(path)


def test_missing_dbc_names_the_file(tmp_path):
    missing = tmp_path / "nowhere.dbc"
    with pytest.raises(DbcError, match=r"nowhere\.dbc"):
        Codec(missing)


def test_malformed_dbc_names_the_file(tmp_path):
    bad = tmp_path / "garbage.dbc"
    bad.write_text('VERSION ""\nBO_ 256 Broken: 8 PLANT\n SG_ x : 0|80@1+ (1,0) [0|1] "" ECU\n')
    with pytest.raises(DbcError, match=r"garbage\.dbc"):
        Codec(bad)
