r"""Multilevel coarse moves: smooth, mesh-wide corrections with the node-local kernel.

A Gauss-Seidel sweep of single-node moves removes local distortion quickly but
needs a number of sweeps that grows with the mesh for a smooth distortion spanning
it. A *coarse move* displaces a whole set of nodes ``k`` by ``w_k delta`` with one
common ``delta`` and fixed weights ``w_k`` in ``[0, 1]`` (DESIGN.md section 7). In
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
   whose cycle counts still grow with the mesh; three give smooth bumps (measured:
   bench/results/multilevel.md);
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

A coarse update (:func:`coarse_update`) scatters the dof's weights into a zeroed
per-thread row, gathers value, gradient and Hessian of the weighted energy of the
support's cells in ``delta`` (points with ``h = 0``, e.g. cells that translate
rigidly, do not change and are skipped) and takes the Newton direction. A support
of at most :data:`COARSE_BUFFER` points keeps their terms ``(a, b, gamma, d, c)``
and takes exactly the node update's line search (step capped by the feasibility
bound, Armijo backtracking). A larger one evaluates the exact energy change at the
trial steps ``1, 1/2, ..., 2^{1 - N_TRIALS}``, :data:`TRIAL_BATCH` of them per
further pass over the support (the next batch only if none was accepted), and takes
the largest that keeps every ``det S`` above ``(1 - safety)`` of its current value
and satisfies the Armijo condition; in a colour with few dofs such a dof is split
over parallel chunks of its nodes (:func:`wide_update`). A dof that finds no step
does not move. The penalised form of the untangling phase works the same way
without the feasibility bound. Every update returns its exact decrease of ``I_h``,
which the driver's level schedule uses.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np
from numba import prange

from .._jit import njit, njit_inline, njit_parallel
from ..metric.cells import (
    DIM,
    MAX_Q,
    N_TYPES,
    N_VERTS,
    QUAD,
    TABLES,
    TRIANGLE,
    quadrature_columns,
)
from ..metric.local import (
    penalised_derivs_2d,
    penalised_derivs_3d,
    penalised_energy,
    weighted_derivs_2d,
    weighted_derivs_3d,
    weighted_energy,
)
from .kernels import (
    _j_2d,
    _j_3d,
    backtrack,
    coef,
    newton_direction_2d,
    newton_direction_3d,
    quad_corner,
    quad_edges,
    store_point,
    term_buffers,
)

#: Jacobi damping of the aggregate indicators, and the number of damped Jacobi steps
OMEGA = 2.0 / 3.0
SMOOTHING_STEPS = 3
#: graph radius of the aggregates (radius 2 on the first level was measured to need
#: more cycles)
AGGREGATE_RADIUS = 1
#: fine-node weights below this are dropped from a level
DROP = 1e-3
#: trial steps of a coarse move: 1, 1/2, ..., 2^(1 - N_TRIALS), evaluated in batches of
#: TRIAL_BATCH per pass over the support (the next batch only if none was accepted)
N_TRIALS = 12
TRIAL_BATCH = 4
#: points of a dof's support kept in the per-thread buffer (larger supports recompute); the
#: buffers are allocated untouched, so a mesh whose supports are smaller pays only for the
#: rows its supports fill
COARSE_BUFFER = 262144
#: fine nodes' worth of aggregates per block of dofs (:func:`block_size`)
COARSE_BLOCK_NODES = 4096
#: rows per parallel chunk of the weight products, and chunks per wave (:func:`_compose`)
COMPOSE_ROWS = 4096
COMPOSE_WAVE = 16
#: stop coarsening at a level of at most this many dofs: the levels below it cost as much
#: per cycle as any other (their supports span the mesh) and did not lower the number of
#: cycles on the smooth bulge (10^5 triangles: Q_min within 1 % after 6 cycles without
#: them, 7 with; 10^6: 7 either way, each cycle 0.4 s cheaper)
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
# setup


def _type_edges(t: int) -> np.ndarray:
    """Local vertex pairs of the edges of cell type ``t``."""
    nv = int(N_VERTS[t])
    if nv == int(DIM[t]) + 1:  # simplex: every pair
        return np.array([(a, b) for a in range(nv) for b in range(a + 1, nv)], np.int64)
    pairs = {tuple(sorted(col)) for cols in quadrature_columns(t) for col in cols}
    return np.array(sorted(pairs), np.int64)


_EDGES = [_type_edges(t) for t in range(N_TYPES)]


def node_graph(conn: np.ndarray, ctype: np.ndarray, n: int):
    """CSR ``(ptr, adj)`` of the graph of cell edges over ``n`` nodes (sorted, no loops)."""
    heads, tails = [], []
    for t in np.unique(ctype):
        cc = conn[ctype == t]
        for a, b in _EDGES[int(t)]:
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


@njit
def _greedy_colours(conflict):
    """Greedy colouring in block order of the conflict matrix (a block may conflict
    with itself)."""
    n = conflict.shape[0]
    colour = np.full(n, -1, np.int64)
    forbidden = np.full(n + 1, -1, np.int64)
    for bk in range(n):
        for o in range(n):
            if conflict[bk, o] and colour[o] >= 0:
                forbidden[colour[o]] = bk
        col = 0
        while forbidden[col] == bk:
            col += 1
        colour[bk] = col
    return colour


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
    return _greedy_colours(conflict)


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
    import time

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


# ----------------------------------------------------------------------------
# the coarse update


# The helpers below take arrays, not the NamedTuples: reading an array out of a tuple
# inside a hot loop costs a reference count update each time. ``dense`` holds the
# weights of the dof being moved at its nodes and zero elsewhere.


@njit_inline
def _first_in_support(dense, conn, c, kj):
    """True if vertex ``kj`` of cell ``c`` is its first vertex with a weight."""
    for k in range(kj):
        if dense[conn[c, k]] != 0.0:
            return False
    return True


@njit_inline
def _cell_weights(dense, conn, c, nv, wk):
    """Weights at the vertices of cell ``c`` into ``wk``; False if all equal (the cell
    then translates rigidly and its energy does not change)."""
    first = dense[conn[c, 0]]
    wk[0] = first
    same = True
    for k in range(1, nv):
        w = dense[conn[c, k]]
        wk[k] = w
        if w != first:
            same = False
    return not same


@njit_inline
def _point_h(htab, t, q, nv, wk):
    h0 = 0.0
    h1 = 0.0
    h2 = 0.0
    for k in range(nv):
        w = wk[k]
        if w != 0.0:
            h0 += w * htab[t, q, k, 0]
            h1 += w * htab[t, q, k, 1]
            h2 += w * htab[t, q, k, 2]
    return h0, h1, h2


@njit_inline
def _point_terms(x, conn, c, t, q, qe, cols, wd, r, dim, h0, h1, h2):
    """``(a, b, gamma, d, c)`` of point ``q`` (row ``r = t * MAX_Q + q``) of cell ``c`` of
    type ``t`` for the direction ``h`` (module docstring); ``cols`` and ``wd`` are
    ``TABLES.q_cols`` and ``TABLES.q_winv``, ``qe`` the cell's
    :func:`kernels.quad_edges`."""
    if dim == 2:
        if t == QUAD:
            j00, j10, j01, j11 = quad_corner(qe, q <= 1, q == 0 or q == 3)
        else:
            j00, j10, j01, j11 = _j_2d(x, conn, c, cols, r)
        s00 = j00 * wd[r, 0] + j01 * wd[r, 3]
        s01 = j00 * wd[r, 1] + j01 * wd[r, 4]
        s10 = j10 * wd[r, 0] + j11 * wd[r, 3]
        s11 = j10 * wd[r, 1] + j11 * wd[r, 4]
        a = s00 * s00 + s01 * s01 + s10 * s10 + s11 * s11
        b0 = s00 * h0 + s01 * h1
        b1 = s10 * h0 + s11 * h1
        d = s00 * s11 - s01 * s10
        # cof(S) = [[s11, -s10], [-s01, s00]]
        c0 = s11 * h0 - s10 * h1
        c1 = -s01 * h0 + s00 * h1
        return a, b0, b1, 0.0, h0 * h0 + h1 * h1, d, c0, c1, 0.0
    j00, j10, j20, j01, j11, j21, j02, j12, j22 = _j_3d(x, conn, c, cols, r)
    s00 = j00 * wd[r, 0] + j01 * wd[r, 3] + j02 * wd[r, 6]
    s01 = j00 * wd[r, 1] + j01 * wd[r, 4] + j02 * wd[r, 7]
    s02 = j00 * wd[r, 2] + j01 * wd[r, 5] + j02 * wd[r, 8]
    s10 = j10 * wd[r, 0] + j11 * wd[r, 3] + j12 * wd[r, 6]
    s11 = j10 * wd[r, 1] + j11 * wd[r, 4] + j12 * wd[r, 7]
    s12 = j10 * wd[r, 2] + j11 * wd[r, 5] + j12 * wd[r, 8]
    s20 = j20 * wd[r, 0] + j21 * wd[r, 3] + j22 * wd[r, 6]
    s21 = j20 * wd[r, 1] + j21 * wd[r, 4] + j22 * wd[r, 7]
    s22 = j20 * wd[r, 2] + j21 * wd[r, 5] + j22 * wd[r, 8]
    a = (s00 * s00 + s01 * s01 + s02 * s02 + s10 * s10 + s11 * s11 + s12 * s12
         + s20 * s20 + s21 * s21 + s22 * s22)
    b0 = s00 * h0 + s01 * h1 + s02 * h2
    b1 = s10 * h0 + s11 * h1 + s12 * h2
    b2 = s20 * h0 + s21 * h1 + s22 * h2
    k00 = s11 * s22 - s12 * s21
    k01 = s12 * s20 - s10 * s22
    k02 = s10 * s21 - s11 * s20
    k10 = s02 * s21 - s01 * s22
    k11 = s00 * s22 - s02 * s20
    k12 = s01 * s20 - s00 * s21
    k20 = s01 * s12 - s02 * s11
    k21 = s02 * s10 - s00 * s12
    k22 = s00 * s11 - s01 * s10
    d = s00 * k00 + s01 * k01 + s02 * k02
    c0 = k00 * h0 + k01 * h1 + k02 * h2
    c1 = k10 * h0 + k11 * h1 + k12 * h2
    c2 = k20 * h0 + k21 * h1 + k22 * h2
    return a, b0, b1, b2, h0 * h0 + h1 * h1 + h2 * h2, d, c0, c1, c2


@njit_inline
def _trial_point(acc, lo, s_min, t_lo, pen, safety, dim, ca, ck, cl, ep, a, d, bp, hp, cq):
    """One point's energy change at the :data:`TRIAL_BATCH` (= 4) trial steps
    ``t = t_lo 2^-s`` (``tr(S^T S) = a + 2 t bp + t^2 hp``, ``det S = d + t cq``) added to
    the sums ``acc``; returns ``(acc, s_min)`` with ``s_min`` raised past the steps at which
    ``det S`` falls below ``(1 - safety)`` of ``d`` (barrier form; infeasibility is
    monotone in the step, so those are the largest steps). Every step is evaluated
    without a branch on the point's data, into local sums (with a store into ``de`` per
    point a pass took about twice as long); the sums of the steps below the returned
    ``s_min`` hold no meaning and are never read. ``pen`` (the penalised form) is a
    constant at every call."""
    if pen:
        base = penalised_energy(a, d, dim, ca, ck, cl, ep)
    else:
        base = weighted_energy(a, d, dim, ca, ck, cl)
    lim = (1.0 - safety) * d
    e0, f0 = _step_energy(pen, dim, t_lo, a, d, bp, hp, cq, ca, ck, cl, ep, base, lim)
    e1, f1 = _step_energy(pen, dim, 0.5 * t_lo, a, d, bp, hp, cq, ca, ck, cl, ep, base, lim)
    e2, f2 = _step_energy(pen, dim, 0.25 * t_lo, a, d, bp, hp, cq, ca, ck, cl, ep, base, lim)
    e3, f3 = _step_energy(pen, dim, 0.125 * t_lo, a, d, bp, hp, cq, ca, ck, cl, ep, base, lim)
    k = 4 if f3 else (3 if f2 else (2 if f1 else (1 if f0 else 0)))
    return (acc[0] + e0, acc[1] + e1, acc[2] + e2, acc[3] + e3), max(s_min, lo + k)


@njit_inline
def _add_trials(de, acc):
    de[0] += acc[0]
    de[1] += acc[1]
    de[2] += acc[2]
    de[3] += acc[3]


@njit_inline
def _step_energy(pen, dim, tt, a, d, bp, hp, cq, ca, ck, cl, ep, base, lim):
    """Energy change of a point at the step ``tt`` (:func:`_trial_point`), and whether
    the step is infeasible (barrier form)."""
    dt = d + tt * cq
    tr = a + tt * (2.0 * bp + tt * hp)
    if pen:
        return penalised_energy(tr, dt, dim, ca, ck, cl, ep) - base, False
    return weighted_energy(tr, dt, dim, ca, ck, cl) - base, dt < lim


@njit_inline
def _triangle_point(dense, x, conn, c, k, wd):
    """The one point of triangle ``c``, reached from its vertex ``k``: ``(counted, a, b0,
    b1, gamma, d, c0, c1)``. Not counted (False) if a vertex before ``k`` has a weight
    (the cell is counted from its first vertex in the support) or if all three weights
    are equal (the cell translates rigidly); each weight is read once. ``h = W^-T dw``
    with ``dw`` the weight differences along the columns ``x1 - x0, x2 - x0``, and
    ``wd`` the triangle's row of ``TABLES.q_winv``. A compact form of
    :func:`_point_terms` for all-triangle meshes: with the general paths in the same
    loop the compiled coarse passes took about twice as long per point."""
    v0 = conn[c, 0]
    v1 = conn[c, 1]
    v2 = conn[c, 2]
    w0 = dense[v0]
    if k >= 1 and w0 != 0.0:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    w1 = dense[v1]
    if k == 2 and w1 != 0.0:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    dw0 = w1 - w0
    dw1 = dense[v2] - w0
    if dw0 == 0.0 and dw1 == 0.0:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    w00 = wd[0]
    w01 = wd[1]
    w10 = wd[3]
    w11 = wd[4]
    h0 = w00 * dw0 + w10 * dw1
    h1 = w01 * dw0 + w11 * dw1
    x0 = x[v0, 0]
    y0 = x[v0, 1]
    j00 = x[v1, 0] - x0
    j10 = x[v1, 1] - y0
    j01 = x[v2, 0] - x0
    j11 = x[v2, 1] - y0
    s00 = j00 * w00 + j01 * w10
    s01 = j00 * w01 + j01 * w11
    s10 = j10 * w00 + j11 * w10
    s11 = j10 * w01 + j11 * w11
    a = s00 * s00 + s01 * s01 + s10 * s10 + s11 * s11
    d = s00 * s11 - s01 * s10
    return (True, a, s00 * h0 + s01 * h1, s10 * h0 + s11 * h1, h0 * h0 + h1 * h1, d,
            s11 * h0 - s10 * h1, s00 * h1 - s01 * h0)


@njit
def _gather_triangles(dense, x, topo, lev, cp, eps, wd, buf, store, e_lo, e_hi):
    """:func:`_gather` of an all-triangle mesh (``cp.one_type``), in the 2D layout
    ``(m, E, g0, g1, h00, h01, h11)``."""
    conn = topo.conn
    node_ptr = topo.node_ptr
    node_cell = topo.node_cell
    node_corner = topo.node_corner
    dof_node = lev.dof_node
    cpe = cp.es
    ca, ck, cl = coef(cp, 0, TRIANGLE)
    m = 0
    e0 = 0.0
    g0 = 0.0
    g1 = 0.0
    h00 = 0.0
    h01 = 0.0
    h11 = 0.0
    for e in range(e_lo, e_hi):
        j = dof_node[e]
        for r in range(node_ptr[j], node_ptr[j + 1]):
            c = node_cell[r]
            ok, pa, b0, b1, gam, d, c0, c1 = _triangle_point(dense, x, conn, c, node_corner[r], wd)
            if not ok:
                continue
            if not d > 0.0 and eps == 0.0:
                return -1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            ep = eps * cpe[c]
            if store:
                store_point(buf, m, 2, ca, ck, cl, pa, b0, b1, 0.0, gam, d, c0, c1, 0.0, ep)
            m += 1
            if eps > 0.0:
                pe, p0, p1, q00, q01, q11 = penalised_derivs_2d(pa, b0, b1, gam, d, c0, c1, ca, ck, cl, ep)
            else:
                pe, p0, p1, q00, q01, q11 = weighted_derivs_2d(pa, b0, b1, gam, d, c0, c1, ca, ck, cl)
            e0 += pe
            g0 += p0
            g1 += p1
            h00 += q00
            h01 += q01
            h11 += q11
    return m, e0, g0, g1, h00, h01, h11


@njit
def _trials_triangles(dense, x, topo, lev, cp, prm, wd, de, lo, s_min, d0, d1, e_lo, e_hi):
    """:func:`_trials` of an all-triangle mesh (``cp.one_type``); the barrier and the
    penalised form each compile their own copy of the loop (``pen`` a constant)."""
    if prm.eps > 0.0:
        return _triangle_trials(dense, x, topo, lev, cp, prm, wd, de, lo, s_min, d0, d1, e_lo, e_hi, True)
    return _triangle_trials(dense, x, topo, lev, cp, prm, wd, de, lo, s_min, d0, d1, e_lo, e_hi, False)


@njit_inline
def _triangle_trials(dense, x, topo, lev, cp, prm, wd, de, lo, s_min, d0, d1, e_lo, e_hi, pen):
    conn = topo.conn
    node_ptr = topo.node_ptr
    node_cell = topo.node_cell
    node_corner = topo.node_corner
    dof_node = lev.dof_node
    cpe = cp.es
    ca, ck, cl = coef(cp, 0, TRIANGLE)
    pp = d0 * d0 + d1 * d1
    t_lo = 0.5 ** lo
    acc = (0.0, 0.0, 0.0, 0.0)
    for e in range(e_lo, e_hi):
        j = dof_node[e]
        for r in range(node_ptr[j], node_ptr[j + 1]):
            c = node_cell[r]
            ok, pa, b0, b1, gam, d, c0, c1 = _triangle_point(dense, x, conn, c, node_corner[r], wd)
            if not ok:
                continue
            acc, s_min = _trial_point(acc, lo, s_min, t_lo, pen, prm.safety, 2, ca, ck, cl,
                                      prm.eps * cpe[c] if pen else 0.0, pa, d,
                                      b0 * d0 + b1 * d1, gam * pp, c0 * d0 + c1 * d1)
    _add_trials(de, acc)
    return s_min


@njit_inline
def _quad_weights(dense, conn, c, k):
    """Weight differences along the four edges of quadrilateral ``c`` (``w1 - w0, w2 - w1,
    w2 - w3, w3 - w0``, the order of :func:`kernels.quad_edges`), reached from its vertex
    ``k``; ``counted`` is False if a vertex before ``k`` has a weight (the cell is counted
    from its first vertex in the support) or all four weights are equal."""
    w0 = dense[conn[c, 0]]
    if k >= 1 and w0 != 0.0:
        return False, 0.0, 0.0, 0.0, 0.0
    w1 = dense[conn[c, 1]]
    if k >= 2 and w1 != 0.0:
        return False, 0.0, 0.0, 0.0, 0.0
    w2 = dense[conn[c, 2]]
    if k == 3 and w2 != 0.0:
        return False, 0.0, 0.0, 0.0, 0.0
    w3 = dense[conn[c, 3]]
    if w1 == w0 and w2 == w0 and w3 == w0:
        return False, 0.0, 0.0, 0.0, 0.0
    return True, w1 - w0, w2 - w1, w2 - w3, w3 - w0


@njit_inline
def _quad_point(qe, dw, first, second):
    """``(a, b0, b1, gamma, d, c0, c1)`` of a quadrilateral corner (``first``, ``second`` as
    in :func:`kernels.quad_corner`; the reference square has ``W = I``, so ``S = J`` and
    ``h`` is the weight difference along each column's edge)."""
    j00, j10, j01, j11 = quad_corner(qe, first, second)
    h0 = dw[0] if first else dw[2]
    h1 = dw[3] if second else dw[1]
    return (j00 * j00 + j01 * j01 + j10 * j10 + j11 * j11, j00 * h0 + j01 * h1, j10 * h0 + j11 * h1,
            h0 * h0 + h1 * h1, j00 * j11 - j01 * j10, j11 * h0 - j10 * h1, j00 * h1 - j01 * h0)


@njit_inline
def _quad_gather_point(acc, m, buf, store, eps, ca, ck, cl, ep, qe, dw, first, second):
    """One corner's terms added to the gather sums ``acc = (ok, E, g0, g1, h00, h01, h11)``
    (stored in column ``m`` of ``buf`` with ``store``); returns ``(acc, m)``. A corner whose
    ``h`` is zero does not change; ``ok`` turns False at an invalid corner (barrier)."""
    pa, b0, b1, gam, d, c0, c1 = _quad_point(qe, dw, first, second)
    if gam == 0.0:
        return acc, m
    if not d > 0.0 and eps == 0.0:
        return (False, acc[1], acc[2], acc[3], acc[4], acc[5], acc[6]), m
    if store:
        store_point(buf, m, 2, ca, ck, cl, pa, b0, b1, 0.0, gam, d, c0, c1, 0.0, ep)
    if eps > 0.0:
        pe, p0, p1, q00, q01, q11 = penalised_derivs_2d(pa, b0, b1, gam, d, c0, c1, ca, ck, cl, ep)
    else:
        pe, p0, p1, q00, q01, q11 = weighted_derivs_2d(pa, b0, b1, gam, d, c0, c1, ca, ck, cl)
    return (acc[0], acc[1] + pe, acc[2] + p0, acc[3] + p1, acc[4] + q00, acc[5] + q01, acc[6] + q11), m + 1


@njit
def _gather_quads(dense, x, topo, lev, cp, eps, buf, store, e_lo, e_hi):
    """:func:`_gather` of an all-quadrilateral mesh (``cp.one_type``), in the 2D layout
    ``(m, E, g0, g1, h00, h01, h11)``: the cell's edges and weight differences are read
    once and give its four corners, with no table lookups."""
    conn = topo.conn
    node_ptr = topo.node_ptr
    node_cell = topo.node_cell
    node_corner = topo.node_corner
    dof_node = lev.dof_node
    cpe = cp.es
    ca, ck, cl = coef(cp, 0, QUAD)
    m = 0
    acc = (True, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for e in range(e_lo, e_hi):
        j = dof_node[e]
        for r in range(node_ptr[j], node_ptr[j + 1]):
            c = node_cell[r]
            ok, dw0, dw1, dw2, dw3 = _quad_weights(dense, conn, c, node_corner[r])
            if not ok:
                continue
            dw = (dw0, dw1, dw2, dw3)
            qe = quad_edges(x, conn, c, QUAD)
            ep = eps * cpe[c]
            for q in range(4):
                acc, m = _quad_gather_point(acc, m, buf, store, eps, ca, ck, cl, ep, qe, dw, q <= 1, q == 0 or q == 3)
            if not acc[0]:
                return -1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    return m, acc[1], acc[2], acc[3], acc[4], acc[5], acc[6]


@njit
def _trials_quads(dense, x, topo, lev, cp, prm, de, lo, s_min, d0, d1, e_lo, e_hi):
    """:func:`_trials` of an all-quadrilateral mesh (``cp.one_type``); the barrier and the
    penalised form each compile their own copy of the loop (``pen`` a constant)."""
    if prm.eps > 0.0:
        return _quad_trials(dense, x, topo, lev, cp, prm, de, lo, s_min, d0, d1, e_lo, e_hi, True)
    return _quad_trials(dense, x, topo, lev, cp, prm, de, lo, s_min, d0, d1, e_lo, e_hi, False)


@njit_inline
def _quad_trial_point(acc, s_min, lo, t_lo, pen, safety, ca, ck, cl, ep, qe, dw, first, second, d0, d1, pp):
    pa, b0, b1, gam, d, c0, c1 = _quad_point(qe, dw, first, second)
    if gam == 0.0:
        return acc, s_min
    return _trial_point(acc, lo, s_min, t_lo, pen, safety, 2, ca, ck, cl, ep, pa, d, b0 * d0 + b1 * d1, gam * pp,
                        c0 * d0 + c1 * d1)


@njit_inline
def _quad_trials(dense, x, topo, lev, cp, prm, de, lo, s_min, d0, d1, e_lo, e_hi, pen):
    conn = topo.conn
    node_ptr = topo.node_ptr
    node_cell = topo.node_cell
    node_corner = topo.node_corner
    dof_node = lev.dof_node
    cpe = cp.es
    ca, ck, cl = coef(cp, 0, QUAD)
    safety = prm.safety
    pp = d0 * d0 + d1 * d1
    t_lo = 0.5 ** lo
    acc = (0.0, 0.0, 0.0, 0.0)
    for e in range(e_lo, e_hi):
        j = dof_node[e]
        for r in range(node_ptr[j], node_ptr[j + 1]):
            c = node_cell[r]
            ok, dw0, dw1, dw2, dw3 = _quad_weights(dense, conn, c, node_corner[r])
            if not ok:
                continue
            dw = (dw0, dw1, dw2, dw3)
            qe = quad_edges(x, conn, c, QUAD)
            ep = prm.eps * cpe[c] if pen else 0.0
            for q in range(4):
                acc, s_min = _quad_trial_point(acc, s_min, lo, t_lo, pen, safety, ca, ck, cl, ep, qe, dw, q <= 1,
                                               q == 0 or q == 3, d0, d1, pp)
    _add_trials(de, acc)
    return s_min


@njit
def _gather(dense, x, topo, tab, dim, lev, cp, eps, wk, buf, store, e_lo, e_hi):
    """Value, gradient and Hessian in ``delta`` of the weighted energy of the cells
    reached from the nodes ``lev.dof_node[e_lo:e_hi]`` of one dof (weights in
    ``dense``; a cell is counted from its first vertex in the support) over the points that change
    (``h != 0``). Returns ``(m, E, g0, g1, g2, h00, h01, h02, h11, h12, h22)``; with
    ``store`` the points' terms go to the columns ``0 .. m-1`` of ``buf`` (the layout of
    :func:`localsmooth.solve.kernels.node_terms_2d`). ``m = -1`` if a point is not
    valid in the barrier form."""
    if cp.one_type == TRIANGLE:
        m, e0, g0, g1, h00, h01, h11 = _gather_triangles(dense, x, topo, lev, cp, eps, tab.q_winv[TRIANGLE * MAX_Q],
                                                         buf, store, e_lo, e_hi)
        return m, e0, g0, g1, 0.0, h00, h01, 0.0, h11, 0.0, 0.0
    if cp.one_type == QUAD:
        m, e0, g0, g1, h00, h01, h11 = _gather_quads(dense, x, topo, lev, cp, eps, buf, store, e_lo, e_hi)
        return m, e0, g0, g1, 0.0, h00, h01, 0.0, h11, 0.0, 0.0
    conn = topo.conn
    ctype = topo.ctype
    node_ptr = topo.node_ptr
    node_cell = topo.node_cell
    node_corner = topo.node_corner
    n_verts = tab.n_verts
    n_q = tab.n_q
    htab = tab.h
    cols = tab.q_cols
    wd = tab.q_winv
    dof_node = lev.dof_node
    cpe = cp.es
    m = 0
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
    for e in range(e_lo, e_hi):
        j = dof_node[e]
        for r in range(node_ptr[j], node_ptr[j + 1]):
            c = node_cell[r]
            if not _first_in_support(dense, conn, c, node_corner[r]):
                continue
            t = ctype[c]
            nv = n_verts[t]
            if not _cell_weights(dense, conn, c, nv, wk):
                continue
            ca, ck, cl = coef(cp, c, t)
            ep = eps * cpe[c]
            qe = quad_edges(x, conn, c, t)
            for q in range(n_q[t]):
                v0, v1, v2 = _point_h(htab, t, q, nv, wk)
                if v0 == 0.0 and v1 == 0.0 and v2 == 0.0:
                    continue
                pa, b0, b1, b2, gam, d, c0, c1, c2 = _point_terms(x, conn, c, t, q, qe, cols, wd, t * MAX_Q + q, dim,
                                                                  v0, v1, v2)
                if not d > 0.0 and eps == 0.0:
                    return -1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
                if store:
                    store_point(buf, m, dim, ca, ck, cl, pa, b0, b1, b2, gam, d, c0, c1, c2, ep)
                m += 1
                if dim == 2:
                    if eps > 0.0:
                        pe, p0, p1, q00, q01, q11 = penalised_derivs_2d(pa, b0, b1, gam, d, c0, c1, ca, ck, cl, ep)
                    else:
                        pe, p0, p1, q00, q01, q11 = weighted_derivs_2d(pa, b0, b1, gam, d, c0, c1, ca, ck, cl)
                    e0 += pe
                    g0 += p0
                    g1 += p1
                    h00 += q00
                    h01 += q01
                    h11 += q11
                else:
                    if eps > 0.0:
                        pe, p0, p1, p2, q00, q01, q02, q11, q12, q22 = penalised_derivs_3d(
                            pa, b0, b1, b2, gam, d, c0, c1, c2, ca, ck, cl, ep)
                    else:
                        pe, p0, p1, p2, q00, q01, q02, q11, q12, q22 = weighted_derivs_3d(
                            pa, b0, b1, b2, gam, d, c0, c1, c2, ca, ck, cl)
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
    return m, e0, g0, g1, g2, h00, h01, h02, h11, h12, h22


@njit
def _trials(dense, x, topo, tab, dim, lev, cp, prm, wk, de, lo, s_min, d0, d1, d2, e_lo, e_hi):
    """Add to ``de[s]`` the exact energy change of the cells of ``e_lo:e_hi`` (as in
    :func:`_gather`) at the trial step ``2^-(lo + s)``, ``s < TRIAL_BATCH``, and return
    ``s_min`` raised past the infeasible steps (barrier form; :func:`_trial_point`).
    Only the entries of the steps from ``s_min`` on have a meaning."""
    if cp.one_type == TRIANGLE:
        return _trials_triangles(dense, x, topo, lev, cp, prm, tab.q_winv[TRIANGLE * MAX_Q], de, lo, s_min, d0, d1,
                                 e_lo, e_hi)
    if cp.one_type == QUAD:
        return _trials_quads(dense, x, topo, lev, cp, prm, de, lo, s_min, d0, d1, e_lo, e_hi)
    conn = topo.conn
    ctype = topo.ctype
    node_ptr = topo.node_ptr
    node_cell = topo.node_cell
    node_corner = topo.node_corner
    n_verts = tab.n_verts
    n_q = tab.n_q
    htab = tab.h
    cols = tab.q_cols
    wd = tab.q_winv
    dof_node = lev.dof_node
    cpe = cp.es
    eps = prm.eps
    safety = prm.safety
    pp = d0 * d0 + d1 * d1 + d2 * d2
    t_lo = 0.5 ** lo
    acc = (0.0, 0.0, 0.0, 0.0)
    for e in range(e_lo, e_hi):
        j = dof_node[e]
        for r in range(node_ptr[j], node_ptr[j + 1]):
            c = node_cell[r]
            if not _first_in_support(dense, conn, c, node_corner[r]):
                continue
            t = ctype[c]
            nv = n_verts[t]
            if not _cell_weights(dense, conn, c, nv, wk):
                continue
            ca, ck, cl = coef(cp, c, t)
            ep = eps * cpe[c]
            qe = quad_edges(x, conn, c, t)
            for q in range(n_q[t]):
                v0, v1, v2 = _point_h(htab, t, q, nv, wk)
                if v0 == 0.0 and v1 == 0.0 and v2 == 0.0:
                    continue
                pa, b0, b1, b2, gam, d, c0, c1, c2 = _point_terms(x, conn, c, t, q, qe, cols, wd, t * MAX_Q + q, dim,
                                                                  v0, v1, v2)
                if eps > 0.0:
                    acc, s_min = _trial_point(acc, lo, s_min, t_lo, True, safety, dim, ca, ck, cl, ep, pa, d,
                                              b0 * d0 + b1 * d1 + b2 * d2, gam * pp, c0 * d0 + c1 * d1 + c2 * d2)
                else:
                    acc, s_min = _trial_point(acc, lo, s_min, t_lo, False, safety, dim, ca, ck, cl, ep, pa, d,
                                              b0 * d0 + b1 * d1 + b2 * d2, gam * pp, c0 * d0 + c1 * d1 + c2 * d2)
    _add_trials(de, acc)
    return s_min


@njit_inline
def _direction(dim, g0, g1, g2, h00, h01, h02, h11, h12, h22):
    if dim == 2:
        d0, d1 = newton_direction_2d(g0, g1, h00, h01, h11)
        return d0, d1, 0.0
    return newton_direction_3d(g0, g1, g2, h00, h01, h02, h11, h12, h22)


@njit_inline
def _apply(a_dof, x, lev, dim, t, d0, d1, d2):
    dof_node = lev.dof_node
    dof_w = lev.dof_w
    for e in range(lev.dof_ptr[a_dof], lev.dof_ptr[a_dof + 1]):
        j = dof_node[e]
        w = dof_w[e] * t
        x[j, 0] += w * d0
        x[j, 1] += w * d1
        if dim == 3:
            x[j, 2] += w * d2


@njit
def coarse_update(a_dof, x, topo, tab, dim, lev, cp, prm, wk, de, buf, dense):
    """One damped Newton move of dof ``a_dof``; returns the decrease of the weighted
    energy (0 if it did not move, > 0 if it did). ``wk`` (at
    least ``MAX_V``), ``de`` (``TRIAL_BATCH``), ``buf`` (``N_TERMS`` x points) are
    scratch and ``dense`` (one value per node) is zero on entry and on return. A
    support with at most ``buf.shape[1]`` points keeps their terms in ``buf`` and
    takes the exact backtracking line search of a node move; a larger one evaluates
    batches of trial steps (module docstring)."""
    e_lo = lev.dof_ptr[a_dof]
    e_hi = lev.dof_ptr[a_dof + 1]
    dof_node = lev.dof_node
    dof_w = lev.dof_w
    for e in range(e_lo, e_hi):
        dense[dof_node[e]] = dof_w[e]
    gain = _move(a_dof, x, topo, tab, dim, lev, cp, prm, wk, de, buf, dense, e_lo, e_hi)
    for e in range(e_lo, e_hi):
        dense[dof_node[e]] = 0.0
    return gain


@njit_inline
def _move(a_dof, x, topo, tab, dim, lev, cp, prm, wk, de, buf, dense, e_lo, e_hi):
    store = lev.dof_points[a_dof] <= buf.shape[1]
    m, e0, g0, g1, g2, h00, h01, h02, h11, h12, h22 = _gather(
        dense, x, topo, tab, dim, lev, cp, prm.eps, wk, buf, store, e_lo, e_hi)
    if m <= 0:
        return 0.0
    d0, d1, d2 = _direction(dim, g0, g1, g2, h00, h01, h02, h11, h12, h22)
    gp = g0 * d0 + g1 * d1 + g2 * d2
    if not gp < 0.0:
        return 0.0
    if store:
        ok, t, et = backtrack(buf, m, dim, e0, gp, d0, d1, d2, prm)
        if not ok:
            return 0.0
        _apply(a_dof, x, lev, dim, t, d0, d1, d2)
        return e0 - et
    n_tr = de.shape[0]
    s_min = 0
    for lo in range(0, N_TRIALS, n_tr):
        if s_min >= lo + n_tr:
            continue
        for s in range(n_tr):
            de[s] = 0.0
        s_min = _trials(dense, x, topo, tab, dim, lev, cp, prm, wk, de, lo, s_min, d0, d1, d2, e_lo, e_hi)
        tt = 0.5 ** lo
        for s in range(n_tr):
            if lo + s >= s_min and de[s] < 0.0 and de[s] <= prm.armijo * tt * gp:
                _apply(a_dof, x, lev, dim, tt, d0, d1, d2)
                return -de[s]
            tt *= 0.5
    return 0.0


@njit_parallel
def wide_update(a_dof, x, topo, tab, dim, lev, cp, prm, wk, de, part, dense):
    """:func:`coarse_update` of one dof with its nodes split into ``part.shape[0]``
    fixed chunks processed in parallel (for colours with fewer dofs than chunks and a
    support too large for the buffer). The chunks' partial sums are combined in
    chunk order, so the result does not depend on the number of threads. ``dense``
    is one row of zeros per node, shared by the chunks."""
    n_chunks = part.shape[0]
    e_lo = lev.dof_ptr[a_dof]
    count = lev.dof_ptr[a_dof + 1] - e_lo
    dof_node = lev.dof_node
    dof_w = lev.dof_w
    for e in range(e_lo, e_lo + count):
        dense[dof_node[e]] = dof_w[e]
    for ch in prange(n_chunks):
        m, e0, g0, g1, g2, h00, h01, h02, h11, h12, h22 = _gather(
            dense, x, topo, tab, dim, lev, cp, prm.eps, wk[ch], part[ch:ch + 1], False,
            e_lo + (count * ch) // n_chunks, e_lo + (count * (ch + 1)) // n_chunks)
        part[ch, 0] = m
        part[ch, 1] = e0
        part[ch, 2] = g0
        part[ch, 3] = g1
        part[ch, 4] = g2
        part[ch, 5] = h00
        part[ch, 6] = h01
        part[ch, 7] = h02
        part[ch, 8] = h11
        part[ch, 9] = h12
        part[ch, 10] = h22
    moved = _wide_line_search(a_dof, x, topo, tab, dim, lev, cp, prm, wk, de, part, dense, e_lo, count)
    for e in range(e_lo, e_lo + count):
        dense[dof_node[e]] = 0.0
    return moved


@njit_inline
def _wide_line_search(a_dof, x, topo, tab, dim, lev, cp, prm, wk, de, part, dense, e_lo, count):
    n_chunks = part.shape[0]
    tot = np.zeros(11)
    for ch in range(n_chunks):
        if part[ch, 0] < 0.0:
            return 0.0
        for k in range(11):
            tot[k] += part[ch, k]
    if tot[0] <= 0.0:
        return 0.0
    g0, g1, g2 = tot[2], tot[3], tot[4]
    d0, d1, d2 = _direction(dim, g0, g1, g2, tot[5], tot[6], tot[7], tot[8], tot[9], tot[10])
    gp = g0 * d0 + g1 * d1 + g2 * d2
    if not gp < 0.0:
        return 0.0
    n_tr = de.shape[1]
    s_min = 0
    for lo in range(0, N_TRIALS, n_tr):
        if s_min >= lo + n_tr:
            continue
        for ch in prange(n_chunks):
            for s in range(n_tr):
                de[ch, s] = 0.0
            part[ch, 0] = _trials(dense, x, topo, tab, dim, lev, cp, prm, wk[ch], de[ch], lo, s_min, d0, d1, d2,
                                  e_lo + (count * ch) // n_chunks, e_lo + (count * (ch + 1)) // n_chunks)
        for ch in range(n_chunks):
            s_min = max(s_min, int(part[ch, 0]))
        tt = 0.5 ** lo
        for s in range(n_tr):
            acc = 0.0
            for ch in range(n_chunks):
                acc += de[ch, s]
            if lo + s >= s_min and acc < 0.0 and acc <= prm.armijo * tt * gp:
                _apply(a_dof, x, lev, dim, tt, d0, d1, d2)
                return -acc
            tt *= 0.5
    return 0.0


@njit_parallel
def colour_update(x, topo, tab, dim, lev, cp, prm, wk, de, scratch, dense, gain, start, count):
    """Moves of the dofs of the blocks ``start:start + count`` (one colour): the blocks in
    parallel over ``wk.shape[0]`` fixed chunks, the dofs of a block one after another,
    adding each chunk's energy decrease and number of moved dofs to ``gain[chunk]``;
    with ``count`` below the number of chunks, one block per chunk, skipping dofs whose
    support does not fit the buffer (see :func:`coarse_sweep`). ``dense`` has one zero
    row per thread, ``scratch`` one buffer per thread."""
    n_chunks = wk.shape[0]
    cap = scratch.shape[2]
    block_ptr = lev.block_ptr
    dofs = lev.dofs
    if count < n_chunks:
        for ch in prange(count):
            tid = numba.get_thread_id()
            row = dense[tid]
            for jj in range(block_ptr[start + ch], block_ptr[start + ch + 1]):
                a = dofs[jj]
                if lev.dof_points[a] <= cap:
                    g = coarse_update(a, x, topo, tab, dim, lev, cp, prm, wk[ch], de[ch], scratch[tid], row)
                    if g > 0.0:
                        gain[ch, 0] += g
                        gain[ch, 1] += 1.0
        return
    for ch in prange(n_chunks):
        lo = start + (count * ch) // n_chunks
        hi = start + (count * (ch + 1)) // n_chunks
        tid = numba.get_thread_id()
        row = dense[tid]
        for jj in range(block_ptr[lo], block_ptr[hi]):
            g = coarse_update(dofs[jj], x, topo, tab, dim, lev, cp, prm, wk[ch], de[ch], scratch[tid], row)
            if g > 0.0:
                gain[ch, 0] += g
                gain[ch, 1] += 1.0


def coarse_sweep(x, topo, tab, dim, lev, cp, prm, wk, de, scratch, dense, gain, part) -> tuple:
    """One sweep over the dofs of ``lev``, colour by colour; returns ``(decrease of
    I_h, dofs moved)``. The blocks of a colour run in parallel, split into
    ``wk.shape[0]`` fixed chunks, and the dofs of a block one after another (in
    ascending order: neighbouring aggregates, whose supports overlap, so that a block's
    cells stay in the caches). In a colour with fewer blocks than chunks, the dofs
    whose support does not fit the buffer (``scratch`` is ``(threads, N_TERMS,
    points)``: a buffer serves one update at a time) run first, one after another,
    each over parallel chunks of its nodes (:func:`wide_update`, with ``part``
    ``(chunks, 11)``). Either way the result does not depend on the number of threads
    (the decreases are summed per chunk and then in chunk order). ``dense`` is
    ``(threads, nodes)`` of zeros (:func:`dense_scratch`), ``gain`` ``(chunks, 2)``
    scratch; :func:`coarse_scratch` makes them all."""
    n_chunks = wk.shape[0]
    gain[:] = 0.0
    for col in range(lev.colour_ptr.size - 1):
        start = int(lev.colour_ptr[col])
        count = int(lev.colour_ptr[col + 1]) - start
        if count < n_chunks:
            for a in lev.dofs[lev.block_ptr[start]:lev.block_ptr[start + count]]:
                if lev.dof_points[a] > scratch.shape[2]:
                    g = wide_update(int(a), x, topo, tab, dim, lev, cp, prm, wk, de, part, dense[0])
                    if g > 0.0:
                        gain[0, 0] += g
                        gain[0, 1] += 1.0
        colour_update(x, topo, tab, dim, lev, cp, prm, wk, de, scratch, dense, gain, start, count)
    return float(gain[:, 0].sum()), int(gain[:, 1].sum())


def dense_scratch(n_nodes: int) -> np.ndarray:
    """Zeroed per-thread weight rows for :func:`coarse_sweep`."""
    return np.zeros((numba.config.NUMBA_NUM_THREADS, n_nodes))


def coarse_scratch(n_chunks: int, n_nodes: int, rows: int, buffer: int | None = None) -> tuple:
    """``(wk, de, scratch, dense, gain, part)`` for :func:`coarse_sweep` with ``n_chunks``
    chunks on a mesh of ``n_nodes`` nodes whose largest support has ``rows`` points:
    per-thread buffers of ``min(rows, buffer)`` points (``buffer`` defaults to
    :data:`COARSE_BUFFER`; allocated untouched, so only the rows that supports fill
    are paid for)."""
    rows = max(1, min(int(rows), COARSE_BUFFER if buffer is None else int(buffer)))
    k = numba.config.NUMBA_NUM_THREADS
    return (np.empty((n_chunks, 8)), np.empty((n_chunks, TRIAL_BATCH)), term_buffers(rows, k),
            dense_scratch(n_nodes), np.zeros((n_chunks, 2)), np.empty((n_chunks, 11)))
