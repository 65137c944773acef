"""Known friction for the model-based baselines: the magic formula's slope, the torque that
holds a slip, and which surface's curve applies (``SurfaceResolver``)."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

from abs_common.params import SURFACES, ModelParams, Surface
from abs_common.wire import SurfaceCode

from ..base import ControllerInput
from ..slip_estimator import FrictionObserver

FrictionModel = Callable[[float], tuple[float, float]]
"""slip → (μ, dμ/dλ)."""


def friction_and_slope(surface: Surface, slip: float) -> tuple[float, float]:
    """(μ(λ), dμ/dλ) of the surface's magic formula, analytic (``Surface.friction_and_slope``)."""
    return surface.friction_and_slope(slip)


def equilibrium_torque(model: ModelParams, friction: float, slip: float) -> float:
    """T_b that holds λ constant (λ̇ = 0, d1 = 0): μ·F_z·(Φ + J·(1 − λ)/(m·Φ)), N·m."""
    return friction * model.normal_force * (
        model.wheel_radius + model.wheel_inertia * (1.0 - slip) / (model.quarter_mass * model.wheel_radius))


class SurfaceResolver:
    """Which known friction curve applies: by surface code, else by slip target, else none.

    ``surfaces``: the curves it knows (default the table, ``SURFACES``; the oracle of a drawn
    scenario also knows that scenario's own, ``SlipLoopBase.know_surfaces``).

    ``resolve(measurement, observer)`` returns a ``Surface`` or None (unknown friction).
    Between several candidates with the same λ_opt, an exponentially weighted |μ_c(λ̂) − μ̂|
    (``time_constant``) picks one; the lowest-μ candidate while μ̂ < ``min_friction``.
    """

    def __init__(self, *, tolerance: float = 0.0015, time_constant: float = 0.03, min_friction: float = 0.02,
                 surfaces: Mapping[str, Surface] = SURFACES) -> None:
        self.tolerance = tolerance
        self.time_constant = time_constant
        self.min_friction = min_friction
        self._surfaces = tuple(dict.fromkeys(surfaces.values()))
        codes = [s.code for s in self._surfaces]
        # A code names a surface only if one surface has it (a scenario's own surfaces all
        # carry CUSTOM: those are found by their slip target).
        self._by_code = {s.code: s for s in self._surfaces
                         if codes.count(s.code) == 1 and s.code not in (SurfaceCode.UNKNOWN, SurfaceCode.CUSTOM)}
        self.reset()

    def reset(self) -> None:
        self._last_target = math.nan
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
