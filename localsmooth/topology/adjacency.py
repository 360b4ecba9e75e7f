"""Node-to-(cell, corner) adjacency in CSR form, and the :class:`Topology` the kernels take."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .._jit import njit
from ..cells import TABLES
from ..incidence import node_cells


class Topology(NamedTuple):
    """Connectivity and node-to-cell adjacency (CSR), as plain arrays."""

    conn: np.ndarray  # (n_cells, max_v) int64, internal orientation
    ctype: np.ndarray  # (n_cells,) int64 cell codes
    node_ptr: np.ndarray  # (n_nodes + 1,) int64
    node_cell: np.ndarray  # (nnz,) int64 cell of each (node, cell) incidence
    node_corner: np.ndarray  # (nnz,) int64 local vertex of the node in that cell


def node_adjacency(conn: np.ndarray, ctype: np.ndarray, n_nodes: int):
    """CSR arrays ``(node_ptr, node_cell, node_corner)`` of the incidences of each node.

    For node ``i``, ``node_cell[node_ptr[i]:node_ptr[i+1]]`` are the cells that use it
    (ascending) and ``node_corner`` its local vertex number in each
    (:func:`localsmooth.incidence.node_cells`).
    """
    return node_cells(conn, ctype, n_nodes)


@njit
def _patch_points(vq_count, ctype, node_ptr, node_cell, node_corner):
    n = node_ptr.shape[0] - 1
    out = np.zeros(n, np.int64)
    for i in range(n):
        s = 0
        for k in range(node_ptr[i], node_ptr[i + 1]):
            s += vq_count[ctype[node_cell[k]], node_corner[k]]
        out[i] = s
    return out


def patch_points(ctype, node_ptr, node_cell, node_corner) -> np.ndarray:
    """Number of quadrature points involving each node (the points its update visits)."""
    return _patch_points(TABLES.vq_count, ctype, node_ptr, node_cell, node_corner)


def max_patch_points(conn, ctype, node_ptr, node_cell, node_corner) -> int:
    """Largest number of quadrature points involving one node (size of the sweep buffer)."""
    if node_cell.size == 0:
        return 1
    return max(1, int(patch_points(ctype, node_ptr, node_cell, node_corner).max()))
