"""The wheel speed from the tone wheel's edges, as a production ECU measures it.

Input per frame (``ProductionSensors``, sampled every dt): ``wheel_edge_count``, the
edges since start modulo 256, and ``wheel_edge_age``, the time from the newest edge to
the frame's sampling instant (timer resolution 1 µs, saturating at ``age_limit`` =
65.535 ms, which means "no edge for at least that long"). On the ECU's time base the
newest edge happened at t_e = t_s − age (t_s: the frame's sample time).

Period measurement over a window of edges (Gustafsson 2010, "Rotational speed sensors")::

    ω = (angle from edge j to edge n) / (t_e,n − t_e,j)

with n the newest edge and j an older edge the ECU saw; the angle is (n − j)·2π/N for
a wheel of N teeth (or the learned tooth angles, ``ToothAngles``). Which j:

``revolutions = 0`` (default): the oldest seen edge within ``window`` seconds of the
    newest (at least one edge back, however old, so a slow wheel still measures over its
    last period). Short lag (≈ window/2); the tooth pitch error σ_e of N teeth enters as
    σ_e/√(edges in the window), a pattern that repeats every revolution.
``revolutions = k ≥ 1``: the seen edge closest to k·N edges back (at least k·N): whole
    revolutions, where the pitch errors sum to zero and cancel; the lag is half a
    revolution (≈ 23 ms at 134 rad/s, 100 ms at 30 rad/s). Until k·N edges have been
    seen, the window rule.

Learned tooth angles (``learn_samples`` > 0, Gustafsson's classic pre-processing):
while the caller says the wheel rolls freely (``learning``; the pipeline: before the
brake), each single pitch seen is measured against the revolution centred on it (whose
angle is exactly 2π), and once every tooth has ``learn_samples`` of them the means
replace the nominal angles in the window rule. The repeating pitch error then drops
out of short windows too: a 0.3 % pitch error that gives 0.27 % speed noise on one
period leaves ≈ 0.04 % (the 1 µs timer) after a one-second lead-in at 134 rad/s.

Several edges can fall into one frame; the ECU sees the time of the newest only, so an
edge index j is "seen" when it was the newest edge of some frame.

Steps with no new edge (the documented rule): the wheel turned less than one pitch
since the newest edge, so its mean speed since then is below pitch/age; the output is
min(ω_last, pitch/age): the last measurement, held, until the time without an edge
says the wheel must be slower, then the bound, which falls as 1/age. The low-speed
limit: once age ≥ ``standstill_gap`` (or the age field saturates), and at a new edge that
comes ``standstill_gap`` or more after the one before, ω = 0 (the wheel is slower than
pitch/standstill_gap: 2.6 rad/s = 0.8 m/s on a 0.3 m wheel with 48 teeth
and 50 ms, below the ABS's stop speed of 1 m/s).

Until the second edge is seen the output is 0 and ``valid`` is False.

Pure floats, one ``update`` per frame, no clock and no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from abs_common.errors import ConfigError
from abs_common.params import Params, require_int, require_range

EDGE_COUNT_MODULUS = 256
"""``wheel_edge_count`` wraps modulo 256 (8 bits)."""


@dataclass(frozen=True, slots=True)
class EdgeSpeedParams(Params):
    """The wheel-speed measurement's constants and tuning.

    tooth_count: N, teeth (edges) per revolution (a build constant of the ECU).
    count_modulus: the edge counter's modulus (256 for 8 bits).
    age_limit: s, where the edge-age field saturates (65.535 ms = no edge for that long).
    window: s, the span of edges the window rule averages over.
    revolutions: 0 for the window rule, k ≥ 1 to average over k whole revolutions.
    standstill_gap: s without an edge from which the wheel reads 0 (the low-speed limit).
    learn_samples: measured pitches per tooth before the learned tooth angles replace the
    nominal ones (0: never learn).
    max_wheel_speed: rad/s, the fastest a wheel turns (400 ≈ 430 km/h on a 0.3 m wheel).
    Between two frames further apart than half the counter's range at that speed
    (``alias_gap``: 42 ms for 48 teeth and 8 bits) the counter may have wrapped unseen, so
    the edge numbering and the learned teeth's phase are lost: the measurement starts
    again with the nominal tooth angles (a transport loss; docs/estimation.md).
    """

    _key_prefix: ClassVar[str] = "wheel_speed"

    tooth_count: int = 48
    count_modulus: int = EDGE_COUNT_MODULUS
    age_limit: float = 0.065535
    window: float = 0.0
    revolutions: int = 0
    standstill_gap: float = 0.05
    learn_samples: int = 4
    max_wheel_speed: float = 400.0

    def __post_init__(self) -> None:
        require_int("wheel_speed.tooth_count", self.tooth_count, 4, 1000)
        require_int("wheel_speed.count_modulus", self.count_modulus, 4, 1 << 32)
        require_range("wheel_speed.age_limit", self.age_limit, 0.0, 10.0, low_open=True)
        require_range("wheel_speed.window", self.window, 0.0, 1.0)
        require_int("wheel_speed.revolutions", self.revolutions, 0, 16)
        require_range("wheel_speed.standstill_gap", self.standstill_gap, 0.0, self.age_limit, low_open=True)
        require_int("wheel_speed.learn_samples", self.learn_samples, 0, 1_000_000)
        require_range("wheel_speed.max_wheel_speed", self.max_wheel_speed, 0.0, 1e4, low_open=True)

    @property
    def pitch(self) -> float:
        """2π/N, rad: the nominal angle between two edges."""
        return 2.0 * math.pi / self.tooth_count

    @property
    def alias_gap(self) -> float:
        """s: frames further apart than this may hide a wrap of the edge counter."""
        return 0.5 * self.count_modulus * self.pitch / self.max_wheel_speed


class ToothAngles:
    """Where each tooth's edge lies on the wheel: ``position(n)`` = the angle of edge n
    (rad, from edge 0), nominally n·2π/N; ``set_pitches`` replaces the nominal pitches by
    measured ones (each tooth's share of the revolution, normalised to sum 2π). ``version``
    counts the changes (a user of ``span`` can tell when to recompute)."""

    __slots__ = ("_cumulative", "tooth_count", "version")

    def __init__(self, tooth_count: int) -> None:
        self.tooth_count = tooth_count
        self.version = 0
        self.reset()

    def reset(self) -> None:
        """Back to the nominal, evenly spaced teeth."""
        n = self.tooth_count
        self._cumulative = [2.0 * math.pi * k / n for k in range(n + 1)]
        self.version += 1

    def set_pitches(self, pitches: list[float]) -> None:
        """Pitch k = the angle from edge k to edge k + 1 (mod N), any positive scale.

        Raises:
            ConfigError: not N positive finite values.
        """
        n = self.tooth_count
        if len(pitches) != n or not all(math.isfinite(p) and p > 0.0 for p in pitches):
            raise ConfigError("wheel_speed.pitches", f"{n} positive finite values", pitches)
        scale = 2.0 * math.pi / math.fsum(pitches)
        cumulative = [0.0]
        for p in pitches:
            cumulative.append(cumulative[-1] + p * scale)
        cumulative[-1] = 2.0 * math.pi
        self._cumulative = cumulative
        self.version += 1

    def span(self, first: int, last: int) -> float:
        """The angle from edge ``first`` to edge ``last`` (last ≥ first), rad."""
        n = self.tooth_count
        turns_last, k_last = divmod(last, n)
        turns_first, k_first = divmod(first, n)
        c = self._cumulative
        return (turns_last - turns_first) * 2.0 * math.pi + c[k_last] - c[k_first]


class WheelSpeedFromEdges:
    """``update(edge_count, edge_age, sample_time) -> ω`` (rad/s), the rules of the module
    docstring. Attributes after ``update``: ``wheel_speed`` (ω), ``valid`` (at least one
    period measured), ``edges`` (the unwrapped edge index of the newest edge), ``newest_edge_time``
    (s), ``new_edge`` (this frame brought an edge), ``span`` (s, the window used, 0 if none),
    ``mid`` (s, the middle of the last measurement's window: a period measurement is the mean
    speed there, so it lags the frame's instant by t_s − mid).
    """

    __slots__ = (
        "_age_limit",
        "_alias_gap",
        "_back",
        "_count",
        "_gap",
        "_index",
        "_last_sample",
        "_learn_edges",
        "_modulus",
        "_pitch",
        "_pitch_count",
        "_pitch_sum",
        "_size",
        "_started",
        "_time",
        "_window",
        "angles",
        "edges",
        "learned",
        "learning",
        "mid",
        "new_edge",
        "newest_edge_time",
        "params",
        "resyncs",
        "span",
        "valid",
        "wheel_speed",
    )

    def __init__(self, params: EdgeSpeedParams = EdgeSpeedParams(), angles: ToothAngles | None = None) -> None:
        self.params = params
        self.angles = angles if angles is not None else ToothAngles(params.tooth_count)
        if self.angles.tooth_count != params.tooth_count:
            raise ConfigError("wheel_speed.tooth_count", f"{self.angles.tooth_count} (the tooth angles' count)",
                              params.tooth_count)
        self._pitch = params.pitch
        self._modulus = params.count_modulus
        self._back = params.revolutions * params.tooth_count
        # A table of seen edges indexed by edge number modulo its size: whole revolutions
        # plus room for the window at any speed the field can carry.
        self._size = max(max(self._back, params.tooth_count) + 8, 64)
        self._window = params.window
        self._gap = params.standstill_gap
        self._age_limit = params.age_limit
        self._alias_gap = params.alias_gap
        self.resyncs = 0                     # restarts after a gap that may hide a counter wrap
        self.reset()

    def reset(self) -> None:
        """Forget every edge (a new stop)."""
        self._index = [-1] * self._size      # edge number stored in each slot (−1: none)
        self._time = [0.0] * self._size      # its time, s
        self._started = False
        self._last_sample = -math.inf
        self._count = 0                      # last raw count seen
        self.wheel_speed = 0.0
        self.valid = False
        self.edges = 0
        self.newest_edge_time = -math.inf
        self.new_edge = False
        self.span = 0.0
        self.mid = math.nan                  # s: the middle of the last measurement's window
        self.learning = self.params.learn_samples > 0   # the caller turns it off (braking)
        self.learned = False
        self._pitch_sum = [0.0] * self.params.tooth_count
        self._pitch_count = [0] * self.params.tooth_count
        self._learn_edges = 0
        if self.learning:
            self.angles.reset()       # learned anew each stop (given angles are kept when not learning)

    def update(self, edge_count: int, edge_age: float, sample_time: float) -> float:
        """One frame: its edge counter, the newest edge's age (s) and the frame's sample
        time on the ECU's time base (s). Returns ω, rad/s."""
        saturated = edge_age >= self._age_limit
        if self._started and sample_time - self._last_sample > self._alias_gap:
            self._resync()
        self._last_sample = sample_time
        if not self._started:
            self._started = True
            self._count = edge_count
            self.edges = 0
            self.new_edge = False
            if not saturated:
                self._remember(0, sample_time - edge_age)
            return self._no_edge(edge_age, saturated)
        delta = (edge_count - self._count) % self._modulus
        self._count = edge_count
        if delta == 0 or saturated:
            self.new_edge = False
            return self._no_edge(edge_age, saturated)
        n = self.edges + delta
        self.edges = n
        self.new_edge = True
        t = sample_time - edge_age
        previous = self.newest_edge_time
        self._remember(n, t)
        if t - previous >= self._gap and previous > -math.inf:
            # The edges came slower than the low-speed limit: below it the wheel reads 0.
            self.span = t - previous
            self.valid = True
            self.wheel_speed = 0.0
            return 0.0
        if self.learning:
            self._learn(n, t)
        j, t_j = self._reference_edge(n, t)
        if j < 0:
            self.span = 0.0
            return self._no_edge(edge_age, saturated)
        period = t - t_j
        if period <= 0.0:          # two edges on one timer tick: keep the last value
            return self.wheel_speed
        self.span = period
        self.valid = True
        w = self.angles.span(j, n) / period
        self.mid = 0.5 * (t + t_j)
        self.wheel_speed = w
        return w

    # -- pieces --------------------------------------------------------------------------
    def _resync(self) -> None:
        """After a gap that may hide a counter wrap: forget the edges and the learned teeth's
        phase (nominal angles from here on; learning stays as the caller set it)."""
        learning = self.learning
        self._index = [-1] * self._size
        self._time = [0.0] * self._size
        self._started = False
        self.valid = False
        self.newest_edge_time = -math.inf
        self.new_edge = False
        self.span = 0.0
        if self.learned:
            self.angles.reset()
            self.learned = False
        self._pitch_sum = [0.0] * self.params.tooth_count
        self._pitch_count = [0] * self.params.tooth_count
        self._learn_edges = 0
        self.learning = learning
        self.resyncs += 1

    def _remember(self, n: int, t: float) -> None:
        slot = n % self._size
        self._index[slot] = n
        self._time[slot] = t
        self.newest_edge_time = t

    def _reference_edge(self, n: int, t: float) -> tuple[int, float]:
        """The older seen edge the period runs from: (edge number, time), or (−1, 0)."""
        index = self._index
        times = self._time
        size = self._size
        back = self._back
        if back:
            # Whole revolutions: the seen edge closest to ``back`` edges before n, not nearer.
            oldest = n - size + 1
            j = n - back
            while j >= oldest and j >= 0:
                slot = j % size
                if index[slot] == j:
                    return j, times[slot]
                j -= 1
        # The window: walk back over seen edges while they are within the window; the
        # first one back is taken whatever its age.
        oldest = n - size + 1
        best = -1
        best_t = 0.0
        j = n - 1
        window = self._window
        while j >= oldest and j >= 0:
            slot = j % size
            if index[slot] == j:
                t_j = times[slot]
                if best >= 0 and t - t_j > window:
                    break
                best, best_t = j, t_j
            j -= 1
        return best, best_t

    def _learn(self, n: int, t: float) -> None:
        """One pitch measured against the revolution centred on it:

            p_k = 2π·(t_(m+1) − t_m)/(t_n − t_(n−N)),   m = n − N/2 − 1, k = m mod N

        exact for a wheel at constant speed (to first order in ω̇ about the revolution's
        centre, half a pitch from the pair's). The mean per tooth replaces the nominal angles
        once every tooth has ``learn_samples`` of them, and again each revolution after."""
        teeth = self.params.tooth_count
        first = n - teeth
        m = n - teeth // 2 - 1
        if first < 0:
            return
        index = self._index
        times = self._time
        size = self._size
        s_first, s_m, s_m1 = first % size, m % size, (m + 1) % size
        if index[s_first] != first or index[s_m] != m or index[s_m1] != m + 1:
            return
        revolution = t - times[s_first]
        if revolution <= 0.0:
            return
        k = m % teeth
        self._pitch_sum[k] += 2.0 * math.pi * (times[s_m1] - times[s_m]) / revolution
        self._pitch_count[k] += 1
        self._learn_edges += 1
        if self._learn_edges >= teeth and min(self._pitch_count) >= self.params.learn_samples:
            self._learn_edges = 0
            self.angles.set_pitches([s / c for s, c in zip(self._pitch_sum, self._pitch_count, strict=True)])
            self.learned = True

    def _no_edge(self, edge_age: float, saturated: bool) -> float:
        """A frame without a new edge: hold, bounded by pitch/age; 0 past the standstill gap."""
        if saturated or edge_age >= self._gap:
            self.wheel_speed = 0.0
            return 0.0
        if edge_age > 0.0:
            bound = self._pitch / edge_age
            if bound < self.wheel_speed:
                self.wheel_speed = bound
        return self.wheel_speed

