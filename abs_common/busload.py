"""Worst-case bus load of the DBC's frames, from their DLCs, frame kinds and periods.

Worst-case bit stuffing (one stuff bit per 4 bits after the first, the most a run
of 5 equal bits allows). The frame kind (11- or 29-bit ID, classical or FD, bit
rate switch) is the DBC's (``abs_common.codec.frame_kind``).

Classical CAN, 11-bit ID, ``n`` data bytes:

    bits = 47 + 8·n + floor((34 + 8·n − 1) / 4)

47 fixed bits (SOF, ID, RTR, IDE, r0, DLC, CRC 15, CRC delimiter, ACK, EOF and the
3-bit intermission), the data, and the stuff bits of the 34 + 8·n stuffable bits
(SOF to the end of the CRC). A 29-bit ID adds 20 stuffable bits (SRR, IDE, 18 ID
bits): ``67 + 8·n + floor((54 + 8·n − 1) / 4)``.

CAN FD (ISO 11898-1:2015), ``n`` bytes, CRC of 17 bits up to 16 bytes, else 21:
an arbitration phase of A = 17 bits (SOF, ID, RRS, IDE, FDF, res, BRS; 36 with a
29-bit ID), a data phase of ESI, DLC and the data (5 + 8·n bits), dynamic stuff
bits over SOF to the end of the data, floor((A + 5 + 8·n − 1) / 4), then the
stuff count (4 bits) and the CRC with their fixed stuff bits (one before them and
one after every 4: 6 for CRC 17, 7 for CRC 21), and 13 bits at the nominal rate
(CRC delimiter, ACK, ACK delimiter, EOF, intermission). With the bit rate switch,
ESI to the end of the CRC go at the data bit rate (their dynamic stuff bits
counted as all those after the arbitration phase's floor((A − 1) / 4)), and the
delimiter conservatively at the nominal one.

A message's worst-case rate is one frame per GenMsgCycleTime; a message that is
also sent on change (a GenMsgSendType containing "Spontaneous") is counted at
one frame per min(GenMsgCycleTime, GenMsgDelayTime), its minimum gap.

The load is that of the frames a sensor preset actually sends: the messages whose
``SensorPreset`` attribute is that preset or empty (``abs_common.frames.SENSOR_PRESETS``;
PlantSensors for ``ideal``, ProductionSensors for ``production``). ``preset=None``
counts every message of the DBC.

Run ``python -m abs_common.busload [--dbc FILE] [--preset P] [--bitrate BPS ...] [--data-bitrate BPS]``
for the table (every preset by default).
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

from .codec import FrameKind, frame_kind, load_database
from .codec.schema import FD_LENGTHS, sensor_preset
from .errors import DbcError
from .frames import SENSOR_PRESETS

DEFAULT_BITRATES = (500_000, 1_000_000)
BUDGET_PERCENT = 60.0     # what the rig allows itself of the bus
CLASSICAL = FrameKind(is_extended_id=False, is_fd=False, bitrate_switch=False)


class FrameBits(NamedTuple):
    """Worst-case bits of one data frame: ``nominal`` at the nominal (arbitration) bit
    rate, ``data`` at the data bit rate (an FD frame with bit rate switch; else 0)."""

    nominal: int
    data: int

    @property
    def total(self) -> int:
        return self.nominal + self.data


def worst_case_bits(dlc: int, kind: FrameKind = CLASSICAL) -> FrameBits:
    """Worst-case bits on the wire of one data frame with ``dlc`` bytes of the given kind.

    Raises:
        ValueError: a DLC the kind cannot carry (classical 0..8; FD one of FD_LENGTHS).
    """
    if not kind.is_fd:
        if not 0 <= dlc <= 8:
            raise ValueError(f"classical CAN DLC in 0..8, got {dlc}")
        if kind.is_extended_id:
            return FrameBits(67 + 8 * dlc + (54 + 8 * dlc - 1) // 4, 0)
        return FrameBits(47 + 8 * dlc + (34 + 8 * dlc - 1) // 4, 0)
    if dlc not in FD_LENGTHS:
        raise ValueError(f"CAN FD length in {sorted(FD_LENGTHS)}, got {dlc}")
    arbitration = 36 if kind.is_extended_id else 17
    dynamic = arbitration + 5 + 8 * dlc                 # SOF to the end of the data field
    stuff = (dynamic - 1) // 4
    stuff_arbitration = (arbitration - 1) // 4
    crc = 17 if dlc <= 16 else 21
    crc_field = 4 + crc + 1 + (4 + crc - 1) // 4        # stuff count, CRC, fixed stuff bits
    data_phase = 5 + 8 * dlc + (stuff - stuff_arbitration) + crc_field
    nominal = arbitration + stuff_arbitration + 13
    if kind.bitrate_switch:
        return FrameBits(nominal, data_phase)
    return FrameBits(nominal + data_phase, 0)


def frame_bits(dlc: int, *, extended: bool = False, fd: bool = False) -> int:
    """Worst-case bits on the wire of one data frame with ``dlc`` bytes, all phases."""
    return worst_case_bits(dlc, FrameKind(extended, fd, False)).total


@dataclass(frozen=True, slots=True)
class MessageLoad:
    """One message's share. period: the worst-case gap between two frames, s."""

    name: str
    frame_id: int
    dlc: int
    period: float
    kind: FrameKind
    bits: FrameBits

    @property
    def bits_per_frame(self) -> int:
        return self.bits.total

    @property
    def frames_per_second(self) -> float:
        return 1.0 / self.period

    @property
    def bits_per_second(self) -> float:
        return self.bits.total / self.period

    def percent(self, bitrate: float, data_bitrate: float | None = None) -> float:
        """Share of the bus time, %: nominal bits at ``bitrate``, data-phase bits at
        ``data_bitrate`` (default ``bitrate``)."""
        seconds = self.bits.nominal / bitrate + self.bits.data / (data_bitrate or bitrate)
        return 100.0 * seconds / self.period


@dataclass(frozen=True, slots=True)
class BusLoad:
    """Every message's worst-case load; ``bits_per_second`` is the total."""

    messages: tuple[MessageLoad, ...]

    @property
    def bits_per_second(self) -> float:
        return sum(m.bits_per_second for m in self.messages)

    def percent(self, bitrate: float, data_bitrate: float | None = None) -> float:
        """Worst-case load in percent of the bus time at ``bitrate`` (and ``data_bitrate``
        for the data phase of FD frames with bit rate switch; default ``bitrate``)."""
        return sum(m.percent(bitrate, data_bitrate) for m in self.messages)

    def at_step(self, dt: float, design_step: float = 1e-3) -> BusLoad:
        """The load when the rig steps at ``dt``: the step frames (GenMsgCycleTime equal to
        the design step, "every plant step") go out once per ``dt``; the others keep their
        cycle, but none goes out more often than once a step."""
        out = []
        for m in self.messages:
            period = dt if m.period <= design_step * (1 + 1e-9) else max(m.period, dt)
            out.append(MessageLoad(m.name, m.frame_id, m.dlc, period, m.kind, m.bits))
        return BusLoad(tuple(out))


def check_step_fits(dt: float, bitrate: float, data_bitrate: float | None = None, *, option: str = "--dt",
                    preset: str = "ideal") -> float:
    """The rig's worst-case load at step ``dt`` on a bus of ``bitrate`` (%), with the frames of
    sensor preset ``preset``, if the bus can carry it (≤ 100 %).

    Raises:
        ConfigError: naming ``option``: at this step the frames need more than the bus carries.
    """
    from .errors import ConfigError

    load = bus_load(preset=preset)
    percent = load.at_step(dt).percent(bitrate, data_bitrate)
    if percent > 100.0:
        # Step frames scale as 1/dt, the cyclic ones do not: the shortest step that fits.
        step = [m for m in load.messages if m.period <= 1e-3 * (1 + 1e-9)]
        cyclic = sum(m.percent(bitrate, data_bitrate) for m in load.messages if m not in step)
        per_second = sum(m.percent(bitrate, data_bitrate) * m.period for m in step)   # % at a 1 s step
        fastest = per_second / max(100.0 - cyclic, 1e-9)
        raise ConfigError(option, f"a step the bus can carry: at {dt:g} s the rig's frames need {percent:.0f} % "
                          f"of {bitrate / 1e3:g} kbit/s (the DBC's bus-load computation); "
                          f"{math.ceil(fastest * 1e6) / 1e6:g} s or longer fits", dt)
    return percent


def kind_text(kind: FrameKind) -> str:
    """"CAN 11-bit", "CAN FD 29-bit BRS", …"""
    text = f"{'CAN FD' if kind.is_fd else 'CAN'} {29 if kind.is_extended_id else 11}-bit"
    return text + " BRS" if kind.bitrate_switch else text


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


def bus_load(dbc_file: str | os.PathLike[str] | None = None, *, database: Any = None,
             preset: str | None = "ideal") -> BusLoad:
    """Worst-case load of the messages of the DBC (the packaged one by default) that sensor
    preset ``preset`` sends (its own and those of every preset; None: every message).

    Raises:
        DbcError: the DBC cannot be loaded, a message has no cycle time, a
            spontaneous message has no GenMsgDelayTime, or a DLC its frame kind
            cannot carry (above 8 for classical CAN).
        ConfigError: ``preset`` is not one of SENSOR_PRESETS.
    """
    from .errors import ConfigError

    if preset is not None and preset not in SENSOR_PRESETS:
        raise ConfigError("preset", f"one of {', '.join(SENSOR_PRESETS)}", preset)
    db = database if database is not None else load_database(dbc_file)
    source = str(dbc_file) if dbc_file is not None else "abs_hil.dbc"
    loads = []
    for message in sorted(db.messages, key=lambda m: m.frame_id):
        if preset is not None and sensor_preset(message) not in ("", preset):
            continue
        kind = frame_kind(message, db)
        try:
            bits = worst_case_bits(message.length, kind)
        except ValueError as exc:
            raise DbcError(f"{message.name}.DLC", f"a length a {kind_text(kind)} frame carries ({exc})",
                           message.length, source=source) from exc
        loads.append(MessageLoad(name=message.name, frame_id=message.frame_id, dlc=message.length,
                                 period=_worst_case_period(message, source), kind=kind, bits=bits))
    return BusLoad(tuple(loads))


def format_table(load: BusLoad, bitrates: Sequence[float] = DEFAULT_BITRATES,
                 data_bitrate: float | None = None) -> str:
    """A Markdown table: per message and total, bits/s and percent of each bitrate
    (``data_bitrate`` for the data phase of FD frames with bit rate switch)."""
    rates = [f"% of {_rate_text(b)}" for b in bitrates]
    lines = ["| message | ID | frame | DLC | period (ms) | bits/frame | frames/s | bit/s | " + " | ".join(rates) + " |",
             "|---|---|---|---|---|---|---|---|" + "---|" * len(bitrates)]
    for m in load.messages:
        pct = " | ".join(f"{m.percent(b, data_bitrate):.2f}" for b in bitrates)
        lines.append(f"| {m.name} | 0x{m.frame_id:03X} | {kind_text(m.kind)} | {m.dlc} | {m.period * 1000:g} | "
                     f"{m.bits_per_frame} | {m.frames_per_second:g} | {m.bits_per_second:,.0f} | {pct} |")
    pct = " | ".join(f"**{load.percent(b, data_bitrate):.2f}**" for b in bitrates)
    lines.append(f"| **total** | | | | | | {sum(m.frames_per_second for m in load.messages):g} | "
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
                        help="nominal bit/s; repeat for several (default: 500000 and 1000000)")
    parser.add_argument("--data-bitrate", type=int,
                        help="bit/s of the data phase of CAN FD frames with bit rate switch (default: the nominal)")
    parser.add_argument("--preset", choices=SENSOR_PRESETS, action="append",
                        help="the frames of this sensor preset; repeat for several (default: every preset)")
    args = parser.parse_args(argv)
    bitrates = args.bitrate or list(DEFAULT_BITRATES)
    for i, preset in enumerate(args.preset or SENSOR_PRESETS):
        load = bus_load(args.dbc, preset=preset)
        if i:
            print()
        print(f"Sensor preset {preset}:")
        print()
        print(format_table(load, bitrates, args.data_bitrate))
        print()
        for b in bitrates:
            percent = load.percent(b, args.data_bitrate)
            verdict = "within" if percent < BUDGET_PERCENT else "OVER"
            print(f"{_rate_text(b)}: {percent:.2f} % worst case, {verdict} the {BUDGET_PERCENT:g} % budget")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


def check_bus_carries(config: dict[str, Any], dt: float, *, option: str = "--dt",
                      preset: str = "ideal") -> float | None:
    """``check_step_fits`` for the bus python-can will open from ``config``: on a real
    interface (not ``virtual``, ``remote`` or a ``vcan`` channel, which have no bit rate),
    at the configured ``bitrate`` (python-can's usual default, 500 kbit/s, if none) and
    ``data_bitrate``. Returns the load in %, or None where no bit rate applies.

    Raises:
        ConfigError: the frames at ``dt`` need more than the bus carries.
    """
    interface = str(config.get("interface") or "")
    channel = str(config.get("channel") or "")
    if interface in ("", "virtual", "remote") or channel.startswith("vcan"):
        return None
    return check_step_fits(dt, float(config.get("bitrate") or 500_000), config.get("data_bitrate"), option=option,
                           preset=preset)
