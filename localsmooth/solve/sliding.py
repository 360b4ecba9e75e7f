"""Boundary nodes that slide: tangent-space Newton steps projected onto the
ORIGINAL boundary geometry (docs/design.md section 5).

A sliding node takes the same patch energy, gradient and Hessian as a free node,
restricted to the tangent space of its constraint (a 1D curve or a 2D surface):
``p = T (T^T H T)^{-1} (-T^T g)``. Each trial point ``x + t p`` is projected back
onto the constraint and the patch energy is evaluated exactly at the projected
displacement (``det S`` is affine and ``tr(S^T S)`` quadratic in any displacement),
so the Armijo test and, in the barrier form, the validity of every cell hold after
projection; an infeasible projected step is shortened or rejected.

Constraints, per node (``Constraints.kind``):

* ``POLYLINE``: a chain of segments of the original boundary (2D) or of a ridge
  (3D); the projection walks from the node's current segment to neighbouring ones
  but never through a corner node;
* ``SURFACE``: the original boundary triangulation (quads split in two) of the
  node's surface patch (bounded by ridges); the projection walks over triangles
  sharing a vertex with the current one, within the patch;
* ``ANALYTIC``: a line, circle, plane, sphere or cylinder (``localsmooth.geometry``),
  projected in closed form;
* ``CALLABLE``: a Python function projecting points onto the user's geometry. Such
  nodes are skipped by the compiled sweep and updated afterwards, one by one, by
  :func:`callable_sweep` (the same step, with the tangent space taken from the
  projector's finite-difference Jacobian).
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import njit, njit_inline, njit_leaf
from ..cells import F_MIXED_2D, F_MIXED_3D
from ..topology.constraints import (  # noqa: F401
    ANALYTIC,
    CALLABLE,
    POLYLINE,
    SURFACE,
    UNCONSTRAINED,
    Constraints,
)
from .newton import first_step, patch_value
from .terms import ROW_D, node_terms_2d, node_terms_3d

# ----------------------------------------------------------------------------
# small vector helpers (3-tuples; 2D points have a zero third coordinate)


@njit_leaf
def _normalize(a0, a1, a2):
    n = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    if n > 0.0:
        return a0 / n, a1 / n, a2 / n
    return 0.0, 0.0, 0.0


@njit_leaf
def _perp_basis(n0, n1, n2):
    """Two orthonormal vectors orthogonal to the unit vector ``n``."""
    if abs(n0) < 0.9:
        h0, h1, h2 = 1.0, 0.0, 0.0
    else:
        h0, h1, h2 = 0.0, 1.0, 0.0
    dt = h0 * n0 + h1 * n1 + h2 * n2
    a0, a1, a2 = _normalize(h0 - dt * n0, h1 - dt * n1, h2 - dt * n2)
    return a0, a1, a2, n1 * a2 - n2 * a1, n2 * a0 - n0 * a2, n0 * a1 - n1 * a0


@njit_leaf
def _seg_closest(gx, a, b, y0, y1, y2):
    d0 = gx[b, 0] - gx[a, 0]
    d1 = gx[b, 1] - gx[a, 1]
    d2 = gx[b, 2] - gx[a, 2]
    ll = d0 * d0 + d1 * d1 + d2 * d2
    u = ((y0 - gx[a, 0]) * d0 + (y1 - gx[a, 1]) * d1 + (y2 - gx[a, 2]) * d2) / ll
    u = min(1.0, max(0.0, u))
    p0 = gx[a, 0] + u * d0
    p1 = gx[a, 1] + u * d1
    p2 = gx[a, 2] + u * d2
    return (y0 - p0) ** 2 + (y1 - p1) ** 2 + (y2 - p2) ** 2, p0, p1, p2, u


@njit_leaf
def _tri_closest(gx, ia, ib, ic, p0, p1, p2):
    """Closest point of triangle (ia, ib, ic) to p (Voronoi regions of the triangle)."""
    a0, a1, a2 = gx[ia, 0], gx[ia, 1], gx[ia, 2]
    ab0, ab1, ab2 = gx[ib, 0] - a0, gx[ib, 1] - a1, gx[ib, 2] - a2
    ac0, ac1, ac2 = gx[ic, 0] - a0, gx[ic, 1] - a1, gx[ic, 2] - a2
    ap0, ap1, ap2 = p0 - a0, p1 - a1, p2 - a2
    d1 = ab0 * ap0 + ab1 * ap1 + ab2 * ap2
    d2 = ac0 * ap0 + ac1 * ap1 + ac2 * ap2
    if d1 <= 0.0 and d2 <= 0.0:
        v, w = 0.0, 0.0
    else:
        bp0, bp1, bp2 = p0 - gx[ib, 0], p1 - gx[ib, 1], p2 - gx[ib, 2]
        d3 = ab0 * bp0 + ab1 * bp1 + ab2 * bp2
        d4 = ac0 * bp0 + ac1 * bp1 + ac2 * bp2
        cp0, cp1, cp2 = p0 - gx[ic, 0], p1 - gx[ic, 1], p2 - gx[ic, 2]
        d5 = ab0 * cp0 + ab1 * cp1 + ab2 * cp2
        d6 = ac0 * cp0 + ac1 * cp1 + ac2 * cp2
        vc = d1 * d4 - d3 * d2
        vb = d5 * d2 - d1 * d6
        va = d3 * d6 - d5 * d4
        if d3 >= 0.0 and d4 <= d3:
            v, w = 1.0, 0.0
        elif d6 >= 0.0 and d5 <= d6:
            v, w = 0.0, 1.0
        elif vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
            v, w = d1 / (d1 - d3), 0.0
        elif vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
            v, w = 0.0, d2 / (d2 - d6)
        elif va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
            w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
            v = 1.0 - w
        else:
            den = 1.0 / (va + vb + vc)
            v = vb * den
            w = vc * den
    q0 = a0 + v * ab0 + w * ac0
    q1 = a1 + v * ab1 + w * ac1
    q2 = a2 + v * ab2 + w * ac2
    return (p0 - q0) ** 2 + (p1 - q1) ** 2 + (p2 - q2) ** 2, q0, q1, q2, 1.0 - v - w, v, w


@njit_leaf
def _tri_normal(gx, ia, ib, ic):
    u0, u1, u2 = gx[ib, 0] - gx[ia, 0], gx[ib, 1] - gx[ia, 1], gx[ib, 2] - gx[ia, 2]
    v0, v1, v2 = gx[ic, 0] - gx[ia, 0], gx[ic, 1] - gx[ia, 1], gx[ic, 2] - gx[ia, 2]
    return u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0  # twice the area, unnormalised


# ----------------------------------------------------------------------------
# projections


@njit_leaf
def _project_polyline(con, i, y0, y1, y2):
    s = con.loc[i]
    best, p0, p1, p2, _ = _seg_closest(con.gx, con.seg[s, 0], con.seg[s, 1], y0, y1, y2)
    for _step in range(256):
        bs = s
        for end in range(2):
            v = con.seg[s, end]
            if con.corner[v]:
                continue
            for e in range(con.node_seg_ptr[v], con.node_seg_ptr[v + 1]):
                s2 = con.node_seg[e]
                if s2 == s:
                    continue
                d2, q0, q1, q2, _u = _seg_closest(con.gx, con.seg[s2, 0], con.seg[s2, 1], y0, y1, y2)
                if d2 < best:
                    best, p0, p1, p2, bs = d2, q0, q1, q2, s2
        if bs == s:
            break
        s = bs
    return s, p0, p1, p2


@njit_leaf
def _project_surface(con, i, y0, y1, y2):
    f = con.loc[i]
    patch = con.tri_patch[f]
    best, p0, p1, p2, _a, _b, _c = _tri_closest(con.gx, con.tri[f, 0], con.tri[f, 1], con.tri[f, 2], y0, y1, y2)
    for _step in range(256):
        bf = f
        for k in range(3):
            v = con.tri[f, k]
            for e in range(con.node_tri_ptr[v], con.node_tri_ptr[v + 1]):
                f2 = con.node_tri[e]
                if f2 == f or con.tri_patch[f2] != patch:
                    continue
                d2, q0, q1, q2, _a, _b, _c = _tri_closest(
                    con.gx, con.tri[f2, 0], con.tri[f2, 1], con.tri[f2, 2], y0, y1, y2)
                if d2 < best:
                    best, p0, p1, p2, bf = d2, q0, q1, q2, f2
        if bf == f:
            break
        f = bf
    return f, p0, p1, p2


@njit_leaf
def _project_analytic(con, i, y0, y1, y2):
    s = con.loc[i]
    code = con.shape_kind[s]
    q = con.shape_par[s]
    r0, r1, r2 = y0 - q[0], y1 - q[1], y2 - q[2]
    if code == 1 or code == 5:  # line through q[0:3] along q[3:6] (cylinder: its axis)
        a = r0 * q[3] + r1 * q[4] + r2 * q[5]
        p0, p1, p2 = q[0] + a * q[3], q[1] + a * q[4], q[2] + a * q[5]
        if code == 1:
            return s, p0, p1, p2
        w0, w1, w2 = _normalize(y0 - p0, y1 - p1, y2 - p2)
        return s, p0 + q[6] * w0, p1 + q[6] * w1, p2 + q[6] * w2
    if code == 2:  # circle: centre q[0:3], normal q[3:6], radius q[6]
        a = r0 * q[3] + r1 * q[4] + r2 * q[5]
        w0, w1, w2 = _normalize(r0 - a * q[3], r1 - a * q[4], r2 - a * q[5])
        return s, q[0] + q[6] * w0, q[1] + q[6] * w1, q[2] + q[6] * w2
    if code == 3:  # plane through q[0:3] with normal q[3:6]
        a = r0 * q[3] + r1 * q[4] + r2 * q[5]
        return s, y0 - a * q[3], y1 - a * q[4], y2 - a * q[5]
    # sphere: centre q[0:3], radius q[6]
    w0, w1, w2 = _normalize(r0, r1, r2)
    return s, q[0] + q[6] * w0, q[1] + q[6] * w1, q[2] + q[6] * w2


@njit_inline
def project(con, i, y0, y1, y2, dim):
    """Projection of ``y`` onto node ``i``'s constraint: ``(location, point)``. Surfaces
    exist in 3D only (``dim``, a constant of the compiled kernel, leaves them out in 2D)."""
    kind = con.kind[i]
    if kind == POLYLINE:
        return _project_polyline(con, i, y0, y1, y2)
    if dim == 3 and kind == SURFACE:
        return _project_surface(con, i, y0, y1, y2)
    return _project_analytic(con, i, y0, y1, y2)


# ----------------------------------------------------------------------------
# tangent spaces


@njit_leaf
def _seg_dir(con, s):
    a, b = con.seg[s, 0], con.seg[s, 1]
    return _normalize(con.gx[b, 0] - con.gx[a, 0], con.gx[b, 1] - con.gx[a, 1], con.gx[b, 2] - con.gx[a, 2])


@njit_inline
def tangents(con, i, x0, x1, x2, dim):
    """``(k, t1, t2)``: the dimension of node ``i``'s tangent space at ``x`` and a basis
    (surfaces in 3D only, as in :func:`project`)."""
    kind = con.kind[i]
    if kind == POLYLINE:
        s = con.loc[i]
        t0, t1, t2 = _seg_dir(con, s)
        _d, _p0, _p1, _p2, u = _seg_closest(con.gx, con.seg[s, 0], con.seg[s, 1], x0, x1, x2)
        end = -1
        if u < 1e-9:
            end = 0
        elif u > 1.0 - 1e-9:
            end = 1
        if end >= 0:
            v = con.seg[s, end]
            if not con.corner[v]:
                # at a vertex of the polyline: the bisecting direction of its two segments
                for e in range(con.node_seg_ptr[v], con.node_seg_ptr[v + 1]):
                    s2 = con.node_seg[e]
                    if s2 != s:
                        o0, o1, o2 = _seg_dir(con, s2)
                        if o0 * t0 + o1 * t1 + o2 * t2 < 0.0:
                            o0, o1, o2 = -o0, -o1, -o2
                        t0, t1, t2 = _normalize(t0 + o0, t1 + o1, t2 + o2)
                        break
        return 1, t0, t1, t2, 0.0, 0.0, 0.0
    if dim == 3 and kind == SURFACE:
        f = con.loc[i]
        _d, _q0, _q1, _q2, ba, bb, bc = _tri_closest(con.gx, con.tri[f, 0], con.tri[f, 1], con.tri[f, 2], x0, x1, x2)
        n0, n1, n2 = _tri_normal(con.gx, con.tri[f, 0], con.tri[f, 1], con.tri[f, 2])
        vtx = -1
        if ba > 1.0 - 1e-9:
            vtx = con.tri[f, 0]
        elif bb > 1.0 - 1e-9:
            vtx = con.tri[f, 1]
        elif bc > 1.0 - 1e-9:
            vtx = con.tri[f, 2]
        if vtx >= 0:
            # at a vertex: area-weighted normal of its triangles in the same patch
            patch = con.tri_patch[f]
            n0, n1, n2 = 0.0, 0.0, 0.0
            for e in range(con.node_tri_ptr[vtx], con.node_tri_ptr[vtx + 1]):
                f2 = con.node_tri[e]
                if con.tri_patch[f2] == patch:
                    m0, m1, m2 = _tri_normal(con.gx, con.tri[f2, 0], con.tri[f2, 1], con.tri[f2, 2])
                    n0 += m0
                    n1 += m1
                    n2 += m2
        n0, n1, n2 = _normalize(n0, n1, n2)
        a0, a1, a2, b0, b1, b2 = _perp_basis(n0, n1, n2)
        return 2, a0, a1, a2, b0, b1, b2
    s = con.loc[i]
    code = con.shape_kind[s]
    q = con.shape_par[s]
    r0, r1, r2 = x0 - q[0], x1 - q[1], x2 - q[2]
    if code == 1:
        return 1, q[3], q[4], q[5], 0.0, 0.0, 0.0
    if code == 2:  # circle: normal x radial
        a = r0 * q[3] + r1 * q[4] + r2 * q[5]
        w0, w1, w2 = _normalize(r0 - a * q[3], r1 - a * q[4], r2 - a * q[5])
        t0, t1, t2 = q[4] * w2 - q[5] * w1, q[5] * w0 - q[3] * w2, q[3] * w1 - q[4] * w0
        return 1, t0, t1, t2, 0.0, 0.0, 0.0
    if code == 3:
        a0, a1, a2, b0, b1, b2 = _perp_basis(q[3], q[4], q[5])
        return 2, a0, a1, a2, b0, b1, b2
    if code == 5:  # cylinder: axis and axis x radial
        a = r0 * q[3] + r1 * q[4] + r2 * q[5]
        w0, w1, w2 = _normalize(r0 - a * q[3], r1 - a * q[4], r2 - a * q[5])
        return 2, q[3], q[4], q[5], q[4] * w2 - q[5] * w1, q[5] * w0 - q[3] * w2, q[3] * w1 - q[4] * w0
    n0, n1, n2 = _normalize(r0, r1, r2)
    a0, a1, a2, b0, b1, b2 = _perp_basis(n0, n1, n2)
    return 2, a0, a1, a2, b0, b1, b2


# ----------------------------------------------------------------------------
# the sliding node update


def _slide_step_kernel(dim: int):
    """The sliding step (:data:`SLIDE_STEP_DOC`) compiled for ``dim``."""

    def slide_step(i, x, buf, m, e0, g0, g1, g2, h00, h01, h02, h11, h12, h22, prm, con):
        eps = prm.eps
        x2 = 0.0 if dim == 2 else x[i, 2]
        x0 = x[i, 0]
        x1 = x[i, 1]
        k, a0, a1, a2, b0, b1, b2 = tangents(con, i, x0, x1, x2, dim)
        # reduced gradient and Hessian in the tangent basis
        ga = g0 * a0 + g1 * a1 + g2 * a2
        ha0 = h00 * a0 + h01 * a1 + h02 * a2
        ha1 = h01 * a0 + h11 * a1 + h12 * a2
        ha2 = h02 * a0 + h12 * a1 + h22 * a2
        haa = a0 * ha0 + a1 * ha1 + a2 * ha2
        trh = h00 + h11 + h22
        if not trh > 0.0:
            trh = 1.0
        if k == 1:
            sa = -ga / haa if haa > 0.0 else -ga / trh
            p0, p1, p2 = sa * a0, sa * a1, sa * a2
        else:
            gb = g0 * b0 + g1 * b1 + g2 * b2
            hab = b0 * ha0 + b1 * ha1 + b2 * ha2
            hbb = (b0 * (h00 * b0 + h01 * b1 + h02 * b2) + b1 * (h01 * b0 + h11 * b1 + h12 * b2)
                   + b2 * (h02 * b0 + h12 * b1 + h22 * b2))
            det = haa * hbb - hab * hab
            if haa > 0.0 and det > 1e-14 * haa * hbb:
                sa = -(hbb * ga - hab * gb) / det
                sb = -(haa * gb - hab * ga) / det
            else:
                sa = -ga / trh
                sb = -gb / trh
            p0 = sa * a0 + sb * b0
            p1 = sa * a1 + sb * b1
            p2 = sa * a2 + sb * b2
        gp = g0 * p0 + g1 * p1 + g2 * p2
        if not gp < 0.0:
            return 0
        # first trial step: the linear feasibility cap along p (barrier form)
        t = first_step(buf, m, dim, p0, p1, p2, prm, eps)
        for _ in range(prm.max_backtracks):
            loc, q0, q1, q2 = project(con, i, x0 + t * p0, x1 + t * p1, x2 + t * p2, dim)
            et = patch_value(buf, m, dim, q0 - x0, q1 - x1, q2 - x2, eps)
            if et < e0 and et <= e0 + prm.armijo * t * gp:
                x[i, 0] = q0
                x[i, 1] = q1
                if dim == 3:
                    x[i, 2] = q2
                con.loc[i] = loc
                return 1
            t *= 0.5
        return 0

    slide_step.__name__ = slide_step.__qualname__ = f"slide_step_{dim}d"
    slide_step.__doc__ = SLIDE_STEP_DOC
    return njit(slide_step)


SLIDE_STEP_DOC = """The projected Newton step of sliding node ``i`` from its patch's ``m`` points in
``buf``, energy ``e0``, gradient ``g`` and Hessian ``h`` (upper triangle; the third row
and column zero in 2D). Returns 1 if it moved.

Compiled as a function of its own (not inlined into the sweep), one per dimension
(:func:`_slide_step_kernel`): only the sweeps of meshes with sliding nodes compile it,
and only boundary nodes pay for the call."""

# the sweep calls these by name (a compiled kernel can call a compiled function held in a
# module global; held in a closure it would not be cached)
slide_step_2d = _slide_step_kernel(2)
slide_step_3d = _slide_step_kernel(3)


def callable_sweep(x, nodes, projector, topo, tab, cp, prm, buf, dim):
    """Update the nodes bound to a Python ``projector`` ((m, dim) -> (m, dim)) in order.

    Returns the number of nodes that moved. Slow (Python per node) but only used for
    the few boundary nodes a caller binds to a geometry of their own.
    """
    moved = 0
    terms, fam = (node_terms_2d, F_MIXED_2D) if dim == 2 else (node_terms_3d, F_MIXED_3D)
    for i in nodes:
        out = terms(i, x, topo, tab, cp, buf, prm.eps, fam)
        m = out[0]
        if m <= 0:
            continue
        e0 = out[1]
        g = np.array(out[2:2 + dim])
        hv = out[2 + dim:]
        H = np.array([[hv[0], hv[1]], [hv[1], hv[2]]]) if dim == 2 else np.array(
            [[hv[0], hv[1], hv[2]], [hv[1], hv[3], hv[4]], [hv[2], hv[4], hv[5]]])
        xi = x[i, :dim].copy()
        scale = max(1e-300, float(np.abs(buf[ROW_D, :m]).max()) ** (1.0 / dim) * 1e-6)  # ~1e-6 of the patch size
        eye = np.eye(dim)
        plus = projector(xi[None, :] + scale * eye)
        minus = projector(xi[None, :] - scale * eye)
        jac = (np.asarray(plus) - np.asarray(minus)).T / (2 * scale)  # columns: d P / d x_k
        u, sv, _ = np.linalg.svd(jac)
        T = u[:, sv > 0.5]  # the tangent space: singular values 1 there, 0 across
        if T.shape[1] == 0:
            continue
        gt = T.T @ g
        Ht = T.T @ H @ T
        try:
            c = np.linalg.cholesky(Ht)
            st = -np.linalg.solve(c.T, np.linalg.solve(c, gt))
        except np.linalg.LinAlgError:
            st = -gt / max(np.trace(H), 1e-300)
        p = T @ st
        gp = float(g @ p)
        if not gp < 0.0:
            continue
        t = 1.0
        for _ in range(prm.max_backtracks):
            q = np.asarray(projector((xi + t * p)[None, :]), dtype=float)[0]
            dl = np.zeros(3)
            dl[:dim] = q - xi
            et = patch_value(buf, m, dim, dl[0], dl[1], dl[2], prm.eps)
            if et < e0 and et <= e0 + prm.armijo * t * gp:
                x[i, :dim] = q
                moved += 1
                break
            t *= 0.5
    return moved
