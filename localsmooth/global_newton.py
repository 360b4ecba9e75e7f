r"""The paper's own algorithm: a global damped Newton method on ``I_h``.

Branets & Carey minimise ``I_h = sum_c sum_q sigma_q E_theta(S_q)`` over all free
node coordinates at once, with Newton steps on the assembled sparse Hessian and a
line search that keeps every ``det S`` positive. This module implements that method
on the functional, the quadrature tables and the per-cell parameters of the
node-local smoother (:class:`localsmooth.Smoother`), so that both methods can be
compared on the same meshes: they must reach the same minimum. It is a reference
and a baseline, not the fast path.

Derivatives of one quadrature point (docs/design.md section 2). With the cell's vertices
``x_a``, ``S = sum_a x_a h_a^T`` where ``h_a = W^{-T} g_a`` (``g_a`` the +1/-1
pattern of vertex ``a`` in the columns), so ``dS/dx_{a,i} = e_i h_a^T``. The
weighted point energy is a function of ``T = |S|_F^2`` and ``d = det S`` only,

.. math::

    F = \frac{N(T)}{d} + c_l\,d, \qquad N = c_a\,\varphi(T) + c_k, \qquad
    \varphi = T/2 \ (2D), \quad (T/3)^{3/2} \ (3D),

with ``ca, ck, cl`` those of :class:`~localsmooth.metric.evaluate.CellParams`. From
``dT/dS = 2 S`` and ``d(det S)/dS = cof S``:

* ``dT/dx_{a,i} = 2 (S h_a)_i``, ``dd/dx_{a,i} = (cof(S) h_a)_i``;
* ``d^2 T / dx_{a,i} dx_{b,k} = 2 delta_ik h_a.h_b``;
* ``d^2 d / dx_{a,i} dx_{b,k} = eps_ik (h_a x h_b)`` in 2D (``h_a x h_b`` the scalar
  cross product) and ``eps_ikp (S (h_a x h_b))_p`` in 3D;

and the chain rule through ``F(T, d)`` (``F_T = N'/d``, ``F_d = cl - N/d^2``,
``F_TT = N''/d``, ``F_Td = -N'/d^2``, ``F_dd = 2N/d^3``) gives the gradient and
Hessian of a cell with respect to all coordinates of its vertices
(:func:`cell_derivatives`). The kernel assembles them over the free nodes (fixed
nodes eliminated) into a gradient and a symmetric CSR matrix whose sparsity pattern
is built once per call (:func:`energy_derivatives`).

The iteration (:func:`newton`):

1. Direction. ``solver='direct'``: sparse LU (SuperLU) of ``H + lambda diag(H)``
   with symmetric ordering and diagonal pivots, so that the signs of the pivots are
   the inertia of the matrix. ``lambda = 0`` is tried first; while a pivot is not
   positive (``H`` not positive definite) or the matrix is singular, ``lambda`` is
   raised (Levenberg shift: a tenth of the last shift that was needed, at least
   ``1e-4``, then ten times more each try) until the factorisation proves the
   shifted matrix positive definite; ``p = -(H + lambda D)^{-1} g`` is then a
   descent direction. ``diag(H) > 0`` always holds, because each node's 2x2 / 3x3
   block is the (convex) node-patch Hessian. ``solver='cg'``: truncated Newton,
   conjugate gradients preconditioned with the inverses of those node blocks,
   stopped at the relative residual ``min(0.5, sqrt(|g| / |g_0|))`` (superlinear
   convergence) or at the first direction of non-positive curvature, returning the
   iterate so far (the preconditioned gradient if it happens at the first step):
   each CG iterate is a descent direction.
2. Barrier line search. ``det S_q(t)`` along the direction is a polynomial of degree
   ``n`` in ``t`` (quadratic in 2D, cubic in 3D); the first positive root over all
   points of the mesh (:func:`max_step`) bounds the step exactly, and the first
   trial step is ``min(1, safety * t_max)``, so every ``det S`` stays positive on
   the whole segment, not only at the trial point. The step is halved until the
   Armijo condition ``I_h(t) <= I_h(0) + 1e-4 t g.p`` holds with a strict decrease.
3. Stopping: after every iteration the record goes through the very rule of
   :meth:`Smoother.smooth` (``tol`` on ``Q_min``, ``energy_tol`` on ``I_h``,
   ``criterion``); an iteration whose line search finds no decrease is a fixed
   point (``'stationary'``).

Sliding or analytic boundary constraints and inverted input are refused.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np
from numba import prange

from ._jit import njit, njit_inline, njit_parallel
from .cells import DIM, N_VERTS, TABLES
from .driver import Smoother
from .errors import InvalidMeshError
from .metric import evaluate as evaluate_mod
from .metric.evaluate import monitor_chunks
from .metric.quality import QualityReport
from .options import CRITERIA, DEFAULTS
from .solve.newton import MAX_BACKTRACKS
from .solve.stopping import converged as converged_rule

SOLVERS = ("direct", "cg")
N_CHUNKS = 64  # fixed cell chunks of the parallel kernels (results independent of threads)


# ----------------------------------------------------------------------------
# kernels


@njit_inline
def _point_matrices(x, conn, c, t, q, tab, dim, verts, S):
    """Fill ``S`` (dim x dim) for point ``q`` of cell ``c`` and ``verts`` with the local
    vertices whose ``h`` is not zero; return their number. ``S`` is formed from
    vertex differences (``sum_a h_a = 0``), so it does not depend on a translation."""
    nv = tab.n_verts[t]
    m = 0
    for a in range(nv):
        nz = False
        for j in range(dim):
            if tab.h[t, q, a, j] != 0.0:
                nz = True
        if nz:
            verts[m] = a
            m += 1
    r0 = conn[c, verts[0]]
    for i in range(dim):
        for j in range(dim):
            s = 0.0
            for r in range(1, m):
                a = verts[r]
                s += (x[conn[c, a], i] - x[r0, i]) * tab.h[t, q, a, j]
            S[i, j] = s
    return m


@njit_inline
def _det_cof(S, dim, C):
    """``det S`` and its cofactor matrix ``C`` (``d det / dS = C``)."""
    if dim == 2:
        C[0, 0] = S[1, 1]
        C[0, 1] = -S[1, 0]
        C[1, 0] = -S[0, 1]
        C[1, 1] = S[0, 0]
        return S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    C[0, 0] = S[1, 1] * S[2, 2] - S[1, 2] * S[2, 1]
    C[0, 1] = S[1, 2] * S[2, 0] - S[1, 0] * S[2, 2]
    C[0, 2] = S[1, 0] * S[2, 1] - S[1, 1] * S[2, 0]
    C[1, 0] = S[0, 2] * S[2, 1] - S[0, 1] * S[2, 2]
    C[1, 1] = S[0, 0] * S[2, 2] - S[0, 2] * S[2, 0]
    C[1, 2] = S[0, 1] * S[2, 0] - S[0, 0] * S[2, 1]
    C[2, 0] = S[0, 1] * S[1, 2] - S[0, 2] * S[1, 1]
    C[2, 1] = S[0, 2] * S[1, 0] - S[0, 0] * S[1, 2]
    C[2, 2] = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    return S[0, 0] * C[0, 0] + S[0, 1] * C[0, 1] + S[0, 2] * C[0, 2]


@njit_inline
def _cell_derivs(x, conn, c, t, tab, dim, ca, ck, cl, g, goff, H, hoff, L, S, C, verts, sv, cv):
    """Add value, gradient and Hessian of ``sum_q sigma_q E_theta`` of cell ``c`` with
    respect to its ``L = n_verts * dim`` vertex coordinates (local index ``a * dim + i``)
    into ``g[goff:goff + L]`` and ``H[hoff:hoff + L * L]`` (row-major; both zeroed by
    the caller). Returns the energy, ``inf`` if a point has ``det S <= 0``.
    The Hessian is computed on its upper triangle and mirrored: exactly symmetric."""
    e = 0.0
    for q in range(tab.n_q[t]):
        m = _point_matrices(x, conn, c, t, q, tab, dim, verts, S)
        T = 0.0
        for i in range(dim):
            for j in range(dim):
                T += S[i, j] * S[i, j]
        d = _det_cof(S, dim, C)
        if not d > 0.0:
            return np.inf
        if dim == 2:
            phi = 0.5 * T
            dphi = 0.5
            ddphi = 0.0
        else:
            f = T * (1.0 / 3.0)
            sf = math.sqrt(f)
            phi = f * sf
            dphi = 0.5 * sf
            ddphi = (1.0 / 12.0) / sf
        idd = 1.0 / d
        n_ = ca * phi + ck
        e += n_ * idd + cl * d
        f_t = ca * dphi * idd
        f_d = cl - n_ * idd * idd
        f_tt = ca * ddphi * idd
        f_td = -ca * dphi * idd * idd
        f_dd = 2.0 * n_ * idd * idd * idd
        for r in range(m):
            a = verts[r]
            for i in range(dim):
                s1 = 0.0
                s2 = 0.0
                for j in range(dim):
                    s1 += S[i, j] * tab.h[t, q, a, j]
                    s2 += C[i, j] * tab.h[t, q, a, j]
                sv[r, i] = 2.0 * s1  # dT / dx_{a,i}
                cv[r, i] = s2  # dd / dx_{a,i}
                g[goff + a * dim + i] += f_t * sv[r, i] + f_d * cv[r, i]
        for r in range(m):
            a = verts[r]
            for s in range(r, m):
                b = verts[s]
                hab = 0.0
                for j in range(dim):
                    hab += tab.h[t, q, a, j] * tab.h[t, q, b, j]
                # second derivative of det: antisymmetric in (i, k)
                if dim == 2:
                    w0 = tab.h[t, q, a, 0] * tab.h[t, q, b, 1] - tab.h[t, q, a, 1] * tab.h[t, q, b, 0]
                    w1 = 0.0
                    w2 = 0.0
                else:
                    x0 = tab.h[t, q, a, 1] * tab.h[t, q, b, 2] - tab.h[t, q, a, 2] * tab.h[t, q, b, 1]
                    x1 = tab.h[t, q, a, 2] * tab.h[t, q, b, 0] - tab.h[t, q, a, 0] * tab.h[t, q, b, 2]
                    x2 = tab.h[t, q, a, 0] * tab.h[t, q, b, 1] - tab.h[t, q, a, 1] * tab.h[t, q, b, 0]
                    w0 = S[0, 0] * x0 + S[0, 1] * x1 + S[0, 2] * x2
                    w1 = S[1, 0] * x0 + S[1, 1] * x1 + S[1, 2] * x2
                    w2 = S[2, 0] * x0 + S[2, 1] * x1 + S[2, 2] * x2
                for i in range(dim):
                    k0 = i if s == r else 0
                    for k in range(k0, dim):
                        val = (f_tt * sv[r, i] * sv[s, k]
                               + f_td * (sv[r, i] * cv[s, k] + cv[r, i] * sv[s, k])
                               + f_dd * cv[r, i] * cv[s, k])
                        if i == k:
                            val += 2.0 * f_t * hab
                        elif dim == 2:
                            val += f_d * (w0 if i == 0 else -w0)
                        else:
                            # eps_{ikp} w_p
                            if i == 0 and k == 1:
                                dd2 = w2
                            elif i == 1 and k == 2:
                                dd2 = w0
                            elif i == 2 and k == 0:
                                dd2 = w1
                            elif i == 1 and k == 0:
                                dd2 = -w2
                            elif i == 2 and k == 1:
                                dd2 = -w0
                            else:  # i == 0, k == 2
                                dd2 = -w1
                            val += f_d * dd2
                        A = a * dim + i
                        B = b * dim + k
                        H[hoff + A * L + B] += val
                        if A != B:
                            H[hoff + B * L + A] += val
    return e


@njit_parallel
def cell_kernel(x, conn, ctype, tab, dim, cp, goff, hoff, gloc, hloc, energy):
    """Per cell ``c``: energy, local gradient (``gloc[goff[c]:goff[c+1]]``) and local
    Hessian (``hloc[hoff[c]:hoff[c+1]]``, row-major ``L x L``) of
    ``sum_q sigma_q E_theta``, in parallel over fixed chunks of cells."""
    n = conn.shape[0]
    for ch in prange(N_CHUNKS):
        S = np.zeros((3, 3))
        C = np.zeros((3, 3))
        verts = np.zeros(8, np.int64)
        sv = np.zeros((8, 3))
        cv = np.zeros((8, 3))
        for c in range((n * ch) // N_CHUNKS, (n * (ch + 1)) // N_CHUNKS):
            t = ctype[c]
            L = tab.n_verts[t] * dim
            for k in range(goff[c], goff[c + 1]):
                gloc[k] = 0.0
            for k in range(hoff[c], hoff[c + 1]):
                hloc[k] = 0.0
            ca, ck, cl = evaluate_mod.coef(cp, c, t)
            energy[c] = _cell_derivs(x, conn, c, t, tab, dim, ca, ck, cl,
                                     gloc, goff[c], hloc, hoff[c], L, S, C, verts, sv, cv)


@njit
def _scatter(goff, hoff, gdof, hpos, gloc, hloc, grad, data):
    """Sum the local gradients and Hessians into the free-node gradient and the CSR data."""
    grad[:] = 0.0
    data[:] = 0.0
    for k in range(gdof.shape[0]):
        r = gdof[k]
        if r >= 0:
            grad[r] += gloc[k]
    for k in range(hpos.shape[0]):
        p = hpos[k]
        if p >= 0:
            data[p] += hloc[k]


@njit
def _pattern_keys(goff, hoff, gdof, n_dof, keys):
    """``row * n_dof + col`` of every local Hessian entry, -1 where a row or column is fixed."""
    for c in range(goff.shape[0] - 1):
        L = goff[c + 1] - goff[c]
        for A in range(L):
            ra = gdof[goff[c] + A]
            for B in range(L):
                rb = gdof[goff[c] + B]
                keys[hoff[c] + A * L + B] = ra * n_dof + rb if (ra >= 0 and rb >= 0) else -1


@njit
def _poly(c0, c1, c2, c3, t):
    return c0 + t * (c1 + t * (c2 + t * c3))


@njit
def first_positive_root(c0, c1, c2, c3, tcap):
    """Smallest ``t`` in ``(0, tcap]`` with ``c0 + c1 t + c2 t^2 + c3 t^3 <= 0``, given
    ``c0 > 0``; ``tcap`` if there is none. The interval is split at the critical points
    (roots of the derivative), the polynomial is monotone on each piece, and the first
    piece whose right end is not positive is bisected; the value returned is the last
    bisection point where the polynomial is still positive (so it is feasible)."""
    # critical points: roots of c1 + 2 c2 t + 3 c3 t^2 in (0, tcap)
    r1 = tcap
    r2 = tcap
    a2 = 3.0 * c3
    a1 = 2.0 * c2
    a0 = c1
    if a2 == 0.0:
        if a1 != 0.0:
            r1 = -a0 / a1
    else:
        disc = a1 * a1 - 4.0 * a2 * a0
        if disc >= 0.0:
            sq = math.sqrt(disc)
            qq = -0.5 * (a1 + sq) if a1 >= 0.0 else -0.5 * (a1 - sq)
            r1 = qq / a2
            r2 = a0 / qq if qq != 0.0 else r1
    if r1 > r2:
        r1, r2 = r2, r1
    lo = 0.0
    for k in range(3):
        hi = r1 if k == 0 else (r2 if k == 1 else tcap)
        if not (hi > lo and hi <= tcap):
            continue
        if _poly(c0, c1, c2, c3, hi) <= 0.0:
            for _ in range(200):
                mid = 0.5 * (lo + hi)
                if not (lo < mid < hi):
                    break
                if _poly(c0, c1, c2, c3, mid) > 0.0:
                    lo = mid
                else:
                    hi = mid
            return lo
        lo = hi
    return tcap


@njit_parallel
def step_kernel(x, p, conn, ctype, tab, dim, tcap, out):
    """``out[chunk]`` = the first ``t`` in ``(0, tcap]`` at which some ``det S_q`` of the
    chunk's cells vanishes along ``x + t p`` (``tcap`` if none): ``det(S0 + t D)`` is
    ``d0 + t cof(S0):D + t^2 det D`` in 2D and ``d0 + t cof(S0):D + t^2 cof(D):S0 +
    t^3 det D`` in 3D."""
    n = conn.shape[0]
    for ch in prange(out.shape[0]):
        S = np.zeros((3, 3))
        C = np.zeros((3, 3))
        D = np.zeros((3, 3))
        CD = np.zeros((3, 3))
        verts = np.zeros(8, np.int64)
        best = tcap
        for c in range((n * ch) // out.shape[0], (n * (ch + 1)) // out.shape[0]):
            t = ctype[c]
            for q in range(tab.n_q[t]):
                m = _point_matrices(x, conn, c, t, q, tab, dim, verts, S)
                for i in range(dim):
                    for j in range(dim):
                        s = 0.0
                        for r in range(m):
                            a = verts[r]
                            s += p[conn[c, a], i] * tab.h[t, q, a, j]
                        D[i, j] = s
                d0 = _det_cof(S, dim, C)
                dd = _det_cof(D, dim, CD)
                c1 = 0.0
                c2 = 0.0
                for i in range(dim):
                    for j in range(dim):
                        c1 += C[i, j] * D[i, j]
                        c2 += CD[i, j] * S[i, j]
                if dim == 2:
                    r_ = first_positive_root(d0, c1, dd, 0.0, best)
                else:
                    r_ = first_positive_root(d0, c1, c2, dd, best)
                if r_ < best:
                    best = r_
                if not d0 > 0.0:
                    best = 0.0
        out[ch] = best


# ----------------------------------------------------------------------------
# Python level


def _offsets(ctype, dim):
    L = N_VERTS[ctype] * dim
    goff = np.zeros(ctype.size + 1, np.int64)
    np.cumsum(L, out=goff[1:])
    hoff = np.zeros(ctype.size + 1, np.int64)
    np.cumsum(L * L, out=hoff[1:])
    return goff, hoff


def cell_derivatives(vertices, code: int, theta: float = 0.5, v: float = 1.0):
    """Value, gradient and Hessian of ``sum_q sigma_q E_theta`` of one cell.

    ``vertices``: ``(n_verts, dim)`` coordinates in meshio order; ``code``: a cell code
    of :mod:`localsmooth.cells` (``HEX_BOUND`` for the 64-matrix hexahedron
    rule). Returns ``(energy, gradient (n_verts * dim,), hessian (L, L))`` with the
    coordinates ordered vertex by vertex; the energy is ``inf`` (and the derivatives
    meaningless) if the cell is inverted at a point.
    """
    code = int(code)
    if not 0 <= code < N_VERTS.size:
        raise ValueError(f"unknown cell code {code}")
    x = np.ascontiguousarray(vertices, dtype=np.float64)
    nv, dim = int(N_VERTS[code]), int(DIM[code])
    if x.shape != (nv, dim):
        raise ValueError(f"cell type {code} needs vertices of shape ({nv}, {dim}), got {x.shape}")
    conn = np.full((1, 8), -1, np.int64)
    conn[0, :nv] = np.arange(nv)
    ctype = np.array([code], np.int64)
    cp = evaluate_mod.cell_params(np.array([theta], float), np.array([v], float), TABLES.sigma[ctype])
    goff, hoff = _offsets(ctype, dim)
    gloc = np.empty(goff[-1])
    hloc = np.empty(hoff[-1])
    energy = np.empty(1)
    cell_kernel(x, conn, ctype, TABLES, dim, cp, goff, hoff, gloc, hloc, energy)
    L = nv * dim
    return float(energy[0]), gloc, hloc.reshape(L, L)


def max_step(points, direction, conn, ctype, tcap: float = 1.0) -> float:
    """Largest ``t <= tcap`` such that every ``det S_q`` stays positive on the whole
    segment ``points + s direction``, ``0 <= s <= t`` (exact up to the bisection of the
    first root; see :func:`first_positive_root`). ``conn``/``ctype`` as in
    :class:`~localsmooth.topology.adjacency.Topology`."""
    x = np.ascontiguousarray(points, dtype=np.float64)
    p = np.ascontiguousarray(direction, dtype=np.float64)
    out = np.empty(N_CHUNKS)
    step_kernel(x, p, np.ascontiguousarray(conn, np.int64), np.ascontiguousarray(ctype, np.int64),
                TABLES, x.shape[1], float(tcap), out)
    return float(out.min())


class Assembly(NamedTuple):
    """``I_h``, its gradient and its Hessian with respect to the free node coordinates.

    Degree of freedom ``k * dim + i`` is coordinate ``i`` of node ``nodes[k]`` (caller's
    numbering).
    """

    energy: float
    gradient: np.ndarray  # (n_free * dim,)
    hessian: object  # scipy.sparse.csr_matrix, symmetric
    nodes: np.ndarray  # (n_free,) caller's ids of the free nodes


class _System:
    """Sparsity pattern and buffers of the global Hessian of one smoother (internal numbering)."""

    def __init__(self, smoother: Smoother):
        topo = smoother.topology
        dim = smoother.model.dim
        self.dim = dim
        self.topo = topo
        moving = smoother.free[smoother.node_order]
        self.free_nodes = np.flatnonzero(moving)  # internal ids
        n_free = self.free_nodes.size
        self.n_dof = n_free * dim
        rank = np.full(moving.size, -1, np.int64)
        rank[self.free_nodes] = np.arange(n_free)
        self.goff, self.hoff = _offsets(topo.ctype, dim)
        nv = N_VERTS[topo.ctype]
        # dof of every local coordinate (cell by cell, vertex by vertex)
        cell_of = np.repeat(np.arange(topo.ctype.size), nv * dim)
        local = np.arange(self.goff[-1]) - self.goff[cell_of]
        node = topo.conn[cell_of, local // dim]
        r = rank[node]
        self.gdof = np.where(r >= 0, r * dim + local % dim, -1).astype(np.int64)
        keys = np.empty(self.hoff[-1], np.int64)
        _pattern_keys(self.goff, self.hoff, self.gdof, self.n_dof, keys)
        valid = keys >= 0
        uniq, inv = np.unique(keys[valid], return_inverse=True)
        self.hpos = np.full(keys.size, -1, np.int64)
        self.hpos[valid] = inv.ravel()
        rows = uniq // max(self.n_dof, 1)
        self.indices = (uniq % max(self.n_dof, 1)).astype(np.int32 if self.n_dof < 2**31 else np.int64)
        self.indptr = np.zeros(self.n_dof + 1, self.indices.dtype)
        np.cumsum(np.bincount(rows, minlength=self.n_dof), out=self.indptr[1:])
        self.gloc = np.empty(self.goff[-1])
        self.hloc = np.empty(self.hoff[-1])
        self.cell_energy = np.empty(topo.ctype.size)

    def assemble(self, x, cp):
        """``(I_h, gradient, CSR Hessian)`` at internal coordinates ``x``."""
        import scipy.sparse as sp

        t = self.topo
        cell_kernel(x, t.conn, t.ctype, TABLES, self.dim, cp, self.goff, self.hoff, self.gloc, self.hloc,
                    self.cell_energy)
        grad = np.empty(self.n_dof)
        data = np.empty(self.indices.size)
        _scatter(self.goff, self.hoff, self.gdof, self.hpos, self.gloc, self.hloc, grad, data)
        H = sp.csr_matrix((data, self.indices, self.indptr), shape=(self.n_dof, self.n_dof))
        return float(self.cell_energy.sum()), grad, H

    def expand(self, p):
        """Per-node displacement array (internal numbering) of a free-dof vector."""
        out = np.zeros((self.topo.node_ptr.size - 1, self.dim))
        out[self.free_nodes] = p.reshape(-1, self.dim)
        return out


def _check_smoother(smoother):
    if not isinstance(smoother, Smoother):
        raise TypeError(f"expected a localsmooth.Smoother, got {type(smoother).__name__}")
    cls = smoother.node_class[smoother.free]
    bad = np.unique(cls[cls != "interior"])
    if bad.size or smoother._projectors:
        raise ValueError(
            "the reference Newton method handles fixed boundaries only; this smoother has sliding or "
            f"analytic constraints ({', '.join(map(str, bad)) or 'projectors'}): build it with boundary='fixed' "
            "and no geometry")


def energy_derivatives(smoother: Smoother, points=None, *, theta=DEFAULTS.theta,
                       target=DEFAULTS.target) -> Assembly:
    """``I_h`` with its gradient and sparse Hessian over the free nodes of ``smoother``
    at ``points`` (default: the model's points), with ``theta`` and ``target`` as in
    :meth:`Smoother.smooth` (the target sizes are taken at ``points``)."""
    _check_smoother(smoother)
    x = smoother._points(points)
    th, _ = smoother._theta(theta)
    v = smoother._target(x, target)
    cp = evaluate_mod.cell_params(th, v, TABLES.sigma[smoother.topology.ctype], ctype=smoother.topology.ctype)
    system = _System(smoother)
    e, g, H = system.assemble(x, cp)
    s = smoother._scale  # derivatives in the internal frame, x_internal = (x - shift) / s
    if s != 1.0:
        g, H = g / s, H / (s * s)
    return Assembly(e, g, H, smoother.node_order[system.free_nodes])


@dataclass(frozen=True)
class NewtonRecord:
    """State after one Newton iteration (iteration 0 is the input mesh)."""

    iteration: int
    q_min: float  # min Q_theta over all quadrature points
    q0_min: float  # min Q_0
    det_min: float  # min det S
    energy: float  # I_h
    grad_norm: float  # Euclidean norm of the gradient of I_h over the free coordinates
    step: float  # accepted step length t (0: the line search found no decrease)
    shift: float  # Levenberg shift lambda used for the direction (direct solver)
    linear_iterations: int  # factorisations (direct) or CG iterations (cg)
    moved: int  # free nodes whose coordinates changed
    seconds: float  # wall time of the iteration (assembly, solve, line search, monitor)
    phase: str = "smooth"  # always the barrier form (shared stopping rule of Smoother)


NEWTON_FIELDS = tuple(NewtonRecord.__dataclass_fields__)


@dataclass(frozen=True, eq=False)
class NewtonResult:
    """Outcome of :func:`newton` (the fields of :class:`~localsmooth.SmoothResult` that apply)."""

    points: np.ndarray  # in the caller's numbering and layout
    history: tuple  # NewtonRecord per iteration, 0 = input
    converged: bool
    reason: str  # 'qmin', 'energy', 'both', 'stationary', 'max_iter', 'callback', 'interrupted', 'no_free_nodes'
    before: QualityReport
    after: QualityReport
    model: object = None
    input_points: np.ndarray | None = None

    @property
    def iterations(self) -> int:
        return len(self.history) - 1

    @property
    def valid(self) -> bool:
        return self.after.n_inverted_points == 0

    def history_arrays(self) -> dict:
        """The history as a dict of NumPy arrays, one per field."""
        return {f: np.array([getattr(r, f) for r in self.history]) for f in NEWTON_FIELDS}


def _spd_factor(A):
    """SuperLU of the symmetric ``A`` with symmetric ordering and diagonal pivots, and
    whether it proves ``A`` positive definite (all pivots positive)."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import splu

    # A is symmetric: its CSR arrays are those of its CSC form
    csc = sp.csc_matrix((A.data, A.indices, A.indptr), shape=A.shape)
    try:
        lu = splu(csc, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
    except RuntimeError:  # exactly singular
        return None, False
    pivots = lu.U.diagonal()
    spd = bool(np.array_equal(lu.perm_r, lu.perm_c) and np.all(pivots > 0.0) and np.all(np.isfinite(pivots)))
    return lu, spd


def _direct_direction(H, g, last_shift):
    """Newton direction with a Levenberg shift (module docstring); returns
    ``(p, shift, factorisations)``."""
    import scipy.sparse as sp

    diag = H.diagonal()
    scale = np.where(diag > 0.0, diag, max(float(np.abs(diag).max(initial=0.0)), 1e-300))
    shift = 0.0
    for k in range(40):
        A = H if shift == 0.0 else (H + sp.diags(shift * scale, format="csr")).tocsr()
        if shift != 0.0:
            A.sort_indices()
        lu, spd = _spd_factor(A)
        if spd:
            p = lu.solve(-g)
            if np.all(np.isfinite(p)) and g @ p < 0.0:
                return p, shift, k + 1
        shift = max(1e-4, 0.1 * last_shift) if shift == 0.0 else 10.0 * shift
    return -g / scale, np.inf, 40


def _node_blocks(H, dim, n_nodes):
    """Inverses of the ``dim x dim`` diagonal node blocks of ``H`` (the inverse diagonal
    where a block is not positive definite)."""
    B = np.zeros((n_nodes, dim, dim))
    rows = np.arange(n_nodes) * dim
    for i in range(dim):
        for j in range(dim):
            # entry (k dim + i, k dim + j) is element k dim + min(i, j) of diagonal j - i
            B[:, i, j] = H.diagonal(j - i)[rows + min(i, j)]
    try:
        np.linalg.cholesky(B)
        return np.linalg.inv(B)
    except np.linalg.LinAlgError:
        pass
    ok = np.array([np.all(np.linalg.eigvalsh(b) > 0.0) for b in B])
    inv = np.zeros_like(B)
    inv[ok] = np.linalg.inv(B[ok])
    d = np.abs(np.diagonal(B[~ok], axis1=1, axis2=2))
    inv[~ok] = np.eye(dim)[None] / np.where(d > 0.0, d, 1.0)[:, :, None]
    return inv


@njit_inline
def _block_solve(minv, r, z, nb, dim):
    """``z = M^{-1} r`` with the block-Jacobi preconditioner's node block inverses ``minv``."""
    for b in range(nb):
        for i in range(dim):
            s = 0.0
            for j in range(dim):
                s += minv[b, i, j] * r[b * dim + j]
            z[b * dim + i] = s


@njit
def _pcg(data, indices, indptr, minv, g, eta, maxiter, p):
    """Block-Jacobi preconditioned CG on ``H p = -g`` from ``p = 0`` (CSR ``H``, node
    block inverses ``minv``), stopped at ``|r| <= eta |g|`` or at the first direction
    of non-positive curvature (then ``p`` is the iterate so far, or the preconditioned
    gradient at the first step). Returns the number of iterations. Serial: on few,
    shared cores the start of a parallel region per product costs more than it saves
    (measured), and the result cannot depend on the number of threads."""
    n = g.size
    dim = minv.shape[1]
    nb = n // dim
    r = np.empty(n)
    z = np.empty(n)
    d = np.empty(n)
    hd = np.empty(n)
    gg = 0.0
    for k in range(n):
        r[k] = -g[k]
        p[k] = 0.0
        gg += g[k] * g[k]
    tol2 = eta * eta * gg
    _block_solve(minv, r, z, nb, dim)
    rz = 0.0
    for k in range(n):
        d[k] = z[k]
        rz += r[k] * z[k]
    for it in range(maxiter):
        for row in range(n):
            s = 0.0
            for e in range(indptr[row], indptr[row + 1]):
                s += data[e] * d[indices[e]]
            hd[row] = s
        curv = 0.0
        for k in range(n):
            curv += d[k] * hd[k]
        if not curv > 0.0:
            if it == 0:
                for k in range(n):
                    p[k] = z[k]
            return it + 1
        alpha = rz / curv
        rr = 0.0
        for k in range(n):
            p[k] += alpha * d[k]
            r[k] -= alpha * hd[k]
            rr += r[k] * r[k]
        if rr <= tol2:
            return it + 1
        _block_solve(minv, r, z, nb, dim)
        rz_new = 0.0
        for k in range(n):
            rz_new += r[k] * z[k]
        beta = rz_new / rz
        for k in range(n):
            d[k] = z[k] + beta * d[k]
        rz = rz_new
    return maxiter


def _cg_direction(H, g, dim, eta, maxiter):
    """Truncated Newton direction by block-Jacobi preconditioned CG (module docstring);
    returns ``(p, iterations)``."""
    minv = np.ascontiguousarray(_node_blocks(H, dim, g.size // dim))
    p = np.empty_like(g)
    it = _pcg(H.data, H.indices, H.indptr, minv, g, float(eta), int(maxiter), p)
    return p, int(it)


def newton(
    smoother: Smoother,
    points=None,
    *,
    theta=DEFAULTS.theta,
    target=DEFAULTS.target,
    max_iter: int = DEFAULTS.max_iterations,
    tol: float = DEFAULTS.tol,
    energy_tol: float = DEFAULTS.energy_tol,
    criterion: str = DEFAULTS.criterion,
    solver: str = "direct",
    callback: Callable[[NewtonRecord], object] | None = None,
    safety: float = DEFAULTS.safety,
    cg_maxiter: int | None = None,
) -> NewtonResult:
    """Minimise ``I_h`` over the free nodes of ``smoother`` by global damped Newton.

    The paper's algorithm, as described in the module docstring: the sparse Hessian
    of ``I_h`` assembled from the cell kernels, a direct (``solver='direct'``, the
    default: SuperLU with a Levenberg shift until the factorisation proves the
    matrix positive definite) or truncated preconditioned CG (``solver='cg'``) solve,
    the exact barrier line search with Armijo backtracking, and the stopping rules of
    :meth:`Smoother.smooth` (``tol``, ``energy_tol``, ``criterion``; ``tol=0`` runs
    ``max_iter`` iterations unless a line search finds no decrease). ``theta`` and
    ``target`` are those of :meth:`Smoother.smooth`. ``callback(record)`` is called
    after every iteration; returning ``False`` stops the run.

    Raises :class:`ValueError` for a smoother with sliding or analytic constraints
    and :class:`~localsmooth.InvertedCellsError` for inverted input (untangling is
    not part of this method).
    """
    if criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {CRITERIA}, got {criterion!r}")
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
    if int(max_iter) < 0:
        raise ValueError("max_iter must be >= 0")
    if tol < 0 or energy_tol < 0:
        raise ValueError("tolerances must be >= 0")
    if not 0 < safety < 1:
        raise ValueError("safety must lie in (0, 1)")
    _check_smoother(smoother)
    m = smoother.model
    dim = m.dim
    topo = smoother.topology
    x = smoother._points(points)
    th, th_scalar = smoother._theta(theta)
    v = smoother._target(x, target)
    before = smoother._report(x, th, v, th_scalar)[0]
    if before.n_inverted_points:
        raise smoother.inverted_error(before)
    cp = evaluate_mod.cell_params(th, v, TABLES.sigma[topo.ctype], ctype=topo.ctype)
    system = _System(smoother)
    monitor = np.empty((monitor_chunks(topo.conn.shape[0]), 5))

    def observe(xx):
        evaluate_mod.monitor_cells(xx, topo.conn, topo.ctype, TABLES, dim, cp, 0.0, monitor)
        return (float(monitor[:, 0].min()), float(monitor[:, 1].min()), float(monitor[:, 2].min()),
                int(monitor[:, 3].sum()), float(monitor[:, 4].sum()))

    t0 = time.perf_counter()
    _, g, H = system.assemble(x, cp)
    qmin, q0min, dmin, _, e_cur = observe(x)
    g0_norm = float(np.linalg.norm(g))
    unit, s = smoother._unit, smoother._scale  # records in the caller's units
    history = [NewtonRecord(0, qmin, q0min, dmin * unit, e_cur, g0_norm / s, 0.0, 0.0, 0, 0, time.perf_counter() - t0)]
    reason, converged = "max_iter", False
    if system.n_dof == 0:
        reason, converged, max_iter = "no_free_nodes", True, 0
    last_shift = 0.0
    maxcg = int(cg_maxiter) if cg_maxiter is not None else max(system.n_dof, 1)
    try:
        for k in range(1, int(max_iter) + 1):
            t_start = time.perf_counter()
            gnorm = float(np.linalg.norm(g))
            if solver == "direct":
                p, shift, n_lin = _direct_direction(H, g, last_shift)
                if shift > 0.0 and np.isfinite(shift):
                    last_shift = shift
            else:
                shift = 0.0
                eta = min(0.5, math.sqrt(gnorm / g0_norm)) if g0_norm > 0 else 0.5
                p, n_lin = _cg_direction(H, g, dim, eta, maxcg)
            gp = float(g @ p)
            P = system.expand(p)
            step, moved = 0.0, 0
            if gp < 0.0:
                tcap = 1.0 / safety
                out = np.empty(N_CHUNKS)
                step_kernel(x, P, topo.conn, topo.ctype, TABLES, dim, tcap, out)
                t = min(1.0, safety * float(out.min()))
                for _ in range(MAX_BACKTRACKS):
                    if not t > 0.0:
                        break
                    xt = x + t * P
                    qmin_t, q0_t, dmin_t, ninv_t, e_t = observe(xt)
                    if ninv_t == 0 and e_t < e_cur and e_t <= e_cur + 1e-4 * t * gp:
                        moved = int(np.count_nonzero(np.any(xt[system.free_nodes] != x[system.free_nodes], axis=1)))
                        x = xt
                        step = t
                        e_cur = e_t
                        qmin, q0min, dmin = qmin_t, q0_t, dmin_t
                        break
                    t *= 0.5
            if step > 0.0:
                _, g, H = system.assemble(x, cp)
            rec = NewtonRecord(k, qmin, q0min, dmin * unit, e_cur, float(np.linalg.norm(g)) / s, step, float(shift),
                               int(n_lin), moved, time.perf_counter() - t_start)
            history.append(rec)
            if callback is not None and callback(rec) is False:
                reason = "callback"
                break
            stop = converged_rule(history[-1], history[-2], criterion, tol, energy_tol)
            if stop:
                reason, converged = stop, True
                break
    except KeyboardInterrupt:
        reason = "interrupted"
    after = smoother._report(x, th, v, th_scalar)[0]
    out_points = smoother._caller_points(x, points)
    start = m.points if points is None else np.asarray(points)
    if not np.all(np.isfinite(out_points)):
        raise InvalidMeshError("the Newton iteration produced non-finite coordinates")
    return NewtonResult(out_points, tuple(history), converged, reason, before, after, m, start)
