"""The vehicle reference speed v̂: a small Kalman filter on the accelerometer, anchored
where the wheel rolls freely, with the uncertainty it carries.

State x = [v, b, s]: the speed the integrated accelerometer gives (m/s), the
accelerometer's bias b and the grade's g·sin θ (both m/s²). The accelerometer reads the
specific force plus its bias, a_m = v' + s + b (a level road: s = 0), so::

    v_(k+1) = v_k + dt·(a_m − b − s),   b, s: random walks (q_b, q_s)

Measurements (scalar updates, H the row that maps x to the measured value):

``anchor(speed, variance)``: a wheel that rolls freely, Φ·ω = v̂ (the lead-in's fit at the
    brake onset, a spin-up release during the stop). The accelerometer lags its input by
    its nominal filter time constant τ_a (a constant the ECU is built with), so the
    integrated speed lags too; the output v̂ = v + τ_a·(a_m − b − s) takes that back and
    the anchor compares with it: H = [1, −τ_a, −τ_a]. One not taken in a release
    (``trusted`` False) and more than ``anchor_gate`` σ below v̂ is weighed at the gate
    (a wheel that still slips is slower than the car, never faster). v̂ stops at 0.
``offset(c, variance)``: the lead-in's accelerometer offset c = b + s: H = [0, 1, 1].
``friction(μ̂·g)``: the second measure of the deceleration the issue names. The tyre
    force is what the accelerometer sees besides its bias (a_m − b = −μ·g·cos θ), and
    the friction observer's μ̂ (``ecu.slip_estimator.FrictionObserver``: the wheel
    dynamics with the nominal J, k_p) measures μ: z = F[a_m] + μ̂·g = b, H = [0, 1, 0],
    with the accelerometer through the observer's own low-pass F so that both carry the
    same lag. Its variance is (σ_μ0)² + (r_μ·μ̂·g)²: the nominal model's error scales with
    the friction (a 10 % k_p error is 10 % of μ̂). It tells b from s, never c = b + s
    better than the lead-in did: with c known the update moves b and s in opposite
    directions (their covariance), so a wrong nominal model cannot pull v̂ off. It
    matters where c is not known: a stop with no lead-in.

Which quantity drifts: only the integral of the error of b + s (and the accelerometer's
noise, σ_a·√(dt·t) ≈ 4 mm/s over 6 s). An uncalibrated bias of 0.1 m/s² gives ≈ 0.6 m/s
after 6 s; the lead-in fit leaves ≈ 0.01 m/s², ≈ 0.06 m/s, which is ≈ 1 % at 6 m/s and
grows as v falls. ``sigma`` (1σ of v̂, m/s) is what the releases (``releases``) watch.

Pure floats: the covariance as six named floats, no numpy; predict ≈ 20 flops a step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from abs_common.params import Params, require_range


@dataclass(frozen=True, slots=True)
class ReferenceSpeedParams(Params):
    """The filter's noise model.

    accel_noise: σ of one accelerometer sample, m/s². accel_lag: τ_a, the accelerometer's
    nominal filter time constant, s. bias_walk, grade_walk: random-walk densities of b and s,
    m/s² per √s. initial_speed_sigma: 1σ of v before any anchor, m/s. initial_bias_sigma,
    initial_grade_sigma: 1σ of b and s before any measurement, m/s². friction_sigma,
    friction_relative: the μ̂·g measurement's σ = hypot(friction_sigma, friction_relative·μ̂·g)
    (m/s², –) of one mean over ``friction_interval`` s (the nominal model's error does not
    average out over samples, so the measure is taken as the mean of an interval, not as
    a thousand independent samples a second); friction_relative = 0 and friction_sigma = inf
    switch it off.
    """

    _key_prefix: ClassVar[str] = "reference_speed"

    accel_noise: float = 0.05
    accel_lag: float = 0.002
    bias_walk: float = 1e-4
    grade_walk: float = 1e-4
    initial_speed_sigma: float = 2.0
    initial_bias_sigma: float = 0.3
    initial_grade_sigma: float = 0.3
    friction_sigma: float = 0.2
    friction_relative: float = 0.15
    friction_interval: float = 0.1
    anchor_gate: float = 4.0

    def __post_init__(self) -> None:
        require_range("reference_speed.accel_noise", self.accel_noise, 0.0, 10.0)
        require_range("reference_speed.accel_lag", self.accel_lag, 0.0, 0.1)
        require_range("reference_speed.bias_walk", self.bias_walk, 0.0, 10.0)
        require_range("reference_speed.grade_walk", self.grade_walk, 0.0, 10.0)
        require_range("reference_speed.initial_speed_sigma", self.initial_speed_sigma, 0.0, 100.0, low_open=True)
        require_range("reference_speed.initial_bias_sigma", self.initial_bias_sigma, 0.0, 10.0, low_open=True)
        require_range("reference_speed.initial_grade_sigma", self.initial_grade_sigma, 0.0, 10.0, low_open=True)
        if not (self.friction_sigma > 0.0):
            require_range("reference_speed.friction_sigma", self.friction_sigma, 0.0, math.inf, low_open=True)
        require_range("reference_speed.friction_relative", self.friction_relative, 0.0, 10.0)
        require_range("reference_speed.friction_interval", self.friction_interval, 0.0, 100.0, low_open=True)
        require_range("reference_speed.anchor_gate", self.anchor_gate, 0.0, 1000.0, low_open=True)


class ReferenceSpeedEstimator:
    """``predict(a_m, dt)`` every step, then any measurement; ``speed`` is v̂ (m/s, lag
    taken back), ``sigma`` its 1σ (m/s), ``bias`` b̂ and ``grade`` ŝ (m/s²), ``offset`` b̂ + ŝ."""

    __slots__ = (
        "_dt",
        "_f_mu",
        "_f_sum",
        "_f_time",
        "_lag",
        "_qb",
        "_qs",
        "_qv",
        "accel",
        "anchors",
        "b",
        "discounted",
        "params",
        "pbb",
        "pbs",
        "pss",
        "pvb",
        "pvs",
        "pvv",
        "s",
        "v",
    )

    def __init__(self, params: ReferenceSpeedParams = ReferenceSpeedParams()) -> None:
        self.params = params
        self._lag = params.accel_lag
        self._dt = -1.0
        self.reset()

    def reset(self, speed: float = 0.0) -> None:
        """Start again at ``speed`` (m/s) with the initial uncertainties."""
        p = self.params
        self.v = speed
        self.b = 0.0
        self.s = 0.0
        self.pvv = p.initial_speed_sigma ** 2
        self.pbb = p.initial_bias_sigma ** 2
        self.pss = p.initial_grade_sigma ** 2
        self.pvb = self.pvs = self.pbs = 0.0
        self.accel = 0.0          # the last calibrated acceleration a_m − b − s, m/s²
        self.anchors = 0
        self.discounted = False   # the last anchor was weighed at the gate (``anchor``)
        self._f_sum = 0.0         # the friction measure's interval: Σ(F[a_m] + μ̂·g), Σμ̂·g, time
        self._f_mu = 0.0
        self._f_time = 0.0

    # -- outputs -------------------------------------------------------------------------
    @property
    def speed(self) -> float:
        """v̂ = v + τ_a·(a_m − b − s), m/s, never below 0."""
        v = self.v + self._lag * self.accel
        return v if v > 0.0 else 0.0

    @property
    def offset(self) -> float:
        """b̂ + ŝ, m/s²: what is taken off the accelerometer."""
        return self.b + self.s

    @property
    def bias(self) -> float:
        return self.b

    @property
    def grade(self) -> float:
        return self.s

    @property
    def sigma(self) -> float:
        """1σ of ``speed``, m/s."""
        lag = self._lag
        var = (self.pvv - 2.0 * lag * (self.pvb + self.pvs)
               + lag * lag * (self.pbb + 2.0 * self.pbs + self.pss))
        return math.sqrt(var) if var > 0.0 else 0.0

    # -- the filter ----------------------------------------------------------------------
    def predict(self, accel: float, dt: float) -> float:
        """One step with the raw accelerometer reading ``accel`` (m/s²); returns v̂."""
        if dt != self._dt:
            p = self.params
            self._dt = dt
            self._qv = (p.accel_noise * dt) ** 2
            self._qb = p.bias_walk * p.bias_walk * dt
            self._qs = p.grade_walk * p.grade_walk * dt
        a = accel - self.b - self.s
        self.accel = a
        v = self.v + dt * a
        # A braked car does not reverse: v̂ stops at 0 (the covariance goes on as before).
        self.v = v if v > 0.0 else 0.0
        # P ← F·P·Fᵀ + Q with F = [[1, −dt, −dt], [0, 1, 0], [0, 0, 1]].
        pvb, pvs, pbb, pbs, pss = self.pvb, self.pvs, self.pbb, self.pbs, self.pss
        cb = pbb + pbs          # Cov(b + s, b)
        cs = pbs + pss          # Cov(b + s, s)
        self.pvv += -2.0 * dt * (pvb + pvs) + dt * dt * (cb + cs) + self._qv
        self.pvb = pvb - dt * cb
        self.pvs = pvs - dt * cs
        self.pbb = pbb + self._qb
        self.pss = pss + self._qs
        v = self.v + self._lag * a
        return v if v > 0.0 else 0.0

    def _update(self, hv: float, hb: float, hs: float, innovation: float, variance: float) -> None:
        """x ← x + K·innovation for the row H = [hv, hb, hs] and measurement variance."""
        pvv, pvb, pvs, pbb, pbs, pss = self.pvv, self.pvb, self.pvs, self.pbb, self.pbs, self.pss
        # P·Hᵀ
        gv = pvv * hv + pvb * hb + pvs * hs
        gb = pvb * hv + pbb * hb + pbs * hs
        gs = pvs * hv + pbs * hb + pss * hs
        total = hv * gv + hb * gb + hs * gs + variance
        if not total > 0.0:
            return
        inv = 1.0 / total
        kv, kb, ks = gv * inv, gb * inv, gs * inv
        self.v += kv * innovation
        self.b += kb * innovation
        self.s += ks * innovation
        # P ← P − K·(P·Hᵀ)ᵀ
        self.pvv = pvv - kv * gv
        self.pvb = pvb - kv * gb
        self.pvs = pvs - kv * gs
        self.pbb = pbb - kb * gb
        self.pbs = pbs - kb * gs
        self.pss = pss - ks * gs
        self.accel += -(kb + ks) * innovation

    def initialise(self, speed: float, offset: float, speed_var: float, speed_offset_cov: float,
                   offset_var: float) -> None:
        """Start from a joint estimate of v̂ (m/s) and c = b + s (m/s²) with its covariance
        (the lead-in's fit): b and its variance stay (what the friction measure told), s = c − b;
        the state's other covariances follow (Cov(b, s) = −Var(b), Cov(v, b) = 0)."""
        lag = self._lag
        pbb = self.pbb
        self.s = offset - self.b
        self.pss = offset_var + pbb
        self.pbs = -pbb
        self.pvb = 0.0
        self.pvs = speed_offset_cov
        self.pvv = speed_var
        # v is the integrated speed; the output adds τ_a·a: start the integral so the output is ``speed``.
        self.v = speed - lag * self.accel
        self.anchors += 1

    def anchor(self, speed: float, variance: float, trusted: bool = True) -> float:
        """A freely rolling wheel says v̂ = ``speed`` (m/s) with ``variance`` (m²/s²); returns
        the innovation (m/s).

        ``trusted``: the wheel was let go for it (a release's dump: the outlet open, the wheel
        spun up to the road). Otherwise (a controller's own dump) an anchor below v̂ by more
        than ``anchor_gate`` σ of the innovation is weighed as if it sat at the gate (a
        bounded-influence update) and ``discounted`` is set: a braked wheel is never faster
        than the car, but one that still slips is slower, and an oscillating wheel at its
        turning point passes the rolling test (evaluation-00198: 16 % slip on ice, 23 σ,
        which pulled v̂ 4.7 m/s and the grade 0.64 m/s² down). The pipeline then asks for a
        release, whose anchor tells a slipping wheel from a v̂ that drifted.
        """
        lag = self._lag
        innovation = speed - self.speed
        self.discounted = False
        if not trusted:
            sigma = self.sigma
            gate = self.params.anchor_gate * math.sqrt(sigma * sigma + variance)
            if innovation < -gate:
                scale = innovation / self.params.anchor_gate
                variance = scale * scale - sigma * sigma
                self.discounted = True
        self._update(1.0, -lag, -lag, innovation, variance)
        self.anchors += 1
        return innovation

    def set_offset(self, offset: float, variance: float) -> None:
        """A measurement of b + s (m/s², the lead-in's accelerometer offset)."""
        self._update(0.0, 1.0, 1.0, offset - self.b - self.s, variance)

    def friction(self, filtered_accel: float, friction_deceleration: float, dt: float) -> None:
        """The μ̂·g measurement, one step of it: ``filtered_accel`` is a_m through the friction
        observer's low-pass (m/s²), ``friction_deceleration`` μ̂·g (m/s²); the update is made
        with the mean of each ``friction_interval``."""
        p = self.params
        self._f_sum += (filtered_accel + friction_deceleration) * dt
        self._f_mu += friction_deceleration * dt
        self._f_time += dt
        if self._f_time < p.friction_interval - 1e-12:
            return
        span = self._f_time
        mean = self._f_sum / span
        rel = p.friction_relative * self._f_mu / span
        self._f_sum = self._f_mu = self._f_time = 0.0
        variance = p.friction_sigma * p.friction_sigma + rel * rel
        if math.isinf(variance):
            return
        self._update(0.0, 1.0, 0.0, mean - self.b, variance)
