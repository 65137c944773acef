"""The LQR baseline's CARE: the Hamiltonian solver it uses (``ecu.baselines.lqr.lqr_gain``)
against ``scipy.linalg.solve_continuous_are`` (``care_gain_scipy``), on the paper's
operating point. No timed asserts; the summary lists both medians and scipy / Hamiltonian.

    pytest benchmarks/test_care_bench.py --benchmark-enable

Why the LQR does not call scipy per cache miss (docs/baselines.md): with equal information
μ̂ is in the speed-bin cache key, a paper stop misses the cache a few hundred times, and each
miss is one call of the function measured here. Both give the same gains (tests/test_baselines.py).
"""

from __future__ import annotations

import math

import pytest

from abs_common.params import NOMINAL
from ecu.baselines.lqr import LqrParams, care_gain_scipy, lqr_gain

# ∂λ̇/∂λ near the friction peak at 30 m/s and b = Φ/(J·v) of the nominal wheel.
OPERATING_POINT = (-12.0, NOMINAL.wheel_radius / (NOMINAL.wheel_inertia * 30.0))
SOLVERS = {"hamiltonian": lqr_gain, "scipy": care_gain_scipy}


@pytest.mark.parametrize("solver", sorted(SOLVERS))
def test_care(bench, solver):
    params = LqrParams()
    gain = bench(SOLVERS[solver], *OPERATING_POINT, params)
    assert all(math.isfinite(g) for g in gain)
