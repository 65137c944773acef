"""``lqr``: LQR on the linearised hierarchical slip–pressure model, friction known, gains
re-solved per speed bin (the CARE solved from the Hamiltonian's stable subspace, numpy)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, ClassVar

from abs_common.params import NOMINAL, PAPER_DELAY, DelaySchedule, ModelParams, Params, require_range

from .friction import FrictionModel, equilibrium_torque
from .pressure_loop import PressureLoopParams
from .slip_loop import SlipLoopBase


@dataclass(frozen=True, slots=True)
class LqrParams(Params):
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

    _key_prefix: ClassVar[str] = "lqr"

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



TUNED = LqrParams()
"""``tuned``: the original tuning (docs/baselines.md: coordinate descent on the paper scenario
and its two mismatch variants)."""

FAMILY = replace(TUNED, slip_weight=100.3, integral_weight=464100.0, pressure_lag=0.03,
                 pressure=replace(TUNED.pressure, bandwidth=387.8))
"""``family``: the tuning protocol on the tuning family (docs/tuning-protocol.md): ``abs-hil tune
lqr --budget 2000 --scenarios 20`` from ``tuned``: 50 candidates, J 1.1196 (tuned) →
1.0810 (best, candidate 49), values to 4 significant digits."""

PRESETS: dict[str, LqrParams] = {"tuned": TUNED, "family": FAMILY}


class LqrController(SlipLoopBase):
    """LQR slip control on the linearised hierarchical slip–pressure model (see ``LqrParams``)."""

    name = "lqr"

    def __init__(self, params: LqrParams = LqrParams()) -> None:
        self.params = params
        self._gains: dict[tuple[float, float, float, int], tuple[float, float, float]] = {}
        # numpy solves the CARE (``lqr_gain``); import its linalg now, not in the first step,
        # which the ECU runs inside its loop.
        import numpy.linalg  # noqa: F401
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
            k = lqr_gain(a, b, prm)
            if len(self._gains) > 4096:
                self._gains.clear()
            self._gains[key] = k
        return k

    def _torque_command(self, slip: float, speed: float, target: float, x2: float,
                        friction: FrictionModel, dt: float) -> float:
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


def lqr_gain(a: float, b: float, params: LqrParams) -> tuple[float, float, float]:
    """K = R⁻¹BᵀP = (k_e, k_T, k_z) for ė = a·e + b·δT, δṪ = (δT_cmd − δT)/τ_p, ż = e, with P
    the stabilising solution of the CARE AᵀP + PA − PBR⁻¹BᵀP + Q = 0.

    P from the stable invariant subspace of the Hamiltonian H = [[A, −BR⁻¹Bᵀ], [−Q, −Aᵀ]]
    (its three eigenvectors [U1; U2] with Re λ < 0: P = U2·U1⁻¹), numpy's eig on the 6×6:
    the same P as ``scipy.linalg.solve_continuous_are`` to rounding (a test compares them),
    about ten times faster (benchmarks/test_care_bench.py: a speed-bin cache miss costs
    ≈ 0.06 ms, not ≈ 0.6 ms).

    Raises:
        numpy.linalg.LinAlgError: no stabilising solution (an eigenvalue on the imaginary axis).
    """
    import numpy as np

    amat, bmat, q = _care_matrices(a, b, params)
    r_inv = 1.0 / params.torque_weight
    hamiltonian = np.block([[amat, -r_inv * (bmat @ bmat.T)], [-q, -amat.T]])
    values, vectors = np.linalg.eig(hamiltonian)
    stable = values.real < 0.0
    if int(stable.sum()) != 3:
        raise np.linalg.LinAlgError("the Hamiltonian has eigenvalues on the imaginary axis: no stabilising CARE "
                                    "solution")
    u = vectors[:, stable]
    p = np.real(np.linalg.solve(u[:3].T, u[3:].T).T)
    kk = r_inv * (bmat.T @ (0.5 * (p + p.T)))[0]
    return float(kk[0]), float(kk[1]), float(kk[2])


def _care_matrices(a: float, b: float, params: LqrParams) -> tuple[Any, Any, Any]:
    """A, B and Q of the CARE for [e, δT, ∫e] (``lqr_gain``'s docstring), as numpy arrays."""
    import numpy as np

    tp = params.pressure_lag
    amat = np.array([[a, b, 0.0], [0.0, -1.0 / tp, 0.0], [1.0, 0.0, 0.0]])
    bmat = np.array([[0.0], [1.0 / tp], [0.0]])
    return amat, bmat, np.diag([params.slip_weight, 0.0, params.integral_weight])


def care_gain_scipy(a: float, b: float, params: LqrParams) -> tuple[float, float, float]:
    """``lqr_gain`` by ``scipy.linalg.solve_continuous_are`` (the reference the tests compare with)."""
    import numpy as np
    from scipy.linalg import solve_continuous_are

    amat, bmat, q = _care_matrices(a, b, params)
    r = np.array([[params.torque_weight]])
    p = solve_continuous_are(amat, bmat, q, r)
    kk = (np.linalg.inv(r) @ bmat.T @ p)[0]
    return float(kk[0]), float(kk[1]), float(kk[2])
