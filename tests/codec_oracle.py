"""The codec tests' references. :class:`OracleCodec` is a ``Codec`` whose encode and
decode functions are cantools' ``Message.encode``/``decode`` and ``cantools.autosar``'s
profile 2 CRC instead of the generated ones.

``tests/test_codec.py`` runs its contract tests on both and compares their bytes and
decoded values on random frames of every message: the generated codec is proven
byte-equal to cantools. Not for production (10× slower); it lives with the tests.
:func:`fd_and_extended_copy` writes the DBC with other frame kinds.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cantools
import cantools.autosar

from abs_common.codec import Codec, Decoded
from abs_common.codec.generate import (Compiled, Layout, checked_counter, keys_problem, no_counter_problem,
                                       range_error)
from abs_common.codec.schema import tolerant_bounds
from abs_common.errors import CodecError
from dbc import dbc_path


class OracleCodec(Codec):
    """``Codec`` on top of cantools: the same API, cantools' bytes and values."""

    def _compile(self, layouts: tuple[Layout, ...]) -> tuple[Compiled, ...]:
        return tuple(cantools_functions(layout, self.database.get_message_by_name(layout.name))
                     for layout in layouts)


def cantools_functions(layout: Layout, message: Any) -> Compiled:
    """encode, encode_map and decode of one message on cantools' Message.encode/decode
    and cantools.autosar (the same contract as the generated functions)."""
    protected = layout.data_id is not None
    by_name = {s.name: s for s in layout.signals}
    checks = [(s, *tolerant_bounds(s), s.conversion.choices or {}) for s in layout.signals]

    def encode_map(values: Mapping[str, Any], counter: Any) -> bytes:
        if set(values) != set(layout.data_signals):
            raise CodecError(keys_problem(layout, values))
        for key, value in values.items():
            if not isinstance(value, (int, float)) or (isinstance(value, float) and not math.isfinite(value)):
                raise range_error(layout.name, by_name[key], value)      # cantools: round(inf) errors
        data = dict(values)
        if protected:
            assert layout.counter_modulus is not None
            data[layout.crc_signal] = 0
            data[layout.counter_signal] = checked_counter(layout.name, counter, layout.counter_modulus)
        elif counter is not None:
            raise CodecError(no_counter_problem(layout, counter))
        try:
            payload = message.encode(data, strict=True)
        except (cantools.database.EncodeError, ValueError, TypeError, OverflowError) as exc:
            raise CodecError(str(exc)) from exc
        if protected:
            payload = bytes(cantools.autosar.apply_profile2_crc(payload, layout.data_id))
        return bytes(payload)

    def encode(*args: Any, **kwargs: Any) -> bytes:
        counter = None
        if protected:
            counter, args = (args[0], args[1:]) if args else (kwargs.pop("counter"), ())
        values = dict(zip(layout.data_signals, args, strict=False))   # positional: the first signals, the rest by name
        values.update(kwargs)
        return encode_map(values, counter)

    def decode(data: bytes | bytearray) -> Decoded:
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

    return Compiled(encode, encode_map, decode, "")


def fd_and_extended_copy(tmp_path: Path) -> Path:
    """The packaged DBC with PlantTruth on a 29-bit ID, EcuStatus1 a CAN FD frame with bit
    rate switch (CANFD_BRS's default) and EcuStatus2 one without (CANFD_BRS 0)."""
    formats = ",".join(['"StandardCAN"', '"ExtendedCAN"', '"reserved"', '"J1939PG"'] + ['"reserved"'] * 10
                       + ['"StandardCAN_FD"', '"ExtendedCAN_FD"'])
    edits = [
        (" 1024 ", f" {0x400 | 0x80000000} "),                        # bit 31: a 29-bit ID
        ('BA_DEF_ "BusType" STRING ;\n', f'BA_DEF_ "BusType" STRING ;\nBA_DEF_ BO_ "VFrameFormat" ENUM {formats};\n'
                                         'BA_DEF_ BO_ "CANFD_BRS" ENUM "0","1";\n'),
        ('BA_DEF_DEF_ "BusType" "CAN";\n', 'BA_DEF_DEF_ "BusType" "CAN";\nBA_DEF_DEF_ "VFrameFormat" "StandardCAN";\n'
                                           'BA_DEF_DEF_ "CANFD_BRS" "1";\n'),
        ('BA_ "GenMsgCycleTime" BO_ 768 10;\n', 'BA_ "GenMsgCycleTime" BO_ 768 10;\nBA_ "VFrameFormat" BO_ 768 14;\n'
                                                'BA_ "VFrameFormat" BO_ 769 14;\nBA_ "CANFD_BRS" BO_ 769 0;\n'),
    ]
    text = dbc_path().read_text(encoding="cp1252")
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "fd_and_extended.dbc"
    path.write_text(text, encoding="cp1252")
    return path
