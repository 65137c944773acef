"""Baseline slip controllers behind the same ``Controller`` interface as the NDO controller.

Three families, each with two fixed tunings (``PRESETS``: ``tuned``, docs/baselines.md, and
``family``, docs/tuning-protocol.md):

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

Shared pieces (one module each beside the controllers' ``rule``, ``smc``, ``pi``, ``lqr``):

``PressureLoop`` (``pressure_loop``)
    Pressure-rate command u_t = (1 + A²/(C_f·k_e))·(ṗ_ref − k·z2 − k_i·∫z2), z2 = x2 − p_ref,
    allocated to the valves as the paper's eq. 28: z2 < 0 → inlet duty u_t/g2(x2),
    z2 > 0 → outlet duty −u_t/g3(x2), each clipped to [0, 1]. The factor is the fluid
    the caliper takes with the pressure (quasi-static x4 = A·x2/k_e). p_ref is the
    command through a first-order filter (exact update), ṗ_ref its exact derivative.

``DelayPredictor`` (``predictor``)
    The wheel and vehicle integrated from now to t + T(t) with the torque that is
    already in the line: p_w(τ) = x2(τ − T(τ)) for τ ∈ [t, t + T] is all in the ECU's
    own x2 history, so the prediction is exact up to the friction model and d1.
    Linearly implicit Euler on ω (stable at any speed), explicit Euler on v.

``SlipLoopBase`` (``slip_loop``)
    What smc, pi and lqr share: observer, surface resolution, friction offset,
    predictor and pressure loop around a torque law ``_torque_command``.

Known friction (``friction``: ``SurfaceResolver``, the magic formula's slope from
``abs_common.params``): a controller finds the surface from ``surface_code`` when the input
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

from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any

from abs_common.params import DelaySchedule, Params

from ..base import Controller
from .friction import FrictionModel, SurfaceResolver, equilibrium_torque, friction_and_slope
from .lqr import PRESETS as LQR_PRESETS
from .lqr import LqrController, LqrParams
from .pi import PRESETS as PI_PRESETS
from .pi import PiController, PiParams
from .predictor import DelayPredictor
from .pressure_loop import PressureLoop, PressureLoopParams
from .rule import PRESETS as RULE_PRESETS
from .rule import RuleBasedController, RuleBasedParams, RulePhase
from .slip_loop import SlipLoopBase
from .smc import PRESETS as SMC_PRESETS
from .smc import SlidingModeController, SmcParams

TYPES: dict[str, Callable[[Any], Controller]] = {
    "rule": RuleBasedController, "smc": SlidingModeController, "pi": PiController, "lqr": LqrController,
}
"""Each baseline's class, built from its Params (``ecu.registry`` builds them by name)."""

PRESETS: dict[str, Mapping[str, Params]] = {
    "rule": RULE_PRESETS, "smc": SMC_PRESETS, "pi": PI_PRESETS, "lqr": LQR_PRESETS,
}
"""Each baseline's gain presets: ``tuned`` (docs/baselines.md) and ``family``
(docs/tuning-protocol.md), each a frozen Params value in the controller's module."""


def _tuned(name: str) -> Callable[[DelaySchedule], Controller]:
    """The baseline ``name`` with its ``tuned`` preset, built for a delay schedule."""
    def build(delay: DelaySchedule) -> Controller:
        return TYPES[name](replace(PRESETS[name]["tuned"], delay=delay))

    return build


CONTROLLERS: dict[str, Callable[[DelaySchedule], Controller]] = {name: _tuned(name) for name in TYPES}
"""Each baseline with its ``tuned`` preset, told the delay T(t)."""

__all__ = [
    "CONTROLLERS", "TYPES", "PRESETS",
    "PressureLoopParams", "PressureLoop", "DelayPredictor", "SurfaceResolver", "friction_and_slope",
    "equilibrium_torque", "FrictionModel", "SlipLoopBase",
    "RuleBasedParams", "RuleBasedController", "RulePhase",
    "SmcParams", "SlidingModeController", "PiParams", "PiController", "LqrParams", "LqrController",
]
