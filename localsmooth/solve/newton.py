"""The node's step from its terms: Newton direction, feasibility cap, line search.

From the terms of a node's patch (:mod:`localsmooth.solve.terms`):

1. Newton direction ``p = -H^{-1} g`` (a diagonal shift if ``H`` is not positive
   definite, the gradient direction as the last resort);
2. exact feasibility cap ``t_max = min_{c_q.p<0} d_q / (-c_q.p)``, first trial step
   ``min(1, safety * t_max)`` (barrier form only; the penalised form used for
   untangling, ``eps > 0``, is finite everywhere and takes no cap);
3. Armijo backtracking on the exact patch energy (``tr`` quadratic and ``det``
   affine in ``delta``), accepted only if it strictly decreases.

A node whose line search fails does not move, so the global functional never
increases and no ``det S`` can become non-positive (barrier form).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .._jit import njit_inline, njit_leaf, njit_reduce
from ..metric.local import chi
from .terms import (
    ROW_A,
    ROW_B0,
    ROW_B1,
    ROW_B2,
    ROW_C0,
    ROW_C1,
    ROW_C2,
    ROW_CA3,
    ROW_CK,
    ROW_CL,
    ROW_D,
    ROW_EPS,
    ROW_GAM,
    ROW_N0,
    ROW_NB0,
    ROW_NB1,
    ROW_NG,
)

#: the line search's sufficient-decrease constant and its largest number of step halvings
ARMIJO = 1e-4
MAX_BACKTRACKS = 30

class SweepParams(NamedTuple):
    safety: float  # first trial step is at most safety * t_max
    armijo: float  # sufficient decrease constant
    max_backtracks: int
    eps: float  # 0: barrier form; > 0: penalised form with chi_eps (untangling)


def sweep_params(safety: float, eps: float = 0.0) -> SweepParams:
    """The line search's parameters: ``safety`` of the first trial step and the penalty
    parameter ``eps`` (0: barrier form)."""
    return SweepParams(float(safety), ARMIJO, MAX_BACKTRACKS, float(eps))


@njit_inline
def _point_value(buf, r, dim, p0, p1, p2, pp):
    """Numerator ``N`` of point ``r``'s energy at displacement ``p`` (``pp = |p|^2``)."""
    if dim == 2:
        return buf[ROW_N0, r] + (buf[ROW_NB0, r] * p0 + buf[ROW_NB1, r] * p1) + buf[ROW_NG, r] * pp
    tr = buf[ROW_A, r] + 2.0 * (buf[ROW_B0, r] * p0 + buf[ROW_B1, r] * p1 + buf[ROW_B2, r] * p2) + buf[ROW_GAM, r] * pp
    return buf[ROW_CA3, r] * tr * math.sqrt(tr) + buf[ROW_CK, r]


@njit_inline
def _point_cp(buf, r, dim, p0, p1, p2):
    """``c_q . p`` of point ``r``: ``det S_q(p) = d_q + c_q . p``."""
    cq = buf[ROW_C0, r] * p0 + buf[ROW_C1, r] * p1
    if dim == 3:
        cq += buf[ROW_C2, r] * p2
    return cq


@njit_inline
def patch_value(buf, m, dim, p0, p1, p2, eps):
    """Exact weighted patch energy at displacement ``(p0, p1[, p2])``; in the barrier
    form (``eps = 0``) ``inf`` if infeasible, in the penalised form (``eps > 0``) with
    each point's own penalty parameter (column ``ROW_EPS`` of ``buf``)."""
    total = 0.0
    pp = p0 * p0 + p1 * p1 + p2 * p2
    for r in range(m):
        d = buf[ROW_D, r] + _point_cp(buf, r, dim, p0, p1, p2)
        num = _point_value(buf, r, dim, p0, p1, p2, pp)
        if eps > 0.0:
            total += num / chi(d, buf[ROW_EPS, r]) + buf[ROW_CL, r] * d
            continue
        if not d > 0.0:
            return np.inf
        total += num / d + buf[ROW_CL, r] * d
    return total


@njit_inline
def first_step(buf, m, dim, p0, p1, p2, prm, eps):
    """First trial step along ``p``: ``min(1, safety * t_max)`` with the exact
    feasibility cap ``t_max = min_{c_q.p < 0} d_q / (-c_q.p)`` of the barrier form
    (``det S_q(t p) = d_q + t c_q.p``); 1 in the penalised form (``eps > 0``), which has
    no cap. ``eps`` is passed apart from ``prm`` (whose ``eps`` it is) so that a kernel
    compiled for the barrier form alone can pass the constant 0 and leave the penalised
    code out."""
    t = 1.0
    if eps > 0.0:
        return t
    for r in range(m):
        cq = _point_cp(buf, r, dim, p0, p1, p2)
        if buf[ROW_D, r] + t * cq <= (1.0 - prm.safety) * buf[ROW_D, r]:
            t = prm.safety * buf[ROW_D, r] / (-cq)
    return t


@njit_inline
def _full_step_sum(buf, m, dim, p0, p1, p2, keep):
    """``(n, E(p))``: the number ``n`` of points whose ``det S`` the step ``p`` takes to
    ``keep`` times its value or below (where the cap of :func:`first_step` binds), and
    the barrier form's patch energy at ``p``, meaningful where ``n = 0``."""
    total = 0.0
    n = 0
    pp = p0 * p0 + p1 * p1 + p2 * p2
    for r in range(m):
        d0 = buf[ROW_D, r]
        d = d0 + _point_cp(buf, r, dim, p0, p1, p2)
        n += d <= keep * d0
        total += _point_value(buf, r, dim, p0, p1, p2, pp) / d + buf[ROW_CL, r] * d
    return n, total


@njit_reduce
def full_step_value_3d(buf, m, p0, p1, p2, keep):
    """:func:`_full_step_sum` of a 3D patch, compiled with reassociation (a sum over
    the points, like :func:`patch_derivs_3d`)."""
    return _full_step_sum(buf, m, 3, p0, p1, p2, keep)


@njit_inline
def first_trial(buf, m, dim, p0, p1, p2, prm, eps):
    """``(t, E(t p))`` with ``t`` of :func:`first_step` and the patch energy there, in
    one pass over the points when the cap does not bind (``t = 1``, the common case):
    the energy at the full step is summed while ``t`` is found to be 1. Where the cap
    binds, and in the penalised form, the energy is left to the caller: NaN."""
    if eps > 0.0:
        return 1.0, np.nan
    keep = 1.0 - prm.safety
    if dim == 3:
        n_capped, total = full_step_value_3d(buf, m, p0, p1, p2, keep)
    else:  # few points per patch: summed in line, without a call
        n_capped, total = _full_step_sum(buf, m, 2, p0, p1, p2, keep)
    if n_capped == 0:
        return 1.0, total
    return first_step(buf, m, dim, p0, p1, p2, prm, 0.0), np.nan


@njit_inline
def backtrack(buf, m, dim, e0, gp, p0, p1, p2, prm, eps):
    """Armijo backtracking along ``p`` (``gp = g.p < 0``) on the patch in ``buf``, from
    the first trial of :func:`first_trial`, halving the step ``prm.max_backtracks`` times
    at most. Returns ``(accepted, t, E(t p))``; a step is accepted only if it strictly
    decreases the patch energy ``e0``. ``eps``: the penalty parameter (``prm.eps``, or the
    constant 0 in a kernel of the barrier form). The patch energy is evaluated in one
    place (:func:`patch_value` is inlined once: the kernels compile faster)."""
    t, et = first_trial(buf, m, dim, p0, p1, p2, prm, eps)
    for it in range(prm.max_backtracks):
        if it > 0 or et != et:  # not known yet (NaN)
            et = patch_value(buf, m, dim, t * p0, t * p1, t * p2, eps)
        if et < e0 and et <= e0 + prm.armijo * t * gp:
            return True, t, et
        t *= 0.5
    return False, t, et


@njit_inline
def line_search(i, x, buf, m, dim, e0, g0, g1, g2, p0, p1, p2, prm, eps):
    """Move node ``i`` along the Newton direction ``p`` by the step :func:`backtrack`
    accepts on its patch (``m`` points in ``buf``, energy ``e0``, gradient ``g``).
    Returns 1 if it moved, 0 if ``p`` is not a descent direction or no step was
    accepted."""
    gp = g0 * p0 + g1 * p1 + g2 * p2
    if not gp < 0.0:
        return 0
    ok, t, _ = backtrack(buf, m, dim, e0, gp, p0, p1, p2, prm, eps)
    if not ok:
        return 0
    x[i, 0] += t * p0
    x[i, 1] += t * p1
    if dim == 3:
        x[i, 2] += t * p2
    return 1


@njit_leaf
def newton_direction_2d(g0, g1, h00, h01, h11):
    """``p = -H^{-1} g`` for the symmetric 2x2 ``H``, with a growing diagonal shift if
    ``H`` is not positive definite (the scaled gradient direction as the last resort)."""
    tr = h00 + h11
    if not tr > 0.0:
        tr = 1.0
    p0 = -g0 / tr
    p1 = -g1 / tr
    shift = 0.0
    for _ in range(8):
        a = h00 + shift
        c = h11 + shift
        det = a * c - h01 * h01
        if a > 0.0 and det > 1e-14 * a * c:
            p0 = -(c * g0 - h01 * g1) / det
            p1 = -(a * g1 - h01 * g0) / det
            break
        shift = 1e-6 * tr if shift == 0.0 else 10.0 * shift
    return p0, p1


@njit_leaf
def newton_direction_3d(g0, g1, g2, h00, h01, h02, h11, h12, h22):
    """3D form of :func:`newton_direction_2d`: ``p = -adj(H + shift I) g / det``, the
    shifted matrix taken as positive definite where its leading minors are (Sylvester's
    criterion, with the same relative margins as a Cholesky factorisation: ``a > 0``,
    ``m2 > 1e-14 a d``, ``det > 1e-14 f m2`` for the diagonal ``a, d, f``), which needs
    no square root."""
    tr = h00 + h11 + h22
    if not tr > 0.0:
        tr = 1.0
    p0 = -g0 / tr
    p1 = -g1 / tr
    p2 = -g2 / tr
    shift = 0.0
    for _ in range(8):
        a = h00 + shift
        d = h11 + shift
        f = h22 + shift
        m2 = a * d - h01 * h01
        if a > 0.0 and m2 > 1e-14 * a * d:
            c00 = d * f - h12 * h12
            c01 = h02 * h12 - h01 * f
            c02 = h01 * h12 - h02 * d
            det = a * c00 + h01 * c01 + h02 * c02
            if det > 1e-14 * f * m2:
                c11 = a * f - h02 * h02
                c12 = h01 * h02 - a * h12
                r = -1.0 / det
                p0 = (c00 * g0 + c01 * g1 + c02 * g2) * r
                p1 = (c01 * g0 + c11 * g1 + c12 * g2) * r
                p2 = (c02 * g0 + c12 * g1 + m2 * g2) * r
                break
        shift = 1e-6 * tr if shift == 0.0 else 10.0 * shift
    return p0, p1, p2
