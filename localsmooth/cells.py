"""Cell types: the one place that knows what each cell type is.

For every type the registry :data:`TYPES` holds its meshio name, the vertices of the
ideal reference cell (unit edges, meshio's vertex order, which is VTK's), the
reference measure, the facets (edges in 2D, outward-oriented faces in 3D), the vertex
permutation that reverses its orientation, and its edges. The quadrature rule of a
type (:func:`quadrature_columns`) and the flat tables the kernels read
(:data:`TABLES`) are derived from these facts.

Every quadrature point ``q`` of a cell type is described by ``n`` columns, each the
difference of two cell vertices (``head - tail``). The physical Jacobian at ``q`` is
``J_q = [x[head_j] - x[tail_j]]_j`` and ``W_q`` is the same matrix formed from the
vertices of the ideal reference cell, so that ``S_q = J_q W_q^{-1}`` is the identity
on the ideal cell (paper, section 3; docs/design.md section 1).

Quadrature rules ("combinational matrices", paper section 3.2, Lemma 1):

* triangle, tetrahedron: one point (``S`` is constant);
* quadrilateral: the 4 corner Jacobians, which for a bilinear cell are also all the
  combinational matrices, so their largest ``E_theta`` bounds ``E_theta`` everywhere
  in the cell (maximum principle);
* hexahedron, ``corner`` rule: the 8 corner Jacobians of the trilinear map;
* hexahedron, ``bound`` rule: the 64 matrices whose column ``i`` is one of the 4
  cell edges parallel to reference axis ``i`` (the set with the maximum principle);
* wedge: the 6 corner triples (two base-triangle edges and the vertical edge);
* pyramid: the 4 base-corner triples (two base edges and the edge to the apex), and
  at the apex the 4 triples of edges from the apex to three consecutive base
  vertices.

Weights are ``sigma_q = |reference cell| / (number of points)``, so that cell types
are weighed consistently in mixed meshes. The orientation of each cell type in a mesh
is normalised when the mesh is read (:mod:`localsmooth.mesh`), so the reference
orientation here is the positive one.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

# integer codes used inside kernels
TRIANGLE = 0
QUAD = 1
TETRA = 2
HEX = 3  # corner rule
HEX_BOUND = 4  # 64-matrix rule
WEDGE = 5
PYRAMID = 6
N_TYPES = 7

MAX_Q = 64
MAX_V = 8

# cell families: the sets of cell types a compiled kernel variant handles (a mesh of
# triangles only is smoothed by code that has no quadrilateral, 3D or hexahedron path)
F_TRIANGLE = 0
F_QUAD = 1
F_MIXED_2D = 2  # any 2D cells
F_TETRA = 3
F_HEX = 4  # hexahedra of the corner rule
F_MIXED_3D = 5  # any 3D cells
FAMILY_NAMES = ("triangle", "quad", "mixed2d", "tetra", "hexahedron", "mixed3d")

_S3 = np.sqrt(3.0)
_S2 = np.sqrt(2.0)


@dataclass(frozen=True, eq=False)
class CellType:
    """The facts about one cell type."""

    code: int  # integer code inside the kernels
    name: str  # meshio name
    vertices: np.ndarray  # ideal reference cell, (n_verts, dim), meshio order
    measure: float  # area or volume of the reference cell
    facets: tuple  # local vertex lists of the facets, oriented outwards in 3D
    flip: tuple  # vertex permutation that reverses the orientation

    @property
    def dim(self) -> int:
        return self.vertices.shape[1]

    @property
    def n_verts(self) -> int:
        return self.vertices.shape[0]


_HEX_VERTICES = np.array(
    [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=float)
_HEX_FACETS = ((0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7))
_HEX_FLIP = (0, 3, 2, 1, 4, 7, 6, 5)

#: every cell type, indexed by its code
TYPES = (
    CellType(TRIANGLE, "triangle", np.array([[0.0, 0.0], [1.0, 0.0], [0.5, _S3 / 2]]), _S3 / 4,
             ((0, 1), (1, 2), (2, 0)), (0, 2, 1)),
    CellType(QUAD, "quad", np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]), 1.0,
             ((0, 1), (1, 2), (2, 3), (3, 0)), (0, 3, 2, 1)),
    CellType(TETRA, "tetra",
             np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, _S3 / 2, 0.0], [0.5, _S3 / 6, np.sqrt(2.0 / 3.0)]]),
             _S2 / 12, ((0, 2, 1), (0, 1, 3), (1, 2, 3), (0, 3, 2)), (0, 2, 1, 3)),
    CellType(HEX, "hexahedron", _HEX_VERTICES, 1.0, _HEX_FACETS, _HEX_FLIP),
    CellType(HEX_BOUND, "hexahedron", _HEX_VERTICES, 1.0, _HEX_FACETS, _HEX_FLIP),
    CellType(WEDGE, "wedge",
             np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, _S3 / 2, 0.0],
                       [0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.5, _S3 / 2, 1.0]]),
             _S3 / 4, ((0, 2, 1), (3, 4, 5), (0, 1, 4, 3), (1, 2, 5, 4), (2, 0, 3, 5)), (0, 2, 1, 3, 5, 4)),
    CellType(PYRAMID, "pyramid",
             np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.5, 0.5, 1 / _S2]]),
             _S2 / 6, ((0, 3, 2, 1), (0, 1, 4), (1, 2, 4), (2, 3, 4), (3, 0, 4)), (0, 3, 2, 1, 4)),
)

#: meshio names of the cell types that are smoothed, with their code
MESHIO_TYPES = {t.name: t.code for t in TYPES if t.code != HEX_BOUND}
#: meshio name of each code
NAMES = {t.code: t.name for t in TYPES}
#: the type of a cell given as a bare array, by its number of vertices, in 2D and 3D
BY_VERTEX_COUNT = {2: {3: "triangle", 4: "quad"},
                   3: {3: "triangle", 4: "tetra", 5: "pyramid", 6: "wedge", 8: "hexahedron"}}
#: meshio names of higher-order cells, which are refused rather than passed through
HIGHER_ORDER = frozenset({
    "triangle6", "triangle7", "quad8", "quad9", "tetra10", "hexahedron20", "hexahedron24",
    "hexahedron27", "wedge15", "wedge18", "pyramid13", "pyramid14",
})
HEX_RULES = ("corner", "bound")
DIM = np.array([t.dim for t in TYPES], dtype=np.int64)
N_VERTS = np.array([t.n_verts for t in TYPES], dtype=np.int64)
#: ideal reference cells with unit edges (vertex coordinates, meshio order)
REFERENCE_VERTICES = {t.code: t.vertices for t in TYPES}
#: measure of each reference cell
REFERENCE_MEASURE = {t.code: t.measure for t in TYPES}
#: facets of each cell type as local vertex lists (edges in 2D, faces in 3D)
FACETS = {t.code: [tuple(f) for f in t.facets] for t in TYPES}
#: vertex permutations that reverse the orientation of each cell type
FLIP = {t.code: list(t.flip) for t in TYPES}

# hexahedron edges parallel to each reference axis, as (tail, head)
_HEX_EDGES = (
    ((0, 1), (3, 2), (4, 5), (7, 6)),
    ((0, 3), (1, 2), (4, 7), (5, 6)),
    ((0, 4), (1, 5), (2, 6), (3, 7)),
)



def quadrature_columns(code: int) -> list[list[tuple[int, int]]]:
    """Columns ``(tail, head)`` of each quadrature point of a cell type."""
    if code == TRIANGLE:
        return [[(0, 1), (0, 2)]]
    if code == TETRA:
        return [[(0, 1), (0, 2), (0, 3)]]
    if code == QUAD:
        # corner k: the x-edge and the y-edge through it, along the reference axes
        x_edge = {0: (0, 1), 1: (0, 1), 2: (3, 2), 3: (3, 2)}
        y_edge = {0: (0, 3), 1: (1, 2), 2: (1, 2), 3: (0, 3)}
        return [[x_edge[k], y_edge[k]] for k in range(4)]
    if code == HEX:
        pts = []
        for k in range(8):
            cols = []
            for axis in range(3):
                (edge,) = [e for e in _HEX_EDGES[axis] if k in e]
                cols.append(edge)
            pts.append(cols)
        return pts
    if code == HEX_BOUND:
        return [list(c) for c in itertools.product(*_HEX_EDGES)]
    if code == WEDGE:
        pts = []
        for k in range(3):
            a, b = (k + 1) % 3, (k + 2) % 3
            pts.append([(k, a), (k, b), (k, k + 3)])
        for k in range(3):
            a, b = (k + 1) % 3, (k + 2) % 3
            pts.append([(k + 3, a + 3), (k + 3, b + 3), (k, k + 3)])
        return pts
    if code == PYRAMID:
        pts = []
        for k in range(4):
            pts.append([(k, (k + 1) % 4), (k, (k + 3) % 4), (k, 4)])
        for k in range(4):
            # apex: edges to three consecutive base vertices, ordered right-handed
            pts.append([(4, (k + 1) % 4), (4, k), (4, (k + 2) % 4)])
        return pts
    raise ValueError(f"unknown cell code {code}")


# columns of CellTables.inc_data, for the point q of type t and local vertex k:
# gamma = |h|^2, det W^{-1}, u = W^{-1} h, w = cof(W^{-1}) h, and the symmetric
# M = W^{-1} W^{-T} (00, 01, 02, 11, 12, 22). With them, for J the physical columns,
# tr(S^T S) = <J^T J, M>, S h = J u, det S = det J det W^{-1}, cof(S) h = cof(J) w.
INC_GAM, INC_DETWI, INC_U, INC_W, INC_M = 0, 1, 2, 5, 8
INC_WIDTH = 14


class CellTables(NamedTuple):
    """Plain arrays describing every cell type, passed to the kernels.

    Indexing is ``[type]``, ``[type, q]``, ``[type, q, column]`` or
    ``[type, q, local vertex]``; unused slots are zero.
    """

    n_verts: np.ndarray  # (T,) vertices per cell
    n_q: np.ndarray  # (T,) quadrature points per cell
    sigma: np.ndarray  # (T,) weight of each point
    col_head: np.ndarray  # (T, MAX_Q, 3) local vertex at the head of column j
    col_tail: np.ndarray  # (T, MAX_Q, 3)
    w_inv: np.ndarray  # (T, MAX_Q, 3, 3) inverse of the reference Jacobian W_q
    h: np.ndarray  # (T, MAX_Q, MAX_V, 3) h = W_q^{-T} g for each local vertex
    vq_count: np.ndarray  # (T, MAX_V) number of points whose S involves vertex k
    vq_list: np.ndarray  # (T, MAX_V, MAX_Q) those points
    # flat forms for the kernels' inner loops
    q_cols: np.ndarray  # (T * MAX_Q, 6) head0, tail0, head1, tail1, head2, tail2 of point (t, q)
    q_winv: np.ndarray  # (T * MAX_Q, 9) W_q^{-1}, row-major
    inc_ptr: np.ndarray  # (T * MAX_V + 1,) rows of the points involving vertex k of type t
    inc_cols: np.ndarray  # (R, 6) columns of each such point
    inc_data: np.ndarray  # (R, 14) per point and vertex, see INC_* below
    hex_adj: np.ndarray  # (8, 7) per hexahedron corner, see hex_corner_table


def _build_tables() -> CellTables:
    n_verts = np.zeros(N_TYPES, np.int64)
    n_q = np.zeros(N_TYPES, np.int64)
    sigma = np.zeros(N_TYPES)
    col_head = np.zeros((N_TYPES, MAX_Q, 3), np.int64)
    col_tail = np.zeros((N_TYPES, MAX_Q, 3), np.int64)
    w_inv = np.zeros((N_TYPES, MAX_Q, 3, 3))
    h = np.zeros((N_TYPES, MAX_Q, MAX_V, 3))
    vq_count = np.zeros((N_TYPES, MAX_V), np.int64)
    vq_list = np.zeros((N_TYPES, MAX_V, MAX_Q), np.int64)
    for t in range(N_TYPES):
        ref = REFERENCE_VERTICES[t]
        nv, n = ref.shape
        pts = quadrature_columns(t)
        n_verts[t] = nv
        n_q[t] = len(pts)
        sigma[t] = REFERENCE_MEASURE[t] / len(pts)
        for q, cols in enumerate(pts):
            W = np.stack([ref[hd] - ref[tl] for tl, hd in cols], axis=1)
            detW = np.linalg.det(W)
            if not detW > 1e-12:
                raise AssertionError(f"reference Jacobian of type {t}, point {q} is not right-handed")
            Wi = np.linalg.inv(W)
            w_inv[t, q, :n, :n] = Wi
            for j, (tl, hd) in enumerate(cols):
                col_head[t, q, j] = hd
                col_tail[t, q, j] = tl
            for k in range(nv):
                gk = [(1.0 if hd == k else 0.0) - (1.0 if tl == k else 0.0) for tl, hd in cols]
                hk = Wi.T @ np.array(gk)
                h[t, q, k, :n] = hk
                if any(gk):
                    vq_list[t, k, vq_count[t, k]] = q
                    vq_count[t, k] += 1
    q_cols = np.zeros((N_TYPES * MAX_Q, 6), np.int64)
    q_cols[:, 0::2] = col_head.reshape(-1, 3)
    q_cols[:, 1::2] = col_tail.reshape(-1, 3)
    q_winv = w_inv.reshape(-1, 9).copy()
    inc_ptr = np.zeros(N_TYPES * MAX_V + 1, np.int64)
    inc_cols, inc_data = [], []
    upper = np.triu_indices(3)
    per_point = {}  # (t, q): det W_q^-1, det(W_q^-1) W_q^T and the upper triangle of W_q^-1 W_q^-T
    for t in range(N_TYPES):
        for k in range(MAX_V):
            for s in range(vq_count[t, k]):
                q = vq_list[t, k, s]
                inc_cols.append(q_cols[t * MAX_Q + q])
                n = DIM[t]
                Wi = w_inv[t, q, :n, :n]
                if (t, q) not in per_point:
                    det_wi = np.linalg.det(Wi)
                    M = np.zeros((3, 3))
                    M[:n, :n] = Wi @ Wi.T
                    per_point[t, q] = det_wi, det_wi * np.linalg.inv(Wi).T, M[upper]
                det_wi, cof, m_upper = per_point[t, q]
                hk = h[t, q, k, :n]
                row = np.zeros(INC_WIDTH)
                row[INC_GAM] = hk @ hk
                row[INC_DETWI] = det_wi
                row[INC_U:INC_U + n] = Wi @ hk
                row[INC_W:INC_W + n] = cof @ hk
                row[INC_M:INC_M + 6] = m_upper
                inc_data.append(row)
            inc_ptr[t * MAX_V + k + 1] = len(inc_cols)
    return CellTables(
        n_verts, n_q, sigma, col_head, col_tail, w_inv, h, vq_count, vq_list,
        q_cols, q_winv, inc_ptr, np.array(inc_cols, np.int64), np.array(inc_data),
        hex_corner_table(),
    )


def hex_corner_table() -> np.ndarray:
    """For each corner ``k`` of the hexahedron (rows, local vertices): its neighbours
    along the reference axes 0, 1, 2, the three vertices that differ from it along two
    axes, ``(0, 1)``, ``(1, 2)`` and ``(2, 0)``, and the sign
    ``prod_a (1 - 2 xi_a(k))`` of its reference coordinates ``xi``, which makes
    ``det J_k = sign e_0 . (e_1 x e_2)`` with ``e_a`` the edge from ``k`` to its
    neighbour along axis ``a``. These seven vertices carry every corner matrix that
    involves ``k`` under the corner rule (``solve.terms.hex_corner_points``)."""
    ref = REFERENCE_VERTICES[HEX].astype(np.int64)
    index = {tuple(r): j for j, r in enumerate(ref)}
    out = np.zeros((8, 7), np.int64)
    for k, xi in enumerate(ref):
        for a in range(3):
            f = xi.copy()
            f[a] ^= 1
            out[k, a] = index[tuple(f)]
            f[(a + 1) % 3] ^= 1
            out[k, 3 + a] = index[tuple(f)]
        out[k, 6] = np.prod(1 - 2 * xi)
    return out


def _edges(code: int) -> np.ndarray:
    """Local vertex pairs ``(a, b)``, ``a < b``, of the edges of a cell type: every pair
    of a simplex, else the pairs that form a column of some quadrature point."""
    nv = int(N_VERTS[code])
    if nv == int(DIM[code]) + 1:
        return np.array([(a, b) for a in range(nv) for b in range(a + 1, nv)], np.int64)
    pairs = {tuple(sorted(col)) for cols in quadrature_columns(code) for col in cols}
    return np.array(sorted(pairs), np.int64)


def types_present(ctype) -> np.ndarray:
    """The type codes that occur in ``ctype``, ascending (``np.unique`` by counting)."""
    return np.flatnonzero(np.bincount(np.asarray(ctype, dtype=np.int64).ravel(), minlength=N_TYPES))


def family(dim: int, types) -> int:
    """The cell family (``F_*``) of a mesh of dimension ``dim`` whose cells have the
    type codes ``types`` (any iterable; repeats allowed)."""
    present = {int(t) for t in types_present(types)}
    if dim == 2:
        return F_TRIANGLE if present == {TRIANGLE} else F_QUAD if present == {QUAD} else F_MIXED_2D
    return F_TETRA if present == {TETRA} else F_HEX if present == {HEX} else F_MIXED_3D


#: edges of each cell type, ``(m, 2)`` local vertex pairs
EDGES = [_edges(t) for t in range(N_TYPES)]


#: the tables of all cell types
TABLES = _build_tables()


def facets(conn: np.ndarray, ctype: np.ndarray):
    """All facets of all cells: ``(vertices (m, w), cell of each)``; ``w`` is 2 for
    edges (2D) and 4 for faces (3D, triangles padded with -1)."""
    types = [int(t) for t in types_present(ctype)]
    width = max((len(f) for t in types for f in FACETS[t]), default=2)
    width = 2 if width == 2 else 4
    out = []
    owners = []
    for t in types:
        idx = np.flatnonzero(ctype == t)
        sub = conn[idx]
        for f in FACETS[t]:
            v = np.full((idx.size, width), -1, np.int64)
            v[:, : len(f)] = sub[:, list(f)]
            out.append(v)
            owners.append(idx)
    if not out:
        return np.empty((0, width), np.int64), np.empty(0, np.int64)
    return np.concatenate(out), np.concatenate(owners)
