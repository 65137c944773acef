"""The step the model-based baselines (smc, pi, lqr) share around their torque laws."""

from __future__ import annotations

import math

from abs_common.frames import AbsMode, ValveCommand
from collections.abc import Iterable

from abs_common.params import SURFACES, DelaySchedule, ModelParams, Surface

from ..base import ControllerDiagnostics, ControllerInput
from ..slip_estimator import FrictionObserver
from .friction import FrictionModel, SurfaceResolver
from .predictor import DelayPredictor
from .pressure_loop import PressureLoop, PressureLoopParams


class SlipLoopBase:
    """The model-based baselines' common step: observe μ̂, resolve the known friction curve and
    its offset b, predict the wheel one delay ahead, ask the subclass's torque law
    (``_torque_command``) for T_b, and track p = T_b/k_p with the inner pressure loop.

    State: ``time`` (s, own count), ``surface`` (the known curve or None), ``friction_bias`` (b).
    """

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
        self._internals = (math.nan, math.nan, math.nan, math.nan, math.nan, math.nan)

    def reset(self) -> None:
        self.time = 0.0
        self.observer.reset()
        self.resolver.reset()
        self.predictor.reset()
        self.pressure_loop.reset()
        self.surface: Surface | None = None
        self.friction_bias = 0.0
        self._internals = (math.nan, math.nan, math.nan, math.nan, math.nan, math.nan)
        self._reset_law()

    def _reset_law(self) -> None:
        """Forget the torque law's own state (a subclass's integrators)."""

    def ignore_surface_hint(self) -> None:
        """Use only the observed friction μ̂: the slip target no longer names a surface
        (``ecu.core.EcuCore`` calls this in ``estimate`` mode)."""
        self.known_friction = False

    def know_surfaces(self, surfaces: Iterable[Surface]) -> None:
        """Also know these friction curves (the oracle of a scenario with its own surfaces: they
        are found by the hint's slip target, ``SurfaceResolver``), beside the table's."""
        known = {f"table:{name}": s for name, s in SURFACES.items()}
        known.update({f"scenario:{i}:{s.name}": s for i, s in enumerate(surfaces)})
        self.resolver = SurfaceResolver(surfaces=known)
        self.resolver.reset()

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

            curve = surface.friction_and_slope

            def known(slip: float) -> tuple[float, float]:
                mu, slope = curve(slip)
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
            _, vp, slip_p = self.predictor.predict(x1, v, self.time, dt, friction)
        else:
            speed = v if v > self.min_speed else self.min_speed
            vp = v
            slip_p = (v - self._radius * x1) / speed
            slip_p = 0.0 if slip_p < 0.0 else (1.0 if slip_p > 1.0 else slip_p)
        torque = self._torque_command(slip_p, vp, target, x2, friction, dt)
        p_cmd = torque / self.model.brake_gain
        inlet, outlet = self.pressure_loop.step(p_cmd, x2, dt)
        self.time += dt
        wheel_target = (1.0 - target) * v / self._radius
        self._internals = (wheel_target, p_cmd, x1 - wheel_target, self.pressure_loop.error, math.nan, math.nan)
        return ValveCommand(inlet, outlet, AbsMode.ACTIVE)

    def _torque_command(self, slip: float, speed: float, target: float, x2: float,
                        friction: FrictionModel, dt: float) -> float:
        """T_b (N·m) for the predicted ``slip`` and ``speed`` (m/s), the slip ``target``, the
        measured ``x2`` (Pa) and the friction model; ``dt`` advances the law's own state."""
        raise NotImplementedError
