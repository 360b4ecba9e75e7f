"""The internal numbering: node and cell orderings for memory locality.

A sweep visits the nodes of one colour in index order and reads the cells and nodes
around each; when neighbouring nodes have distant indices every visit misses the
cache (a randomly numbered mesh sweeps several times slower than a row-by-row
one). The smoother therefore works internally on nodes sorted along a
Morton (Z-order) curve of their coordinates and on cells sorted by their first
node in that order; results are mapped back to the caller's numbering. The model
(:mod:`localsmooth.mesh`) finds both orders and does its own work (orientation, facet
neighbours) in them; the smoother takes them over.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import prange

from ._jit import njit_parallel, njit_parallel_exact
from .incidence import use_compiled


@njit_parallel
def _bounds(pts, n_chunks):
    n, d = pts.shape
    lo = np.empty((n_chunks, d))
    hi = np.empty((n_chunks, d))
    for p in prange(n_chunks):
        for j in range(d):
            lo[p, j] = np.inf
            hi[p, j] = -np.inf
        for i in range(p * n // n_chunks, (p + 1) * n // n_chunks):
            for j in range(d):
                v = pts[i, j]
                if v < lo[p, j] or v != v:  # a NaN stays
                    lo[p, j] = v
                if v > hi[p, j] or v != v:
                    hi[p, j] = v
    return lo, hi


def bounds(points) -> tuple[np.ndarray, np.ndarray]:
    """The smallest and largest coordinate of ``points`` (n, d) per axis (``inf`` and
    ``-inf`` for no points, NaN where a coordinate is NaN), as ``points.min(axis=0)``
    and ``points.max(axis=0)`` give them; compiled for large meshes."""
    pts = np.asarray(points, dtype=np.float64)
    if not use_compiled(pts.shape[0]):
        return pts.min(axis=0, initial=np.inf), pts.max(axis=0, initial=-np.inf)
    lo, hi = _bounds(np.ascontiguousarray(pts), 4 * numba.get_num_threads())
    return lo.min(axis=0), hi.max(axis=0)


def _spread(v: np.ndarray, dim: int) -> np.ndarray:
    """Insert ``dim - 1`` zero bits between the bits of ``v`` (uint64)."""
    v = v.astype(np.uint64)
    if dim == 2:
        v &= np.uint64(0xFFFFFFFF)
        v = (v | (v << np.uint64(16))) & np.uint64(0x0000FFFF0000FFFF)
        v = (v | (v << np.uint64(8))) & np.uint64(0x00FF00FF00FF00FF)
        v = (v | (v << np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
        v = (v | (v << np.uint64(2))) & np.uint64(0x3333333333333333)
        v = (v | (v << np.uint64(1))) & np.uint64(0x5555555555555555)
        return v
    v &= np.uint64(0x1FFFFF)
    v = (v | (v << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
    v = (v | (v << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
    v = (v | (v << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
    v = (v | (v << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
    v = (v | (v << np.uint64(2))) & np.uint64(0x1249249249249249)
    return v


@njit_parallel_exact
def _morton_keys(points, lo, span, scale, key):
    n, dim = points.shape
    for i in prange(n):
        k = np.uint64(0)
        for d in range(dim):
            v = np.uint64((points[i, d] - lo[d]) / span[d] * scale)  # as NumPy rounds, then truncated
            if dim == 2:
                v &= np.uint64(0xFFFFFFFF)
                v = (v | (v << np.uint64(16))) & np.uint64(0x0000FFFF0000FFFF)
                v = (v | (v << np.uint64(8))) & np.uint64(0x00FF00FF00FF00FF)
                v = (v | (v << np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
                v = (v | (v << np.uint64(2))) & np.uint64(0x3333333333333333)
                v = (v | (v << np.uint64(1))) & np.uint64(0x5555555555555555)
            else:
                v &= np.uint64(0x1FFFFF)
                v = (v | (v << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
                v = (v | (v << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
                v = (v | (v << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
                v = (v | (v << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
                v = (v | (v << np.uint64(2))) & np.uint64(0x1249249249249249)
            k |= v << np.uint64(d)
        key[i] = k


def morton_keys(points: np.ndarray, compiled=None) -> np.ndarray:
    """The points' positions on a Z-order curve (uint64): their coordinates scaled to
    32 (2D) or 21 (3D) bits over the bounding box, the bits interleaved. Points of one
    coordinate have one key. ``compiled``: by the parallel kernel (the default for
    :func:`localsmooth.incidence.use_compiled` sizes) or by NumPy; the same keys."""
    dim = points.shape[1]
    bits = 32 if dim == 2 else 21
    lo, hi = bounds(points)
    span = np.maximum(hi - lo, 1e-300)
    if compiled is None:
        compiled = use_compiled(points.shape[0])
    if compiled:
        key = np.empty(points.shape[0], np.uint64)  # NumPy's: see localsmooth.incidence.node_cells
        _morton_keys(np.ascontiguousarray(points, dtype=np.float64), lo, span, float(2**bits - 1), key)
        return key
    q = ((points - lo) / span * (2**bits - 1)).astype(np.uint64)
    key = np.zeros(len(points), np.uint64)
    for d in range(dim):
        key |= _spread(q[:, d], dim) << np.uint64(d)
    return key


def morton_order(points: np.ndarray, keys=None) -> np.ndarray:
    """Permutation sorting ``points`` along a Z-order curve (stable for ties);
    ``keys``: their :func:`morton_keys`, if known."""
    return np.argsort(morton_keys(points) if keys is None else keys, kind="stable")


@njit_parallel
def _cell_order(conn, rank, n_nodes, key, ptr, order, fill):
    """Cells sorted by their vertex ranks, each cell's sorted ascending (``-1`` padding
    last), compared lexicographically; ties keep the input order. A counting sort by the
    smallest rank, then an insertion sort of each (small) bucket, the buckets in
    parallel."""
    n, w = conn.shape
    big = np.iinfo(np.int64).max
    for c in prange(n):
        for j in range(w):
            v = conn[c, j]
            r = rank[v] if v >= 0 else big
            i = j
            while i > 0 and key[c, i - 1] > r:
                key[c, i] = key[c, i - 1]
                i -= 1
            key[c, i] = r
    ptr[:] = 0
    for c in range(n):
        ptr[key[c, 0] + 1] += 1
    for i in range(n_nodes):
        ptr[i + 1] += ptr[i]
        fill[i] = ptr[i]
    for c in range(n):
        order[fill[key[c, 0]]] = c
        fill[key[c, 0]] += 1
    for b in prange(n_nodes):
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


def locality_orders(points: np.ndarray, conn: np.ndarray, node_order=None):
    """``(node_order, cell_order)``: internal-to-caller permutations of nodes and cells.

    Cells are sorted by their sorted internal vertex ids, so both orders depend only
    on the geometry and the vertex sets, not on how the caller numbered them.
    ``node_order``: :func:`morton_order` of ``points``, if known.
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
    conn = np.ascontiguousarray(conn, dtype=np.int64)
    n = rank.size
    key, order = np.empty(conn.shape, np.int64), np.empty(conn.shape[0], np.int64)  # NumPy's arrays: see node_cells
    _cell_order(conn, np.asarray(rank, dtype=np.int64), n, key, np.empty(n + 1, np.int64), order,
                np.empty(n, np.int64))
    return order


def cell_order_by_sorting(conn: np.ndarray, rank: np.ndarray) -> np.ndarray:
    """The cell order of :func:`locality_orders` by a lexicographic sort of the cells'
    sorted vertex ranks (the reference form)."""
    key = np.sort(np.where(conn >= 0, rank[np.maximum(conn, 0)], np.iinfo(np.int64).max), axis=1)
    return np.lexsort(key.T[::-1])


@njit_parallel
def _renumbered_cells(conn, ctype, cell_order, node_rank, out, types):
    n, w = conn.shape
    for i in prange(n):
        c = cell_order[i]
        types[i] = ctype[c]
        for j in range(w):
            v = conn[c, j]
            out[i, j] = node_rank[v] if v >= 0 else -1


def renumbered_cells(conn: np.ndarray, ctype: np.ndarray, cell_order: np.ndarray, node_rank: np.ndarray):
    """The connectivity and cell types in the internal numbering: row ``i`` is cell
    ``cell_order[i]``, with node ``v`` renamed ``node_rank[v]`` (``-1`` padding kept);
    compiled for :func:`localsmooth.incidence.use_compiled` sizes."""
    if not use_compiled(conn.shape[0]):
        src = np.asarray(conn)[cell_order]
        return (np.where(src >= 0, np.asarray(node_rank)[np.maximum(src, 0)], -1).astype(np.int64),
                np.ascontiguousarray(np.asarray(ctype)[cell_order], dtype=np.int64))
    conn = np.ascontiguousarray(conn, dtype=np.int64)
    out, types = np.empty(conn.shape, np.int64), np.empty(conn.shape[0], np.int64)  # NumPy's: see node_cells
    _renumbered_cells(conn, np.ascontiguousarray(ctype, dtype=np.int64), np.ascontiguousarray(cell_order, dtype=np.int64),
                      np.ascontiguousarray(node_rank, dtype=np.int64), out, types)
    return out, types


@njit_parallel_exact
def _framed(points, order, shift, scale, out):
    for i in prange(order.shape[0]):
        for d in range(out.shape[1]):
            out[i, d] = (points[order[i], d] - shift[d]) / scale


def framed_points(points: np.ndarray, order: np.ndarray, shift: np.ndarray, scale: float, dim: int) -> np.ndarray:
    """``(points[order, :dim] - shift) / scale`` as a new C array: the points of the
    internal numbering in the internal frame (:func:`localsmooth.mesh.frame`);
    compiled for :func:`localsmooth.incidence.use_compiled` sizes, with NumPy's rounding."""
    pts = np.asarray(points, dtype=np.float64)
    if not use_compiled(order.shape[0]):
        return np.ascontiguousarray((pts[order, :dim] - shift) / scale)
    out = np.empty((order.shape[0], int(dim)))  # NumPy's: see localsmooth.incidence.node_cells
    _framed(pts, np.ascontiguousarray(order, dtype=np.int64), np.ascontiguousarray(shift, dtype=np.float64),
            float(scale), out)
    return out


@njit_parallel_exact
def _unframed(x, rank, shift, scale, out):
    for i in prange(rank.shape[0]):
        for d in range(x.shape[1]):
            out[i, d] = x[rank[i], d] * scale + shift[d]


def unframed_points(x: np.ndarray, rank: np.ndarray, shift: np.ndarray, scale: float, out: np.ndarray) -> np.ndarray:
    """The inverse of :func:`framed_points` into the first columns of ``out`` (the
    caller's layout): ``out[i, :dim] = x[rank[i]] * scale + shift``, rounded as NumPy
    rounds it (a product, then a sum). Returns ``out``."""
    if not use_compiled(rank.shape[0]):
        out[:, : x.shape[1]] = x[rank] * scale + shift
        return out
    _unframed(np.ascontiguousarray(x), np.ascontiguousarray(rank, dtype=np.int64),
              np.ascontiguousarray(shift, dtype=np.float64), float(scale), out)
    return out
