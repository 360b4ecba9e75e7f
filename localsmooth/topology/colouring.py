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

import numpy as np

from .._jit import njit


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
def _block_adjacency_colour(conn, n_verts_of_cell, block_of, n_blocks, max_colours):
    """Greedy colouring of blocks: two blocks conflict when a cell has movable nodes
    of both. Returns the colour of every block."""
    # block -> cells that touch it, CSR
    counts = np.zeros(n_blocks + 1, np.int64)
    for c in range(conn.shape[0]):
        for k in range(n_verts_of_cell[c]):
            b = block_of[conn[c, k]]
            if b >= 0:
                counts[b + 1] += 1
    ptr = np.cumsum(counts)
    cells = np.empty(ptr[-1], np.int64)
    fill = ptr[:-1].copy()
    for c in range(conn.shape[0]):
        for k in range(n_verts_of_cell[c]):
            b = block_of[conn[c, k]]
            if b >= 0:
                cells[fill[b]] = c
                fill[b] += 1
    colour = np.full(n_blocks, -1, np.int64)
    forbidden = np.full(max_colours + 1, -1, np.int64)
    for b in range(n_blocks):
        for e in range(ptr[b], ptr[b + 1]):
            c = cells[e]
            for k in range(n_verts_of_cell[c]):
                o = block_of[conn[c, k]]
                if o >= 0 and o != b and colour[o] >= 0:
                    forbidden[colour[o]] = b
        colour[b] = _smallest_free(forbidden, b)
    return colour


def block_colouring(conn, n_verts_of_cell, active, block_size: int):
    """Blocks of consecutive active nodes and a colouring of the blocks.

    The active nodes, in index order (a space-filling-curve order makes the blocks
    compact), are cut into blocks of ``block_size``; two blocks conflict when a cell
    has active nodes of both. Returns ``(colour_ptr, block_ptr, nodes, node_colour)``:
    the blocks of colour ``c`` are ``colour_ptr[c]:colour_ptr[c+1]``, the nodes of
    block ``b`` are ``nodes[block_ptr[b]:block_ptr[b+1]]`` (ascending), and
    ``node_colour`` is the colour of each node's block (-1 if inactive). With
    ``block_size=1`` this is the greedy node colouring.
    """
    act = np.flatnonzero(active)
    n_blocks = -(-act.size // block_size)
    block_of = np.full(active.size, -1, np.int64)
    block_of[act] = np.arange(act.size) // block_size
    degree_bound = 64 * int(n_verts_of_cell.max(initial=1)) * max(1, block_size) + 1
    bcol = _block_adjacency_colour(conn, n_verts_of_cell, block_of, n_blocks, degree_bound)
    order = np.argsort(bcol, kind="stable")  # blocks grouped by colour, ascending within
    n_col = int(bcol.max()) + 1 if n_blocks else 0
    colour_ptr = np.zeros(n_col + 1, np.int64)
    np.cumsum(np.bincount(bcol, minlength=n_col), out=colour_ptr[1:])
    sizes = np.minimum(block_size, act.size - order * block_size)
    block_ptr = np.zeros(n_blocks + 1, np.int64)
    np.cumsum(sizes, out=block_ptr[1:])
    nodes = np.concatenate([act[b * block_size:(b + 1) * block_size] for b in order]) if n_blocks else act
    node_colour = np.full(active.size, -1, np.int64)
    node_colour[act] = bcol[block_of[act]]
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
