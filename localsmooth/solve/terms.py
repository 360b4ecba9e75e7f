"""A node's terms: what every quadrature point of its patch contributes to its update.

For a displacement ``delta`` of node ``i`` alone, each point ``q`` that involves it
has ``S_q(delta) = S_q + delta h_q^T``, so ``det S_q = d_q + c_q . delta`` is affine and
``tr(S_q^T S_q) = a_q + 2 b_q . delta + gamma_q |delta|^2`` quadratic in ``delta``
(docs/design.md section 2). The gather functions store these terms, with the point's
coefficients, as one column per point of a term buffer (:func:`term_buffers`), from
which :mod:`localsmooth.solve.newton` evaluates the patch energy exactly at any step.

* :func:`node_terms_2d`, :func:`node_terms_3d`: any node, per cell family (``fam``,
  one of the ``F_*`` of :mod:`localsmooth.cells`: a constant of the compiled kernel,
  so that the paths of cell types outside the family are left out of it);
* :func:`hex_corner_points`: the hexahedron's corner rule from the seven vertices
  around the node;
* :func:`node_terms_hex8`: a node in eight corner-rule hexahedra (the usual interior
  node), eight cells at a time in vector instructions.

The value, gradient and Hessian of the patch energy at ``delta = 0`` are summed as the
points are stored (2D) or in a second pass over the buffer (3D, :func:`patch_derivs_3d`).
"""

from __future__ import annotations

import numpy as np

from .._jit import njit_inline, njit_leaf, njit_reduce
from ..cells import F_HEX, F_MIXED_2D, F_QUAD, F_TETRA, F_TRIANGLE, HEX, HEX_BOUND, QUAD, TETRA, TRIANGLE
from ..metric.evaluate import (
    coef,
    cross,
    jacobian_2d,
    jacobian_3d,
    jacobian_tetra,
    jacobian_triangle,
    mesh_coef,
    quad_corner,
    quad_edges,
    vertex,
)
from ..metric.local import (
    THIRD_15,
    penalised_derivs_2d,
    penalised_derivs_3d,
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
ROW_D, ROW_C0, ROW_C1, ROW_C2, ROW_CL, ROW_EPS = range(6)


ROW_N0, ROW_NB0, ROW_NB1, ROW_NG = range(6, 10)


ROW_A, ROW_B0, ROW_B1, ROW_B2, ROW_GAM, ROW_CA3, ROW_CK, ROW_CA = range(6, 14)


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


# ----------------------------------------------------------------------------
# gathering a node's terms


@njit_inline
def store_point(buf, m, dim, ca, ck, cl, a, b0, b1, b2, gam, d, c0, c1, c2, ep):
    """Column ``m`` of a patch buffer from the point's coefficients ``(ca, ck, cl)``, the
    terms ``(a, b, gamma, d, c)`` of ``S = S_cur + delta h^T`` and its penalty parameter
    (read back by :func:`patch_value` and :func:`first_step`). In 2D the coefficients are
    folded into the numerator's terms; the penalty is stored only in the penalised form."""
    buf[ROW_D, m] = d
    buf[ROW_C0, m] = c0
    buf[ROW_C1, m] = c1
    buf[ROW_CL, m] = cl
    if dim == 2:
        buf[ROW_N0, m] = 0.5 * ca * a + ck
        buf[ROW_NB0, m] = ca * b0
        buf[ROW_NB1, m] = ca * b1
        buf[ROW_NG, m] = 0.5 * ca * gam
    else:
        buf[ROW_C2, m] = c2
        buf[ROW_A, m] = a
        buf[ROW_B0, m] = b0
        buf[ROW_B1, m] = b1
        buf[ROW_B2, m] = b2
        buf[ROW_GAM, m] = gam
        buf[ROW_CA3, m] = ca * THIRD_15
        buf[ROW_CK, m] = ck
        buf[ROW_CA, m] = ca
    if ep > 0.0:  # read by the penalised form only
        buf[ROW_EPS, m] = ep


@njit_leaf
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
def node_terms_2d(i, x, topo, tab, cp, buf, eps, fam):
    """Fill ``buf`` with the terms of every point of node ``i``'s patch and return
    ``(m, E, g0, g1, h00, h01, h11)``. With ``eps = 0`` (barrier form) ``m = -1``
    if a point is not valid; with ``eps > 0`` the penalised form is used. ``fam``: the
    cell family of the mesh (``F_TRIANGLE``, ``F_QUAD`` or ``F_MIXED_2D``).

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
        if fam == F_TRIANGLE or (fam == F_MIXED_2D and t == TRIANGLE):  # one point, no column table
            r = tab.inc_ptr[t * max_v + k]
            j00, j10, j01, j11 = jacobian_triangle(x, conn, c)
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
            if fam == F_QUAD or t == QUAD:  # first column x1 - x0 (head 1), second x3 - x0 (head 3), or not
                j00, j10, j01, j11 = quad_corner(qe, cols[r, 0] == 1, cols[r, 2] == 3)
            else:
                j00, j10, j01, j11 = jacobian_2d(x, conn, c, cols, r)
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


@njit_leaf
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


@njit_leaf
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


@njit_leaf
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
    k0, k1, k2 = cross(ux, uy, uz, wx, wy, wz)
    a = ne + (ux * ux + uy * uy + uz * uz) + (wx * wx + wy * wy + wz * wz)
    return a, sg * (ex * k0 + ey * k1 + ez * k2), k0, k1, k2


@njit_leaf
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
    p0x, p0y, p0z = vertex(x, conn, c, adj[k, 0])
    p1x, p1y, p1z = vertex(x, conn, c, adj[k, 1])
    p2x, p2y, p2z = vertex(x, conn, c, adj[k, 2])
    f0x, f0y, f0z = vertex(x, conn, c, adj[k, 3])  # along axes 0 and 1
    f1x, f1y, f1z = vertex(x, conn, c, adj[k, 4])  # 1 and 2
    f2x, f2y, f2z = vertex(x, conn, c, adj[k, 5])  # 2 and 0
    return _hex_corner_terms(float(adj[k, 6]), x0, y0, z0, p0x, p0y, p0z, p1x, p1y, p1z, p2x, p2y, p2z,
                             f0x, f0y, f0z, f1x, f1y, f1z, f2x, f2y, f2z)


@njit_leaf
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
    q0, q1, q2 = cross(e1x, e1y, e1z, e2x, e2y, e2z)
    s0, s1, s2 = cross(e1x - e0x, e1y - e0y, e1z - e0z, e2x - e0x, e2y - e0y, e2z - e0z)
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


@njit_leaf
def _hex_corner_store(buf, m, x, conn, c, adj, k, x0, y0, z0, ca, ck, cl, ep):
    """Columns ``m .. m + 3`` of ``buf``: the corner points of hexahedron ``c`` that
    involve its corner ``k`` (:func:`hex_corner_points`)."""
    P = hex_corner_points(x, conn, c, adj, k, x0, y0, z0)
    store_point(buf, m, 3, ca, ck, cl, P[0], P[1], P[2], P[3], P[4], P[5], P[6], P[7], P[8], ep)
    store_point(buf, m + 1, 3, ca, ck, cl, P[9], P[10], P[11], P[12], P[13], P[14], P[15], P[16], P[17], ep)
    store_point(buf, m + 2, 3, ca, ck, cl, P[18], P[19], P[20], P[21], P[22], P[23], P[24], P[25], P[26], ep)
    store_point(buf, m + 3, 3, ca, ck, cl, P[27], P[28], P[29], P[30], P[31], P[32], P[33], P[34], P[35], ep)


@njit_inline
def node_terms_3d(i, x, topo, tab, cp, buf, eps, fam):
    """3D form of :func:`node_terms_2d`: ``(m, E, g0, g1, g2, h00, h01, h02, h11, h12, h22)``;
    ``fam`` is ``F_TETRA``, ``F_HEX`` or ``F_MIXED_3D``.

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
    if fam != F_TETRA and cp.one_type == HEX:  # hexahedra only, one theta and v: no dispatch per cell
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
            if fam != F_TETRA and t == HEX:  # the four corner points from the cell's seven vertices around k
                _hex_corner_store(buf, m, x, conn, c, tab.hex_adj, k, xi0, xi1, xi2, ca, ck, cl, ep)
                m += 4
                continue
            if fam == F_HEX:  # (every cell is a hexahedron of the corner rule)
                continue
            for r in range(tab.inc_ptr[t * max_v + k], tab.inc_ptr[t * max_v + k + 1]):
                if fam == F_TETRA or t == TETRA:
                    j00, j10, j20, j01, j11, j21, j02, j12, j22 = jacobian_tetra(x, conn, c)
                    a, b0, b1, b2, gam, d, c0, c1, c2 = _incidence_terms_3d(inc, r, j00, j10, j20, j01, j11, j21, j02,
                                                                            j12, j22)
                elif t == HEX_BOUND:  # (HEX is handled above)
                    j00, j10, j20, j01, j11, j21, j02, j12, j22 = jacobian_3d(x, conn, c, cols, r)
                    a, b0, b1, b2, gam, d, c0, c1, c2 = _hex_terms(inc, r, j00, j10, j20, j01, j11, j21, j02, j12, j22)
                else:
                    j00, j10, j20, j01, j11, j21, j02, j12, j22 = jacobian_3d(x, conn, c, cols, r)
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
    w[o + ROW_D * HEX_COLS] = d
    w[o + ROW_C0 * HEX_COLS] = c0
    w[o + ROW_C1 * HEX_COLS] = c1
    w[o + ROW_C2 * HEX_COLS] = c2
    w[o + ROW_CL * HEX_COLS] = cl
    w[o + ROW_EPS * HEX_COLS] = ep
    w[o + ROW_A * HEX_COLS] = a
    w[o + ROW_B0 * HEX_COLS] = b0
    w[o + ROW_B1 * HEX_COLS] = b1
    w[o + ROW_B2 * HEX_COLS] = b2
    w[o + ROW_GAM * HEX_COLS] = gam
    w[o + ROW_CA3 * HEX_COLS] = ca * THIRD_15
    w[o + ROW_CK * HEX_COLS] = ck
    w[o + ROW_CA * HEX_COLS] = ca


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
                buf[ROW_A, r], buf[ROW_B0, r], buf[ROW_B1, r], buf[ROW_B2, r], buf[ROW_GAM, r], buf[ROW_D, r], buf[ROW_C0, r],
                buf[ROW_C1, r], buf[ROW_C2, r], buf[ROW_CA, r], buf[ROW_CK, r], buf[ROW_CL, r], buf[ROW_EPS, r])
        else:
            n += not buf[ROW_D, r] > 0.0
            pe, p0, p1, p2, q00, q01, q02, q11, q12, q22 = weighted_derivs_3d(
                buf[ROW_A, r], buf[ROW_B0, r], buf[ROW_B1, r], buf[ROW_B2, r], buf[ROW_GAM, r], buf[ROW_D, r], buf[ROW_C0, r],
                buf[ROW_C1, r], buf[ROW_C2, r], buf[ROW_CA, r], buf[ROW_CK, r], buf[ROW_CL, r])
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
