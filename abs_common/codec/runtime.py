"""The runtime :class:`Codec`: the DBC's frames, encoded and decoded by the generated functions.

The contract (strict encode, a decode that reports instead of raising) is in the
package docstring, :mod:`abs_common.codec`.
"""

from __future__ import annotations

import functools
import inspect
import os
from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType
from typing import Any, NamedTuple, TypeVar

import can
import cantools

from dbc import dbc_path

from ..errors import CodecError
from ..frames import SENSOR_PRESETS, PlantTruth, ProductionReading, SensorReading, SlipTargetHint, ValveCommand
from ..wire import AbsMode, SurfaceCode
from .generate import Compiled, Decoded, Layout, compile_fast, keys_problem, layout_of
from .schema import frame_kind, load_database, physical, physical_bounds, sensor_preset, validate

__all__ = ["Codec", "FrameSpec", "UnknownFrameError", "FrameLengthError", "default_codec"]

_Quantised = TypeVar("_Quantised", SensorReading, ProductionReading, ValveCommand, SlipTargetHint)

# can.Message's parameters in python-can's order (4.x). Passed by position, a frame is
# built quicker than with keywords (benchmarks/test_codec_bench.py measures both); the
# order is checked once here, so that a python-can with another order gets keywords.
_MESSAGE_PARAMETERS = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame",
                       "channel", "dlc", "data", "is_fd", "is_rx", "bitrate_switch")
_POSITIONAL = tuple(inspect.signature(can.Message.__init__).parameters)[1:len(_MESSAGE_PARAMETERS) + 1] \
    == _MESSAGE_PARAMETERS
_Message = can.Message


class UnknownFrameError(CodecError):
    """A frame ID the DBC does not define (or a remote or error frame, or one whose
    ID length or FD flag differs from the DBC's)."""


class FrameLengthError(CodecError):
    """A payload whose length is not the DBC's DLC for that ID."""


class FrameSpec(NamedTuple):
    """What a node needs to put one message on the bus and to watch it, from the DBC.

    length: payload bytes (the DLC). is_extended_id, is_fd, bitrate_switch: the
    frame kind (:class:`~abs_common.codec.schema.FrameKind`). cycle_time:
    GenMsgCycleTime, s. data_id: E2EDataID, or None without E2E. counter_modulus:
    the alive counter wraps modulo this (``(counter + 1) % counter_modulus``), or
    None without E2E.
    """

    name: str
    frame_id: int
    length: int
    is_extended_id: bool
    is_fd: bool
    bitrate_switch: bool
    cycle_time: float
    data_id: int | None
    counter_modulus: int | None


def _id_text(frame_id: object) -> str:
    return f"{frame_id:#x}" if isinstance(frame_id, int) else repr(frame_id)


class Codec:
    """Encode and decode every frame of the DBC; see :mod:`abs_common.codec` for the contract.

    ``Codec(dbc_file=None)``: ``dbc_file`` defaults to the packaged ``dbc/abs_hil.dbc``.

    Raises:
        DbcError: the DBC is missing or malformed (naming the file), or does not
            match :data:`~abs_common.codec.SCHEMA` and the value tables of
            :mod:`abs_common.wire` (naming every problem).
    """

    def __init__(self, dbc_file: str | os.PathLike[str] | None = None) -> None:
        path = Path(dbc_file) if dbc_file is not None else dbc_path()
        db = load_database(path)
        validate(db, str(path))
        self._path = path
        self._db = db
        self._layouts = tuple(layout_of(m) for m in db.messages)
        compiled = self._compile(self._layouts)
        self._compiled = {layout.name: c for layout, c in zip(self._layouts, compiled, strict=True)}
        self._layout_by_name = {layout.name: layout for layout in self._layouts}
        self._encode_maps = {layout.name: c.encode_map for layout, c in zip(self._layouts, compiled, strict=True)}
        self._decoders = {layout.frame_id: (layout.length, c.decode, layout.name)
                          for layout, c in zip(self._layouts, compiled, strict=True)}
        specs = {}
        for message, layout in zip(db.messages, self._layouts, strict=True):
            kind = frame_kind(message, db)
            cycle = message.cycle_time
            assert cycle is not None                  # validate() requires GenMsgCycleTime
            specs[message.name] = FrameSpec(
                name=message.name, frame_id=message.frame_id, length=message.length,
                is_extended_id=kind.is_extended_id, is_fd=kind.is_fd, bitrate_switch=kind.bitrate_switch,
                cycle_time=cycle / 1000.0, data_id=layout.data_id,
                counter_modulus=layout.counter_modulus)
        self._specs = MappingProxyType(specs)
        self._tx_kind = {s.name: (s.frame_id, s.is_extended_id, s.is_fd, s.bitrate_switch) for s in specs.values()}
        self._rx_kind = {s.frame_id: (s.is_extended_id, s.is_fd) for s in specs.values()}
        self._frame_ids = MappingProxyType({m.name: m.frame_id for m in db.messages})
        self._names = {m.frame_id: m.name for m in db.messages}
        self._presets = MappingProxyType({m.name: sensor_preset(m) for m in db.messages})
        self._sensor_frames = MappingProxyType({
            preset: next(m.name for m in db.messages if self._presets[m.name] == preset and m.name in
                         {layout.name for layout in self._layouts if layout.data_id is not None})
            for preset in SENSOR_PRESETS})
        # The hot-path helpers call these directly.
        self._enc_sensors = self._compiled["PlantSensors"].encode
        self._dec_sensors = self._compiled["PlantSensors"].decode
        self._enc_valves = self._compiled["ValveCommand"].encode
        self._dec_valves = self._compiled["ValveCommand"].decode
        self._enc_slip = self._compiled["SlipTarget"].encode
        self._dec_slip = self._compiled["SlipTarget"].decode
        self._enc_truth = self._compiled["PlantTruth"].encode
        self._enc_production = self._compiled["ProductionSensors"].encode
        self._dec_production = self._compiled["ProductionSensors"].decode

    def _compile(self, layouts: tuple[Layout, ...]) -> tuple[Compiled, ...]:
        """The functions behind encode and decode, one :class:`Compiled` per layout: the
        generated ones. ``self.database`` is set when this runs. tests/codec_oracle.py
        overrides it with cantools' own, to prove the two byte-equal."""
        return compile_fast(layouts)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self._path)!r})"

    # ----------------------------------------------------------- accessors
    @property
    def dbc_file(self) -> Path:
        return self._path

    @property
    def database(self) -> cantools.database.can.Database:
        """The cantools database (read it, do not change it)."""
        return self._db

    @property
    def frame_ids(self) -> Mapping[str, int]:
        """Message name → frame ID, read-only."""
        return self._frame_ids

    @property
    def frame_specs(self) -> Mapping[str, FrameSpec]:
        """Message name → :class:`FrameSpec`, read-only."""
        return self._specs

    def frame_spec(self, name: str) -> FrameSpec:
        """ID, DLC, frame kind, period, data ID and counter modulus of a message. Raises CodecError."""
        try:
            return self._specs[name]
        except KeyError:
            raise CodecError(f"no message {name!r} in {self._path.name}") from None

    def frame_id(self, name: str) -> int:
        return self.frame_spec(name).frame_id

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
        return self.frame_spec(name).cycle_time

    def sensor_frame(self, preset: str) -> str:
        """The sensor frame (plant to ECU) of a sensor preset: PlantSensors for ``ideal``,
        ProductionSensors for ``production``, as the DBC's SensorPreset attributes say.

        Raises:
            CodecError: not a preset of ``abs_common.frames.SENSOR_PRESETS``.
        """
        try:
            return self._sensor_frames[preset]
        except KeyError:
            raise CodecError(f"no sensor preset {preset!r} (one of {', '.join(SENSOR_PRESETS)})") from None

    def preset_messages(self, preset: str) -> tuple[str, ...]:
        """The messages a rig running sensor preset ``preset`` sends: those of the preset and
        those of every preset (SensorPreset empty), in the DBC's order. Raises CodecError."""
        self.sensor_frame(preset)
        return tuple(name for name, p in self._presets.items() if p in ("", preset))

    def is_protected(self, name: str) -> bool:
        """Whether the message carries an E2E profile 2 CRC and alive counter."""
        return self._layout(name).data_id is not None

    def data_id(self, name: str) -> int | None:
        """The E2E profile 2 data ID (E2EDataID), or None."""
        return self._layout(name).data_id

    def counter_modulus(self, name: str) -> int:
        """The alive counter wraps modulo this: 2 ** the counter signal's length (16 in profile 2).

        Raises:
            CodecError: an unknown message, or one without an E2E alive counter.
        """
        modulus = self._layout(name).counter_modulus
        if modulus is None:
            raise CodecError(f'Message "{name}" has no E2E alive counter.')
        return modulus

    def signals(self, name: str) -> tuple[str, ...]:
        """The signals ``encode`` takes for the message (all but the E2E CRC and counter)."""
        return self._layout(name).data_signals

    def signal_range(self, name: str, signal: str) -> tuple[float, float]:
        """(min, max) of a signal, physical units."""
        return physical_bounds(self._signal(name, signal))

    def start_values(self, name: str) -> dict[str, float]:
        """Physical start value (GenSigStartValue) of every signal ``encode`` takes."""
        message = self.message(name)
        out = {}
        for signal_name in self.signals(name):
            signal = message.get_signal_by_name(signal_name)
            raw = signal.raw_initial if signal.raw_initial is not None else 0
            out[signal_name] = physical(signal, raw)
        return out

    # -------------------------------------------------------- encode/decode
    def encode(self, name: str, values: Mapping[str, Any], counter: int | None = None) -> bytes:
        """Physical values → payload. ``counter`` (0..counter_modulus-1) is required for E2E
        messages and forbidden for the others; the codec fills CRC and counter.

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
            raise CodecError(keys_problem(self._layout_by_name[name], values)) from None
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
        """Decode a ``can.Message``; remote and error frames, and a frame whose ID length
        or FD flag differs from the DBC's, count as unknown frames (UnknownFrameError)."""
        kind = self._rx_kind.get(msg.arbitration_id)
        if msg.is_error_frame or msg.is_remote_frame or \
                (kind is not None and (msg.is_extended_id, msg.is_fd) != kind):
            raise UnknownFrameError(f"not a data frame of {self._path.name}: {msg!r}")
        return self.decode(msg.arbitration_id, msg.data)

    def can_message(self, name: str, data: bytes | bytearray, *, timestamp: float = 0.0) -> can.Message:
        """A ``can.Message`` carrying ``data`` as message ``name``: ID, ID length, FD and bit
        rate switch as the DBC says (:meth:`frame_spec`); a data frame, ``is_rx`` and the
        rest python-can's defaults. For the hot path: no quicker way to build the frame by
        hand (benchmarks/test_codec_bench.py). Raises CodecError for an unknown name."""
        try:
            frame_id, extended, fd, brs = self._tx_kind[name]
        except KeyError:
            raise CodecError(f"no message {name!r} in {self._path.name}") from None
        if _POSITIONAL:
            return _Message(timestamp, frame_id, extended, False, False, None, None, data, fd, True, brs)
        return _Message(timestamp=timestamp, arbitration_id=frame_id, is_extended_id=extended, data=data,
                        is_fd=fd, bitrate_switch=brs)

    def out_of_range(self, decoded: Decoded) -> tuple[str, ...]:
        """Names of the signals of ``decoded`` outside their DBC min/max (cold path, for logs)."""
        layout = self._layout(decoded.name)
        bad = []
        for signal, (r_lo, r_hi) in zip(layout.signals, layout.raw_bounds, strict=True):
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
                raise CodecError(keys_problem(layout, values))
            lo, hi = self.signal_range(name, key)
            if value != value:
                signal = message.get_signal_by_name(key)
                value = physical(signal, signal.raw_initial or 0)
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

    def encode_production_reading(self, reading: ProductionReading, counter: int) -> bytes:
        """ProductionReading → ProductionSensors payload. Raises CodecError (range, counter)."""
        try:
            return self._enc_production(counter, wheel_edge_count=reading.wheel_edge_count,
                                        wheel_edge_age=reading.wheel_edge_age,
                                        brake_pressure=reading.brake_pressure,
                                        longitudinal_acceleration=reading.longitudinal_acceleration)
        except CodecError:
            raise
        except (TypeError, ValueError, OverflowError) as exc:
            raise CodecError(f'ProductionSensors: cannot encode {reading!r}: {exc}') from exc

    def production_reading(self, decoded: Decoded) -> ProductionReading:
        """The ProductionReading of a decoded ProductionSensors frame (check ``decoded.ok`` first)."""
        values = self._values_of(decoded, "ProductionSensors")
        return ProductionReading(int(values["wheel_edge_count"]), float(values["wheel_edge_age"]),
                                 float(values["brake_pressure"]), float(values["longitudinal_acceleration"]))

    def reading(self, decoded: Decoded) -> SensorReading | ProductionReading:
        """The reading of a decoded sensor frame of either preset. Raises CodecError."""
        if decoded.name == "ProductionSensors":
            return self.production_reading(decoded)
        return self.sensor_reading(decoded)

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
        return SlipTargetHint(float(values["slip_target"]), SurfaceCode(values["surface"]))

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
        if isinstance(value, ProductionReading):
            return self.production_reading(self._dec_production(self.encode_production_reading(value, 0)))
        if isinstance(value, ValveCommand):
            return self.valve_command(self._dec_valves(self.encode_valve_command(value, 0, 0)))
        if isinstance(value, SlipTargetHint):
            return self.slip_target_hint(self._dec_slip(self.encode_slip_target(value, 0)))
        raise CodecError(f"cannot quantise a {type(value).__name__}")

    def generated_source(self, name: str) -> str:
        """The generated Python source of a message's functions ('' if they were not generated)."""
        self._layout(name)
        return self._compiled[name].source

    # ------------------------------------------------------------ internals
    def _layout(self, name: str) -> Layout:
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
    """The codec of the packaged DBC, built once per process."""
    return Codec()
