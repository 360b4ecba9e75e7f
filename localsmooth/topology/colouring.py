"""Greedy colourings: of blocks of nodes for the sweep, of blocks of coarse dofs for the
multilevel levels.

Two blocks of nodes conflict if a cell has nodes of both.
The blocks of one colour can be updated in parallel without races; the nodes inside
a block are updated one after another. Each block is processed by one thread from
start to end and reads nothing that another block of its colour writes, so the
outcome of a sweep does not depend on how a colour is split among threads. Blocks
of one node give the classical colouring of the node conflict graph (two nodes
conflict if they share a cell).
"""

from __future__ import annotations

import numba
import numpy as np
from numba import prange

from .._jit import njit, njit_parallel
from ..incidence import node_cells_of, use_compiled


def check_colouring(conn, n_verts_of_cell, colour) -> bool:
    """True if no two distinct nodes of one cell have the same (active) colour."""
    for c in range(conn.shape[0]):
        cols = colour[conn[c, : n_verts_of_cell[c]]]
        cols = cols[cols >= 0]
        if np.unique(cols).size != cols.size:
            return False
    return True


@njit
def _smallest_free(forbidden, stamp):
    """The smallest colour not marked ``stamp`` in ``forbidden`` (greedy colouring: the
    colours of the already coloured neighbours are marked with the block's own id)."""
    col = 0
    while forbidden[col] == stamp:
        col += 1
    return col


@njit
def _block_neighbours(b0, b1, conn, n_verts_of_cell, node_ptr, node_cell, act, block_size, block_of, nbr, count):
    """The blocks that conflict with blocks ``b0`` to ``b1`` (a cell has nodes of both),
    found around each block's own nodes: block ``b``'s first ``min(count[b], cap)`` in
    ``nbr[b]`` (``cap`` its columns); a count over ``cap`` only bounds the number (the
    caller asks again with a larger ``cap``)."""
    cap = nbr.shape[1]
    for b in range(b0, b1):
        d = 0
        last = -1
        for a in range(b * block_size, min((b + 1) * block_size, act.size)):
            i = act[a]
            for e in range(node_ptr[i], node_ptr[i + 1]):
                c = node_cell[e]
                for k in range(n_verts_of_cell[c]):
                    o = block_of[conn[c, k]]
                    if o < 0 or o == b or o == last:
                        continue
                    last = o
                    seen = False
                    for q in range(min(d, cap)):
                        if nbr[b, q] == o:
                            seen = True
                            break
                    if not seen:
                        if d < cap:
                            nbr[b, d] = o
                        d += 1
        count[b] = d


@njit_parallel
def _block_neighbours_parallel(conn, n_verts_of_cell, node_ptr, node_cell, act, block_size, block_of, nbr, count,
                               n_chunks):
    n_blocks = count.shape[0]
    for p in prange(n_chunks):
        _block_neighbours(p * n_blocks // n_chunks, (p + 1) * n_blocks // n_chunks, conn, n_verts_of_cell, node_ptr,
                          node_cell, act, block_size, block_of, nbr, count)


@njit
def _greedy_block_colours(nbr, count):
    """Greedy colouring of the blocks in index order: each takes the smallest colour
    none of its already coloured neighbours has."""
    n = count.shape[0]
    colour = np.full(n, -1, np.int64)
    most = 0  # a loop, not count.max(): numba's max compiles for longer than this kernel
    for b in range(n):
        most = max(most, count[b])
    forbidden = np.full(most + 2, -1, np.int64)
    for b in range(n):
        for q in range(count[b]):
            o = nbr[b, q]
            if colour[o] >= 0:
                forbidden[colour[o]] = b
        colour[b] = _smallest_free(forbidden, b)
    return colour


def block_conflicts(conn, n_verts_of_cell, active, block_size: int, adjacency=None):
    """The conflict graph of the blocks of :func:`block_colouring`: ``(nbr, count)``,
    the ``count[b]`` blocks that share a cell with block ``b`` in ``nbr[b]`` (in the
    order the block's nodes, their cells and the cells' vertices meet them).
    ``adjacency``: ``(node_ptr, node_cell)`` of the nodes, if built."""
    conn = np.ascontiguousarray(conn, dtype=np.int64)
    n_verts_of_cell = np.ascontiguousarray(n_verts_of_cell, dtype=np.int64)
    if adjacency is None:
        adjacency = node_cells_of(conn, n_verts_of_cell, active.size)
    node_ptr, node_cell = adjacency[0], adjacency[1]
    act = np.flatnonzero(active)
    block_of = np.full(active.size, -1, np.int64)
    block_of[act] = np.arange(act.size) // block_size
    n_blocks = -(-act.size // block_size)
    cap = 32
    while True:
        nbr, count = np.empty((n_blocks, cap), np.int64), np.zeros(n_blocks, np.int64)
        if use_compiled(conn.shape[0]):  # in parallel over blocks
            _block_neighbours_parallel(conn, n_verts_of_cell, node_ptr, node_cell, act, int(block_size), block_of,
                                       nbr, count, min(n_blocks, 4 * numba.get_num_threads()))
        else:  # a small mesh: without compiling the parallel loop
            _block_neighbours(0, n_blocks, conn, n_verts_of_cell, node_ptr, node_cell, act, int(block_size), block_of,
                              nbr, count)
        if count.size == 0 or count.max() <= cap:
            return nbr, count
        cap = int(count.max())


def block_colouring(conn, n_verts_of_cell, active, block_size: int, adjacency=None):
    """Blocks of consecutive active nodes and a colouring of the blocks.

    The active nodes, in index order (a space-filling-curve order makes the blocks
    compact), are cut into blocks of ``block_size``; two blocks conflict when a cell
    has active nodes of both. Returns ``(colour_ptr, block_ptr, nodes, node_colour)``:
    the blocks of colour ``c`` are ``colour_ptr[c]:colour_ptr[c+1]``, the nodes of
    block ``b`` are ``nodes[block_ptr[b]:block_ptr[b+1]]`` (ascending), and
    ``node_colour`` is the colour of each node's block (-1 if inactive). With
    ``block_size=1`` this is the greedy node colouring. ``adjacency``: ``(node_ptr,
    node_cell)`` of the nodes, if built.
    """
    act = np.flatnonzero(active)
    n_blocks = -(-act.size // block_size)
    bcol = _greedy_block_colours(*block_conflicts(conn, n_verts_of_cell, active, block_size, adjacency))
    order = np.argsort(bcol, kind="stable")  # blocks grouped by colour, ascending within
    n_col = int(bcol.max()) + 1 if n_blocks else 0
    colour_ptr = np.zeros(n_col + 1, np.int64)
    np.cumsum(np.bincount(bcol, minlength=n_col), out=colour_ptr[1:])
    sizes = np.minimum(block_size, act.size - order * block_size)
    block_ptr = np.zeros(n_blocks + 1, np.int64)
    np.cumsum(sizes, out=block_ptr[1:])
    # the blocks' runs of active nodes, one after another in colour order
    nodes = act[np.repeat(order * block_size - block_ptr[:-1], sizes) + np.arange(act.size)]
    node_colour = np.full(active.size, -1, np.int64)
    node_colour[act] = bcol[np.arange(act.size) // block_size]
    return colour_ptr, block_ptr, np.ascontiguousarray(nodes, dtype=np.int64), node_colour


def check_block_colouring(conn, n_verts_of_cell, nodes, block_ptr, colour_ptr) -> bool:
    """True if no cell has nodes of two different blocks of the same colour."""
    n = int(conn.max()) + 1
    block = np.full(n, -1)
    colour = np.full(n, -1)
    for c in range(colour_ptr.size - 1):
        for b in range(colour_ptr[c], colour_ptr[c + 1]):
            block[nodes[block_ptr[b]:block_ptr[b + 1]]] = b
            colour[nodes[block_ptr[b]:block_ptr[b + 1]]] = c
    for cell, nv in zip(conn, n_verts_of_cell):
        v = cell[:nv]
        v = v[block[v] >= 0]
        for col in np.unique(colour[v]):
            if np.unique(block[v[colour[v] == col]]).size > 1:
                return False
    return True


@njit
def greedy_colours_dense(conflict):
    """Greedy colouring in block order of a dense conflict matrix (a block may conflict
    with itself): the coarse levels' blocks of dofs, which are few."""
    n = conflict.shape[0]
    colour = np.full(n, -1, np.int64)
    forbidden = np.full(n + 1, -1, np.int64)
    for bk in range(n):
        for o in range(n):
            if conflict[bk, o] and colour[o] >= 0:
                forbidden[colour[o]] = bk
        colour[bk] = _smallest_free(forbidden, bk)
    return colour
