"""A slow, obvious NumPy oracle of the Branets & Carey metric, for the tests.

Written from the paper (eqs. 5-10, sections 3.1-3.2) and docs/design.md section 1, not
from the package's kernels. From :mod:`localsmooth.cells` it takes only the
cell codes, the reference-vertex coordinates and :func:`quadrature_columns` (which
vertex pairs form the columns of each quadrature point); everything else, including
``S = J W^{-1}``, the determinant, the reference measures and the weights, is
computed here with plain loops.

Conventions (paper, eqs. 6-8 and 10):

* ``beta(S) = ((1/n) tr(S^T S))^(n/2) / det S``
* ``mu(S, v) = (v / det S + det S / v) / 2``
* ``E_theta = (1 - theta) beta + theta mu``, ``Q_theta = 1 / E_theta`` (0 if ``det S <= 0``)
* ``I_h = sum_c sum_q sigma_q E_theta(S_q)`` with ``sigma_q = |reference cell| / n_q``.

Where ``det S <= 0`` the energies are ``inf`` (the barrier) and the qualities 0.

Every function also accepts complex coordinates / matrices (the sign tests use the
real part), so that the tests can take complex-step derivatives of the oracle.
"""

from __future__ import annotations

import math

import numpy as np

from localsmooth.cells import (
    HEX,
    HEX_BOUND,
    PYRAMID,
    QUAD,
    REFERENCE_VERTICES,
    TETRA,
    TRIANGLE,
    WEDGE,
    quadrature_columns,
)

#: measure of each ideal reference cell (unit edges), from elementary geometry
REFERENCE_MEASURE = {
    TRIANGLE: math.sqrt(3.0) / 4.0,  # equilateral triangle, side 1
    QUAD: 1.0,  # unit square
    TETRA: math.sqrt(2.0) / 12.0,  # regular tetrahedron, edge 1
    HEX: 1.0,  # unit cube
    HEX_BOUND: 1.0,
    WEDGE: math.sqrt(3.0) / 4.0,  # equilateral triangle x unit height
    PYRAMID: math.sqrt(2.0) / 6.0,  # unit square base, height 1/sqrt(2): (1/3) * 1 * 1/sqrt(2)
}

#: number of vertices of each cell type
N_VERTICES = {TRIANGLE: 3, QUAD: 4, TETRA: 4, HEX: 8, HEX_BOUND: 8, WEDGE: 6, PYRAMID: 5}


# ----------------------------------------------------------------------------
# small dense linear algebra, written out


def _arr(a):
    a = np.asarray(a)
    return a if np.iscomplexobj(a) else a.astype(float)


def det(S) -> float:
    """Determinant of a 2x2 or 3x3 matrix (cofactor expansion along the first row)."""
    S = _arr(S)
    if S.shape == (2, 2):
        return S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    if S.shape == (3, 3):
        return (
            S[0, 0] * (S[1, 1] * S[2, 2] - S[1, 2] * S[2, 1])
            - S[0, 1] * (S[1, 0] * S[2, 2] - S[1, 2] * S[2, 0])
            + S[0, 2] * (S[1, 0] * S[2, 1] - S[1, 1] * S[2, 0])
        )
    raise ValueError(f"expected a 2x2 or 3x3 matrix, got shape {S.shape}")


def cofactor(S) -> np.ndarray:
    """Cofactor matrix: ``cof(S)[i, j] = (-1)^(i+j) det(S without row i and column j)``."""
    S = _arr(S)
    n = S.shape[0]
    C = np.empty((n, n), dtype=S.dtype)
    for i in range(n):
        for j in range(n):
            minor = np.delete(np.delete(S, i, axis=0), j, axis=1)
            m = minor[0, 0] if n == 2 else det(minor)
            C[i, j] = (-1.0) ** (i + j) * m
    return C


def matmul(A, B) -> np.ndarray:
    A = _arr(A)
    B = _arr(B)
    out = np.zeros((A.shape[0], B.shape[1]), dtype=np.result_type(A, B))
    for i in range(A.shape[0]):
        for j in range(B.shape[1]):
            s = 0.0
            for k in range(A.shape[1]):
                s += A[i, k] * B[k, j]
            out[i, j] = s
    return out


def frobenius2(S) -> float:
    """``tr(S^T S)``, the sum of the squared entries (no conjugation)."""
    S = _arr(S)
    s = 0.0
    for i in range(S.shape[0]):
        for j in range(S.shape[1]):
            s += S[i, j] * S[i, j]
    return s


# ----------------------------------------------------------------------------
# Jacobians of one cell


def _columns_matrix(coords, cols) -> np.ndarray:
    """Matrix whose column ``j`` is ``coords[head_j] - coords[tail_j]``."""
    n = coords.shape[1]
    M = np.zeros((n, len(cols)), dtype=coords.dtype)
    for j, (tail, head) in enumerate(cols):
        for r in range(n):
            M[r, j] = coords[head, r] - coords[tail, r]
    return M


_W_INV_CACHE: dict = {}


def reference_inverses(code: int) -> list[np.ndarray]:
    """``W_q^{-1}`` of every quadrature point of a cell type (from the ideal cell)."""
    if code not in _W_INV_CACHE:
        ref = np.asarray(REFERENCE_VERTICES[code], dtype=float)
        out = []
        for cols in quadrature_columns(code):
            W = _columns_matrix(ref, cols)
            dW = det(W)
            if not dW > 0:
                raise AssertionError(f"reference Jacobian of type {code} is not right-handed")
            out.append(cofactor(W).T / dW)  # W^{-1} = adj(W) / det W
        _W_INV_CACHE[code] = out
    return _W_INV_CACHE[code]


def S_matrices(points, cell_vertices, code: int) -> list[np.ndarray]:
    """``S_q = J_q W_q^{-1}`` of one cell at each of its quadrature points."""
    pts = _arr(points)
    nv = N_VERTICES[code]
    cell = [int(k) for k in list(cell_vertices)[:nv]]
    coords = pts[cell]
    out = []
    for cols, W_inv in zip(quadrature_columns(code), reference_inverses(code)):
        J = _columns_matrix(coords, cols)
        out.append(matmul(J, W_inv))
    return out


def sigma(code: int) -> float:
    """Weight of each quadrature point of a cell type."""
    return REFERENCE_MEASURE[code] / len(quadrature_columns(code))


# ----------------------------------------------------------------------------
# the metric of one matrix


def beta(S) -> float:
    """Shape distortion (paper, eq. 6); ``inf`` if ``det S <= 0``."""
    S = _arr(S)
    n = S.shape[0]
    d = det(S)
    if not np.real(d) > 0:
        return math.inf
    return (frobenius2(S) / n) ** (n / 2.0) / d


def mu(S, v) -> float:
    """Dilation (paper, eq. 7); ``inf`` if ``det S <= 0``."""
    d = det(S)
    if not np.real(d) > 0:
        return math.inf
    return 0.5 * (v / d + d / v)


def e_theta(S, theta, v) -> float:
    """Additive distortion-dilation measure (paper, eq. 8)."""
    if not np.real(det(S)) > 0:
        return math.inf
    return (1.0 - theta) * beta(S) + theta * mu(S, v)


def q_theta(S, theta, v) -> float:
    """Local quality ``1 / E_theta``, 0 where ``det S <= 0``."""
    if not det(S) > 0:
        return 0.0
    return 1.0 / e_theta(S, theta, v)


# ----------------------------------------------------------------------------
# cells, nodes and meshes


def _per_cell(value, c):
    arr = np.asarray(value, dtype=float)
    return float(arr) if arr.ndim == 0 else float(arr[c])


def cell_energy(points, cell, code, theta, v) -> float:
    """``sum_q sigma_q E_theta(S_q)`` of one cell (``inf`` if a point is inverted)."""
    w = sigma(code)
    total = 0.0
    for S in S_matrices(points, cell, code):
        total += w * e_theta(S, theta, v)
    return total


def cell_values(points, cell, code, theta, v):
    """``(q_theta, q_0, det_min, n_inverted, energy, det_sum)`` of one cell.

    Qualities are the worst over the cell's points (0 if any point is inverted),
    ``energy = sum_q sigma_q E_theta`` (``inf`` if inverted), ``det_sum = sum_q sigma_q det S_q``.
    """
    w = sigma(code)
    Ss = S_matrices(points, cell, code)
    dets = [det(S) for S in Ss]
    n_inv = sum(1 for d in dets if not d > 0)
    det_sum = sum(w * d for d in dets)
    if n_inv:
        return 0.0, 0.0, min(dets), n_inv, math.inf, det_sum
    qt = min(q_theta(S, theta, v) for S in Ss)
    q0 = min(1.0 / beta(S) for S in Ss)
    energy = sum(w * e_theta(S, theta, v) for S in Ss)
    return qt, q0, min(dets), 0, energy, det_sum


def mesh_energy(points, conn_list_with_codes, theta, v) -> float:
    """``I_h`` (paper, eq. 10) of ``[(cell_vertices, code), ...]``; ``theta``/``v`` scalar or per cell."""
    total = 0.0
    for c, (cell, code) in enumerate(conn_list_with_codes):
        total += cell_energy(points, cell, code, _per_cell(theta, c), _per_cell(v, c))
    return total


def _points_involving(cell, code, node):
    """Indices of the quadrature points whose columns use ``node``."""
    nv = N_VERTICES[code]
    local = [k for k in range(nv) if int(cell[k]) == node]
    out = []
    for q, cols in enumerate(quadrature_columns(code)):
        if any(tail in local or head in local for tail, head in cols):
            out.append(q)
    return out


def node_energy(points, cells, codes, node, theta, v, involving_only=False) -> float:
    """Energy of the cells containing ``node`` (``theta``/``v`` scalar or per cell).

    With ``involving_only``, only the quadrature points whose columns use ``node``
    are summed (the part of the patch energy that depends on the node's position).
    """
    total = 0.0
    for c in range(len(cells)):
        code = int(codes[c])
        cell = [int(k) for k in list(cells[c])[: N_VERTICES[code]]]
        if node not in cell:
            continue
        th, vv = _per_cell(theta, c), _per_cell(v, c)
        Ss = S_matrices(points, cell, code)
        qs = _points_involving(cell, code, node) if involving_only else range(len(Ss))
        for q in qs:
            total += sigma(code) * e_theta(Ss[q], th, vv)
    return total


def node_point_count(cells, codes, node) -> int:
    """Number of quadrature points of the node's patch whose columns use the node."""
    total = 0
    for c in range(len(cells)):
        code = int(codes[c])
        cell = [int(k) for k in list(cells[c])[: N_VERTICES[code]]]
        if node in cell:
            total += len(_points_involving(cell, code, node))
    return total


# ----------------------------------------------------------------------------
# the multilinear map of a quad / hex (reference: unit square / cube, W = I)


def multilinear_S(corners, xi) -> np.ndarray:
    """Jacobian at ``xi`` of the bilinear (4 corners) or trilinear (8 corners) map.

    The reference cell is the unit square / cube of :data:`REFERENCE_VERTICES`
    (meshio vertex order), whose reference-to-ideal Jacobian is the identity, so
    this is ``S`` at that point. Shape function of corner ``k`` with reference
    coordinates ``r_k`` in {0, 1}^n: ``N_k = prod_a (r_ka xi_a + (1 - r_ka)(1 - xi_a))``.
    """
    corners = np.asarray(corners, dtype=float)
    xi = np.asarray(xi, dtype=float)
    n = xi.size
    ref = REFERENCE_VERTICES[QUAD if n == 2 else HEX]
    S = np.zeros((n, n))
    for k in range(len(ref)):
        r = ref[k]
        for a in range(n):  # d N_k / d xi_a
            dn = 2.0 * r[a] - 1.0
            for b in range(n):
                if b != a:
                    dn *= r[b] * xi[b] + (1.0 - r[b]) * (1.0 - xi[b])
            for row in range(n):
                S[row, a] += dn * corners[k, row]
    return S
