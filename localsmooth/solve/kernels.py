"""Numba kernels: mesh evaluation, the Gauss-Seidel sweep and the Laplacian floor.

Kernels take plain arrays (grouped in NamedTuples), never raise, and return
counts. A sweep visits the colours one after another; the nodes of one colour share
no cell, so their updates are independent and run in parallel (``prange`` over
fixed chunks of the colour). Each node's update reads only nodes of other colours,
so the result does not depend on the number of threads.

Per node (DESIGN.md section 2):

1. gather the terms ``(a, b, gamma, d0, c)`` of every quadrature point of its patch
   that involves it (:func:`node_terms_2d`, :func:`node_terms_3d`; the hexahedron's
   corner rule from the seven vertices around the node, :func:`hex_corner_points`, and
   for a node in eight hexahedra, the usual interior node, eight cells at a time in
   vector instructions, :func:`node_terms_hex8`);
2. sum value, gradient and Hessian of the weighted patch energy at ``delta = 0`` (in
   3D in a second pass over the stored terms, :func:`patch_derivs_3d`);
3. Newton direction ``p = -H^{-1} g`` (Cholesky; a diagonal shift if ``H`` is not
   positive definite, the gradient direction as the last resort);
4. exact feasibility cap ``t_max = min_{c_q.p<0} d_q / (-c_q.p)``, first trial step
   ``min(1, safety * t_max)`` (barrier form only; the penalised form used for
   untangling, ``eps > 0``, is finite everywhere and takes no cap);
5. Armijo backtracking on the exact patch energy (``tr`` quadratic and ``det``
   affine in ``delta``), accepted only if it strictly decreases.

A node whose line search fails does not move, so the global functional never
increases and no ``det S`` can become non-positive (barrier form).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import prange

from .._jit import njit_inline, njit_parallel, njit_reduce
from ..metric.cells import HEX, HEX_BOUND, QUAD, TETRA, TRIANGLE
from ..metric.local import (
    THIRD_15,
    chi,
    energy_from_distortion,
    penalised_derivs_2d,
    penalised_derivs_3d,
    penalised_energy,
    point_distortion,
    weighted_derivs_2d,
    weighted_derivs_3d,
)

# rows of the per-point term buffer (store_point, patch_value; one column per point, so
# that a sum over the points reads each term contiguously): det S = D + C.delta, the
# dilation coefficient, the penalty parameter, then the numerator of the point's energy,
# ``sigma E = N(delta) / det S + CL det S`` (``det S`` replaced by ``chi`` in the
# penalised form): in 2D ``N = N0 + NB.delta + NG |delta|^2`` (the shape term
# ``ca tr / 2`` is linear in ``tr``), in 3D ``N = CA3 tr^(3/2) + CK`` with
# ``tr = A + 2 B.delta + GAM |delta|^2``, and the shape coefficient ``CA`` itself.
_D, _C0, _C1, _C2, _CL, _EPS = range(6)
_N0, _NB0, _NB1, _NG = range(6, 10)
_A, _B0, _B1, _B2, _GAM, _CA3, _CK, _CA = range(6, 14)
N_TERMS = 14


# the hexahedron corner rule's vector path (node_terms_hex8): a node with HEX_LANES
# hexahedra has its cells' vertices copied to a staging block of HEX_LANES columns
# (_STAGE_ROWS rows: the six vertices other than the node that its four corner points
# use, then per cell the corner sign and the coefficients), from which its 4 * HEX_LANES
# corner points are computed in one loop over the cells, into a term block with the
# fixed row length HEX_COLS. Both blocks lie in the flat memory of one term buffer
# (term_buffers makes every buffer large enough): at fixed offsets from one base,
# the compiler can prove the loads and stores of the computation independent and use
# vector instructions.
HEX_LANES = 8
_S_SG, _S_CA, _S_CK, _S_CL, _S_EP = range(18, 23)
_STAGE_ROWS = 23
HEX_COLS = 4 * HEX_LANES
_HEX_TERMS = _STAGE_ROWS * HEX_LANES  # flat offset of the term block
HEX_SCRATCH = _HEX_TERMS + N_TERMS * HEX_COLS


def term_buffers(points: int, copies: int | None = None) -> np.ndarray:
    """Uninitialised term buffer for patches of up to ``points`` points,
    ``(N_TERMS, points)``, or ``copies`` of them (one per chunk or thread),
    ``(copies, N_TERMS, points)``. At least ``HEX_SCRATCH / N_TERMS`` columns, so that
    the flat memory of every buffer holds the hexahedron vector path's blocks
    (:func:`hex8_view`)."""
    points = max(int(points), -(-HEX_SCRATCH // N_TERMS))
    shape = (N_TERMS, points) if copies is None else (copies, N_TERMS, points)
    return np.empty(shape)


class Topology(NamedTuple):
    """Connectivity and node-to-cell adjacency (CSR), as plain arrays."""

    conn: np.ndarray  # (n_cells, max_v) int64, internal orientation
    ctype: np.ndarray  # (n_cells,) int64 cell codes
    node_ptr: np.ndarray  # (n_nodes + 1,) int64
    node_cell: np.ndarray  # (nnz,) int64 cell of each (node, cell) incidence
    node_corner: np.ndarray  # (nnz,) int64 local vertex of the node in that cell


class CellParams(NamedTuple):
    """Per-cell metric parameters: ``theta``, ``v`` and the coefficients of the
    weighted point energy ``sigma E = ca beta + ck / det S + cl det S``.

    ``ca, ck, cl`` are indexed by cell if ``by_cell``, else by cell type code (every
    cell of a type has the same coefficients: one ``theta`` and one ``v`` for the
    whole mesh, the default); read them with :func:`coef`."""

    theta: np.ndarray  # (n_cells,) weight of the dilation term
    v: np.ndarray  # (n_cells,) target size
    ca: np.ndarray  # sigma (1 - theta)
    ck: np.ndarray  # sigma theta v / 2
    cl: np.ndarray  # sigma theta / (2 v)
    es: np.ndarray  # (n_cells,) scale of the untangling penalty in the cell: its eps is ``es * eps``
    by_cell: bool  # ca, ck, cl per cell (True) or per cell type code (False)
    one_type: int  # the type code of every cell if the coefficients are per type, else -1


def cell_params(theta, v, sigma, es=None, ctype=None) -> CellParams:
    """Per-cell parameters from ``theta``, ``v`` and the point weight ``sigma`` of each
    cell; ``es`` (default 1) scales the penalty parameter per cell (the driver uses
    ``v / mean(v)``, so that the penalty has the same meaning relative to every cell's
    own target size).

    Given the cell types ``ctype``, and if ``theta`` and ``v`` are the same in every
    cell, the coefficients are stored once per type (``by_cell`` false), which the
    sweep then reads without a per-cell load; the values are the same."""
    theta = np.ascontiguousarray(theta, dtype=np.float64)
    v = np.ascontiguousarray(v, dtype=np.float64)
    shape = np.broadcast_shapes(theta.shape, v.shape, np.shape(sigma))
    es = np.array(np.broadcast_to(1.0 if es is None else es, shape), dtype=np.float64)  # writable copy
    by_cell = not (
        ctype is not None and shape[0] > 0
        and np.all(theta == theta.flat[0]) and np.all(v == v.flat[0])
    )
    if not by_cell:
        ctype = np.asarray(ctype)
        rows = np.zeros(int(ctype.max()) + 1)
        rows[ctype] = np.broadcast_to(sigma, shape)
        theta_r = theta.flat[0]
        v_r = v.flat[0]
    else:
        rows = np.broadcast_to(sigma, shape)
        theta_r = theta
        v_r = v
    # the three coefficients a kernel reads per cell share one row (one cache line). At
    # least two rows, so that the column views are never flagged contiguous: numba would
    # then type them differently and compile every kernel twice.
    k = np.zeros((max(2, rows.shape[0]), 3))
    n = rows.shape[0]
    k[:n, 0] = rows * (1.0 - theta_r)
    k[:n, 1] = 0.5 * rows * theta_r * v_r
    k[:n, 2] = 0.5 * rows * theta_r / v_r
    one = -1 if by_cell or np.any(ctype != ctype.flat[0]) else int(ctype.flat[0])
    return CellParams(theta, v, k[:, 0], k[:, 1], k[:, 2], es, by_cell, one)


@njit_inline
def coef(cp, c, t):
    """``(ca, ck, cl)`` of cell ``c`` of type ``t`` (see :class:`CellParams`)."""
    r = c if cp.by_cell else t
    return cp.ca[r], cp.ck[r], cp.cl[r]


@njit_inline
def mesh_coef(cp):
    """``(ca, ck, cl)`` of every cell if they are the same everywhere
    (``cp.one_type >= 0``), zeros otherwise: loaded once per node update, where a
    kernel would otherwise load them per cell (numba cannot hoist those loads past the
    buffer's stores)."""
    if cp.one_type < 0:
        return 0.0, 0.0, 0.0
    return coef(cp, 0, cp.one_type)


class SweepParams(NamedTuple):
    safety: float  # first trial step is at most safety * t_max
    armijo: float  # sufficient decrease constant
    max_backtracks: int
    eps: float  # 0: barrier form; > 0: penalised form with chi_eps (untangling)


# ----------------------------------------------------------------------------
# matrices S of one quadrature point


@njit_inline
def _j_2d(x, conn, c, cols, r):
    """Physical columns ``J = [x[head_j] - x[tail_j]]`` of cell ``c`` for the point
    described by row ``r`` of ``cols`` (head, tail, head, tail local vertices)."""
    a0 = conn[c, cols[r, 0]]
    z0 = conn[c, cols[r, 1]]
    a1 = conn[c, cols[r, 2]]
    z1 = conn[c, cols[r, 3]]
    return x[a0, 0] - x[z0, 0], x[a0, 1] - x[z0, 1], x[a1, 0] - x[z1, 0], x[a1, 1] - x[z1, 1]


@njit_inline
def _j_3d(x, conn, c, cols, r):
    """3D form of :func:`_j_2d`: ``(j00, j10, j20, j01, j11, j21, j02, j12, j22)``."""
    a0 = conn[c, cols[r, 0]]
    z0 = conn[c, cols[r, 1]]
    a1 = conn[c, cols[r, 2]]
    z1 = conn[c, cols[r, 3]]
    a2 = conn[c, cols[r, 4]]
    z2 = conn[c, cols[r, 5]]
    return (
        x[a0, 0] - x[z0, 0], x[a0, 1] - x[z0, 1], x[a0, 2] - x[z0, 2],
        x[a1, 0] - x[z1, 0], x[a1, 1] - x[z1, 1], x[a1, 2] - x[z1, 2],
        x[a2, 0] - x[z2, 0], x[a2, 1] - x[z2, 1], x[a2, 2] - x[z2, 2],
    )


@njit_inline
def _j_triangle(x, conn, c):
    """:func:`_j_2d` of a triangle, whose one point has the columns ``(x1 - x0, x2 - x0)``
    (no column table; ``test_column_layout_the_node_kernels_gather_directly``)."""
    v0 = conn[c, 0]
    v1 = conn[c, 1]
    v2 = conn[c, 2]
    x0 = x[v0, 0]
    y0 = x[v0, 1]
    return x[v1, 0] - x0, x[v1, 1] - y0, x[v2, 0] - x0, x[v2, 1] - y0


@njit_inline
def _j_tetra(x, conn, c):
    """:func:`_j_3d` of a tetrahedron: columns ``(x1 - x0, x2 - x0, x3 - x0)``."""
    v0 = conn[c, 0]
    v1 = conn[c, 1]
    v2 = conn[c, 2]
    v3 = conn[c, 3]
    x0 = x[v0, 0]
    y0 = x[v0, 1]
    z0 = x[v0, 2]
    return (
        x[v1, 0] - x0, x[v1, 1] - y0, x[v1, 2] - z0,
        x[v2, 0] - x0, x[v2, 1] - y0, x[v2, 2] - z0,
        x[v3, 0] - x0, x[v3, 1] - y0, x[v3, 2] - z0,
    )


@njit_inline
def quad_edges(x, conn, c, t):
    """The four edges of cell ``c`` if it is a quadrilateral (type ``t``), zeros for any
    other type: ``x1 - x0, x2 - x1, x2 - x3, x3 - x0`` (x and y of each). Formed once per
    cell, they give every corner's columns (:func:`quad_corner`)."""
    if t != QUAD:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    v0 = conn[c, 0]
    v1 = conn[c, 1]
    v2 = conn[c, 2]
    v3 = conn[c, 3]
    x0 = x[v0, 0]
    y0 = x[v0, 1]
    x1 = x[v1, 0]
    y1 = x[v1, 1]
    x2 = x[v2, 0]
    y2 = x[v2, 1]
    x3 = x[v3, 0]
    y3 = x[v3, 1]
    return x1 - x0, y1 - y0, x2 - x1, y2 - y1, x2 - x3, y2 - y3, x3 - x0, y3 - y0


@njit_inline
def quad_corner(qe, first, second):
    """Columns ``(j00, j10, j01, j11)`` of a quadrilateral corner from the edges ``qe`` of
    :func:`quad_edges`: the first column is ``x1 - x0`` (``first``) or ``x2 - x3``, the
    second ``x3 - x0`` (``second``) or ``x2 - x1``. Corners 0 .. 3 are (first, second),
    (first, not second), (not first, not second), (not first, second)
    (``test_column_layout_the_node_kernels_gather_directly``)."""
    if first:
        j00 = qe[0]
        j10 = qe[1]
    else:
        j00 = qe[4]
        j10 = qe[5]
    if second:
        j01 = qe[6]
        j11 = qe[7]
    else:
        j01 = qe[2]
        j11 = qe[3]
    return j00, j10, j01, j11


@njit_inline
def _s_2d(x, conn, c, tab, r):
    """``S = J W^{-1}`` of cell ``c`` at point row ``r = type * MAX_Q + q``."""
    j00, j10, j01, j11 = _j_2d(x, conn, c, tab.q_cols, r)
    wd = tab.q_winv
    w00 = wd[r, 0]
    w01 = wd[r, 1]
    w10 = wd[r, 3]
    w11 = wd[r, 4]
    return j00 * w00 + j01 * w10, j00 * w01 + j01 * w11, j10 * w00 + j11 * w10, j10 * w01 + j11 * w11


@njit_inline
def _s_3d(x, conn, c, tab, r):
    """3D form of :func:`_s_2d`."""
    j00, j10, j20, j01, j11, j21, j02, j12, j22 = _j_3d(x, conn, c, tab.q_cols, r)
    wd = tab.q_winv
    w00 = wd[r, 0]
    w01 = wd[r, 1]
    w02 = wd[r, 2]
    w10 = wd[r, 3]
    w11 = wd[r, 4]
    w12 = wd[r, 5]
    w20 = wd[r, 6]
    w21 = wd[r, 7]
    w22 = wd[r, 8]
    return (
        j00 * w00 + j01 * w10 + j02 * w20,
        j00 * w01 + j01 * w11 + j02 * w21,
        j00 * w02 + j01 * w12 + j02 * w22,
        j10 * w00 + j11 * w10 + j12 * w20,
        j10 * w01 + j11 * w11 + j12 * w21,
        j10 * w02 + j11 * w12 + j12 * w22,
        j20 * w00 + j21 * w10 + j22 * w20,
        j20 * w01 + j21 * w11 + j22 * w21,
        j20 * w02 + j21 * w12 + j22 * w22,
    )


@njit_inline
def _point_tr_det(x, conn, c, r, tab, dim):
    if dim == 2:
        s00, s01, s10, s11 = _s_2d(x, conn, c, tab, r)
        tr = s00 * s00 + s01 * s01 + s10 * s10 + s11 * s11
        d = s00 * s11 - s01 * s10
    else:
        s00, s01, s02, s10, s11, s12, s20, s21, s22 = _s_3d(x, conn, c, tab, r)
        tr = (
            s00 * s00 + s01 * s01 + s02 * s02 + s10 * s10 + s11 * s11
            + s12 * s12 + s20 * s20 + s21 * s21 + s22 * s22
        )
        d = (
            s00 * (s11 * s22 - s12 * s21)
            - s01 * (s10 * s22 - s12 * s20)
            + s02 * (s10 * s21 - s11 * s20)
        )
    return tr, d


@njit_inline
def _vertex(x, conn, c, lv):
    """Coordinates of local vertex ``lv`` of cell ``c``."""
    v = conn[c, lv]
    return x[v, 0], x[v, 1], x[v, 2]


@njit_inline
def _cross(u0, u1, u2, w0, w1, w2):
    return u1 * w2 - u2 * w1, u2 * w0 - u0 * w2, u0 * w1 - u1 * w0


@njit_inline
def _hex_corner_tr_det(x, conn, c, adj, k):
    """``(tr(S^T S), det S)`` of the corner-rule point at corner ``k`` of hexahedron
    ``c``, from ``k`` and its three neighbours along the reference axes
    (:func:`localsmooth.metric.cells.hex_corner_table`): ``S`` has the edges ``e_a``
    from ``k`` to them as columns (``W = I``), up to the corner's sign, so
    ``tr = sum_a |e_a|^2`` and ``det S = sign e_0 . (e_1 x e_2)``."""
    x0, y0, z0 = _vertex(x, conn, c, k)
    p0x, p0y, p0z = _vertex(x, conn, c, adj[k, 0])
    p1x, p1y, p1z = _vertex(x, conn, c, adj[k, 1])
    p2x, p2y, p2z = _vertex(x, conn, c, adj[k, 2])
    e0x, e0y, e0z = p0x - x0, p0y - y0, p0z - z0
    e1x, e1y, e1z = p1x - x0, p1y - y0, p1z - z0
    e2x, e2y, e2z = p2x - x0, p2y - y0, p2z - z0
    q0, q1, q2 = _cross(e1x, e1y, e1z, e2x, e2y, e2z)
    tr = (e0x * e0x + e0y * e0y + e0z * e0z) + (e1x * e1x + e1y * e1y + e1z * e1z) + (e2x * e2x + e2y * e2y + e2z * e2z)
    return tr, float(adj[k, 6]) * (e0x * q0 + e0y * q1 + e0z * q2)


# ----------------------------------------------------------------------------
# evaluation of the whole mesh


@njit_inline
def _cell_values(x, conn, ctype, tab, dim, cp, eps, c):
    """``(max E_theta, max beta, min det S, inverted points, sum sigma E, sum sigma det S)``
    over the quadrature points of cell ``c``; the maxima skip inverted points. The
    energy is the barrier form (``inf`` if a point is inverted) for ``eps = 0`` and the
    penalised form of the untangling phase for ``eps > 0``."""
    max_q = tab.col_head.shape[1]
    t = ctype[c]
    w = tab.sigma[t]
    th = cp.theta[c]
    v = cp.v[c]
    emax = 0.0
    bmax = 0.0
    dmin = np.inf
    ninv = 0
    esum = 0.0
    dsum = 0.0
    for q in range(tab.n_q[t]):
        if t == HEX:  # corner q's matrix from q and its three neighbours
            tr, d = _hex_corner_tr_det(x, conn, c, tab.hex_adj, q)
        else:
            tr, d = _point_tr_det(x, conn, c, t * max_q + q, tab, dim)
        dsum += w * d
        if d < dmin:
            dmin = d
        if eps > 0.0:
            esum += penalised_energy(tr, d, dim, w * (1.0 - th), 0.5 * w * th * v, 0.5 * w * th / v,
                                     eps * cp.es[c])
        if not d > 0.0:
            ninv += 1
            continue
        b = point_distortion(tr, d, dim)
        e = energy_from_distortion(b, d, th, v)
        if eps == 0.0:
            esum += w * e
        if e > emax:
            emax = e
        if b > bmax:
            bmax = b
    if ninv > 0 and eps == 0.0:
        esum = np.inf
    return emax, bmax, dmin, ninv, esum, dsum


@njit_parallel
def evaluate_cells(x, conn, ctype, tab, dim, cp, eps, q_theta, q_0, det_min, n_inv, energy, det_sum):
    """Per-cell worst ``Q_theta``, worst ``Q_0``, min ``det S``, inverted points,
    ``sum_q sigma_q E_theta`` and ``sum_q sigma_q det S`` (see :func:`_cell_values`).

    ``Q`` is 0 at a point with ``det S <= 0``; a cell's value is its minimum over points.
    """
    for c in prange(conn.shape[0]):
        emax, bmax, dmin, ninv, esum, dsum = _cell_values(x, conn, ctype, tab, dim, cp, eps, c)
        det_min[c] = dmin
        n_inv[c] = ninv
        det_sum[c] = dsum
        energy[c] = esum
        q_theta[c] = 0.0 if ninv > 0 else 1.0 / emax
        q_0[c] = 0.0 if ninv > 0 else 1.0 / bmax


@njit_parallel
def monitor_cells(x, conn, ctype, tab, dim, cp, eps, out):
    """The global monitor without per-cell arrays: for each of ``out.shape[0]`` fixed
    chunks of cells, ``out[chunk] = (min Q_theta, min Q_0, min det S, inverted points,
    sum sigma E)`` (as in :func:`evaluate_cells`) and, if ``out`` has a sixth column,
    the minimum over cells of ``min det S / v`` (the untangling phase's measure of
    progress relative to each cell's target size). Chunk boundaries depend only on the
    mesh, so combining the chunks in order is deterministic."""
    n_chunks = out.shape[0]
    n = conn.shape[0]
    rel = out.shape[1] > 5
    for ch in prange(n_chunks):
        qmin = 1.0
        q0min = 1.0
        dmin = np.inf
        dvmin = np.inf
        ninv = 0
        esum = 0.0
        for c in range((n * ch) // n_chunks, (n * (ch + 1)) // n_chunks):
            emax, bmax, dc, nc, ec, _ = _cell_values(x, conn, ctype, tab, dim, cp, eps, c)
            dmin = min(dmin, dc)
            if rel:
                dvmin = min(dvmin, dc / cp.v[c])
            ninv += nc
            esum += ec
            if nc > 0:
                qmin = 0.0
                q0min = 0.0
            else:
                qmin = min(qmin, 1.0 / emax)
                q0min = min(q0min, 1.0 / bmax)
        out[ch, 0] = qmin
        out[ch, 1] = q0min
        out[ch, 2] = dmin
        out[ch, 3] = ninv
        out[ch, 4] = esum
        if rel:
            out[ch, 5] = dvmin


# ----------------------------------------------------------------------------
# the node-local update


@njit_inline
def store_point(buf, m, dim, ca, ck, cl, a, b0, b1, b2, gam, d, c0, c1, c2, ep):
    """Column ``m`` of a patch buffer from the point's coefficients ``(ca, ck, cl)``, the
    terms ``(a, b, gamma, d, c)`` of ``S = S_cur + delta h^T`` and its penalty parameter
    (read back by :func:`patch_value` and :func:`first_step`). In 2D the coefficients are
    folded into the numerator's terms; the penalty is stored only in the penalised form."""
    buf[_D, m] = d
    buf[_C0, m] = c0
    buf[_C1, m] = c1
    buf[_CL, m] = cl
    if dim == 2:
        buf[_N0, m] = 0.5 * ca * a + ck
        buf[_NB0, m] = ca * b0
        buf[_NB1, m] = ca * b1
        buf[_NG, m] = 0.5 * ca * gam
    else:
        buf[_C2, m] = c2
        buf[_A, m] = a
        buf[_B0, m] = b0
        buf[_B1, m] = b1
        buf[_B2, m] = b2
        buf[_GAM, m] = gam
        buf[_CA3, m] = ca * THIRD_15
        buf[_CK, m] = ck
        buf[_CA, m] = ca
    if ep > 0.0:  # read by the penalised form only
        buf[_EPS, m] = ep


@njit_inline
def _incidence_terms_2d(inc, r, j00, j10, j01, j11):
    """``(a, b0, b1, gamma, d, c0, c1)`` of a point with physical columns ``J`` from row
    ``r`` of the incidence data (:data:`localsmooth.metric.cells.INC_GAM` and following)."""
    # <J^T J, M>
    a = ((j00 * j00 + j10 * j10) * inc[r, 8] + 2.0 * (j00 * j01 + j10 * j11) * inc[r, 9]
         + (j01 * j01 + j11 * j11) * inc[r, 11])
    u0 = inc[r, 2]
    u1 = inc[r, 3]
    w0 = inc[r, 5]
    w1 = inc[r, 6]
    b0 = j00 * u0 + j01 * u1
    b1 = j10 * u0 + j11 * u1
    d = (j00 * j11 - j01 * j10) * inc[r, 1]
    # cof(J) = [[j11, -j10], [-j01, j00]]
    c0 = j11 * w0 - j10 * w1
    c1 = j00 * w1 - j01 * w0
    return a, b0, b1, inc[r, 0], d, c0, c1


@njit_inline
def _point_2d(buf, m, ca, ck, cl, a, b0, b1, gam, d, c0, c1, ep, eps):
    """Store point ``m`` of a 2D patch (:func:`store_point`) and return its value,
    gradient and Hessian (barrier form for ``eps = 0``, penalised otherwise)."""
    store_point(buf, m, 2, ca, ck, cl, a, b0, b1, 0.0, gam, d, c0, c1, 0.0, ep)
    if eps > 0.0:
        return penalised_derivs_2d(a, b0, b1, gam, d, c0, c1, ca, ck, cl, ep)
    return weighted_derivs_2d(a, b0, b1, gam, d, c0, c1, ca, ck, cl)


@njit_inline
def node_terms_2d(i, x, topo, tab, cp, buf, eps):
    """Fill ``buf`` with the terms of every point of node ``i``'s patch and return
    ``(m, E, g0, g1, h00, h01, h11)``. With ``eps = 0`` (barrier form) ``m = -1``
    if a point is not valid; with ``eps > 0`` the penalised form is used.

    The terms come from the physical columns ``J`` and the precomputed reference
    data (:data:`localsmooth.metric.cells.INC_GAM` and following), without forming ``S``.
    """
    conn = topo.conn
    inc = tab.inc_data
    cols = tab.inc_cols
    max_v = tab.h.shape[2]
    one = cp.one_type >= 0
    ca1, ck1, cl1 = mesh_coef(cp)
    m = 0
    e0 = 0.0
    g0 = 0.0
    g1 = 0.0
    h00 = 0.0
    h01 = 0.0
    h11 = 0.0
    for e in range(topo.node_ptr[i], topo.node_ptr[i + 1]):
        c = topo.node_cell[e]
        k = topo.node_corner[e]
        t = topo.ctype[c]
        if one:
            ca, ck, cl = ca1, ck1, cl1
        else:
            ca, ck, cl = coef(cp, c, t)
        ep = eps * cp.es[c] if eps > 0.0 else 0.0
        if t == TRIANGLE:  # one point, no column table
            r = tab.inc_ptr[t * max_v + k]
            j00, j10, j01, j11 = _j_triangle(x, conn, c)
            a, b0, b1, gam, d, c0, c1 = _incidence_terms_2d(inc, r, j00, j10, j01, j11)
            if not d > 0.0 and eps == 0.0:
                return -1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            pe, p0, p1, q00, q01, q11 = _point_2d(buf, m, ca, ck, cl, a, b0, b1, gam, d, c0, c1, ep, eps)
            m += 1
            e0 += pe
            g0 += p0
            g1 += p1
            h00 += q00
            h01 += q01
            h11 += q11
            continue
        # quadrilateral: every corner's columns are two of its four edges, loaded once
        qe = quad_edges(x, conn, c, t)
        for r in range(tab.inc_ptr[t * max_v + k], tab.inc_ptr[t * max_v + k + 1]):
            if t == QUAD:  # first column x1 - x0 (head 1), second x3 - x0 (head 3), or not
                j00, j10, j01, j11 = quad_corner(qe, cols[r, 0] == 1, cols[r, 2] == 3)
            else:
                j00, j10, j01, j11 = _j_2d(x, conn, c, cols, r)
            a, b0, b1, gam, d, c0, c1 = _incidence_terms_2d(inc, r, j00, j10, j01, j11)
            if not d > 0.0 and eps == 0.0:
                return -1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            pe, p0, p1, q00, q01, q11 = _point_2d(buf, m, ca, ck, cl, a, b0, b1, gam, d, c0, c1, ep, eps)
            m += 1
            e0 += pe
            g0 += p0
            g1 += p1
            h00 += q00
            h01 += q01
            h11 += q11
    return m, e0, g0, g1, h00, h01, h11


@njit_inline
def _incidence_terms_3d(inc, r, j00, j10, j20, j01, j11, j21, j02, j12, j22):
    """3D form of :func:`_incidence_terms_2d`: ``(a, b0, b1, b2, gamma, d, c0, c1, c2)``."""
    # <J^T J, M>
    g_00 = j00 * j00 + j10 * j10 + j20 * j20
    g_01 = j00 * j01 + j10 * j11 + j20 * j21
    g_02 = j00 * j02 + j10 * j12 + j20 * j22
    g_11 = j01 * j01 + j11 * j11 + j21 * j21
    g_12 = j01 * j02 + j11 * j12 + j21 * j22
    g_22 = j02 * j02 + j12 * j12 + j22 * j22
    a = (g_00 * inc[r, 8] + g_11 * inc[r, 11] + g_22 * inc[r, 13]
         + 2.0 * (g_01 * inc[r, 9] + g_02 * inc[r, 10] + g_12 * inc[r, 12]))
    u0 = inc[r, 2]
    u1 = inc[r, 3]
    u2 = inc[r, 4]
    b0 = j00 * u0 + j01 * u1 + j02 * u2
    b1 = j10 * u0 + j11 * u1 + j12 * u2
    b2 = j20 * u0 + j21 * u1 + j22 * u2
    # cofactor matrix of J
    k00 = j11 * j22 - j12 * j21
    k01 = j12 * j20 - j10 * j22
    k02 = j10 * j21 - j11 * j20
    k10 = j02 * j21 - j01 * j22
    k11 = j00 * j22 - j02 * j20
    k12 = j01 * j20 - j00 * j21
    k20 = j01 * j12 - j02 * j11
    k21 = j02 * j10 - j00 * j12
    k22 = j00 * j11 - j01 * j10
    d = (j00 * k00 + j01 * k01 + j02 * k02) * inc[r, 1]
    w0 = inc[r, 5]
    w1 = inc[r, 6]
    w2 = inc[r, 7]
    c0 = k00 * w0 + k01 * w1 + k02 * w2
    c1 = k10 * w0 + k11 * w1 + k12 * w2
    c2 = k20 * w0 + k21 * w1 + k22 * w2
    return a, b0, b1, b2, inc[r, 0], d, c0, c1, c2


@njit_inline
def _hex_terms(inc, r, j00, j10, j20, j01, j11, j21, j02, j12, j22):
    """:func:`_incidence_terms_3d` of a hexahedron point (either rule). Its reference
    columns are the unit axes (``W = I``), so ``M = I``, ``u = w = h`` with entries -1, 0
    or 1 (``test_hexahedron_rows_are_unit``). Where the node is in one column only
    (``gamma = 1``, ``h = s e_i``: three of its four corner points, 27 of its 37 bound-rule
    matrices) ``b = s J_i`` and ``c = s cof(J)_i``, one cross product of the other two
    columns, with ``det S = J_i . cof(J)_i``."""
    a = (j00 * j00 + j10 * j10 + j20 * j20) + (j01 * j01 + j11 * j11 + j21 * j21) + (j02 * j02 + j12 * j12 + j22 * j22)
    u0 = inc[r, 2]
    u1 = inc[r, 3]
    u2 = inc[r, 4]
    gam = inc[r, 0]
    if gam > 1.5:  # the node in two or three columns: the general terms, with tr as above
        _, b0, b1, b2, _, d, c0, c1, c2 = _incidence_terms_3d(inc, r, j00, j10, j20, j01, j11, j21, j02, j12, j22)
        return a, b0, b1, b2, gam, d, c0, c1, c2
    if u0 != 0.0:  # column 0: cof(J)_0 = J_1 x J_2
        s = u0
        p0 = j00
        p1 = j10
        p2 = j20
        k0 = j11 * j22 - j21 * j12
        k1 = j21 * j02 - j01 * j22
        k2 = j01 * j12 - j11 * j02
    elif u1 != 0.0:  # column 1: J_2 x J_0
        s = u1
        p0 = j01
        p1 = j11
        p2 = j21
        k0 = j12 * j20 - j22 * j10
        k1 = j22 * j00 - j02 * j20
        k2 = j02 * j10 - j12 * j00
    else:  # column 2: J_0 x J_1
        s = u2
        p0 = j02
        p1 = j12
        p2 = j22
        k0 = j10 * j21 - j20 * j11
        k1 = j20 * j01 - j00 * j21
        k2 = j00 * j11 - j10 * j01
    d = p0 * k0 + p1 * k1 + p2 * k2
    return a, s * p0, s * p1, s * p2, gam, d, s * k0, s * k1, s * k2


@njit_inline
def _hex_neighbour_corner(sg, ex, ey, ez, ne, px, py, pz, ux_, uy_, uz_, wx_, wy_, wz_):
    """``(a, d, k)`` of the corner point of ``k``'s neighbour ``n_a`` at ``p`` (see
    :func:`hex_corner_points`): ``e`` is the edge from ``k`` to ``n_a`` (``ne = |e|^2``),
    ``u`` and ``w`` end the neighbour's edges along axes ``a + 1`` and ``a + 2``; ``k = u
    x w`` and ``d = sg e . k``."""
    ux = ux_ - px
    uy = uy_ - py
    uz = uz_ - pz
    wx = wx_ - px
    wy = wy_ - py
    wz = wz_ - pz
    k0, k1, k2 = _cross(ux, uy, uz, wx, wy, wz)
    a = ne + (ux * ux + uy * uy + uz * uz) + (wx * wx + wy * wy + wz * wz)
    return a, sg * (ex * k0 + ey * k1 + ez * k2), k0, k1, k2


@njit_inline
def hex_corner_points(x, conn, c, adj, k, x0, y0, z0):
    """The terms ``(a, b, gamma, d, c)`` of the four corner points of hexahedron ``c``
    (corner rule) that involve its corner ``k`` at ``(x0, y0, z0)``, from the seven
    vertices of ``adj`` (:func:`localsmooth.metric.cells.hex_corner_table`): the corner
    ``k`` itself, then its neighbours along the reference axes 0, 1, 2. The reference
    columns are the unit axes (``W = I``). With ``e_a`` the edge from ``k`` to its
    neighbour ``n_a`` and ``s`` the corner's sign, moving ``k`` by ``delta``:

    * corner ``k``: ``tr = sum_a |e_a - delta|^2``, so ``b = -(e_0 + e_1 + e_2)``,
      ``gamma = 3``; ``det = s (e_0 - delta) . ((e_1 - delta) x (e_2 - delta))``, affine
      in ``delta``, so ``c = -s (e_1 x e_2 + e_2 x e_0 + e_0 x e_1) = -s (e_1 - e_0) x (e_2 - e_0)``;
    * corner ``n_a``, whose other two edges ``u, w`` go along axes ``a + 1, a + 2`` to
      the vertices that differ from ``k`` along two axes: ``tr = |e_a - delta|^2 + |u|^2
      + |w|^2``, so ``b = -e_a``, ``gamma = 1``; ``det = s (e_a - delta) . (u x w)``
      (``n_a`` has the opposite sign to ``k``, and its edge to ``k`` is ``-e_a``), so
      ``c = -s u x w``.

    Returns 36 values, nine per point: ``a, b0, b1, b2, gamma, d, c0, c1, c2``."""
    p0x, p0y, p0z = _vertex(x, conn, c, adj[k, 0])
    p1x, p1y, p1z = _vertex(x, conn, c, adj[k, 1])
    p2x, p2y, p2z = _vertex(x, conn, c, adj[k, 2])
    f0x, f0y, f0z = _vertex(x, conn, c, adj[k, 3])  # along axes 0 and 1
    f1x, f1y, f1z = _vertex(x, conn, c, adj[k, 4])  # 1 and 2
    f2x, f2y, f2z = _vertex(x, conn, c, adj[k, 5])  # 2 and 0
    return _hex_corner_terms(float(adj[k, 6]), x0, y0, z0, p0x, p0y, p0z, p1x, p1y, p1z, p2x, p2y, p2z,
                             f0x, f0y, f0z, f1x, f1y, f1z, f2x, f2y, f2z)


@njit_inline
def _hex_corner_terms(sg, x0, y0, z0, p0x, p0y, p0z, p1x, p1y, p1z, p2x, p2y, p2z,
                      f0x, f0y, f0z, f1x, f1y, f1z, f2x, f2y, f2z):
    """The 36 values of :func:`hex_corner_points` from the corner's sign ``sg``, its
    position ``x_k``, its neighbours ``p_a`` along the reference axes and the vertices
    ``f`` that differ from it along axes ``(0, 1)``, ``(1, 2)`` and ``(2, 0)``."""
    e0x = p0x - x0
    e0y = p0y - y0
    e0z = p0z - z0
    e1x = p1x - x0
    e1y = p1y - y0
    e1z = p1z - z0
    e2x = p2x - x0
    e2y = p2y - y0
    e2z = p2z - z0
    n0 = e0x * e0x + e0y * e0y + e0z * e0z
    n1 = e1x * e1x + e1y * e1y + e1z * e1z
    n2 = e2x * e2x + e2y * e2y + e2z * e2z
    # corner k: e_1 x e_2 + e_2 x e_0 + e_0 x e_1 = (e_1 - e_0) x (e_2 - e_0)
    q0, q1, q2 = _cross(e1x, e1y, e1z, e2x, e2y, e2z)
    s0, s1, s2 = _cross(e1x - e0x, e1y - e0y, e1z - e0z, e2x - e0x, e2y - e0y, e2z - e0z)
    dk = sg * (e0x * q0 + e0y * q1 + e0z * q2)
    # corner n_a: its edges along axes a + 1 and a + 2 end at f(a, a + 1) and f(a + 2, a)
    a0, d0, k00, k01, k02 = _hex_neighbour_corner(sg, e0x, e0y, e0z, n0, p0x, p0y, p0z, f0x, f0y, f0z, f2x, f2y, f2z)
    a1, d1, k10, k11, k12 = _hex_neighbour_corner(sg, e1x, e1y, e1z, n1, p1x, p1y, p1z, f1x, f1y, f1z, f0x, f0y, f0z)
    a2, d2, k20, k21, k22 = _hex_neighbour_corner(sg, e2x, e2y, e2z, n2, p2x, p2y, p2z, f2x, f2y, f2z, f1x, f1y, f1z)
    return (
        n0 + n1 + n2, -(e0x + e1x + e2x), -(e0y + e1y + e2y), -(e0z + e1z + e2z), 3.0, dk,
        -sg * s0, -sg * s1, -sg * s2,
        a0, -e0x, -e0y, -e0z, 1.0, d0, -sg * k00, -sg * k01, -sg * k02,
        a1, -e1x, -e1y, -e1z, 1.0, d1, -sg * k10, -sg * k11, -sg * k12,
        a2, -e2x, -e2y, -e2z, 1.0, d2, -sg * k20, -sg * k21, -sg * k22,
    )


@njit_inline
def _hex_corner_store(buf, m, x, conn, c, adj, k, x0, y0, z0, ca, ck, cl, ep):
    """Columns ``m .. m + 3`` of ``buf``: the corner points of hexahedron ``c`` that
    involve its corner ``k`` (:func:`hex_corner_points`)."""
    P = hex_corner_points(x, conn, c, adj, k, x0, y0, z0)
    store_point(buf, m, 3, ca, ck, cl, P[0], P[1], P[2], P[3], P[4], P[5], P[6], P[7], P[8], ep)
    store_point(buf, m + 1, 3, ca, ck, cl, P[9], P[10], P[11], P[12], P[13], P[14], P[15], P[16], P[17], ep)
    store_point(buf, m + 2, 3, ca, ck, cl, P[18], P[19], P[20], P[21], P[22], P[23], P[24], P[25], P[26], ep)
    store_point(buf, m + 3, 3, ca, ck, cl, P[27], P[28], P[29], P[30], P[31], P[32], P[33], P[34], P[35], ep)


@njit_inline
def node_terms_3d(i, x, topo, tab, cp, buf, eps):
    """3D form of :func:`node_terms_2d`: ``(m, E, g0, g1, g2, h00, h01, h02, h11, h12, h22)``.

    The terms of the patch's points go to ``buf`` first; value, gradient and Hessian are
    then summed over them in one pass (:func:`patch_derivs_3d`)."""
    conn = topo.conn
    inc = tab.inc_data
    cols = tab.inc_cols
    max_v = tab.h.shape[2]
    one = cp.one_type >= 0
    ca1, ck1, cl1 = mesh_coef(cp)
    m = 0
    xi0 = x[i, 0]
    xi1 = x[i, 1]
    xi2 = x[i, 2]
    if cp.one_type == HEX:  # hexahedra only, one theta and v: no dispatch per cell
        for e in range(topo.node_ptr[i], topo.node_ptr[i + 1]):
            c = topo.node_cell[e]
            ep = eps * cp.es[c] if eps > 0.0 else 0.0
            _hex_corner_store(buf, m, x, conn, c, tab.hex_adj, topo.node_corner[e], xi0, xi1, xi2, ca1, ck1, cl1, ep)
            m += 4
    else:
        for e in range(topo.node_ptr[i], topo.node_ptr[i + 1]):
            c = topo.node_cell[e]
            k = topo.node_corner[e]
            t = topo.ctype[c]
            if one:
                ca, ck, cl = ca1, ck1, cl1
            else:
                ca, ck, cl = coef(cp, c, t)
            ep = eps * cp.es[c] if eps > 0.0 else 0.0
            if t == HEX:  # the four corner points from the cell's seven vertices around k
                _hex_corner_store(buf, m, x, conn, c, tab.hex_adj, k, xi0, xi1, xi2, ca, ck, cl, ep)
                m += 4
                continue
            for r in range(tab.inc_ptr[t * max_v + k], tab.inc_ptr[t * max_v + k + 1]):
                if t == TETRA:
                    j00, j10, j20, j01, j11, j21, j02, j12, j22 = _j_tetra(x, conn, c)
                    a, b0, b1, b2, gam, d, c0, c1, c2 = _incidence_terms_3d(inc, r, j00, j10, j20, j01, j11, j21, j02,
                                                                            j12, j22)
                elif t == HEX_BOUND:  # (HEX is handled above)
                    j00, j10, j20, j01, j11, j21, j02, j12, j22 = _j_3d(x, conn, c, cols, r)
                    a, b0, b1, b2, gam, d, c0, c1, c2 = _hex_terms(inc, r, j00, j10, j20, j01, j11, j21, j02, j12, j22)
                else:
                    j00, j10, j20, j01, j11, j21, j02, j12, j22 = _j_3d(x, conn, c, cols, r)
                    a, b0, b1, b2, gam, d, c0, c1, c2 = _incidence_terms_3d(inc, r, j00, j10, j20, j01, j11, j21, j02,
                                                                            j12, j22)
                store_point(buf, m, 3, ca, ck, cl, a, b0, b1, b2, gam, d, c0, c1, c2, ep)
                m += 1
    n_bad, e0, g0, g1, g2, h00, h01, h02, h11, h12, h22 = patch_derivs_3d(buf, m, eps)
    if n_bad > 0:  # an inverted point: the barrier form is not defined there
        return -1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    return m, e0, g0, g1, g2, h00, h01, h02, h11, h12, h22


@njit_inline
def hex8_view(buf):
    """``(flat, hb)``: the flat memory of the term buffer ``buf`` and its term block of
    the hexahedron vector path (:func:`node_terms_hex8`), ``(N_TERMS, HEX_COLS)``, or
    ``buf`` itself if ``buf`` is too small for the path (see :func:`term_buffers`)."""
    flat = buf.reshape(buf.size)
    if buf.size < HEX_SCRATCH:
        return flat, buf
    return flat, flat[_HEX_TERMS:HEX_SCRATCH].reshape((N_TERMS, HEX_COLS))


@njit_inline
def _hex8_stage(i, x, topo, tab, cp, w, eps):
    """Copy to the staging block of ``w`` (flat, :func:`hex8_view`) the six vertices of
    each of node ``i``'s ``HEX_LANES`` cells that its corner points use (its neighbours
    along the reference axes 0, 1, 2, then the vertices that differ from it along axes
    ``(0, 1)``, ``(1, 2)``, ``(2, 0)``: :func:`localsmooth.metric.cells.hex_corner_table`),
    the corner's sign, the cell's coefficients and penalty parameter. False if a cell is
    not a hexahedron of the corner rule (then the block means nothing)."""
    lo = topo.node_ptr[i]
    adj = tab.hex_adj
    conn = topo.conn
    one = cp.one_type == HEX
    ca1, ck1, cl1 = mesh_coef(cp)
    L = HEX_LANES
    for j in range(L):
        c = topo.node_cell[lo + j]
        k = topo.node_corner[lo + j]
        if one:
            ca, ck, cl = ca1, ck1, cl1
        else:
            t = topo.ctype[c]
            if t != HEX:
                return False
            ca, ck, cl = coef(cp, c, t)
        for v in range(6):
            u = conn[c, adj[k, v]]
            w[(3 * v) * L + j] = x[u, 0]
            w[(3 * v + 1) * L + j] = x[u, 1]
            w[(3 * v + 2) * L + j] = x[u, 2]
        w[_S_SG * L + j] = float(adj[k, 6])
        w[_S_CA * L + j] = ca
        w[_S_CK * L + j] = ck
        w[_S_CL * L + j] = cl
        w[_S_EP * L + j] = eps * cp.es[c] if eps > 0.0 else 0.0
    return True


@njit_inline
def _hex8_put(w, col, ca, ck, cl, ep, a, b0, b1, b2, gam, d, c0, c1, c2):
    """Column ``col`` of the term block of ``w`` (the rows of :func:`store_point`)."""
    o = _HEX_TERMS + col
    w[o + _D * HEX_COLS] = d
    w[o + _C0 * HEX_COLS] = c0
    w[o + _C1 * HEX_COLS] = c1
    w[o + _C2 * HEX_COLS] = c2
    w[o + _CL * HEX_COLS] = cl
    w[o + _EPS * HEX_COLS] = ep
    w[o + _A * HEX_COLS] = a
    w[o + _B0 * HEX_COLS] = b0
    w[o + _B1 * HEX_COLS] = b1
    w[o + _B2 * HEX_COLS] = b2
    w[o + _GAM * HEX_COLS] = gam
    w[o + _CA3 * HEX_COLS] = ca * THIRD_15
    w[o + _CK * HEX_COLS] = ck
    w[o + _CA * HEX_COLS] = ca


@njit_inline
def _hex8_points(w, x0, y0, z0):
    """The term block of ``w`` from its staging block (:func:`_hex8_stage`) for the node
    at ``(x0, y0, z0)``: the four corner points of :func:`hex_corner_points` of lane
    (cell) ``j`` go to columns ``j``, ``L + j``, ``2 L + j``, ``3 L + j`` (``L =
    HEX_LANES``). The loop over the lanes reads and writes ``w`` only, at fixed offsets,
    so the compiler runs it on several lanes at once."""
    L = HEX_LANES
    for j in range(L):
        p0x = w[0 * L + j]
        p0y = w[1 * L + j]
        p0z = w[2 * L + j]
        p1x = w[3 * L + j]
        p1y = w[4 * L + j]
        p1z = w[5 * L + j]
        p2x = w[6 * L + j]
        p2y = w[7 * L + j]
        p2z = w[8 * L + j]
        f0x = w[9 * L + j]
        f0y = w[10 * L + j]
        f0z = w[11 * L + j]
        f1x = w[12 * L + j]
        f1y = w[13 * L + j]
        f1z = w[14 * L + j]
        f2x = w[15 * L + j]
        f2y = w[16 * L + j]
        f2z = w[17 * L + j]
        sg = w[_S_SG * L + j]
        ca = w[_S_CA * L + j]
        ck = w[_S_CK * L + j]
        cl = w[_S_CL * L + j]
        ep = w[_S_EP * L + j]
        P = _hex_corner_terms(sg, x0, y0, z0, p0x, p0y, p0z, p1x, p1y, p1z, p2x, p2y, p2z, f0x, f0y, f0z, f1x, f1y, f1z,
                              f2x, f2y, f2z)
        _hex8_put(w, j, ca, ck, cl, ep, P[0], P[1], P[2], P[3], 3.0, P[5], P[6], P[7], P[8])
        _hex8_put(w, L + j, ca, ck, cl, ep, P[9], P[10], P[11], P[12], 1.0, P[14], P[15], P[16], P[17])
        _hex8_put(w, 2 * L + j, ca, ck, cl, ep, P[18], P[19], P[20], P[21], 1.0, P[23], P[24], P[25], P[26])
        _hex8_put(w, 3 * L + j, ca, ck, cl, ep, P[27], P[28], P[29], P[30], 1.0, P[32], P[33], P[34], P[35])


@njit_inline
def node_terms_hex8(i, x, topo, tab, cp, flat, hb, eps):
    """:func:`node_terms_3d` of a node with ``HEX_LANES`` cells, all hexahedra of the
    corner rule, by the vector path: the terms go to the term block ``hb`` of the flat
    buffer ``flat`` (:func:`hex8_view`), ``HEX_COLS`` points. Returns ``m = -2`` (and
    fills nothing that matters) if a cell is of another type; otherwise what
    :func:`node_terms_3d` returns, with the points in another order."""
    if not _hex8_stage(i, x, topo, tab, cp, flat, eps):
        return -2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    _hex8_points(flat, x[i, 0], x[i, 1], x[i, 2])
    n_bad, e0, g0, g1, g2, h00, h01, h02, h11, h12, h22 = patch_derivs_3d(hb, HEX_COLS, eps)
    if n_bad > 0:
        return -1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    return HEX_COLS, e0, g0, g1, g2, h00, h01, h02, h11, h12, h22


@njit_reduce
def patch_derivs_3d(buf, m, eps):
    """``(n, E, g0, g1, g2, h00, h01, h02, h11, h12, h22)``: value, gradient and Hessian
    (upper triangle) at ``delta = 0`` of the patch energy whose ``m`` points are stored
    in ``buf`` (:func:`store_point`), the sums over the points of
    :func:`weighted_derivs_3d` (``eps = 0``) or :func:`penalised_derivs_3d`, and the
    number ``n`` of points with ``det S <= 0`` in the barrier form (where the sums mean
    nothing; 0 in the penalised form). Compiled with reassociation, so that the sums run
    over several points at once."""
    n = 0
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
    for r in range(m):
        if eps > 0.0:
            pe, p0, p1, p2, q00, q01, q02, q11, q12, q22 = penalised_derivs_3d(
                buf[_A, r], buf[_B0, r], buf[_B1, r], buf[_B2, r], buf[_GAM, r], buf[_D, r], buf[_C0, r],
                buf[_C1, r], buf[_C2, r], buf[_CA, r], buf[_CK, r], buf[_CL, r], buf[_EPS, r])
        else:
            n += not buf[_D, r] > 0.0
            pe, p0, p1, p2, q00, q01, q02, q11, q12, q22 = weighted_derivs_3d(
                buf[_A, r], buf[_B0, r], buf[_B1, r], buf[_B2, r], buf[_GAM, r], buf[_D, r], buf[_C0, r],
                buf[_C1, r], buf[_C2, r], buf[_CA, r], buf[_CK, r], buf[_CL, r])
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
    return n, e0, g0, g1, g2, h00, h01, h02, h11, h12, h22


@njit_inline
def _point_value(buf, r, dim, p0, p1, p2, pp):
    """Numerator ``N`` of point ``r``'s energy at displacement ``p`` (``pp = |p|^2``)."""
    if dim == 2:
        return buf[_N0, r] + (buf[_NB0, r] * p0 + buf[_NB1, r] * p1) + buf[_NG, r] * pp
    tr = buf[_A, r] + 2.0 * (buf[_B0, r] * p0 + buf[_B1, r] * p1 + buf[_B2, r] * p2) + buf[_GAM, r] * pp
    return buf[_CA3, r] * tr * math.sqrt(tr) + buf[_CK, r]


@njit_inline
def _point_cp(buf, r, dim, p0, p1, p2):
    """``c_q . p`` of point ``r``: ``det S_q(p) = d_q + c_q . p``."""
    cq = buf[_C0, r] * p0 + buf[_C1, r] * p1
    if dim == 3:
        cq += buf[_C2, r] * p2
    return cq


@njit_inline
def patch_value(buf, m, dim, p0, p1, p2, eps):
    """Exact weighted patch energy at displacement ``(p0, p1[, p2])``; in the barrier
    form (``eps = 0``) ``inf`` if infeasible, in the penalised form (``eps > 0``) with
    each point's own penalty parameter (column ``_EPS`` of ``buf``)."""
    total = 0.0
    pp = p0 * p0 + p1 * p1 + p2 * p2
    for r in range(m):
        d = buf[_D, r] + _point_cp(buf, r, dim, p0, p1, p2)
        num = _point_value(buf, r, dim, p0, p1, p2, pp)
        if eps > 0.0:
            total += num / chi(d, buf[_EPS, r]) + buf[_CL, r] * d
            continue
        if not d > 0.0:
            return np.inf
        total += num / d + buf[_CL, r] * d
    return total


@njit_inline
def first_step(buf, m, dim, p0, p1, p2, prm):
    """First trial step along ``p``: ``min(1, safety * t_max)`` with the exact
    feasibility cap ``t_max = min_{c_q.p < 0} d_q / (-c_q.p)`` of the barrier form
    (``det S_q(t p) = d_q + t c_q.p``); 1 in the penalised form, which has no cap."""
    t = 1.0
    for r in range(m if prm.eps == 0.0 else 0):
        cq = _point_cp(buf, r, dim, p0, p1, p2)
        if buf[_D, r] + t * cq <= (1.0 - prm.safety) * buf[_D, r]:
            t = prm.safety * buf[_D, r] / (-cq)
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
        d0 = buf[_D, r]
        d = d0 + _point_cp(buf, r, dim, p0, p1, p2)
        n += d <= keep * d0
        total += _point_value(buf, r, dim, p0, p1, p2, pp) / d + buf[_CL, r] * d
    return n, total


@njit_reduce
def full_step_value_3d(buf, m, p0, p1, p2, keep):
    """:func:`_full_step_sum` of a 3D patch, compiled with reassociation (a sum over
    the points, like :func:`patch_derivs_3d`)."""
    return _full_step_sum(buf, m, 3, p0, p1, p2, keep)


@njit_inline
def first_trial(buf, m, dim, p0, p1, p2, prm):
    """``(t, E(t p))`` with ``t`` of :func:`first_step` and the patch energy there
    (:func:`patch_value`), in one pass over the points when the cap does not bind
    (``t = 1``, the common case): the energy at the full step is summed while ``t`` is 1
    and evaluated again only if the cap binds."""
    if prm.eps > 0.0:
        return 1.0, patch_value(buf, m, dim, p0, p1, p2, prm.eps)
    keep = 1.0 - prm.safety
    if dim == 3:
        n_capped, total = full_step_value_3d(buf, m, p0, p1, p2, keep)
    else:  # few points per patch: summed in line, without a call
        n_capped, total = _full_step_sum(buf, m, 2, p0, p1, p2, keep)
    if n_capped == 0:
        return 1.0, total
    t = first_step(buf, m, dim, p0, p1, p2, prm)
    return t, patch_value(buf, m, dim, t * p0, t * p1, t * p2, 0.0)


@njit_inline
def backtrack(buf, m, dim, e0, gp, p0, p1, p2, prm):
    """Armijo backtracking along ``p`` (``gp = g.p < 0``) on the patch in ``buf``, from
    the first trial of :func:`first_trial`, halving the step ``prm.max_backtracks`` times
    at most. Returns ``(accepted, t, E(t p))``; a step is accepted only if it strictly
    decreases the patch energy ``e0``."""
    t, et = first_trial(buf, m, dim, p0, p1, p2, prm)
    for it in range(prm.max_backtracks):
        if it > 0:
            et = patch_value(buf, m, dim, t * p0, t * p1, t * p2, prm.eps)
        if et < e0 and et <= e0 + prm.armijo * t * gp:
            return True, t, et
        t *= 0.5
    return False, t, et


@njit_inline
def line_search(i, x, buf, m, dim, e0, g0, g1, g2, p0, p1, p2, prm):
    """Move node ``i`` along the Newton direction ``p`` by the step :func:`backtrack`
    accepts on its patch (``m`` points in ``buf``, energy ``e0``, gradient ``g``).
    Returns 1 if it moved, 0 if ``p`` is not a descent direction or no step was
    accepted."""
    gp = g0 * p0 + g1 * p1 + g2 * p2
    if not gp < 0.0:
        return 0
    ok, t, _ = backtrack(buf, m, dim, e0, gp, p0, p1, p2, prm)
    if not ok:
        return 0
    x[i, 0] += t * p0
    x[i, 1] += t * p1
    if dim == 3:
        x[i, 2] += t * p2
    return 1


@njit_inline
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


@njit_inline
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


@njit_parallel
def laplacian_sweep(x, topo, tab, dim, colour_ptr, block_ptr, nodes, n_chunks):
    """Gauss-Seidel sweep of plain neighbour averaging over the same adjacency.

    The node moves to the mean of the other vertices of its patch cells (each
    counted once per cell), with the blocks and colours of :func:`sweep.sweep`.
    This is the floor no node-local method can beat and is only used by the
    benchmarks; it does not guard validity.
    """
    for col in range(colour_ptr.shape[0] - 1):
        start = colour_ptr[col]
        count = colour_ptr[col + 1] - start
        for ch in prange(n_chunks):
            b_lo = start + (count * ch) // n_chunks
            b_hi = start + (count * (ch + 1)) // n_chunks
            for ii in range(block_ptr[b_lo], block_ptr[b_hi]):
                i = nodes[ii]
                s0 = 0.0
                s1 = 0.0
                s2 = 0.0
                cnt = 0
                for e in range(topo.node_ptr[i], topo.node_ptr[i + 1]):
                    c = topo.node_cell[e]
                    nv = tab.n_verts[topo.ctype[c]]
                    for k in range(nv):
                        j = topo.conn[c, k]
                        if j != i:
                            s0 += x[j, 0]
                            s1 += x[j, 1]
                            if dim == 3:
                                s2 += x[j, 2]
                            cnt += 1
                if cnt > 0:
                    x[i, 0] = s0 / cnt
                    x[i, 1] = s1 / cnt
                    if dim == 3:
                        x[i, 2] = s2 / cnt
