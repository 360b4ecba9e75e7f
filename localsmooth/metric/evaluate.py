"""Evaluation of the metric over a mesh: per cell, and the global monitor.

The matrices ``S_q = J_q W_q^{-1}`` of every quadrature point are formed on the fly
from the cell tables (:mod:`localsmooth.cells`); the hexahedron's corner rule uses the
corner and its three axis neighbours. :func:`evaluate` gives per-cell arrays
(:class:`CellValues`), :func:`monitor` the mesh's minima and sums over fixed chunks
of cells, which are combined in order so that the result does not depend on the
number of threads.

``Q_theta = 1 / E_theta`` and ``Q_0 = 1 / beta`` at every quadrature point (0 where
``det S <= 0``); a cell's quality is its worst point. ``I_h`` is the functional of the
paper's eq. (10), ``sum_c sum_q sigma_q E_theta(S_q)``, infinite while a point is
inverted (barrier form).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import prange

from .._jit import njit, njit_inline, njit_leaf, njit_parallel, runs_parallel
from ..cells import F_HEX, F_MIXED_3D, F_QUAD, F_TETRA, F_TRIANGLE, FAMILY_NAMES, HEX, QUAD, TABLES, TETRA, TRIANGLE
from ..cells import family as cell_family
from ..cells import types_present
from ..errors import InvalidMeshError
from .local import energy_from_distortion, penalised_energy, point_distortion

#: cell chunks (superblocks) of the monitor on meshes of up to ``MONITOR_CHUNKS *
#: SUPERBLOCK_CELLS`` cells; larger meshes have one per ``SUPERBLOCK_CELLS`` cells
#: (:func:`monitor_chunks`). The chunks depend on the number of cells only, never on the
#: number of threads or of processes: the monitor's sums add the chunks' partial sums in
#: order, so they have the same bits however the chunks are shared out
MONITOR_CHUNKS = 64
SUPERBLOCK_CELLS = 16384


def monitor_chunks(n_cells: int) -> int:
    """The number of monitor chunks of a mesh of ``n_cells`` cells."""
    return max(MONITOR_CHUNKS, -(-int(n_cells) // SUPERBLOCK_CELLS))


def chunk_bounds(n_cells: int, n_chunks: int) -> np.ndarray:
    """``(n_chunks, 2)`` first and end cell of each monitor chunk: chunk ``k`` holds cells
    ``n_cells * k // n_chunks`` to ``n_cells * (k + 1) // n_chunks``."""
    edges = (np.int64(n_cells) * np.arange(n_chunks + 1, dtype=np.int64)) // max(int(n_chunks), 1)
    return np.ascontiguousarray(np.stack([edges[:-1], edges[1:]], axis=1))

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
    cell (``None``: ``TABLES.sigma`` of each cell's type in ``ctype``, looked up per type
    rather than gathered per cell where the coefficients are stored per type); ``es``
    (default 1) scales the penalty parameter per cell (the driver uses ``v / mean(v)``, so
    that the penalty has the same meaning relative to every cell's own target size).

    Given the cell types ``ctype``, and if ``theta`` and ``v`` are the same in every
    cell, the coefficients are stored once per type (``by_cell`` false), which the
    sweep then reads without a per-cell load; the values are the same."""
    theta = np.ascontiguousarray(theta, dtype=np.float64)
    v = np.ascontiguousarray(v, dtype=np.float64)
    if sigma is None and ctype is None:
        raise ValueError("cell_params needs sigma or the cell types")
    shape = np.broadcast_shapes(theta.shape, v.shape, np.shape(ctype if sigma is None else sigma))
    es = np.array(np.broadcast_to(1.0 if es is None else es, shape), dtype=np.float64)  # writable copy
    by_cell = not (
        ctype is not None and shape[0] > 0
        and np.all(theta == theta.flat[0]) and np.all(v == v.flat[0])
    )
    if not by_cell:
        ctype = np.asarray(ctype)
        if sigma is None:  # each present type's weight, the others' rows zero as below
            present = types_present(ctype)
            rows = np.zeros(int(present[-1]) + 1)
            rows[present] = TABLES.sigma[present]
        else:
            rows = np.zeros(int(ctype.max()) + 1)
            rows[ctype] = np.broadcast_to(sigma, shape)
        theta_r = theta.flat[0]
        v_r = v.flat[0]
    else:
        rows = np.broadcast_to(TABLES.sigma[ctype] if sigma is None else sigma, shape)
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
    if by_cell:
        one = -1
    elif sigma is None:
        one = int(present[0]) if present.size == 1 else -1
    else:
        one = -1 if np.any(ctype != ctype.flat[0]) else int(ctype.flat[0])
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


# ----------------------------------------------------------------------------
# matrices S of one quadrature point


@njit_leaf
def jacobian_2d(x, conn, c, cols, r):
    """Physical columns ``J = [x[head_j] - x[tail_j]]`` of cell ``c`` for the point
    described by row ``r`` of ``cols`` (head, tail, head, tail local vertices)."""
    a0 = conn[c, cols[r, 0]]
    z0 = conn[c, cols[r, 1]]
    a1 = conn[c, cols[r, 2]]
    z1 = conn[c, cols[r, 3]]
    return x[a0, 0] - x[z0, 0], x[a0, 1] - x[z0, 1], x[a1, 0] - x[z1, 0], x[a1, 1] - x[z1, 1]


@njit_leaf
def jacobian_3d(x, conn, c, cols, r):
    """3D form of :func:`jacobian_2d`: ``(j00, j10, j20, j01, j11, j21, j02, j12, j22)``."""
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


@njit_leaf
def jacobian_triangle(x, conn, c):
    """:func:`jacobian_2d` of a triangle, whose one point has the columns ``(x1 - x0, x2 - x0)``
    (no column table; ``test_column_layout_the_node_kernels_gather_directly``)."""
    v0 = conn[c, 0]
    v1 = conn[c, 1]
    v2 = conn[c, 2]
    x0 = x[v0, 0]
    y0 = x[v0, 1]
    return x[v1, 0] - x0, x[v1, 1] - y0, x[v2, 0] - x0, x[v2, 1] - y0


@njit_leaf
def jacobian_tetra(x, conn, c):
    """:func:`jacobian_3d` of a tetrahedron: columns ``(x1 - x0, x2 - x0, x3 - x0)``."""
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


@njit_leaf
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


@njit_leaf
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


@njit_leaf
def _tr_det_2d(j00, j10, j01, j11, winv, r):
    """``(tr(S^T S), det S)`` of ``S = J W^{-1}`` from the columns of ``J`` (point row ``r``)."""
    w00 = winv[r, 0]
    w01 = winv[r, 1]
    w10 = winv[r, 3]
    w11 = winv[r, 4]
    s00 = j00 * w00 + j01 * w10
    s01 = j00 * w01 + j01 * w11
    s10 = j10 * w00 + j11 * w10
    s11 = j10 * w01 + j11 * w11
    return s00 * s00 + s01 * s01 + s10 * s10 + s11 * s11, s00 * s11 - s01 * s10


@njit_leaf
def _tr_det_3d(j00, j10, j20, j01, j11, j21, j02, j12, j22, winv, r):
    """3D form of :func:`_tr_det_2d`."""
    w00 = winv[r, 0]
    w01 = winv[r, 1]
    w02 = winv[r, 2]
    w10 = winv[r, 3]
    w11 = winv[r, 4]
    w12 = winv[r, 5]
    w20 = winv[r, 6]
    w21 = winv[r, 7]
    w22 = winv[r, 8]
    s00 = j00 * w00 + j01 * w10 + j02 * w20
    s01 = j00 * w01 + j01 * w11 + j02 * w21
    s02 = j00 * w02 + j01 * w12 + j02 * w22
    s10 = j10 * w00 + j11 * w10 + j12 * w20
    s11 = j10 * w01 + j11 * w11 + j12 * w21
    s12 = j10 * w02 + j11 * w12 + j12 * w22
    s20 = j20 * w00 + j21 * w10 + j22 * w20
    s21 = j20 * w01 + j21 * w11 + j22 * w21
    s22 = j20 * w02 + j21 * w12 + j22 * w22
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
def _point_tr_det(x, conn, c, r, tab, dim, simplex):
    """``(tr(S^T S), det S)`` at point row ``r`` of cell ``c``; ``simplex`` (a constant):
    the cell is a triangle or tetrahedron, whose one point's columns are ``x_k - x_0``."""
    if dim == 2:
        if simplex:
            j00, j10, j01, j11 = jacobian_triangle(x, conn, c)
        else:
            j00, j10, j01, j11 = jacobian_2d(x, conn, c, tab.q_cols, r)
        return _tr_det_2d(j00, j10, j01, j11, tab.q_winv, r)
    if simplex:
        j00, j10, j20, j01, j11, j21, j02, j12, j22 = jacobian_tetra(x, conn, c)
    else:
        j00, j10, j20, j01, j11, j21, j02, j12, j22 = jacobian_3d(x, conn, c, tab.q_cols, r)
    return _tr_det_3d(j00, j10, j20, j01, j11, j21, j02, j12, j22, tab.q_winv, r)


@njit_leaf
def vertex(x, conn, c, lv):
    """Coordinates of local vertex ``lv`` of cell ``c``."""
    v = conn[c, lv]
    return x[v, 0], x[v, 1], x[v, 2]


@njit_leaf
def cross(u0, u1, u2, w0, w1, w2):
    return u1 * w2 - u2 * w1, u2 * w0 - u0 * w2, u0 * w1 - u1 * w0


@njit_leaf
def _hex_corner_tr_det(x, conn, c, adj, k):
    """``(tr(S^T S), det S)`` of the corner-rule point at corner ``k`` of hexahedron
    ``c``, from ``k`` and its three neighbours along the reference axes
    (:func:`localsmooth.metric.cells.hex_corner_table`): ``S`` has the edges ``e_a``
    from ``k`` to them as columns (``W = I``), up to the corner's sign, so
    ``tr = sum_a |e_a|^2`` and ``det S = sign e_0 . (e_1 x e_2)``."""
    x0, y0, z0 = vertex(x, conn, c, k)
    p0x, p0y, p0z = vertex(x, conn, c, adj[k, 0])
    p1x, p1y, p1z = vertex(x, conn, c, adj[k, 1])
    p2x, p2y, p2z = vertex(x, conn, c, adj[k, 2])
    e0x, e0y, e0z = p0x - x0, p0y - y0, p0z - z0
    e1x, e1y, e1z = p1x - x0, p1y - y0, p1z - z0
    e2x, e2y, e2z = p2x - x0, p2y - y0, p2z - z0
    q0, q1, q2 = cross(e1x, e1y, e1z, e2x, e2y, e2z)
    tr = (e0x * e0x + e0y * e0y + e0z * e0z) + (e1x * e1x + e1y * e1y + e1z * e1z) + (e2x * e2x + e2y * e2y + e2z * e2z)
    return tr, float(adj[k, 6]) * (e0x * q0 + e0y * q1 + e0z * q2)


# ----------------------------------------------------------------------------
# per-cell values and the monitor


# the points of the single-type families, constants of their kernels (the loop over a
# cell's points then has a known length)
_N_Q_TRIANGLE = int(TABLES.n_q[TRIANGLE])
_N_Q_QUAD = int(TABLES.n_q[QUAD])
_N_Q_TETRA = int(TABLES.n_q[TETRA])
_N_Q_HEX = int(TABLES.n_q[HEX])


@njit_inline
def _cell_values(x, conn, ctype, tab, dim, cp, eps, c, fam, th, v):
    """``(max E_theta, max beta, min det S, inverted points, sum sigma E, sum sigma det S)``
    over the quadrature points of cell ``c``; the maxima skip inverted points. The
    energy is the barrier form (``inf`` if a point is inverted) for ``eps = 0`` and the
    penalised form of the untangling phase for ``eps > 0``. ``fam``: the mesh's cell
    family (a constant of the kernel): a family of one cell type takes that type's
    points directly (a triangle's and a tetrahedron's one point without the column
    table, a quadrilateral's corners from its four edges, a hexahedron's corners from
    their edges), the same numbers as the tables give; the mixed families read the type
    of each cell, and only the mixed 3D family has the hexahedron corner rule's path.
    ``th``, ``v``: the cell's ``theta`` and target size."""
    max_q = tab.col_head.shape[1]
    if fam == F_TRIANGLE:
        t = TRIANGLE
        n_q = _N_Q_TRIANGLE
    elif fam == F_QUAD:
        t = QUAD
        n_q = _N_Q_QUAD
    elif fam == F_TETRA:
        t = TETRA
        n_q = _N_Q_TETRA
    elif fam == F_HEX:
        t = HEX
        n_q = _N_Q_HEX
    else:
        t = ctype[c]
        n_q = tab.n_q[t]
    w = tab.sigma[t]
    emax = 0.0
    bmax = 0.0
    dmin = np.inf
    ninv = 0
    esum = 0.0
    dsum = 0.0
    if fam == F_QUAD:
        qe = quad_edges(x, conn, c, QUAD)
    for q in range(n_q):
        if fam == F_TRIANGLE or fam == F_TETRA:
            tr, d = _point_tr_det(x, conn, c, t * max_q + q, tab, dim, True)
        elif fam == F_QUAD:
            j00, j10, j01, j11 = quad_corner(qe, q < 2, q == 0 or q == 3)
            tr, d = _tr_det_2d(j00, j10, j01, j11, tab.q_winv, t * max_q + q)
        elif (fam == F_HEX or fam == F_MIXED_3D) and t == HEX:  # corner q from q and its three neighbours
            tr, d = _hex_corner_tr_det(x, conn, c, tab.hex_adj, q)
        else:
            tr, d = _point_tr_det(x, conn, c, t * max_q + q, tab, dim, False)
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


def _scan_kernel(fam: int, parallel: bool = True):
    dim = 2 if fam < F_TETRA else 3

    def scan_cells(x, conn, ctype, tab, cp, eps, bounds, out, dest, q_theta, q_0, det_min, n_inv, energy, det_sum):
        n_chunks = out.shape[0]
        n = conn.shape[0]
        rel = out.shape[1] > 5
        per_cell = det_sum.shape[0] > 0  # det_sum and n_inv; the others too if not empty
        full = q_theta.shape[0] > 0
        scatter = dest.shape[0] > 0
        by_cell = cp.by_cell
        th_all = cp.theta[0] if n > 0 else 0.0
        v_all = cp.v[0] if n > 0 else 1.0
        for ch in prange(n_chunks):
            # the chunk's worst E and beta of the cells without inverted points: its min Q is
            # their reciprocal (1/x is monotone under rounding, so this is the min of the cells' Q)
            emax_all = 0.0
            bmax_all = 0.0
            any_inv = False
            dmin = np.inf
            dvmin = np.inf
            ninv = 0
            esum = 0.0
            for c in range(bounds[ch, 0], bounds[ch, 1]):
                th = th_all
                v = v_all
                if by_cell:  # theta and v per cell (else one of each for the mesh)
                    th = cp.theta[c]
                    v = cp.v[c]
                emax, bmax, dc, nc, ec, dsum = _cell_values(x, conn, ctype, tab, dim, cp, eps, c, fam, th, v)
                if per_cell:
                    k = dest[c] if scatter else c
                    n_inv[k] = nc
                    det_sum[k] = dsum
                    if full:
                        det_min[k] = dc
                        energy[k] = ec
                        q_theta[k] = 0.0 if nc > 0 else 1.0 / emax
                        q_0[k] = 0.0 if nc > 0 else 1.0 / bmax
                dmin = min(dmin, dc)
                if rel:
                    dvmin = min(dvmin, dc / v)
                ninv += nc
                esum += ec
                if nc > 0:
                    any_inv = True
                else:
                    emax_all = max(emax_all, emax)
                    bmax_all = max(bmax_all, bmax)
            out[ch, 0] = 0.0 if any_inv else (min(1.0, 1.0 / emax_all) if emax_all > 0.0 else 1.0)
            out[ch, 1] = 0.0 if any_inv else (min(1.0, 1.0 / bmax_all) if bmax_all > 0.0 else 1.0)
            out[ch, 2] = dmin
            out[ch, 3] = ninv
            out[ch, 4] = esum
            if rel:
                out[ch, 5] = dvmin

    scan_cells.__name__ = scan_cells.__qualname__ = "scan_cells_" + FAMILY_NAMES[fam] + ("" if parallel else "_serial")
    scan_cells.__doc__ = """The monitor's chunk values of the cells (``out``; chunk ``k`` holds cells
    ``bounds[k, 0]`` to ``bounds[k, 1]``) and, where the per-cell arrays are not empty,
    every cell's values (:func:`evaluate_cells`), cell ``c``'s at ``dest[c]`` if ``dest``
    is not empty (with ``q_theta`` empty, only ``n_inv`` and ``det_sum``)."""
    return njit_parallel(scan_cells) if parallel else njit(scan_cells)


# one compiled kernel per cell family, for the monitor and the per-cell values alike: a
# triangle mesh compiles no quadrilateral, 3D or hexahedron code, and a run compiles one
# scan kernel, not two; meshes of fewer than PARALLEL_MIN_CELLS cells take the serial
# variant (SERIAL_SCAN_KERNELS), the same sums of the same chunks
SCAN_KERNELS = tuple(_scan_kernel(f) for f in range(len(FAMILY_NAMES)))
SERIAL_SCAN_KERNELS = tuple(_scan_kernel(f, False) for f in range(len(FAMILY_NAMES)))


def scan_kernel(dim: int, ctype, fam=None, parallel: bool = True):
    """The scan kernel of a mesh of dimension ``dim`` with cell types ``ctype`` (``fam``:
    its cell family, :func:`localsmooth.cells.family`, if known), parallel over its
    chunks or not."""
    return (SCAN_KERNELS if parallel else SERIAL_SCAN_KERNELS)[cell_family(dim, ctype) if fam is None else fam]


_NO_DEST = np.empty(0, np.int64)
_NO_CELLS = (_NO_DEST, np.empty(0), np.empty(0), np.empty(0), np.empty(0, np.int64), np.empty(0), np.empty(0))


def evaluate_cells(x, conn, ctype, tab, dim, cp, eps, q_theta, q_0, det_min, n_inv, energy, det_sum, fam=None,
                   dest=None):
    """Per-cell worst ``Q_theta``, worst ``Q_0``, min ``det S``, inverted points,
    ``sum_q sigma_q E_theta`` and ``sum_q sigma_q det S`` (see :func:`_cell_values`),
    by the scan of the mesh's cell family (``fam``, found from ``ctype`` if not given);
    cell ``c``'s values at ``dest[c]`` if given (a permutation: the cells' values in
    another numbering, without a gather).

    ``Q`` is 0 at a point with ``det S <= 0``; a cell's value is its minimum over points.
    """
    dest = _NO_DEST if dest is None else np.ascontiguousarray(dest, dtype=np.int64)
    kernel = scan_kernel(dim, ctype, fam, runs_parallel(conn.shape[0]))
    kernel(x, conn, ctype, tab, cp, eps, chunk_bounds(conn.shape[0], MONITOR_CHUNKS), np.empty((MONITOR_CHUNKS, 5)),
           dest, q_theta, q_0, det_min, n_inv, energy, det_sum)


def monitor_cells(x, conn, ctype, tab, dim, cp, eps, out, fam=None, bounds=None):
    """The global monitor without per-cell arrays: for each of ``out.shape[0]`` fixed
    chunks of cells, ``out[chunk] = (min Q_theta, min Q_0, min det S, inverted points,
    sum sigma E)`` (as in :func:`evaluate_cells`) and, if ``out`` has a sixth column,
    the minimum over cells of ``min det S / v`` (the untangling phase's measure of
    progress relative to each cell's target size). Chunk boundaries depend only on the
    mesh (``bounds``, default :func:`chunk_bounds` of ``out.shape[0]`` chunks; a
    process of a distributed run gives those of its own chunks), so combining the chunks
    in order is deterministic. ``fam``: the mesh's cell family (:func:`scan_kernel`; a
    caller that monitors many times gives it)."""
    if bounds is None:
        bounds = chunk_bounds(conn.shape[0], out.shape[0])
    scan_kernel(dim, ctype, fam, runs_parallel(conn.shape[0]))(x, conn, ctype, tab, cp, eps, bounds, out, *_NO_CELLS)


class CellValues(NamedTuple):
    q_theta: np.ndarray
    q_0: np.ndarray
    det_min: np.ndarray
    n_inverted: np.ndarray
    energy: np.ndarray
    det_sum: np.ndarray


def evaluate(points, conn, ctype, dim, theta_c, v_c, eps: float = 0.0, fam=None, cp=None, dest=None) -> CellValues:
    """Run the evaluation kernel; arrays are per cell. ``eps > 0`` evaluates the
    energy of the penalised (untangling) functional. ``fam``: the cell family, if known;
    ``cp``: the :func:`cell_params` of ``theta_c`` and ``v_c``, if built (they are then
    not read); ``dest``: where each cell's values go (:func:`evaluate_cells`)."""
    m = conn.shape[0]
    out = CellValues(
        np.empty(m), np.empty(m), np.empty(m), np.empty(m, np.int64), np.empty(m), np.empty(m)
    )
    if cp is None:
        cp = cell_params(theta_c, v_c, TABLES.sigma[ctype], ctype=ctype)
    evaluate_cells(points, conn, ctype, TABLES, dim, cp, float(eps), *out, fam=fam, dest=dest)
    return out


def measure_params(ctype, types=None) -> CellParams:
    """The cell parameters of ``theta = 0``, ``v = 1`` in every cell, stored per type
    (``theta``, ``v`` and ``es`` hold one value: for evaluations without a penalty);
    ``types``: the type codes present in ``ctype``, if known."""
    types = types_present(ctype) if types is None else np.asarray(types)
    rows = np.zeros(max(2, TABLES.sigma.shape[0]))
    rows[: TABLES.sigma.shape[0]] = TABLES.sigma
    k = np.zeros((rows.shape[0], 3))
    k[:, 0] = rows  # sigma (1 - theta); ck = cl = 0
    one = int(types[0]) if types.size == 1 else -1
    return CellParams(np.zeros(1), np.ones(1), k[:, 0], k[:, 1], k[:, 2], np.ones(1), False, one)


def evaluate_measures(points, conn, ctype, dim, fam=None, types=None) -> CellValues:
    """The cells' signed measures (``det_sum``) and inverted points (``n_inverted``),
    without building per-cell parameters (:func:`measure_params`); the other arrays of
    the :class:`CellValues` are empty. ``fam``, ``types``: the cell family and the type
    codes present, if known."""
    m = conn.shape[0]
    none = np.empty(0)
    out = CellValues(none, none, none, np.empty(m, np.int64), none, np.empty(m))
    evaluate_cells(points, conn, ctype, TABLES, dim, measure_params(ctype, types), 0.0, *out, fam=fam)
    return out


def cell_measures(points, conn, ctype, dim) -> np.ndarray:
    """``sum_q sigma_q det S_q`` of every cell: its signed measure in reference units."""
    return evaluate_measures(points, conn, ctype, dim).det_sum


def cell_weights(ctype) -> np.ndarray:
    """``sum_q sigma_q`` of every cell: the measure of its reference cell (one value per
    type, then one gather)."""
    return (TABLES.sigma * TABLES.n_q)[ctype]


def monitor(x, topo, dim, cp, eps: float = 0.0, out=None) -> np.ndarray:
    """The monitor's chunk values (:func:`monitor_cells`) of coordinates ``x``:
    ``(monitor_chunks(n_cells), 6)``, or into ``out``."""
    if out is None:
        out = np.empty((monitor_chunks(topo.conn.shape[0]), 6))
    monitor_cells(x, topo.conn, topo.ctype, TABLES, dim, cp, float(eps), out)
    return out


def theta_per_cell(theta, n_cells: int) -> tuple[np.ndarray, float | None]:
    """``theta`` as one value per cell, and the scalar it was (``None`` if per cell)."""
    th = np.asarray(theta, dtype=float)
    if th.ndim == 0:
        if not 0.0 <= float(th) < 1.0:
            raise InvalidMeshError("theta must lie in [0, 1)")
        return np.full(n_cells, float(th)), float(th)
    if th.shape != (n_cells,):
        raise InvalidMeshError(f"theta must be a scalar or have one value per cell ({n_cells}), got shape {th.shape}")
    arr = np.ascontiguousarray(th)
    if not np.all((arr >= 0.0) & (arr < 1.0)):
        raise InvalidMeshError("theta must lie in [0, 1)")
    return arr, None


def target_sizes(x, conn, ctype, dim, target, measures=None) -> np.ndarray:
    """Per-cell target size ``v`` (in the order of ``conn``): ``'mean'``, the mean
    ``det S`` of the mesh ``x`` (the paper's default); ``'initial'``, each cell's own
    mean ``det S`` (the mean where it is not positive); a positive number; or one
    positive value per cell. ``measures``: the cells' ``sum_q sigma_q det S_q`` on
    ``x`` (:func:`cell_measures`), if known."""
    n = conn.shape[0]
    if isinstance(target, str):
        if target not in ("mean", "initial"):
            raise ValueError(f"target must be 'mean', 'initial', a positive number or an array, got {target!r}")
        det_sum = cell_measures(x, conn, ctype, dim) if measures is None else measures
        weights = cell_weights(ctype)
        mean = float(det_sum.sum() / weights.sum())
        if not mean > 0:
            raise InvalidMeshError("the mean cell size of the mesh is not positive")
        if target == "mean":
            return np.full(n, mean)
        v = det_sum / weights
        return np.where(v > 0, v, mean)
    arr = np.asarray(target, dtype=float)
    v = np.full(n, float(arr)) if arr.ndim == 0 else np.ascontiguousarray(arr)
    if v.shape != (n,):
        raise InvalidMeshError(f"target sizes must be a scalar or one per cell ({n}), got shape {arr.shape}")
    if not np.all(np.isfinite(v) & (v > 0)):
        raise InvalidMeshError("target sizes must be positive and finite")
    return v
