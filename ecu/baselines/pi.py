"""``pi``: gain-scheduled PI on the delay-predicted slip error with known-friction feedforward."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import ClassVar

from abs_common.params import NOMINAL, PAPER_DELAY, DelaySchedule, ModelParams, Params, require_range

from .friction import FrictionModel, equilibrium_torque
from .pressure_loop import PressureLoopParams
from .slip_loop import SlipLoopBase


@dataclass(frozen=True, slots=True)
class PiParams(Params):
    """PI on the delay-predicted slip error e = λ_p − λ*, gains scheduled with v so the
    closed-loop slip dynamics do not change with speed:

        T_b = T_eq(λ*) − (J·v/Φ)·(k_P·e + k_I·∫e)

    proportional: k_P (1/s); integral: k_I (1/s²); integral_limit: |∫e| bound (slip·s);
    predictor, horizon_extra, min_speed, bias_time, pressure: as ``SmcParams``."""

    _key_prefix: ClassVar[str] = "pi"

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




TUNED = PiParams()
"""``tuned``: the original tuning (docs/baselines.md: coordinate descent on the paper scenario
and its two mismatch variants)."""

FAMILY = replace(TUNED, proportional=185.8, integral=2161.0,
                 pressure=replace(TUNED.pressure, bandwidth=1600.0, reference_time_constant=0.0005))
"""``family``: the tuning protocol on the tuning family (docs/tuning-protocol.md): ``abs-hil tune
pi --budget 2000 --scenarios 20`` from ``tuned``: 50 candidates, J 1.0913 (tuned) →
1.0725 (best, candidate 42), values to 4 significant digits."""

PRESETS: dict[str, PiParams] = {"tuned": TUNED, "family": FAMILY}


class PiController(SlipLoopBase):
    """Gain-scheduled PI slip control with known-friction feedforward (see ``PiParams``)."""

    name = "pi"

    def __init__(self, params: PiParams = PiParams()) -> None:
        self.params = params
        super().__init__(params.model, params.delay, params.pressure, params.predictor, params.horizon_extra,
                         params.min_speed, params.bias_time)
        self.reset()

    def _reset_law(self) -> None:
        self._integral = 0.0

    def _torque_command(self, slip: float, speed: float, target: float, x2: float,
                        friction: FrictionModel, dt: float) -> float:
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
