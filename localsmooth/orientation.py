"""Consistent orientation of the cells: a property of the connectivity, not of folds.

Two cells that share a facet traverse it in opposite directions when both are written
with the same orientation (an edge ``(a, b)`` against ``(b, a)`` in 2D; a face's cycle
against its reverse in 3D, with every face listed outwards). Exporters sometimes write
some cells in reverse vertex order; such a cell is not folded, it only needs its
vertex order reversed. :func:`orient` walks the facet adjacency of each connected
component, reverses the cells whose orientation disagrees with their neighbours', and
turns each component so that its signed measure is positive (a mesh written
clockwise, or two parts written with opposite orientations). Cells that agree with
their neighbours but are geometrically inverted stay as they are: they are folds, for
the untangler. The written connectivity is never changed; only the internal vertex
order is.
"""

from __future__ import annotations

import numpy as np

from ._jit import njit
from .cells import FACETS, FLIP
from .incidence import facet_neighbours, use_compiled


def _oriented_facets(conn, ctype):
    """Every facet of every cell as ``(key (m, 4), direction (m,), cell (m,))``: the
    key is the sorted vertex list (padded with -1), the direction +1 or -1 says in
    which sense the cell traverses it (its vertex cycle, from the smallest vertex,
    goes on to a smaller (+1) or larger (-1) neighbour than it comes from; an edge
    ``(a, b)`` has +1 for ``a < b``)."""
    keys, dirs, cells = [], [], []
    for t in np.unique(ctype):
        idx = np.flatnonzero(ctype == t)
        sub = conn[idx]
        for f in FACETS[int(t)]:
            v = sub[:, list(f)]
            L = v.shape[1]
            key = np.full((idx.size, 4), -1, np.int64)
            key[:, 4 - L:] = np.sort(v, axis=1)
            if L == 2:
                d = np.where(v[:, 0] < v[:, 1], 1, -1)
            else:
                k = np.argmin(v, axis=1)
                rows = np.arange(idx.size)
                nxt, prv = v[rows, (k + 1) % L], v[rows, (k - 1) % L]
                d = np.where(nxt < prv, 1, -1)
            keys.append(key)
            dirs.append(d)
            cells.append(idx)
    return np.concatenate(keys), np.concatenate(dirs), np.concatenate(cells)


@njit
def _self_partner(nbr, c, f):
    """The other facet of cell ``c`` that is its own neighbour across facet ``f``."""
    for g in range(nbr.shape[1]):
        if g != f and nbr[c, g] == c:
            return g
    return -1


@njit
def _neighbour_pairs(nbr, same):
    n, w = nbr.shape
    count = 0
    for c in range(n):
        for f in range(w):
            o = nbr[c, f]
            if o > c or (o == c and f < _self_partner(nbr, c, f)):
                count += 1
    a = np.empty(count, np.int64)
    b = np.empty(count, np.int64)
    s = np.empty(count, np.bool_)
    k = 0
    for c in range(n):
        for f in range(w):
            o = nbr[c, f]
            if o > c or (o == c and f < _self_partner(nbr, c, f)):
                a[k] = c
                b[k] = o
                s[k] = same[c, f]
                k += 1
    return a, b, s


def neighbour_pairs(nbr, same):
    """:func:`facet_pairs` from the facet neighbours ``(nbr, same)``
    (:func:`localsmooth.incidence.facet_neighbours`), each pair once, in the order of
    the first cell and its facet: compiled, one pass to count and one to write (the
    meshes that have facet neighbours are the large ones); :func:`neighbour_pairs_reference`
    is its NumPy form."""
    return _neighbour_pairs(np.ascontiguousarray(nbr, dtype=np.int64), np.ascontiguousarray(same, dtype=np.bool_))


def neighbour_pairs_reference(nbr, same):
    """:func:`neighbour_pairs` by NumPy (the tests' reference)."""
    c, f = np.nonzero(nbr >= 0)
    other = nbr[c, f]
    # each pair once: from its lower cell (a cell whose two facets match each other: from the first)
    f_other = np.zeros_like(f)
    self_pair = other == c
    if self_pair.any():  # degenerate cells only: which facet of c is the partner
        for i in np.flatnonzero(self_pair):
            f_other[i] = next(g for g in np.flatnonzero(nbr[c[i]] == c[i]) if g != f[i])
    keep = (c < other) | (self_pair & (f < f_other))
    return c[keep], other[keep], same[c[keep], f[keep]]


def facet_pairs(conn, ctype):
    """Pairs of cells that share a facet used by exactly two cells: ``(a, b, same)``,
    ``same`` true where both traverse the facet in the same direction (their
    orientations disagree). By sorting every facet's vertex list: the reference form of
    :func:`neighbour_pairs`, which :func:`orient` uses."""
    key, d, cell = _oriented_facets(conn, ctype)
    order = np.lexsort(key.T[::-1])
    ks = key[order]
    eq = np.all(ks[1:] == ks[:-1], axis=1)
    start = np.r_[True, ~eq]
    grp = np.cumsum(start) - 1
    count = np.bincount(grp)
    first = np.flatnonzero(start)
    two = first[count == 2]  # positions (in sorted order) of the first facet of each pair
    a, b = order[two], order[two + 1]
    return cell[a], cell[b], d[a] == d[b]


@njit
def _find(parent, parity, i):
    """Root of ``i`` and the parity of ``i`` relative to it. The path is compressed: every
    node on it is hung from the root directly, with its parity relative to the root."""
    r = i
    p = 0
    while parent[r] != r:
        p ^= parity[r]
        r = parent[r]
    j, pj = i, p
    while parent[j] != j:
        up, q = parent[j], parity[j]
        parent[j] = r
        parity[j] = pj
        pj ^= q
        j = up
    return r, p


@njit
def _components(n, a, b, differ):
    """Union-find with parity over the cells (union by size, path compression: nearly
    linear time): each pair ``(a, b)`` joins one component, with ``differ`` saying
    whether their orientations must differ. Returns each cell's
    root and its parity relative to the root, and the number of pairs that contradict
    the others (a non-orientable component)."""
    parent = np.empty(n, np.int64)
    parity = np.zeros(n, np.int64)
    size = np.ones(n, np.int64)
    for i in range(n):  # a loop, not np.arange: numba's arange compiles for longer
        parent[i] = i
    conflicts = 0
    for e in range(a.size):
        ra, pa = _find(parent, parity, a[e])
        rb, pb = _find(parent, parity, b[e])
        want = 1 if differ[e] else 0
        if ra == rb:
            if (pa ^ pb) != want:
                conflicts += 1
            continue
        if size[ra] < size[rb]:  # the smaller tree under the larger: paths stay short
            ra, rb = rb, ra
        parent[rb] = ra
        parity[rb] = pa ^ pb ^ want
        size[ra] += size[rb]
    root = np.empty(n, np.int64)
    rel = np.empty(n, np.int64)
    for i in range(n):
        root[i], rel[i] = _find(parent, parity, i)
    return root, rel, conflicts


class Orientation:
    """The outcome of :func:`orient`: which cells are reversed internally, and why."""

    def __init__(self, flip, n_components, n_mixed, n_turned, conflicts):
        self.flip = flip  # bool per cell: its vertex order is reversed internally
        self.n_components = n_components  # connected components (by shared facets)
        self.n_mixed = n_mixed  # cells reversed because their neighbours disagreed with them
        self.n_turned = n_turned  # components turned as a whole (negative signed measure)
        self.conflicts = conflicts  # facet pairs no orientation can satisfy (non-orientable)


def orient(conn, ctype, signed, neighbours=None) -> Orientation:
    """Which cells to reverse so that neighbours agree and every component has a
    positive signed measure (``signed``: each cell's signed measure). ``neighbours``:
    :func:`localsmooth.incidence.facet_neighbours` of the cells, if known; without them
    a small mesh (:func:`localsmooth.incidence.use_compiled`) is paired by sorting."""
    n = conn.shape[0]
    if neighbours is None and not use_compiled(n):  # a small mesh: by sorting
        a, b, same = facet_pairs(conn, ctype)
        if not same.any() and np.all(signed > 0):  # the common case: nothing to do
            return Orientation(np.zeros(n, bool), -1, 0, 0, 0)
    else:
        nbr, same_f = facet_neighbours(conn, ctype) if neighbours is None else neighbours
        if not same_f.any() and np.all(signed > 0):
            return Orientation(np.zeros(n, bool), -1, 0, 0, 0)
        a, b, same = neighbour_pairs(nbr, same_f)
    root, rel, conflicts = _components(n, a.astype(np.int64), b.astype(np.int64), same)
    roots, comp = np.unique(root, return_inverse=True)
    # the orientation of each component that gives it a positive total measure
    s = np.where(rel == 1, -signed, signed)
    turn = np.bincount(comp, weights=s, minlength=roots.size) < 0
    flip = (rel == 1) ^ turn[comp]
    # a component is mixed if its cells are not all of one relative orientation
    ones = np.bincount(comp, weights=rel, minlength=roots.size)
    sizes = np.bincount(comp, minlength=roots.size)
    minority = np.minimum(ones, sizes - ones)
    return Orientation(flip, int(roots.size), int(minority.sum()), int(turn.sum()), int(conflicts))


def apply(conn, ctype, flip) -> np.ndarray:
    """A copy of ``conn`` with the cells in ``flip`` reversed (per type's permutation)."""
    out = conn.copy()
    for t in np.unique(ctype[flip]):
        sel = flip & (ctype == t)
        perm = FLIP[int(t)]
        sub = out[sel]
        sub[:, : len(perm)] = sub[:, perm]
        out[sel] = sub
    return out
