r"""The multilevel hierarchy: coarse unknowns (dofs) and their fine-node weights.

A Gauss-Seidel sweep of single-node moves removes local distortion quickly but
needs a number of sweeps that grows with the mesh for a smooth distortion spanning
it. A *coarse move* displaces a whole set of nodes ``k`` by ``w_k delta`` with one
common ``delta`` and fixed weights ``w_k`` in ``[0, 1]`` (docs/design.md section 7). In
every cell it touches, ``S`` changes by ``delta h^T`` with

.. math::  h = \sum_k w_k h_k = W^{-T} \sum_k w_k g_k ,

so ``det S`` stays affine and ``tr(S^T S)`` quadratic in ``delta``: a coarse move is
the same convex 2x2 / 3x3 problem as a node move, with the same exact feasibility
bound, and every level keeps validity and the monotone decrease of ``I_h``.

The hierarchy (:func:`build_hierarchy`), built once per topology:

1. the node graph of the cell edges; fixed and sliding nodes are *held* (sliding
   nodes move only in the single-node sweep, along their constraint);
2. greedy aggregation of each level's graph (a node all of whose neighbours are
   still unassigned starts an aggregate with them, leftovers join a neighbouring
   aggregate), never mixing held and movable nodes, so held aggregates exist at
   every level;
3. the tentative prolongator (aggregate indicators) smoothed by
   :data:`SMOOTHING_STEPS` damped Jacobi steps of the graph Laplacian,
   ``P = (I - omega D^{-1} L)^k P_tent`` with ``omega = 2/3``, the columns of held
   aggregates dropped (and, after the first step, the rows of held nodes kept
   zero): non-negative weights that sum to one away from held nodes and taper
   towards them at the scale of each level. One step gives plateau-shaped weights
   whose cycle counts still grow with the mesh; three give smooth bumps;
4. fine-node weights of level ``l`` as the product ``Phi_l = P_0 P_1 ... P_{l-1}``
   (weights below :data:`DROP` are dropped), stored per coarse unknown (*dof*) as
   its nodes and weights;
5. the dofs cut into blocks of consecutive dofs (neighbouring aggregates, about
   :data:`COARSE_BLOCK_NODES` fine nodes' worth, at least 64 blocks) and a greedy
   colouring of the blocks (two blocks conflict when the supports of a dof of each
   share a cell), so that the blocks of one colour are independent and run in
   parallel, like the node blocks of a sweep, while the dofs of a block move one
   after another over cells that stay in the caches (their supports overlap). No list
   of cells is stored: a dof's cells are reached from its nodes' adjacency, each cell
   from the first of its vertices in the support.

Every step but the aggregation, the first prolongator and the Jacobi matrix (serial,
and cheap) runs in parallel compiled code: the edge graph from the node-to-cell
incidences, the graph of the next level from the aggregates' members, the weight
products in two passes (count, then write in place), the transposes by pieces of rows,
and one pass over the cells per level for the support point counts and the blocks'
conflicts. Each result is defined without reference to the pieces, so the hierarchy
does not depend on the thread count.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numba
import numpy as np
from numba import prange

from ..._jit import njit, njit_parallel
from ...cells import EDGES, TABLES
from ...topology.colouring import greedy_colours_dense

#: Jacobi damping of the aggregate indicators, and the number of damped Jacobi steps
OMEGA = 2.0 / 3.0


SMOOTHING_STEPS = 3


#: graph radius of the aggregates (a larger radius on the first level needs more cycles)
AGGREGATE_RADIUS = 1


#: fine-node weights below this are dropped from a level
DROP = 1e-3


#: fine nodes' worth of aggregates per block of dofs (:func:`block_size`)
COARSE_BLOCK_NODES = 4096


#: rows per parallel chunk of the weight products (:func:`_compose`)
COMPOSE_ROWS = 4096


#: stop coarsening at a level of at most this many dofs: the levels below it cost as much
#: per cycle as any other (their supports span the mesh) and do not save cycles
COARSEST_DOFS = 32


#: stop coarsening when a level keeps more than this fraction of the dofs
MIN_COARSENING = 0.85


class Level(NamedTuple):
    """One coarse level, as plain arrays (internal node numbering).

    ``dof_node[dof_ptr[a]:dof_ptr[a + 1]]`` are the nodes of dof ``a`` (ascending) and
    ``dof_w`` their weights. The dofs are cut into blocks of consecutive dofs
    (:func:`block_size`; neighbouring aggregates): ``colour_ptr[c]:colour_ptr[c + 1]``
    are the blocks of colour ``c`` and ``dofs[block_ptr[b]:block_ptr[b + 1]]`` the dofs
    of block ``b`` (ascending); no cell touches the supports of two blocks of one
    colour. ``dof_points[a]`` is the number of quadrature points of the
    cells that dof ``a``'s support touches. The cells themselves are found from the
    nodes' adjacency when needed, each from the first of its vertices in the support.
    """

    dof_ptr: np.ndarray  # (n_dofs + 1,) int64
    dof_node: np.ndarray  # int32
    dof_w: np.ndarray  # float32
    colour_ptr: np.ndarray  # int64
    block_ptr: np.ndarray  # int64
    dofs: np.ndarray  # int64
    dof_points: np.ndarray  # int64


class Hierarchy(NamedTuple):
    """The coarse levels, finest first (the fine level itself is the ordinary sweep)."""

    levels: tuple
    setup_time: float

    @property
    def n_levels(self) -> int:
        """Number of levels including the fine one."""
        return 1 + len(self.levels)

    def dof_counts(self) -> list:
        return [int(lev.dof_ptr.size - 1) for lev in self.levels]

    def nbytes(self) -> int:
        return int(sum(a.nbytes for lev in self.levels for a in lev))


# ----------------------------------------------------------------------------
# set-up
#
# Every kernel below works in parallel over fixed pieces of its rows, cells or dofs and
# gives a result that is defined without reference to the pieces (rows sorted, sets,
# integer counts, sums in the order of a row's entries), so the hierarchy is the same
# for every number of threads.


def _corner_neighbours():
    """``(count, nbr)``: ``nbr[t, k, :count[t, k]]`` are the corners joined to corner
    ``k`` of a cell of type ``t`` by an edge."""
    width = max(len(TABLES.n_verts), 1)
    nv = int(TABLES.n_verts.max())
    count = np.zeros((width, nv), np.int64)
    nbr = np.zeros((width, nv, nv), np.int64)
    for t, edges in enumerate(EDGES):
        for a, b in edges:
            nbr[t, a, count[t, a]] = b
            count[t, a] += 1
            nbr[t, b, count[t, b]] = a
            count[t, b] += 1
    return count, nbr


CORNER_COUNT, CORNER_NBR = _corner_neighbours()


@njit
def _sort_row(col, lo, hi):
    """Insertion sort of ``col[lo:hi]`` (short rows)."""
    for a in range(lo + 1, hi):
        v = col[a]
        b = a - 1
        while b >= lo and col[b] > v:
            col[b + 1] = col[b]
            b -= 1
        col[b + 1] = v


@njit
def _node_row(i, conn, ctype, node_ptr, node_cell, node_corner, c_count, c_nbr, stamp, out, pos):
    """Write the distinct edge neighbours of node ``i`` at ``out[pos:]`` (when ``out``
    is not empty) and return their number; ``stamp`` holds node numbers."""
    m = 0
    for r in range(node_ptr[i], node_ptr[i + 1]):
        c = node_cell[r]
        t = ctype[c]
        k = node_corner[r]
        for s in range(c_count[t, k]):
            j = conn[c, c_nbr[t, k, s]]
            if j != i and stamp[j] != i:
                stamp[j] = i
                if out.size:
                    out[pos + m] = j
                m += 1
    return m


@njit
def _group_row(a, ptr, adj, agg, m_ptr, m_node, stamp, out, pos):
    """Write the distinct aggregates other than ``a`` next to a member of aggregate
    ``a`` at ``out[pos:]`` (when ``out`` is not empty) and return their number."""
    m = 0
    for s in range(m_ptr[a], m_ptr[a + 1]):
        i = m_node[s]
        for e in range(ptr[i], ptr[i + 1]):
            b = agg[adj[e]]
            if b != a and stamp[b] != a:
                stamp[b] = a
                if out.size:
                    out[pos + m] = b
                m += 1
    return m


@njit_parallel
def _graph_pass(quotient, g_ptr, g_adj, stamps, conn, ctype, node_ptr, node_cell, node_corner, c_count, c_nbr, ptr,
                adj, agg, m_ptr, m_node):
    """One pass over the rows of a graph, in pieces (one per row of ``stamps``, -1): the
    edge graph of the cells (rows: nodes) or, with ``quotient``, the graph of the
    aggregates ``agg`` of the graph ``ptr``/``adj`` (rows: aggregates, members
    ``m_node[m_ptr[a]:m_ptr[a + 1]]``). With ``g_adj`` empty, counts each row into
    ``g_ptr[r + 1]``; else writes the rows at ``g_ptr[r]``, ascending."""
    n = g_ptr.size - 1
    n_ch = stamps.shape[0]
    for ch in prange(n_ch):
        st = stamps[ch]
        for r in range((n * ch) // n_ch, (n * (ch + 1)) // n_ch):
            pos = g_ptr[r] if g_adj.size else 0
            if quotient:
                m = _group_row(r, ptr, adj, agg, m_ptr, m_node, st, g_adj, pos)
            else:
                m = _node_row(r, conn, ctype, node_ptr, node_cell, node_corner, c_count, c_nbr, st, g_adj, pos)
            if g_adj.size:
                _sort_row(g_adj, pos, pos + m)
            else:
                g_ptr[r + 1] = m


def _pieces() -> int:
    """Pieces of a parallel set-up loop: the thread count (results do not depend on it)."""
    return max(1, numba.config.NUMBA_NUM_THREADS)


def _two_passes(n_rows, n_stamp, quotient, *args):
    """:func:`_graph_pass` twice: counts, then the rows in place."""
    stamps = np.full((_pieces(), n_stamp), -1, np.int64)
    g_ptr = np.zeros(n_rows + 1, np.int64)
    _graph_pass(quotient, g_ptr, np.zeros(0, np.int64), stamps, *args)
    np.cumsum(g_ptr, out=g_ptr)
    g_adj = np.empty(g_ptr[-1], np.int64)
    stamps[:] = -1
    _graph_pass(quotient, g_ptr, g_adj, stamps, *args)
    return g_ptr, g_adj


_NONE = np.zeros(0, np.int64)
_NONE2 = np.zeros((0, 0), np.int64)
_NONE3 = np.zeros((0, 0, 0), np.int64)


def node_graph(topo):
    """CSR ``(ptr, adj)`` of the graph of cell edges of ``topo`` (rows sorted, no loops)."""
    n = topo.node_ptr.size - 1
    return _two_passes(n, n, False, topo.conn, topo.ctype, topo.node_ptr, topo.node_cell, topo.node_corner,
                       CORNER_COUNT, CORNER_NBR, _NONE, _NONE, _NONE, _NONE, _NONE)


def coarse_graph(ptr, adj, agg, na):
    """The graph of the next level: aggregates joined when an edge joins their members
    (rows sorted, no loops)."""
    m_ptr = np.zeros(na + 1, np.int64)
    np.cumsum(np.bincount(agg, minlength=na), out=m_ptr[1:])
    return _two_passes(na, na, True, _NONE2, _NONE, _NONE, _NONE, _NONE, _NONE2, _NONE3, ptr, adj, agg, m_ptr,
                       _members(agg, m_ptr))


@njit
def _members(agg, m_ptr):
    """The nodes of each aggregate, ascending, at ``m_ptr[a]:m_ptr[a + 1]`` (a counting
    sort of ``agg``: the stable argsort)."""
    fill = m_ptr[:-1].copy()
    out = np.empty(agg.size, np.int64)
    for i in range(agg.size):
        a = agg[i]
        out[fill[a]] = i
        fill[a] += 1
    return out


@njit
def _aggregate(ptr, adj, held, radius):
    """Greedy aggregation; returns ``(aggregate of each node, number of aggregates)``.

    A node whose graph neighbourhood of the given radius (same held state) is still
    unassigned starts an aggregate with that neighbourhood; the nodes left over join
    the aggregate of a neighbour, or form their own."""
    n = ptr.size - 1
    agg = np.full(n, -1, np.int64)
    mark = np.full(n, -1, np.int64)
    queue = np.empty(n, np.int64)
    na = 0
    for i in range(n):
        if agg[i] >= 0:
            continue
        # breadth-first ball of the radius around i
        queue[0] = i
        mark[i] = i
        head = 0
        tail = 1
        level_end = 1
        depth = 0
        ok = True
        while head < tail and ok:
            if head == level_end:
                depth += 1
                level_end = tail
            if depth >= radius:
                break
            u = queue[head]
            head += 1
            for e in range(ptr[u], ptr[u + 1]):
                j = adj[e]
                if held[j] != held[i] or mark[j] == i:
                    continue
                if agg[j] >= 0:
                    ok = False
                    break
                mark[j] = i
                queue[tail] = j
                tail += 1
        if ok:
            for s in range(tail):
                agg[queue[s]] = na
            na += 1
    first = agg.copy()
    for i in range(n):
        if agg[i] >= 0:
            continue
        for e in range(ptr[i], ptr[i + 1]):
            j = adj[e]
            if held[j] == held[i] and first[j] >= 0:
                agg[i] = first[j]
                break
        if agg[i] < 0:
            agg[i] = na
            na += 1
    return agg, na


@njit
def _prolongator(ptr, adj, agg, held_agg, omega):
    """Rows of ``P = (I - omega D^-1 L) P_tent`` over the nodes of one level, columns of
    held aggregates dropped. Returns CSR
    ``(p_ptr, p_col, p_val)``."""
    n = ptr.size - 1
    cap = n + adj.size
    p_ptr = np.zeros(n + 1, np.int64)
    p_col = np.empty(cap, np.int32)  # column numbers below 2^31: half the memory of the products
    p_val = np.empty(cap)
    pos = 0
    for i in range(n):
        deg = ptr[i + 1] - ptr[i]
        start = pos
        own = agg[i]
        if not held_agg[own]:
            p_col[pos] = own
            p_val[pos] = 1.0 - omega if deg > 0 else 1.0
            pos += 1
        for e in range(ptr[i], ptr[i + 1]):
            a = agg[adj[e]]
            if held_agg[a]:
                continue
            w = omega / deg
            found = False
            for r in range(start, pos):
                if p_col[r] == a:
                    p_val[r] += w
                    found = True
                    break
            if not found:
                p_col[pos] = a
                p_val[pos] = w
                pos += 1
        p_ptr[i + 1] = pos
    return p_ptr, p_col[:pos].copy(), p_val[:pos].copy()


@njit
def _jacobi(ptr, adj, held, omega):
    """CSR of ``I - omega D^-1 L`` over the nodes of one level, held rows zero; a row
    holds its diagonal first, then its neighbours in order."""
    n = ptr.size - 1
    j_ptr = np.zeros(n + 1, np.int64)
    for i in range(n):
        j_ptr[i + 1] = j_ptr[i] + (0 if held[i] else 1 + ptr[i + 1] - ptr[i])
    j_col = np.empty(j_ptr[n], np.int32)
    j_val = np.empty(j_ptr[n])
    for i in range(n):
        if held[i]:
            continue
        deg = ptr[i + 1] - ptr[i]
        pos = j_ptr[i]
        j_col[pos] = i
        j_val[pos] = 1.0 - omega if deg > 0 else 1.0
        for e in range(ptr[i], ptr[i + 1]):
            pos += 1
            j_col[pos] = adj[e]
            j_val[pos] = omega / deg
    return j_ptr, j_col, j_val


@njit
def _product_rows(f_ptr, f_col, f_val, p_ptr, p_col, p_val, drop, lo, hi, acc, mark, cols, out_ptr, out_col, out_val):
    """Rows ``lo:hi`` of ``F P``, each row's columns in the order they are first reached
    and each sum in the order of the row's entries in ``F``. With ``out_col`` empty,
    counts each row's kept entries into ``out_ptr[i + 1]``; else writes the row at
    ``out_ptr[i]``. ``mark`` holds row numbers, so it needs no reset between rows."""
    write = out_col.size > 0
    for i in range(lo, hi):
        m = 0
        for e in range(f_ptr[i], f_ptr[i + 1]):
            a = f_col[e]
            w = f_val[e]
            for r in range(p_ptr[a], p_ptr[a + 1]):
                b = p_col[r]
                if mark[b] != i:
                    mark[b] = i
                    acc[b] = 0.0
                    cols[m] = b
                    m += 1
                acc[b] += w * p_val[r]
        q = out_ptr[i] if write else 0
        for s in range(m):
            b = cols[s]
            if acc[b] >= drop:
                if write:
                    out_col[q] = b
                    out_val[q] = acc[b]
                q += 1
        if not write:
            out_ptr[i + 1] = q


@njit_parallel
def _product_pass(f_ptr, f_col, f_val, p_ptr, p_col, p_val, drop, rows_per_chunk, acc, mark, cols, out_ptr, out_col,
                  out_val):
    """:func:`_product_rows` over chunks of ``rows_per_chunk`` rows in parallel; ``acc``,
    ``mark`` (-1) and ``cols`` are ``(threads, columns of P)`` scratch."""
    n = f_ptr.size - 1
    for ch in prange(-(-n // rows_per_chunk)):
        tid = numba.get_thread_id()
        _product_rows(f_ptr, f_col, f_val, p_ptr, p_col, p_val, drop, ch * rows_per_chunk,
                      min(n, (ch + 1) * rows_per_chunk), acc[tid], mark[tid], cols[tid], out_ptr, out_col, out_val)


def compose(f_ptr, f_col, f_val, p_ptr, p_col, p_val, n_cols, drop, rows_per_chunk=COMPOSE_ROWS):
    """Row-wise product ``F P`` of two CSR matrices; entries below ``drop`` removed.

    Two passes of :func:`_product_pass`: the first counts each row's kept entries, the
    second writes them in place. A row's entries (in the order they are first reached)
    and sums depend on the row alone, so the result does not depend on the number of
    threads. The columns are ``int32`` (as the set-up's ``F`` and ``P`` give them)."""
    k = numba.config.NUMBA_NUM_THREADS
    n = f_ptr.size - 1
    acc, mark, cols = np.zeros((k, n_cols)), np.full((k, n_cols), -1, np.int64), np.empty((k, n_cols), np.int64)
    out_ptr = np.zeros(n + 1, np.int64)
    _product_pass(f_ptr, f_col, f_val, p_ptr, p_col, p_val, drop, rows_per_chunk, acc, mark, cols, out_ptr,
                  np.zeros(0, np.int32), np.zeros(0))
    np.cumsum(out_ptr, out=out_ptr)
    out_col, out_val = np.empty(out_ptr[-1], np.int32), np.empty(out_ptr[-1])
    mark[:] = -1
    _product_pass(f_ptr, f_col, f_val, p_ptr, p_col, p_val, drop, rows_per_chunk, acc, mark, cols, out_ptr, out_col,
                  out_val)
    return out_ptr, out_col, out_val


@njit_parallel
def _transpose_pass(ptr, col, val, renum, fill, rows, vals):
    """One pass of :func:`transpose` over ``fill.shape[0]`` pieces of rows: with ``rows``
    empty, counts each piece's entries per column into its row of ``fill`` (zeros);
    else writes them from the places in ``fill`` on."""
    n = ptr.size - 1
    n_ch = fill.shape[0]
    for ch in prange(n_ch):
        f = fill[ch]
        for i in range((n * ch) // n_ch, (n * (ch + 1)) // n_ch):
            for e in range(ptr[i], ptr[i + 1]):
                a = renum[col[e]]
                if rows.size:
                    rows[f[a]] = i
                    vals[f[a]] = val[e]
                f[a] += 1


def transpose(ptr, col, val, n_cols, renum=None):
    """CSR of the transpose, ``(t_ptr, rows int32, values float32)``, of the matrix whose
    entry ``e`` is in column ``renum[col[e]]`` (default: ``col[e]``): each column's rows
    ascending. Two passes over pieces of the rows: counts per piece and column, then
    each piece writes its entries from its place in every column."""
    if renum is None:
        renum = np.arange(n_cols, dtype=np.int64)
    fill = np.zeros((_pieces(), n_cols), np.int64)
    _transpose_pass(ptr, col, val, renum, fill, np.zeros(0, np.int32), np.zeros(0, np.float32))
    per_col = fill.T.ravel()  # column by column, the pieces in order
    start = np.cumsum(per_col) - per_col
    t_ptr = np.zeros(n_cols + 1, np.int64)
    np.cumsum(fill.sum(axis=0), out=t_ptr[1:])
    fill = np.ascontiguousarray(start.reshape(n_cols, -1).T)
    rows, vals = np.empty(col.size, np.int32), np.empty(col.size, np.float32)
    _transpose_pass(ptr, col, val, renum, fill, rows, vals)
    return t_ptr, rows, vals


@njit_parallel
def _cell_pass(phi_ptr, phi_dof, renum, size, conn, ctype, n_verts, n_q, dstamp, bstamp, blist, points, conflict):
    """One pass over the cells of a level: each cell adds its quadrature points to every
    dof whose support it touches (a dof's support touches the cells of which a vertex
    has a weight of it), into its piece's row of ``points``, and marks every pair of
    blocks (``size`` consecutive dofs) whose supports it touches in ``conflict``; the
    dof of entry ``f`` is ``renum[phi_dof[f]]``.
    Per piece scratch: ``dstamp`` over dofs, ``bstamp`` and ``blist`` over blocks (-1);
    every write to ``conflict`` is a 1, so its pieces may meet."""
    n_cells = conn.shape[0]
    n_ch = dstamp.shape[0]
    for ch in prange(n_ch):
        ds = dstamp[ch]
        bs = bstamp[ch]
        bl = blist[ch]
        pts = points[ch]
        prev = np.empty(bl.size, np.int64)
        n_prev = -1
        for c in range((n_cells * ch) // n_ch, (n_cells * (ch + 1)) // n_ch):
            t = ctype[c]
            nq = n_q[t]
            nb = 0
            for k in range(n_verts[t]):
                v = conn[c, k]
                for f in range(phi_ptr[v], phi_ptr[v + 1]):
                    a = renum[phi_dof[f]]
                    if ds[a] == c:
                        continue
                    ds[a] = c
                    pts[a] += nq
                    b = a // size
                    if bs[b] != c:
                        bs[b] = c
                        bl[nb] = b
                        nb += 1
            # the cells of a piece come in a local order, so a cell mostly touches the very
            # blocks of the cell before it: then its pairs are marked already
            same = nb == n_prev
            for p in range(nb):
                if same and bl[p] != prev[p]:
                    same = False
                prev[p] = bl[p]
            n_prev = nb
            if same:
                continue
            for p in range(nb):
                row = conflict[bl[p]]
                for q in range(nb):
                    if row[bl[q]] == 0:  # read first: no write to a line another piece may read
                        row[bl[q]] = 1


def support_and_conflicts(phi_ptr, phi_dof, n_dofs, size, topo, renum=None):
    """``(points, conflict)``: the quadrature points of the cells each dof's support
    touches, and the dense conflict matrix of the blocks of ``size`` consecutive dofs
    (two conflict when a cell touches the supports of a dof of each); ``renum`` (default:
    none) numbers the dofs of ``phi_dof``."""
    if renum is None:
        renum = np.arange(n_dofs, dtype=np.int64)
    k = _pieces()
    n_blocks = -(-n_dofs // size)
    points = np.zeros((k, n_dofs), np.int64)
    conflict = np.zeros((n_blocks, n_blocks), np.uint8)
    _cell_pass(phi_ptr, phi_dof, renum, size, topo.conn, topo.ctype, TABLES.n_verts, TABLES.n_q,
               np.full((k, n_dofs), -1, np.int64), np.full((k, n_blocks), -1, np.int64),
               np.empty((k, n_blocks), np.int64), points, conflict)
    return points.sum(axis=0), conflict


def block_size(n_dofs: int, n_free: int) -> int:
    """Dofs per block of a level with ``n_dofs`` dofs over ``n_free`` movable fine
    nodes: about :data:`COARSE_BLOCK_NODES` fine nodes' worth of aggregates, and at
    least 64 blocks (so that every colour has blocks to share among threads)."""
    return max(1, min(COARSE_BLOCK_NODES * n_dofs // max(1, n_free), n_dofs // 64))


@njit
def _kept_rows(ptr, col, val, keep, drop):
    """CSR ``ptr, col, val`` with the rows not in ``keep`` emptied and the entries below
    ``drop`` removed (order kept)."""
    n = ptr.size - 1
    out_ptr = np.zeros(n + 1, np.int64)
    for i in range(n):
        m = 0
        if keep[i]:
            for e in range(ptr[i], ptr[i + 1]):
                if val[e] >= drop:
                    m += 1
        out_ptr[i + 1] = out_ptr[i] + m
    out_col = np.empty(out_ptr[n], col.dtype)
    out_val = np.empty(out_ptr[n], val.dtype)
    q = 0
    for i in range(n):
        if keep[i]:
            for e in range(ptr[i], ptr[i + 1]):
                if val[e] >= drop:
                    out_col[q] = col[e]
                    out_val[q] = val[e]
                    q += 1
    return out_ptr, out_col, out_val


def _level(phi_ptr, phi_dof, phi_val, renum, n_dofs, n_free, topo) -> Level:
    dof_ptr, dof_node, dof_w = transpose(phi_ptr, phi_dof, phi_val, n_dofs, renum)
    size = block_size(n_dofs, n_free)
    points, conflict = support_and_conflicts(phi_ptr, phi_dof, n_dofs, size, topo, renum)
    colour = greedy_colours_dense(conflict)
    n_col = int(colour.max()) + 1 if n_dofs else 0
    colour_ptr = np.zeros(n_col + 1, np.int64)
    np.cumsum(np.bincount(colour, minlength=n_col), out=colour_ptr[1:])
    order = np.argsort(colour, kind="stable").astype(np.int64)  # blocks by colour, ascending within
    sizes = np.minimum(size, n_dofs - order * size)
    block_ptr = np.zeros(order.size + 1, np.int64)
    np.cumsum(sizes, out=block_ptr[1:])
    dofs = (order[:, None] * size + np.arange(size)[None, :])
    dofs = dofs[dofs < n_dofs].astype(np.int64) if order.size else np.zeros(0, np.int64)
    return Level(dof_ptr, dof_node, dof_w, colour_ptr, block_ptr, np.ascontiguousarray(dofs), points)


def build_hierarchy(topo, movable: np.ndarray, max_levels: int = 30, min_dofs: int = COARSEST_DOFS) -> Hierarchy:
    """Coarse levels for the nodes ``movable`` (internal numbering) of ``topo``.

    Levels are added while the number of movable aggregates shrinks by at least
    ``1 - MIN_COARSENING`` and the last level has more than ``min_dofs`` dofs (the
    first coarse level is built whenever more than one node can move), up to
    ``max_levels`` levels in all (the fine one included).
    """
    t0 = time.perf_counter()
    ptr, adj = node_graph(topo)
    held = ~np.asarray(movable, dtype=bool)
    phi_ptr = phi_col = phi_val = None  # Phi_0: the identity on the movable nodes
    n_free = int((~held).sum())
    n_fine = n_free
    levels = []
    while len(levels) + 1 < max_levels and n_free > (min_dofs if levels else 1):
        agg, na = _aggregate(ptr, adj, held, AGGREGATE_RADIUS)
        held_agg = np.zeros(na, bool)
        held_agg[agg[held]] = True
        na_free = int((~held_agg).sum())
        if na_free == 0 or na_free > MIN_COARSENING * n_free:
            break
        p_ptr, p_col, p_val = _prolongator(ptr, adj, agg, held_agg, OMEGA)
        if SMOOTHING_STEPS > 1:
            # more damped Jacobi steps on the level's graph (held rows stay zero)
            j_ptr, j_col, j_val = _jacobi(ptr, adj, held, OMEGA)
            for _ in range(SMOOTHING_STEPS - 1):
                p_ptr, p_col, p_val = compose(j_ptr, j_col, j_val, p_ptr, p_col, p_val, na, 0.0)
            del j_ptr, j_col, j_val  # the largest arrays of the set-up are freed as soon as done with
        if levels:
            phi_ptr, phi_col, phi_val = compose(phi_ptr, phi_col, phi_val, p_ptr, p_col, p_val, na, DROP)
        else:
            # Phi_0 is the identity on the movable nodes: Phi_1 is P with the rows of held
            # nodes emptied and the entries below DROP removed (what the product gives)
            phi_ptr, phi_col, phi_val = _kept_rows(p_ptr, p_col, p_val, ~held, DROP)
        del p_ptr, p_col, p_val
        # dofs numbered among the movable aggregates only
        renum = np.cumsum(~held_agg) - 1
        levels.append(_level(phi_ptr, phi_col, phi_val, renum, na_free, n_fine, topo))
        # graph of the next level
        ptr, adj = coarse_graph(ptr, adj, agg, na)
        held = held_agg
        n_free = na_free
    return Hierarchy(tuple(levels), time.perf_counter() - t0)
