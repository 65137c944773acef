"""The DBC-driven codec: physical values ↔ CAN payloads, with AUTOSAR E2E profile 2.

One API, two paths:

* ``Codec(fast=True)`` (the default): for every message of the DBC an encode and a
  decode function are generated at load time from the cantools ``Message`` objects
  (start bit, length, byte order, signedness, scale, offset, min, max): integer
  shifts and masks on one ``int``, an unrolled table-driven CRC8, compiled once.
  No layout is written by hand anywhere.
* ``Codec(fast=False)``: ``cantools`` ``Message.encode``/``decode`` and
  ``cantools.autosar.compute_profile2_crc``.

Both give the same bytes and the same :class:`Decoded` results
(``tests/test_codec.py`` proves it for random values of every message).

Encoding is strict, as cantools' ``strict=True`` is: every signal of the message
(except the E2E CRC and counter, which the codec fills) must be given, no other
key, each a number (an ``IntEnum`` such as ``AbsMode`` is fine, choice names are
not), within the signal's min/max (cantools' tolerance of 1e-6 of a scale step);
otherwise :class:`~abs_common.errors.CodecError` says "Expected signal … in
message …, but got …". Rounding is cantools': ``round((value − offset)/scale)``,
Python's round-half-to-even. The alive counter must be in 0..15 (wrap it with
``% codec.counter_modulus(name)``).

The receive contract, for a receive loop's counters:

* :meth:`Codec.decode` raises :class:`UnknownFrameError` for an ID the DBC does
  not define and :class:`FrameLengthError` for a payload whose length is not the
  DBC's DLC. Both are :class:`~abs_common.errors.CodecError`; count them as
  ``unknown_frames``.
* Everything else about a frame of the right ID and length is *reported, never
  raised*: ``Decoded.crc_ok`` (``False`` on a CRC mismatch, ``None`` for a message
  without E2E), ``Decoded.counter`` (the alive counter, ``None`` without E2E) and
  ``Decoded.in_range`` (every signal within its DBC min/max). ``Decoded.ok`` is
  the short form. Checking the counter's sequence is the receiver's job.

IDs, periods, ranges and start values come from the DBC through the accessors
(:attr:`Codec.frame_ids`, :meth:`Codec.cycle_time`, :meth:`Codec.message`, …);
no other module should hold them as constants.

Run ``python -m abs_common.codec`` for a micro-benchmark of both paths.
"""

from __future__ import annotations

import functools
import keyword
import math
import operator
import os
from pathlib import Path
from types import MappingProxyType
from typing import Any, Callable, Mapping, NamedTuple, TypeVar

import can
import cantools
import cantools.autosar

from dbc import dbc_path

from .errors import CodecError, DbcError
from .frames import AbsMode, PlantTruth, SensorReading, SlipTargetHint, ValveCommand

__all__ = [
    "SCHEMA", "E2E_PROTECTED", "E2E_PROFILE", "Codec", "Decoded",
    "UnknownFrameError", "FrameLengthError", "load_database", "crc8_profile2",
    "default_codec",
]

# The one place that says what the code expects of the DBC: message → the signals
# the code reads or writes (by name). Messages in E2E_PROTECTED also carry
# "<message>_CRC" and "<message>_Counter" in the profile 2 layout and the
# "E2EProfile"/"E2EDataID" attributes. Extra messages and signals are allowed.
SCHEMA: Mapping[str, tuple[str, ...]] = MappingProxyType({
    "PlantSensors": ("wheel_speed", "chamber_pressure", "vehicle_speed"),
    "ValveCommand": ("inlet_valve_duty", "outlet_valve_duty", "ecu_mode", "sensor_counter_echo"),
    "SlipTarget": ("slip_target", "surface"),
    "EcuStatus1": ("z1", "z2", "d1_estimate", "d2_estimate"),
    "EcuStatus2": ("theta_norm", "loop_overruns", "fault_flags", "dtc", "e2e_errors", "unknown_frames"),
    "PlantTruth": ("slip", "friction", "surface", "wheel_cylinder_pressure", "vehicle_distance"),
    "PlantStatus": ("valve_timeouts", "e2e_errors", "unknown_frames", "plant_mode", "fault_flags"),
})
E2E_PROTECTED: tuple[str, ...] = ("PlantSensors", "ValveCommand", "SlipTarget")
E2E_PROFILE = "P02"

_Quantised = TypeVar("_Quantised", SensorReading, ValveCommand, SlipTargetHint)

# cantools accepts a value this many scale steps beyond min/max (message.py).
_RANGE_TOLERANCE = 1e-6


class UnknownFrameError(CodecError):
    """A frame ID the DBC does not define (or a remote, error or wrongly extended frame)."""


class FrameLengthError(CodecError):
    """A payload whose length is not the DBC's DLC for that ID."""


class Decoded(NamedTuple):
    """One received frame, decoded. Immutable and cheap (a tuple).

    name: the DBC message name. values: physical value of every signal of the
    message (CRC and counter included), in DBC order; choice signals give the raw
    number (``AbsMode(values["ecu_mode"])``). counter: the E2E alive counter, or
    ``None`` for an unprotected message. crc_ok: whether the E2E CRC matches, or
    ``None`` for an unprotected message. in_range: every signal within its DBC
    min/max (or one of its named choices).
    """

    name: str
    values: dict[str, Any]
    counter: int | None
    crc_ok: bool | None
    in_range: bool

    @property
    def ok(self) -> bool:
        """The CRC (if any) matches and every value is in range."""
        return self.crc_ok is not False and self.in_range


# --------------------------------------------------------------------------- CRC

def _crc8_table(poly: int = 0x2F) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


# CRC-8/AUTOSAR (SAE-J1850 0x2F polynomial, init 0xFF, final XOR 0xFF, MSB first),
# the CRC of E2E profile 2; the same as crccheck's Crc8Autosar that cantools uses.
_CRC8_TABLE = _crc8_table()
# Two CRC8 steps in one look-up: index = first byte | second byte << 8 (first byte
# already XORed with the register); 64 Ki entries, built once at import (~5 ms).
_CRC8_PAIR_TABLE = tuple(_CRC8_TABLE[_CRC8_TABLE[i & 0xFF] ^ (i >> 8)] for i in range(65536))


def crc8_profile2(payload: bytes, data_id: int) -> int:
    """E2E profile 2 CRC of ``payload``: CRC8/AUTOSAR over ``payload[1:]`` then ``data_id``.

    Equals ``cantools.autosar.compute_profile2_crc(payload, data_id)`` (tested).
    """
    table = _CRC8_TABLE
    crc = 0xFF
    for byte in payload[1:]:
        crc = table[crc ^ byte]
    return table[crc ^ (data_id & 0xFF)] ^ 0xFF


# ------------------------------------------------------------- shared errors

def _range_error(message_name: str, signal: Any, value: Any) -> CodecError:
    """The error for a value outside [min, max], worded as cantools words it."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        lo, hi = _physical_bounds(signal)
        if value < lo:
            return CodecError(f'Expected signal "{signal.name}" value greater than or equal to '
                              f'{lo} in message "{message_name}", but got {value}.')
        if value > hi:
            return CodecError(f'Expected signal "{signal.name}" value smaller than or equal to '
                              f'{hi} in message "{message_name}", but got {value}.')
        return CodecError(f'Expected signal "{signal.name}" value in [{lo}, {hi}] '
                          f'in message "{message_name}", but got {value}.')
    return CodecError(f'Expected signal "{signal.name}" value to be a number in message '
                      f'"{message_name}", but got {value!r}.')


def _checked_counter(message_name: str, counter: Any) -> int:
    """``counter`` as an int in 0..15 (ints, bools and numpy ints pass), else CodecError."""
    try:
        value = operator.index(counter)
    except TypeError:
        value = None
    if value is None or not 0 <= value <= 15:
        raise CodecError(f'Expected alive counter of message "{message_name}" to be an int in '
                         f'0..15, but got {counter!r}.')
    return value


# ---------------------------------------------------------------------- loading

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


def _attribute(message: Any, name: str) -> Any:
    dbc = message.dbc
    if dbc is None:
        return None
    attr = dbc.attributes.get(name)
    return None if attr is None else attr.value


def _e2e(message: Any) -> tuple[str, int] | None:
    """(profile, data ID) if the message declares E2E protection, else None."""
    profile = _attribute(message, "E2EProfile")
    if not profile:
        return None
    data_id = _attribute(message, "E2EDataID")
    return str(profile), (int(data_id) if data_id is not None else -1)


def _bit_range(signal: Any) -> tuple[int, int]:
    if signal.is_signed:
        return -(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1
    return 0, (1 << signal.length) - 1


def _physical(signal: Any, raw: int) -> float:
    # Exactly cantools' raw_to_scaled (identity keeps the int).
    conv = signal.conversion
    if conv.scale == 1 and conv.offset == 0:
        return raw
    return raw * conv.scale + conv.offset


def _physical_bounds(signal: Any) -> tuple[float, float]:
    """(min, max) of a signal; the raw bit range's physical ends where the DBC has none."""
    bit_lo, bit_hi = _bit_range(signal)
    ends = sorted((_physical(signal, bit_lo), _physical(signal, bit_hi)))
    return (ends[0] if signal.minimum is None else signal.minimum,
            ends[1] if signal.maximum is None else signal.maximum)


def _tolerant_bounds(signal: Any) -> tuple[float, float]:
    """What encode accepts: [min, max] widened by cantools' 1e-6 of a scale step."""
    lo, hi = _physical_bounds(signal)
    tol = abs(signal.conversion.scale) * _RANGE_TOLERANCE
    return lo - tol, hi + tol


def _raw_bounds(signal: Any) -> tuple[int, int]:
    """The raw values that decode within the tolerant [min, max] (an interval; empty if lo > hi)."""
    bit_lo, bit_hi = _bit_range(signal)
    lo, hi = _tolerant_bounds(signal)
    scale, offset = signal.conversion.scale, signal.conversion.offset
    candidates = {bit_lo, bit_hi}
    for bound in (lo, hi):
        guess = math.floor((bound - offset) / scale)
        candidates.update(r for r in range(guess - 2, guess + 3) if bit_lo <= r <= bit_hi)
    inside = [r for r in candidates if lo <= _physical(signal, r) <= hi]
    return (min(inside), max(inside)) if inside else (1, 0)


def _validate(db: Any, source: str) -> None:
    """The schema check and what the generated code assumes of every message.

    Raises:
        DbcError: naming every missing message/signal and every unsupported feature.
    """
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
            e2e = _e2e(message)
            if e2e is None or e2e[0] != E2E_PROFILE:
                problems.append(f"{name}: attribute E2EProfile {E2E_PROFILE!r}")
        problems += [f"missing signal {name}.{s}" for s in wanted if s not in have]

    for message in db.messages:
        name = message.name
        if message.is_container or message.is_multiplexed():
            problems.append(f"{name}: container/multiplexed messages are not supported")
        if message.cycle_time is None:
            problems.append(f"{name}: attribute GenMsgCycleTime")
        if not name.isidentifier():
            problems.append(f"{name}: a message name that is an identifier")
        for signal in message.signals:
            where = f"{name}.{signal.name}"
            if not signal.name.isidentifier() or keyword.iskeyword(signal.name) or signal.name.startswith("_"):
                problems.append(f"{where}: a signal name that is a Python identifier not starting with '_'")
            if signal.conversion.is_float:
                problems.append(f"{where}: an integer signal (float signals are not supported)")
                continue
            bit_lo, bit_hi = _bit_range(signal)
            r_lo, r_hi = _raw_bounds(signal)
            if r_lo > r_hi:
                problems.append(f"{where}: min/max that some raw value meets")
            for bound in (signal.minimum, signal.maximum):
                if bound is None:
                    continue
                raw = (bound - signal.conversion.offset) / signal.conversion.scale
                if not bit_lo - 0.5 <= raw <= bit_hi + 0.5:
                    problems.append(f"{where}: min/max {bound} within the {signal.length}-bit raw range")
                elif abs(raw - round(raw)) > _RANGE_TOLERANCE:
                    problems.append(f"{where}: min/max {bound} on the scale grid ({signal.conversion.scale})")
            for raw in (signal.conversion.choices or {}):
                if not bit_lo <= raw <= bit_hi:
                    problems.append(f"{where}: choice {raw} within the raw range")
        e2e = _e2e(message)
        if e2e is not None:
            profile, data_id = e2e
            if profile != E2E_PROFILE:
                problems.append(f"{name}: E2EProfile {E2E_PROFILE!r} (the only one supported), not {profile!r}")
                continue
            if not 0 <= data_id <= 255:
                problems.append(f"{name}: attribute E2EDataID in 0..255")
            for suffix, bits in (("_CRC", range(0, 8)), ("_Counter", range(8, 12))):
                try:
                    signal = message.get_signal_by_name(name + suffix)
                except KeyError:
                    problems.append(f"missing signal {name}.{name}{suffix}")
                    continue
                if sorted(_payload_bits(signal)) != list(bits) or signal.is_signed:
                    problems.append(f"{name}.{name}{suffix}: unsigned at payload bits "
                                    f"{bits.start}..{bits.stop - 1} (E2E profile 2 layout)")
            if message.length < 2:
                problems.append(f"{name}: at least 2 bytes for E2E profile 2")
    if problems:
        raise DbcError("schema", "the messages and signals of abs_common.codec.SCHEMA in a supported layout",
                       "; ".join(problems), source=source)


def _payload_bits(signal: Any) -> list[int]:
    """Bit numbers (8·byte + bit, bit 0 = LSB) a signal occupies in the payload."""
    if signal.byte_order == "little_endian":
        return list(range(signal.start, signal.start + signal.length))
    bits = []
    pos = signal.start                       # MSB, sawtooth numbering
    for _ in range(signal.length):
        bits.append(pos)
        pos = pos - 1 if pos % 8 else pos + 15
    return bits


# ------------------------------------------------------------- code generation

class _Layout(NamedTuple):
    name: str
    frame_id: int
    length: int
    signals: tuple[Any, ...]            # cantools Signal objects, DBC order
    data_signals: tuple[str, ...]        # what encode takes (all but CRC/counter)
    data_id: int | None                  # E2E profile 2 data ID, None = unprotected
    crc_signal: str | None
    counter_signal: str | None
    raw_bounds: tuple[tuple[int, int], ...]


def _layout(message: Any) -> _Layout:
    e2e = _e2e(message)
    data_id = None if e2e is None else e2e[1]
    crc_name = None if e2e is None else f"{message.name}_CRC"
    counter_name = None if e2e is None else f"{message.name}_Counter"
    signals = tuple(message.signals)
    return _Layout(
        name=message.name, frame_id=message.frame_id, length=message.length, signals=signals,
        data_signals=tuple(s.name for s in signals if s.name not in (crc_name, counter_name)),
        data_id=data_id, crc_signal=crc_name, counter_signal=counter_name,
        raw_bounds=tuple(_raw_bounds(s) for s in signals),
    )


def _shift(signal: Any, length: int) -> tuple[str, int]:
    """('_w', shift) in the little-endian payload int, or ('_wb', shift) in the big-endian one."""
    if signal.byte_order == "little_endian":
        return "_w", signal.start
    network_msb = 8 * (signal.start // 8) + (7 - signal.start % 8)
    return "_wb", 8 * length - network_msb - signal.length


def _crc_lines(layout: _Layout) -> list[str]:
    """Unrolled CRC8 over payload bytes 1..n-1 and the data ID, two bytes per table look-up.

    ``_x`` is that byte stream as a little-endian int (payload int ``_w`` shifted
    down a byte, the data ID on top); ``_T2`` folds two CRC8 steps into one.
    """
    n = layout.length                       # bytes in the stream: n - 1 payload bytes + data ID
    steps, pos = [], 0
    while pos < n:
        width = 2 if pos + 1 < n else 1
        steps.append((pos, width))
        pos += width
    lines = [f"_x = _w >> 8 | {layout.data_id << (8 * (n - 1))}"]
    register = "255"
    for i, (pos, width) in enumerate(steps):
        table = "_T2" if width == 2 else "_T"
        part = f"_x >> {8 * pos}" if pos else "_x"
        if i == len(steps) - 1:
            lines.append(f"_crc = {table}[({part}) ^ {register}] ^ 255")
        else:
            lines.append(f"_c = {table}[({part} & {0xFFFF if width == 2 else 0xFF:#x}) ^ {register}]")
            register = "_c"
    return lines


def _raw_expression(signal: Any, x: str) -> str:
    """cantools' numeric_scaled_to_raw: round((x − offset)/scale); identity: round(x)."""
    conv = signal.conversion
    if conv.scale == 1 and conv.offset == 0:
        return f"_round({x})"
    if conv.offset == 0:
        return f"_round({x} / {conv.scale!r})"
    return f"_round(({x} - {conv.offset!r}) / {conv.scale!r})"


def _physical_expression(signal: Any, r: str) -> str:
    """cantools' raw_to_scaled: raw·scale + offset; identity keeps the raw int."""
    conv = signal.conversion
    if conv.scale == 1 and conv.offset == 0:
        return r
    if conv.offset == 0:
        return f"{r} * {conv.scale!r}"
    return f"{r} * {conv.scale!r} + {conv.offset!r}"


def _generate(layout: _Layout, index: int) -> str:
    """Source of ``encode_<i>([counter,] *signals)``, ``encode_map_<i>(values, counter)``
    and ``decode_<i>(data)`` for one message."""
    n_bytes = layout.length
    protected = layout.data_id is not None
    uses_be = any(s.byte_order == "big_endian" for s in layout.signals)

    # encode_<i>: range checks, rounding, one OR of shifted raws, CRC.
    params = ", ".join(layout.data_signals)
    head = f"_counter, {params}" if protected else params
    body: list[str] = []
    if protected:
        body.append("if _counter not in _R16 or _counter.__class__ is not _int:")
        body.append(f"    _counter = _check_counter({index}, _counter)")
    terms: dict[str, list[str]] = {"_w": [], "_wb": []}
    for i, signal in enumerate(layout.signals):
        word, shift = _shift(signal, n_bytes)
        mask = (1 << signal.length) - 1
        if signal.name == layout.crc_signal:
            continue
        if signal.name == layout.counter_signal:
            terms[word].append(f"_counter << {shift}")
            continue
        x = signal.name
        lo, hi = _tolerant_bounds(signal)
        test = f"not ({lo!r} <= {x} <= {hi!r})"
        if signal.conversion.choices:
            test += f" and not _choice_ok({index}, {i}, {x})"
        body.append(f"if {test}: _out_of_range({index}, {i}, {x})")
        body.append(f"_r{i} = {_raw_expression(signal, x)}")
        terms[word].append(f"(_r{i} & {mask:#x}) << {shift}" if shift else f"(_r{i} & {mask:#x})")
    body.append(f"_w = {' | '.join(terms['_w']) or '0'}")
    if uses_be:
        body.append(f"_wb = {' | '.join(terms['_wb']) or '0'}")
        body.append(f"_w |= _from_bytes(_wb.to_bytes({n_bytes}, 'big'), 'little')")
    if protected:
        body += _crc_lines(layout)
        body.append(f"return (_w | _crc).to_bytes({n_bytes}, 'little')")
    else:
        body.append(f"return _w.to_bytes({n_bytes}, 'little')")
    src = [f"def encode_{index}({head}):"] + [f"    {line}" for line in body]

    # encode_map_<i>: the strict key check, then the positional function.
    args = ", ".join(f"_v[{s!r}]" for s in layout.data_signals)
    src.append(f"def encode_map_{index}(_v, _counter):")
    src.append(f"    if _len(_v) != {len(layout.data_signals)}: _wrong_keys({index}, _v)")
    if protected:
        src.append(f"    return encode_{index}(_counter, {args})")
    else:
        src.append(f"    if _counter is not None: _no_counter({index}, _counter)")
        src.append(f"    return encode_{index}({args})")

    # decode_<i>: shifts and masks, sign extension, scaling, raw range test, CRC.
    body = ["_w = _from_bytes(_data, 'little')"]
    if uses_be:
        body.append("_wb = _from_bytes(_data, 'big')")
    values: list[str] = []
    in_range: list[str] = []
    for i, signal in enumerate(layout.signals):
        word, shift = _shift(signal, n_bytes)
        mask = (1 << signal.length) - 1
        extract = f"{word} >> {shift} & {mask:#x}" if shift else f"{word} & {mask:#x}"
        if signal.is_signed:
            sign = 1 << (signal.length - 1)
            body.append(f"_r{i} = (({extract}) ^ {sign:#x}) - {sign:#x}")
        else:
            body.append(f"_r{i} = {extract}")
        values.append(f"{signal.name!r}: {_physical_expression(signal, f'_r{i}')}")
        r_lo, r_hi = layout.raw_bounds[i]
        bit_lo, bit_hi = _bit_range(signal)
        if r_lo == bit_lo and r_hi == bit_hi:
            continue
        if r_lo > r_hi:
            cond = "False"
        elif r_lo == bit_lo:
            cond = f"_r{i} <= {r_hi}"
        elif r_hi == bit_hi:
            cond = f"{r_lo} <= _r{i}"
        else:
            cond = f"{r_lo} <= _r{i} <= {r_hi}"
        extra = sorted(raw for raw in (signal.conversion.choices or {}) if not r_lo <= raw <= r_hi)
        if extra:
            cond = f"({cond} or _r{i} in {{{', '.join(map(str, extra))}}})"
        in_range.append(cond)
    range_expr = " and ".join(in_range) or "True"
    names = [s.name for s in layout.signals]
    if protected:
        body += _crc_lines(layout)
        crc_i, counter_i = names.index(layout.crc_signal), names.index(layout.counter_signal)
        body.append(f"return _new(_Decoded, ({layout.name!r}, {{{', '.join(values)}}}, _r{counter_i}, "
                    f"_r{crc_i} == _crc, {range_expr}))")
    else:
        body.append(f"return _new(_Decoded, ({layout.name!r}, {{{', '.join(values)}}}, None, None, {range_expr}))")
    src.append(f"def decode_{index}(_data):")
    src += [f"    {line}" for line in body]
    return "\n".join(src) + "\n"


class _Compiled(NamedTuple):
    encode: Callable[..., bytes]        # ([counter,] *signals), signals by position or keyword
    encode_map: Callable[[Mapping[str, Any], Any], bytes]
    decode: Callable[[bytes], Decoded]
    source: str


def _compile_fast(layouts: tuple[_Layout, ...]) -> tuple[_Compiled, ...]:
    def out_of_range(index: int, i: int, value: Any) -> None:
        raise _range_error(layouts[index].name, layouts[index].signals[i], value)

    def choice_ok(index: int, i: int, value: Any) -> bool:
        conv = layouts[index].signals[i].conversion
        try:
            return conv.numeric_scaled_to_raw(value) in conv.choices
        except (TypeError, ValueError, OverflowError):
            return False

    def counter(index: int, value: Any) -> int:
        return _checked_counter(layouts[index].name, value)

    def wrong_keys(index: int, values: Mapping[str, Any]) -> None:
        raise CodecError(_keys_problem(layouts[index], values))

    def no_counter(index: int, value: Any) -> None:
        raise CodecError(f'Message "{layouts[index].name}" has no E2E alive counter, but got counter={value!r}.')

    namespace: dict[str, Any] = {
        "__builtins__": {},
        "_round": round, "_len": len, "_int": int, "_from_bytes": int.from_bytes,
        "_T": _CRC8_TABLE, "_T2": _CRC8_PAIR_TABLE, "_R16": range(16), "_Decoded": Decoded,
        "_new": tuple.__new__,
        "_out_of_range": out_of_range, "_choice_ok": choice_ok, "_check_counter": counter,
        "_wrong_keys": wrong_keys, "_no_counter": no_counter,
    }
    compiled = []
    for index, layout in enumerate(layouts):
        source = _generate(layout, index)
        exec(compile(source, f"<abs_common.codec generated: {layout.name}>", "exec"), namespace)
        compiled.append(_Compiled(namespace[f"encode_{index}"], namespace[f"encode_map_{index}"],
                                  namespace[f"decode_{index}"], source))
    return tuple(compiled)


def _keys_problem(layout: _Layout, values: Mapping[str, Any]) -> str:
    given, wanted = set(values), set(layout.data_signals)
    parts = []
    if missing := sorted(wanted - given):
        parts.append(f"missing {', '.join(missing)}")
    if extra := sorted(given - wanted):
        filled = {layout.crc_signal, layout.counter_signal} & set(extra)
        note = " (the codec fills the E2E CRC and counter)" if filled else ""
        parts.append(f"not signals of the message: {', '.join(extra)}{note}")
    return (f'Expected the signals {", ".join(layout.data_signals)} of message "{layout.name}", '
            f'but got {"; ".join(parts) or "something else"}.')


# --------------------------------------------------------------- cantools path

def _compile_cantools(layouts: tuple[_Layout, ...], db: Any) -> tuple[_Compiled, ...]:
    return tuple(_cantools_functions(layout, db.get_message_by_name(layout.name)) for layout in layouts)


def _cantools_functions(layout: _Layout, message: Any) -> _Compiled:
    """The same three functions on top of cantools' Message.encode/decode and cantools.autosar."""
    protected = layout.data_id is not None
    by_name = {s.name: s for s in layout.signals}
    checks = [(s, *_tolerant_bounds(s), s.conversion.choices or {}) for s in layout.signals]

    def encode_map(values: Mapping[str, Any], counter: Any) -> bytes:
        if set(values) != set(layout.data_signals):
            raise CodecError(_keys_problem(layout, values))
        for key, value in values.items():
            if not isinstance(value, (int, float)) or (isinstance(value, float) and not math.isfinite(value)):
                raise _range_error(layout.name, by_name[key], value)      # cantools: round(inf) errors
        data = dict(values)
        if protected:
            data[layout.crc_signal] = 0
            data[layout.counter_signal] = _checked_counter(layout.name, counter)
        elif counter is not None:
            raise CodecError(f'Message "{layout.name}" has no E2E alive counter, but got counter={counter!r}.')
        try:
            payload = message.encode(data, strict=True)
        except (cantools.database.EncodeError, ValueError, TypeError, OverflowError) as exc:
            raise CodecError(str(exc)) from exc
        if protected:
            payload = bytes(cantools.autosar.apply_profile2_crc(payload, layout.data_id))
        return payload

    def encode(*args: Any, **kwargs: Any) -> bytes:
        counter = None
        if protected:
            counter, args = (args[0], args[1:]) if args else (kwargs.pop("counter"), ())
        values = dict(zip(layout.data_signals, args))
        values.update(kwargs)
        return encode_map(values, counter)

    def decode(data: bytes) -> Decoded:
        data = bytes(data)
        values = message.decode(data, decode_choices=False, scaling=True)
        in_range = True
        for signal, lo, hi, choices in checks:
            value = values[signal.name]
            if not lo <= value <= hi and signal.conversion.numeric_scaled_to_raw(value) not in choices:
                in_range = False
                break
        if protected:
            crc_ok = cantools.autosar.compute_profile2_crc(data, layout.data_id) == data[0]
            return Decoded(layout.name, values, values[layout.counter_signal], crc_ok, in_range)
        return Decoded(layout.name, values, None, None, in_range)

    return _Compiled(encode, encode_map, decode, "")


# ------------------------------------------------------------------------ Codec

def _id_text(frame_id: object) -> str:
    return f"{frame_id:#x}" if isinstance(frame_id, int) else repr(frame_id)


class Codec:
    """Encode and decode every frame of the DBC; see the module docstring for the contract.

    ``Codec(dbc_file=None, *, fast=True)``: ``dbc_file`` defaults to the packaged
    ``dbc/abs_hil.dbc``; ``fast`` selects the generated path (else cantools').

    Raises:
        DbcError: the DBC is missing or malformed (naming the file), or does not
            match :data:`SCHEMA` (naming every missing message and signal).
    """

    def __init__(self, dbc_file: str | os.PathLike[str] | None = None, *, fast: bool = True) -> None:
        path = Path(dbc_file) if dbc_file is not None else dbc_path()
        db = load_database(path)
        _validate(db, str(path))
        self._path = path
        self._db = db
        self._fast = fast
        self._layouts = tuple(_layout(m) for m in db.messages)
        compiled = _compile_fast(self._layouts) if fast else _compile_cantools(self._layouts, db)
        self._compiled = {layout.name: c for layout, c in zip(self._layouts, compiled)}
        self._layout_by_name = {layout.name: layout for layout in self._layouts}
        self._encode_maps = {layout.name: c.encode_map for layout, c in zip(self._layouts, compiled)}
        self._decoders = {layout.frame_id: (layout.length, c.decode, layout.name)
                          for layout, c in zip(self._layouts, compiled)}
        self._extended = {m.frame_id: m.is_extended_frame for m in db.messages}
        self._frame_ids = MappingProxyType({m.name: m.frame_id for m in db.messages})
        self._names = {m.frame_id: m.name for m in db.messages}
        # The hot-path helpers call these directly.
        self._enc_sensors = self._compiled["PlantSensors"].encode
        self._dec_sensors = self._compiled["PlantSensors"].decode
        self._enc_valves = self._compiled["ValveCommand"].encode
        self._dec_valves = self._compiled["ValveCommand"].decode
        self._enc_slip = self._compiled["SlipTarget"].encode
        self._dec_slip = self._compiled["SlipTarget"].decode
        self._enc_truth = self._compiled["PlantTruth"].encode

    def __repr__(self) -> str:
        return f"Codec({str(self._path)!r}, fast={self._fast})"

    # ----------------------------------------------------------- accessors
    @property
    def dbc_file(self) -> Path:
        return self._path

    @property
    def fast(self) -> bool:
        return self._fast

    @property
    def database(self) -> cantools.database.can.Database:
        """The cantools database (read it, do not change it)."""
        return self._db

    @property
    def frame_ids(self) -> Mapping[str, int]:
        """Message name → frame ID, read-only."""
        return self._frame_ids

    def frame_id(self, name: str) -> int:
        return self.message(name).frame_id

    def name_of(self, frame_id: int) -> str:
        """Message name of a frame ID. Raises UnknownFrameError."""
        try:
            return self._names[frame_id]
        except KeyError:
            raise UnknownFrameError(f"no message with frame ID {_id_text(frame_id)} in {self._path.name}") from None

    def message(self, name: str) -> cantools.database.can.Message:
        """The cantools ``Message`` ``name``. Raises CodecError for an unknown name."""
        try:
            return self._db.get_message_by_name(name)
        except KeyError:
            raise CodecError(f"no message {name!r} in {self._path.name}") from None

    def cycle_time(self, name: str) -> float:
        """The message's period (GenMsgCycleTime), in seconds."""
        return self.message(name).cycle_time / 1000.0

    def is_protected(self, name: str) -> bool:
        """Whether the message carries an E2E profile 2 CRC and alive counter."""
        return self._layout(name).data_id is not None

    def data_id(self, name: str) -> int | None:
        """The E2E profile 2 data ID (E2EDataID), or None."""
        return self._layout(name).data_id

    def counter_modulus(self, name: str) -> int:
        """16 for an E2E profile 2 message (the counter wraps modulo this)."""
        layout = self._layout(name)
        if layout.counter_signal is None:
            raise CodecError(f'Message "{name}" has no E2E alive counter.')
        return 1 << self.message(name).get_signal_by_name(layout.counter_signal).length

    def signals(self, name: str) -> tuple[str, ...]:
        """The signals ``encode`` takes for the message (all but the E2E CRC and counter)."""
        return self._layout(name).data_signals

    def signal_range(self, name: str, signal: str) -> tuple[float, float]:
        """(min, max) of a signal, physical units."""
        return _physical_bounds(self._signal(name, signal))

    def start_values(self, name: str) -> dict[str, float]:
        """Physical start value (GenSigStartValue) of every signal ``encode`` takes."""
        message = self.message(name)
        out = {}
        for signal_name in self.signals(name):
            signal = message.get_signal_by_name(signal_name)
            raw = signal.raw_initial if signal.raw_initial is not None else 0
            out[signal_name] = _physical(signal, raw)
        return out

    # -------------------------------------------------------- encode/decode
    def encode(self, name: str, values: Mapping[str, Any], counter: int | None = None) -> bytes:
        """Physical values → payload. ``counter`` (0..15) is required for E2E messages
        and forbidden for the others; the codec fills CRC and counter.

        Raises:
            CodecError: unknown message, missing/extra signal, a value that is not
                a number or out of range, a bad counter.
        """
        try:
            encode = self._encode_maps[name]
        except KeyError:
            raise CodecError(f"no message {name!r} in {self._path.name}") from None
        try:
            return encode(values, counter)
        except CodecError:
            raise
        except KeyError:
            raise CodecError(_keys_problem(self._layout_by_name[name], values)) from None
        except (TypeError, ValueError, OverflowError) as exc:
            raise self._value_problem(name, values, exc) from exc

    def decode(self, frame_id: int, data: bytes | bytearray) -> Decoded:
        """Payload → :class:`Decoded`; never raises for a frame of a known ID and right length.

        Raises:
            UnknownFrameError: the DBC has no message with this ID.
            FrameLengthError: ``len(data)`` is not the message's DLC.
        """
        try:
            length, decode, name = self._decoders[frame_id]
        except (KeyError, TypeError):
            raise UnknownFrameError(f"no message with frame ID {_id_text(frame_id)} in {self._path.name}") from None
        if len(data) != length:
            raise FrameLengthError(f'Expected {length} bytes for message "{name}" ({_id_text(frame_id)}), '
                                   f'but got {len(data)}.')
        return decode(data)

    def decode_message(self, msg: can.Message) -> Decoded:
        """Decode a ``can.Message``; remote and error frames and an extended ID flag the
        DBC does not have count as unknown frames (UnknownFrameError)."""
        if msg.is_error_frame or msg.is_remote_frame or \
                self._extended.get(msg.arbitration_id, msg.is_extended_id) != msg.is_extended_id:
            raise UnknownFrameError(f"not a data frame of {self._path.name}: {msg!r}")
        return self.decode(msg.arbitration_id, msg.data)

    def can_message(self, name: str, data: bytes, *, timestamp: float = 0.0) -> can.Message:
        """A ``can.Message`` carrying ``data`` as message ``name`` (ID and ID format from the DBC)."""
        message = self.message(name)
        return can.Message(arbitration_id=message.frame_id, data=data, is_extended_id=message.is_extended_frame,
                           dlc=len(data), timestamp=timestamp)

    def out_of_range(self, decoded: Decoded) -> tuple[str, ...]:
        """Names of the signals of ``decoded`` outside their DBC min/max (cold path, for logs)."""
        layout = self._layout(decoded.name)
        bad = []
        for signal, (r_lo, r_hi) in zip(layout.signals, layout.raw_bounds):
            value = decoded.values[signal.name]
            raw = round((value - signal.conversion.offset) / signal.conversion.scale)
            if not r_lo <= raw <= r_hi and raw not in (signal.conversion.choices or {}):
                bad.append(signal.name)
        return tuple(bad)

    def saturate(self, name: str, values: Mapping[str, float]) -> dict[str, float]:
        """Clamp each value into its signal's [min, max]; NaN becomes the start value.

        What the sender of a diagnostic or truth frame (EcuStatus1/2, PlantTruth,
        PlantStatus) does before ``encode``. The control cores saturate their own
        outputs on purpose; do not use this to hide a missed saturation.

        Raises:
            CodecError: a key that is not a signal ``encode`` takes.
        """
        layout = self._layout(name)
        message = self.message(name)
        out: dict[str, float] = {}
        for key, value in values.items():
            if key not in layout.data_signals:
                raise CodecError(_keys_problem(layout, values))
            lo, hi = self.signal_range(name, key)
            if value != value:
                signal = message.get_signal_by_name(key)
                value = _physical(signal, signal.raw_initial or 0)
            out[key] = lo if value < lo else (hi if value > hi else value)
        return out

    # ------------------------------------------------------ frames helpers
    def encode_sensor_reading(self, reading: SensorReading, counter: int) -> bytes:
        """SensorReading → PlantSensors payload. Raises CodecError (range, counter)."""
        try:
            return self._enc_sensors(counter, wheel_speed=reading.wheel_speed,
                                     chamber_pressure=reading.chamber_pressure,
                                     vehicle_speed=reading.vehicle_speed)
        except CodecError:
            raise
        except (TypeError, ValueError, OverflowError) as exc:
            raise CodecError(f'PlantSensors: cannot encode {reading!r}: {exc}') from exc

    def sensor_reading(self, decoded: Decoded) -> SensorReading:
        """The SensorReading of a decoded PlantSensors frame (check ``decoded.ok`` first)."""
        values = self._values_of(decoded, "PlantSensors")
        return SensorReading(float(values["wheel_speed"]), float(values["chamber_pressure"]),
                             float(values["vehicle_speed"]))

    def encode_valve_command(self, command: ValveCommand, counter: int, sensor_counter_echo: int) -> bytes:
        """ValveCommand → ValveCommand payload; ``sensor_counter_echo`` is the
        PlantSensors counter this command answers. Raises CodecError."""
        try:
            return self._enc_valves(counter, inlet_valve_duty=command.inlet_duty,
                                    outlet_valve_duty=command.outlet_duty, ecu_mode=command.mode,
                                    sensor_counter_echo=sensor_counter_echo)
        except CodecError:
            raise
        except (TypeError, ValueError, OverflowError) as exc:
            raise CodecError(f'ValveCommand: cannot encode {command!r}: {exc}') from exc

    def valve_command(self, decoded: Decoded) -> ValveCommand:
        """The ValveCommand of a decoded ValveCommand frame; its echo is
        ``decoded.values["sensor_counter_echo"]``.

        Raises:
            CodecError: not a ValveCommand frame, or values out of range (check ``decoded.ok``).
        """
        values = self._values_of(decoded, "ValveCommand")
        return ValveCommand(float(values["inlet_valve_duty"]), float(values["outlet_valve_duty"]),
                            AbsMode(values["ecu_mode"]))

    def encode_slip_target(self, hint: SlipTargetHint, counter: int) -> bytes:
        """SlipTargetHint → SlipTarget payload. Raises CodecError."""
        try:
            return self._enc_slip(counter, slip_target=hint.slip_target, surface=hint.surface_code)
        except CodecError:
            raise
        except (TypeError, ValueError, OverflowError) as exc:
            raise CodecError(f'SlipTarget: cannot encode {hint!r}: {exc}') from exc

    def slip_target_hint(self, decoded: Decoded) -> SlipTargetHint:
        """The SlipTargetHint of a decoded SlipTarget frame (check ``decoded.ok`` first)."""
        values = self._values_of(decoded, "SlipTarget")
        return SlipTargetHint(float(values["slip_target"]), int(values["surface"]))

    def encode_plant_truth(self, truth: PlantTruth) -> bytes:
        """PlantTruth → PlantTruth payload (slip, friction, surface, p_w, distance).

        A diagnostic frame: each value is saturated into its signal's range first, as
        the DBC's comment for PlantTruth prescribes. Raises CodecError (not a number).
        """
        values = self.saturate("PlantTruth", {
            "slip": truth.slip, "friction": truth.friction, "surface": truth.surface_code,
            "wheel_cylinder_pressure": truth.wheel_cylinder_pressure, "vehicle_distance": truth.distance})
        try:
            return self._enc_truth(**values)
        except CodecError:
            raise
        except (TypeError, ValueError, OverflowError) as exc:
            raise CodecError(f'PlantTruth: cannot encode {truth!r}: {exc}') from exc

    def quantise(self, value: _Quantised) -> _Quantised:
        """What the bus does to a value: encode, then decode (same type back).

        The offline simulation uses this to reproduce bus quantisation exactly.

        Raises:
            CodecError: a value out of the DBC's range (the bus could not carry it).
        """
        if isinstance(value, SensorReading):
            return self.sensor_reading(self._dec_sensors(self.encode_sensor_reading(value, 0)))
        if isinstance(value, ValveCommand):
            return self.valve_command(self._dec_valves(self.encode_valve_command(value, 0, 0)))
        if isinstance(value, SlipTargetHint):
            return self.slip_target_hint(self._dec_slip(self.encode_slip_target(value, 0)))
        raise CodecError(f"cannot quantise a {type(value).__name__}")

    def generated_source(self, name: str) -> str:
        """The generated Python source of a message's fast functions ('' for fast=False)."""
        self._layout(name)
        return self._compiled[name].source

    # ------------------------------------------------------------ internals
    def _layout(self, name: str) -> _Layout:
        try:
            return self._layout_by_name[name]
        except KeyError:
            raise CodecError(f"no message {name!r} in {self._path.name}") from None

    def _signal(self, name: str, signal: str) -> cantools.database.can.Signal:
        try:
            return self.message(name).get_signal_by_name(signal)
        except KeyError:
            raise CodecError(f"no signal {signal!r} in message {name!r}") from None

    def _values_of(self, decoded: Decoded, name: str) -> dict[str, Any]:
        if decoded.name != name:
            raise CodecError(f'Expected a decoded "{name}" frame, but got "{decoded.name}".')
        if not decoded.in_range:
            raise CodecError(f'"{name}" frame has values outside the DBC range: '
                             f'{", ".join(self.out_of_range(decoded))}.')
        return decoded.values

    def _value_problem(self, name: str, values: Mapping[str, Any], exc: Exception) -> CodecError:
        for key, value in values.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)) or value != value:
                if not isinstance(value, int):
                    return CodecError(f'Expected signal "{key}" value to be a number in message '
                                      f'"{name}", but got {value!r}.')
        return CodecError(f'Message "{name}": cannot encode {dict(values)!r}: {exc}')


@functools.cache
def default_codec() -> Codec:
    """The fast codec of the packaged DBC, built once per process."""
    return Codec()


# -------------------------------------------------------------------- benchmark

def _benchmark(number: int = 20000) -> str:
    """Per-frame cost of cantools vs the generated path for the control messages, µs."""
    import timeit

    fast, slow = Codec(fast=True), Codec(fast=False)
    db = fast.database
    samples = {
        "PlantSensors": ({"wheel_speed": 123.45, "chamber_pressure": 7.5e6, "vehicle_speed": 33.3}, 5),
        "ValveCommand": ({"inlet_valve_duty": 0.25, "outlet_valve_duty": 0.6, "ecu_mode": 1,
                          "sensor_counter_echo": 5}, 5),
        "SlipTarget": ({"slip_target": 0.16, "surface": 3}, 5),
    }
    rows = ["| message | cantools encode | cantools encode+CRC | fast encode (with CRC) | cantools decode "
            "| cantools decode+CRC check | fast decode (with CRC check) | Codec(fast=False) round trip "
            "| Codec() round trip |",
            "|---|---|---|---|---|---|---|---|---|"]

    def us(fn: Callable[[], object]) -> float:
        best = min(timeit.repeat(fn, number=number, repeat=5))
        return best / number * 1e6

    for name, (values, counter) in samples.items():
        message = db.get_message_by_name(name)
        data_id = fast.data_id(name)
        full = {**values, f"{name}_CRC": 0, f"{name}_Counter": counter}
        payload = fast.encode(name, values, counter)
        frame_id = message.frame_id
        enc_ct = us(lambda: message.encode(full))
        enc_ct_crc = us(lambda: cantools.autosar.apply_profile2_crc(message.encode(full), data_id))
        enc_fast = us(lambda: fast.encode(name, values, counter))
        dec_ct = us(lambda: message.decode(payload, decode_choices=False))
        dec_ct_crc = us(lambda: (message.decode(payload, decode_choices=False),
                                 cantools.autosar.compute_profile2_crc(payload, data_id)))
        dec_fast = us(lambda: fast.decode(frame_id, payload))
        rt_slow = us(lambda: slow.decode(frame_id, slow.encode(name, values, counter)))
        rt_fast = us(lambda: fast.decode(frame_id, fast.encode(name, values, counter)))
        rows.append(f"| {name} | {enc_ct:.2f} | {enc_ct_crc:.2f} | {enc_fast:.2f} | {dec_ct:.2f} | "
                    f"{dec_ct_crc:.2f} | {dec_fast:.2f} | {rt_slow:.2f} | {rt_fast:.2f} |")
    payload = fast.encode("PlantSensors", samples["PlantSensors"][0], 5)
    crc_ct = us(lambda: cantools.autosar.compute_profile2_crc(payload, 161))
    crc_table = us(lambda: crc8_profile2(payload, 161))
    rows.append("")
    rows.append(f"CRC8 over 7 bytes + data ID: crccheck (cantools.autosar) {crc_ct:.2f} µs, "
                f"table-driven crc8_profile2 {crc_table:.2f} µs (the generated code unrolls it further).")
    reading = SensorReading(123.45, 7.5e6, 33.3)
    command = ValveCommand(0.25, 0.6, AbsMode.ACTIVE)
    rows.append(f"Helpers: encode_sensor_reading {us(lambda: fast.encode_sensor_reading(reading, 5)):.2f} µs, "
                f"encode_valve_command {us(lambda: fast.encode_valve_command(command, 5, 5)):.2f} µs, "
                f"quantise(SensorReading) {us(lambda: fast.quantise(reading)):.2f} µs, "
                f"quantise(ValveCommand) {us(lambda: fast.quantise(command)):.2f} µs.")
    return "\n".join(rows)


def main() -> None:
    print(_benchmark())


if __name__ == "__main__":
    main()
