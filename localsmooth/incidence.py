"""Which cells use each node, and which cells share each facet: compiled, without sorts.

:func:`node_cells` builds the node-to-(cell, corner) incidence in CSR form by counting;
:func:`facet_neighbours` finds, for every facet of every cell, the other cells with the
same vertex set by looking only at the cells around the facet's smallest vertex. Both
are linear in the size of the mesh. The orientation (:mod:`localsmooth.orientation`)
and the boundary (:mod:`localsmooth.topology.boundary`) are read off the neighbours;
``tests/test_incidence.py`` checks both against the sort-based NumPy forms they
replace.
"""

from __future__ import annotations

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
def _node_cells(conn, nv, n_nodes):
    n = conn.shape[0]
    ptr = np.zeros(n_nodes + 1, np.int64)
    for c in range(n):
        for j in range(nv[c]):
            ptr[conn[c, j] + 1] += 1
    for i in range(n_nodes):
        ptr[i + 1] += ptr[i]
    fill = ptr[:-1].copy()
    cell = np.empty(ptr[n_nodes], np.int64)
    corner = np.empty(ptr[n_nodes], np.int64)
    for c in range(n):  # cells ascending, and corners ascending within a cell
        for j in range(nv[c]):
            k = fill[conn[c, j]]
            cell[k] = c
            corner[k] = j
            fill[conn[c, j]] = k + 1
    return ptr, cell, corner


def node_cells(conn: np.ndarray, ctype: np.ndarray, n_nodes: int):
    """CSR arrays ``(node_ptr, node_cell, node_corner)``: for node ``i``,
    ``node_cell[node_ptr[i]:node_ptr[i+1]]`` are the cells that use it, ascending, and
    ``node_corner`` its local vertex in each (a cell that lists a node twice appears
    twice, corners ascending). Node ids must lie in ``[0, n_nodes)``."""
    nv = TABLES.n_verts[np.asarray(ctype)]
    return _node_cells(np.ascontiguousarray(conn, dtype=np.int64), nv, int(n_nodes))


@njit_leaf
def _sort4(a, b, c, d):
    """``(a, b, c, d)`` in ascending order (a sorting network)."""
    if a > b:
        a, b = b, a
    if c > d:
        c, d = d, c
    if a > c:
        a, c = c, a
    if b > d:
        b, d = d, b
    if b > c:
        b, c = c, b
    return a, b, c, d


@njit_leaf
def _facet_key(conn, c, fverts, t, f, L):
    """The sorted vertex list of facet ``f`` of cell ``c`` (type ``t``), ``-1`` padded in front."""
    v0 = conn[c, fverts[t, f, 0]]
    v1 = conn[c, fverts[t, f, 1]]
    v2 = conn[c, fverts[t, f, 2]] if L > 2 else -1
    v3 = conn[c, fverts[t, f, 3]] if L > 3 else -1
    return _sort4(v0, v1, v2, v3)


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


@njit_leaf
def _has(conn, c, nv, v):
    """Whether cell ``c`` (``nv`` vertices) has vertex ``v``."""
    for j in range(nv):
        if conn[c, j] == v:
            return True
    return False


@njit
def _cell_facet_neighbours(c, conn, ctype, nv, ptr, cell, fverts, flen, nfac, nbr, same):
    """:func:`facet_neighbours` of cell ``c`` (a function of its own, called by the
    parallel loop: compiled once, and far faster to compile than the loop's body)."""
    t = ctype[c]
    for f in range(nfac[t], nbr.shape[1]):  # the columns past the type's facets
        nbr[c, f] = -1
    # a cell that lists a vertex twice may match a facet of its own
    repeats = False
    for i in range(nv[t]):
        for j in range(i):
            if conn[c, i] == conn[c, j]:
                repeats = True
    for f in range(nfac[t]):
        L = flen[t, f]
        k0, k1, k2, k3 = _facet_key(conn, c, fverts, t, f, L)
        # the cells of the facet's vertex with the fewest (and of a second vertex) are
        # searched; they must have the others
        a = k2 if L == 2 else (k1 if L == 3 else k0)  # the real vertices: a, b, e, k3
        b = k3 if L == 2 else (k2 if L == 3 else k1)
        e = k3 if L < 4 else k2
        v, w0, w1, w2 = a, b, e, k3
        best = ptr[a + 1] - ptr[a]
        if ptr[b + 1] - ptr[b] < best:
            v, w0, w1, w2 = b, a, e, k3
            best = ptr[b + 1] - ptr[b]
        if L > 2 and ptr[e + 1] - ptr[e] < best:
            v, w0, w1, w2 = e, a, b, k3
            best = ptr[e + 1] - ptr[e]
        if L > 3 and ptr[k3 + 1] - ptr[k3] < best:
            v, w0, w1, w2 = k3, a, b, e
        count = 0
        other = -1
        f_other = -1
        prev = -1
        # the cells of both v and w0: the two ascending lists merged
        i = ptr[v]
        i_end = ptr[v + 1]
        j = ptr[w0]
        j_end = ptr[w0 + 1]
        while i < i_end and j < j_end:
            ci = cell[i]
            cj = cell[j]
            if ci < cj:
                i += 1
                continue
            if cj < ci:
                j += 1
                continue
            i += 1
            j += 1
            c2 = ci
            if c2 == prev or (c2 == c and not repeats):  # listed twice; itself
                continue
            prev = c2
            t2 = ctype[c2]
            n2 = nv[t2]
            if L > 2 and not (_has(conn, c2, n2, w1) and (L == 3 or _has(conn, c2, n2, w2))):
                continue
            for f2 in range(nfac[t2]):
                if (c2 == c and f2 == f) or flen[t2, f2] != L:
                    continue
                j0, j1, j2, j3 = _facet_key(conn, c2, fverts, t2, f2, L)
                if j0 == k0 and j1 == k1 and j2 == k2 and j3 == k3:
                    count += 1
                    other = c2
                    f_other = f2
            if count > 1:  # two other cells on the facet: non-manifold, whatever the rest
                break
        if count == 0:
            nbr[c, f] = -1
        elif count == 1:
            nbr[c, f] = other
            same[c, f] = (_facet_sense(conn, c, fverts, t, f, L)
                          == _facet_sense(conn, other, fverts, ctype[other], f_other, L))
        else:
            nbr[c, f] = -2


@njit_parallel
def _facet_neighbours(conn, ctype, nv, ptr, cell, fverts, flen, nfac, nbr, same):
    for c in prange(conn.shape[0]):
        _cell_facet_neighbours(c, conn, ctype, nv, ptr, cell, fverts, flen, nfac, nbr, same)


def facet_neighbours(conn: np.ndarray, ctype: np.ndarray, adjacency=None):
    """For facet ``f`` of cell ``c`` (local facet numbers of :data:`localsmooth.cells.FACETS`):
    ``nbr[c, f]``, the one other cell with the same vertex set, :data:`NO_NEIGHBOUR`
    if there is none (a boundary facet) or :data:`SHARED` if there are two or more (a
    non-manifold facet); and ``same[c, f]``, true where that neighbour traverses the
    facet in the same sense as ``c`` (the two disagree in orientation). There is a
    column for each facet of the types present with the most facets; entries past a
    type's facets are :data:`NO_NEIGHBOUR`. ``adjacency``: ``(node_ptr, node_cell)`` of
    :func:`node_cells` if already built."""
    conn = np.ascontiguousarray(conn, dtype=np.int64)
    ctype = np.ascontiguousarray(ctype, dtype=np.int64)
    n = conn.shape[0]
    if adjacency is None:
        n_nodes = int(conn.max()) + 1 if n else 0
        adjacency = node_cells(conn, ctype, n_nodes)[:2]
    ptr, cell = adjacency
    width = int(N_FACETS[types_present(ctype)].max()) if n else 1
    nbr = np.empty((n, width), np.int64)  # every entry written by the kernel
    same = np.zeros((n, width), np.bool_)
    if n:
        _facet_neighbours(conn, ctype, TABLES.n_verts, ptr, cell, FACET_VERTS, FACET_LEN, N_FACETS, nbr, same)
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
