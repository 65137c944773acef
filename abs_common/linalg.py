"""Small dense linear algebra for set-up time (never on the hot path)."""

from __future__ import annotations

import math

import numpy as np


def expm(matrix: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series.

    For the small (≤ 6×6) matrices of the exact discretisations here. Measured
    against scipy.linalg.expm on the hydraulic block over 1 ms: relative error
    below 1e-10 (tests/test_linalg.py).
    """
    a = np.asarray(matrix, dtype=float)
    norm = float(np.max(np.sum(np.abs(a), axis=1))) if a.size else 0.0
    squarings = max(0, int(math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0)
    scaled = a / (2.0 ** squarings)
    result = np.eye(a.shape[0])
    term = np.eye(a.shape[0])
    for k in range(1, 30):
        term = term @ scaled / k
        result = result + term
        if float(np.max(np.abs(term))) < 1e-18 * float(np.max(np.abs(result))):
            break
    for _ in range(squarings):
        result = result @ result
    return result


def discretise_first_order_hold(f: np.ndarray, g: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact discretisation of x' = F·x + G·u with u linear over the step.

    Returns (Φ, Γ0, Γ1) such that x(t+dt) = Φ·x(t) + Γ0·u(t) + Γ1·(u(t+dt) − u(t)).
    """
    n = f.shape[0]
    m = g.shape[1]
    block = np.zeros((n + 2 * m, n + 2 * m))
    block[:n, :n] = f * dt
    block[:n, n:n + m] = g * dt
    block[n:n + m, n + m:] = np.eye(m)
    e = expm(block)
    return e[:n, :n], e[:n, n:n + m], e[:n, n + m:]
