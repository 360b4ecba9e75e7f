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


#: rows per parallel chunk of the weight products, and chunks per wave (:func:`_compose`)
COMPOSE_ROWS = 4096


COMPOSE_WAVE = 16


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


def node_graph(conn: np.ndarray, ctype: np.ndarray, n: int):
    """CSR ``(ptr, adj)`` of the graph of cell edges over ``n`` nodes (sorted, no loops)."""
    heads, tails = [], []
    for t in np.unique(ctype):
        cc = conn[ctype == t]
        for a, b in EDGES[int(t)]:
            heads.append(cc[:, a])
            tails.append(cc[:, b])
    if not heads:
        return np.zeros(n + 1, np.int64), np.zeros(0, np.int64)
    i = np.concatenate(heads + tails).astype(np.int64)
    j = np.concatenate(tails + heads).astype(np.int64)
    return _csr_from_pairs(i, j, n)


def _csr_from_pairs(i, j, n):
    """CSR ``(ptr, adj)`` of the pairs ``(i[e], j[e])`` over ``n`` rows: each row's
    columns sorted and unique, loops ``i == j`` dropped."""
    i = np.ascontiguousarray(i, dtype=np.int64)
    j = np.ascontiguousarray(j, dtype=np.int64)
    return _pairs_to_csr(i, j, n)


@njit
def _pairs_to_csr(i, j, n):
    # counting sort of the pairs by row, then each (short) row sorted and deduplicated
    ptr = np.zeros(n + 1, np.int64)
    for e in range(i.size):
        if i[e] != j[e]:
            ptr[i[e] + 1] += 1
    for r in range(n):
        ptr[r + 1] += ptr[r]
    fill = ptr[:-1].copy()
    col = np.empty(ptr[n], np.int64)
    for e in range(i.size):
        if i[e] != j[e]:
            col[fill[i[e]]] = j[e]
            fill[i[e]] += 1
    out_ptr = np.zeros(n + 1, np.int64)
    pos = 0
    for r in range(n):
        lo = ptr[r]
        hi = ptr[r + 1]
        for a in range(lo + 1, hi):  # insertion sort of the row
            v = col[a]
            b = a - 1
            while b >= lo and col[b] > v:
                col[b + 1] = col[b]
                b -= 1
            col[b + 1] = v
        for a in range(lo, hi):
            if a == lo or col[a] != col[a - 1]:
                col[pos] = col[a]  # pos <= a: compaction in place
                pos += 1
        out_ptr[r + 1] = pos
    return out_ptr, col[:pos].copy()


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
    held aggregates dropped. Returns CSR ``(p_ptr, p_col, p_val)``."""
    n = ptr.size - 1
    cap = n + adj.size
    p_ptr = np.zeros(n + 1, np.int64)
    p_col = np.empty(cap, np.int64)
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
    """CSR of ``I - omega D^-1 L`` over the nodes of one level, held rows zero."""
    n = ptr.size - 1
    j_ptr = np.zeros(n + 1, np.int64)
    j_col = np.empty(n + adj.size, np.int64)
    j_val = np.empty(n + adj.size)
    pos = 0
    for i in range(n):
        deg = ptr[i + 1] - ptr[i]
        if not held[i]:
            j_col[pos] = i
            j_val[pos] = 1.0 - omega if deg > 0 else 1.0
            pos += 1
            for e in range(ptr[i], ptr[i + 1]):
                j_col[pos] = adj[e]
                j_val[pos] = omega / deg
                pos += 1
        j_ptr[i + 1] = pos
    return j_ptr, j_col[:pos].copy(), j_val[:pos].copy()


@njit
def _chunk_bound(f_ptr, f_col, p_ptr, lo, hi):
    """Products of rows ``lo:hi`` of ``F P``: a bound on their entries."""
    tot = 0
    for i in range(lo, hi):
        for e in range(f_ptr[i], f_ptr[i + 1]):
            a = f_col[e]
            tot += p_ptr[a + 1] - p_ptr[a]
    return tot


@njit
def _chunk_product(f_ptr, f_col, f_val, p_ptr, p_col, p_val, drop, lo, hi, acc, mark, cols, t_col, t_val, row_len):
    """Rows ``lo:hi`` of ``F P`` into ``t_col``/``t_val`` (their entries one after
    another) and each row's length into ``row_len[i + 1]``; returns the entries
    written. ``mark`` holds row numbers, so it needs no reset between rows."""
    q = 0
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
        kept = 0
        for s in range(m):
            b = cols[s]
            if acc[b] >= drop:
                t_col[q] = b
                t_val[q] = acc[b]
                q += 1
                kept += 1
        row_len[i + 1] = kept
    return q


@njit_parallel
def _compose(f_ptr, f_col, f_val, p_ptr, p_col, p_val, drop, rows_per_chunk, acc, mark, cols):
    """Row-wise product ``F P`` of two CSR matrices; entries below ``drop`` removed.

    The rows are cut into chunks of ``rows_per_chunk``; waves of :data:`COMPOSE_WAVE`
    chunks are computed in parallel into scratch bounded by each chunk's count of
    products, then appended in chunk order, so the result (each row's columns in the
    order they are first reached) does not depend on the number of threads. ``acc``,
    ``mark`` (-1) and ``cols`` are ``(threads, columns of P)`` scratch."""
    n = f_ptr.size - 1
    n_chunks = -(-n // rows_per_chunk)
    bound = np.zeros(n_chunks, np.int64)
    for ch in prange(n_chunks):
        bound[ch] = _chunk_bound(f_ptr, f_col, p_ptr, ch * rows_per_chunk, min(n, (ch + 1) * rows_per_chunk))
    out_ptr = np.zeros(n + 1, np.int64)
    cap = max(16, 2 * f_col.size)
    out_col = np.empty(cap, np.int64)
    out_val = np.empty(cap)
    pos = 0
    for w0 in range(0, n_chunks, COMPOSE_WAVE):
        nw = min(n_chunks, w0 + COMPOSE_WAVE) - w0
        width = max(1, bound[w0:w0 + nw].max())
        t_col = np.empty((nw, width), np.int64)
        t_val = np.empty((nw, width))
        t_len = np.zeros(nw, np.int64)
        for k in prange(nw):
            tid = numba.get_thread_id()
            lo = (w0 + k) * rows_per_chunk
            t_len[k] = _chunk_product(f_ptr, f_col, f_val, p_ptr, p_col, p_val, drop, lo, min(n, lo + rows_per_chunk),
                                      acc[tid], mark[tid], cols[tid], t_col[k], t_val[k], out_ptr)
        need = pos + t_len.sum()
        if need > cap:
            cap = 2 * need
            grown_col = np.empty(cap, np.int64)
            grown_val = np.empty(cap)
            for qq in range(pos):
                grown_col[qq] = out_col[qq]
                grown_val[qq] = out_val[qq]
            out_col = grown_col
            out_val = grown_val
        for kk in range(nw):
            for qq in range(t_len[kk]):
                out_col[pos] = t_col[kk, qq]
                out_val[pos] = t_val[kk, qq]
                pos += 1
    for i in range(n):
        out_ptr[i + 1] += out_ptr[i]
    return out_ptr, out_col[:pos].copy(), out_val[:pos].copy()


def compose(f_ptr, f_col, f_val, p_ptr, p_col, p_val, n_cols, drop, rows_per_chunk=COMPOSE_ROWS):
    """:func:`_compose` with its scratch."""
    k = numba.config.NUMBA_NUM_THREADS
    return _compose(f_ptr, f_col, f_val, p_ptr, p_col, p_val, drop, rows_per_chunk,
                    np.zeros((k, n_cols)), np.full((k, n_cols), -1, np.int64), np.empty((k, n_cols), np.int64))


@njit
def _transpose(ptr, col, val, n_cols):
    """CSR of the transpose (a counting sort by column; rows stay ascending)."""
    n = ptr.size - 1
    t_ptr = np.zeros(n_cols + 1, np.int64)
    for e in range(col.size):
        t_ptr[col[e] + 1] += 1
    for a in range(n_cols):
        t_ptr[a + 1] += t_ptr[a]
    fill = t_ptr[:-1].copy()
    rows = np.empty(col.size, np.int64)
    vals = np.empty(col.size, val.dtype)
    for i in range(n):
        for e in range(ptr[i], ptr[i + 1]):
            a = col[e]
            rows[fill[a]] = i
            vals[fill[a]] = val[e]
            fill[a] += 1
    return t_ptr, rows, vals


@njit_parallel
def _support_points(dof_ptr, dof_node, ctype, n_q, node_ptr, node_cell, stamps):
    """Quadrature points of the cells each dof's support touches (parallel over fixed
    chunks of dofs; each thread stamps the cells it has counted with the dof's number
    in its row of ``stamps``, ``(threads, cells)`` of -1)."""
    n_dofs = dof_ptr.size - 1
    points = np.zeros(n_dofs, np.int64)
    n_ch = 64
    for ch in prange(n_ch):
        st = stamps[numba.get_thread_id()]
        for a in range((n_dofs * ch) // n_ch, (n_dofs * (ch + 1)) // n_ch):
            p = 0
            for e in range(dof_ptr[a], dof_ptr[a + 1]):
                j = dof_node[e]
                for r in range(node_ptr[j], node_ptr[j + 1]):
                    c = node_cell[r]
                    if st[c] != a:
                        st[c] = a
                        p += n_q[ctype[c]]
            points[a] = p
    return points


@njit
def _block_conflicts(bk, size, dof_ptr, dof_node, phi_ptr, phi_dof, conn, ctype, n_verts, node_ptr, node_cell, stamp,
                     vstamp, row):
    """Set ``row[o]`` for every block ``o`` whose dofs' supports share a cell with those of
    block ``bk`` (blocks of ``size`` consecutive dofs: block ``a // size`` holds dof
    ``a``). A dof ``b`` shares cell ``c`` with a support exactly when a vertex of ``c``
    has a weight of ``b`` (the rows ``phi_ptr``/``phi_dof`` give each node's dofs). The
    block's cells and their vertices are visited once each (``stamp``, ``vstamp``
    hold block numbers), however much its dofs' supports overlap."""
    n_dofs = dof_ptr.size - 1
    for a in range(bk * size, min(n_dofs, (bk + 1) * size)):
        for e in range(dof_ptr[a], dof_ptr[a + 1]):
            j = dof_node[e]
            for r in range(node_ptr[j], node_ptr[j + 1]):
                c = node_cell[r]
                if stamp[c] == bk:
                    continue
                stamp[c] = bk
                for k in range(n_verts[ctype[c]]):
                    v = conn[c, k]
                    if vstamp[v] == bk:
                        continue
                    vstamp[v] = bk
                    for f in range(phi_ptr[v], phi_ptr[v + 1]):
                        row[phi_dof[f] // size] = 1


@njit_parallel
def _block_conflict_matrix(size, dof_ptr, dof_node, phi_ptr, phi_dof, conn, ctype, n_verts, node_ptr, node_cell,
                           stamp, vstamp, conflict):
    """:func:`_block_conflicts` of every block into the rows of ``conflict`` (zeros,
    blocks x blocks), in parallel; ``stamp`` and ``vstamp`` are ``(threads, cells)`` and
    ``(threads, nodes)`` of -1."""
    for bk in prange(conflict.shape[0]):
        tid = numba.get_thread_id()
        _block_conflicts(bk, size, dof_ptr, dof_node, phi_ptr, phi_dof, conn, ctype, n_verts, node_ptr, node_cell,
                         stamp[tid], vstamp[tid], conflict[bk])


def block_colours(size, dof_ptr, dof_node, phi_ptr, phi_dof, topo) -> np.ndarray:
    """Colour of each block of ``size`` consecutive dofs, such that no cell touches the
    supports of two blocks of one colour. The conflicts are found in parallel, the
    colours greedily in block order (the same for any number of threads). The blocks
    are few (:func:`block_size`), so their conflicts are kept as a dense matrix."""
    n_blocks = -(-(dof_ptr.size - 1) // size)
    k = numba.config.NUMBA_NUM_THREADS
    conflict = np.zeros((n_blocks, n_blocks), np.uint8)
    _block_conflict_matrix(size, dof_ptr, dof_node, phi_ptr, phi_dof, topo.conn, topo.ctype, TABLES.n_verts,
                           topo.node_ptr, topo.node_cell, np.full((k, topo.conn.shape[0]), -1, np.int64),
                           np.full((k, phi_ptr.size - 1), -1, np.int64), conflict)
    return greedy_colours_dense(conflict)


def block_size(n_dofs: int, n_free: int) -> int:
    """Dofs per block of a level with ``n_dofs`` dofs over ``n_free`` movable fine
    nodes: about :data:`COARSE_BLOCK_NODES` fine nodes' worth of aggregates, and at
    least 64 blocks (so that every colour has blocks to share among threads)."""
    return max(1, min(COARSE_BLOCK_NODES * n_dofs // max(1, n_free), n_dofs // 64))


def _level(phi_ptr, phi_dof, phi_val, n_dofs, n_free, topo) -> Level:
    dof_ptr, dof_node, dof_w = _transpose(phi_ptr, phi_dof, phi_val, n_dofs)
    n_cells = topo.conn.shape[0]
    stamps = np.full((numba.config.NUMBA_NUM_THREADS, n_cells), -1, np.int64)
    points = _support_points(dof_ptr, dof_node, topo.ctype, TABLES.n_q, topo.node_ptr, topo.node_cell, stamps)
    size = block_size(n_dofs, n_free)
    colour = block_colours(size, dof_ptr, dof_node, phi_ptr, phi_dof, topo)
    n_col = int(colour.max()) + 1 if n_dofs else 0
    colour_ptr = np.zeros(n_col + 1, np.int64)
    np.cumsum(np.bincount(colour, minlength=n_col), out=colour_ptr[1:])
    order = np.argsort(colour, kind="stable").astype(np.int64)  # blocks by colour, ascending within
    sizes = np.minimum(size, n_dofs - order * size)
    block_ptr = np.zeros(order.size + 1, np.int64)
    np.cumsum(sizes, out=block_ptr[1:])
    dofs = (order[:, None] * size + np.arange(size)[None, :])
    dofs = dofs[dofs < n_dofs].astype(np.int64) if order.size else np.zeros(0, np.int64)
    return Level(dof_ptr, dof_node.astype(np.int32), dof_w.astype(np.float32), colour_ptr, block_ptr,
                 np.ascontiguousarray(dofs), points)


def build_hierarchy(topo, movable: np.ndarray, max_levels: int = 30, min_dofs: int = COARSEST_DOFS) -> Hierarchy:
    """Coarse levels for the nodes ``movable`` (internal numbering) of ``topo``.

    Levels are added while the number of movable aggregates shrinks by at least
    ``1 - MIN_COARSENING`` and the last level has more than ``min_dofs`` dofs (the
    first coarse level is built whenever more than one node can move), up to
    ``max_levels`` levels in all (the fine one included).
    """
    t0 = time.perf_counter()
    n = topo.node_ptr.size - 1
    ptr, adj = node_graph(topo.conn, topo.ctype, n)
    held = ~np.asarray(movable, dtype=bool)
    # Phi_0: identity on the movable nodes
    phi_ptr = np.zeros(n + 1, np.int64)
    np.cumsum(~held, out=phi_ptr[1:])
    phi_col = np.flatnonzero(~held).astype(np.int64)
    phi_val = np.ones(phi_col.size)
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
        for _ in range(SMOOTHING_STEPS - 1):
            # one more damped Jacobi step on the level's graph (held rows stay zero)
            j_ptr, j_col, j_val = _jacobi(ptr, adj, held, OMEGA)
            p_ptr, p_col, p_val = compose(j_ptr, j_col, j_val, p_ptr, p_col, p_val, na, 0.0)
        phi_ptr, phi_col, phi_val = compose(phi_ptr, phi_col, phi_val, p_ptr, p_col, p_val, na, DROP)
        # dofs numbered among the movable aggregates only
        renum = np.cumsum(~held_agg) - 1
        lev_col = np.ascontiguousarray(renum[phi_col])
        levels.append(_level(phi_ptr, lev_col, phi_val, na_free, n_fine, topo))
        # graph of the next level
        i = np.repeat(np.arange(n, dtype=np.int64), np.diff(ptr))
        ptr, adj = _csr_from_pairs(agg[i], agg[adj], na)
        held = held_agg
        n, n_free = na, na_free
    return Hierarchy(tuple(levels), time.perf_counter() - t0)
