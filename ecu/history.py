"""The ECU's own record of measured chamber pressure, read back one known delay ago.

Everything on the ECU that needs x2(t − T(t)) reads it from here: the NDO's delay
compensator (ecu/ndo.py), the friction observer (ecu/slip_estimator.py), the
baselines' delay predictor and the rule-based controller's pressure memory
(ecu/baselines/).
"""

from __future__ import annotations

import math


class PressureHistory:
    """Measured x2 at every step in a ring buffer, read back at a delay, Pa.

    ``push(x2, dt)`` once per step, then ``delayed(T)`` (T in s) or ``delayed_steps(n)``
    (n = T/dt steps, a float) gives x2 from that long before the newest sample, linearly
    interpolated between samples. The read reaches back at most to the first sample
    (before the start: the first sample) and at most length − 2 steps (the buffer holds
    ``max_delay`` plus 4 steps, so only a delay beyond ``max_delay`` meets that bound).
    A change of dt refills the buffer with the newest sample: the older samples lie on
    another grid.
    """

    __slots__ = ("_buffer", "_head", "_count", "_dt", "_max_delay")

    def __init__(self, max_delay: float) -> None:
        self._max_delay = max_delay
        self._buffer: list[float] = []
        self._head = 0
        self._count = 0
        self._dt = -1.0

    def reset(self) -> None:
        """Forget every sample (a new stop)."""
        self._buffer = []
        self._head = 0
        self._count = 0
        self._dt = -1.0

    def push(self, pressure: float, dt: float) -> None:
        """Record this step's measured x2 (Pa); ``dt`` is the step (s)."""
        if dt != self._dt:
            fill = self._buffer[self._head - 1] if self._buffer else pressure
            self._buffer = [fill] * (math.ceil(self._max_delay / dt) + 4)
            self._head = 0
            self._dt = dt
        self._buffer[self._head] = pressure
        self._head = (self._head + 1) % len(self._buffer)
        self._count += 1

    def delayed(self, delay: float) -> float:
        """x2 ``delay`` seconds before the newest sample, Pa (0 before the first push)."""
        return self.delayed_steps(delay / self._dt)

    def delayed_steps(self, steps: float) -> float:
        """x2 ``steps`` steps (a float ≥ 0) before the newest sample, Pa (0 before the first push).

        The one read rule: ``steps`` is capped at min(samples − 1, length − 2) and floored
        at 0, then x2 is interpolated between the two samples around it.
        """
        buf = self._buffer
        if not buf:
            return 0.0
        n = len(buf)
        available = float(min(self._count - 1, n - 2))
        if steps > available:
            steps = available
        if steps < 0.0:
            steps = 0.0
        whole = int(steps)
        frac = steps - whole
        newest = self._head - 1
        a = buf[(newest - whole) % n]
        if frac == 0.0:
            return a
        b = buf[(newest - whole - 1) % n]
        return a + (b - a) * frac

    def newest(self) -> float:
        """The last x2 pushed, Pa (0 before the first push)."""
        return self._buffer[self._head - 1] if self._buffer else 0.0
