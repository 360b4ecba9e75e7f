"""The penalised (untangling) point functional: value, gradient, Hessian, limits."""

import math

import numpy as np
import pytest

from localsmooth.metric.local import (
    chi,
    penalised_derivs_2d,
    penalised_derivs_3d,
    penalised_energy,
    weighted_energy,
)


def terms(S, h):
    n = S.shape[0]
    cof = np.linalg.det(S) * np.linalg.inv(S).T
    return np.sum(S * S), S @ h, h @ h, np.linalg.det(S), cof @ h, n


def energy(S, h, delta, coef, eps):
    T = S + np.outer(delta, h)
    return penalised_energy(np.sum(T * T), np.linalg.det(T), S.shape[0], *coef, eps)


def derivs(S, h, coef, eps):
    a, b, gam, d, c, n = terms(S, h)
    if n == 2:
        e, g0, g1, h00, h01, h11 = penalised_derivs_2d(a, b[0], b[1], gam, d, c[0], c[1], *coef, eps)
        return e, np.array([g0, g1]), np.array([[h00, h01], [h01, h11]])
    out = penalised_derivs_3d(a, *b, gam, d, *c, *coef, eps)
    u = out[4:]
    return out[0], np.array(out[1:4]), np.array([[u[0], u[1], u[2]], [u[1], u[3], u[4]], [u[2], u[4], u[5]]])


@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("sign", [1.0, -1.0])  # a valid and an inverted point
@pytest.mark.parametrize("seed", range(4))
def test_taylor_rates(n, sign, seed):
    rng = np.random.default_rng(seed)
    S = rng.normal(size=(n, n))
    if np.sign(np.linalg.det(S)) != sign:
        S[:, 0] *= -1
    h = rng.normal(size=n)
    coef = (0.35, 0.2, 0.15)
    eps = 0.3
    e0, g, H = derivs(S, h, coef, eps)
    assert e0 == pytest.approx(energy(S, h, np.zeros(n), coef, eps), rel=1e-13)
    p = rng.normal(size=n)
    steps = 10.0 ** -np.arange(2, 5)
    r1 = [abs(energy(S, h, t * p, coef, eps) - e0 - t * g @ p) for t in steps]
    r2 = [abs(energy(S, h, t * p, coef, eps) - e0 - t * g @ p - 0.5 * t * t * p @ H @ p) for t in steps]
    slope1 = np.polyfit(np.log(steps), np.log(r1), 1)[0]
    slope2 = np.polyfit(np.log(steps), np.log(r2), 1)[0]
    assert slope1 == pytest.approx(2.0, abs=0.2)
    assert slope2 == pytest.approx(3.0, abs=0.25)


def test_chi_limits_and_barrier_limit():
    # chi is positive, tends to d for d >> eps and to eps^2 / (4 |d|) for d << -eps
    assert chi(5.0, 1e-3) == pytest.approx(5.0, rel=1e-7)
    assert chi(-5.0, 1e-3) == pytest.approx(1e-6 / 20, rel=1e-6)
    assert chi(0.0, 0.2) == pytest.approx(0.1)
    assert all(chi(d, 0.1) > 0 for d in np.linspace(-10, 10, 101))
    # eps -> 0 recovers the barrier energy on valid points
    tr, d = 2.7, 0.8
    for n in (2, 3):
        assert penalised_energy(tr, d, n, 0.3, 0.2, 0.1, 1e-9) == pytest.approx(
            weighted_energy(tr, d, n, 0.3, 0.2, 0.1), rel=1e-12)
    # an inverted point has a finite energy, larger than the same point unfolded
    assert math.isfinite(penalised_energy(tr, -d, 2, 0.3, 0.2, 0.1, 0.1))
    assert penalised_energy(tr, -d, 2, 0.3, 0.2, 0.1, 0.1) > penalised_energy(tr, d, 2, 0.3, 0.2, 0.1, 0.1)
