"""The parallel Gauss-Seidel sweep: colour by colour, free and sliding nodes."""

from __future__ import annotations

from numba import prange

from .._jit import njit_parallel
from .kernels import update_node_2d, update_node_3d
from .sliding import CALLABLE, FREE, slide_node


@njit_parallel
def sweep(x, topo, tab, dim, colour_ptr, block_ptr, nodes, cp, prm, con, scratch, moved):
    """One Gauss-Seidel sweep over all colours; ``moved[chunk]`` counts moved nodes.

    The blocks of one colour (``colour_ptr``) share no cell, so they run in
    parallel; the nodes of a block (``nodes[block_ptr[b]:block_ptr[b+1]]``) are
    updated one after another, in index order. ``scratch`` has shape
    ``(n_chunks, N_TERMS, max_patch_points)`` (``kernels.term_buffers``): each colour is split into
    ``n_chunks`` contiguous runs of blocks. Nodes whose ``con.kind`` is not ``FREE``
    slide on their constraint.
    """
    n_chunks = scratch.shape[0]
    for ch in range(n_chunks):
        moved[ch] = 0
    for col in range(colour_ptr.shape[0] - 1):
        start = colour_ptr[col]
        count = colour_ptr[col + 1] - start
        for ch in prange(n_chunks):
            b_lo = start + (count * ch) // n_chunks
            b_hi = start + (count * (ch + 1)) // n_chunks
            buf = scratch[ch]
            k = 0
            for ii in range(block_ptr[b_lo], block_ptr[b_hi]):
                i = nodes[ii]
                kind = con.kind[i]
                if kind == CALLABLE:
                    continue  # updated in Python after the sweep (sliding.callable_sweep)
                if kind != FREE:
                    k += slide_node(i, x, topo, tab, cp, prm, buf, con, dim)
                elif dim == 2:
                    k += update_node_2d(i, x, topo, tab, cp, prm, buf)
                else:
                    k += update_node_3d(i, x, topo, tab, cp, prm, buf)
            moved[ch] += k
