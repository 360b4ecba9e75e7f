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
