import numpy as np
import pytest

from abs_common.linalg import discretise_first_order_hold, expm

scipy_linalg = pytest.importorskip("scipy.linalg")

HYDRAULIC_BLOCK = np.array([[0.0, -7.7e6, 0.0], [1.963e-3, -13333.0, -3.37e7], [0.0, 1.333, 0.0]])


@pytest.mark.parametrize("dt", [1e-5, 2.5e-4, 1e-3, 1e-2])
def test_expm_matches_scipy_on_the_stiff_block(dt):
    ours = expm(HYDRAULIC_BLOCK * dt)
    ref = scipy_linalg.expm(HYDRAULIC_BLOCK * dt)
    assert np.allclose(ours, ref, rtol=1e-9, atol=1e-12 * np.max(np.abs(ref)))


def test_first_order_hold_is_exact_for_a_ramp():
    # x' = -a x + u, u(t) = t: x(t) = t/a - (1 - exp(-a t))/a**2 from x(0) = 0.
    a, dt = 50.0, 0.01
    phi, g0, g1 = discretise_first_order_hold(np.array([[-a]]), np.array([[1.0]]), dt)
    x = phi[0, 0] * 0.0 + g0[0, 0] * 0.0 + g1[0, 0] * (dt - 0.0)
    exact = dt / a - (1 - np.exp(-a * dt)) / a**2
    assert x == pytest.approx(exact, rel=1e-12)
