"""Node and cell orderings for memory locality.

A sweep visits the nodes of one colour in index order and reads the cells and nodes
around each; when neighbouring nodes have distant indices every visit misses the
cache (a randomly numbered mesh sweeps several times slower than a row-by-row
one). The smoother therefore works internally on nodes sorted along a
Morton (Z-order) curve of their coordinates and on cells sorted by their first
node in that order; results are mapped back to the caller's numbering.
"""

from __future__ import annotations

import numpy as np

from numba import prange

from .._jit import njit, njit_parallel
from ..incidence import use_compiled
from ..mesh import morton_order


@njit
def _cell_order(conn, rank, n_nodes):
    """Cells sorted by their vertex ranks, each cell's sorted ascending (``-1`` padding
    last), compared lexicographically; ties keep the input order. A counting sort by the
    smallest rank, then an insertion sort of each (small) bucket."""
    n, w = conn.shape
    key = np.empty((n, w), np.int64)
    big = np.iinfo(np.int64).max
    for c in range(n):
        for j in range(w):
            v = conn[c, j]
            r = rank[v] if v >= 0 else big
            i = j
            while i > 0 and key[c, i - 1] > r:
                key[c, i] = key[c, i - 1]
                i -= 1
            key[c, i] = r
    ptr = np.zeros(n_nodes + 1, np.int64)
    for c in range(n):
        ptr[key[c, 0] + 1] += 1
    for i in range(n_nodes):
        ptr[i + 1] += ptr[i]
    order = np.empty(n, np.int64)
    fill = ptr[:-1].copy()
    for c in range(n):
        order[fill[key[c, 0]]] = c
        fill[key[c, 0]] += 1
    for b in range(n_nodes):
        for i in range(ptr[b] + 1, ptr[b + 1]):
            c = order[i]
            k = i
            while k > ptr[b]:
                o = order[k - 1]
                later = False  # whether o sorts after c
                for j in range(1, w):
                    if key[o, j] != key[c, j]:
                        later = key[o, j] > key[c, j]
                        break
                if not later:
                    break
                order[k] = o
                k -= 1
            order[k] = c
    return order


def locality_orders(points: np.ndarray, conn: np.ndarray, node_order=None):
    """``(node_order, cell_order)``: internal-to-caller permutations of nodes and cells.

    Cells are sorted by their sorted internal vertex ids, so both orders depend only
    on the geometry and the vertex sets, not on how the caller numbered them.
    ``node_order``: :func:`localsmooth.mesh.morton_order` of ``points``, if known.
    """
    if node_order is None:
        node_order = morton_order(points)
    rank = np.empty_like(node_order)
    rank[node_order] = np.arange(node_order.size)
    if use_compiled(conn.shape[0]):
        cell_order = cell_order_by_counting(conn, rank)
    else:  # a small mesh: by sorting, without compiling the counting sort
        cell_order = cell_order_by_sorting(conn, rank)
    return node_order, cell_order


def cell_order_by_counting(conn: np.ndarray, rank: np.ndarray) -> np.ndarray:
    """The cell order of :func:`locality_orders` by the compiled counting sort (the form
    of meshes of at least :data:`localsmooth.incidence.COMPILED_MIN_CELLS` cells)."""
    return _cell_order(np.ascontiguousarray(conn, dtype=np.int64), np.asarray(rank, dtype=np.int64), rank.size)


def cell_order_by_sorting(conn: np.ndarray, rank: np.ndarray) -> np.ndarray:
    """The cell order of :func:`locality_orders` by a lexicographic sort of the cells'
    sorted vertex ranks (the reference form)."""
    key = np.sort(np.where(conn >= 0, rank[np.maximum(conn, 0)], np.iinfo(np.int64).max), axis=1)
    return np.lexsort(key.T[::-1])


@njit_parallel
def _renumbered_cells(conn, ctype, cell_order, node_rank):
    n, w = conn.shape
    out = np.empty((n, w), np.int64)
    types = np.empty(n, np.int64)
    for i in prange(n):
        c = cell_order[i]
        types[i] = ctype[c]
        for j in range(w):
            v = conn[c, j]
            out[i, j] = node_rank[v] if v >= 0 else -1
    return out, types


def renumbered_cells(conn: np.ndarray, ctype: np.ndarray, cell_order: np.ndarray, node_rank: np.ndarray):
    """The connectivity and cell types in the internal numbering: row ``i`` is cell
    ``cell_order[i]``, with node ``v`` renamed ``node_rank[v]`` (``-1`` padding kept)."""
    return _renumbered_cells(np.ascontiguousarray(conn, dtype=np.int64), np.ascontiguousarray(ctype, dtype=np.int64),
                             np.ascontiguousarray(cell_order, dtype=np.int64),
                             np.ascontiguousarray(node_rank, dtype=np.int64))
