"""Numba kernels: mesh evaluation, the Gauss-Seidel sweep and the Laplacian floor.

Kernels take plain arrays (grouped in NamedTuples), never raise, and return
counts. A sweep visits the colours one after another; the nodes of one colour share
no cell, so their updates are independent and run in parallel (``prange`` over
fixed chunks of the colour). Each node's update reads only nodes of other colours,
so the result does not depend on the number of threads.

Per node (DESIGN.md section 2):

1. gather the terms ``(a, b, gamma, d0, c)`` of every quadrature point of its patch
   that involves it (:func:`_terms_2d`, :func:`_terms_3d`);
2. sum value, gradient and Hessian of the weighted patch energy at ``delta = 0``;
3. Newton direction ``p = -H^{-1} g`` (Cholesky; a diagonal shift if ``H`` is not
   positive definite, the gradient direction as the last resort);
4. exact feasibility cap ``t_max = min_{c_q.p<0} d_q / (-c_q.p)``, first trial step
   ``min(1, safety * t_max)``;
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

from .._jit import njit, njit_parallel
from ..metric.local import point_derivs_2d, point_derivs_3d, point_distortion, point_energy

# columns of the per-point term buffer
_W, _A, _B0, _B1, _B2, _GAM, _D, _C0, _C1, _C2, _TH, _V = range(12)
N_TERMS = 12


class Topology(NamedTuple):
    """Connectivity and node-to-cell adjacency (CSR), as plain arrays."""

    conn: np.ndarray  # (n_cells, max_v) int64, internal orientation
    ctype: np.ndarray  # (n_cells,) int64 cell codes
    node_ptr: np.ndarray  # (n_nodes + 1,) int64
    node_cell: np.ndarray  # (nnz,) int64 cell of each (node, cell) incidence
    node_corner: np.ndarray  # (nnz,) int64 local vertex of the node in that cell


class SweepParams(NamedTuple):
    safety: float  # first trial step is at most safety * t_max
    armijo: float  # sufficient decrease constant
    max_backtracks: int


# ----------------------------------------------------------------------------
# evaluation of the whole mesh


@njit
def _cell_s_2d(x, conn, c, t, q, tab):
    hd = tab.col_head[t, q]
    tl = tab.col_tail[t, q]
    W = tab.w_inv[t, q]
    a0 = conn[c, hd[0]]
    z0 = conn[c, tl[0]]
    a1 = conn[c, hd[1]]
    z1 = conn[c, tl[1]]
    j00 = x[a0, 0] - x[z0, 0]
    j10 = x[a0, 1] - x[z0, 1]
    j01 = x[a1, 0] - x[z1, 0]
    j11 = x[a1, 1] - x[z1, 1]
    s00 = j00 * W[0, 0] + j01 * W[1, 0]
    s01 = j00 * W[0, 1] + j01 * W[1, 1]
    s10 = j10 * W[0, 0] + j11 * W[1, 0]
    s11 = j10 * W[0, 1] + j11 * W[1, 1]
    return s00, s01, s10, s11


@njit
def _cell_s_3d(x, conn, c, t, q, tab):
    hd = tab.col_head[t, q]
    tl = tab.col_tail[t, q]
    W = tab.w_inv[t, q]
    a0 = conn[c, hd[0]]
    z0 = conn[c, tl[0]]
    a1 = conn[c, hd[1]]
    z1 = conn[c, tl[1]]
    a2 = conn[c, hd[2]]
    z2 = conn[c, tl[2]]
    j00 = x[a0, 0] - x[z0, 0]
    j10 = x[a0, 1] - x[z0, 1]
    j20 = x[a0, 2] - x[z0, 2]
    j01 = x[a1, 0] - x[z1, 0]
    j11 = x[a1, 1] - x[z1, 1]
    j21 = x[a1, 2] - x[z1, 2]
    j02 = x[a2, 0] - x[z2, 0]
    j12 = x[a2, 1] - x[z2, 1]
    j22 = x[a2, 2] - x[z2, 2]
    s00 = j00 * W[0, 0] + j01 * W[1, 0] + j02 * W[2, 0]
    s01 = j00 * W[0, 1] + j01 * W[1, 1] + j02 * W[2, 1]
    s02 = j00 * W[0, 2] + j01 * W[1, 2] + j02 * W[2, 2]
    s10 = j10 * W[0, 0] + j11 * W[1, 0] + j12 * W[2, 0]
    s11 = j10 * W[0, 1] + j11 * W[1, 1] + j12 * W[2, 1]
    s12 = j10 * W[0, 2] + j11 * W[1, 2] + j12 * W[2, 2]
    s20 = j20 * W[0, 0] + j21 * W[1, 0] + j22 * W[2, 0]
    s21 = j20 * W[0, 1] + j21 * W[1, 1] + j22 * W[2, 1]
    s22 = j20 * W[0, 2] + j21 * W[1, 2] + j22 * W[2, 2]
    return s00, s01, s02, s10, s11, s12, s20, s21, s22


@njit
def _point_tr_det(x, conn, c, t, q, tab, dim):
    if dim == 2:
        s00, s01, s10, s11 = _cell_s_2d(x, conn, c, t, q, tab)
        tr = s00 * s00 + s01 * s01 + s10 * s10 + s11 * s11
        d = s00 * s11 - s01 * s10
    else:
        s00, s01, s02, s10, s11, s12, s20, s21, s22 = _cell_s_3d(x, conn, c, t, q, tab)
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


@njit_parallel
def evaluate_cells(x, conn, ctype, tab, dim, theta_c, v_c, q_theta, q_0, det_min, n_inv, energy, det_sum):
    """Per-cell worst ``Q_theta``, worst ``Q_0``, min ``det S``, inverted points,
    ``sum_q sigma_q E_theta`` (``inf`` if a point is inverted) and ``sum_q sigma_q det S``.

    ``Q`` is 0 at a point with ``det S <= 0``; a cell's value is its minimum over points.
    """
    for c in prange(conn.shape[0]):
        t = ctype[c]
        w = tab.sigma[t]
        th = theta_c[c]
        v = v_c[c]
        emax = 0.0
        bmax = 0.0
        dmin = np.inf
        ninv = 0
        esum = 0.0
        dsum = 0.0
        for q in range(tab.n_q[t]):
            tr, d = _point_tr_det(x, conn, c, t, q, tab, dim)
            dsum += w * d
            if d < dmin:
                dmin = d
            if not d > 0.0:
                ninv += 1
                continue
            e = point_energy(tr, d, dim, th, v)
            b = point_distortion(tr, d, dim)
            esum += w * e
            if e > emax:
                emax = e
            if b > bmax:
                bmax = b
        det_min[c] = dmin
        n_inv[c] = ninv
        det_sum[c] = dsum
        if ninv > 0:
            q_theta[c] = 0.0
            q_0[c] = 0.0
            energy[c] = np.inf
        else:
            q_theta[c] = 1.0 / emax
            q_0[c] = 1.0 / bmax
            energy[c] = esum


# ----------------------------------------------------------------------------
# the node-local update


@njit
def _terms_2d(i, x, topo, tab, theta_c, v_c, buf):
    m = 0
    conn = topo.conn
    for e in range(topo.node_ptr[i], topo.node_ptr[i + 1]):
        c = topo.node_cell[e]
        k = topo.node_corner[e]
        t = topo.ctype[c]
        w = tab.sigma[t]
        th = theta_c[c]
        v = v_c[c]
        for s in range(tab.vq_count[t, k]):
            q = tab.vq_list[t, k, s]
            s00, s01, s10, s11 = _cell_s_2d(x, conn, c, t, q, tab)
            hx = tab.h[t, q, k, 0]
            hy = tab.h[t, q, k, 1]
            row = buf[m]
            row[_W] = w
            row[_A] = s00 * s00 + s01 * s01 + s10 * s10 + s11 * s11
            row[_B0] = s00 * hx + s01 * hy
            row[_B1] = s10 * hx + s11 * hy
            row[_GAM] = hx * hx + hy * hy
            row[_D] = s00 * s11 - s01 * s10
            row[_C0] = s11 * hx - s10 * hy
            row[_C1] = s00 * hy - s01 * hx
            row[_TH] = th
            row[_V] = v
            m += 1
    return m


@njit
def _terms_3d(i, x, topo, tab, theta_c, v_c, buf):
    m = 0
    conn = topo.conn
    for e in range(topo.node_ptr[i], topo.node_ptr[i + 1]):
        c = topo.node_cell[e]
        k = topo.node_corner[e]
        t = topo.ctype[c]
        w = tab.sigma[t]
        th = theta_c[c]
        v = v_c[c]
        for s in range(tab.vq_count[t, k]):
            q = tab.vq_list[t, k, s]
            s00, s01, s02, s10, s11, s12, s20, s21, s22 = _cell_s_3d(x, conn, c, t, q, tab)
            hx = tab.h[t, q, k, 0]
            hy = tab.h[t, q, k, 1]
            hz = tab.h[t, q, k, 2]
            # cofactor matrix of S
            k00 = s11 * s22 - s12 * s21
            k01 = s12 * s20 - s10 * s22
            k02 = s10 * s21 - s11 * s20
            k10 = s02 * s21 - s01 * s22
            k11 = s00 * s22 - s02 * s20
            k12 = s01 * s20 - s00 * s21
            k20 = s01 * s12 - s02 * s11
            k21 = s02 * s10 - s00 * s12
            k22 = s00 * s11 - s01 * s10
            row = buf[m]
            row[_W] = w
            row[_A] = (
                s00 * s00 + s01 * s01 + s02 * s02 + s10 * s10 + s11 * s11
                + s12 * s12 + s20 * s20 + s21 * s21 + s22 * s22
            )
            row[_B0] = s00 * hx + s01 * hy + s02 * hz
            row[_B1] = s10 * hx + s11 * hy + s12 * hz
            row[_B2] = s20 * hx + s21 * hy + s22 * hz
            row[_GAM] = hx * hx + hy * hy + hz * hz
            row[_D] = s00 * k00 + s01 * k01 + s02 * k02
            row[_C0] = k00 * hx + k01 * hy + k02 * hz
            row[_C1] = k10 * hx + k11 * hy + k12 * hz
            row[_C2] = k20 * hx + k21 * hy + k22 * hz
            row[_TH] = th
            row[_V] = v
            m += 1
    return m


@njit
def patch_value(buf, m, dim, p0, p1, p2):
    """Exact weighted patch energy at displacement ``(p0, p1[, p2])``; ``inf`` if infeasible."""
    total = 0.0
    for r in range(m):
        row = buf[r]
        d = row[_D] + row[_C0] * p0 + row[_C1] * p1
        bd = row[_B0] * p0 + row[_B1] * p1
        pp = p0 * p0 + p1 * p1
        if dim == 3:
            d += row[_C2] * p2
            bd += row[_B2] * p2
            pp += p2 * p2
        if not d > 0.0:
            return np.inf
        tr = row[_A] + 2.0 * bd + row[_GAM] * pp
        total += row[_W] * point_energy(tr, d, dim, row[_TH], row[_V])
    return total


@njit
def _line_search(i, x, buf, m, dim, e0, g0, g1, g2, p0, p1, p2, prm):
    gp = g0 * p0 + g1 * p1 + g2 * p2
    if not gp < 0.0:
        return 0
    tmax = np.inf
    for r in range(m):
        row = buf[r]
        cp = row[_C0] * p0 + row[_C1] * p1
        if dim == 3:
            cp += row[_C2] * p2
        if cp < 0.0:
            tq = row[_D] / (-cp)
            if tq < tmax:
                tmax = tq
    t = 1.0
    if prm.safety * tmax < t:
        t = prm.safety * tmax
    for _ in range(prm.max_backtracks):
        et = patch_value(buf, m, dim, t * p0, t * p1, t * p2)
        if et < e0 and et <= e0 + prm.armijo * t * gp:
            x[i, 0] += t * p0
            x[i, 1] += t * p1
            if dim == 3:
                x[i, 2] += t * p2
            return 1
        t *= 0.5
    return 0


@njit
def update_node_2d(i, x, topo, tab, theta_c, v_c, prm, buf):
    """One damped Newton step for node ``i`` (2D). Returns 1 if it moved."""
    m = _terms_2d(i, x, topo, tab, theta_c, v_c, buf)
    e0 = 0.0
    g0 = 0.0
    g1 = 0.0
    h00 = 0.0
    h01 = 0.0
    h11 = 0.0
    for r in range(m):
        row = buf[r]
        e, a0, a1, b00, b01, b11 = point_derivs_2d(
            row[_A], row[_B0], row[_B1], row[_GAM], row[_D], row[_C0], row[_C1], row[_TH], row[_V]
        )
        w = row[_W]
        e0 += w * e
        g0 += w * a0
        g1 += w * a1
        h00 += w * b00
        h01 += w * b01
        h11 += w * b11
    # Newton direction, with a diagonal shift if H is not positive definite
    shift = 0.0
    tr = h00 + h11
    if not tr > 0.0:
        tr = 1.0
    p0 = -g0
    p1 = -g1
    for _ in range(8):
        a = h00 + shift
        c = h11 + shift
        det = a * c - h01 * h01
        if a > 0.0 and det > 1e-14 * a * c:
            p0 = -(c * g0 - h01 * g1) / det
            p1 = -(a * g1 - h01 * g0) / det
            break
        shift = 1e-6 * tr if shift == 0.0 else 10.0 * shift
        p0 = -g0 / tr
        p1 = -g1 / tr
    return _line_search(i, x, buf, m, 2, e0, g0, g1, 0.0, p0, p1, 0.0, prm)


@njit
def update_node_3d(i, x, topo, tab, theta_c, v_c, prm, buf):
    """One damped Newton step for node ``i`` (3D). Returns 1 if it moved."""
    m = _terms_3d(i, x, topo, tab, theta_c, v_c, buf)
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
        row = buf[r]
        e, a0, a1, a2, b00, b01, b02, b11, b12, b22 = point_derivs_3d(
            row[_A], row[_B0], row[_B1], row[_B2], row[_GAM], row[_D],
            row[_C0], row[_C1], row[_C2], row[_TH], row[_V],
        )
        w = row[_W]
        e0 += w * e
        g0 += w * a0
        g1 += w * a1
        g2 += w * a2
        h00 += w * b00
        h01 += w * b01
        h02 += w * b02
        h11 += w * b11
        h12 += w * b12
        h22 += w * b22
    tr = h00 + h11 + h22
    if not tr > 0.0:
        tr = 1.0
    p0 = -g0 / tr
    p1 = -g1 / tr
    p2 = -g2 / tr
    shift = 0.0
    for _ in range(8):
        # Cholesky of H + shift I
        l00 = h00 + shift
        if l00 > 0.0:
            l00 = math.sqrt(l00)
            l10 = h01 / l00
            l20 = h02 / l00
            r11 = h11 + shift - l10 * l10
            if r11 > 1e-14 * (h11 + shift):
                l11 = math.sqrt(r11)
                l21 = (h12 - l20 * l10) / l11
                r22 = h22 + shift - l20 * l20 - l21 * l21
                if r22 > 1e-14 * (h22 + shift):
                    l22 = math.sqrt(r22)
                    # solve L y = -g, then L^T p = y
                    y0 = -g0 / l00
                    y1 = (-g1 - l10 * y0) / l11
                    y2 = (-g2 - l20 * y0 - l21 * y1) / l22
                    p2 = y2 / l22
                    p1 = (y1 - l21 * p2) / l11
                    p0 = (y0 - l10 * p1 - l20 * p2) / l00
                    break
        shift = 1e-6 * tr if shift == 0.0 else 10.0 * shift
    return _line_search(i, x, buf, m, 3, e0, g0, g1, g2, p0, p1, p2, prm)


@njit_parallel
def sweep(x, topo, tab, dim, colour_ptr, colour_nodes, theta_c, v_c, prm, scratch, moved):
    """One Gauss-Seidel sweep over all colours; ``moved[chunk]`` counts moved nodes.

    ``scratch`` has shape ``(n_chunks, max_patch_points, N_TERMS)``; each colour is
    split into ``n_chunks`` contiguous chunks that run in parallel.
    """
    n_chunks = scratch.shape[0]
    for ch in range(n_chunks):
        moved[ch] = 0
    for col in range(colour_ptr.shape[0] - 1):
        start = colour_ptr[col]
        count = colour_ptr[col + 1] - start
        for ch in prange(n_chunks):
            lo = start + (count * ch) // n_chunks
            hi = start + (count * (ch + 1)) // n_chunks
            buf = scratch[ch]
            k = 0
            for ii in range(lo, hi):
                i = colour_nodes[ii]
                if dim == 2:
                    k += update_node_2d(i, x, topo, tab, theta_c, v_c, prm, buf)
                else:
                    k += update_node_3d(i, x, topo, tab, theta_c, v_c, prm, buf)
            moved[ch] += k


@njit_parallel
def laplacian_sweep(x, topo, tab, dim, colour_ptr, colour_nodes, n_chunks):
    """Gauss-Seidel sweep of plain neighbour averaging over the same adjacency.

    The node moves to the mean of the other vertices of its patch cells (each
    counted once per cell). This is the floor no node-local method can beat and
    is only used by the benchmarks; it does not guard validity.
    """
    for col in range(colour_ptr.shape[0] - 1):
        start = colour_ptr[col]
        count = colour_ptr[col + 1] - start
        for ch in prange(n_chunks):
            lo = start + (count * ch) // n_chunks
            hi = start + (count * (ch + 1)) // n_chunks
            for ii in range(lo, hi):
                i = colour_nodes[ii]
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
