"""The NDO-based adaptive anti-lock controller of Kwon & Yoo (Machines 2026, 14(1) 123)
as a fixed-step discrete-time object.

Symbols (paper → words):

======================  ===================================================
x1, ω                   wheel speed, rad/s (measured)
x2                      chamber pressure, Pa (measured)
x2(t − T)               the chamber pressure one pure delay T(t) ago (own history)
x3                      caliper momentum (not measured: model copy or NDO 2)
v                       reference vehicle speed, m/s
λ_opt                   slip target
ω_opt = (1−λ_opt)v/Φ    wheel-speed target
g1 = −k_p/J             pressure-to-wheel-acceleration gain (negative)
s = tanh ζ              delay compensator state; w = n2·s is its correction
z1, z2                  wheel-speed and pressure tracking surfaces
α1, ᾱ1                  virtual pressure command and its filtered copy
D̂1, D̂2                  disturbance estimates of NDO 1 (rad/s²) and NDO 2 (Pa/s)
θ̂                       RBF network weights; R(ψ) its Gaussian regressor
u_t                     total pressure-rate input, Pa/s, allocated to the valves
======================  ===================================================

Equations (Kwon & Yoo 2026, Section 3, with the printed paper's lost signs restored):

    s'   = (−n1·s + g1·(x2(t−T) − x2))/n2                      (eq. 8 with s = tanh ζ)
    z1   = x1 − ω_opt − n2·s
    α1   = (−k1·z1 − θ̂ᵀR(ψ) − γ1·D̂1 − n1·s)/g1
    D̂1   = r̂1 + ς1·z1,   r̂1' = −ς1·(θ̂ᵀR + g1·x2 + γ1·D̂1 + n1·s)
    θ̂'   = η·(R(ψ)·z1 − c·θ̂)
    ᾱ1'  = (α1 − ᾱ1)/τ,   z2 = x2 − ᾱ1
    u_t  = −k2·z2 − f2(x3) − γ2·D̂2 − g1·z1 + ᾱ1'
    D̂2   = r̂2 + ς2·z2,   r̂2' = −ς2·(f2(x3) + u_t + γ2·D̂2 − ᾱ1')
    f2(x3) = −A/(m_c·C_f)·x3
    z2 < 0: inlet duty = u_t/g2(x2), outlet 0;  z2 > 0: inlet 0, outlet = −u_t/g3(x2)

What the two observers converge to (from the equations above, with the plant's
x1' = Fw + g1·x2(t−T), Fw = μ·F_z·Φ/J + d1, and the compensator's w' = −(n1/n2)·w
+ g1·(x2(t−T) − x2)): z1' = Fw − ω_opt' + g1·x2 + n1·s, so

    D̂1' = ς1·(Fw − ω_opt' − θ̂ᵀR − γ1·D̂1)

— the delay drops out, and γ1·D̂1 + θ̂ᵀR tracks Fw − ω_opt' at the rate ς1·γ1
(s⁻¹). Likewise γ2·D̂2 tracks d2 plus the error of f2(x3) at ς2·γ2. Only the
products ς1·γ1 and ς2·γ2 shape the closed loop, so the tuning keeps γ1, γ2 at the
printed values and moves ς1, ς2 (docs/controller-tuning.md).

Discretisation and guards (docs/design-decisions.md, docs/controller-tuning.md):

- s: exact exponential update with the pressure difference held over the step; |s| < 1.
- ᾱ1: exact exponential update (τ = 0.1 ms is far below any practical step, so
  forward Euler would be unstable); ᾱ1' is the filter's increment over the step / dt.
- r̂1, r̂2, θ̂: forward Euler (with the tuned gains their own rates are ς1·γ1 = 24 s⁻¹,
  ς2·γ2 = 100 s⁻¹ and η·c = 0.6 s⁻¹: stable for dt < 20 ms).
- x3: a model copy of the caliper (x3, x4) driven by measured x2 with a first-order
  hold, discretised exactly (``scipy.linalg.expm``, imported only for this estimate);
  or f2(x3) is left to NDO 2 (``x3_estimate = "ndo"``, the default: no scipy).
- x2(t − T): ``PressureHistory`` (ecu/history.py), the ECU's ring buffer of measured x2.
- NDO 2 is fed the u_t realised after allocation and clipping (no windup of D̂2).
- Inputs are clipped to the physical ranges (ω, v ≥ 0, x2 ∈ [0, p0], λ_opt ∈ [0, 0.95],
  ω ≤ ``max_wheel_speed``, v ≤ ``max_speed``) before anything else, NaN included, so the
  duties are in [0, 1] and the state stays finite for any input.
- v is floored at ``min_speed`` in the slip; g3(x2) uses x2 ≥ ``min_pressure``; g2 uses
  p0 − x2 ≥ ``min_pressure``.
- Low-speed margin: below ``low_speed`` (m/s) the slip target is lowered linearly in v
  to (1 − ``low_speed_margin``)·λ_opt at standstill. The paper's wet target (0.08)
  lies 0.008 below the friction peak (0.088), where the steady pressure is within
  0.2 % of the pressure that locks the wheel; the slip dynamics speed up as 1/v, and
  below a few m/s a ripple that pushes λ past the peak locks the wheel before a
  20 ms delay lets any feedback act. ``low_speed = 0`` switches the margin off (the
  ``paper`` preset).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from operator import mul as _mul
from typing import Any

from abs_common.errors import ConfigError
from abs_common.frames import AbsMode, ValveCommand
from abs_common.params import ModelParams

from .base import ControllerDiagnostics, ControllerInput
from .history import PressureHistory
from .ndo_params import ABLATIONS, FAMILY_GAINS, PAPER_GAINS, PRESETS, TUNED_GAINS, X3_ESTIMATES, NdoParams

__all__ = ["ABLATIONS", "FAMILY_GAINS", "PAPER_GAINS", "PRESETS", "TUNED_GAINS", "X3_ESTIMATES", "NdoController",
           "NdoParams", "caliper_first_order_hold"]


_S_LIMIT = 1.0 - 1e-9
_MAX_SLIP_TARGET = 0.95


class NdoController:
    """Fixed-step NDO adaptive slip controller; ``step`` never reads a clock or a socket.

    The controller keeps its own time (steps × dt) for the known delay T(t) and its
    own history of measured x2 for x2(t − T).
    """

    name = "ndo"

    def __init__(self, params: NdoParams = TUNED_GAINS) -> None:
        self.params = params
        p = params.model
        nodes = params.rbf_nodes
        self._centres = tuple(-1.0 + 2.0 * i / (nodes - 1) for i in range(nodes)) if nodes > 1 else (0.0,)
        self._inv_two_width_sq = 1.0 / (2.0 * params.rbf_width ** 2)
        self._g1 = -p.brake_gain / p.wheel_inertia
        self._f2_gain = -p.piston_area / (p.caliper_mass * p.chamber_compliance)
        self._history = PressureHistory(params.delay.maximum)
        # The caliper model copy needs scipy; import it now, not in the first step (which
        # the ECU runs inside its loop), and not at all for x3_estimate = "ndo".
        self._expm = _load_expm() if params.x3_estimate == "model" else None
        self._caliper: tuple[float, ...] = ()   # (Φ, Γ0, Γ1) of the model copy, per dt
        self.reset()

    # -- state -------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget all state; the next step starts a new stop at t = 0."""
        self.time = 0.0
        self._s = 0.0                       # tanh ζ
        self._r1 = 0.0                      # r̂1
        self._r2 = 0.0                      # r̂2
        self._theta = [0.0] * len(self._centres)
        self._alpha_bar: float | None = None  # ᾱ1; None until the first step sets ᾱ1(0) = α1(0)
        self._x3 = 0.0                      # model copy of x3, x4
        self._x4 = 0.0
        self._last_x2: float | None = None
        self._history.reset()               # measured x2 at each step
        self._discrete_dt = -1.0            # rebuild the constants on the next step
        self.delayed_pressure = math.nan    # x2(t − T(t)) as used by the last step, Pa
        self._internals = (math.nan, math.nan, 0.0, 0.0, 0.0, 0.0)

    def diagnostics(self) -> ControllerDiagnostics:
        """Built on request, so the step itself allocates nothing for it."""
        return ControllerDiagnostics(*self._internals, tuple(self._theta))

    @property
    def theta(self) -> tuple[float, ...]:
        return tuple(self._theta)

    def regressor(self, psi: float) -> tuple[float, ...]:
        """R(ψ): the Gaussian nodes at ψ (ψ = λ, clipped to [0, 1] by ``step``)."""
        k = self._inv_two_width_sq
        return tuple(math.exp(-(psi - c) * (psi - c) * k) for c in self._centres)

    @property
    def compensator(self) -> float:
        """w = n2·tanh ζ, rad/s: the delay compensator's correction in z1."""
        return self.params.n2 * self._s

    # -- set-up per dt (not on the hot path after the first step) ----------------------
    def _prepare(self, dt: float) -> None:
        if not (dt > 0.0) or not math.isfinite(dt):
            raise ConfigError("dt", "a finite step > 0 s", dt)
        prm = self.params
        p = prm.model
        self._discrete_dt = dt
        self._inv_dt = 1.0 / dt
        self._s_decay = math.exp(-prm.n1 / prm.n2 * dt) if prm.delay_compensator else 1.0
        self._s_gain = (1.0 - self._s_decay) * self._g1 / prm.n1
        self._filter_decay = math.exp(-dt / prm.tau)
        if self._expm is not None:
            self._caliper = caliper_first_order_hold(p, dt, self._expm)
        # The constants of the hot path, unpacked in one go by step().
        self._consts = (
            prm.k1, prm.k2, prm.gamma1, prm.gamma2, prm.varsigma1, prm.varsigma2,
            prm.eta * dt, prm.c, prm.n1, prm.n2, self._g1, p.wheel_radius,
            p.supply_pressure, p.inlet_gain, p.outlet_gain, prm.min_pressure, prm.min_speed,
            prm.max_wheel_speed, prm.max_speed, prm.low_speed, prm.low_speed_margin,
            prm.x3_estimate == "model", self._f2_gain,
            prm.delay.mean, prm.delay.amplitude, 2.0 * math.pi * prm.delay.frequency,
            self._inv_dt, self._s_decay, self._s_gain, self._filter_decay,
            self._centres, self._inv_two_width_sq,
        )

    # -- the step ------------------------------------------------------------------------
    def step(self, measurement: ControllerInput, dt: float) -> ValveCommand:
        """One control step: measurement at t_k → valve duties held over [t_k, t_k + dt).

        Exact exponential updates for s, ᾱ1 and the caliper model copy (any dt);
        forward Euler for r̂1, r̂2, θ̂.
        """
        if dt != self._discrete_dt:
            self._prepare(dt)
        (k1, k2, gamma1, gamma2, vs1, vs2, eta_dt, leak, n1, n2, g1, radius,
         p0, inlet_gain, outlet_gain, min_p, min_speed, max_w, max_v, low_speed, low_margin,
         model_x3, f2_gain, delay_mean, delay_amp, delay_omega,
         inv_dt, s_decay, s_gain, filter_decay, centres, k_rbf) = self._consts

        # Inputs clipped to their physical ranges (NaN → the lower bound).
        x1 = measurement.wheel_speed
        x1 = x1 if x1 > 0.0 else 0.0
        x1 = x1 if x1 < max_w else max_w
        x2 = measurement.chamber_pressure
        x2 = x2 if x2 > 0.0 else 0.0
        x2 = x2 if x2 < p0 else p0
        v = measurement.vehicle_speed
        v = v if v > 0.0 else 0.0
        v = v if v < max_v else max_v
        slip_target = measurement.slip_target
        slip_target = slip_target if slip_target > 0.0 else 0.0
        slip_target = slip_target if slip_target < _MAX_SLIP_TARGET else _MAX_SLIP_TARGET
        if v < low_speed:
            slip_target *= 1.0 - low_margin * (1.0 - v / low_speed)

        # Own history of measured x2: x2(t − T(t)), linear interpolation; before the
        # start, the first sample.
        history = self._history
        history.push(x2, dt)
        x2_delayed = history.delayed_steps((delay_mean + delay_amp * math.sin(delay_omega * self.time)) * inv_dt)
        self.delayed_pressure = x2_delayed

        # Caliper model copy (x3, x4) driven by measured x2 with a first-order hold.
        last = self._last_x2
        if last is None:
            last = x2
        self._last_x2 = x2
        if model_x3:
            p00, p01, p10, p11, g00, g10, h00, h10 = self._caliper
            du = x2 - last
            x3_old = self._x3
            x4_old = self._x4
            x3 = p00 * x3_old + p01 * x4_old + g00 * last + h00 * du
            self._x4 = p10 * x3_old + p11 * x4_old + g10 * last + h10 * du
            self._x3 = x3
            f2 = f2_gain * x3
        else:
            f2 = 0.0

        # Reference and surface 1.
        wheel_speed_target = (1.0 - slip_target) * v / radius
        s = self._s
        z1 = x1 - wheel_speed_target - n2 * s

        # RBF regressor on ψ = λ (slip in [0, 1]) and the network's output θ̂ᵀR.
        psi = (v - radius * x1) / (v if v > min_speed else min_speed)
        psi = 0.0 if psi < 0.0 else (1.0 if psi > 1.0 else psi)
        exp = math.exp
        regressor = [exp(-(psi - c) * (psi - c) * k_rbf) for c in centres]
        theta = self._theta
        approx = sum(map(_mul, theta, regressor))

        # NDO 1 and the virtual pressure command.
        d1_hat = self._r1 + vs1 * z1
        alpha1 = (-k1 * z1 - approx - gamma1 * d1_hat - n1 * s) / g1

        # Command filter (exact), its derivative as the discrete increment.
        alpha_bar_old = self._alpha_bar
        if alpha_bar_old is None:
            alpha_bar_old = alpha1
        alpha_bar = alpha1 + (alpha_bar_old - alpha1) * filter_decay
        alpha_bar_rate = (alpha_bar - alpha_bar_old) * inv_dt
        self._alpha_bar = alpha_bar

        # Surface 2, NDO 2, total input.
        z2 = x2 - alpha_bar
        d2_hat = self._r2 + vs2 * z2
        u_total = -k2 * z2 - f2 - gamma2 * d2_hat - g1 * z1 + alpha_bar_rate

        # Allocation to the valves (eq. 28), then clip to [0, 1] (NaN → 0).
        inlet = outlet = 0.0
        if z2 < 0.0:
            head_p = p0 - x2
            g2 = inlet_gain * math.sqrt(head_p if head_p > min_p else min_p)
            inlet = u_total / g2
            inlet = (inlet if inlet < 1.0 else 1.0) if inlet > 0.0 else 0.0
            realised = g2 * inlet
        elif z2 > 0.0:
            g3 = outlet_gain * math.sqrt(x2 if x2 > min_p else min_p)
            outlet = -u_total / g3
            outlet = (outlet if outlet < 1.0 else 1.0) if outlet > 0.0 else 0.0
            realised = -g3 * outlet
        else:
            realised = 0.0

        # Integrate the slow states to the next step.
        self._r1 -= dt * vs1 * (approx + g1 * x2 + gamma1 * d1_hat + n1 * s)
        self._r2 -= dt * vs2 * (f2 + realised + gamma2 * d2_hat - alpha_bar_rate)
        gain = eta_dt * z1
        keep = 1.0 - eta_dt * leak
        self._theta = [keep * w + gain * r for w, r in zip(theta, regressor)]  # noqa: B905  (one weight a centre; strict= stops mypyc's native zip)
        s = s_decay * s + s_gain * (x2_delayed - x2)
        self._s = s if -_S_LIMIT < s < _S_LIMIT else math.copysign(_S_LIMIT, s)

        self.time += dt
        self._internals = (wheel_speed_target, alpha_bar, z1, z2, d1_hat, d2_hat)
        return ValveCommand(inlet, outlet, AbsMode.ACTIVE)


def _load_expm() -> Callable[[Any], Any]:
    from scipy.linalg import expm

    return expm  # type: ignore[no-any-return]


def caliper_first_order_hold(model: ModelParams, dt: float,
                             expm: Callable[[Any], Any] | None = None) -> tuple[float, ...]:
    """The caliper (x3 momentum, x4 displacement) driven by x2, discretised exactly for x2
    linear over the step (first-order hold):

        x' = F·x + G·x2,  F = [[−R_d/m_c, −k_e], [1/m_c, 0]],  G = [A, 0]ᵀ
        x(t + dt) = Φ·x(t) + Γ0·x2(t) + Γ1·(x2(t + dt) − x2(t))

    from the exponential of the block [[F·dt, G·dt, 0], [0, 0, 1], [0, 0, 0]] (``expm``:
    ``scipy.linalg.expm`` unless given). Returns (Φ00, Φ01, Φ10, Φ11, Γ0_0, Γ0_1, Γ1_0, Γ1_1).
    """
    import numpy as np

    if expm is None:
        expm = _load_expm()
    block = np.zeros((4, 4))
    block[:2, :2] = np.array([[-model.caliper_damping / model.caliper_mass, -model.caliper_stiffness],
                              [1.0 / model.caliper_mass, 0.0]]) * dt
    block[:2, 2:3] = np.array([[model.piston_area], [0.0]]) * dt
    block[2, 3] = 1.0
    e = expm(block)
    return (float(e[0, 0]), float(e[0, 1]), float(e[1, 0]), float(e[1, 1]),
            float(e[0, 2]), float(e[1, 2]), float(e[0, 3]), float(e[1, 3]))
