"""Worst-case bus load of the DBC's frames, from their DLCs and periods.

Classical CAN with worst-case bit stuffing. A data frame with an 11-bit ID and
``n`` data bytes takes

    bits = 47 + 8·n + floor((34 + 8·n − 1) / 4)

on the wire: 47 fixed bits (SOF, ID, RTR, IDE, r0, DLC, CRC, delimiters, ACK,
EOF and the 3-bit intermission), the data, and one stuff bit per 4 bits of the
34 + 8·n stuffable bits. A 29-bit ID adds 20 stuffable bits:
``67 + 8·n + floor((54 + 8·n − 1) / 4)``.

A message's worst-case rate is one frame per GenMsgCycleTime; a message that is
also sent on change (a GenMsgSendType containing "Spontaneous") is counted at
one frame per min(GenMsgCycleTime, GenMsgDelayTime), its minimum gap.

Run ``python -m abs_common.busload [--dbc FILE] [--bitrate BPS ...]`` for the table.
"""

from __future__ import annotations

import argparse
import os
from dataclasses import dataclass
from typing import Any, Sequence

from .codec import load_database
from .errors import DbcError

DEFAULT_BITRATES = (500_000, 1_000_000)
BUDGET_PERCENT = 60.0     # what the rig allows itself of the bus


def frame_bits(dlc: int, *, extended: bool = False) -> int:
    """Worst-case bits on the wire of one classical CAN data frame with ``dlc`` bytes."""
    if not 0 <= dlc <= 8:
        raise ValueError(f"classical CAN DLC in 0..8, got {dlc}")
    if extended:
        return 67 + 8 * dlc + (54 + 8 * dlc - 1) // 4
    return 47 + 8 * dlc + (34 + 8 * dlc - 1) // 4


@dataclass(frozen=True, slots=True)
class MessageLoad:
    """One message's share. period: the worst-case gap between two frames, s."""

    name: str
    frame_id: int
    dlc: int
    period: float
    bits_per_frame: int

    @property
    def frames_per_second(self) -> float:
        return 1.0 / self.period

    @property
    def bits_per_second(self) -> float:
        return self.bits_per_frame / self.period

    def percent(self, bitrate: float) -> float:
        return 100.0 * self.bits_per_second / bitrate


@dataclass(frozen=True, slots=True)
class BusLoad:
    """Every message's worst-case load; ``bits_per_second`` is the total."""

    messages: tuple[MessageLoad, ...]

    @property
    def bits_per_second(self) -> float:
        return sum(m.bits_per_second for m in self.messages)

    def percent(self, bitrate: float) -> float:
        """Worst-case load in percent of ``bitrate`` (bit/s)."""
        return 100.0 * self.bits_per_second / bitrate


def _worst_case_period(message: Any, source: str) -> float:
    cycle = message.cycle_time
    if not cycle:
        raise DbcError(f"{message.name}.GenMsgCycleTime", "a cycle time > 0 ms", cycle, source=source)
    period_ms = float(cycle)
    send_type = message.send_type or ""
    if "Spontaneous" in send_type:
        attr = message.dbc.attributes.get("GenMsgDelayTime") if message.dbc is not None else None
        delay = attr.value if attr is not None else 0
        if not delay:
            raise DbcError(f"{message.name}.GenMsgDelayTime",
                           f"a minimum gap > 0 ms for send type {send_type} (else its rate is unbounded)",
                           delay, source=source)
        period_ms = min(period_ms, float(delay))
    return period_ms / 1000.0


def bus_load(dbc_file: str | os.PathLike[str] | None = None, *, database: Any = None) -> BusLoad:
    """Worst-case load of every message of the DBC (the packaged one by default).

    Raises:
        DbcError: the DBC cannot be loaded, a message has no cycle time, a
            spontaneous message has no GenMsgDelayTime, or a DLC is above 8.
    """
    db = database if database is not None else load_database(dbc_file)
    source = str(dbc_file) if dbc_file is not None else "abs_hil.dbc"
    loads = []
    for message in sorted(db.messages, key=lambda m: m.frame_id):
        if message.length > 8:
            raise DbcError(f"{message.name}.DLC", "at most 8 bytes (classical CAN)", message.length, source=source)
        loads.append(MessageLoad(
            name=message.name, frame_id=message.frame_id, dlc=message.length,
            period=_worst_case_period(message, source),
            bits_per_frame=frame_bits(message.length, extended=message.is_extended_frame),
        ))
    return BusLoad(tuple(loads))


def format_table(load: BusLoad, bitrates: Sequence[float] = DEFAULT_BITRATES) -> str:
    """A Markdown table: per message and total, bits/s and percent of each bitrate."""
    rates = [f"% of {_rate_text(b)}" for b in bitrates]
    lines = ["| message | ID | DLC | period (ms) | bits/frame | frames/s | bit/s | " + " | ".join(rates) + " |",
             "|---|---|---|---|---|---|---|" + "---|" * len(bitrates)]
    for m in load.messages:
        pct = " | ".join(f"{m.percent(b):.2f}" for b in bitrates)
        lines.append(f"| {m.name} | 0x{m.frame_id:03X} | {m.dlc} | {m.period * 1000:g} | {m.bits_per_frame} | "
                     f"{m.frames_per_second:g} | {m.bits_per_second:,.0f} | {pct} |")
    pct = " | ".join(f"**{load.percent(b):.2f}**" for b in bitrates)
    lines.append(f"| **total** | | | | | {sum(m.frames_per_second for m in load.messages):g} | "
                 f"**{load.bits_per_second:,.0f}** | {pct} |")
    return "\n".join(lines)


def _rate_text(bitrate: float) -> str:
    if bitrate >= 1_000_000 and bitrate % 1_000_000 == 0:
        return f"{bitrate / 1_000_000:g} Mbit/s"
    return f"{bitrate / 1000:g} kbit/s"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m abs_common.busload", description=__doc__.splitlines()[0])
    parser.add_argument("--dbc", help="DBC file (default: the packaged dbc/abs_hil.dbc)")
    parser.add_argument("--bitrate", type=int, action="append",
                        help="bit/s; repeat for several (default: 500000 and 1000000)")
    args = parser.parse_args(argv)
    bitrates = args.bitrate or list(DEFAULT_BITRATES)
    load = bus_load(args.dbc)
    print(format_table(load, bitrates))
    print()
    for b in bitrates:
        verdict = "within" if load.percent(b) < BUDGET_PERCENT else "OVER"
        print(f"{_rate_text(b)}: {load.percent(b):.2f} % worst case, {verdict} the {BUDGET_PERCENT:g} % budget")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
