"""``smc``: sliding-mode slip control on the delay-predicted slip, over the inner pressure loop."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import ClassVar

from abs_common.params import NOMINAL, PAPER_DELAY, DelaySchedule, ModelParams, Params, require_range

from .friction import FrictionModel
from .pressure_loop import PressureLoopParams
from .slip_loop import SlipLoopBase


@dataclass(frozen=True, slots=True)
class SmcParams(Params):
    """Sliding-mode slip control. gain: k_s (1/s) on s = λ_p − λ*; switching: K (1/s) beyond
    the d1 bound term; d1_bound: |d1| the law must dominate (rad/s²); boundary: φ, the
    boundary-layer width in slip; predictor: evaluate on the state one delay ahead;
    horizon_extra: added to T(t), s (the pressure loop's lag); min_speed: v floor, m/s;
    bias_time: τ_b of the friction offset, s (0: none); pressure: the inner loop."""

    _key_prefix: ClassVar[str] = "smc"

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




TUNED = SmcParams()
"""``tuned``: the original tuning (docs/baselines.md: coordinate descent on the paper scenario
and its two mismatch variants)."""

FAMILY = replace(TUNED, gain=63.19, switching=10.81, boundary=0.06026,
                 pressure=replace(TUNED.pressure, bandwidth=1408.0, reference_time_constant=0.001058))
"""``family``: the tuning protocol on the tuning family (docs/tuning-protocol.md): ``abs-hil tune
smc --budget 2000 --scenarios 20`` from ``tuned``: 50 candidates, J 1.0959 (tuned) →
1.0783 (best, candidate 41), values to 4 significant digits."""

PRESETS: dict[str, SmcParams] = {"tuned": TUNED, "family": FAMILY}


class SlidingModeController(SlipLoopBase):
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

    def _torque_command(self, slip: float, speed: float, target: float, x2: float,
                        friction: FrictionModel, dt: float) -> float:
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
