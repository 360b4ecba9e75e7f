r"""Coarse updates: one dof of a level moves its whole support at once.

A coarse move displaces the nodes ``k`` of a dof by ``w_k delta`` with one common
``delta`` and the level's fixed weights ``w_k`` (:mod:`.hierarchy`). In every cell it
touches, ``S`` changes by ``delta h^T`` with ``h = sum_k w_k h_k``, so ``det S`` stays
affine and ``tr(S^T S)`` quadratic in ``delta``: the same convex 2x2 / 3x3 problem as a
node move, with the same exact feasibility bound (docs/design.md section 7).

A coarse update (:func:`coarse_update`) scatters the dof's weights into a zeroed
per-thread row, gathers value, gradient and Hessian of the weighted energy of the
support's cells in ``delta`` (points with ``h = 0``, e.g. cells that translate
rigidly, do not change and are skipped) and takes the Newton direction. A support
of at most :data:`COARSE_BUFFER` points keeps their terms ``(a, b, gamma, d, c)``
and takes exactly the node update's line search (step capped by the feasibility
bound, Armijo backtracking). A larger one evaluates the exact energy change at the
trial steps ``1, 1/2, ..., 2^{1 - N_TRIALS}``, :data:`TRIAL_BATCH` of them per
further pass over the support (the next batch only if none was accepted), and takes
the largest that keeps every ``det S`` above ``(1 - safety)`` of its current value
and satisfies the Armijo condition; in a colour with few dofs such a dof is split
over parallel chunks of its nodes (:func:`wide_update`). A dof that finds no step
does not move. The penalised form of the untangling phase works the same way
without the feasibility bound. Every update returns its exact decrease of ``I_h``,
which the driver's level schedule uses.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import prange

from ..._jit import njit, njit_inline, njit_leaf, njit_parallel
from ...cells import MAX_Q, QUAD, TRIANGLE
from ...metric.evaluate import coef, jacobian_2d, jacobian_3d, quad_corner, quad_edges
from ...metric.local import (
    penalised_derivs_2d,
    penalised_derivs_3d,
    penalised_energy,
    weighted_derivs_2d,
    weighted_derivs_3d,
    weighted_energy,
)
from ..newton import backtrack, newton_direction_2d, newton_direction_3d
from ..terms import store_point, term_buffers

#: trial steps of a coarse move: 1, 1/2, ..., 2^(1 - N_TRIALS), evaluated in batches of
#: TRIAL_BATCH per pass over the support (the next batch only if none was accepted)
N_TRIALS = 12


TRIAL_BATCH = 4


#: points of a dof's support kept in the per-thread buffer (larger supports recompute); the
#: buffers are allocated untouched, so a mesh whose supports are smaller pays only for the
#: rows its supports fill
COARSE_BUFFER = 262144

# coarse families: the kernels of a cycle are compiled per family, the dimension a
# constant of each; triangles and quadrilaterals with one set of coefficients per type
# take their own compact paths
CF_TRIANGLE, CF_QUAD, CF_2D, CF_3D = range(4)
CF_NAMES = ("triangle", "quad", "2d", "3d")


# The helpers below take arrays, not the NamedTuples: reading an array out of a tuple
# inside a hot loop costs a reference count update each time. ``dense`` holds the
# weights of the dof being moved at its nodes and zero elsewhere.


@njit_leaf
def _first_in_support(dense, conn, c, kj):
    """True if vertex ``kj`` of cell ``c`` is its first vertex with a weight."""
    for k in range(kj):
        if dense[conn[c, k]] != 0.0:
            return False
    return True


@njit_leaf
def _cell_weights(dense, conn, c, nv, wk):
    """Weights at the vertices of cell ``c`` into ``wk``; False if all equal (the cell
    then translates rigidly and its energy does not change)."""
    first = dense[conn[c, 0]]
    wk[0] = first
    same = True
    for k in range(1, nv):
        w = dense[conn[c, k]]
        wk[k] = w
        if w != first:
            same = False
    return not same


@njit_leaf
def _point_h(htab, t, q, nv, wk):
    h0 = 0.0
    h1 = 0.0
    h2 = 0.0
    for k in range(nv):
        w = wk[k]
        if w != 0.0:
            h0 += w * htab[t, q, k, 0]
            h1 += w * htab[t, q, k, 1]
            h2 += w * htab[t, q, k, 2]
    return h0, h1, h2


@njit_leaf
def _point_terms(x, conn, c, t, q, qe, cols, wd, r, dim, h0, h1, h2):
    """``(a, b, gamma, d, c)`` of point ``q`` (row ``r = t * MAX_Q + q``) of cell ``c`` of
    type ``t`` for the direction ``h`` (module docstring); ``cols`` and ``wd`` are
    ``TABLES.q_cols`` and ``TABLES.q_winv``, ``qe`` the cell's
    :func:`metric.evaluate.quad_edges`."""
    if dim == 2:
        if t == QUAD:
            j00, j10, j01, j11 = quad_corner(qe, q <= 1, q == 0 or q == 3)
        else:
            j00, j10, j01, j11 = jacobian_2d(x, conn, c, cols, r)
        s00 = j00 * wd[r, 0] + j01 * wd[r, 3]
        s01 = j00 * wd[r, 1] + j01 * wd[r, 4]
        s10 = j10 * wd[r, 0] + j11 * wd[r, 3]
        s11 = j10 * wd[r, 1] + j11 * wd[r, 4]
        a = s00 * s00 + s01 * s01 + s10 * s10 + s11 * s11
        b0 = s00 * h0 + s01 * h1
        b1 = s10 * h0 + s11 * h1
        d = s00 * s11 - s01 * s10
        # cof(S) = [[s11, -s10], [-s01, s00]]
        c0 = s11 * h0 - s10 * h1
        c1 = -s01 * h0 + s00 * h1
        return a, b0, b1, 0.0, h0 * h0 + h1 * h1, d, c0, c1, 0.0
    j00, j10, j20, j01, j11, j21, j02, j12, j22 = jacobian_3d(x, conn, c, cols, r)
    s00 = j00 * wd[r, 0] + j01 * wd[r, 3] + j02 * wd[r, 6]
    s01 = j00 * wd[r, 1] + j01 * wd[r, 4] + j02 * wd[r, 7]
    s02 = j00 * wd[r, 2] + j01 * wd[r, 5] + j02 * wd[r, 8]
    s10 = j10 * wd[r, 0] + j11 * wd[r, 3] + j12 * wd[r, 6]
    s11 = j10 * wd[r, 1] + j11 * wd[r, 4] + j12 * wd[r, 7]
    s12 = j10 * wd[r, 2] + j11 * wd[r, 5] + j12 * wd[r, 8]
    s20 = j20 * wd[r, 0] + j21 * wd[r, 3] + j22 * wd[r, 6]
    s21 = j20 * wd[r, 1] + j21 * wd[r, 4] + j22 * wd[r, 7]
    s22 = j20 * wd[r, 2] + j21 * wd[r, 5] + j22 * wd[r, 8]
    a = (s00 * s00 + s01 * s01 + s02 * s02 + s10 * s10 + s11 * s11 + s12 * s12
         + s20 * s20 + s21 * s21 + s22 * s22)
    b0 = s00 * h0 + s01 * h1 + s02 * h2
    b1 = s10 * h0 + s11 * h1 + s12 * h2
    b2 = s20 * h0 + s21 * h1 + s22 * h2
    k00 = s11 * s22 - s12 * s21
    k01 = s12 * s20 - s10 * s22
    k02 = s10 * s21 - s11 * s20
    k10 = s02 * s21 - s01 * s22
    k11 = s00 * s22 - s02 * s20
    k12 = s01 * s20 - s00 * s21
    k20 = s01 * s12 - s02 * s11
    k21 = s02 * s10 - s00 * s12
    k22 = s00 * s11 - s01 * s10
    d = s00 * k00 + s01 * k01 + s02 * k02
    c0 = k00 * h0 + k01 * h1 + k02 * h2
    c1 = k10 * h0 + k11 * h1 + k12 * h2
    c2 = k20 * h0 + k21 * h1 + k22 * h2
    return a, b0, b1, b2, h0 * h0 + h1 * h1 + h2 * h2, d, c0, c1, c2


@njit_leaf
def _trial_point(acc, lo, s_min, t_lo, pen, safety, dim, ca, ck, cl, ep, a, d, bp, hp, cq):
    """One point's energy change at the :data:`TRIAL_BATCH` (= 4) trial steps
    ``t = t_lo 2^-s`` (``tr(S^T S) = a + 2 t bp + t^2 hp``, ``det S = d + t cq``) added to
    the sums ``acc``; returns ``(acc, s_min)`` with ``s_min`` raised past the steps at which
    ``det S`` falls below ``(1 - safety)`` of ``d`` (barrier form; infeasibility is
    monotone in the step, so those are the largest steps). Every step is evaluated
    without a branch on the point's data, into local sums (with a store into ``de`` per
    point a pass took about twice as long); the sums of the steps below the returned
    ``s_min`` hold no meaning and are never read. ``pen`` (the penalised form) is a
    constant at every call."""
    if pen:
        base = penalised_energy(a, d, dim, ca, ck, cl, ep)
    else:
        base = weighted_energy(a, d, dim, ca, ck, cl)
    lim = (1.0 - safety) * d
    e0, f0 = _step_energy(pen, dim, t_lo, a, d, bp, hp, cq, ca, ck, cl, ep, base, lim)
    e1, f1 = _step_energy(pen, dim, 0.5 * t_lo, a, d, bp, hp, cq, ca, ck, cl, ep, base, lim)
    e2, f2 = _step_energy(pen, dim, 0.25 * t_lo, a, d, bp, hp, cq, ca, ck, cl, ep, base, lim)
    e3, f3 = _step_energy(pen, dim, 0.125 * t_lo, a, d, bp, hp, cq, ca, ck, cl, ep, base, lim)
    k = 4 if f3 else (3 if f2 else (2 if f1 else (1 if f0 else 0)))
    return (acc[0] + e0, acc[1] + e1, acc[2] + e2, acc[3] + e3), max(s_min, lo + k)


@njit_inline
def _add_trials(de, acc):
    de[0] += acc[0]
    de[1] += acc[1]
    de[2] += acc[2]
    de[3] += acc[3]


@njit_leaf
def _step_energy(pen, dim, tt, a, d, bp, hp, cq, ca, ck, cl, ep, base, lim):
    """Energy change of a point at the step ``tt`` (:func:`_trial_point`), and whether
    the step is infeasible (barrier form)."""
    dt = d + tt * cq
    tr = a + tt * (2.0 * bp + tt * hp)
    if pen:
        return penalised_energy(tr, dt, dim, ca, ck, cl, ep) - base, False
    return weighted_energy(tr, dt, dim, ca, ck, cl) - base, dt < lim


@njit_leaf
def _triangle_point(dense, x, conn, c, k, wd):
    """The one point of triangle ``c``, reached from its vertex ``k``: ``(counted, a, b0,
    b1, gamma, d, c0, c1)``. Not counted (False) if a vertex before ``k`` has a weight
    (the cell is counted from its first vertex in the support) or if all three weights
    are equal (the cell translates rigidly); each weight is read once. ``h = W^-T dw``
    with ``dw`` the weight differences along the columns ``x1 - x0, x2 - x0``, and
    ``wd`` the triangle's row of ``TABLES.q_winv``. A compact form of
    :func:`_point_terms` for all-triangle meshes: with the general paths in the same
    loop the compiled coarse passes took about twice as long per point."""
    v0 = conn[c, 0]
    v1 = conn[c, 1]
    v2 = conn[c, 2]
    w0 = dense[v0]
    if k >= 1 and w0 != 0.0:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    w1 = dense[v1]
    if k == 2 and w1 != 0.0:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    dw0 = w1 - w0
    dw1 = dense[v2] - w0
    if dw0 == 0.0 and dw1 == 0.0:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    w00 = wd[0]
    w01 = wd[1]
    w10 = wd[3]
    w11 = wd[4]
    h0 = w00 * dw0 + w10 * dw1
    h1 = w01 * dw0 + w11 * dw1
    x0 = x[v0, 0]
    y0 = x[v0, 1]
    j00 = x[v1, 0] - x0
    j10 = x[v1, 1] - y0
    j01 = x[v2, 0] - x0
    j11 = x[v2, 1] - y0
    s00 = j00 * w00 + j01 * w10
    s01 = j00 * w01 + j01 * w11
    s10 = j10 * w00 + j11 * w10
    s11 = j10 * w01 + j11 * w11
    a = s00 * s00 + s01 * s01 + s10 * s10 + s11 * s11
    d = s00 * s11 - s01 * s10
    return (True, a, s00 * h0 + s01 * h1, s10 * h0 + s11 * h1, h0 * h0 + h1 * h1, d,
            s11 * h0 - s10 * h1, s00 * h1 - s01 * h0)


@njit_inline
def _gather_triangles(dense, x, topo, lev, cp, eps, wd, buf, store, e_lo, e_hi):
    """:func:`_gather` of an all-triangle mesh (``cp.one_type``), in the 2D layout
    ``(m, E, g0, g1, h00, h01, h11)``."""
    conn = topo.conn
    node_ptr = topo.node_ptr
    node_cell = topo.node_cell
    node_corner = topo.node_corner
    dof_node = lev.dof_node
    cpe = cp.es
    ca, ck, cl = coef(cp, 0, TRIANGLE)
    m = 0
    e0 = 0.0
    g0 = 0.0
    g1 = 0.0
    h00 = 0.0
    h01 = 0.0
    h11 = 0.0
    for e in range(e_lo, e_hi):
        j = dof_node[e]
        for r in range(node_ptr[j], node_ptr[j + 1]):
            c = node_cell[r]
            ok, pa, b0, b1, gam, d, c0, c1 = _triangle_point(dense, x, conn, c, node_corner[r], wd)
            if not ok:
                continue
            if not d > 0.0 and eps == 0.0:
                return -1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            ep = eps * cpe[c]
            if store:
                store_point(buf, m, 2, ca, ck, cl, pa, b0, b1, 0.0, gam, d, c0, c1, 0.0, ep)
            m += 1
            if eps > 0.0:
                pe, p0, p1, q00, q01, q11 = penalised_derivs_2d(pa, b0, b1, gam, d, c0, c1, ca, ck, cl, ep)
            else:
                pe, p0, p1, q00, q01, q11 = weighted_derivs_2d(pa, b0, b1, gam, d, c0, c1, ca, ck, cl)
            e0 += pe
            g0 += p0
            g1 += p1
            h00 += q00
            h01 += q01
            h11 += q11
    return m, e0, g0, g1, h00, h01, h11


@njit_inline
def _trials_triangles(dense, x, topo, lev, cp, prm, wd, de, lo, s_min, d0, d1, e_lo, e_hi):
    """:func:`_trials` of an all-triangle mesh (``cp.one_type``); the barrier and the
    penalised form each compile their own copy of the loop (``pen`` a constant)."""
    if prm.eps > 0.0:
        return _triangle_trials(dense, x, topo, lev, cp, prm, wd, de, lo, s_min, d0, d1, e_lo, e_hi, True)
    return _triangle_trials(dense, x, topo, lev, cp, prm, wd, de, lo, s_min, d0, d1, e_lo, e_hi, False)


@njit_inline
def _triangle_trials(dense, x, topo, lev, cp, prm, wd, de, lo, s_min, d0, d1, e_lo, e_hi, pen):
    conn = topo.conn
    node_ptr = topo.node_ptr
    node_cell = topo.node_cell
    node_corner = topo.node_corner
    dof_node = lev.dof_node
    cpe = cp.es
    ca, ck, cl = coef(cp, 0, TRIANGLE)
    pp = d0 * d0 + d1 * d1
    t_lo = 0.5 ** lo
    acc = (0.0, 0.0, 0.0, 0.0)
    for e in range(e_lo, e_hi):
        j = dof_node[e]
        for r in range(node_ptr[j], node_ptr[j + 1]):
            c = node_cell[r]
            ok, pa, b0, b1, gam, d, c0, c1 = _triangle_point(dense, x, conn, c, node_corner[r], wd)
            if not ok:
                continue
            acc, s_min = _trial_point(acc, lo, s_min, t_lo, pen, prm.safety, 2, ca, ck, cl,
                                      prm.eps * cpe[c] if pen else 0.0, pa, d,
                                      b0 * d0 + b1 * d1, gam * pp, c0 * d0 + c1 * d1)
    _add_trials(de, acc)
    return s_min


@njit_leaf
def _quad_weights(dense, conn, c, k):
    """Weight differences along the four edges of quadrilateral ``c`` (``w1 - w0, w2 - w1,
    w2 - w3, w3 - w0``, the order of :func:`metric.evaluate.quad_edges`), reached from its vertex
    ``k``; ``counted`` is False if a vertex before ``k`` has a weight (the cell is counted
    from its first vertex in the support) or all four weights are equal."""
    w0 = dense[conn[c, 0]]
    if k >= 1 and w0 != 0.0:
        return False, 0.0, 0.0, 0.0, 0.0
    w1 = dense[conn[c, 1]]
    if k >= 2 and w1 != 0.0:
        return False, 0.0, 0.0, 0.0, 0.0
    w2 = dense[conn[c, 2]]
    if k == 3 and w2 != 0.0:
        return False, 0.0, 0.0, 0.0, 0.0
    w3 = dense[conn[c, 3]]
    if w1 == w0 and w2 == w0 and w3 == w0:
        return False, 0.0, 0.0, 0.0, 0.0
    return True, w1 - w0, w2 - w1, w2 - w3, w3 - w0


@njit_leaf
def _quad_point(qe, dw, first, second):
    """``(a, b0, b1, gamma, d, c0, c1)`` of a quadrilateral corner (``first``, ``second`` as
    in :func:`metric.evaluate.quad_corner`; the reference square has ``W = I``, so ``S = J`` and
    ``h`` is the weight difference along each column's edge)."""
    j00, j10, j01, j11 = quad_corner(qe, first, second)
    h0 = dw[0] if first else dw[2]
    h1 = dw[3] if second else dw[1]
    return (j00 * j00 + j01 * j01 + j10 * j10 + j11 * j11, j00 * h0 + j01 * h1, j10 * h0 + j11 * h1,
            h0 * h0 + h1 * h1, j00 * j11 - j01 * j10, j11 * h0 - j10 * h1, j00 * h1 - j01 * h0)


@njit_inline
def _quad_gather_point(acc, m, buf, store, eps, ca, ck, cl, ep, qe, dw, first, second):
    """One corner's terms added to the gather sums ``acc = (ok, E, g0, g1, h00, h01, h11)``
    (stored in column ``m`` of ``buf`` with ``store``); returns ``(acc, m)``. A corner whose
    ``h`` is zero does not change; ``ok`` turns False at an invalid corner (barrier)."""
    pa, b0, b1, gam, d, c0, c1 = _quad_point(qe, dw, first, second)
    if gam == 0.0:
        return acc, m
    if not d > 0.0 and eps == 0.0:
        return (False, acc[1], acc[2], acc[3], acc[4], acc[5], acc[6]), m
    if store:
        store_point(buf, m, 2, ca, ck, cl, pa, b0, b1, 0.0, gam, d, c0, c1, 0.0, ep)
    if eps > 0.0:
        pe, p0, p1, q00, q01, q11 = penalised_derivs_2d(pa, b0, b1, gam, d, c0, c1, ca, ck, cl, ep)
    else:
        pe, p0, p1, q00, q01, q11 = weighted_derivs_2d(pa, b0, b1, gam, d, c0, c1, ca, ck, cl)
    return (acc[0], acc[1] + pe, acc[2] + p0, acc[3] + p1, acc[4] + q00, acc[5] + q01, acc[6] + q11), m + 1


@njit_inline
def _gather_quads(dense, x, topo, lev, cp, eps, buf, store, e_lo, e_hi):
    """:func:`_gather` of an all-quadrilateral mesh (``cp.one_type``), in the 2D layout
    ``(m, E, g0, g1, h00, h01, h11)``: the cell's edges and weight differences are read
    once and give its four corners, with no table lookups."""
    conn = topo.conn
    node_ptr = topo.node_ptr
    node_cell = topo.node_cell
    node_corner = topo.node_corner
    dof_node = lev.dof_node
    cpe = cp.es
    ca, ck, cl = coef(cp, 0, QUAD)
    m = 0
    acc = (True, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for e in range(e_lo, e_hi):
        j = dof_node[e]
        for r in range(node_ptr[j], node_ptr[j + 1]):
            c = node_cell[r]
            ok, dw0, dw1, dw2, dw3 = _quad_weights(dense, conn, c, node_corner[r])
            if not ok:
                continue
            dw = (dw0, dw1, dw2, dw3)
            qe = quad_edges(x, conn, c, QUAD)
            ep = eps * cpe[c]
            for q in range(4):
                acc, m = _quad_gather_point(acc, m, buf, store, eps, ca, ck, cl, ep, qe, dw, q <= 1, q == 0 or q == 3)
            if not acc[0]:
                return -1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    return m, acc[1], acc[2], acc[3], acc[4], acc[5], acc[6]


@njit_inline
def _trials_quads(dense, x, topo, lev, cp, prm, de, lo, s_min, d0, d1, e_lo, e_hi):
    """:func:`_trials` of an all-quadrilateral mesh (``cp.one_type``); the barrier and the
    penalised form each compile their own copy of the loop (``pen`` a constant)."""
    if prm.eps > 0.0:
        return _quad_trials(dense, x, topo, lev, cp, prm, de, lo, s_min, d0, d1, e_lo, e_hi, True)
    return _quad_trials(dense, x, topo, lev, cp, prm, de, lo, s_min, d0, d1, e_lo, e_hi, False)


@njit_leaf
def _quad_trial_point(acc, s_min, lo, t_lo, pen, safety, ca, ck, cl, ep, qe, dw, first, second, d0, d1, pp):
    pa, b0, b1, gam, d, c0, c1 = _quad_point(qe, dw, first, second)
    if gam == 0.0:
        return acc, s_min
    return _trial_point(acc, lo, s_min, t_lo, pen, safety, 2, ca, ck, cl, ep, pa, d, b0 * d0 + b1 * d1, gam * pp,
                        c0 * d0 + c1 * d1)


@njit_inline
def _quad_trials(dense, x, topo, lev, cp, prm, de, lo, s_min, d0, d1, e_lo, e_hi, pen):
    conn = topo.conn
    node_ptr = topo.node_ptr
    node_cell = topo.node_cell
    node_corner = topo.node_corner
    dof_node = lev.dof_node
    cpe = cp.es
    ca, ck, cl = coef(cp, 0, QUAD)
    safety = prm.safety
    pp = d0 * d0 + d1 * d1
    t_lo = 0.5 ** lo
    acc = (0.0, 0.0, 0.0, 0.0)
    for e in range(e_lo, e_hi):
        j = dof_node[e]
        for r in range(node_ptr[j], node_ptr[j + 1]):
            c = node_cell[r]
            ok, dw0, dw1, dw2, dw3 = _quad_weights(dense, conn, c, node_corner[r])
            if not ok:
                continue
            dw = (dw0, dw1, dw2, dw3)
            qe = quad_edges(x, conn, c, QUAD)
            ep = prm.eps * cpe[c] if pen else 0.0
            for q in range(4):
                acc, s_min = _quad_trial_point(acc, s_min, lo, t_lo, pen, safety, ca, ck, cl, ep, qe, dw, q <= 1,
                                               q == 0 or q == 3, d0, d1, pp)
    _add_trials(de, acc)
    return s_min


def _gather_kernel(cf: int):
    dim = 3 if cf == CF_3D else 2

    def gather(dense, x, topo, tab, lev, cp, eps, wk, buf, store, e_lo, e_hi):
        if cf == CF_TRIANGLE:  # (cp.one_type is TRIANGLE)
            m, e0, g0, g1, h00, h01, h11 = _gather_triangles(dense, x, topo, lev, cp, eps, tab.q_winv[TRIANGLE * MAX_Q],
                                                             buf, store, e_lo, e_hi)
            return m, e0, g0, g1, 0.0, h00, h01, 0.0, h11, 0.0, 0.0
        if cf == CF_QUAD:  # (cp.one_type is QUAD)
            m, e0, g0, g1, h00, h01, h11 = _gather_quads(dense, x, topo, lev, cp, eps, buf, store, e_lo, e_hi)
            return m, e0, g0, g1, 0.0, h00, h01, 0.0, h11, 0.0, 0.0
        conn = topo.conn
        ctype = topo.ctype
        node_ptr = topo.node_ptr
        node_cell = topo.node_cell
        node_corner = topo.node_corner
        n_verts = tab.n_verts
        n_q = tab.n_q
        htab = tab.h
        cols = tab.q_cols
        wd = tab.q_winv
        dof_node = lev.dof_node
        cpe = cp.es
        m = 0
        e0 = 0.0
        g0 = 0.0
        g1 = 0.0
        g2 = 0.0
        h00 = 0.0
        h01 = 0.0
        h02 = 0.0
        h11 = 0.0
        h12 = 0.0
        h22 = 0.0
        for e in range(e_lo, e_hi):
            j = dof_node[e]
            for r in range(node_ptr[j], node_ptr[j + 1]):
                c = node_cell[r]
                if not _first_in_support(dense, conn, c, node_corner[r]):
                    continue
                t = ctype[c]
                nv = n_verts[t]
                if not _cell_weights(dense, conn, c, nv, wk):
                    continue
                ca, ck, cl = coef(cp, c, t)
                ep = eps * cpe[c]
                qe = quad_edges(x, conn, c, t)
                for q in range(n_q[t]):
                    v0, v1, v2 = _point_h(htab, t, q, nv, wk)
                    if v0 == 0.0 and v1 == 0.0 and v2 == 0.0:
                        continue
                    pa, b0, b1, b2, gam, d, c0, c1, c2 = _point_terms(x, conn, c, t, q, qe, cols, wd, t * MAX_Q + q, dim,
                                                                      v0, v1, v2)
                    if not d > 0.0 and eps == 0.0:
                        return -1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
                    if store:
                        store_point(buf, m, dim, ca, ck, cl, pa, b0, b1, b2, gam, d, c0, c1, c2, ep)
                    m += 1
                    if dim == 2:
                        if eps > 0.0:
                            pe, p0, p1, q00, q01, q11 = penalised_derivs_2d(pa, b0, b1, gam, d, c0, c1, ca, ck, cl, ep)
                        else:
                            pe, p0, p1, q00, q01, q11 = weighted_derivs_2d(pa, b0, b1, gam, d, c0, c1, ca, ck, cl)
                        e0 += pe
                        g0 += p0
                        g1 += p1
                        h00 += q00
                        h01 += q01
                        h11 += q11
                    else:
                        if eps > 0.0:
                            pe, p0, p1, p2, q00, q01, q02, q11, q12, q22 = penalised_derivs_3d(
                                pa, b0, b1, b2, gam, d, c0, c1, c2, ca, ck, cl, ep)
                        else:
                            pe, p0, p1, p2, q00, q01, q02, q11, q12, q22 = weighted_derivs_3d(
                                pa, b0, b1, b2, gam, d, c0, c1, c2, ca, ck, cl)
                        e0 += pe
                        g0 += p0
                        g1 += p1
                        g2 += p2
                        h00 += q00
                        h01 += q01
                        h02 += q02
                        h11 += q11
                        h12 += q12
                        h22 += q22
        return m, e0, g0, g1, g2, h00, h01, h02, h11, h12, h22

    gather.__name__ = gather.__qualname__ = "gather_" + CF_NAMES[cf]
    gather.__doc__ = GATHER_DOC
    return njit(gather)


GATHER_DOC = """Value, gradient and Hessian in ``delta`` of the weighted energy of the cells
    reached from the nodes ``lev.dof_node[e_lo:e_hi]`` of one dof (weights in
    ``dense``; a cell is counted from its first vertex in the support) over the points that change
    (``h != 0``). Returns ``(m, E, g0, g1, g2, h00, h01, h02, h11, h12, h22)``; with
    ``store`` the points' terms go to the columns ``0 .. m-1`` of ``buf`` (the layout of
    :func:`localsmooth.solve.terms.node_terms_2d`). ``m = -1`` if a point is not
    valid in the barrier form."""


def _trials_kernel(cf: int):
    dim = 3 if cf == CF_3D else 2

    def trials(dense, x, topo, tab, lev, cp, prm, wk, de, lo, s_min, d0, d1, d2, e_lo, e_hi):
        if cf == CF_TRIANGLE:  # (cp.one_type is TRIANGLE)
            return _trials_triangles(dense, x, topo, lev, cp, prm, tab.q_winv[TRIANGLE * MAX_Q], de, lo, s_min, d0, d1,
                                     e_lo, e_hi)
        if cf == CF_QUAD:  # (cp.one_type is QUAD)
            return _trials_quads(dense, x, topo, lev, cp, prm, de, lo, s_min, d0, d1, e_lo, e_hi)
        conn = topo.conn
        ctype = topo.ctype
        node_ptr = topo.node_ptr
        node_cell = topo.node_cell
        node_corner = topo.node_corner
        n_verts = tab.n_verts
        n_q = tab.n_q
        htab = tab.h
        cols = tab.q_cols
        wd = tab.q_winv
        dof_node = lev.dof_node
        cpe = cp.es
        eps = prm.eps
        safety = prm.safety
        pp = d0 * d0 + d1 * d1 + d2 * d2
        t_lo = 0.5 ** lo
        acc = (0.0, 0.0, 0.0, 0.0)
        for e in range(e_lo, e_hi):
            j = dof_node[e]
            for r in range(node_ptr[j], node_ptr[j + 1]):
                c = node_cell[r]
                if not _first_in_support(dense, conn, c, node_corner[r]):
                    continue
                t = ctype[c]
                nv = n_verts[t]
                if not _cell_weights(dense, conn, c, nv, wk):
                    continue
                ca, ck, cl = coef(cp, c, t)
                ep = eps * cpe[c]
                qe = quad_edges(x, conn, c, t)
                for q in range(n_q[t]):
                    v0, v1, v2 = _point_h(htab, t, q, nv, wk)
                    if v0 == 0.0 and v1 == 0.0 and v2 == 0.0:
                        continue
                    pa, b0, b1, b2, gam, d, c0, c1, c2 = _point_terms(x, conn, c, t, q, qe, cols, wd, t * MAX_Q + q, dim,
                                                                      v0, v1, v2)
                    if eps > 0.0:
                        acc, s_min = _trial_point(acc, lo, s_min, t_lo, True, safety, dim, ca, ck, cl, ep, pa, d,
                                                  b0 * d0 + b1 * d1 + b2 * d2, gam * pp, c0 * d0 + c1 * d1 + c2 * d2)
                    else:
                        acc, s_min = _trial_point(acc, lo, s_min, t_lo, False, safety, dim, ca, ck, cl, ep, pa, d,
                                                  b0 * d0 + b1 * d1 + b2 * d2, gam * pp, c0 * d0 + c1 * d1 + c2 * d2)
        _add_trials(de, acc)
        return s_min

    trials.__name__ = trials.__qualname__ = "trials_" + CF_NAMES[cf]
    trials.__doc__ = TRIALS_DOC
    return njit(trials)


TRIALS_DOC = """Add to ``de[s]`` the exact energy change of the cells of ``e_lo:e_hi`` (as in
    :func:`_gather`) at the trial step ``2^-(lo + s)``, ``s < TRIAL_BATCH``, and return
    ``s_min`` raised past the infeasible steps (barrier form; :func:`_trial_point`).
    Only the entries of the steps from ``s_min`` on have a meaning."""


# per coarse family: the kernels below call them by name (a compiled function held in a
# closure would not be cached)
gather_triangle = _gather_kernel(CF_TRIANGLE)
gather_quad = _gather_kernel(CF_QUAD)
gather_2d = _gather_kernel(CF_2D)
gather_3d = _gather_kernel(CF_3D)
trials_triangle = _trials_kernel(CF_TRIANGLE)
trials_quad = _trials_kernel(CF_QUAD)
trials_2d = _trials_kernel(CF_2D)
trials_3d = _trials_kernel(CF_3D)


@njit_inline
def _gather_cf(cf, dense, x, topo, tab, lev, cp, eps, wk, buf, store, e_lo, e_hi):
    """The gather of coarse family ``cf`` (a constant of the caller)."""
    if cf == CF_TRIANGLE:
        return gather_triangle(dense, x, topo, tab, lev, cp, eps, wk, buf, store, e_lo, e_hi)
    if cf == CF_QUAD:
        return gather_quad(dense, x, topo, tab, lev, cp, eps, wk, buf, store, e_lo, e_hi)
    if cf == CF_2D:
        return gather_2d(dense, x, topo, tab, lev, cp, eps, wk, buf, store, e_lo, e_hi)
    return gather_3d(dense, x, topo, tab, lev, cp, eps, wk, buf, store, e_lo, e_hi)


@njit_inline
def _trials_cf(cf, dense, x, topo, tab, lev, cp, prm, wk, de, lo, s_min, d0, d1, d2, e_lo, e_hi):
    """The trial steps of coarse family ``cf`` (a constant of the caller)."""
    if cf == CF_TRIANGLE:
        return trials_triangle(dense, x, topo, tab, lev, cp, prm, wk, de, lo, s_min, d0, d1, d2, e_lo, e_hi)
    if cf == CF_QUAD:
        return trials_quad(dense, x, topo, tab, lev, cp, prm, wk, de, lo, s_min, d0, d1, d2, e_lo, e_hi)
    if cf == CF_2D:
        return trials_2d(dense, x, topo, tab, lev, cp, prm, wk, de, lo, s_min, d0, d1, d2, e_lo, e_hi)
    return trials_3d(dense, x, topo, tab, lev, cp, prm, wk, de, lo, s_min, d0, d1, d2, e_lo, e_hi)


def _cf_of(dim, cp) -> int:
    """The coarse family of a mesh of dimension ``dim`` with parameters ``cp``: the
    triangle and quadrilateral paths need one set of coefficients per type."""
    if dim == 3:
        return CF_3D
    return CF_TRIANGLE if cp.one_type == TRIANGLE else CF_QUAD if cp.one_type == QUAD else CF_2D


def _gather(dense, x, topo, tab, dim, lev, cp, eps, wk, buf, store, e_lo, e_hi):
    """:data:`GATHER_DOC`, by the compiled gather of the mesh's coarse family."""
    fn = (gather_triangle, gather_quad, gather_2d, gather_3d)[_cf_of(dim, cp)]
    return fn(dense, x, topo, tab, lev, cp, eps, wk, buf, store, e_lo, e_hi)


def _trials(dense, x, topo, tab, dim, lev, cp, prm, wk, de, lo, s_min, d0, d1, d2, e_lo, e_hi):
    """:data:`TRIALS_DOC`, by the compiled trials of the mesh's coarse family."""
    fn = (trials_triangle, trials_quad, trials_2d, trials_3d)[_cf_of(dim, cp)]
    return fn(dense, x, topo, tab, lev, cp, prm, wk, de, lo, s_min, d0, d1, d2, e_lo, e_hi)


@njit_inline
def _direction(dim, g0, g1, g2, h00, h01, h02, h11, h12, h22):
    if dim == 2:
        d0, d1 = newton_direction_2d(g0, g1, h00, h01, h11)
        return d0, d1, 0.0
    return newton_direction_3d(g0, g1, g2, h00, h01, h02, h11, h12, h22)


# a coarse move's line search and its update run once per dof, not per point: called, not
# inlined (they compile once, not once per call site and family)
@njit
def _line_search(buf, m, dim, e0, gp, d0, d1, d2, prm, eps):
    """:func:`localsmooth.solve.newton.backtrack` over the buffered terms of a support."""
    return backtrack(buf, m, dim, e0, gp, d0, d1, d2, prm, eps)



@njit
def _apply(a_dof, x, lev, dim, t, d0, d1, d2):
    dof_node = lev.dof_node
    dof_w = lev.dof_w
    for e in range(lev.dof_ptr[a_dof], lev.dof_ptr[a_dof + 1]):
        j = dof_node[e]
        w = dof_w[e] * t
        x[j, 0] += w * d0
        x[j, 1] += w * d1
        if dim == 3:
            x[j, 2] += w * d2


@njit_inline
def _update(cf, a_dof, x, topo, tab, dim, lev, cp, prm, wk, de, buf, dense):
    """:data:`COARSE_UPDATE_DOC` (of coarse family ``cf``, a constant of the caller)."""
    e_lo = lev.dof_ptr[a_dof]
    e_hi = lev.dof_ptr[a_dof + 1]
    dof_node = lev.dof_node
    dof_w = lev.dof_w
    for e in range(e_lo, e_hi):
        dense[dof_node[e]] = dof_w[e]
    gain = _move(cf, a_dof, x, topo, tab, dim, lev, cp, prm, wk, de, buf, dense, e_lo, e_hi)
    for e in range(e_lo, e_hi):
        dense[dof_node[e]] = 0.0
    return gain


def _coarse_update_kernel(cf: int):
    dim = 3 if cf == CF_3D else 2

    def coarse_update(a_dof, x, topo, tab, lev, cp, prm, wk, de, buf, dense):
        return _update(cf, a_dof, x, topo, tab, dim, lev, cp, prm, wk, de, buf, dense)

    coarse_update.__name__ = coarse_update.__qualname__ = "coarse_update_" + CF_NAMES[cf]
    coarse_update.__doc__ = COARSE_UPDATE_DOC
    return njit(coarse_update)


COARSE_UPDATE_DOC = """One damped Newton move of dof ``a_dof``; returns the decrease of the weighted
    energy (0 if it did not move, > 0 if it did). ``wk`` (at
    least ``MAX_V``), ``de`` (``TRIAL_BATCH``), ``buf`` (``N_TERMS`` x points) are
    scratch and ``dense`` (one value per node) is zero on entry and on return. A
    support with at most ``buf.shape[1]`` points keeps their terms in ``buf`` and
    takes the exact backtracking line search of a node move; a larger one evaluates
    batches of trial steps (module docstring)."""


@njit_inline
def _move(cf, a_dof, x, topo, tab, dim, lev, cp, prm, wk, de, buf, dense, e_lo, e_hi):
    store = lev.dof_points[a_dof] <= buf.shape[1]
    m, e0, g0, g1, g2, h00, h01, h02, h11, h12, h22 = _gather_cf(
        cf, dense, x, topo, tab, lev, cp, prm.eps, wk, buf, store, e_lo, e_hi)
    if m <= 0:
        return 0.0
    d0, d1, d2 = _direction(dim, g0, g1, g2, h00, h01, h02, h11, h12, h22)
    gp = g0 * d0 + g1 * d1 + g2 * d2
    if not gp < 0.0:
        return 0.0
    if store:
        ok, t, et = _line_search(buf, m, dim, e0, gp, d0, d1, d2, prm, prm.eps)
        if not ok:
            return 0.0
        _apply(a_dof, x, lev, dim, t, d0, d1, d2)
        return e0 - et
    n_tr = de.shape[0]
    s_min = np.int64(0)  # not the literal 0: the trial kernels would compile a second time for it
    for lo in range(0, N_TRIALS, n_tr):
        if s_min >= lo + n_tr:
            continue
        for s in range(n_tr):
            de[s] = 0.0
        s_min = _trials_cf(cf, dense, x, topo, tab, lev, cp, prm, wk, de, lo, s_min, d0, d1, d2, e_lo, e_hi)
        tt = 0.5 ** lo
        for s in range(n_tr):
            if lo + s >= s_min and de[s] < 0.0 and de[s] <= prm.armijo * tt * gp:
                _apply(a_dof, x, lev, dim, tt, d0, d1, d2)
                return -de[s]
            tt *= 0.5
    return 0.0


def _wide_update_kernel(cf: int):
    dim = 3 if cf == CF_3D else 2

    def wide_update(a_dof, x, topo, tab, lev, cp, prm, wk, de, part, dense):
        n_chunks = part.shape[0]
        e_lo = lev.dof_ptr[a_dof]
        count = lev.dof_ptr[a_dof + 1] - e_lo
        dof_node = lev.dof_node
        dof_w = lev.dof_w
        for e in range(e_lo, e_lo + count):
            dense[dof_node[e]] = dof_w[e]
        for ch in prange(n_chunks):
            m, e0, g0, g1, g2, h00, h01, h02, h11, h12, h22 = _gather_cf(
                cf, dense, x, topo, tab, lev, cp, prm.eps, wk[ch], part[ch:ch + 1], False,
                e_lo + (count * ch) // n_chunks, e_lo + (count * (ch + 1)) // n_chunks)
            part[ch, 0] = m
            part[ch, 1] = e0
            part[ch, 2] = g0
            part[ch, 3] = g1
            part[ch, 4] = g2
            part[ch, 5] = h00
            part[ch, 6] = h01
            part[ch, 7] = h02
            part[ch, 8] = h11
            part[ch, 9] = h12
            part[ch, 10] = h22
        moved = _wide_line_search(cf, a_dof, x, topo, tab, dim, lev, cp, prm, wk, de, part, dense, e_lo, count)
        for e in range(e_lo, e_lo + count):
            dense[dof_node[e]] = 0.0
        return moved

    wide_update.__name__ = wide_update.__qualname__ = "wide_update_" + CF_NAMES[cf]
    wide_update.__doc__ = WIDE_UPDATE_DOC
    return njit_parallel(wide_update)


WIDE_UPDATE_DOC = """:func:`coarse_update` of one dof with its nodes split into ``part.shape[0]``
    fixed chunks processed in parallel (for colours with fewer dofs than chunks and a
    support too large for the buffer). The chunks' partial sums are combined in
    chunk order, so the result does not depend on the number of threads. ``dense``
    is one row of zeros per node, shared by the chunks."""


@njit_inline
def _wide_line_search(cf, a_dof, x, topo, tab, dim, lev, cp, prm, wk, de, part, dense, e_lo, count):
    n_chunks = part.shape[0]
    tot = np.zeros(11)
    for ch in range(n_chunks):
        if part[ch, 0] < 0.0:
            return 0.0
        for k in range(11):
            tot[k] += part[ch, k]
    if tot[0] <= 0.0:
        return 0.0
    g0, g1, g2 = tot[2], tot[3], tot[4]
    d0, d1, d2 = _direction(dim, g0, g1, g2, tot[5], tot[6], tot[7], tot[8], tot[9], tot[10])
    gp = g0 * d0 + g1 * d1 + g2 * d2
    if not gp < 0.0:
        return 0.0
    n_tr = de.shape[1]
    s_min = np.int64(0)  # not the literal 0: the trial kernels would compile a second time for it
    for lo in range(0, N_TRIALS, n_tr):
        if s_min >= lo + n_tr:
            continue
        for ch in prange(n_chunks):
            for s in range(n_tr):
                de[ch, s] = 0.0
            part[ch, 0] = _trials_cf(cf, dense, x, topo, tab, lev, cp, prm, wk[ch], de[ch], lo, s_min, d0, d1, d2,
                                     e_lo + (count * ch) // n_chunks, e_lo + (count * (ch + 1)) // n_chunks)
        for ch in range(n_chunks):
            s_min = max(s_min, int(part[ch, 0]))
        tt = 0.5 ** lo
        for s in range(n_tr):
            acc = 0.0
            for ch in range(n_chunks):
                acc += de[ch, s]
            if lo + s >= s_min and acc < 0.0 and acc <= prm.armijo * tt * gp:
                _apply(a_dof, x, lev, dim, tt, d0, d1, d2)
                return -acc
            tt *= 0.5
    return 0.0


coarse_update_triangle = _coarse_update_kernel(CF_TRIANGLE)
coarse_update_quad = _coarse_update_kernel(CF_QUAD)
coarse_update_2d = _coarse_update_kernel(CF_2D)
coarse_update_3d = _coarse_update_kernel(CF_3D)


def coarse_update(a_dof, x, topo, tab, dim, lev, cp, prm, wk, de, buf, dense):
    """:data:`COARSE_UPDATE_DOC`, by the compiled move of the mesh's coarse family."""
    fn = (coarse_update_triangle, coarse_update_quad, coarse_update_2d, coarse_update_3d)[_cf_of(dim, cp)]
    return fn(a_dof, x, topo, tab, lev, cp, prm, wk, de, buf, dense)


def _colour_update_kernel(cf: int):
    dim = 3 if cf == CF_3D else 2

    def colour_update(x, topo, tab, lev, cp, prm, wk, de, scratch, dense, gain, start, count):
        n_chunks = wk.shape[0]
        cap = scratch.shape[2]
        block_ptr = lev.block_ptr
        dofs = lev.dofs
        # with fewer blocks than chunks, a chunk holds one block or none, spread evenly over
        # the chunks (and so over the threads), and the wide dofs have moved already
        few = count < n_chunks
        for ch in prange(n_chunks):
            lo = start + (count * ch) // n_chunks
            hi = start + (count * (ch + 1)) // n_chunks
            tid = numba.get_thread_id()
            row = dense[tid]
            for jj in range(block_ptr[lo], block_ptr[hi]):
                a = dofs[jj]
                if few and lev.dof_points[a] > cap:
                    continue
                g = _update(cf, a, x, topo, tab, dim, lev, cp, prm, wk[ch], de[ch], scratch[tid], row)
                if g > 0.0:
                    gain[ch, 0] += g
                    gain[ch, 1] += 1.0

    colour_update.__name__ = colour_update.__qualname__ = "colour_update_" + CF_NAMES[cf]
    colour_update.__doc__ = COLOUR_UPDATE_DOC
    return njit_parallel(colour_update)


COLOUR_UPDATE_DOC = """Moves of the dofs of the blocks ``start:start + count`` (one colour): the blocks in
    parallel over ``wk.shape[0]`` fixed chunks, the dofs of a block one after another,
    adding each chunk's energy decrease and number of moved dofs to ``gain[chunk]``;
    with ``count`` below the number of chunks, at most one block per chunk, spread
    evenly over the chunks, skipping dofs whose support does not fit the buffer (see
    :func:`coarse_sweep`). ``dense`` has one zero
    row per thread, ``scratch`` one buffer per thread."""

# the parallel kernels of each coarse family (called from Python by coarse_sweep)
WIDE_UPDATE = tuple(_wide_update_kernel(cf) for cf in range(len(CF_NAMES)))
COLOUR_UPDATE = tuple(_colour_update_kernel(cf) for cf in range(len(CF_NAMES)))


def coarse_sweep(x, topo, tab, dim, lev, cp, prm, wk, de, scratch, dense, gain, part) -> tuple:
    """One sweep over the dofs of ``lev``, colour by colour; returns ``(decrease of
    I_h, dofs moved)``. The blocks of a colour run in parallel, split into
    ``wk.shape[0]`` fixed chunks, and the dofs of a block one after another (in
    ascending order: neighbouring aggregates, whose supports overlap, so that a block's
    cells stay in the caches). In a colour with fewer blocks than chunks, the dofs
    whose support does not fit the buffer (``scratch`` is ``(threads, N_TERMS,
    points)``: a buffer serves one update at a time) run first, one after another,
    each over parallel chunks of its nodes (:func:`wide_update`, with ``part``
    ``(chunks, 11)``). Either way the result does not depend on the number of threads
    (the decreases are summed per chunk and then in chunk order). ``dense`` is
    ``(threads, nodes)`` of zeros (:func:`dense_scratch`), ``gain`` ``(chunks, 2)``
    scratch; :func:`coarse_scratch` makes them all."""
    n_chunks = wk.shape[0]
    cf = _cf_of(dim, cp)
    wide_update, colour_update = WIDE_UPDATE[cf], COLOUR_UPDATE[cf]
    gain[:] = 0.0
    for col in range(lev.colour_ptr.size - 1):
        start = int(lev.colour_ptr[col])
        count = int(lev.colour_ptr[col + 1]) - start
        if count < n_chunks:
            for a in lev.dofs[lev.block_ptr[start]:lev.block_ptr[start + count]]:
                if lev.dof_points[a] > scratch.shape[2]:
                    g = wide_update(int(a), x, topo, tab, lev, cp, prm, wk, de, part, dense[0])
                    if g > 0.0:
                        gain[0, 0] += g
                        gain[0, 1] += 1.0
        colour_update(x, topo, tab, lev, cp, prm, wk, de, scratch, dense, gain, start, count)
    return float(gain[:, 0].sum()), int(gain[:, 1].sum())


def dense_scratch(n_nodes: int) -> np.ndarray:
    """Zeroed per-thread weight rows for :func:`coarse_sweep`."""
    return np.zeros((numba.config.NUMBA_NUM_THREADS, n_nodes))


def coarse_scratch(n_chunks: int, n_nodes: int, rows: int, buffer: int | None = None) -> tuple:
    """``(wk, de, scratch, dense, gain, part)`` for :func:`coarse_sweep` with ``n_chunks``
    chunks on a mesh of ``n_nodes`` nodes whose largest support has ``rows`` points:
    per-thread buffers of ``min(rows, buffer)`` points (``buffer`` defaults to
    :data:`COARSE_BUFFER`; allocated untouched, so only the rows that supports fill
    are paid for)."""
    rows = max(1, min(int(rows), COARSE_BUFFER if buffer is None else int(buffer)))
    k = numba.config.NUMBA_NUM_THREADS
    return (np.empty((n_chunks, 8)), np.empty((n_chunks, TRIAL_BATCH)), term_buffers(rows, k),
            dense_scratch(n_nodes), np.zeros((n_chunks, 2)), np.empty((n_chunks, 11)))
