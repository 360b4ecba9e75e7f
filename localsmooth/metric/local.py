r"""The metric of one quadrature point as a function of one node's displacement.

Hold every node but one fixed and move it by ``delta``. At a quadrature point whose
columns involve that node, ``S = S_cur + delta h^T`` with ``h = W^{-T} g``
(docs/design.md section 2), hence exactly

.. math::

    \operatorname{tr}(S^T S) = a + 2\,b\cdot\delta + \gamma\,|\delta|^2, \qquad
    \det S = d_0 + c\cdot\delta,

with ``a = |S_cur|_F^2``, ``b = S_cur h``, ``gamma = |h|^2``, ``d0 = det S_cur`` and
``c = cof(S_cur) h``. With ``f = tr / n`` the point's energy is (paper, eqs. 6-8)

.. math::

    E_\theta = (1-\theta)\,\frac{f^{n/2}}{\det S}
             + \frac{\theta}{2}\Bigl(\frac{v}{\det S} + \frac{\det S}{v}\Bigr).

Its gradient and Hessian at ``delta = 0`` follow from ``grad f = 2b/n``,
``hess f = (2 gamma / n) I``, ``grad det = c`` and ``hess det = 0``:

* ``beta = f^p / d`` with ``p = n/2``:
  ``grad beta = p f^(p-1) grad f / d - beta c / d``,
  ``hess beta = (p(p-1) f^(p-2) grad f grad f^T + p f^(p-1) hess f) / d
  - p f^(p-1) (grad f c^T + c grad f^T) / d^2 + 2 beta c c^T / d^2``;
* ``mu``: ``grad mu = (1/v - v/d^2) c / 2``, ``hess mu = (v / d^3) c c^T``.

The kernels use the weighted form ``sigma E_theta = ca beta + ck / d + cl d`` with
per-point coefficients ``ca = sigma (1 - theta)``, ``ck = sigma theta v / 2`` and
``cl = sigma theta / (2 v)``, whose dilation part has gradient ``(cl - ck/d^2) c``
and Hessian ``(2 ck / d^3) c c^T``. These are plain scalar functions returning
tuples, so that numba keeps everything in registers; the kernels in
:mod:`localsmooth.solve.terms` and :mod:`localsmooth.metric.evaluate` sum them over a node's patch.
"""

from __future__ import annotations

import math

from .._jit import njit_leaf


@njit_leaf
def point_distortion(tr, d, n):
    """``beta`` from ``tr(S^T S)`` and ``det S`` (``d > 0``); ``n`` is 2 or 3."""
    if n == 2:
        return 0.5 * tr / d
    f = tr * (1.0 / 3.0)
    return f * math.sqrt(f) / d


@njit_leaf
def energy_from_distortion(beta, d, theta, v):
    """``E_theta = (1 - theta) beta + theta mu`` with ``mu = (v / d + d / v) / 2``."""
    return (1.0 - theta) * beta + theta * 0.5 * (v / d + d / v)


@njit_leaf
def point_energy(tr, d, n, theta, v):
    """``E_theta`` from ``tr(S^T S)`` and ``det S`` (``d > 0``)."""
    return energy_from_distortion(point_distortion(tr, d, n), d, theta, v)


@njit_leaf
def weighted_energy(tr, d, n, ca, ck, cl):
    """``sigma E_theta = ca beta + ck / d + cl d`` with the point's coefficients
    ``ca = sigma (1 - theta)``, ``ck = sigma theta v / 2``, ``cl = sigma theta / (2 v)``."""
    idd = 1.0 / d
    if n == 2:
        beta = 0.5 * tr * idd
    else:
        f = tr * (1.0 / 3.0)
        beta = f * math.sqrt(f) * idd
    return ca * beta + ck * idd + cl * d


@njit_leaf
def weighted_derivs_2d(a, b0, b1, gam, d, c0, c1, ca, ck, cl):
    """Value, gradient and Hessian (``h00, h01, h11``) of ``sigma E_theta`` at ``delta = 0``, 2D.

    Written as ``sigma E = N / det S + cl det S`` with the numerator
    ``N = ca tr / 2 + ck = N0 + ca b.delta + (ca gam / 2) |delta|^2``: with
    ``q = 1 / d``, ``e = N0 q`` and ``w = e c - ca b``, the gradient is
    ``cl c - q w`` and the Hessian ``ca gam q I + q^2 (c w^T + w c^T)``."""
    q = 1.0 / d
    e = (0.5 * ca * a + ck) * q
    w0 = e * c0 - ca * b0
    w1 = e * c1 - ca * b1
    hd = ca * gam * q
    qq = q * q
    return (
        e + cl * d,
        cl * c0 - q * w0,
        cl * c1 - q * w1,
        hd + 2.0 * qq * c0 * w0,
        qq * (c0 * w1 + w0 * c1),
        hd + 2.0 * qq * c1 * w1,
    )


#: ``(1/3)^(3/2)``: ``beta = (tr / 3)^(3/2) / det S`` in 3D
THIRD_15 = 1.0 / (3.0 * math.sqrt(3.0))


@njit_leaf
def weighted_derivs_3d(a, b0, b1, b2, gam, d, c0, c1, c2, ca, ck, cl):
    """Value, gradient and Hessian (upper triangle, row-major) of ``sigma E_theta`` at
    ``delta = 0``, 3D.

    As in 2D, ``sigma E = N / det S + cl det S``, now with ``N = k tr^(3/2) + ck``,
    ``k = ca (1/3)^(3/2)``: ``grad N = 3 k sqrt(a) b`` and
    ``hess N = 3 k (sqrt(a) gam I + b b^T / sqrt(a))``; with ``q = 1 / d``,
    ``e = N(0) q`` and ``w = e c - grad N`` the gradient is ``cl c - q w`` and the
    Hessian ``q hess N + q^2 (c w^T + w c^T)``. ``a > 0`` wherever ``d > 0``."""
    s = math.sqrt(a)
    r = 1.0 / (d * s)
    q = s * r  # 1 / d
    k = ca * THIRD_15
    e = (k * a * s + ck) * q
    k3 = 3.0 * k
    ks = k3 * s
    w0 = e * c0 - ks * b0
    w1 = e * c1 - ks * b1
    w2 = e * c2 - ks * b2
    hd = ks * gam * q
    hb = k3 * r  # 3 k / (d sqrt(a))
    qq = q * q
    return (
        e + cl * d,
        cl * c0 - q * w0,
        cl * c1 - q * w1,
        cl * c2 - q * w2,
        hd + hb * b0 * b0 + 2.0 * qq * c0 * w0,
        hb * b0 * b1 + qq * (c0 * w1 + w0 * c1),
        hb * b0 * b2 + qq * (c0 * w2 + w0 * c2),
        hd + hb * b1 * b1 + 2.0 * qq * c1 * w1,
        hb * b1 * b2 + qq * (c1 * w2 + w1 * c2),
        hd + hb * b2 * b2 + 2.0 * qq * c2 * w2,
    )


# ----------------------------------------------------------------------------
# penalised form for untangling (paper section 5, docs/design.md section 4)
#
# det S is replaced by chi = (d + sqrt(d^2 + eps^2)) / 2 > 0 wherever it divides:
#     sigma E = N / chi + cl d,    N = ca f^(n/2) + ck.
# With r = sqrt(d^2 + eps^2): chi' = chi / r, chi'' = eps^2 / (2 r^3), so
#     grad E = grad N / chi - N chi' c / chi^2 + cl c,
#     hess E = hess N / chi - chi' (grad N c^T + c grad N^T) / chi^2
#              + N (2 chi'^2 / chi^3 - chi'' / chi^2) c c^T.
# eps = 0 gives back the barrier form for d > 0.


@njit_leaf
def chi(d, eps):
    """``(d + sqrt(d^2 + eps^2)) / 2``, computed without cancellation for d < 0."""
    r = math.sqrt(d * d + eps * eps)
    if d >= 0.0:
        return 0.5 * (d + r)
    return 0.5 * eps * eps / (r - d)


@njit_leaf
def penalised_energy(tr, d, n, ca, ck, cl, eps):
    """``sigma E`` of the penalised functional (``eps > 0``): finite for every ``d``."""
    if n == 2:
        fp = 0.5 * tr
    else:
        f = tr * (1.0 / 3.0)
        fp = f * math.sqrt(f)
    return (ca * fp + ck) / chi(d, eps) + cl * d


@njit_leaf
def penalised_derivs_2d(a, b0, b1, gam, d, c0, c1, ca, ck, cl, eps):
    """Value, gradient and Hessian of the penalised ``sigma E`` at ``delta = 0``, 2D."""
    r = math.sqrt(d * d + eps * eps)
    x = chi(d, eps)
    x1 = x / r
    x2 = 0.5 * eps * eps / (r * r * r)
    ix = 1.0 / x
    # N = ca f + ck with f = a/2, grad f = b, hess f = gam I
    nn = ca * 0.5 * a + ck
    n0 = ca * b0
    n1 = ca * b1
    hn = ca * gam
    s = x1 * ix * ix
    coef = nn * (2.0 * x1 * x1 * ix * ix * ix - x2 * ix * ix)
    e = nn * ix + cl * d
    g0 = n0 * ix - nn * s * c0 + cl * c0
    g1 = n1 * ix - nn * s * c1 + cl * c1
    h00 = hn * ix - s * 2.0 * n0 * c0 + coef * c0 * c0
    h01 = -s * (n0 * c1 + c0 * n1) + coef * c0 * c1
    h11 = hn * ix - s * 2.0 * n1 * c1 + coef * c1 * c1
    return e, g0, g1, h00, h01, h11


@njit_leaf
def penalised_derivs_3d(a, b0, b1, b2, gam, d, c0, c1, c2, ca, ck, cl, eps):
    """Value, gradient and Hessian (upper triangle) of the penalised ``sigma E``, 3D."""
    r = math.sqrt(d * d + eps * eps)
    x = chi(d, eps)
    x1 = x / r
    x2 = 0.5 * eps * eps / (r * r * r)
    ix = 1.0 / x
    f = a * (1.0 / 3.0)
    sf = math.sqrt(max(f, 1e-300))
    k = 2.0 / 3.0
    f0 = k * b0
    f1 = k * b1
    f2 = k * b2
    # N = ca f^1.5 + ck
    nn = ca * f * sf + ck
    p1 = ca * 1.5 * sf
    p2 = ca * 0.75 / sf
    n0 = p1 * f0
    n1 = p1 * f1
    n2 = p1 * f2
    dg = p1 * k * gam
    s = x1 * ix * ix
    coef = nn * (2.0 * x1 * x1 * ix * ix * ix - x2 * ix * ix)
    e = nn * ix + cl * d
    return (
        e,
        n0 * ix - nn * s * c0 + cl * c0,
        n1 * ix - nn * s * c1 + cl * c1,
        n2 * ix - nn * s * c2 + cl * c2,
        (dg + p2 * f0 * f0) * ix - s * 2.0 * n0 * c0 + coef * c0 * c0,
        p2 * f0 * f1 * ix - s * (n0 * c1 + c0 * n1) + coef * c0 * c1,
        p2 * f0 * f2 * ix - s * (n0 * c2 + c0 * n2) + coef * c0 * c2,
        (dg + p2 * f1 * f1) * ix - s * 2.0 * n1 * c1 + coef * c1 * c1,
        p2 * f1 * f2 * ix - s * (n1 * c2 + c1 * n2) + coef * c1 * c2,
        (dg + p2 * f2 * f2) * ix - s * 2.0 * n2 * c2 + coef * c2 * c2,
    )
