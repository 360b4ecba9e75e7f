r"""The metric of one quadrature point as a function of one node's displacement.

Hold every node but one fixed and move it by ``delta``. At a quadrature point whose
columns involve that node, ``S = S_cur + delta h^T`` with ``h = W^{-T} g``
(DESIGN.md section 2), hence exactly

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

These are plain scalar functions returning tuples, so that numba keeps everything
in registers; the kernels in :mod:`localsmooth.solve.kernels` sum them over a
node's patch.
"""

from __future__ import annotations

import math

from .._jit import njit


@njit
def point_energy(tr, d, n, theta, v):
    """``E_theta`` from ``tr(S^T S)`` and ``det S`` (``d > 0``); ``n`` is 2 or 3."""
    f = tr / n
    if n == 2:
        beta = f / d
    else:
        beta = f * math.sqrt(f) / d
    return (1.0 - theta) * beta + theta * 0.5 * (v / d + d / v)


@njit
def point_distortion(tr, d, n):
    """``beta`` from ``tr(S^T S)`` and ``det S`` (``d > 0``)."""
    f = tr / n
    if n == 2:
        return f / d
    return f * math.sqrt(f) / d


@njit
def point_derivs_2d(a, b0, b1, gam, d, c0, c1, theta, v):
    """Value, gradient and Hessian (``h00, h01, h11``) of ``E_theta`` at ``delta = 0``, 2D."""
    idd = 1.0 / d
    f = 0.5 * a
    beta = f * idd
    # grad f = b, hess f = gam I (n = 2)
    gb0 = (b0 - beta * c0) * idd
    gb1 = (b1 - beta * c1) * idd
    idd2 = idd * idd
    hb00 = gam * idd + (2.0 * beta * c0 * c0 - 2.0 * b0 * c0) * idd2
    hb01 = (2.0 * beta * c0 * c1 - b0 * c1 - b1 * c0) * idd2
    hb11 = gam * idd + (2.0 * beta * c1 * c1 - 2.0 * b1 * c1) * idd2
    mu = 0.5 * (v * idd + d / v)
    gm = 0.5 * (1.0 / v - v * idd2)
    hm = v * idd2 * idd
    s = 1.0 - theta
    e = s * beta + theta * mu
    g0 = s * gb0 + theta * gm * c0
    g1 = s * gb1 + theta * gm * c1
    h00 = s * hb00 + theta * hm * c0 * c0
    h01 = s * hb01 + theta * hm * c0 * c1
    h11 = s * hb11 + theta * hm * c1 * c1
    return e, g0, g1, h00, h01, h11


@njit
def point_derivs_3d(a, b0, b1, b2, gam, d, c0, c1, c2, theta, v):
    """Value, gradient and Hessian (upper triangle, row-major) of ``E_theta`` at ``delta = 0``, 3D."""
    idd = 1.0 / d
    idd2 = idd * idd
    f = a / 3.0
    sf = math.sqrt(f)
    beta = f * sf * idd
    k = 2.0 / 3.0
    # grad f = k b, hess f = k gam I
    f0 = k * b0
    f1 = k * b1
    f2 = k * b2
    p1 = 1.5 * sf  # p f^(p-1)
    p2 = 0.75 / sf  # p (p-1) f^(p-2)
    gb0 = p1 * f0 * idd - beta * c0 * idd
    gb1 = p1 * f1 * idd - beta * c1 * idd
    gb2 = p1 * f2 * idd - beta * c2 * idd
    diag = p1 * k * gam * idd
    q = p2 * idd
    r = p1 * idd2
    u = 2.0 * beta * idd2
    hb00 = diag + q * f0 * f0 - r * 2.0 * f0 * c0 + u * c0 * c0
    hb01 = q * f0 * f1 - r * (f0 * c1 + c0 * f1) + u * c0 * c1
    hb02 = q * f0 * f2 - r * (f0 * c2 + c0 * f2) + u * c0 * c2
    hb11 = diag + q * f1 * f1 - r * 2.0 * f1 * c1 + u * c1 * c1
    hb12 = q * f1 * f2 - r * (f1 * c2 + c1 * f2) + u * c1 * c2
    hb22 = diag + q * f2 * f2 - r * 2.0 * f2 * c2 + u * c2 * c2
    mu = 0.5 * (v * idd + d / v)
    gm = 0.5 * (1.0 / v - v * idd2)
    hm = v * idd2 * idd
    s = 1.0 - theta
    e = s * beta + theta * mu
    g0 = s * gb0 + theta * gm * c0
    g1 = s * gb1 + theta * gm * c1
    g2 = s * gb2 + theta * gm * c2
    tm = theta * hm
    h00 = s * hb00 + tm * c0 * c0
    h01 = s * hb01 + tm * c0 * c1
    h02 = s * hb02 + tm * c0 * c2
    h11 = s * hb11 + tm * c1 * c1
    h12 = s * hb12 + tm * c1 * c2
    h22 = s * hb22 + tm * c2 * c2
    return e, g0, g1, g2, h00, h01, h02, h11, h12, h22
