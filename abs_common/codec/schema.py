"""What the code expects of the DBC, loading it, and reading a signal's numbers.

:data:`SCHEMA` names the messages and signals the code reads or writes;
:func:`validate` checks a loaded database against it, against the value tables of
:mod:`abs_common.wire`, and against what the generated codec supports, and names
every problem in one :class:`~abs_common.errors.DbcError`. :func:`frame_kind` is
the one reading of a message's frame format (ID length, classical or FD, bit rate
switch), for the codec and the bus-load table.
"""

from __future__ import annotations

import keyword
import math
import os
from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType
from typing import Any, NamedTuple

import cantools

from dbc import dbc_path

from ..errors import DbcError
from ..frames import SENSOR_PRESETS
from ..wire import FLAG_TABLES, VALUE_TABLES

__all__ = ["SCHEMA", "E2E_PROTECTED", "E2E_PROFILE", "RANGE_TOLERANCE", "FD_LENGTHS", "FrameKind",
           "load_database", "frame_kind", "sensor_preset", "validate"]

# The one place that says what the code expects of the DBC: message → the signals
# the code reads or writes (by name). Messages in E2E_PROTECTED also carry
# "<message>_CRC" and "<message>_Counter" in the profile 2 layout and the
# "E2EProfile"/"E2EDataID" attributes. Extra messages and signals are allowed.
SCHEMA: Mapping[str, tuple[str, ...]] = MappingProxyType({
    "PlantSensors": ("wheel_speed", "chamber_pressure", "vehicle_speed"),
    "ProductionSensors": ("wheel_edge_count", "wheel_edge_age", "brake_pressure", "longitudinal_acceleration"),
    "ValveCommand": ("inlet_valve_duty", "outlet_valve_duty", "ecu_mode", "sensor_counter_echo"),
    "SlipTarget": ("slip_target", "surface"),
    "EcuStatus1": ("z1", "z2", "d1_estimate", "d2_estimate"),
    "EcuStatus2": ("theta_norm", "loop_overruns", "fault_flags", "dtc", "e2e_errors", "unknown_frames",
                   "bus_errors"),
    "PlantTruth": ("slip", "friction", "surface", "wheel_cylinder_pressure", "vehicle_distance"),
    "PlantStatus": ("valve_timeouts", "e2e_errors", "unknown_frames", "plant_mode", "fault_flags"),
})
E2E_PROTECTED: tuple[str, ...] = ("PlantSensors", "ProductionSensors", "ValveCommand", "SlipTarget")
E2E_PROFILE = "P02"

# cantools accepts a value this many scale steps beyond min/max (message.py).
RANGE_TOLERANCE = 1e-6

# The payload lengths a CAN FD frame can have (ISO 11898-1 DLC 0..15).
FD_LENGTHS = frozenset({0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64})


class FrameKind(NamedTuple):
    """How a message goes on the wire, as the DBC says.

    is_extended_id: a 29-bit ID (the DBC's ID with bit 31 set). is_fd: a CAN FD frame
    (VFrameFormat StandardCAN_FD or ExtendedCAN_FD). bitrate_switch: an FD frame's
    data phase at the data bit rate (CANFD_BRS; Vector's default "1" where the DBC
    has no value); always False for a classical frame.
    """

    is_extended_id: bool
    is_fd: bool
    bitrate_switch: bool


def load_database(dbc_file: str | os.PathLike[str] | None = None) -> cantools.database.can.Database:
    """Load the DBC strictly (``dbc_path()`` by default).

    Raises:
        DbcError: the file is missing, unreadable, or not a valid DBC; the message
            names the file.
    """
    path = Path(dbc_file) if dbc_file is not None else dbc_path()
    try:
        db = cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except OSError as exc:
        raise DbcError("dbc", f"a readable DBC file ({exc.strerror or exc})", source=str(path)) from exc
    except Exception as exc:  # cantools raises ParseError, ValueError, KeyError…
        raise DbcError("dbc", f"a valid DBC ({type(exc).__name__}: {exc})", source=str(path)) from exc
    if not isinstance(db, cantools.database.can.Database):
        raise DbcError("dbc", "a CAN database", type(db).__name__, source=str(path))
    return db


def attribute(message: Any, name: str) -> Any:
    """The message's own value of a BA_ attribute, or None (the definition's default is not applied)."""
    dbc = message.dbc
    if dbc is None:
        return None
    attr = dbc.attributes.get(name)
    return None if attr is None else attr.value


def e2e(message: Any) -> tuple[str, int] | None:
    """(profile, data ID) if the message declares E2E protection, else None."""
    profile = attribute(message, "E2EProfile")
    if not profile:
        return None
    data_id = attribute(message, "E2EDataID")
    return str(profile), (int(data_id) if data_id is not None else -1)


def sensor_preset(message: Any) -> str:
    """The plant sensor preset that sends ``message`` (its ``SensorPreset`` attribute), or ''
    when every preset sends it."""
    value = attribute(message, "SensorPreset")
    return str(value) if value else ""


def frame_kind(message: Any, database: Any) -> FrameKind:
    """The message's :class:`FrameKind`: cantools reads the ID length and VFrameFormat;
    CANFD_BRS is read here (the message's value, else the definition's default, else "1")."""
    if not message.is_fd:
        return FrameKind(bool(message.is_extended_frame), False, False)
    value = attribute(message, "CANFD_BRS")
    definitions = database.dbc.attribute_definitions if database.dbc is not None else {}
    definition = definitions.get("CANFD_BRS")
    if value is None:
        value = definition.default_value if definition is not None else "1"
    if isinstance(value, int) and definition is not None and definition.choices:
        value = definition.choices[value]            # an ENUM attribute's value is its index
    return FrameKind(bool(message.is_extended_frame), True, str(value) == "1")


# ------------------------------------------------------------- signal numbers

def bit_range(signal: Any) -> tuple[int, int]:
    """(lowest, highest) raw value the signal's bits can hold."""
    if signal.is_signed:
        return -(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1
    return 0, (1 << signal.length) - 1


def physical(signal: Any, raw: float) -> float:
    """Exactly cantools' raw_to_scaled (identity keeps the int)."""
    conv = signal.conversion
    if conv.scale == 1 and conv.offset == 0:
        return raw
    value: float = raw * conv.scale + conv.offset
    return value


def physical_bounds(signal: Any) -> tuple[float, float]:
    """(min, max) of a signal; the raw bit range's physical ends where the DBC has none."""
    bit_lo, bit_hi = bit_range(signal)
    ends = sorted((physical(signal, bit_lo), physical(signal, bit_hi)))
    return (ends[0] if signal.minimum is None else signal.minimum,
            ends[1] if signal.maximum is None else signal.maximum)


def tolerant_bounds(signal: Any) -> tuple[float, float]:
    """What encode accepts: [min, max] widened by cantools' 1e-6 of a scale step."""
    lo, hi = physical_bounds(signal)
    tol = abs(signal.conversion.scale) * RANGE_TOLERANCE
    return lo - tol, hi + tol


def raw_bounds(signal: Any) -> tuple[int, int]:
    """The raw values that decode within the tolerant [min, max] (an interval; empty if lo > hi)."""
    bit_lo, bit_hi = bit_range(signal)
    lo, hi = tolerant_bounds(signal)
    scale, offset = signal.conversion.scale, signal.conversion.offset
    candidates = {bit_lo, bit_hi}
    for bound in (lo, hi):
        guess = math.floor((bound - offset) / scale)
        candidates.update(r for r in range(guess - 2, guess + 3) if bit_lo <= r <= bit_hi)
    inside = [r for r in candidates if lo <= physical(signal, r) <= hi]
    return (min(inside), max(inside)) if inside else (1, 0)


def payload_bits(signal: Any) -> list[int]:
    """Bit numbers (8·byte + bit, bit 0 = LSB) a signal occupies in the payload."""
    if signal.byte_order == "little_endian":
        return list(range(signal.start, signal.start + signal.length))
    bits = []
    pos = signal.start                       # MSB, sawtooth numbering
    for _ in range(signal.length):
        bits.append(pos)
        pos = pos - 1 if pos % 8 else pos + 15
    return bits


# ----------------------------------------------------------------- validation

def validate(db: Any, source: str) -> None:
    """The schema check, the value tables, and what the generated code assumes of every message.

    Raises:
        DbcError: naming every missing message/signal, every value table that
            differs from its enum in abs_common.wire, and every unsupported feature.
    """
    problems = _schema_problems(db) + _table_problems(db) + _preset_problems(db)
    seen_ids: dict[int, str] = {}
    for message in db.messages:
        problems += _message_problems(message)
        if message.frame_id in seen_ids:
            problems.append(f"{message.name}: a frame ID of its own (0x{message.frame_id:X} is also "
                            f"{seen_ids[message.frame_id]}; the codec looks frames up by ID)")
        seen_ids.setdefault(message.frame_id, message.name)
    if problems:
        raise DbcError("schema", "the messages and signals of abs_common.codec.SCHEMA in a supported layout",
                       "; ".join(problems), source=source)


def _schema_problems(db: Any) -> list[str]:
    problems: list[str] = []
    for name, signal_names in SCHEMA.items():
        try:
            message = db.get_message_by_name(name)
        except KeyError:
            problems.append(f"missing message {name}")
            continue
        have = {s.name for s in message.signals}
        wanted = list(signal_names)
        if name in E2E_PROTECTED:
            wanted += [f"{name}_CRC", f"{name}_Counter"]
            protection = e2e(message)
            if protection is None or protection[0] != E2E_PROFILE:
                problems.append(f"{name}: attribute E2EProfile {E2E_PROFILE!r}")
        problems += [f"missing signal {name}.{s}" for s in wanted if s not in have]
    return problems


def _preset_problems(db: Any) -> list[str]:
    """SensorPreset values are presets of abs_common.frames.SENSOR_PRESETS (or empty), and each
    preset has exactly one E2E-protected message of its own: its sensor frame."""
    problems = []
    frames: dict[str, list[str]] = {preset: [] for preset in SENSOR_PRESETS}
    for message in db.messages:
        preset = sensor_preset(message)
        if not preset:
            continue
        if preset not in frames:
            problems.append(f"{message.name}: SensorPreset one of {', '.join(SENSOR_PRESETS)} or empty, "
                            f"not {preset!r}")
        elif e2e(message) is not None:
            frames[preset].append(message.name)
    for preset, names in frames.items():
        if len(names) != 1:
            problems.append(f"SensorPreset {preset!r}: exactly one E2E-protected message (its sensor frame), "
                            f"not {len(names)}{' (' + ', '.join(names) + ')' if names else ''}")
    return problems


def _table_problems(db: Any) -> list[str]:
    """Each VAL_ table of abs_common.wire equals its enum: every value, every name upper-cased."""
    problems = []
    tables: list[tuple[tuple[str, str], Any]] = [*VALUE_TABLES.items(), *FLAG_TABLES.items()]
    for (message_name, signal_name), enum_type in tables:
        try:
            signal = db.get_message_by_name(message_name).get_signal_by_name(signal_name)
        except KeyError:
            continue                                  # reported by the schema check
        have = {int(raw): str(text).upper() for raw, text in (signal.conversion.choices or {}).items()}
        want = {int(member): str(member.name) for member in enum_type}
        if have != want:
            wanted = ", ".join(f"{raw} {text!r}" for raw, text in sorted(want.items()))
            problems.append(f"{message_name}.{signal_name}: the value table of abs_common.wire."
                            f"{enum_type.__name__} ({wanted}; names compared upper-cased)")
    return problems


def _message_problems(message: Any) -> list[str]:
    problems: list[str] = []
    name = message.name
    if message.is_container or message.is_multiplexed():
        problems.append(f"{name}: container/multiplexed messages are not supported")
    if message.cycle_time is None:
        problems.append(f"{name}: attribute GenMsgCycleTime")
    if not name.isidentifier():
        problems.append(f"{name}: a message name that is an identifier")
    if message.is_fd and message.length not in FD_LENGTHS:
        problems.append(f"{name}: a CAN FD length ({', '.join(map(str, sorted(FD_LENGTHS)))}), "
                        f"not {message.length}")
    elif not message.is_fd and message.length > 8:
        problems.append(f"{name}: at most 8 bytes in a classical CAN frame (or VFrameFormat *_CAN_FD), "
                        f"not {message.length}")
    for signal in message.signals:
        problems += _signal_problems(name, signal)
    protection = e2e(message)
    if protection is not None:
        profile, data_id = protection
        if profile != E2E_PROFILE:
            problems.append(f"{name}: E2EProfile {E2E_PROFILE!r} (the only one supported), not {profile!r}")
            return problems
        if not 0 <= data_id <= 255:
            problems.append(f"{name}: attribute E2EDataID in 0..255")
        for suffix, bits in (("_CRC", range(8)), ("_Counter", range(8, 12))):
            try:
                signal = message.get_signal_by_name(name + suffix)
            except KeyError:
                problems.append(f"missing signal {name}.{name}{suffix}")
                continue
            if sorted(payload_bits(signal)) != list(bits) or signal.is_signed:
                problems.append(f"{name}.{name}{suffix}: unsigned at payload bits "
                                f"{bits.start}..{bits.stop - 1} (E2E profile 2 layout)")
        if message.length < 2:
            problems.append(f"{name}: at least 2 bytes for E2E profile 2")
    return problems


def _signal_problems(message_name: str, signal: Any) -> list[str]:
    problems: list[str] = []
    where = f"{message_name}.{signal.name}"
    if not signal.name.isidentifier() or keyword.iskeyword(signal.name) or signal.name.startswith("_"):
        problems.append(f"{where}: a signal name that is a Python identifier not starting with '_'")
    if signal.conversion.is_float:
        problems.append(f"{where}: an integer signal (float signals are not supported)")
        return problems
    bit_lo, bit_hi = bit_range(signal)
    r_lo, r_hi = raw_bounds(signal)
    if r_lo > r_hi:
        problems.append(f"{where}: min/max that some raw value meets")
    for bound in (signal.minimum, signal.maximum):
        if bound is None:
            continue
        raw = (bound - signal.conversion.offset) / signal.conversion.scale
        if not bit_lo - 0.5 <= raw <= bit_hi + 0.5:
            problems.append(f"{where}: min/max {bound} within the {signal.length}-bit raw range")
        elif abs(raw - round(raw)) > RANGE_TOLERANCE:
            problems.append(f"{where}: min/max {bound} on the scale grid ({signal.conversion.scale})")
    for raw in (signal.conversion.choices or {}):
        if not bit_lo <= raw <= bit_hi:
            problems.append(f"{where}: choice {raw} within the raw range")
    return problems
