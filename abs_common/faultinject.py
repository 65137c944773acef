"""Fault injection at the bus boundary: a bus wrapper that drops, delays, duplicates
and corrupts the frames a node sends, and an injector node that adds frames of its own.

Both are test doubles in the sense of ros2_control's test components: the node
under test runs unchanged on a real python-can bus; only what crosses the boundary
is altered. Every fault is active in a window ``[start, end)`` of the injector's
clock (simulated time in the campaign, so a campaign is deterministic) and draws
its randomness from its own seeded generator.

Kinds (``Fault.kind``) and their parameters:

=================  ===============================================================
drop               ``probability`` (1.0 = a burst: every frame in the window)
delay              ``delay`` s added to each frame; ``jitter`` s uniform extra
duplicate          each frame sent twice
bad_crc            ``probability`` of flipping the CRC byte
frozen_counter     the alive counter stays at its value at the window's start
stuck              ``signal`` keeps its value at the window's start
offset             ``signal`` + ``amount`` (a sensor step)
noise              ``signal`` + N(0, ``sigma``) (clamped into the DBC range)
out_of_range       ``signal``'s raw field set to all ones (beyond the DBC max), CRC valid
edge_stop          the tone wheel's edges stop (ProductionSensors): the edge count keeps
                   its value at the window's start, the newest edge's age grows with time
                   (saturating at the field's maximum) while the wheel turns on
edge_rate          the edge stream of a wheel ``amount`` rad/s faster: from the newest real
                   edge at the window's start, virtual edges at the real edges' speed
                   (``teeth`` per revolution, the last real period) plus ``amount``
edge_jitter        each real edge's time moved by N(0, (``amount``·T)²), T the last real
                   edge period (``amount``: relative, e.g. three times the tone wheel's
                   tooth-pitch error); the newest edge's age shows it while it is newest
=================  ===============================================================

Signal faults re-encode the frame with the codec, keeping its alive counter and
recomputing the E2E CRC: the receiver sees a well-formed frame with wrong data.
The injector node's kinds (``flood``, ``rogue_valves``) are in :class:`InjectorNode`.
"""

from __future__ import annotations

import heapq
import itertools
import math
import random
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can

from .bus import BusWrapper
from .codec import Codec, crc8_profile2, default_codec
from .errors import ConfigError

EDGE_KINDS = ("edge_stop", "edge_rate", "edge_jitter")
BUS_KINDS = ("drop", "delay", "duplicate", "bad_crc", "frozen_counter", "stuck", "offset", "noise",
             "out_of_range", *EDGE_KINDS)
NODE_KINDS = ("flood", "rogue_valves", "replay")


@dataclass(frozen=True, slots=True)
class Fault:
    """One fault: ``kind`` on frames of message ``target`` (a DBC name) in ``[start, end)`` s."""

    kind: str
    start: float = 1.0
    end: float = float("inf")
    target: str = "PlantSensors"
    probability: float = 1.0
    delay: float = 0.0
    jitter: float = 0.0
    signal: str = ""
    amount: float = 0.0
    sigma: float = 0.0
    rate: int = 1            # flood / rogue: frames per injector step
    seed: int = 1
    teeth: int = 48          # edge_rate: the tone wheel's teeth (its pitch 2π/teeth)

    def __post_init__(self) -> None:
        if self.kind not in BUS_KINDS + NODE_KINDS:
            raise ConfigError("kind", f"one of {', '.join(BUS_KINDS + NODE_KINDS)}", self.kind)
        if not 0.0 <= self.probability <= 1.0:
            raise ConfigError("probability", "a probability in [0, 1]", self.probability)
        if self.end < self.start:
            raise ConfigError("end", f"a time after start = {self.start:g} s", self.end)
        if self.kind in EDGE_KINDS and self.target != "ProductionSensors":
            raise ConfigError("target", f"ProductionSensors (the frame with the edges) for {self.kind}", self.target)
        if not 4 <= self.teeth <= 1000:
            raise ConfigError("teeth", "a tooth count in [4, 1000]", self.teeth)

    def active(self, now: float) -> bool:
        return self.start <= now < self.end


@dataclass
class InjectionStats:
    dropped: int = 0
    delayed: int = 0
    duplicated: int = 0
    corrupted: int = 0
    altered: int = 0
    injected: int = 0
    first_event: float | None = None

    def event(self, now: float) -> None:
        if self.first_event is None:
            self.first_event = now


class FaultyBus(BusWrapper):
    """A ``can.BusABC`` in front of ``bus``: ``send`` applies the active faults;
    everything else passes through (:class:`abs_common.bus.BusWrapper`: receive,
    filters, state, iteration, Notifier, ``shutdown``, which shuts ``bus`` down too).

    ``clock`` gives the fault windows' time. Delayed frames are held and sent by
    :meth:`pump` (call it every step) once due; ``stats`` counts what was done.
    """

    def __init__(self, bus: can.BusABC, faults: list[Fault] | tuple[Fault, ...], clock: Callable[[], float], *,
                 codec: Codec | None = None) -> None:
        self.faults = [f for f in faults if f.kind in BUS_KINDS]
        self.clock = clock
        self.codec = codec or default_codec()
        self.stats = InjectionStats()
        self._rng = {id(f): random.Random(f.seed) for f in self.faults}
        self._held: list[tuple[float, int, can.Message]] = []
        self._order = itertools.count()
        self._frozen: dict[int, Any] = {}      # id(fault) → the value captured at the window's start
        self._edges: dict[int, _EdgeState] = {}   # id(fault) → an edge fault's state
        self._ids = {name: self.codec.frame_id(name) for name in {f.target for f in self.faults}}
        super().__init__(bus)

    @property
    def bus(self) -> can.BusABC:
        """The wrapped bus."""
        if self._wrapped is None:
            raise can.CanOperationError("the faulty bus is shut down")
        return self._wrapped

    # -- send: where the faults are -------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        now = self.clock()
        out = [msg]
        for fault in self.faults:
            if msg.arbitration_id != self._ids[fault.target]:
                continue
            if not fault.active(now):
                self._frozen.pop(id(fault), None)
                if fault.kind in EDGE_KINDS:
                    self._edge_state(fault, msg).observe(now, *self._edge_fields(fault.target, msg))
                continue
            out = [altered for m in out for altered in self._apply(fault, m, now)]
        delay = 0.0
        for fault in self.faults:
            if fault.kind == "delay" and fault.active(now) and msg.arbitration_id == self._ids[fault.target]:
                delay += fault.delay + self._rng[id(fault)].uniform(0.0, fault.jitter)
        for m in out:
            if delay > 0.0:
                self.stats.delayed += 1
                self.stats.event(now)
                heapq.heappush(self._held, (now + delay, next(self._order), m))
            else:
                self.bus.send(m, timeout)

    def pump(self, now: float) -> None:
        """Send every held frame whose time has come."""
        held = self._held
        while held and held[0][0] <= now + 1e-12:
            _, _, msg = heapq.heappop(held)
            self.bus.send(msg)

    # -- the faults -----------------------------------------------------------------------
    def _apply(self, fault: Fault, msg: can.Message, now: float) -> list[can.Message]:
        kind = fault.kind
        rng = self._rng[id(fault)]
        stats = self.stats
        if kind == "drop":
            if fault.probability >= 1.0 or rng.random() < fault.probability:
                stats.dropped += 1
                stats.event(now)
                return []
            return [msg]
        if kind == "duplicate":
            stats.duplicated += 1
            stats.event(now)
            return [msg, _copy(msg, bytes(msg.data))]
        if kind == "delay":
            return [msg]                        # scheduled in send()
        data = bytearray(msg.data)
        name = fault.target
        if kind == "bad_crc":
            if rng.random() >= fault.probability:
                return [msg]
            data[0] ^= 0xFF
            stats.corrupted += 1
            stats.event(now)
            return [_copy(msg, bytes(data))]
        if kind == "frozen_counter":
            frozen = self._frozen.setdefault(id(fault), data[1] & 0x0F)
            data[1] = (data[1] & 0xF0) | frozen
            self._seal(name, data)
            stats.altered += 1
            stats.event(now)
            return [_copy(msg, bytes(data))]
        if kind == "out_of_range":
            signal = self.codec.message(name).get_signal_by_name(fault.signal)
            word = int.from_bytes(data, "little") | (((1 << signal.length) - 1) << signal.start)
            data = bytearray(word.to_bytes(len(data), "little"))
            self._seal(name, data)
            stats.altered += 1
            stats.event(now)
            return [_copy(msg, bytes(data))]
        # Signal faults: decode, change one value, re-encode with the same counter.
        decoded = self.codec.decode(msg.arbitration_id, bytes(data))
        values = {k: decoded.values[k] for k in self.codec.signals(name)}
        if kind in EDGE_KINDS:
            state = self._edge_state(fault, msg)
            count, age = state.apply(now, int(values["wheel_edge_count"]), float(values["wheel_edge_age"]), rng)
            values["wheel_edge_count"] = count
            values["wheel_edge_age"] = age
            stats.altered += 1
            stats.event(now)
            return [_copy(msg, self.codec.encode(name, values, decoded.counter))]
        value = values[fault.signal]
        if kind == "stuck":
            value = self._frozen.setdefault(id(fault), value)
        elif kind == "offset":
            value = value + fault.amount
        elif kind == "noise":
            value = value + rng.gauss(0.0, fault.sigma)
        lo, hi = self.codec.signal_range(name, fault.signal)
        values[fault.signal] = min(max(value, lo), hi)
        stats.altered += 1
        stats.event(now)
        return [_copy(msg, self.codec.encode(name, values, decoded.counter))]

    def _edge_state(self, fault: Fault, msg: can.Message) -> _EdgeState:
        state = self._edges.get(id(fault))
        if state is None:
            age_max = self.codec.signal_range(fault.target, "wheel_edge_age")[1]
            modulus = 1 << self.codec.message(fault.target).get_signal_by_name("wheel_edge_count").length
            state = self._edges[id(fault)] = _EdgeState(fault, age_max, modulus)
        return state

    def _edge_fields(self, name: str, msg: can.Message) -> tuple[int, float]:
        values = self.codec.decode(msg.arbitration_id, bytes(msg.data)).values
        return int(values["wheel_edge_count"]), float(values["wheel_edge_age"])

    def _seal(self, name: str, data: bytearray) -> None:
        data_id = self.codec.data_id(name)
        if data_id is not None:
            data[0] = crc8_profile2(bytes(data), data_id)


class _EdgeState:
    """An edge fault's view of the real edge stream (followed before its window too) and
    what it sends in the window (module docstring: edge_*)."""

    def __init__(self, fault: Fault, age_max: float, modulus: int) -> None:
        self.kind = fault.kind
        self.amount = fault.amount
        self.pitch = 2.0 * math.pi / fault.teeth
        self.modulus = modulus                   # the edge count's wrap, from the DBC
        self.age_max = age_max
        self.count = -1                          # the real stream's last count (−1: none yet)
        self.edge_time = -math.inf               # its newest edge's time, s
        self.period = math.inf                   # its last edge period, s
        self.started = False
        self.frozen_count = 0                    # edge_stop, edge_rate: the count sent
        self.frozen_time = 0.0                   # the newest edge sent, s
        self.phase = 0.0                         # edge_rate: pitches since the last virtual edge
        self.last = 0.0
        self.jitter = 0.0                        # edge_jitter: the newest edge's shift, s

    def observe(self, now: float, count: int, age: float) -> bool:
        """Follow the real stream; True if this frame brought a real edge."""
        if self.count < 0:
            self.count = count
            if age < self.age_max:
                self.edge_time = now - age
            return False
        delta = (count - self.count) % self.modulus
        self.count = count
        if delta == 0 or age >= self.age_max:
            return False
        t = now - age
        if t > self.edge_time > -math.inf:
            self.period = (t - self.edge_time) / delta
        self.edge_time = t
        return True

    def _start(self, now: float) -> None:
        self.started = True
        self.frozen_count = self.count
        self.frozen_time = self.edge_time if self.edge_time > -math.inf else now
        self.last = now
        if math.isfinite(self.period):
            speed = self.pitch / self.period + self.amount
            self.phase = min(max((now - self.frozen_time) * speed / self.pitch, 0.0), 0.999)

    def apply(self, now: float, count: int, age: float, rng: random.Random) -> tuple[int, float]:
        """The frame's (edge count, edge age) as the fault makes them."""
        new = self.observe(now, count, age)
        if not self.started:
            self._start(now)
        if self.kind == "edge_stop":
            return self.frozen_count, min(now - self.frozen_time, self.age_max)
        if self.kind == "edge_jitter":
            if new and math.isfinite(self.period):
                self.jitter = rng.gauss(0.0, self.amount * self.period)
            return count, min(max(age - self.jitter, 0.0), self.age_max)
        # edge_rate: the virtual wheel's angle, in pitches, at the real speed plus amount.
        speed = (self.pitch / self.period if math.isfinite(self.period) else 0.0) + self.amount
        h = now - self.last
        self.last = now
        if speed > 0.0 and h > 0.0:
            self.phase += speed * h / self.pitch
            while self.phase >= 1.0:
                self.phase -= 1.0
                self.frozen_count = (self.frozen_count + 1) % self.modulus
                self.frozen_time = now - self.phase * self.pitch / speed
        return self.frozen_count, min(max(now - self.frozen_time, 0.0), self.age_max)


def _copy(msg: can.Message, data: bytes) -> can.Message:
    """``msg`` with ``data``: the same ID and frame kind (a CAN FD frame stays one)."""
    return can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=msg.is_extended_id,
                       dlc=len(data), timestamp=msg.timestamp, is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch)


class InjectorNode:
    """A node of its own on the bus: a flood of frames with IDs the DBC does not define
    (``flood``), a rogue sender of well-formed ValveCommand frames with the ECU's ID
    (``rogue_valves``: inlet closed, outlet open, i.e. no brake), or a replay of the
    newest ``target`` frame it has overheard (``replay``: ``rate`` copies a step, the
    genuine sender silent or not). The rogue is the worst case for E2E: it listens to
    the ECU's frames and sends the next alive counter, so its frame is the fresh one
    and the ECU's own next frame looks repeated. ``frame``: how the rogue puts its payload
    on the bus (default ``codec.can_message``; under fd-secoc a keyless forger's frame,
    ``abs_hil.attacks``); a replay re-sends the frame it heard as it was."""

    def __init__(self, bus: can.BusABC, faults: list[Fault] | tuple[Fault, ...], *, codec: Codec | None = None,
                 frame: Callable[[str, bytes], can.Message] | None = None) -> None:
        self.bus = bus
        self.faults = [f for f in faults if f.kind in NODE_KINDS]
        self.codec = codec or default_codec()
        self.frame = frame or self.codec.can_message
        self.stats = InjectionStats()
        self._rng = {id(f): random.Random(f.seed) for f in self.faults}
        known = set(self.codec.frame_ids.values())
        self._unknown = [i for i in range(0x7FF) if i not in known]
        self._counter = 7
        self._modulus = self.codec.counter_modulus("ValveCommand")
        self._replay_ids = {self.codec.frame_id(f.target): f.target for f in self.faults if f.kind == "replay"}
        self._heard: dict[str, can.Message] = {}
        self.sent: dict[str, int] = {}          # frames of DBC messages it injected, by name

    def emit(self, now: float, sensor_counter: int = 0) -> None:
        """Send this step's injected frames."""
        valve_id = self.codec.frame_id("ValveCommand")
        while (heard := self.bus.recv(0.0)) is not None:       # what the rogue and the replay overhear
            if heard.arbitration_id == valve_id and len(heard.data) > 1:
                self._counter = (heard.data[1] + 1) % self._modulus
            target = self._replay_ids.get(heard.arbitration_id)
            if target is not None:
                self._heard[target] = heard
        for fault in self.faults:
            if not fault.active(now):
                continue
            rng = self._rng[id(fault)]
            for _ in range(fault.rate):
                if fault.kind == "flood":
                    frame_id = rng.choice(self._unknown)
                    data = bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 8)))
                    msg = can.Message(arbitration_id=frame_id, data=data, is_extended_id=False, dlc=len(data))
                elif fault.kind == "replay":
                    recorded = self._heard.get(fault.target)
                    if recorded is None:
                        break
                    msg = _copy(recorded, bytes(recorded.data))
                else:
                    command = self.codec.encode("ValveCommand", {"inlet_valve_duty": 0.0, "outlet_valve_duty": 1.0,
                                                                 "ecu_mode": 1, "sensor_counter_echo": sensor_counter},
                                                self._counter)
                    self._counter = (self._counter + 1) % self._modulus
                    msg = self.frame("ValveCommand", command)
                self.bus.send(msg)
                self.stats.injected += 1
                self.stats.event(now)
                if fault.kind != "flood":
                    name = fault.target if fault.kind == "replay" else "ValveCommand"
                    self.sent[name] = self.sent.get(name, 0) + 1

    def shutdown(self) -> None:
        self.bus.shutdown()
