"""Which cells use each node, and which cells share each facet: compiled, without sorts.

:func:`node_cells` builds the node-to-(cell, corner) incidence in CSR form by counting;
:func:`facet_neighbours` finds, for every facet of every cell, the other cells with the
same vertex set: each node sorts the few facets whose smallest vertex it is (found
among its own cells) and matches equal ones, so every facet is matched once, by one
thread, without a global sort. Both are linear in the size of the mesh. The orientation (:mod:`localsmooth.orientation`)
and the boundary (:mod:`localsmooth.topology.boundary`) are read off the neighbours;
``tests/test_incidence.py`` checks both against the sort-based NumPy forms they
replace.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import prange

from ._jit import njit, njit_leaf, njit_parallel
from .cells import FACETS, N_TYPES, TABLES, types_present

#: most facets of one cell (a hexahedron's six faces)
MAX_FACETS = max(len(f) for f in FACETS.values())
#: local vertices of facet ``f`` of type ``t`` (``-1`` padded), their number, and the
#: number of facets of each type
FACET_VERTS = np.full((N_TYPES, MAX_FACETS, 4), -1, np.int64)
FACET_LEN = np.zeros((N_TYPES, MAX_FACETS), np.int64)
N_FACETS = np.zeros(N_TYPES, np.int64)
for _t, _fs in FACETS.items():
    N_FACETS[_t] = len(_fs)
    for _f, _verts in enumerate(_fs):
        FACET_LEN[_t, _f] = len(_verts)
        FACET_VERTS[_t, _f, : len(_verts)] = _verts
#: ``AT_CORNER[t, j, :N_AT_CORNER[t, j]]``: the facets of type ``t`` that have local vertex ``j``
MAX_AT_CORNER = max(sum(j in f for f in _fs) for _fs in FACETS.values() for j in range(8))
AT_CORNER = np.full((N_TYPES, 8, MAX_AT_CORNER), -1, np.int64)
N_AT_CORNER = np.zeros((N_TYPES, 8), np.int64)
for _t, _fs in FACETS.items():
    for _f, _verts in enumerate(_fs):
        for _j in _verts:
            AT_CORNER[_t, _j, N_AT_CORNER[_t, _j]] = _f
            N_AT_CORNER[_t, _j] += 1

#: meshes of fewer cells find their facet neighbours, orientation pairs and boundary by
#: sorting (the reference forms) rather than by the compiled kernels: below this size the
#: sort takes well under a second, and a first run then does not spend seconds compiling
#: the kernels (:func:`use_compiled`)
COMPILED_MIN_CELLS = 100_000


def use_compiled(n_cells: int) -> bool:
    """Whether a mesh of ``n_cells`` cells uses the compiled facet neighbours."""
    return n_cells >= COMPILED_MIN_CELLS


#: ``facet_neighbours`` for a facet that no other cell has
NO_NEIGHBOUR = -1
#: ``facet_neighbours`` for a facet that two or more other cells have (non-manifold)
SHARED = -2


@njit
def _node_cells(conn, ctype, n_verts, ptr, fill, cell, corner):
    n = conn.shape[0]
    n_nodes = ptr.shape[0] - 1
    ptr[:] = 0
    for c in range(n):
        for j in range(n_verts[ctype[c]]):
            ptr[conn[c, j] + 1] += 1
    for i in range(n_nodes):
        ptr[i + 1] += ptr[i]
        fill[i] = ptr[i]
    for c in range(n):  # cells ascending, and corners ascending within a cell
        for j in range(n_verts[ctype[c]]):
            k = fill[conn[c, j]]
            cell[k] = c
            corner[k] = j
            fill[conn[c, j]] = k + 1


@njit_parallel
def _node_cells_parallel(conn, ctype, n_verts, bounds, pos, ptr, cell, corner):
    """:func:`_node_cells` in ``bounds.shape[0] - 1`` runs of cells at once: each run
    counts its incidences per node (``pos[run]``), the counts become each run's first
    position in every node's row (runs in order), and each run fills its positions. The
    rows hold the runs' cells in order, so the arrays do not depend on the runs."""
    n_runs = bounds.shape[0] - 1
    n_nodes = ptr.shape[0] - 1
    for r in prange(n_runs):
        cnt = pos[r]
        for i in range(n_nodes):
            cnt[i] = 0
        for c in range(bounds[r], bounds[r + 1]):
            for j in range(n_verts[ctype[c]]):
                cnt[conn[c, j]] += 1
    at = 0
    for i in range(n_nodes):
        ptr[i] = at
        for r in range(n_runs):
            k = pos[r, i]
            pos[r, i] = at
            at += k
    ptr[n_nodes] = at
    for r in prange(n_runs):
        nxt = pos[r]
        for c in range(bounds[r], bounds[r + 1]):
            for j in range(n_verts[ctype[c]]):
                v = conn[c, j]
                k = nxt[v]
                cell[k] = c
                corner[k] = j
                nxt[v] = k + 1


#: most runs of cells that :func:`node_cells` counts at once (each holds a count per node)
NODE_CELL_RUNS = 8


def node_cells(conn: np.ndarray, ctype: np.ndarray, n_nodes: int, runs: int | None = None):
    """CSR arrays ``(node_ptr, node_cell, node_corner)``: for node ``i``,
    ``node_cell[node_ptr[i]:node_ptr[i+1]]`` are the cells that use it, ascending, and
    ``node_corner`` its local vertex in each (a cell that lists a node twice appears
    twice, corners ascending). Node ids must lie in ``[0, n_nodes)``.

    Large meshes (:func:`use_compiled`) are counted in ``runs`` runs of cells at once
    (default: one per thread, at most :data:`NODE_CELL_RUNS`); the arrays are the same
    for any number of runs."""
    ctype = np.ascontiguousarray(ctype, dtype=np.int64)
    conn = np.ascontiguousarray(conn, dtype=np.int64)
    n_verts = TABLES.n_verts
    nnz = int(np.bincount(ctype, minlength=n_verts.size) @ n_verts) if ctype.size else 0
    # the arrays are NumPy's (large ones on huge pages), not the kernel's: a kernel's own
    # allocation of large arrays pays a page fault per 4 KiB when first written
    ptr = np.empty(int(n_nodes) + 1, np.int64)
    cell, corner = np.empty(nnz, np.int64), np.empty(nnz, np.int64)
    if runs is None:
        runs = min(numba.get_num_threads(), NODE_CELL_RUNS) if use_compiled(conn.shape[0]) else 1
    if runs > 1:
        bounds = np.linspace(0, conn.shape[0], runs + 1).astype(np.int64)
        pos = np.empty((runs, int(n_nodes)), np.int64)
        _node_cells_parallel(conn, ctype, n_verts, bounds, pos, ptr, cell, corner)
    else:
        _node_cells(conn, ctype, n_verts, ptr, np.empty(int(n_nodes), np.int64), cell, corner)
    return ptr, cell, corner


def node_cells_of(conn: np.ndarray, n_verts_of_cell: np.ndarray, n_nodes: int):
    """:func:`node_cells` of cells with ``n_verts_of_cell[c]`` vertices each (rather than
    types)."""
    n_verts_of_cell = np.ascontiguousarray(n_verts_of_cell, dtype=np.int64)
    nnz = int(n_verts_of_cell.sum())
    ptr, fill = np.empty(int(n_nodes) + 1, np.int64), np.empty(int(n_nodes), np.int64)
    cell, corner = np.empty(nnz, np.int64), np.empty(nnz, np.int64)
    _node_cells(np.ascontiguousarray(conn, dtype=np.int64), np.arange(n_verts_of_cell.size), n_verts_of_cell, ptr,
                fill, cell, corner)
    return ptr, cell, corner


@njit_leaf
def _facet_sense(conn, c, fverts, t, f, L):
    """The sense in which cell ``c`` traverses its facet ``f``: ``+1`` if its vertex
    cycle goes on from the smallest vertex to a smaller neighbour than it comes from
    (for an edge ``(a, b)``: ``a < b``), else ``-1``."""
    if L == 2:
        return 1 if conn[c, fverts[t, f, 0]] < conn[c, fverts[t, f, 1]] else -1
    k = 0
    vk = conn[c, fverts[t, f, 0]]
    for j in range(1, L):
        if conn[c, fverts[t, f, j]] < vk:
            k = j
            vk = conn[c, fverts[t, f, j]]
    nxt = conn[c, fverts[t, f, (k + 1) % L]]
    prv = conn[c, fverts[t, f, (k - 1 + L) % L]]
    return 1 if nxt < prv else -1


@njit
def _node_facets(v, conn, ctype, ptr, cell, corner, at_corner, n_at_corner, fverts, flen, keys, owner, nbr, same):
    """The facets whose smallest vertex is node ``v``: found among the cells of ``v``,
    sorted by their other vertices, and each run of equal ones matched (two facets: a
    pair of neighbours; more: non-manifold). ``keys``, ``owner``: scratch rows."""
    m = 0
    for i in range(ptr[v], ptr[v + 1]):
        c = cell[i]
        t = ctype[c]
        jv = corner[i]
        for s in range(n_at_corner[t, jv]):
            f = at_corner[t, jv, s]
            L = flen[t, f]
            o0 = o1 = o2 = -1  # the other vertices, ascending, -1 padded
            smallest = True
            for q in range(L):
                u = conn[c, fverts[t, f, q]]
                if u == v:
                    continue
                if u < v:
                    smallest = False
                    break
                if o0 < 0 or u < o0:
                    o0, o1, o2 = u, o0, o1
                elif o1 < 0 or u < o1:
                    o1, o2 = u, o1
                else:
                    o2 = u
            if not smallest:
                continue
            # insertion into the sorted scratch rows
            k = m
            while k > 0 and (keys[k - 1, 0] > o0 or (keys[k - 1, 0] == o0 and (
                    keys[k - 1, 1] > o1 or (keys[k - 1, 1] == o1 and keys[k - 1, 2] > o2)))):
                keys[k, 0] = keys[k - 1, 0]
                keys[k, 1] = keys[k - 1, 1]
                keys[k, 2] = keys[k - 1, 2]
                owner[k, 0] = owner[k - 1, 0]
                owner[k, 1] = owner[k - 1, 1]
                k -= 1
            keys[k, 0] = o0
            keys[k, 1] = o1
            keys[k, 2] = o2
            owner[k, 0] = c
            owner[k, 1] = f
            m += 1
    a = 0
    while a < m:
        b = a + 1
        while b < m and keys[b, 0] == keys[a, 0] and keys[b, 1] == keys[a, 1] and keys[b, 2] == keys[a, 2]:
            b += 1
        # the distinct (cell, facet) of the run: a cell that lists a vertex twice may
        # bring one of its facets twice, from two of its corners
        distinct = 0
        second = -1
        for k in range(a, b):
            new = True
            for k2 in range(a, k):
                if owner[k2, 0] == owner[k, 0] and owner[k2, 1] == owner[k, 1]:
                    new = False
                    break
            if new:
                distinct += 1
                if distinct == 2:
                    second = k
        if distinct == 2:
            c1, f1, c2, f2 = owner[a, 0], owner[a, 1], owner[second, 0], owner[second, 1]
            nbr[c1, f1] = c2
            nbr[c2, f2] = c1
            L = flen[ctype[c1], f1]
            sm = (_facet_sense(conn, c1, fverts, ctype[c1], f1, L)
                  == _facet_sense(conn, c2, fverts, ctype[c2], f2, L))
            same[c1, f1] = sm
            same[c2, f2] = sm
        elif distinct > 2:
            for k in range(a, b):
                nbr[owner[k, 0], owner[k, 1]] = -2
        a = b


@njit_parallel
def _facet_neighbours(conn, ctype, ptr, cell, corner, at_corner, n_at_corner, fverts, flen, nbr, same, n_chunks,
                      rows):
    n_nodes = ptr.shape[0] - 1
    for c in prange(conn.shape[0]):  # then every facet without one other cell on it
        for f in range(nbr.shape[1]):
            nbr[c, f] = -1
    for p in prange(n_chunks):  # each facet is matched by the chunk of its smallest vertex alone
        keys = np.empty((rows, 3), np.int64)
        owner = np.empty((rows, 2), np.int64)
        for v in range(p * n_nodes // n_chunks, (p + 1) * n_nodes // n_chunks):
            _node_facets(v, conn, ctype, ptr, cell, corner, at_corner, n_at_corner, fverts, flen, keys, owner,
                         nbr, same)


def facet_neighbours(conn: np.ndarray, ctype: np.ndarray, adjacency=None, types=None):
    """For facet ``f`` of cell ``c`` (local facet numbers of :data:`localsmooth.cells.FACETS`):
    ``nbr[c, f]``, the one other cell with the same vertex set, :data:`NO_NEIGHBOUR`
    if there is none (a boundary facet) or :data:`SHARED` if there are two or more (a
    non-manifold facet); and ``same[c, f]``, true where that neighbour traverses the
    facet in the same sense as ``c`` (the two disagree in orientation). There is a
    column for each facet of the types present with the most facets; entries past a
    type's facets are :data:`NO_NEIGHBOUR`. ``adjacency``: ``(node_ptr, node_cell,
    node_corner)`` of :func:`node_cells` if already built; ``types``: the type codes
    present, if known."""
    conn = np.ascontiguousarray(conn, dtype=np.int64)
    ctype = np.ascontiguousarray(ctype, dtype=np.int64)
    n = conn.shape[0]
    if adjacency is None:
        n_nodes = int(conn.max()) + 1 if n else 0
        adjacency = node_cells(conn, ctype, n_nodes)
    ptr, cell, corner = adjacency
    width = int(N_FACETS[types_present(ctype) if types is None else np.asarray(types)].max()) if n else 1
    nbr = np.empty((n, width), np.int64)  # every entry written by the kernel
    same = np.zeros((n, width), np.bool_)
    if n:
        n_chunks = max(1, min(4 * numba.get_num_threads(), ptr.shape[0] // 256))
        rows = max(1, int(np.max(np.diff(ptr))) * MAX_AT_CORNER)
        _facet_neighbours(conn, ctype, ptr, cell, corner, AT_CORNER, N_AT_CORNER, FACET_VERTS, FACET_LEN,
                          nbr, same, n_chunks, rows)
    return nbr, same


def facet_width(ctype) -> int:
    """Columns of a facet's vertex list for cells of types ``ctype``: 2 (edges, 2D) or 4
    (faces, 3D; triangles padded with ``-1``)."""
    types = types_present(ctype)
    return 2 if types.size == 0 or int(FACET_LEN[types].max()) == 2 else 4


def facet_vertices(conn: np.ndarray, ctype: np.ndarray, cells: np.ndarray, local: np.ndarray, width: int):
    """Vertex lists ``(m, width)`` (in the cells' own order, ``-1`` padded) of the facets
    ``local[i]`` of ``cells[i]``."""
    t = np.asarray(ctype)[cells]
    fv = FACET_VERTS[t, local]  # (m, 4) local vertices
    out = np.full((cells.size, width), -1, np.int64)
    rows = np.asarray(conn)[cells]
    for j in range(width):
        ok = fv[:, j] >= 0
        out[ok, j] = rows[ok, fv[ok, j]]
    return out
