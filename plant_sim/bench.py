"""The test bench's surface hint: when a SlipTarget frame goes out.

Cyclic every ``cycle`` and on change, but never closer than ``min_gap`` to the
previous frame (the DBC's GenMsgCycleTime and GenMsgDelayTime). The offline sim
uses the same object, so the ECU sees the same slip target at the same step
offline and over the bus.
"""

from __future__ import annotations

from abs_common.frames import SlipTargetHint


class HintSender:
    def __init__(self, cycle: float, min_gap: float | None = None) -> None:
        self.cycle = cycle
        self.min_gap = cycle if min_gap is None else min_gap
        self._last_time: float | None = None
        self._last_hint: SlipTargetHint | None = None

    def due(self, now: float, hint: SlipTargetHint) -> bool:
        """True if a frame carrying ``hint`` goes out now; then it counts as sent."""
        last = self._last_time
        if last is None:
            send = True
        else:
            gap = now - last + 1e-9
            send = gap >= self.cycle or (hint != self._last_hint and gap >= self.min_gap)
        if send:
            self._last_time = now
            self._last_hint = hint
        return send

    @property
    def last_sent(self) -> SlipTargetHint | None:
        return self._last_hint
