"""The plant: a quarter car on a Pacejka tyre braked by an electro-hydraulic brake.

Kwon & Yoo 2026, eqs. 1–6, with the minus signs restored
(``shared/reference/model-and-controller.md``, section "Plant").

State and symbols
=================

=========  =========================  =========================================
symbol     in code                    meaning, unit
=========  =========================  =========================================
x1 = ω     ``wheel_speed``            wheel angular speed, rad/s
v          ``vehicle_speed``          vehicle (quarter-car) speed, m/s
x2         ``chamber_pressure``       pressure in the valve chamber, Pa
x3         ``caliper_momentum``       momentum of the caliper piston, kg·m/s
x4         ``caliper_displacement``   displacement of the caliper piston, m
s          ``distance``               distance travelled, m
λ          ``slip``                   longitudinal slip, –
μ(λ)       ``friction``               tyre–road friction coefficient, –
p_w        ``wheel_cylinder_pressure`` pressure at the wheel cylinder, Pa
T(t)       ``config.delay.at(t)``     pure hydraulic line delay, s
D_v1/D_v2  ``inlet_duty/outlet_duty`` valve duty ratios, – (clipped to [0, 1])
=========  =========================  =========================================

Equations::

    λ    = (v − Φ·x1) / max(v, 0.1 m/s), clipped to [0, 1]
    μ    = D·sin(C·atan(Bλ − E·(Bλ − atan(Bλ))))          (surface at time t)
    p_w  = x2(t − T(t))         (x2(0) for t − T(t) < 0)
    x1'  =  μ·F_z·Φ/J − (k_p/J)·p_w + d1(t)               rad/s²
    v'   = −μ·g                                             m/s²
    s'   =  v                                               m/s
    x2'  = −A/(m_c·C_f)·x3 + q(x2, t)                        Pa/s
    x3'  =  A·x2 − (R_d/m_c)·x3 − k_e·x4                    N
    x4'  =  x3/m_c                                          m/s
    q    =  g2(x2)·D_v1 − g3(x2)·D_v2 + d2(t)               valve flow, Pa/s
    g2   =  inlet_gain·sqrt(p0 − x2),  g3 = outlet_gain·sqrt(x2)

Hardware limits the integrator enforces after every sub-step: x2 ∈ [0, p0];
ω ≥ 0 (a locked wheel stays at 0: with ω = 0 and a net braking torque the wheel
is held); v ≥ 0. The 0.1 m/s floor in the slip denominator keeps λ and the
stiffness finite as v → 0 (below it friction fades out as v/0.1).

**[choice]** The caliper starts at rest at its static position for x2(0):
x3(0) = 0, x4(0) = A·x2(0)/k_e (for the paper's x2(0) = 0.01 Pa that is
6·10⁻¹³ m, i.e. the paper's x4(0) = 0).

Discretisation (any dt in (0, 0.02] s, any delay with |dT/dt| < 0.5)
===================================================================

The hydraulics do not depend on the wheel, and the wheel sees the pressure only
through the delay, so a step first advances the hydraulics over the whole step,
recording the exact path of x2 as a dense history, then the wheel and vehicle,
which read p_w = x2(t − T(t)) from it (so dt may exceed the delay, even T = 0).

*Hydraulics: exponential collocation on the caliper modes.* The linear x2–x3–x4
block has eigenvalues 0 (the fluid volume x2 + (A/C_f)·x4, which only the valves
change) and s1,2 = −R_d/(2m_c) ± sqrt(R_d²/(4m_c²) − k_e/m_c − A²/(m_c·C_f))
(≈ −6667 ± 3950j rad/s; real for an overdamped caliper). In modal coordinates
x2 = u0 + Re(u1 + u2), u_j' = s_j·u_j + β_j·q (closed form, from the partial
fractions of the transfer function; β0 + β1 + β2 = 1), the linear part is solved
exactly, so the stiff caliper costs nothing and limits no step. The valve flow q
is taken as the quadratic in time through its values at the start, middle and
end of the sub-step (3-point Lobatto collocation, 4th order); the middle and end
values come from two fixed-point passes, each contracting by ≈ |∂q/∂x2|·h
(≈ 0.02 at 1 ms). Sub-step: h = dt/n, n = max(ceil(dt/1 ms),
ceil(dt·|∂q/∂x2|/0.1)) with x2 and p0 − x2 floored at 10 kPa in that slope (the
sqrt slopes are infinite at 0 and p0: near an empty or full chamber the rule
shortens the sub-step, and x2 is clipped to [0, p0] after it). The weights
e^{s h}, h·φ_k(s h) are cached per h. d2's slow terms (2π·f·dt ≤ 0.5) are
interpolated linearly over the step for q and the caliper modes, which forget
them within 0.15 ms; faster terms are evaluated at the collocation points (with
h ≤ 1/(2π·f)); the fluid volume, a neutral mode where errors would accumulate,
gets d2's exact integral at the end of each step.

*Wheel and vehicle: RK4 with stiffness-chosen sub-steps.* The slip dynamics have
one non-zero Jacobian eigenvalue, −μ'(λ)·(F_z·Φ²/J + g·(1 − λ))/v. Each stretch of
the step is cut into n = ceil(length·κ/θ_w) RK4 sub-steps, κ = max|μ'| over
λ ∈ [0, 1] on the current surface × (F_z·Φ²/J + g) / (the lowest speed the stretch
can reach, ≥ 0.1 m/s), θ_w = 0.6 (RK4 is stable to 2.78): one sub-step per 1 ms at
30 m/s on dry asphalt, ≈ 7 at 3 m/s. RK4 runs on ω̃ = ω − G(t), G the exact
antiderivative of the external acceleration −(k_p/J)·p_w + d1 (from the dense
history and the sines), so the pressure's fast caliper transients are integrated
exactly, not sampled. Stretches end at surface changes and where a valve change
that moves q by more than 1 MPa/s reaches the wheel (τ − T(τ) = its time), so
RK4 never steps across a kink of p_w; a sub-step in which the slip crosses its
clip at 0 is redone as two pieces split at the crossing. After every sub-step
ω ≥ 0 and v ≥ 0 are enforced.

Accuracy (tests/test_plant.py, dt = 1 ms, against scipy Radau at rtol 1e-10 on a
build/hold/dump pattern past the friction peak, with the paper's d1, d2, delay):
|Δx2| ≈ 2 Pa and |Δω| ≈ 3e-4 rad/s (tolerances 1 kPa, 1e-3 rad/s).
Cost (tools/bench_plant.py): about 10–15 µs per 1 ms step at speed, 4–6 μ(λ)
evaluations; about 20–30 μ(λ) evaluations per step at 2–5 m/s.
"""

from __future__ import annotations

import cmath
import math
from bisect import bisect_right
from collections import deque
from dataclasses import dataclass
from functools import lru_cache
from typing import Sequence

from abs_common.errors import ConfigError
from abs_common.frames import PlantTruth, SensorReading, ValveCommand
from abs_common.params import ModelParams, Surface

from .config import PlantConfig, Sine, sum_of_sines

__all__ = ["Plant", "derivatives", "CaliperModes", "caliper_modes", "collocation_weights",
           "friction_slope_bound", "MIN_SLIP_SPEED", "MAX_STEP"]

MIN_SLIP_SPEED = 0.1
"""m/s: floor of the slip denominator max(v, 0.1)."""

MAX_STEP = 0.02
"""s: the largest dt ``Plant.step`` accepts."""

WHEEL_THETA = 0.6
"""θ_w: RK4 sub-step × stiffness bound κ (RK4's stability limit is 2.78)."""

HYDRAULIC_THETA = 0.1
"""θ_h: hydraulic sub-step × |∂q/∂x2| (binds only near x2 = 0 or p0)."""

COLLOCATION_PASSES = 2
"""Fixed-point passes for q at the middle and end of a hydraulic sub-step."""

HYDRAULIC_MAX_SUBSTEP = 1e-3
"""s: the longest hydraulic sub-step."""

PRESSURE_FLOOR = 1e4
"""Pa: x2 and p0 − x2 are floored at this in the sub-step rule (the sqrt slope is infinite at 0)."""

KINK_FLOW_JUMP = 1e6
"""Pa/s: a duty change that moves the valve flow q by more than this splits the wheel's
RK4 where it arrives (0.3 % of a full inlet switch at 4 MPa; smaller jumps cost < 1e-5 rad/s)."""

MAX_DELAY_RATE = 0.5
"""s/s: the largest |dT/dt| accepted (the paper's is 0.0025; a physical delay needs < 1)."""

_TIME_EPS = 1e-9
"""s: breakpoints closer than this to a stretch's end are merged with it."""


# --------------------------------------------------------------------------- caliper modes

def _phis(z: complex) -> tuple[complex, complex, complex]:
    """(φ1, φ2, φ3)(z), φ_k(z) = Σ_m z^m/(m + k)!: by series for |z| < 0.5, else by recurrence."""
    if abs(z) < 0.5:
        out = []
        for k in (1, 2, 3):
            total = 0j
            term = 1.0 / math.factorial(k)
            for m in range(18):
                total += term
                term = term * z / (m + k + 1)
            out.append(total)
        return out[0], out[1], out[2]
    p1 = (cmath.exp(z) - 1.0) / z
    p2 = (p1 - 1.0) / z
    p3 = (p2 - 0.5) / z
    return p1, p2, p3


def collocation_weights(s: complex, beta: complex, span: float, h: float) -> tuple[complex, complex, complex, complex]:
    """(E, W0, Wm, We): u(span) = E·u(0) + W0·q0 + Wm·qm + We·qe solves u' = s·u + β·q(τ)
    exactly for q the quadratic through q0, qm, qe at τ = 0, h/2, h."""
    z = s * span
    p1, p2, p3 = _phis(z)
    i0, i1, i2 = span * p1, span * span * p2, 2.0 * span ** 3 * p3      # ∫ e^{s(span−σ)}·σ^k dσ
    return (cmath.exp(z), beta * (i0 - 3.0 * i1 / h + 2.0 * i2 / (h * h)),
            beta * (4.0 * i1 / h - 4.0 * i2 / (h * h)), beta * (-i1 / h + 2.0 * i2 / (h * h)))


@dataclass(frozen=True, slots=True)
class CaliperModes:
    """The linear x2–x3–x4 block in modal form (closed form, no eigen-solver).

    y = (x2, x3, x4), y' = M·y + e1·q, M = [[0, −a, 0], [A, −r, −k_e], [0, 1/m_c, 0]],
    a = A/(m_c·C_f), r = R_d/m_c. det(sI − M) = s·(s² + r·s + Ω²), Ω² = k_e/m_c + a·A.

    Modal coordinates u_j = rows[j]·y (u0 real, u1 and u2 complex) with
    x2 = u0 + Re(u1 + u2) and u_j' = s_j·u_j + betas[j]·q, s0 = 0.
    ``inverse``: y = Re(inverse · u).
    """

    eigenvalues: tuple[complex, complex, complex]
    betas: tuple[complex, complex, complex]
    rows: tuple[tuple[complex, complex, complex], ...]
    inverse: tuple[tuple[complex, complex, complex], ...]
    matrix: tuple[tuple[float, float, float], ...]

    def to_modes(self, x2: float, x3: float, x4: float) -> tuple[float, complex, complex]:
        r0, r1, r2 = self.rows
        u0 = (r0[0] * x2 + r0[1] * x3 + r0[2] * x4).real
        u1 = r1[0] * x2 + r1[1] * x3 + r1[2] * x4
        u2 = r2[0] * x2 + r2[1] * x3 + r2[2] * x4
        return u0, u1, u2

    def from_modes(self, u0: float, u1: complex, u2: complex) -> tuple[float, float, float]:
        return tuple((w[0] * u0 + w[1] * u1 + w[2] * u2).real for w in self.inverse)  # type: ignore[return-value]


@lru_cache(maxsize=64)
def caliper_modes(params: ModelParams) -> CaliperModes:
    """Modal form of the caliper block from the partial fractions of (sI − M)⁻¹ row 0.

    Row 0 of (sI − M)⁻¹ is [s² + r·s + k_e/m_c, −a·s, a·k_e] / (s·(s − s1)·(s − s2)),
    so u_j = residue_j · y and β_j = residue_j[0]. A critically damped caliper
    (s1 = s2) is nudged to a relative split of 1e-6 to keep the modes distinct.
    """
    a = params.piston_area / (params.caliper_mass * params.chamber_compliance)
    r = params.caliper_damping / params.caliper_mass
    k = params.caliper_stiffness / params.caliper_mass
    omega2 = k + a * params.piston_area
    disc = cmath.sqrt(r * r / 4.0 - omega2)
    if abs(disc) < 1e-6 * math.sqrt(omega2):
        disc = 1e-6j * math.sqrt(omega2)
    s1 = -r / 2.0 + disc
    s2 = -r / 2.0 - disc
    row0 = (complex(k / omega2), 0j, complex(a * params.caliper_stiffness / omega2))

    def residue(s: complex, other: complex) -> tuple[complex, complex, complex]:
        den = s * (s - other)
        return ((s * s + r * s + k) / den, -a * s / den, a * params.caliper_stiffness / den)

    rows = (row0, residue(s1, s2), residue(s2, s1))
    import numpy as np  # set-up only

    inverse = np.linalg.inv(np.array(rows, dtype=complex))
    matrix = ((0.0, -a, 0.0), (params.piston_area, -r, -params.caliper_stiffness), (0.0, 1.0 / params.caliper_mass, 0.0))
    return CaliperModes(
        eigenvalues=(0j, s1, s2),
        betas=(rows[0][0], rows[1][0], rows[2][0]),
        rows=rows,
        inverse=tuple(tuple(complex(x) for x in row) for row in inverse),
        matrix=matrix,
    )


# --------------------------------------------------------------------------- friction

@lru_cache(maxsize=256)
def friction_slope_bound(surface: Surface, samples: int = 20001) -> float:
    """max |dμ/dλ| over λ ∈ [0, 1] (analytic derivative on a dense grid, +2 %)."""
    import numpy as np  # set-up only

    lam = np.linspace(0.0, 1.0, samples)
    bl = surface.B * lam
    phi = bl - surface.E * (bl - np.arctan(bl))
    dphi = surface.B - surface.E * (surface.B - surface.B / (1.0 + bl * bl))
    slope = surface.D * np.cos(surface.C * np.arctan(phi)) * surface.C / (1.0 + phi * phi) * dphi
    return 1.02 * float(np.max(np.abs(slope)))


class _SineSum:
    """Σ a·sin(w·t + p) split into a constant (the w = 0 terms) and the periodic terms."""

    __slots__ = ("constant", "periodic")

    def __init__(self, sines: Sequence[Sine]) -> None:
        self.constant = sum(s.amplitude * math.sin(s.phase) for s in sines if s.frequency == 0.0)
        self.periodic = tuple((s.amplitude, 2.0 * math.pi * s.frequency, s.phase) for s in sines if s.frequency != 0.0)

    def __bool__(self) -> bool:
        return bool(self.periodic) or self.constant != 0.0

    def split(self, dt: float) -> tuple[tuple, tuple, int]:
        """(slow, fast, n): slow terms have w·dt ≤ 0.5 (linear over a step is close); the
        fast ones need n ≥ max(w)·dt sub-steps (w·h ≤ 1 rad: the quadratic is close)."""
        slow = tuple(s for s in self.periodic if s[1] * dt <= 0.5)
        fast = tuple(s for s in self.periodic if s[1] * dt > 0.5)
        return slow, fast, int(max((s[1] * dt for s in fast), default=0.0)) + 1


def _slow_part(constant: float, slow: tuple[tuple[float, float, float], ...], t: float) -> tuple[float, float]:
    """(constant + Σ a·sin(w·t + p), constant·t − Σ a/w·cos(w·t + p)): value and antiderivative."""
    value = constant
    integral = constant * t
    for a, w, p in slow:
        phase = w * t + p
        value += a * math.sin(phase)
        integral -= a / w * math.cos(phase)
    return value, integral


def _fast_part(fast: tuple[tuple[float, float, float], ...], t: float) -> float:
    """Σ a·sin(w·t + p)."""
    value = 0.0
    for a, w, p in fast:
        value += a * math.sin(w * t + p)
    return value


# --------------------------------------------------------------------------- reference RHS

def derivatives(config: PlantConfig, t: float, state: Sequence[float], inlet_duty: float, outlet_duty: float,
                wheel_cylinder_pressure: float) -> list[float]:
    """The right-hand side [x1', v', x2', x3', x4', s'] at time t, for reference integrators.

    ``state`` is (x1, v, x2, x3, x4, distance); ``wheel_cylinder_pressure`` is p_w,
    which the caller takes from its own x2 history (x2(t − T(t))). Duties are
    clipped to [0, 1]; the sqrt arguments are floored at 0; a locked wheel
    (x1 ≤ 0 with x1' < 0) and a stopped vehicle (v ≤ 0) get zero rates, as in
    ``Plant``. The pressure clip of ``Plant`` is not applied.
    """
    p = config.params
    x1, v, x2, x3, x4, _ = state
    d_in = min(max(inlet_duty, 0.0), 1.0)
    d_out = min(max(outlet_duty, 0.0), 1.0)
    surface = config.surface_at(t)
    slip = (v - p.wheel_radius * x1) / max(v, MIN_SLIP_SPEED)
    slip = min(max(slip, 0.0), 1.0)
    mu = surface.friction(slip)
    a = p.piston_area / (p.caliper_mass * p.chamber_compliance)
    dx1 = (mu * p.normal_force * p.wheel_radius / p.wheel_inertia
           - p.brake_gain / p.wheel_inertia * wheel_cylinder_pressure + sum_of_sines(config.d1, t))
    if x1 <= 0.0 and dx1 < 0.0:
        dx1 = 0.0
    dv = -mu * p.gravity if v > 0.0 else 0.0
    flow = (p.inlet_gain * math.sqrt(max(p.supply_pressure - x2, 0.0)) * d_in
            - p.outlet_gain * math.sqrt(max(x2, 0.0)) * d_out + sum_of_sines(config.d2, t))
    dx2 = -a * x3 + flow
    dx3 = p.piston_area * x2 - p.caliper_damping / p.caliper_mass * x3 - p.caliper_stiffness * x4
    dx4 = x3 / p.caliper_mass
    return [dx1, dv, dx2, dx3, dx4, max(v, 0.0)]


def _rk4_wheel(c: dict, w: float, v: float, h: float, ja: float, jab: float,
               bb: float, cc: float, dd: float, ee: float) -> tuple[float, float, float]:
    """One RK4 step of ω̃ = ω − G, v over h (the same scheme as the inlined loop of
    ``Plant._advance_wheel``); ja, jab = G(t + h/2) − G(t), G(t + h) − G(t).
    Returns (ω, v, distance increment), clamped at ω ≥ 0, v ≥ 0."""
    phi, cw, g = c["phi"], c["cw"], c["g"]
    vf = MIN_SLIP_SPEED

    def mu(w_: float, v_: float) -> float:
        lam = (v_ - phi * w_) / (v_ if v_ > vf else vf)
        lam = 0.0 if lam < 0.0 else (1.0 if lam > 1.0 else lam)
        bl = bb * lam
        return dd * math.sin(cc * math.atan(bl - ee * (bl - math.atan(bl))))

    hh = 0.5 * h
    mu1 = mu(w, v)
    w2, v2 = w + hh * cw * mu1 + ja, v - hh * g * mu1
    mu2 = mu(w2, v2)
    w3, v3 = w + hh * cw * mu2 + ja, v - hh * g * mu2
    mu3 = mu(w3, v3)
    w4, v4 = w + h * cw * mu3 + jab, v - h * g * mu3
    mu4 = mu(w4, v4)
    mu_mean = mu1 + 2.0 * (mu2 + mu3) + mu4
    ddist = max(h / 6.0 * (v + 2.0 * (v2 + v3) + v4), 0.0)
    w = w + h / 6.0 * cw * mu_mean + jab
    v = v - h / 6.0 * g * mu_mean
    return (w if w > 0.0 else 0.0), (v if v > 0.0 else 0.0), ddist


# --------------------------------------------------------------------------- the plant

class Plant:
    """The emulated hardware: ``step(command, dt)`` advances it and returns the sensors.

    Pure: no clock, no I/O. ``time`` is the plant's own time, s since the start.
    ``friction_evaluations`` counts μ(λ) evaluations (for the benchmark).
    """

    __slots__ = (
        "config", "time", "friction_evaluations", "hydraulic_substeps",
        "_w", "_v", "_dist", "_x2", "_u0", "_u1", "_u2",
        "_modes", "_props", "_cum", "_seg_t", "_segs", "_history_cap", "_history_span",
        "_kinks", "_last_duties",
        "_surfaces", "_surface_times", "_surface_consts", "_surface_idx",
        "_d1", "_d2", "_d2_cache", "_d2_prev", "_delay", "_c", "_hyd_k", "_wheel_k", "_caliper_rows",
    )

    def __init__(self, config: PlantConfig) -> None:
        self.config = config
        p = config.params
        self.time = 0.0
        self.friction_evaluations = 0
        self.hydraulic_substeps = 0
        self._modes = caliper_modes(p)
        self._props: dict[float, tuple] = {}
        self._d1 = _SineSum(config.d1)
        self._d2 = _SineSum(config.d2)
        self._d2_cache: tuple = (math.nan, (), (), 1)  # (dt, slow terms, fast terms, sub-steps)
        self._d2_prev = (math.nan, 0.0, 0.0)           # (t, slow d2(t), its integral at t)
        d = config.delay
        self._delay = (d.mean, d.amplitude, 2.0 * math.pi * d.frequency)
        rate = d.amplitude * 2.0 * math.pi * d.frequency
        if rate >= MAX_DELAY_RATE:
            # τ − T(τ) must be monotone: the history is read through it and inverted at kinks.
            raise ConfigError("delay", f"a delay changing slower than {MAX_DELAY_RATE} s/s "
                              "(amplitude·2π·frequency)", rate)
        self._kinks: deque[float] = deque()
        self._last_duties: tuple[float, float] | None = None

        self._surfaces = tuple(change.surface for change in config.surfaces)
        self._surface_times = tuple(change.at for change in config.surfaces)
        self._surface_consts = tuple((s.B, s.C, s.D, s.E, friction_slope_bound(s)) for s in self._surfaces)
        self._surface_idx = 0

        fz = p.normal_force
        r_w = p.wheel_radius
        _, s1, s2 = self._modes.eigenvalues
        b0, b1, b2 = self._modes.betas
        # Plain floats/complex for the hot loops.
        self._c = dict(
            phi=r_w, cw=fz * r_w / p.wheel_inertia, kpj=p.brake_gain / p.wheel_inertia, g=p.gravity,
            kfac=fz * r_w * r_w / p.wheel_inertia + p.gravity,
            p0=p.supply_pressure, ig=p.inlet_gain, og=p.outlet_gain,
            s1=s1, s2=s2, b0=b0.real, b1=b1, b2=b2,
            c_re=(b1 / s1 + b2 / s2).real, e_re=(b1 / (s1 * s1) + b2 / (s2 * s2)).real,
            c1=b1 / s1, c2=b2 / s2, e1=b1 / (s1 * s1), e2=b2 / (s2 * s2), r1=1.0 / s1, r2=1.0 / s2,
            f1=b1 / s1 ** 3, f2=b2 / s2 ** 3, f_re=(b1 / s1 ** 3 + b2 / s2 ** 3).real,
        )
        c = self._c
        self._hyd_k = (c["p0"], c["ig"], c["og"], c["b0"], c["b1"], c["b2"], c["c1"], c["c2"], c["e1"], c["e2"],
                       c["f1"], c["f2"], c["c_re"], c["e_re"], c["f_re"], c["r1"], c["r2"])
        self._wheel_k = (c["phi"], c["cw"], c["kpj"], c["g"], c["kfac"], s1, s2)
        (_, w31, w32), (_, w41, w42) = self._modes.inverse[1], self._modes.inverse[2]
        self._caliper_rows = (self._modes.inverse[1][0].real, w31, w32, self._modes.inverse[2][0].real, w41, w42)

        v0 = float(config.initial_vehicle_speed)
        w0 = v0 / r_w if config.initial_wheel_speed is None else float(config.initial_wheel_speed)
        x2 = float(config.initial_chamber_pressure)
        self._v = v0
        self._w = w0
        self._dist = 0.0
        self._x2 = x2
        self._u0, self._u1, self._u2 = self._modes.to_modes(x2, 0.0, p.piston_area * x2 / p.caliper_stiffness)
        # Dense x2 history: segment i covers [seg_t[i], seg_t[i+1]) and holds the
        # antiderivative X of x2 (cumulative from the first segment's start):
        # (t_start, A, P0, P1/2, P2/3, P3/4, L1, L2) with, for τ = t − t_start,
        #   X  = A + τ·(P0 + τ·(P1/2 + τ·(P2/3 + τ·P3/4))) + Re(L1·e^{s1τ} + L2·e^{s2τ})
        #   x2 = P0 + τ·(P1 + τ·(P2 + τ·P3)) + Re(s1·L1·e^{s1τ} + s2·L2·e^{s2τ}).
        # The first segment is the constant x2(0) for all t < 0.
        start = -(d.maximum + 1.0)
        self._cum = x2 * (0.0 - start)
        self._seg_t: list[float] = [start]
        self._segs: list[tuple] = [(start, 0.0, x2, 0.0, 0.0, 0.0, 0j, 0j)]
        self._history_span = d.maximum + 2.0 * MAX_STEP
        self._history_cap = 256

    # ------------------------------------------------------------------ public

    def _caliper(self) -> tuple[float, float]:
        """(x3, x4) from the modes."""
        w30, w31, w32, w40, w41, w42 = self._caliper_rows
        u0, u1, u2 = self._u0, self._u1, self._u2
        return w30 * u0 + (w31 * u1 + w32 * u2).real, w40 * u0 + (w41 * u1 + w42 * u2).real

    @property
    def state(self) -> tuple[float, float, float, float, float, float]:
        """(x1, v, x2, x3, x4, distance) now."""
        x3, x4 = self._caliper()
        return (self._w, self._v, self._x2, x3, x4, self._dist)

    @property
    def history_segments(self) -> int:
        """Segments in the dense x2 history (bounded: about (T_max + 2·MAX_STEP)/sub-step)."""
        return len(self._seg_t)

    @property
    def surface(self) -> Surface:
        """The road surface under the wheel now."""
        return self._surfaces[self._surface_idx]

    def reading(self) -> SensorReading:
        """The sensors now (ω, x2, v), without stepping."""
        return SensorReading(self._w, self._x2, self._v)

    def truth(self) -> PlantTruth:
        """What no sensor measures, now."""
        x3, x4 = self._caliper()
        slip = self._slip()
        s = self.surface
        return PlantTruth(
            time=self.time, slip=slip, friction=s.friction(slip), surface_code=s.code, surface_name=s.name,
            wheel_cylinder_pressure=self.wheel_cylinder_pressure(self.time), caliper_momentum=x3,
            caliper_displacement=x4, distance=self._dist, vehicle_speed=self._v,
        )

    def wheel_cylinder_pressure(self, t: float) -> float:
        """p_w(t) = x2(t − T(t)) from the history, for t in the last ~MAX_STEP of the run, Pa."""
        mean, amp, omega = self._delay
        return self._x2_at(t - (mean + amp * math.sin(omega * t)))

    def step(self, command: ValveCommand, dt: float) -> SensorReading:
        """Hold ``command`` for ``dt`` s (0 < dt ≤ MAX_STEP) and return the sensors after it.

        Raises:
            ValueError: dt out of range, or a duty that is not a finite number.
        """
        if not 0.0 < dt <= MAX_STEP:
            raise ValueError(f"dt: expected a step in (0, {MAX_STEP}] s, but got {dt!r}")
        # Plain floats on the hot path (a numpy scalar would make every operation ~5× slower).
        dt = float(dt)
        d_in = float(command.inlet_duty)
        d_out = float(command.outlet_duty)
        if not (math.isfinite(d_in) and math.isfinite(d_out)):
            raise ValueError(f"valve duties: expected finite numbers, but got {d_in!r}, {d_out!r}")
        d_in = 0.0 if d_in < 0.0 else (1.0 if d_in > 1.0 else d_in)
        d_out = 0.0 if d_out < 0.0 else (1.0 if d_out > 1.0 else d_out)
        t0 = self.time
        t1 = t0 + dt
        last = self._last_duties
        if last is None:
            self._kinks.append(self._delay_image(t0))
        elif d_in != last[0] or d_out != last[1]:
            # The valve flow q jumps here, so x2' does: split the wheel's RK4 where this
            # reaches the wheel, unless the jump is too small to matter.
            c = self._c
            x2 = self._x2
            jump = (d_in - last[0]) * c["ig"] * math.sqrt(c["p0"] - x2) - (d_out - last[1]) * c["og"] * math.sqrt(x2)
            if jump > KINK_FLOW_JUMP or jump < -KINK_FLOW_JUMP:
                self._kinks.append(self._delay_image(t0))
        self._last_duties = (d_in, d_out)
        self._advance_hydraulics(t0, dt, d_in, d_out)
        self._advance_wheel(t0, t1)
        self.time = t1
        return SensorReading(self._w, self._x2, self._v)

    # ------------------------------------------------------------------ helpers

    def _slip(self) -> float:
        v = self._v
        slip = (v - self._c["phi"] * self._w) / (v if v > MIN_SLIP_SPEED else MIN_SLIP_SPEED)
        return 0.0 if slip < 0.0 else (1.0 if slip > 1.0 else slip)

    def _delay_image(self, t_k: float) -> float:
        """The wheel time τ at which x2(t_k) arrives: τ − T(τ) = t_k (Newton)."""
        mean, amp, omega = self._delay
        tau = t_k + mean + amp * math.sin(omega * t_k)
        for _ in range(3):
            g = tau - mean - amp * math.sin(omega * tau) - t_k
            tau -= g / (1.0 - amp * omega * math.cos(omega * tau))
        return tau

    def _x2_at(self, s: float) -> float:
        """x2 at past time s from the dense history, clipped to [0, p0]."""
        i = bisect_right(self._seg_t, s) - 1
        if i < 0:
            i = 0
        t_start, _, pp0, pp1, pp2, pp3, l1, l2 = self._segs[i]
        c = self._c
        s1, s2 = c["s1"], c["s2"]
        tau = s - t_start
        x = (pp0 + tau * (2.0 * pp1 + tau * (3.0 * pp2 + 4.0 * tau * pp3))
             + (s1 * l1 * cmath.exp(s1 * tau) + s2 * l2 * cmath.exp(s2 * tau)).real)
        return 0.0 if x < 0.0 else (c["p0"] if x > c["p0"] else x)

    def _propagator(self, h: float) -> tuple:
        """Collocation weights for sub-step h (cached): mode 0 real, modes 1, 2 complex;
        the x2 rows of the middle and end predictions as real scalars."""
        prop = self._props.get(h)
        if prop is None:
            c = self._c
            b0 = c["b0"]
            _, z00, z0m, z0e = collocation_weights(0j, b0, h, h)
            _, m00, m0m, m0e = collocation_weights(0j, b0, 0.5 * h, h)
            e1, w10, w1m, w1e = collocation_weights(c["s1"], c["b1"], h, h)
            e2, w20, w2m, w2e = collocation_weights(c["s2"], c["b2"], h, h)
            f1, v10, v1m, v1e = collocation_weights(c["s1"], c["b1"], 0.5 * h, h)
            f2, v20, v2m, v2e = collocation_weights(c["s2"], c["b2"], 0.5 * h, h)
            prop = (
                e1, e2, f1, f2,
                z00.real, z0m.real, z0e.real, w10, w1m, w1e, w20, w2m, w2e,
                (m00 + v10 + v20).real, (m0m + v1m + v2m).real, (m0e + v1e + v2e).real,   # x2 at h/2
                (z00 + w10 + w20).real, (z0m + w1m + w2m).real, (z0e + w1e + w2e).real,   # x2 at h
            )
            if len(self._props) > 512:
                self._props.clear()
            self._props[h] = prop
        return prop

    def _forcing(self, ta: float, tb: float) -> float:
        """∫ over [ta, tb] of the external angular acceleration −(k_p/J)·p_w + d1, rad/s."""
        c = self._c
        mean, amp, omega = self._delay
        s1, s2 = c["s1"], c["s2"]
        xs = []
        for ts in (ta, tb):
            s = ts - mean - amp * math.sin(omega * ts)
            i = bisect_right(self._seg_t, s) - 1
            t_start, a0, pp0, pp1, pp2, pp3, l1, l2 = self._segs[i]
            tau = s - t_start
            xs.append((s, a0 + tau * (pp0 + tau * (pp1 + tau * (pp2 + tau * pp3)))
                       + (l1 * cmath.exp(s1 * tau) + l2 * cmath.exp(s2 * tau)).real))
        (sa, xa), (sb, xb) = xs
        total = -c["kpj"] * (tb - ta) * (xb - xa) / (sb - sa)
        total += self._d1.constant * (tb - ta)
        for a_, w_, p_ in self._d1.periodic:
            total -= a_ / w_ * (math.cos(w_ * tb + p_) - math.cos(w_ * ta + p_))
        return total

    def _split_substep(self, w: float, v: float, dist: float, ta: float, h: float, theta: float,
                       bb: float, cc: float, dd: float, ee: float) -> tuple[float, float, float]:
        """One wheel sub-step [ta, ta + h] as two RK4 pieces split at ta + theta·h (the slip kink)."""
        theta = min(max(theta, 0.05), 0.95)
        tc = ta + theta * h
        for t_start, length in ((ta, tc - ta), (tc, ta + h - tc)):
            ja = self._forcing(t_start, t_start + 0.5 * length)
            jab = self._forcing(t_start, t_start + length)
            w, v, ddist = _rk4_wheel(self._c, w, v, length, ja, jab, bb, cc, dd, ee)
            dist += ddist
        return w, v, dist

    def _advance_hydraulics(self, t0: float, dt: float, d_in: float, d_out: float) -> None:
        """Exponential Lobatto collocation on the caliper modes over [t0, t0 + dt].

        Per sub-step h: the linear block exactly, the valve flow q as the quadratic in
        time through q at the start, middle and end, those found by COLLOCATION_PASSES
        fixed-point passes (each contracts by ≈ |∂q/∂x2|·h). Appends the exact path of
        each sub-step to the dense x2 history.
        """
        p0, ig, og, b0, b1, b2, c1, c2, e1c, e2c, f1c, f2c, c_re, e_re, f_re, r1, r2 = self._hyd_k
        ai = ig * d_in
        ao = og * d_out
        sqrt = math.sqrt
        x2 = self._x2
        u0, u1, u2 = self._u0, self._u1, self._u2

        lo = x2 if x2 > PRESSURE_FLOOR else PRESSURE_FLOOR
        hi = p0 - x2
        if hi < PRESSURE_FLOOR:
            hi = PRESSURE_FLOOR
        rate = 0.5 * (ai / sqrt(hi) + ao / sqrt(lo))
        n = int(dt * rate / HYDRAULIC_THETA) + 1
        n_min = int(dt / HYDRAULIC_MAX_SUBSTEP - 1e-9) + 1
        if n < n_min:
            n = n_min
        d2 = self._d2
        if d2:
            cache = self._d2_cache
            if cache[0] != dt:
                cache = self._d2_cache = (dt, *d2.split(dt))
            if n < cache[3]:
                n = cache[3]
        h = dt / n
        (ex1, ex2, fx1, fx2, z00, z0m, z0e, w10, w1m, w1e, w20, w2m, w2e,
         xm0, xmm, xme, xe0, xem, xee) = self._propagator(h)
        em1 = ex1 - 1.0
        em2 = ex2 - 1.0
        inv_h = 1.0 / h
        inv_h2 = inv_h * inv_h
        cum = self._cum
        seg_t = self._seg_t
        segs = self._segs

        # d2: its slow terms are linear in time over the step for q and the caliper modes
        # (which forget within 0.15 ms), its fast terms (w·dt > 0.5) are evaluated where
        # needed; the fluid volume (mode 0, neutral: errors would accumulate) gets the
        # exact integral at the end of the step, in place of the Simpson sum used here.
        fast: tuple = ()
        if d2:
            t1 = t0 + dt
            slow, fast = cache[1], cache[2]
            prev = self._d2_prev
            if prev[0] == t0:
                va, ia = prev[1], prev[2]
            else:
                va, ia = _slow_part(d2.constant, slow, t0)
            vb, ib = _slow_part(d2.constant, slow, t1)
            self._d2_prev = (t1, vb, ib)
            half = 0.5 * (vb - va) / n
            exact = ib - ia
            for a_, w_, p_ in fast:
                exact -= a_ / w_ * (math.cos(w_ * t1 + p_) - math.cos(w_ * t0 + p_))
        else:
            va = half = exact = 0.0
        used = 0.0
        da = va + (_fast_part(fast, t0) if fast else 0.0)
        for i in range(n):
            ta = t0 + i * h
            if fast:
                dm = va + (2 * i + 1) * half + _fast_part(fast, ta + 0.5 * h)
                db = va + (2 * i + 2) * half + _fast_part(fast, ta + h)
            else:
                dm = va + (2 * i + 1) * half
                db = va + (2 * i + 2) * half
            q0 = ai * sqrt(p0 - x2) - ao * sqrt(x2) + da
            g1 = ex1 * u1
            g2 = ex2 * u2
            free_e = u0 + (g1 + g2).real
            free_m = u0 + (fx1 * u1 + fx2 * u2).real
            qm = qe = q0
            for _ in range(COLLOCATION_PASSES):
                xm = free_m + xm0 * q0 + xmm * qm + xme * qe
                xe = free_e + xe0 * q0 + xem * qm + xee * qe
                xm = 0.0 if xm < 0.0 else (p0 if xm > p0 else xm)
                xe = 0.0 if xe < 0.0 else (p0 if xe > p0 else xe)
                qm = ai * sqrt(p0 - xm) - ao * sqrt(xm) + dm
                qe = ai * sqrt(p0 - xe) - ao * sqrt(xe) + db
            u0n = u0 + z00 * q0 + z0m * qm + z0e * qe
            u1n = g1 + w10 * q0 + w1m * qm + w1e * qe
            u2n = g2 + w20 * q0 + w2m * qm + w2e * qe
            x2_end = u0n + (u1n + u2n).real
            used += da + 4.0 * dm + db
            if 0.0 <= x2_end <= p0:
                # Exact path of this sub-step, q = q0 + a1·τ + a2·τ²:
                #   x2 = P0 + P1·τ + P2·τ² + P3·τ³ + Re(K1·e^{s1τ} + K2·e^{s2τ}),
                # stored as its antiderivative (see __init__), L_j = K_j/s_j.
                a1 = (4.0 * qm - 3.0 * q0 - qe) * inv_h
                a2 = 2.0 * (qe - 2.0 * qm + q0) * inv_h2
                pp0 = u0 - c_re * q0 - e_re * a1 - 2.0 * f_re * a2
                pp1 = 0.5 * (b0 * q0 - c_re * a1 - 2.0 * e_re * a2)
                pp2 = (0.5 * b0 * a1 - c_re * a2) / 3.0
                pp3 = b0 * a2 / 12.0
                l1 = (u1 + c1 * q0 + e1c * a1 + 2.0 * f1c * a2) * r1
                l2 = (u2 + c2 * q0 + e2c * a1 + 2.0 * f2c * a2) * r2
            else:
                # The chamber hit a limit: clip, and store the chord, which stays inside [0, p0].
                clipped = 0.0 if x2_end < 0.0 else p0
                over = x2_end - clipped
                u0n -= b0 * over
                u1n -= b1 * over
                u2n -= b2 * over
                x2_end = clipped
                pp0 = x2
                pp1 = 0.5 * (x2_end - x2) * inv_h
                pp2 = pp3 = 0.0
                l1 = l2 = 0j
            seg_t.append(ta)
            segs.append((ta, cum - (l1 + l2).real, pp0, pp1, pp2, pp3, l1, l2))
            cum += h * (pp0 + h * (pp1 + h * (pp2 + h * pp3))) + (l1 * em1 + l2 * em2).real
            u0, u1, u2 = u0n, u1n, u2n
            x2 = x2_end
            da = db
        if d2:
            # Exact ∫d2 for the volume, in place of the sub-steps' Simpson sum.
            extra = b0 * (exact - h / 6.0 * used)
            u0 += extra
            x2 += extra
            if x2 < 0.0 or x2 > p0:
                over = x2 - (0.0 if x2 < 0.0 else p0)
                u0 -= b0 * over
                u1 -= b1 * over
                u2 -= b2 * over
                x2 -= over
        self._x2 = x2
        self._u0, self._u1, self._u2 = u0, u1, u2
        self._cum = cum
        self.hydraulic_substeps += n
        if len(seg_t) > self._history_cap:
            cut = bisect_right(seg_t, t0 + dt - self._history_span) - 1
            if cut > 0:
                del seg_t[:cut]
                del segs[:cut]
            self._history_cap = max(256, 2 * len(seg_t))

    def _advance_wheel(self, t0: float, t1: float) -> None:
        """RK4 on (ω, v, distance) over [t0, t1], split at surface changes and kink arrivals."""
        # Surface changes at (or within rounding of) the start take effect now.
        times = self._surface_times
        idx = self._surface_idx
        while idx + 1 < len(times) and times[idx + 1] <= t0 + _TIME_EPS:
            idx += 1
        self._surface_idx = idx
        kinks = self._kinks
        while kinks and kinks[0] <= t0 + _TIME_EPS:
            kinks.popleft()
        breaks: list[tuple[float, int]] = []
        j = idx + 1
        while j < len(times) and times[j] < t1 - _TIME_EPS:
            breaks.append((times[j], j))
            j += 1
        for k in kinks:
            if k >= t1 - _TIME_EPS:
                break
            breaks.append((k, -1))
        if len(breaks) > 1:
            breaks.sort()
        breaks.append((t1, -1))

        phi, cw, kpj, g, kfac, s1, s2 = self._wheel_k
        mean, amp, omega = self._delay
        sin = math.sin
        cos = math.cos
        atan = math.atan
        cexp = cmath.exp
        seg_t = self._seg_t
        segs = self._segs
        d1s = self._d1.periodic
        d1c = self._d1.constant
        vf = MIN_SLIP_SPEED
        w = self._w
        v = self._v
        dist = self._dist
        evaluations = 0
        ta = t0
        for tb, change in breaks:
            length = tb - ta
            if length <= 0.0:
                if change >= 0:
                    idx = change
                continue
            bb, cc, dd, ee, slope = self._surface_consts[idx]
            if v > 0.0:
                v_low = v - dd * g * length
                if v_low < vf:
                    v_low = vf
                n = int(length * slope * kfac / (v_low * WHEEL_THETA)) + 1
            else:
                n = 1           # stopped: λ ≤ 0, so μ = 0 whatever ω, and nothing is stiff
            h = length / n
            hh = 0.5 * h
            h6 = h / 6.0
            # G(t): antiderivative of the external angular acceleration −(k_p/J)·p_w + d1
            # at the 2n + 1 stage times; the ∫p_w uses dσ = dS·Δσ/ΔS with S = σ − T(σ).
            big_g = []
            s_prev = x_prev = 0.0
            acc = 0.0
            for k in range(2 * n + 1):
                ts = ta + k * hh
                s = ts - mean - amp * sin(omega * ts)
                i = bisect_right(seg_t, s) - 1
                t_start, a0, pp0, pp1, pp2, pp3, l1, l2 = segs[i]
                tau = s - t_start
                x = (a0 + tau * (pp0 + tau * (pp1 + tau * (pp2 + tau * pp3)))
                     + (l1 * cexp(s1 * tau) + l2 * cexp(s2 * tau)).real)
                if k:
                    acc -= kpj * hh * (x - x_prev) / (s - s_prev)
                s_prev = s
                x_prev = x
                f = acc + d1c * ts
                for a_, w_, p_ in d1s:
                    f -= a_ / w_ * cos(w_ * ts + p_)
                big_g.append(f)
            # RK4 on ω̃ = ω − G(t): ω̃' = μ(λ(ω̃ + G, v))·F_z·Φ/J, exact for the forcing.
            for i in range(n):
                ga = big_g[2 * i]
                ja = big_g[2 * i + 1] - ga
                jab = big_g[2 * i + 2] - ga
                w_a = w
                v_a = v
                dist_a = dist
                # stage 1
                lam = (v - phi * w) / (v if v > vf else vf)
                lam = 0.0 if lam < 0.0 else (1.0 if lam > 1.0 else lam)
                bl = bb * lam
                mu1 = dd * sin(cc * atan(bl - ee * (bl - atan(bl))))
                # stage 2
                w2 = w + hh * cw * mu1 + ja
                v2 = v - hh * g * mu1
                lam = (v2 - phi * w2) / (v2 if v2 > vf else vf)
                lam = 0.0 if lam < 0.0 else (1.0 if lam > 1.0 else lam)
                bl = bb * lam
                mu2 = dd * sin(cc * atan(bl - ee * (bl - atan(bl))))
                # stage 3
                w3 = w + hh * cw * mu2 + ja
                v3 = v - hh * g * mu2
                lam = (v3 - phi * w3) / (v3 if v3 > vf else vf)
                lam = 0.0 if lam < 0.0 else (1.0 if lam > 1.0 else lam)
                bl = bb * lam
                mu3 = dd * sin(cc * atan(bl - ee * (bl - atan(bl))))
                # stage 4
                w4 = w + h * cw * mu3 + jab
                v4 = v - h * g * mu3
                lam = (v4 - phi * w4) / (v4 if v4 > vf else vf)
                lam = 0.0 if lam < 0.0 else (1.0 if lam > 1.0 else lam)
                bl = bb * lam
                mu4 = dd * sin(cc * atan(bl - ee * (bl - atan(bl))))
                mu_mean = mu1 + 2.0 * (mu2 + mu3) + mu4
                travel = h6 * (v + 2.0 * (v2 + v3) + v4)
                if travel > 0.0:
                    dist += travel
                w += h6 * cw * mu_mean + jab
                v -= h6 * g * mu_mean
                if w < 0.0:
                    w = 0.0
                if v < 0.0:
                    v = 0.0
                num_a = v_a - phi * w_a
                num_b = v - phi * w
                if (num_a > 0.0) != (num_b > 0.0) and v_a > vf and w > 0.0:
                    # λ crossed its clip at 0, a kink of μ(λ(ω)): redo the sub-step as two
                    # RK4 pieces split where the slip numerator v − Φ·ω interpolates to 0.
                    w, v, dist = self._split_substep(w_a, v_a, dist_a, ta + i * h, h, num_a / (num_a - num_b),
                                                     bb, cc, dd, ee)
                    evaluations += 8
            evaluations += 4 * n
            if change >= 0:
                idx = change
            ta = tb
        # …and those at (or within rounding of) the end take effect for the next step.
        while idx + 1 < len(times) and times[idx + 1] <= t1 + _TIME_EPS:
            idx += 1
        self._surface_idx = idx
        self._w = w
        self._v = v
        self._dist = dist
        self.friction_evaluations += evaluations
