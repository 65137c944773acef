"""Generation of each message's encode and decode functions from the DBC.

For every message, :func:`compile_fast` writes Python source from the cantools
``Message`` (start bit, length, byte order, signedness, scale, offset, min, max,
E2E data ID) and compiles it once: integer shifts and masks on one ``int``, the
range checks and rounding cantools applies, and the profile 2 CRC unrolled over
:data:`~abs_common.codec.crc.CRC8_PAIR_TABLE`. No layout is written by hand.
:class:`Decoded` is what every decode function returns.
"""

from __future__ import annotations

import operator
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

from ..errors import CodecError
from .crc import CRC8_PAIR_TABLE, CRC8_TABLE
from .schema import bit_range, e2e, physical_bounds, raw_bounds, tolerant_bounds

__all__ = ["Decoded", "Layout", "Compiled", "layout_of", "compile_fast", "generate", "range_error",
           "checked_counter", "keys_problem", "no_counter_problem"]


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


class Layout(NamedTuple):
    """What the generated functions of one message are built from."""

    name: str
    frame_id: int
    length: int
    signals: tuple[Any, ...]            # cantools Signal objects, DBC order
    data_signals: tuple[str, ...]        # what encode takes (all but CRC/counter)
    data_id: int | None                  # E2E profile 2 data ID, None = unprotected
    crc_signal: str | None
    counter_signal: str | None
    counter_modulus: int | None          # 2 ** (counter length); None = unprotected
    raw_bounds: tuple[tuple[int, int], ...]


class Compiled(NamedTuple):
    """One message's functions (``source`` is '' for functions not generated here)."""

    encode: Callable[..., bytes]        # ([counter,] *signals), signals by position or keyword
    encode_map: Callable[[Mapping[str, Any], Any], bytes]
    decode: Callable[[bytes | bytearray], Decoded]
    source: str


def layout_of(message: Any) -> Layout:
    """The :class:`Layout` of a cantools ``Message`` (validated by ``schema.validate``)."""
    protection = e2e(message)
    data_id = None if protection is None else protection[1]
    crc_name = None if protection is None else f"{message.name}_CRC"
    counter_name = None if protection is None else f"{message.name}_Counter"
    signals = tuple(message.signals)
    modulus = None
    if counter_name is not None:
        modulus = 1 << message.get_signal_by_name(counter_name).length
    return Layout(
        name=message.name, frame_id=message.frame_id, length=message.length, signals=signals,
        data_signals=tuple(s.name for s in signals if s.name not in (crc_name, counter_name)),
        data_id=data_id, crc_signal=crc_name, counter_signal=counter_name, counter_modulus=modulus,
        raw_bounds=tuple(raw_bounds(s) for s in signals),
    )


# ------------------------------------------------------------- shared errors

def range_error(message_name: str, signal: Any, value: Any) -> CodecError:
    """The error for a value outside [min, max], worded as cantools words it."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        lo, hi = physical_bounds(signal)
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


def checked_counter(message_name: str, counter: Any, modulus: int) -> int:
    """``counter`` as an int in 0..modulus-1 (ints, bools and numpy ints pass), else CodecError."""
    try:
        value = operator.index(counter)
    except TypeError:
        value = None
    if value is None or not 0 <= value < modulus:
        raise CodecError(f'Expected alive counter of message "{message_name}" to be an int in '
                         f'0..{modulus - 1}, but got {counter!r}.')
    return value


def keys_problem(layout: Layout, values: Mapping[str, Any]) -> str:
    """What is wrong with the keys of ``values`` for ``layout``'s encode."""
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


def no_counter_problem(layout: Layout, counter: Any) -> str:
    return f'Message "{layout.name}" has no E2E alive counter, but got counter={counter!r}.'


# ------------------------------------------------------------- code generation

def _shift(signal: Any, length: int) -> tuple[str, int]:
    """('_w', shift) in the little-endian payload int, or ('_wb', shift) in the big-endian one."""
    if signal.byte_order == "little_endian":
        return "_w", int(signal.start)
    network_msb = 8 * (signal.start // 8) + (7 - signal.start % 8)
    return "_wb", int(8 * length - network_msb - signal.length)


def _crc_lines(layout: Layout) -> list[str]:
    """Unrolled CRC8 over payload bytes 1..n-1 and the data ID, two bytes per table look-up.

    ``_x`` is that byte stream as a little-endian int (payload int ``_w`` shifted
    down a byte, the data ID on top); ``_T2`` folds two CRC8 steps into one.
    """
    assert layout.data_id is not None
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


def _encode_source(layout: Layout, index: int) -> list[str]:
    """``encode_<i>([counter,] *signals)``: range checks, rounding, one OR of shifted raws, CRC;
    ``encode_map_<i>(values, counter)``: the strict key check, then the positional function."""
    n_bytes = layout.length
    protected = layout.data_id is not None
    uses_be = any(s.byte_order == "big_endian" for s in layout.signals)
    params = ", ".join(layout.data_signals)
    head = f"_counter, {params}" if protected else params
    body: list[str] = []
    if protected:
        body.append(f"if _counter not in _COUNTERS_{index} or _counter.__class__ is not _int:")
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
        lo, hi = tolerant_bounds(signal)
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

    args = ", ".join(f"_v[{s!r}]" for s in layout.data_signals)
    src.append(f"def encode_map_{index}(_v, _counter):")
    src.append(f"    if _len(_v) != {len(layout.data_signals)}: _wrong_keys({index}, _v)")
    if protected:
        src.append(f"    return encode_{index}(_counter, {args})")
    else:
        src.append(f"    if _counter is not None: _no_counter({index}, _counter)")
        src.append(f"    return encode_{index}({args})")
    return src


def _decode_source(layout: Layout, index: int) -> list[str]:
    """``decode_<i>(data)``: shifts and masks, sign extension, scaling, raw range test, CRC."""
    n_bytes = layout.length
    protected = layout.data_id is not None
    uses_be = any(s.byte_order == "big_endian" for s in layout.signals)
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
        bit_lo, bit_hi = bit_range(signal)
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
    return [f"def decode_{index}(_data):"] + [f"    {line}" for line in body]


def generate(layout: Layout, index: int) -> str:
    """Source of ``encode_<i>``, ``encode_map_<i>`` and ``decode_<i>`` for one message."""
    return "\n".join(_encode_source(layout, index) + _decode_source(layout, index)) + "\n"


def compile_fast(layouts: tuple[Layout, ...]) -> tuple[Compiled, ...]:
    """Generate and compile every message's functions, in the order of ``layouts``."""
    def out_of_range(index: int, i: int, value: Any) -> None:
        raise range_error(layouts[index].name, layouts[index].signals[i], value)

    def choice_ok(index: int, i: int, value: Any) -> bool:
        conv = layouts[index].signals[i].conversion
        try:
            return conv.numeric_scaled_to_raw(value) in conv.choices
        except (TypeError, ValueError, OverflowError):
            return False

    def counter(index: int, value: Any) -> int:
        layout = layouts[index]
        assert layout.counter_modulus is not None
        return checked_counter(layout.name, value, layout.counter_modulus)

    def wrong_keys(index: int, values: Mapping[str, Any]) -> None:
        raise CodecError(keys_problem(layouts[index], values))

    def no_counter(index: int, value: Any) -> None:
        raise CodecError(no_counter_problem(layouts[index], value))

    namespace: dict[str, Any] = {
        "__builtins__": {},
        "_round": round, "_len": len, "_int": int, "_from_bytes": int.from_bytes,
        "_T": CRC8_TABLE, "_T2": CRC8_PAIR_TABLE, "_Decoded": Decoded,
        "_new": tuple.__new__,
        "_out_of_range": out_of_range, "_choice_ok": choice_ok, "_check_counter": counter,
        "_wrong_keys": wrong_keys, "_no_counter": no_counter,
    }
    compiled = []
    for index, layout in enumerate(layouts):
        if layout.counter_modulus is not None:
            namespace[f"_COUNTERS_{index}"] = range(layout.counter_modulus)
        source = generate(layout, index)
        exec(compile(source, f"<abs_common.codec generated: {layout.name}>", "exec"), namespace)
        compiled.append(Compiled(namespace[f"encode_{index}"], namespace[f"encode_map_{index}"],
                                 namespace[f"decode_{index}"], source))
    return tuple(compiled)
