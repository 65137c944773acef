"""Baseline slip controllers behind the same ``Controller`` interface as the NDO controller.

Three families, each tuned once (docs/baselines.md says how) and fixed across scenarios:

``RuleBasedController`` (``rule``)
    The industrial ABS logic: wheel-deceleration and slip thresholds switch between
    pressure build, hold and dump phases, driving the inlet and outlet valves directly
    (Bosch-style eight-phase cycle; no model, no slip target).

``SlidingModeController`` (``smc``)
    Sliding-mode slip control on the slip dynamics

        λ̇ = (1/v)·[−μ·F_z·(Φ²/J + (1 − λ)/m) + (Φ/J)·T_b − Φ·d1]

    with a boundary layer, evaluated on the state predicted one known delay T(t) ahead
    (``DelayPredictor``), over the inner pressure loop (``PressureLoop``).

``PiController`` (``pi``) and ``LqrController`` (``lqr``)
    The same slip dynamics linearised at the slip target, with the friction curve of the
    hinted surface known: a PI whose gains are scheduled with v (constant closed-loop
    slip dynamics), and an LQR on the hierarchical model [slip error, brake torque as a
    first-order pressure lag, integral of the slip error], re-solved per speed bin.
    Both use the delay predictor and the inner pressure loop.

Shared pieces:

``PressureLoop``
    Pressure-rate command u_t = (1 + A²/(C_f·k_e))·(ṗ_ref − k·z2 − k_i·∫z2), z2 = x2 − p_ref,
    allocated to the valves as the paper's eq. 28: z2 < 0 → inlet duty u_t/g2(x2),
    z2 > 0 → outlet duty −u_t/g3(x2), each clipped to [0, 1]. The factor is the fluid
    the caliper takes with the pressure (quasi-static x4 = A·x2/k_e). p_ref is the
    command through a first-order filter (exact update), ṗ_ref its exact derivative.

``DelayPredictor``
    The wheel and vehicle integrated from now to t + T(t) with the torque that is
    already in the line: p_w(τ) = x2(τ − T(τ)) for τ ∈ [t, t + T] is all in the ECU's
    own x2 history, so the prediction is exact up to the friction model and d1.
    Linearly implicit Euler on ω (stable at any speed), explicit Euler on v.

Known friction: a controller finds the surface from ``surface_code`` when the input
carries one (a proposed extension of ``ControllerInput``), else from the slip target
(``SURFACES`` by λ_opt). Snow and ice share λ_opt = 0.05; between several candidates the
one whose curve μ(λ̂) is closest to the observed μ̂ (``FrictionObserver``) wins, the
lower-μ one while there is no evidence. With no candidate (a custom surface) or in
``estimate`` mode (``ignore_surface_hint``) the controllers use the observed μ̂ as a
constant friction. The known curve is corrected by an offset b learned from the observer,
μ_model(λ) = μ_curve(λ) + b with b ← LPF_τb(μ̂_f − μ_curve(λ̂_f)): it absorbs what the
nominal model gets wrong (a ±10 % k_p makes μ̂ read ±10 % of the torque), without which
the predictor drifts by several rad/s over one delay and the slip error grows tenfold.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, Callable, Mapping

import numpy as np

from abs_common.errors import ConfigError
from abs_common.frames import AbsMode, ValveCommand
from abs_common.params import NOMINAL, PAPER_DELAY, SURFACES, DelaySchedule, ModelParams, Surface, require_range

from .base import ControllerDiagnostics, ControllerInput
from .slip_estimator import FrictionObserver, PressureHistory

__all__ = [
    "PressureLoopParams", "PressureLoop", "DelayPredictor", "SurfaceResolver", "friction_and_slope",
    "RuleBasedParams", "RuleBasedController", "RulePhase",
    "SmcParams", "SlidingModeController", "PiParams", "PiController", "LqrParams", "LqrController",
    "solve_care",
]

_NAN = math.nan


# --------------------------------------------------------------------------- friction curve

def friction_and_slope(surface: Surface, slip: float) -> tuple[float, float]:
    """(μ(λ), dμ/dλ) of the magic formula, analytic."""
    b_slip = surface.B * slip
    atan_b = math.atan(b_slip)
    phi = b_slip - surface.E * (b_slip - atan_b)
    dphi = surface.B - surface.E * (surface.B - surface.B / (1.0 + b_slip * b_slip))
    arg = surface.C * math.atan(phi)
    mu = surface.D * math.sin(arg)
    slope = surface.D * math.cos(arg) * surface.C / (1.0 + phi * phi) * dphi
    return mu, slope


def equilibrium_torque(model: ModelParams, friction: float, slip: float) -> float:
    """T_b that holds λ constant (λ̇ = 0, d1 = 0): μ·F_z·(Φ + J·(1 − λ)/(m·Φ)), N·m."""
    return friction * model.normal_force * (model.wheel_radius
                                            + model.wheel_inertia * (1.0 - slip) / (model.quarter_mass * model.wheel_radius))


class SurfaceResolver:
    """Which known friction curve applies: by surface code, else by slip target, else none.

    ``resolve(measurement, observer)`` returns a ``Surface`` or None (unknown friction).
    Between several candidates with the same λ_opt, an exponentially weighted |μ_c(λ̂) − μ̂|
    (``time_constant``) picks one; the lowest-μ candidate while μ̂ < ``min_friction``.
    """

    def __init__(self, *, tolerance: float = 0.0015, time_constant: float = 0.03, min_friction: float = 0.02,
                 surfaces: Mapping[str, Surface] = SURFACES) -> None:
        self.tolerance = tolerance
        self.time_constant = time_constant
        self.min_friction = min_friction
        self._surfaces = tuple(surfaces.values())
        self._by_code = {s.code: s for s in self._surfaces}
        self.reset()

    def reset(self) -> None:
        self._last_target = _NAN
        self._candidates: tuple[Surface, ...] = ()
        self._errors: list[float] = []
        self.current: Surface | None = None

    def resolve(self, measurement: ControllerInput, observer: FrictionObserver, dt: float) -> Surface | None:
        code = getattr(measurement, "surface_code", 0)
        if code and code in self._by_code:
            self.current = self._by_code[code]
            return self.current
        target = measurement.slip_target
        if target != self._last_target:
            self._last_target = target
            found = [s for s in self._surfaces if abs(s.slip_target - target) <= self.tolerance]
            found.sort(key=lambda s: s.D)
            self._candidates = tuple(found)
            self._errors = [0.0] * len(found)
        cands = self._candidates
        if not cands:
            self.current = None
        elif len(cands) == 1:
            self.current = cands[0]
        else:
            mu_hat = observer.friction
            if mu_hat >= self.min_friction:
                a = 1.0 - math.exp(-dt / self.time_constant)
                slip = observer.slip
                for i, s in enumerate(cands):
                    self._errors[i] += a * (abs(s.friction(slip) - mu_hat) - self._errors[i])
                best = min(range(len(cands)), key=lambda i: self._errors[i])
                self.current = cands[best]
            elif self.current not in cands:
                self.current = cands[0]
        return self.current


# --------------------------------------------------------------------------- inner pressure loop

@dataclass(frozen=True, slots=True)
class PressureLoopParams:
    """Inner loop on the chamber pressure x2. bandwidth: k (1/s); integral: k_i (1/s²);
    reference_time_constant: the command filter (s); min_pressure: guard of g2, g3 (Pa)."""

    bandwidth: float = 400.0
    integral: float = 2.0e4
    reference_time_constant: float = 0.002
    min_pressure: float = 1e3

    def __post_init__(self) -> None:
        require_range("pressure_loop.bandwidth", self.bandwidth, 0.0, 1e5, low_open=True)
        require_range("pressure_loop.integral", self.integral, 0.0, 1e9)
        require_range("pressure_loop.reference_time_constant", self.reference_time_constant, 0.0, 1.0)
        require_range("pressure_loop.min_pressure", self.min_pressure, 0.0, 1e6)


class PressureLoop:
    """``step(command, x2, dt) -> (inlet_duty, outlet_duty)``: track a chamber pressure command.

    After a step: ``reference`` (p_ref, Pa) and ``error`` (z2 = x2 − p_ref, Pa).
    Exact first-order command filter; forward-Euler integral (k_i·dt ≪ k); any dt ≤ 5 ms.
    """

    def __init__(self, params: PressureLoopParams = PressureLoopParams(), model: ModelParams = NOMINAL) -> None:
        self.params = params
        self._ratio = 1.0 + model.piston_area ** 2 / (model.chamber_compliance * model.caliper_stiffness)
        self._inlet_gain = model.inlet_gain
        self._outlet_gain = model.outlet_gain
        self._p0 = model.supply_pressure
        self.reset()

    def reset(self) -> None:
        self.reference: float | None = None
        self.error = 0.0
        self._integral = 0.0
        self._decay_dt = -1.0
        self._decay = 0.0

    def step(self, command: float, x2: float, dt: float) -> tuple[float, float]:
        prm = self.params
        p0 = self._p0
        command = 0.0 if command < 0.0 else (p0 if command > p0 else command)
        if self.reference is None:
            self.reference = x2
        if prm.reference_time_constant > 0.0:
            if dt != self._decay_dt:
                self._decay = math.exp(-dt / prm.reference_time_constant)
                self._decay_dt = dt
            old = self.reference
            ref = command + (old - command) * self._decay
            rate = (ref - old) / dt
        else:
            old = self.reference
            ref = command
            rate = (ref - old) / dt
        self.reference = ref
        z2 = x2 - ref
        self.error = z2
        u = self._ratio * (rate - prm.bandwidth * z2 - prm.integral * self._integral)
        inlet = outlet = 0.0
        min_p = prm.min_pressure
        saturated = False
        if z2 < 0.0:
            head = p0 - x2
            g2 = self._inlet_gain * math.sqrt(head if head > min_p else min_p)
            inlet = u / g2
            if inlet > 1.0:
                inlet, saturated = 1.0, True
            elif inlet < 0.0:
                inlet = 0.0
        elif z2 > 0.0:
            g3 = self._outlet_gain * math.sqrt(x2 if x2 > min_p else min_p)
            outlet = -u / g3
            if outlet > 1.0:
                outlet, saturated = 1.0, True
            elif outlet < 0.0:
                outlet = 0.0
        if not saturated:
            self._integral += z2 * dt
        return inlet, outlet


# --------------------------------------------------------------------------- delay predictor

FrictionModel = Callable[[float], tuple[float, float]]
"""slip → (μ, dμ/dλ)."""


class DelayPredictor:
    """The wheel one known delay ahead: (ω, v) at t + T(t) + ``extra`` from the ECU's own x2 history.

    ``push(x2, dt)`` each step, then ``predict(ω, v, t, dt, friction)`` → (ω_p, v_p, λ_p).
    Sub-steps of ``dt``; ω by linearly implicit Euler (any stiffness), v by explicit Euler.
    """

    def __init__(self, model: ModelParams = NOMINAL, delay: DelaySchedule = PAPER_DELAY, *,
                 extra: float = 0.0, min_speed: float = 0.5) -> None:
        self.model = model
        self.delay = delay
        self.extra = extra
        self.min_speed = min_speed
        self.history = PressureHistory(delay.maximum + extra + 0.01)
        self._cw = model.normal_force * model.wheel_radius / model.wheel_inertia
        self._kpj = model.brake_gain / model.wheel_inertia
        self._radius = model.wheel_radius
        self._g = model.gravity

    def reset(self) -> None:
        self.history.reset()

    def push(self, x2: float, dt: float) -> None:
        self.history.push(x2, dt)

    def predict(self, wheel_speed: float, vehicle_speed: float, t: float, dt: float,
                friction: FrictionModel) -> tuple[float, float, float]:
        horizon = self.delay.at(t) + self.extra
        n = int(horizon / dt + 0.5)
        w = wheel_speed
        v = vehicle_speed
        radius = self._radius
        vmin = self.min_speed
        delay = self.delay
        hist = self.history
        h = horizon / n if n > 0 else 0.0
        for i in range(n):
            tau = t + i * h
            back = delay.at(tau) - i * h           # how far before now x2(τ − T(τ)) was
            p_w = hist.delayed(back if back > 0.0 else 0.0)
            speed = v if v > vmin else vmin
            slip = (v - radius * w) / speed
            slip = 0.0 if slip < 0.0 else (1.0 if slip > 1.0 else slip)
            mu, slope = friction(slip)
            f = mu * self._cw - self._kpj * p_w
            jac = -slope * radius / speed * self._cw if 0.0 < slip < 1.0 else 0.0
            denom = 1.0 - h * jac
            w += h * f / (denom if denom > 1.0 else 1.0)
            if w < 0.0:
                w = 0.0
            v -= h * mu * self._g
            if v < 0.0:
                v = 0.0
        speed = v if v > vmin else vmin
        slip = (v - radius * w) / speed
        return w, v, (0.0 if slip < 0.0 else (1.0 if slip > 1.0 else slip))


# --------------------------------------------------------------------------- common slip-loop base

class _SlipLoopBase:
    """Shared state of the model-based baselines: time, observer, resolver, predictor, pressure loop."""

    name = "base"

    def __init__(self, model: ModelParams, delay: DelaySchedule, pressure: PressureLoopParams,
                 predictor: bool, horizon_extra: float, min_speed: float, bias_time: float) -> None:
        self.model = model
        self.delay = delay
        self.use_predictor = predictor
        self.bias_time = bias_time
        self.min_speed = min_speed
        self.observer = FrictionObserver(model, delay)
        self.resolver = SurfaceResolver()
        self.known_friction = True
        self.predictor = DelayPredictor(model, delay, extra=horizon_extra)
        self.pressure_loop = PressureLoop(pressure, model)
        self._radius = model.wheel_radius
        self._internals = (_NAN, _NAN, _NAN, _NAN, _NAN, _NAN)

    def reset(self) -> None:
        self.time = 0.0
        self.observer.reset()
        self.resolver.reset()
        self.predictor.reset()
        self.pressure_loop.reset()
        self.surface: Surface | None = None
        self.friction_bias = 0.0
        self._internals = (_NAN, _NAN, _NAN, _NAN, _NAN, _NAN)
        self._reset_law()

    def _reset_law(self) -> None:
        pass

    def ignore_surface_hint(self) -> None:
        """Use only the observed friction μ̂: the slip target no longer names a surface
        (``ecu.slip_estimator.with_slip_target`` calls this in ``estimate`` mode)."""
        self.known_friction = False

    def diagnostics(self) -> ControllerDiagnostics:
        return ControllerDiagnostics(*self._internals)

    def _update_bias(self, dt: float) -> None:
        """b ← b + (1 − e^(−dt/τ_b))·(μ̂_f − μ_curve(λ_f) − b) while braking (μ̂_f > 0.02)."""
        surface = self.surface
        obs = self.observer
        if surface is None or self.bias_time <= 0.0 or obs.friction <= 0.02:
            return
        a = 1.0 - math.exp(-dt / self.bias_time)
        self.friction_bias += a * (obs.friction - surface.friction(obs.slip) - self.friction_bias)

    def _friction_model(self) -> FrictionModel:
        surface = self.surface
        if surface is not None:
            bias = self.friction_bias

            def known(slip: float) -> tuple[float, float]:
                mu, slope = friction_and_slope(surface, slip)
                return mu + bias, slope

            return known
        mu_hat = self.observer.friction
        mu_hat = 0.0 if mu_hat < 0.0 else mu_hat
        return lambda slip: (mu_hat, 0.0)

    def step(self, measurement: ControllerInput, dt: float) -> ValveCommand:
        x1 = measurement.wheel_speed
        x2 = measurement.chamber_pressure
        v = measurement.vehicle_speed
        target = measurement.slip_target
        self.observer.update(x1, x2, v, dt)
        surface = self.resolver.resolve(measurement, self.observer, dt) if self.known_friction else None
        if surface is not self.surface:
            self.friction_bias = 0.0
        self.surface = surface
        self._update_bias(dt)
        self.predictor.push(x2, dt)
        friction = self._friction_model()
        if self.use_predictor:
            wp, vp, slip_p = self.predictor.predict(x1, v, self.time, dt, friction)
        else:
            speed = v if v > self.min_speed else self.min_speed
            wp, vp = x1, v
            slip_p = (v - self._radius * x1) / speed
            slip_p = 0.0 if slip_p < 0.0 else (1.0 if slip_p > 1.0 else slip_p)
        torque = self._torque_command(slip_p, vp, target, x2, friction, dt)
        p_cmd = torque / self.model.brake_gain
        inlet, outlet = self.pressure_loop.step(p_cmd, x2, dt)
        self.time += dt
        ref = self.pressure_loop.reference
        wheel_target = (1.0 - target) * v / self._radius
        self._internals = (wheel_target, p_cmd, x1 - wheel_target, self.pressure_loop.error, _NAN, _NAN)
        return ValveCommand(inlet, outlet, AbsMode.ACTIVE)

    def _torque_command(self, slip: float, speed: float, target: float, x2: float,
                        friction: FrictionModel, dt: float) -> float:
        raise NotImplementedError


def _with_values(obj: Any, values: Mapping[str, Any], prefix: str) -> Any:
    names = {f.name for f in fields(obj)} - {"model", "delay", "pressure"}
    for key in values:
        if key not in names:
            raise ConfigError(f"{prefix}.{key}", f"one of {', '.join(sorted(names))}")
    return replace(obj, **dict(values))


# --------------------------------------------------------------------------- sliding mode

@dataclass(frozen=True, slots=True)
class SmcParams:
    """Sliding-mode slip control. gain: k_s (1/s) on s = λ_p − λ*; switching: K (1/s) beyond
    the d1 bound term; d1_bound: |d1| the law must dominate (rad/s²); boundary: φ, the
    boundary-layer width in slip; predictor: evaluate on the state one delay ahead;
    horizon_extra: added to T(t), s (the pressure loop's lag); min_speed: v floor, m/s;
    bias_time: τ_b of the friction offset, s (0: none); pressure: the inner loop."""

    gain: float = 120.0
    switching: float = 3.0
    d1_bound: float = 10.0
    boundary: float = 0.02
    predictor: bool = True
    horizon_extra: float = 0.0
    min_speed: float = 1.0
    bias_time: float = 0.02
    pressure: PressureLoopParams = PressureLoopParams(reference_time_constant=0.005)
    model: ModelParams = NOMINAL
    delay: DelaySchedule = PAPER_DELAY

    def __post_init__(self) -> None:
        require_range("smc.gain", self.gain, 0.0, 1e5)
        require_range("smc.switching", self.switching, 0.0, 1e5)
        require_range("smc.d1_bound", self.d1_bound, 0.0, 1e4)
        require_range("smc.boundary", self.boundary, 0.0, 1.0, low_open=True)
        require_range("smc.horizon_extra", self.horizon_extra, 0.0, 0.1)
        require_range("smc.min_speed", self.min_speed, 0.0, 10.0, low_open=True)
        require_range("smc.bias_time", self.bias_time, 0.0, 10.0)

    def with_values(self, values: Mapping[str, Any]) -> "SmcParams":
        return _with_values(self, values, "smc")


class SlidingModeController(_SlipLoopBase):
    """Sliding-mode slip control with a boundary layer on the delay-predicted slip.

        s    = λ_p − λ*
        r    = −k_s·s − (K + Φ·d̄1/v)·sat(s/φ)                   desired λ̇, 1/s
        T_b  = (J/Φ)·[v·r + μ(λ_p)·F_z·(Φ²/J + (1 − λ_p)/m)]       brake torque at t + T
        p    = T_b/k_p → inner pressure loop (eq. 28 allocation)
    """

    name = "smc"

    def __init__(self, params: SmcParams = SmcParams()) -> None:
        self.params = params
        super().__init__(params.model, params.delay, params.pressure, params.predictor, params.horizon_extra,
                         params.min_speed, params.bias_time)
        self.reset()

    def _torque_command(self, slip, speed, target, x2, friction, dt):
        prm = self.params
        m = self.model
        v = speed if speed > prm.min_speed else prm.min_speed
        s = slip - target
        sat = s / prm.boundary
        sat = -1.0 if sat < -1.0 else (1.0 if sat > 1.0 else sat)
        rate = -prm.gain * s - (prm.switching + m.wheel_radius * prm.d1_bound / v) * sat
        mu, _ = friction(slip)
        return (m.wheel_inertia / m.wheel_radius) * (
            v * rate + mu * m.normal_force * (m.wheel_radius ** 2 / m.wheel_inertia + (1.0 - slip) / m.quarter_mass))


# --------------------------------------------------------------------------- gain-scheduled PI

@dataclass(frozen=True, slots=True)
class PiParams:
    """PI on the delay-predicted slip error e = λ_p − λ*, gains scheduled with v so the
    closed-loop slip dynamics do not change with speed:

        T_b = T_eq(λ*) − (J·v/Φ)·(k_P·e + k_I·∫e)

    proportional: k_P (1/s); integral: k_I (1/s²); integral_limit: |∫e| bound (slip·s);
    predictor, horizon_extra, min_speed, bias_time, pressure: as ``SmcParams``."""

    proportional: float = 150.0
    integral: float = 4000.0
    integral_limit: float = 0.05
    predictor: bool = True
    horizon_extra: float = 0.0
    min_speed: float = 1.0
    bias_time: float = 0.02
    pressure: PressureLoopParams = PressureLoopParams(bandwidth=200.0)
    model: ModelParams = NOMINAL
    delay: DelaySchedule = PAPER_DELAY

    def __post_init__(self) -> None:
        require_range("pi.proportional", self.proportional, 0.0, 1e5)
        require_range("pi.integral", self.integral, 0.0, 1e7)
        require_range("pi.integral_limit", self.integral_limit, 0.0, 10.0)
        require_range("pi.horizon_extra", self.horizon_extra, 0.0, 0.1)
        require_range("pi.min_speed", self.min_speed, 0.0, 10.0, low_open=True)
        require_range("pi.bias_time", self.bias_time, 0.0, 10.0)

    def with_values(self, values: Mapping[str, Any]) -> "PiParams":
        return _with_values(self, values, "pi")


class PiController(_SlipLoopBase):
    """Gain-scheduled PI slip control with known-friction feedforward (see ``PiParams``)."""

    name = "pi"

    def __init__(self, params: PiParams = PiParams()) -> None:
        self.params = params
        super().__init__(params.model, params.delay, params.pressure, params.predictor, params.horizon_extra,
                         params.min_speed, params.bias_time)
        self.reset()

    def _reset_law(self) -> None:
        self._integral = 0.0

    def _torque_command(self, slip, speed, target, x2, friction, dt):
        prm = self.params
        m = self.model
        v = speed if speed > prm.min_speed else prm.min_speed
        e = slip - target
        mu_t, _ = friction(target)
        feedforward = equilibrium_torque(m, mu_t, target)
        scale = m.wheel_inertia * v / m.wheel_radius
        torque = feedforward - scale * (prm.proportional * e + prm.integral * self._integral)
        # Conditional integration: not while the torque is clipped in the direction of e.
        limit = prm.integral_limit
        if not ((torque <= 0.0 and e > 0.0) or (torque >= m.brake_gain * m.supply_pressure and e < 0.0)):
            i = self._integral + e * dt
            self._integral = -limit if i < -limit else (limit if i > limit else i)
        return torque


# --------------------------------------------------------------------------- LQR

def solve_care(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The stabilising solution P of AᵀP + PA − PBR⁻¹BᵀP + Q = 0 (Hamiltonian eigenvectors).

    For the small (≤ 4×4) models here; set-up time only. Raises ValueError if the
    Hamiltonian has eigenvalues on the imaginary axis (no stabilising solution).
    """
    n = a.shape[0]
    rinv = np.linalg.inv(r)
    h = np.block([[a, -b @ rinv @ b.T], [-q, -a.T]])
    eigval, eigvec = np.linalg.eig(h)
    stable = eigval.real < 0.0
    if int(stable.sum()) != n:
        raise ValueError("no stabilising CARE solution (Hamiltonian eigenvalues on the imaginary axis)")
    u = eigvec[:, stable]
    p = np.real(u[n:, :] @ np.linalg.inv(u[:n, :]))
    return 0.5 * (p + p.T)


@dataclass(frozen=True, slots=True)
class LqrParams:
    """LQR on the hierarchical linearised model at (λ*, v), friction known:

        state x = [e, δT, z]: e = λ − λ*, δT = T_b − T_eq (torque in the line, k_p·x2 − T_eq),
                  z = ∫e
        ė  = a·e + b·δT,  a = ∂λ̇/∂λ = (−μ'·F_z·(Φ²/J + (1 − λ*)/m) + μ·F_z/m)/v,  b = Φ/(J·v)
        δṪ = (δT_cmd − δT)/τ_p                     (the pressure loop as a first-order lag)
        ż  = e
        δT_cmd = −K·x,  K = R⁻¹BᵀP                 (re-solved per speed bin of ``speed_bin`` m/s)

    slip_weight: 1/e_max² in Q; integral_weight: on z; torque_weight: R = 1/T_max²;
    pressure_lag: τ_p (s); integral_limit: |z| bound; predictor, horizon_extra, min_speed,
    bias_time, pressure: as ``SmcParams``."""

    slip_weight: float = 1.0e3
    integral_weight: float = 4.0e6
    torque_weight: float = 1.0 / 200.0 ** 2
    pressure_lag: float = 0.008
    speed_bin: float = 0.5
    integral_limit: float = 0.05
    predictor: bool = True
    horizon_extra: float = 0.0
    min_speed: float = 1.0
    bias_time: float = 0.1
    pressure: PressureLoopParams = PressureLoopParams(bandwidth=200.0, integral=0.0)
    model: ModelParams = NOMINAL
    delay: DelaySchedule = PAPER_DELAY

    def __post_init__(self) -> None:
        require_range("lqr.slip_weight", self.slip_weight, 0.0, 1e12, low_open=True)
        require_range("lqr.integral_weight", self.integral_weight, 0.0, 1e14)
        require_range("lqr.torque_weight", self.torque_weight, 0.0, 1e6, low_open=True)
        require_range("lqr.pressure_lag", self.pressure_lag, 0.0, 1.0, low_open=True)
        require_range("lqr.speed_bin", self.speed_bin, 0.0, 10.0, low_open=True)
        require_range("lqr.integral_limit", self.integral_limit, 0.0, 10.0)
        require_range("lqr.horizon_extra", self.horizon_extra, 0.0, 0.1)
        require_range("lqr.min_speed", self.min_speed, 0.0, 10.0, low_open=True)
        require_range("lqr.bias_time", self.bias_time, 0.0, 10.0)

    def with_values(self, values: Mapping[str, Any]) -> "LqrParams":
        return _with_values(self, values, "lqr")


class LqrController(_SlipLoopBase):
    """LQR slip control on the linearised hierarchical slip–pressure model (see ``LqrParams``)."""

    name = "lqr"

    def __init__(self, params: LqrParams = LqrParams()) -> None:
        self.params = params
        self._gains: dict[tuple, tuple[float, float, float]] = {}
        super().__init__(params.model, params.delay, params.pressure, params.predictor, params.horizon_extra,
                         params.min_speed, params.bias_time)
        self.reset()

    def _reset_law(self) -> None:
        self._integral = 0.0

    def gains(self, mu: float, slope: float, target: float, speed: float) -> tuple[float, float, float]:
        """K = (k_e, k_T, k_z) at the operating point, cached per speed bin."""
        prm = self.params
        m = self.model
        bin_index = max(int(speed / prm.speed_bin), int(prm.min_speed / prm.speed_bin))
        key = (round(mu, 2), round(slope, 1), round(target, 3), bin_index)
        k = self._gains.get(key)
        if k is None:
            v = (bin_index + 0.5) * prm.speed_bin
            fz = m.normal_force
            a = (-slope * fz * (m.wheel_radius ** 2 / m.wheel_inertia + (1.0 - target) / m.quarter_mass)
                 + mu * fz / m.quarter_mass) / v
            b = m.wheel_radius / (m.wheel_inertia * v)
            tp = prm.pressure_lag
            amat = np.array([[a, b, 0.0], [0.0, -1.0 / tp, 0.0], [1.0, 0.0, 0.0]])
            bmat = np.array([[0.0], [1.0 / tp], [0.0]])
            q = np.diag([prm.slip_weight, 0.0, prm.integral_weight])
            r = np.array([[prm.torque_weight]])
            p = solve_care(amat, bmat, q, r)
            kk = (np.linalg.inv(r) @ bmat.T @ p)[0]
            k = (float(kk[0]), float(kk[1]), float(kk[2]))
            if len(self._gains) > 4096:
                self._gains.clear()
            self._gains[key] = k
        return k

    def _torque_command(self, slip, speed, target, x2, friction, dt):
        prm = self.params
        m = self.model
        v = speed if speed > prm.min_speed else prm.min_speed
        mu_t, slope_t = friction(target)
        t_eq = equilibrium_torque(m, mu_t, target)
        e = slip - target
        k_e, k_t, k_z = self.gains(mu_t, slope_t, target, v)
        d_torque = m.brake_gain * x2 - t_eq
        torque = t_eq - (k_e * e + k_t * d_torque + k_z * self._integral)
        limit = prm.integral_limit
        if not ((torque <= 0.0 and e > 0.0) or (torque >= m.brake_gain * m.supply_pressure and e < 0.0)):
            i = self._integral + e * dt
            self._integral = -limit if i < -limit else (limit if i > limit else i)
        return torque


# --------------------------------------------------------------------------- rule-based

class RulePhase:
    """Phases of the Bosch-style cycle (numbers as in the Bosch description)."""

    BUILD = 1          # initial build at the driver's rate
    HOLD = 2           # −a reached: hold until the slip threshold or recovery
    DUMP = 3           # dump one portion (phase 8 too: a dump from step build)
    HOLD_REACCEL = 4   # hold while the wheel re-accelerates; dump again if it does not
    BUILD_FAST = 5     # +A exceeded: high friction, build fast
    HOLD_PLUS = 6      # hold while above +a
    STEP_BUILD = 7     # pulsed build until −a

    NAMES = {1: "build", 2: "hold", 3: "dump", 4: "hold-reaccel", 5: "build-fast", 6: "hold-plus",
             7: "step-build"}


@dataclass(frozen=True, slots=True)
class RuleBasedParams:
    """Thresholds and timing of the rule-based ABS (the wheel's angular acceleration α, rad/s²).

    decel_threshold: −a (negative); accel_threshold: +a; high_accel_threshold: +A;
    slip_threshold: λ1 (fixed; the logic does not use the slip target); dump_slip: the
    slip below which a −a crossing in step build does not dump (the disturbances and the
    pressure steps cross −a on a stable wheel); lock_slip: a slip that dumps from step
    build whatever α (a wheel locked at low speed shows α ≈ 0); initial_build_duty: inlet duty of the
    first build (the driver's pedal rate); step_build_duty, pulse_on, pulse_off: the
    pulsed build of phase 7 (inlet duty, s, s); fast_build_time: longest phase-5 build (s);
    dump_time, dump_duty: the longest dump portion (s, outlet duty); dump_fraction: a
    portion also ends when x2 falls to this fraction of its value at the portion's start;
    rebuild_fraction: step build opens the inlet fully up to this fraction of p_mem,
    then pulses; p_mem is the wheel-cylinder pressure when the cycle's first dump began
    (the pressure memory of pressure-sensing ABS units); observe_time: the hold after
    a dump before the logic judges its effect (≥ the line delay, s); filter_time_constant:
    τ of the wheel-acceleration filter F(s) = s/(τs + 1)² (s)."""

    decel_threshold: float = -40.0
    accel_threshold: float = 30.0
    high_accel_threshold: float = 200.0
    slip_threshold: float = 0.12
    dump_slip: float = 0.12
    lock_slip: float = 0.25
    initial_build_duty: float = 0.5
    step_build_duty: float = 0.25
    pulse_on: float = 0.002
    pulse_off: float = 0.016
    fast_build_time: float = 0.005
    dump_time: float = 0.025
    dump_duty: float = 1.0
    dump_fraction: float = 0.6
    rebuild_fraction: float = 0.9
    observe_time: float = 0.025
    filter_time_constant: float = 0.004
    model: ModelParams = NOMINAL
    delay: DelaySchedule = PAPER_DELAY

    def __post_init__(self) -> None:
        require_range("rule.decel_threshold", self.decel_threshold, -1e4, 0.0)
        require_range("rule.accel_threshold", self.accel_threshold, 0.0, 1e4)
        require_range("rule.high_accel_threshold", self.high_accel_threshold, self.accel_threshold, 1e5)
        require_range("rule.slip_threshold", self.slip_threshold, 0.0, 1.0, low_open=True)
        require_range("rule.dump_slip", self.dump_slip, 0.0, 1.0)
        require_range("rule.lock_slip", self.lock_slip, 0.0, 1.0, low_open=True)
        require_range("rule.initial_build_duty", self.initial_build_duty, 0.0, 1.0, low_open=True)
        require_range("rule.step_build_duty", self.step_build_duty, 0.0, 1.0, low_open=True)
        require_range("rule.pulse_on", self.pulse_on, 0.0, 1.0, low_open=True)
        require_range("rule.pulse_off", self.pulse_off, 0.0, 1.0)
        require_range("rule.fast_build_time", self.fast_build_time, 0.0, 1.0)
        require_range("rule.dump_time", self.dump_time, 0.0, 1.0, low_open=True)
        require_range("rule.dump_duty", self.dump_duty, 0.0, 1.0, low_open=True)
        require_range("rule.dump_fraction", self.dump_fraction, 0.0, 1.0)
        require_range("rule.rebuild_fraction", self.rebuild_fraction, 0.0, 1.5)
        require_range("rule.observe_time", self.observe_time, 0.0, 1.0)
        require_range("rule.filter_time_constant", self.filter_time_constant, 0.0, 1.0, low_open=True)

    def with_values(self, values: Mapping[str, Any]) -> "RuleBasedParams":
        names = {f.name for f in fields(self)} - {"model", "delay"}
        for key in values:
            if key not in names:
                raise ConfigError(f"rule.{key}", f"one of {', '.join(sorted(names))}")
        return replace(self, **dict(values))


class RuleBasedController:
    """Bosch-style threshold ABS on inlet/outlet valves (see ``RulePhase``, ``RuleBasedParams``).

    Transitions (α: filtered wheel angular acceleration, λ: slip from the reference speed)::

        BUILD        α < −a                                → HOLD
        HOLD         λ > λ1                                → DUMP
                     α > −a (the wheel recovered)          → STEP_BUILD
        DUMP         dump_time over, or x2 ≤ dump_fraction·(x2 at the portion's start) → HOLD_REACCEL
        HOLD_REACCEL α > +A                                → BUILD_FAST
                     α > +a                                → (remember)
                     α back below +a after being above it  → STEP_BUILD
                     after observe_time, not above +a yet:
                         α < −a or λ > λ1                  → DUMP (another portion: low μ)
                         else                              → STEP_BUILD
        BUILD_FAST   α < +A or fast_build_time over        → HOLD_PLUS
        HOLD_PLUS    α < +a                                → STEP_BUILD
        STEP_BUILD   α < −a and λ > dump_slip, or λ > lock_slip → DUMP (phase 8: no λ1 criterion)

    The dump comes in portions and the logic waits ``observe_time`` for each one's effect,
    because the line delay T(t) ≈ 20 ms hides it that long. ``cycles`` counts dumps
    entered from a build or hold phase (one per control cycle).
    """

    name = "rule"

    def __init__(self, params: RuleBasedParams = RuleBasedParams()) -> None:
        self.params = params
        self._radius = params.model.wheel_radius
        self._history = PressureHistory(params.delay.maximum)
        self.reset()

    def reset(self) -> None:
        self.time = 0.0
        self.phase = RulePhase.BUILD
        self.cycles = 0
        self._phase_time = 0.0
        self._was_above = False
        self._stage = None  # type: list[float] | None
        self._decay_dt = -1.0
        self._decay = 0.0
        self.wheel_acceleration = 0.0
        self.pressure_memory = _NAN
        self._dump_start = _NAN
        self._history.reset()
        self._internals = (_NAN, _NAN, _NAN, _NAN, _NAN, _NAN)

    def diagnostics(self) -> ControllerDiagnostics:
        return ControllerDiagnostics(*self._internals)

    def _accel(self, w: float, dt: float) -> float:
        tc = self.params.filter_time_constant
        if dt != self._decay_dt:
            self._decay = math.exp(-dt / tc)
            self._decay_dt = dt
        st = self._stage
        if st is None:
            st = [w, w]
            self._stage = st
        e = self._decay
        y1, y2 = st
        st[0] = w + (y1 - w) * e
        st[1] = w + (y2 - w) * e + (y1 - w) * (dt / tc) * e
        return (st[0] - st[1]) / tc

    def _enter(self, phase: int) -> None:
        if phase == RulePhase.DUMP and self.phase not in (RulePhase.DUMP, RulePhase.HOLD_REACCEL):
            self.cycles += 1
            self.pressure_memory = self._history.delayed(self.params.delay.at(self.time))
        if phase == RulePhase.DUMP:
            self._dump_start = self._history.newest()
        self.phase = phase
        self._phase_time = 0.0
        if phase == RulePhase.HOLD_REACCEL:
            self._was_above = False

    def step(self, measurement: ControllerInput, dt: float) -> ValveCommand:
        prm = self.params
        w = measurement.wheel_speed
        v = measurement.vehicle_speed
        x2 = measurement.chamber_pressure
        self._history.push(x2, dt)
        alpha = self._accel(w, dt)
        self.wheel_acceleration = alpha
        speed = v if v > 0.5 else 0.5
        slip = (v - self._radius * w) / speed
        minus_a = prm.decel_threshold
        plus_a = prm.accel_threshold
        plus_big = prm.high_accel_threshold
        lam1 = prm.slip_threshold
        ph = self.phase
        self._phase_time += dt
        if ph == RulePhase.BUILD:
            if alpha < minus_a:
                self._enter(RulePhase.HOLD)
        elif ph == RulePhase.HOLD:
            if slip > lam1:
                self._enter(RulePhase.DUMP)
            elif alpha > minus_a:
                self._enter(RulePhase.STEP_BUILD)
        elif ph == RulePhase.DUMP:
            if self._phase_time >= prm.dump_time or x2 <= prm.dump_fraction * self._dump_start:
                self._enter(RulePhase.HOLD_REACCEL)
        elif ph == RulePhase.HOLD_REACCEL:
            if alpha > plus_big:
                self._enter(RulePhase.BUILD_FAST)
            elif alpha > plus_a:
                self._was_above = True
            elif self._was_above:
                self._enter(RulePhase.STEP_BUILD)
            elif self._phase_time >= prm.observe_time:
                self._enter(RulePhase.DUMP if (alpha < minus_a or slip > lam1) else RulePhase.STEP_BUILD)
        elif ph == RulePhase.BUILD_FAST:
            if alpha < plus_big or self._phase_time >= prm.fast_build_time:
                self._enter(RulePhase.HOLD_PLUS)
        elif ph == RulePhase.HOLD_PLUS:
            if alpha < plus_a:
                self._enter(RulePhase.STEP_BUILD)
        elif ph == RulePhase.STEP_BUILD:
            if (alpha < minus_a and slip > prm.dump_slip) or slip > prm.lock_slip:
                self._enter(RulePhase.DUMP)
        ph = self.phase
        inlet = outlet = 0.0
        if ph == RulePhase.BUILD:
            inlet = prm.initial_build_duty
        elif ph == RulePhase.BUILD_FAST:
            inlet = 1.0
        elif ph == RulePhase.DUMP:
            outlet = prm.dump_duty
        elif ph == RulePhase.STEP_BUILD:
            if x2 < prm.rebuild_fraction * self.pressure_memory:
                inlet = 1.0
            else:
                period = prm.pulse_on + prm.pulse_off
                inlet = prm.step_build_duty if (self._phase_time % period) < prm.pulse_on else 0.0
        self.time += dt
        target = measurement.slip_target
        wheel_target = (1.0 - target) * v / self._radius
        self._internals = (wheel_target, _NAN, w - wheel_target, _NAN, _NAN, _NAN)
        return ValveCommand(inlet, outlet, AbsMode.ACTIVE)
