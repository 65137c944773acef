"""Receive health, driven by the DBC: every frame is decoded, checked and counted.

For each protected (E2E profile 2) message: CRC with its data ID, and the alive
counter's step modulo the counter's DBC modulus (``Codec.counter_modulus``): 1 is
fresh; 0 repeated; 2..max_delta fresh after lost frames; more is out of order.

An out-of-order frame does not move the counter on: the receiver keeps the
sender's sequence and counts the odd frame, so a replayed old frame among the
genuine ones cannot make the genuine frames after it look out of order. It
resynchronises only when two frames in a row continue from the new counter (a
sender that restarted: AUTOSAR's SyncCounter, here of one extra frame); a frame
that continues the old sequence clears the candidate.

A repeated counter is not an E2E error: it is "no new data" (AUTOSAR's REPEATED),
as from a lockstep plant asking again on purpose. It is counted
(``repeated_counter``) and never refreshes a message's age. ``e2e_errors`` counts
what the check rejects or what was lost: bad CRCs, skipped and out-of-order counters.
Each message has a timeout of ``timeout_cycles`` × its GenMsgCycleTime. Unknown
IDs, wrong lengths and out-of-range values are counted. Nothing here raises for
a bad frame: a receive loop can never die of one.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable
from typing import Any

from .codec import Codec, Decoded, FrameLengthError, UnknownFrameError


class FrameStatus(enum.Enum):
    FRESH = "fresh"                 # valid and new: use it
    REPEATED = "repeated_counter"   # valid but the same counter as the last: not new data
    UNKNOWN = "unknown_id"
    WRONG_LENGTH = "wrong_length"
    BAD_CRC = "bad_crc"
    OUT_OF_RANGE = "out_of_range"
    OUT_OF_ORDER = "out_of_order_counter"
    NOT_FOR_US = "not_for_us"       # a known frame this node does not receive (e.g. its own ID)
    SECOC_FAILED = "secoc_failed"   # fd-secoc: the authenticator or freshness did not verify (abs_common.profile)


ERROR_KINDS = ("unknown_id", "wrong_length", "bad_crc", "out_of_range", "repeated_counter",
               "skipped_counter", "out_of_order_counter", "timeouts")


class ReceiveHealth:
    """Counts what arrives, per message and per kind of error.

    ``receives``: the names of the messages this node consumes (others are counted
    as ``not_for_us``, never as errors). ``step``: the node's step, s, when longer than
    a message's cycle time (the rig at dt > 1 ms). ``max_delta``: the largest counter step
    accepted as fresh (AUTOSAR's MaxDeltaCounter).
    """

    def __init__(self, codec: Codec, receives: Iterable[str], *, timeout_cycles: float = 3.0,
                 max_delta: int = 3, step: float | None = None) -> None:
        self.codec = codec
        self.receives = frozenset(receives)
        self.max_delta = max_delta
        # The alive counter of each protected message wraps modulo its DBC width.
        self._modulus = {name: codec.counter_modulus(name) for name in self.receives if codec.is_protected(name)}
        # A message sent "every step" (GenMsgCycleTime = the 1 ms design step) comes once
        # per ``step`` when the rig runs at another step: its timeout follows the period.
        self.timeout = {name: timeout_cycles * max(codec.cycle_time(name), step or 0.0) for name in self.receives}
        # A frame exactly ``timeout`` after the last valid one (timeout_cycles − 1 frames lost) is
        # on time: compare with a margin of a millionth of the timeout, so that a simulated
        # clock's rounding (0.004 − 0.001 > 0.003) cannot decide it.
        self._limit = {name: timeout * (1.0 + 1e-6) for name, timeout in self.timeout.items()}
        self.frames: dict[int, int] = {}                 # every frame seen, by arbitration ID
        self.errors: dict[str, int] = dict.fromkeys(ERROR_KINDS, 0)
        self.errors_by_message: dict[str, dict[str, int]] = {}
        self.last_counter: dict[str, int] = {}
        self.last_valid: dict[str, float] = {}
        self._resync: dict[str, int] = {}               # a counter a new sequence may start from
        self.resyncs = 0
        self.latest: dict[str, Decoded] = {}
        self._stale: set[str] = set()

    # -- per frame ---------------------------------------------------------------------
    def accept(self, msg: Any, now: float) -> tuple[FrameStatus, Decoded | None]:
        """Decode and check one ``can.Message``; the Decoded is returned for FRESH and REPEATED."""
        arbitration_id = msg.arbitration_id
        frames = self.frames
        frames[arbitration_id] = frames.get(arbitration_id, 0) + 1
        try:
            decoded = self.codec.decode_message(msg)
        except UnknownFrameError:
            self._count("unknown_id", None)
            return FrameStatus.UNKNOWN, None
        except FrameLengthError:
            self._count("wrong_length", self._name_or_none(arbitration_id))
            return FrameStatus.WRONG_LENGTH, None
        name = decoded.name
        if name not in self.receives:
            return FrameStatus.NOT_FOR_US, decoded
        if decoded.crc_ok is False:
            self._count("bad_crc", name)
            return FrameStatus.BAD_CRC, None
        if not decoded.in_range:
            self._count("out_of_range", name)
            return FrameStatus.OUT_OF_RANGE, None
        counter = decoded.counter
        if counter is not None:
            last = self.last_counter.get(name)
            if last is not None:
                delta = (counter - last) % self._modulus[name]
                if delta == 0:
                    self._count("repeated_counter", name)
                    return FrameStatus.REPEATED, decoded
                if delta > self.max_delta:
                    candidate = self._resync.get(name)
                    step = (counter - candidate) % self._modulus[name] if candidate is not None else 0
                    if not 1 <= step <= self.max_delta:
                        self._resync[name] = counter      # a new sequence may start here
                        self._count("out_of_order_counter", name)
                        return FrameStatus.OUT_OF_ORDER, None
                    self.resyncs += 1                     # two in a row from a new counter: a restart
                elif delta > 1:
                    self._count("skipped_counter", name, delta - 1)
            self._resync.pop(name, None)
            self.last_counter[name] = counter
        self.last_valid[name] = now
        self.latest[name] = decoded
        self._stale.discard(name)
        return FrameStatus.FRESH, decoded

    # -- timeouts ------------------------------------------------------------------------
    def age(self, name: str, now: float) -> float:
        """Seconds since the last valid ``name`` frame (inf if none yet)."""
        last = self.last_valid.get(name)
        return float("inf") if last is None else now - last

    def stale(self, name: str, now: float) -> bool:
        """True once ``name`` is older than its timeout (or was never received); each new
        timeout of a message received before is counted once."""
        if self.age(name, now) > self._limit[name]:
            if name not in self._stale and name in self.last_valid:
                self._stale.add(name)
                self._count("timeouts", name)
            return True
        return False

    # -- reporting ------------------------------------------------------------------------
    @property
    def e2e_errors(self) -> int:
        """Frames the E2E check rejected or lost: bad CRCs, skipped and out-of-order counters
        (repeats are "no new data", counted apart in ``errors["repeated_counter"]``)."""
        e = self.errors
        return e["bad_crc"] + e["skipped_counter"] + e["out_of_order_counter"]

    def summary(self) -> dict[str, Any]:
        names = {}
        for frame_id, count in sorted(self.frames.items()):
            names[self._name_or_hex(frame_id)] = count
        return {"frames": names, "errors": dict(self.errors), "e2e_errors": self.e2e_errors,
                "repeated_frames": self.errors["repeated_counter"], "resyncs": self.resyncs,
                "errors_by_message": {k: dict(v) for k, v in self.errors_by_message.items()}}

    def _count(self, kind: str, name: str | None, n: int = 1) -> None:
        self.errors[kind] += n
        if name is not None:
            per = self.errors_by_message.setdefault(name, {})
            per[kind] = per.get(kind, 0) + n

    def _name_or_none(self, frame_id: int) -> str | None:
        try:
            return self.codec.name_of(frame_id)
        except Exception:
            return None

    def _name_or_hex(self, frame_id: int) -> str:
        return self._name_or_none(frame_id) or f"0x{frame_id:03X}"
