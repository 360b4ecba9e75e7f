"""Boundary facets (used by exactly one cell) and the nodes on them."""

from __future__ import annotations

import numba
import numpy as np
from numba import prange

from .._jit import njit, njit_parallel
from ..cells import facets
from ..incidence import N_FACETS, NO_NEIGHBOUR, SHARED, facet_neighbours, facet_vertices, facet_width, use_compiled


def _facet_keys(f: np.ndarray, n_nodes: int):
    """Sort keys that are equal exactly for facets with the same vertex set."""
    if f.shape[1] == 2:  # edges (2D): one int64 key
        return [np.minimum(f[:, 0], f[:, 1]) * n_nodes + np.maximum(f[:, 0], f[:, 1])]
    srt = np.sort(f, axis=1)  # -1 padding first
    # faces: triangles keep -1 in column 0, quads use all four vertices
    return [srt[:, 0] * n_nodes + srt[:, 1], srt[:, 2] * n_nodes + srt[:, 3]]


@njit
def _open_range(c0, c1, nbr, ctype, n_facets, cells, local, shared, start):
    """The open facets and non-manifold cells of cells ``c0`` to ``c1``, into the rows
    from ``start[0]`` (facets) and ``start[1]`` (cells) on; with ``start`` negative,
    only their numbers."""
    nf = 0
    ns = 0
    for c in range(c0, c1):
        bad = False
        for f in range(n_facets[ctype[c]]):
            v = nbr[c, f]
            if v == NO_NEIGHBOUR:
                if start[0] >= 0:
                    cells[start[0] + nf] = c
                    local[start[0] + nf] = f
                nf += 1
            elif v == SHARED:
                bad = True
        if bad:
            if start[1] >= 0:
                shared[start[1] + ns] = c
            ns += 1
    return nf, ns


@njit_parallel
def _open_facets(nbr, ctype, n_facets, cells, local, shared, starts):
    n = nbr.shape[0]
    k = starts.shape[0]
    for p in prange(k):
        nf, ns = _open_range(p * n // k, (p + 1) * n // k, nbr, ctype, n_facets, cells, local, shared, starts[p])
        starts[p, 2] = nf
        starts[p, 3] = ns


def open_facets(neighbours: np.ndarray, ctype: np.ndarray, cell_rank=None):
    """The facets of no other cell and the cells of non-manifold facets, read off the
    facet neighbours (:func:`localsmooth.incidence.facet_neighbours`): ``(cells, local,
    shared)``, facet ``local[i]`` of cell ``cells[i]`` (by cell, then facet) and the
    cells with a facet of several others (ascending). ``cell_rank``: new cell numbers
    of the cells of ``neighbours``, to give them in (the facets' local numbers are the
    same). Compiled (two parallel passes: count, then fill) for large meshes."""
    ctype = np.ascontiguousarray(ctype, dtype=np.int64)
    if use_compiled(neighbours.shape[0]):
        k = max(1, min(4 * numba.get_num_threads(), neighbours.shape[0]))
        starts = np.full((k, 4), -1, np.int64)
        nothing = np.zeros(0, np.int64)
        _open_facets(neighbours, ctype, N_FACETS, nothing, nothing, nothing, starts)
        counts = starts[:, 2:].copy()
        starts[:, :2] = np.cumsum(counts, axis=0) - counts
        cells, local = np.empty(int(counts[:, 0].sum()), np.int64), np.empty(int(counts[:, 0].sum()), np.int64)
        shared = np.empty(int(counts[:, 1].sum()), np.int64)
        _open_facets(neighbours, ctype, N_FACETS, cells, local, shared, starts)
    else:
        cells, local = np.nonzero(neighbours == NO_NEIGHBOUR)
        real = local < N_FACETS[ctype[cells]]
        cells, local = cells[real], local[real]
        shared = np.unique(np.nonzero(neighbours == SHARED)[0])
    if cell_rank is not None:
        cells = cell_rank[cells]
        order = np.lexsort((local, cells))
        cells, local = cells[order], local[order]
        shared = np.sort(cell_rank[shared])
    return cells, local, shared


def boundary_facets(conn: np.ndarray, ctype: np.ndarray, adjacency=None, neighbours=None, open_=None):
    """Facets used by exactly one cell, and facets used by more than two.

    Returns ``(boundary (m, w), boundary_cell (m,), nonmanifold (k, w))`` (``w`` as in
    :func:`facets`); the vertex lists keep the owning cell's orientation. Both are in
    the order of their sorted vertex lists, and a non-manifold facet is given by the
    first of its cells in the order of :func:`facets`, as
    :func:`boundary_facets_by_sorting` gives them. ``adjacency``: ``(node_ptr,
    node_cell, node_corner)`` if already built (:func:`localsmooth.incidence.node_cells`);
    ``neighbours``: the cells' facet neighbours
    (:func:`localsmooth.incidence.facet_neighbours`; only which facets have no or
    several neighbours is read), if known, or ``open_``, those facets
    (:func:`open_facets`); without them a small mesh
    (:func:`localsmooth.incidence.use_compiled`) is done by sorting.
    """
    conn = np.asarray(conn)
    width = facet_width(ctype)
    if conn.shape[0] == 0:
        return np.empty((0, width), np.int64), np.empty(0, np.int64), np.empty((0, width), np.int64)
    if neighbours is None and open_ is None and not use_compiled(conn.shape[0]):  # a small mesh: by sorting
        return boundary_facets_by_sorting(conn, ctype)
    if open_ is None:
        open_ = open_facets(facet_neighbours(conn, ctype, adjacency)[0] if neighbours is None else neighbours, ctype)
    cells, local, shared = open_
    f = facet_vertices(conn, ctype, cells, local, width)
    keys = _facet_keys(f, int(conn.max()) + 2)
    order = np.lexsort(keys[::-1]) if len(keys) > 1 else np.argsort(keys[0], kind="stable")
    bad = np.empty((0, width), np.int64)
    if shared.size:  # rare: the cells of the non-manifold facets, through the sorting form
        _, _, bad = boundary_facets_by_sorting(conn[shared], np.asarray(ctype)[shared])
    return f[order], cells[order], bad


def boundary_facets_by_sorting(conn: np.ndarray, ctype: np.ndarray):
    """:func:`boundary_facets` by sorting every facet's vertex list (the reference form,
    and the one for the non-manifold facets)."""
    f, owner = facets(conn, ctype)
    if f.shape[0] == 0:
        return f, owner, f
    n = int(conn.max()) + 2
    keys = _facet_keys(f, n)
    order = np.lexsort(keys[::-1]) if len(keys) > 1 else np.argsort(keys[0], kind="stable")
    same = np.ones(order.size - 1, bool)  # sorted facet equal to the one before it
    for k in keys:
        ks = k[order]
        same &= ks[1:] == ks[:-1]
    new = np.r_[True, ~same]
    grp = np.cumsum(new) - 1
    cnt_sorted = np.bincount(grp)[grp]
    once = order[cnt_sorted == 1]
    many_first = order[(cnt_sorted > 2) & new]
    return f[once], owner[once], f[many_first]


def facet_nodes(n_nodes: int, *facet_arrays) -> np.ndarray:
    """Boolean mask of the nodes of the given facet arrays (``-1`` padding ignored)."""
    mask = np.zeros(n_nodes, bool)
    for arr in facet_arrays:
        mask[arr[arr >= 0]] = True
    return mask


def boundary_nodes(conn: np.ndarray, ctype: np.ndarray, n_nodes: int) -> np.ndarray:
    """Boolean mask of nodes on a boundary facet (or on a non-manifold facet)."""
    b, _, bad = boundary_facets(conn, ctype)
    return facet_nodes(n_nodes, b, bad)


def nonmanifold_message(bad: np.ndarray, node_ids=None, limit: int = 5) -> str:
    """A warning on the non-manifold facets ``bad`` (as :func:`boundary_facets` gives
    them), naming the first ``limit`` by their nodes (``node_ids[v]`` for node ``v``)."""
    kind = "edge(s)" if bad.shape[1] == 2 else "face(s)"
    first = []
    for f in bad[:limit]:
        v = f[f >= 0]
        first.append(str(sorted(int(i) for i in (v if node_ids is None else node_ids[v]))))
    return (f"{bad.shape[0]} non-manifold {kind} (three or more cells on one {kind[:-3]}), first by their nodes: "
            + ", ".join(first) + "; the boundary detection and the sliding assume a manifold mesh: the nodes "
            f"of these {kind[:-3]}s are treated as boundary nodes")
