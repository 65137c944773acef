"""The brake hydraulics: chamber pressure x2 and the caliper (x3, x4), fed by the valves.

    x2' = −A/(m_c·C_f)·x3 + q(x2, t),   q = g2(x2)·D_v1 − g3(x2)·D_v2 + d2(t)
    x3' =  A·x2 − (R_d/m_c)·x3 − k_e·x4
    x4' =  x3/m_c

Exponential collocation on the caliper's modes (see plant_sim.model for the whole
discretisation): the linear x2–x3–x4 block is solved exactly in modal coordinates
(``caliper_modes``), the valve flow q is the quadratic in time through its values
at the start, middle and end of each sub-step (``collocation_weights``), and each
sub-step's exact path of x2 goes to the ``PressureHistory`` the wheel reads.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass
from functools import lru_cache

from abs_common.params import ModelParams

from .config import SineSum
from .history import PressureHistory

__all__ = ["CaliperModes", "caliper_modes", "collocation_weights", "Hydraulics", "HYDRAULIC_THETA",
           "COLLOCATION_PASSES", "HYDRAULIC_MAX_SUBSTEP", "PRESSURE_FLOOR"]

HYDRAULIC_THETA = 0.1
"""θ_h: hydraulic sub-step × |∂q/∂x2| (binds only near x2 = 0 or p0)."""

COLLOCATION_PASSES = 2
"""Fixed-point passes for q at the middle and end of a hydraulic sub-step."""

HYDRAULIC_MAX_SUBSTEP = 1e-3
"""s: the longest hydraulic sub-step."""

PRESSURE_FLOOR = 1e4
"""Pa: x2 and p0 − x2 are floored at this in the sub-step rule (the sqrt slope is infinite at 0)."""


# --------------------------------------------------------------------------- caliper modes

def _phis(z: complex) -> tuple[complex, complex, complex]:
    """(φ1, φ2, φ3)(z), φ_k(z) = Σ_m z^m/(m + k)!: by series for |z| < 0.5, else by recurrence."""
    if abs(z) < 0.5:
        out = []
        for k in (1, 2, 3):
            total = 0j
            term: complex = 1.0 / math.factorial(k)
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
    matrix = ((0.0, -a, 0.0),
              (params.piston_area, -r, -params.caliper_stiffness),
              (0.0, 1.0 / params.caliper_mass, 0.0))
    return CaliperModes(
        eigenvalues=(0j, s1, s2),
        betas=(rows[0][0], rows[1][0], rows[2][0]),
        rows=rows,
        inverse=tuple((complex(row[0]), complex(row[1]), complex(row[2])) for row in inverse),
        matrix=matrix,
    )


# --------------------------------------------------------------------------- the advance

Propagator = tuple[complex, complex, complex, complex, float, float, float, complex, complex, complex,
                   complex, complex, complex, float, float, float, float, float, float]


class Hydraulics:
    """x2 and the caliper in modal coordinates (u0 real, u1 and u2 complex), advanced by
    ``advance``, which writes the exact path of x2 to ``history``.

    ``substeps`` counts hydraulic sub-steps (for the benchmark).
    """

    __slots__ = ("x2", "u0", "u1", "u2", "history", "substeps", "inlet_gain", "outlet_gain", "supply_pressure",
                 "_modes", "_k", "_props", "_d2", "_plan", "_d2_prev", "_caliper_rows")

    def __init__(self, params: ModelParams, d2: SineSum, x2: float, history: PressureHistory) -> None:
        modes = self._modes = caliper_modes(params)
        self.history = history
        self.substeps = 0
        self.inlet_gain = params.inlet_gain
        self.outlet_gain = params.outlet_gain
        self.supply_pressure = params.supply_pressure
        _, s1, s2 = modes.eigenvalues
        b0, b1, b2 = modes.betas
        # Plain floats/complex for the hot loop: x2 at h/2 and h of the modal path, and the
        # coefficients of the exact path in the history (see ``advance``).
        # (The factors 2 and 1/2 of the path's formulas are folded into the constants they
        # multiply first, which rounds exactly as multiplying them in place.)
        self._k = (self.supply_pressure, self.inlet_gain, self.outlet_gain, b0.real, 0.5 * b0.real, b1, b2,
                   b1 / s1, b2 / s2, b1 / (s1 * s1), b2 / (s2 * s2), 2.0 * (b1 / s1 ** 3), 2.0 * (b2 / s2 ** 3),
                   (b1 / s1 + b2 / s2).real, (b1 / (s1 * s1) + b2 / (s2 * s2)).real,
                   2.0 * (b1 / (s1 * s1) + b2 / (s2 * s2)).real, 2.0 * (b1 / s1 ** 3 + b2 / s2 ** 3).real,
                   1.0 / s1, 1.0 / s2)
        self._props: dict[float, Propagator] = {}
        self._d2 = d2
        self._plan: tuple[float, int, SineSum | None, SineSum | None] = (math.nan, 1, None, None)
        self._d2_prev = (math.nan, 0.0, 0.0)           # (t, slow d2(t), its integral at t)
        (w30, w31, w32), (w40, w41, w42) = modes.inverse[1], modes.inverse[2]
        self._caliper_rows = (w30.real, w31, w32, w40.real, w41, w42)
        self.x2 = x2
        # [choice] The caliper starts at rest at its static position for x2(0).
        self.u0, self.u1, self.u2 = modes.to_modes(x2, 0.0, params.piston_area * x2 / params.caliper_stiffness)

    def caliper(self) -> tuple[float, float]:
        """(x3, x4): caliper momentum (kg·m/s) and displacement (m) from the modes."""
        w30, w31, w32, w40, w41, w42 = self._caliper_rows
        u0, u1, u2 = self.u0, self.u1, self.u2
        return w30 * u0 + (w31 * u1 + w32 * u2).real, w40 * u0 + (w41 * u1 + w42 * u2).real

    def _step_plan(self, dt: float) -> tuple[float, int, SineSum | None, SineSum | None]:
        """(dt, fewest sub-steps, d2's slow part, its fast part) for steps of dt; the parts are
        None without d2, the fast part None if d2 has no fast term (``SineSum.split``)."""
        n_min = int(dt / HYDRAULIC_MAX_SUBSTEP - 1e-9) + 1
        if not self._d2:
            return dt, n_min, None, None
        slow, fast, n_d2 = self._d2.split(dt)
        return dt, max(n_min, n_d2), slow, (fast if fast else None)

    def _propagator(self, h: float) -> Propagator:
        """Collocation weights for sub-step h (cached): mode 0 real, modes 1, 2 complex;
        the x2 rows of the middle and end predictions as real scalars."""
        prop = self._props.get(h)
        if prop is None:
            (_, s1, s2), (beta0, b1, b2) = self._modes.eigenvalues, self._modes.betas
            b0 = beta0.real
            _, z00, z0m, z0e = collocation_weights(0j, b0, h, h)
            _, m00, m0m, m0e = collocation_weights(0j, b0, 0.5 * h, h)
            e1, w10, w1m, w1e = collocation_weights(s1, b1, h, h)
            e2, w20, w2m, w2e = collocation_weights(s2, b2, h, h)
            f1, v10, v1m, v1e = collocation_weights(s1, b1, 0.5 * h, h)
            f2, v20, v2m, v2e = collocation_weights(s2, b2, 0.5 * h, h)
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

    def advance(self, t0: float, dt: float, d_in: float, d_out: float) -> None:
        """Exponential Lobatto collocation on the caliper modes over [t0, t0 + dt].

        Per sub-step h: the linear block exactly, the valve flow q as the quadratic in
        time through q at the start, middle and end, those found by COLLOCATION_PASSES
        fixed-point passes (each contracts by ≈ |∂q/∂x2|·h). Appends the exact path of
        each sub-step to the history. Duties in [0, 1].
        """
        p0, ig, og, b0, hb0, b1, b2, c1, c2, e1c, e2c, f1c2, f2c2, c_re, e_re, e_re2, f_re2, r1, r2 = self._k
        passes = COLLOCATION_PASSES
        ai = ig * d_in
        ao = og * d_out
        sqrt = math.sqrt
        x2 = self.x2
        u0, u1, u2 = self.u0, self.u1, self.u2

        lo = x2 if x2 > PRESSURE_FLOOR else PRESSURE_FLOOR
        hi = p0 - x2
        if hi < PRESSURE_FLOOR:
            hi = PRESSURE_FLOOR
        rate = 0.5 * (ai / sqrt(hi) + ao / sqrt(lo))
        n = int(dt * rate / HYDRAULIC_THETA) + 1
        plan = self._plan
        if plan[0] != dt:
            plan = self._plan = self._step_plan(dt)
        _, n_min, slow, fast = plan
        if n < n_min:
            n = n_min
        h = dt / n
        prop = self._props.get(h)
        if prop is None:
            prop = self._propagator(h)
        (ex1, ex2, fx1, fx2, z00, z0m, z0e, w10, w1m, w1e, w20, w2m, w2e,
         xm0, xmm, xme, xe0, xem, xee) = prop
        em1 = ex1 - 1.0
        em2 = ex2 - 1.0
        inv_h = 1.0 / h
        inv_h2 = inv_h * inv_h
        append = self.history.append

        # d2: its slow terms are linear in time over the step for q and the caliper modes
        # (which forget within 0.15 ms), its fast terms (w·dt > 0.5) are evaluated where
        # needed; the fluid volume (mode 0, neutral: errors would accumulate) gets the
        # exact integral at the end of the step, in place of the Simpson sum used here.
        t1 = t0 + dt
        if slow is not None:
            prev = self._d2_prev
            if prev[0] == t0:
                va, ia = prev[1], prev[2]
            else:
                va, ia = slow.at_with_antiderivative(t0)
            vb, ib = slow.at_with_antiderivative(t1)
            self._d2_prev = (t1, vb, ib)
            half = 0.5 * (vb - va) / n
            exact = ib - ia if fast is None else fast.integral(t0, t1, ib - ia)
        else:
            va = half = exact = 0.0
        used = 0.0
        last = n - 1
        da = va + (fast.at(t0) if fast is not None else 0.0)
        i = 0
        while i < n:
            ta = t0 + i * h
            if fast is not None:
                dm = va + (2 * i + 1) * half + fast.at(ta + 0.5 * h)
                db = va + (2 * i + 2) * half + fast.at(ta + h)
            else:
                dm = va + (2 * i + 1) * half
                db = va + (2 * i + 2) * half
            q0 = ai * sqrt(p0 - x2) - ao * sqrt(x2) + da
            g1 = ex1 * u1
            g2 = ex2 * u2
            free_e = u0 + (g1 + g2).real
            free_m = u0 + (fx1 * u1 + fx2 * u2).real
            qm = qe = q0
            j = 0
            while j < passes:
                xm = free_m + xm0 * q0 + xmm * qm + xme * qe
                xe = free_e + xe0 * q0 + xem * qm + xee * qe
                xm = 0.0 if xm < 0.0 else (p0 if xm > p0 else xm)
                xe = 0.0 if xe < 0.0 else (p0 if xe > p0 else xe)
                qm = ai * sqrt(p0 - xm) - ao * sqrt(xm) + dm
                qe = ai * sqrt(p0 - xe) - ao * sqrt(xe) + db
                j += 1
            u0n = u0 + z00 * q0 + z0m * qm + z0e * qe
            u1n = g1 + w10 * q0 + w1m * qm + w1e * qe
            u2n = g2 + w20 * q0 + w2m * qm + w2e * qe
            x2_end = u0n + (u1n + u2n).real
            used += da + 4.0 * dm + db
            if 0.0 <= x2_end <= p0:
                # Exact path of this sub-step, q = q0 + a1·τ + a2·τ²:
                #   x2 = P0 + P1·τ + P2·τ² + P3·τ³ + Re(K1·e^{s1τ} + K2·e^{s2τ}),
                # stored as its antiderivative (PressureHistory), L_j = K_j/s_j.
                a1 = (4.0 * qm - 3.0 * q0 - qe) * inv_h
                a2 = 2.0 * (qe - 2.0 * qm + q0) * inv_h2
                append(ta, h,
                       u0 - c_re * q0 - e_re * a1 - f_re2 * a2,
                       0.5 * (b0 * q0 - c_re * a1 - e_re2 * a2),
                       (hb0 * a1 - c_re * a2) / 3.0,
                       b0 * a2 / 12.0,
                       (u1 + c1 * q0 + e1c * a1 + f1c2 * a2) * r1,
                       (u2 + c2 * q0 + e2c * a1 + f2c2 * a2) * r2, em1, em2, t1 if i == last else None)
            else:
                # The chamber hit a limit: clip, and store the chord, which stays inside [0, p0].
                clipped = 0.0 if x2_end < 0.0 else p0
                over = x2_end - clipped
                u0n -= b0 * over
                u1n -= b1 * over
                u2n -= b2 * over
                append(ta, h, x2, 0.5 * (clipped - x2) * inv_h, 0.0, 0.0, 0j, 0j, em1, em2, t1 if i == last else None)
                x2_end = clipped
            u0, u1, u2 = u0n, u1n, u2n
            x2 = x2_end
            da = db
            i += 1
        if slow is not None:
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
        self.x2 = x2
        self.u0, self.u1, self.u2 = u0, u1, u2
        self.substeps += n
