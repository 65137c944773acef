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

Equations (signs restored; ../shared/reference/model-and-controller.md):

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

Discretisation (docs/design-decisions.md says why):

- s: exact exponential update with the pressure difference held over the step; |s| < 1.
- ᾱ1: exact exponential update (τ = 0.1 ms is far below any practical step, so
  forward Euler would be unstable); ᾱ1' is the filter's increment over the step / dt.
- r̂1, r̂2, θ̂: forward Euler (their rates are ≤ a few hundred s⁻¹, stable for dt ≤ 5 ms).
- x3: a model copy of the caliper (x3, x4) driven by measured x2 with a first-order
  hold, discretised exactly; or f2(x3) is left to NDO 2 (``x3_estimate = "ndo"``).
- NDO 2 is fed the u_t realised after allocation and clipping (no windup of D̂2).
- Guards: v is floored at ``min_speed`` in slip; g3(x2) uses x2 ≥ ``min_pressure``;
  g2 uses p0 − x2 ≥ ``min_pressure``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, Mapping

import numpy as np

from abs_common.errors import ConfigError
from abs_common.frames import AbsMode, ValveCommand
from abs_common.linalg import discretise_first_order_hold
from abs_common.params import NOMINAL, PAPER_DELAY, DelaySchedule, ModelParams, require_range

from .base import ControllerDiagnostics, ControllerInput

X3_ESTIMATES = ("model", "ndo")


@dataclass(frozen=True, slots=True)
class NdoParams:
    """Every gain and parameter of the NDO controller (Section 4 of the paper).

    k1, k2: surface gains (1/s). gamma1, gamma2 (γ1, γ2): disturbance weights.
    varsigma1, varsigma2 (ς1, ς2): NDO gains. eta (η), c: adaptive law rate and
    leakage. n1 (1/s·rad/s… see eq. 8), n2 (rad/s): delay compensator. tau (τ, s):
    command filter. rbf_nodes (M), rbf_width: the Gaussian network on ψ = λ with
    centres evenly spaced on [−1, 1]. model: the nominal plant the controller knows.
    delay: the known T(t). x3_estimate: "model" (a model copy driven by measured x2)
    or "ndo" (f2(x3) = 0, left to NDO 2). min_speed (m/s) and min_pressure (Pa): guards.
    """

    k1: float = 110.0
    k2: float = 80.0
    gamma1: float = 3.0
    gamma2: float = 1.0
    varsigma1: float = 2.0
    varsigma2: float = 5.0
    eta: float = 600.0
    c: float = 0.001
    n1: float = 70.0
    n2: float = 70.0
    tau: float = 1e-4
    rbf_nodes: int = 5
    rbf_width: float = 0.707
    x3_estimate: str = "model"
    min_speed: float = 0.5
    min_pressure: float = 1e3
    model: ModelParams = NOMINAL
    delay: DelaySchedule = PAPER_DELAY

    def __post_init__(self) -> None:
        for key, (low, high) in _RANGES.items():
            require_range(key, getattr(self, key), low, high, low_open=key not in _CLOSED)
        if isinstance(self.rbf_nodes, bool) or not isinstance(self.rbf_nodes, int) or not 1 <= self.rbf_nodes <= 64:
            raise ConfigError("rbf_nodes", "an integer in [1, 64]", self.rbf_nodes)
        if self.x3_estimate not in X3_ESTIMATES:
            raise ConfigError("x3_estimate", f"one of {', '.join(X3_ESTIMATES)}", self.x3_estimate)

    def with_values(self, values: Mapping[str, Any], *, source: str | None = None) -> "NdoParams":
        """A copy with the given fields changed; unknown keys raise ConfigError."""
        names = {f.name for f in fields(self)} - {"model", "delay"}
        for key in values:
            if key not in names:
                raise ConfigError(key, f"one of {', '.join(sorted(names))}", source=source)
        try:
            return replace(self, **dict(values))
        except ConfigError as exc:
            raise ConfigError(exc.key, exc.expected, exc.got, source=source) from None


_RANGES: dict[str, tuple[float, float]] = {
    "k1": (0.0, 1e4), "k2": (0.0, 1e5), "gamma1": (0.0, 100.0), "gamma2": (0.0, 100.0),
    "varsigma1": (0.0, 1e4), "varsigma2": (0.0, 1e4), "eta": (0.0, 1e6), "c": (0.0, 100.0),
    "n1": (0.0, 1e6), "n2": (0.0, 1e6), "tau": (0.0, 1.0), "rbf_width": (0.0, 10.0),
    "min_speed": (0.0, 10.0), "min_pressure": (0.0, 1e6),
}
_CLOSED = {"gamma1", "gamma2", "varsigma1", "varsigma2", "eta", "c", "min_pressure"}

# The gains printed in Section 4 of the paper.
PAPER_GAINS = NdoParams()

# The default: the paper's gains with the delay compensator's leak n1/n2 raised
# from 1 s⁻¹ so that z1 → 0 also brings ω to ω_opt (docs/design-decisions.md).
TUNED_GAINS = replace(PAPER_GAINS, n1=1400.0)

PRESETS: dict[str, NdoParams] = {"tuned": TUNED_GAINS, "paper": PAPER_GAINS}


class NdoController:
    """Fixed-step NDO adaptive slip controller; ``step`` never reads a clock or a socket.

    The controller keeps its own time (steps × dt) for the known delay T(t) and its
    own history of measured x2 for x2(t − T).
    """

    name = "ndo"

    def __init__(self, params: NdoParams = TUNED_GAINS) -> None:
        self.params = params
        p = params.model
        self._g1 = -p.brake_gain / p.wheel_inertia
        self._inlet_gain = p.inlet_gain
        self._outlet_gain = p.outlet_gain
        self._p0 = p.supply_pressure
        self._f2_gain = -p.piston_area / (p.caliper_mass * p.chamber_compliance)
        self._radius = p.wheel_radius
        nodes = params.rbf_nodes
        self._centres = tuple(-1.0 + 2.0 * i / (nodes - 1) for i in range(nodes)) if nodes > 1 else (0.0,)
        self._inv_two_width_sq = 1.0 / (2.0 * params.rbf_width ** 2)
        self._discrete_dt = -1.0
        self.reset()

    # -- state -------------------------------------------------------------------------
    def reset(self) -> None:
        self.time = 0.0
        self._s = 0.0                       # tanh ζ
        self._r1 = 0.0                      # r̂1
        self._r2 = 0.0                      # r̂2
        self._theta = [0.0] * len(self._centres)
        self._alpha_bar: float | None = None  # ᾱ1; None until the first step sets ᾱ1(0) = α1(0)
        self._x3 = 0.0                      # model copy of x3, x4
        self._x4 = 0.0
        self._last_x2: float | None = None
        self._history: list[float] = []     # measured x2 at each step (a ring buffer)
        self._history_head = 0
        self._steps = 0
        self._internals = (math.nan, math.nan, 0.0, 0.0, 0.0, 0.0)

    def diagnostics(self) -> ControllerDiagnostics:
        """Built on request, so the step itself allocates nothing for it."""
        return ControllerDiagnostics(*self._internals, tuple(self._theta))

    @property
    def theta(self) -> tuple[float, ...]:
        return tuple(self._theta)

    # -- set-up per dt (not on the hot path after the first step) ----------------------
    def _prepare(self, dt: float) -> None:
        prm = self.params
        p = prm.model
        self._discrete_dt = dt
        self._s_decay = math.exp(-prm.n1 / prm.n2 * dt)
        self._filter_decay = math.exp(-dt / prm.tau)
        f = np.array([[-p.caliper_damping / p.caliper_mass, -p.caliper_stiffness], [1.0 / p.caliper_mass, 0.0]])
        g = np.array([[p.piston_area], [0.0]])
        phi, g0, g1 = discretise_first_order_hold(f, g, dt)
        self._caliper = (float(phi[0, 0]), float(phi[0, 1]), float(phi[1, 0]), float(phi[1, 1]),
                         float(g0[0, 0]), float(g0[1, 0]), float(g1[0, 0]), float(g1[1, 0]))
        length = int(math.ceil(prm.delay.maximum / dt)) + 4
        fill = self._history[self._history_head - 1] if self._history else 0.0
        self._history = [fill] * length
        self._history_head = 0

    def _delayed_pressure(self, dt: float) -> float:
        """x2(t − T(t)) from the ring buffer, linear interpolation; before start, the first sample."""
        delay_steps = self.params.delay.at(self.time) / dt
        if delay_steps > self._steps:
            delay_steps = float(self._steps)
        whole = int(delay_steps)
        frac = delay_steps - whole
        hist = self._history
        n = len(hist)
        newest = self._history_head - 1       # index of x2 at the current step
        a = hist[(newest - whole) % n]
        if frac == 0.0:
            return a
        b = hist[(newest - whole - 1) % n]
        return a + (b - a) * frac

    # -- the step ------------------------------------------------------------------------
    def step(self, measurement: ControllerInput, dt: float) -> ValveCommand:
        """One control step: measurement at t_k → valve duties held over [t_k, t_k + dt).

        Exact exponential updates for s, ᾱ1 and the caliper model copy (any dt);
        forward Euler for r̂1, r̂2, θ̂ (dt ≤ 5 ms with the default gains).
        """
        if dt != self._discrete_dt:
            self._prepare(dt)
        prm = self.params
        x1 = measurement.wheel_speed
        x2 = measurement.chamber_pressure
        v = measurement.vehicle_speed
        slip_target = measurement.slip_target
        g1 = self._g1
        n1 = prm.n1
        n2 = prm.n2

        # Own history of measured x2, for x2(t − T).
        hist = self._history
        hist[self._history_head] = x2
        self._history_head = (self._history_head + 1) % len(hist)
        x2_delayed = self._delayed_pressure(dt)

        # Caliper model copy (x3, x4) driven by measured x2 with a first-order hold.
        if prm.x3_estimate == "model":
            last = x2 if self._last_x2 is None else self._last_x2
            p00, p01, p10, p11, g00, g10, h00, h10 = self._caliper
            du = x2 - last
            x3 = p00 * self._x3 + p01 * self._x4 + g00 * last + h00 * du
            x4 = p10 * self._x3 + p11 * self._x4 + g10 * last + h10 * du
            self._x3, self._x4 = x3, x4
            f2 = self._f2_gain * x3
        else:
            f2 = 0.0
        self._last_x2 = x2

        # Reference and surface 1.
        radius = self._radius
        speed = v if v > prm.min_speed else prm.min_speed
        wheel_speed_target = (1.0 - slip_target) * v / radius
        s = self._s
        z1 = x1 - wheel_speed_target - n2 * s

        # RBF regressor on ψ = λ (slip in [0, 1]).
        psi = (v - radius * x1) / speed
        psi = 0.0 if psi < 0.0 else (1.0 if psi > 1.0 else psi)
        k = self._inv_two_width_sq
        regressor = [math.exp(-(psi - c) * (psi - c) * k) for c in self._centres]
        theta = self._theta
        approx = 0.0
        for w, r in zip(theta, regressor):
            approx += w * r

        # NDO 1 and the virtual pressure command.
        d1_hat = self._r1 + prm.varsigma1 * z1
        alpha1 = (-prm.k1 * z1 - approx - prm.gamma1 * d1_hat - n1 * s) / g1

        # Command filter (exact), its derivative as the discrete increment.
        alpha_bar_old = alpha1 if self._alpha_bar is None else self._alpha_bar
        alpha_bar = alpha1 + (alpha_bar_old - alpha1) * self._filter_decay
        alpha_bar_rate = (alpha_bar - alpha_bar_old) / dt
        self._alpha_bar = alpha_bar

        # Surface 2, NDO 2, total input.
        z2 = x2 - alpha_bar
        d2_hat = self._r2 + prm.varsigma2 * z2
        u_total = -prm.k2 * z2 - f2 - prm.gamma2 * d2_hat - g1 * z1 + alpha_bar_rate

        # Allocation to the valves (eq. 28), then clip to [0, 1].
        min_p = prm.min_pressure
        inlet = outlet = 0.0
        if z2 < 0.0:
            head = self._p0 - x2
            g2 = self._inlet_gain * math.sqrt(head if head > min_p else min_p)
            inlet = u_total / g2
            inlet = 0.0 if inlet < 0.0 else (1.0 if inlet > 1.0 else inlet)
            realised = g2 * inlet
        elif z2 > 0.0:
            g3 = self._outlet_gain * math.sqrt(x2 if x2 > min_p else min_p)
            outlet = -u_total / g3
            outlet = 0.0 if outlet < 0.0 else (1.0 if outlet > 1.0 else outlet)
            realised = -g3 * outlet
        else:
            realised = 0.0

        # Integrate the slow states to the next step.
        self._r1 += dt * (-prm.varsigma1 * (approx + g1 * x2 + prm.gamma1 * d1_hat + n1 * s))
        self._r2 += dt * (-prm.varsigma2 * (f2 + realised + prm.gamma2 * d2_hat - alpha_bar_rate))
        rate = prm.eta * dt
        leak = prm.c
        for i, r in enumerate(regressor):
            theta[i] += rate * (r * z1 - leak * theta[i])
        decay = self._s_decay
        s = decay * s + (1.0 - decay) * g1 * (x2_delayed - x2) / n1
        self._s = s if -_S_LIMIT < s < _S_LIMIT else math.copysign(_S_LIMIT, s)

        self.time += dt
        self._steps += 1
        self._internals = (wheel_speed_target, alpha_bar, z1, z2, d1_hat, d2_hat)
        return ValveCommand(inlet, outlet, AbsMode.ACTIVE)


_S_LIMIT = 1.0 - 1e-9
