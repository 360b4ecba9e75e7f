"""Boundary facets (used by exactly one cell) and the nodes on them."""

from __future__ import annotations

import numpy as np

from ..metric import cells as ct

# facets of each cell type as local vertex lists (edges in 2D, faces in 3D)
FACETS = {
    ct.TRIANGLE: [(0, 1), (1, 2), (2, 0)],
    ct.QUAD: [(0, 1), (1, 2), (2, 3), (3, 0)],
    ct.TETRA: [(0, 2, 1), (0, 1, 3), (1, 2, 3), (0, 3, 2)],
    ct.HEX: [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)],
    ct.WEDGE: [(0, 2, 1), (3, 4, 5), (0, 1, 4, 3), (1, 2, 5, 4), (2, 0, 3, 5)],
    ct.PYRAMID: [(0, 3, 2, 1), (0, 1, 4), (1, 2, 4), (2, 3, 4), (3, 0, 4)],
}
FACETS[ct.HEX_BOUND] = FACETS[ct.HEX]


def facets(conn: np.ndarray, ctype: np.ndarray):
    """All facets of all cells: ``(vertices (m, 4) padded with -1, cell of each)``."""
    out = []
    owners = []
    for t in np.unique(ctype):
        idx = np.flatnonzero(ctype == t)
        for f in FACETS[int(t)]:
            v = np.full((idx.size, 4), -1, np.int64)
            v[:, : len(f)] = conn[idx][:, list(f)]
            out.append(v)
            owners.append(idx)
    if not out:
        return np.empty((0, 4), np.int64), np.empty(0, np.int64)
    return np.concatenate(out), np.concatenate(owners)


def boundary_facets(conn: np.ndarray, ctype: np.ndarray):
    """Facets used by exactly one cell, and facets used by more than two.

    Returns ``(boundary (m, 4), boundary_cell (m,), nonmanifold (k, 4))``; the vertex
    lists keep the owning cell's orientation and are padded with -1.
    """
    f, owner = facets(conn, ctype)
    if f.shape[0] == 0:
        return f, owner, f
    key = np.sort(f, axis=1)
    order = np.lexsort(key.T[::-1])
    ks = key[order]
    new = np.ones(ks.shape[0], bool)
    new[1:] = np.any(ks[1:] != ks[:-1], axis=1)
    grp = np.cumsum(new) - 1
    counts = np.bincount(grp)
    cnt_sorted = counts[grp]
    once = order[cnt_sorted == 1]
    many_first = order[(cnt_sorted > 2) & new]
    return f[once], owner[once], f[many_first]


def boundary_nodes(conn: np.ndarray, ctype: np.ndarray, n_nodes: int) -> np.ndarray:
    """Boolean mask of nodes on a boundary facet (or on a non-manifold facet)."""
    b, _, bad = boundary_facets(conn, ctype)
    mask = np.zeros(n_nodes, bool)
    for arr in (b, bad):
        v = arr[arr >= 0]
        mask[v] = True
    return mask
