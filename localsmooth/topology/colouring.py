"""Greedy colouring of the node conflict graph (two nodes conflict if they share a cell).

The nodes of one colour can be updated in parallel without races, and since each
update reads only nodes of other colours, the outcome of a sweep does not depend
on how a colour is split among threads.
"""

from __future__ import annotations

import numpy as np

from .._jit import njit


@njit
def _greedy(conn, n_verts_of_cell, node_ptr, node_cell, active, max_colours):
    n = active.shape[0]
    colour = np.full(n, -1, np.int64)
    forbidden = np.full(max_colours + 1, -1, np.int64)
    for i in range(n):
        if not active[i]:
            continue
        for e in range(node_ptr[i], node_ptr[i + 1]):
            c = node_cell[e]
            for k in range(n_verts_of_cell[c]):
                j = conn[c, k]
                if j != i and colour[j] >= 0:
                    forbidden[colour[j]] = i
        col = 0
        while forbidden[col] == i:
            col += 1
        colour[i] = col
    return colour


def greedy_colouring(conn, n_verts_of_cell, node_ptr, node_cell, active):
    """Colour of every active node (``-1`` for inactive ones), smallest first-fit colour
    in node order."""
    degree_bound = int((np.diff(node_ptr) * conn.shape[1]).max(initial=0)) + 1
    return _greedy(conn, n_verts_of_cell, node_ptr, node_cell, active, degree_bound)


def colour_classes(colour):
    """CSR ``(colour_ptr, colour_nodes)``: the active nodes grouped by colour, ascending."""
    nodes = np.flatnonzero(colour >= 0)
    cols = colour[nodes]
    order = np.argsort(cols, kind="stable")
    n_col = int(cols.max()) + 1 if cols.size else 0
    ptr = np.zeros(n_col + 1, np.int64)
    np.cumsum(np.bincount(cols, minlength=n_col), out=ptr[1:])
    return ptr, np.ascontiguousarray(nodes[order], dtype=np.int64)


def check_colouring(conn, n_verts_of_cell, colour) -> bool:
    """True if no two distinct nodes of one cell have the same (active) colour."""
    for c in range(conn.shape[0]):
        cols = colour[conn[c, : n_verts_of_cell[c]]]
        cols = cols[cols >= 0]
        if np.unique(cols).size != cols.size:
            return False
    return True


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
        col = 0
        while forbidden[col] == b:
            col += 1
        colour[b] = col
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
