"""The parallel Gauss-Seidel sweep: colour by colour, free and sliding nodes."""

from __future__ import annotations

from numba import prange

from .._jit import njit_parallel
from .kernels import update_node_2d, update_node_3d
from .sliding import CALLABLE, FREE, slide_node


@njit_parallel
def sweep(x, topo, tab, dim, colour_ptr, colour_nodes, cp, prm, con, scratch, moved):
    """One Gauss-Seidel sweep over all colours; ``moved[chunk]`` counts moved nodes.

    ``scratch`` has shape ``(n_chunks, max_patch_points, N_TERMS)``; each colour is
    split into ``n_chunks`` contiguous chunks that run in parallel. Nodes whose
    ``con.kind`` is not ``FREE`` slide on their constraint.
    """
    n_chunks = scratch.shape[0]
    for ch in range(n_chunks):
        moved[ch] = 0
    for col in range(colour_ptr.shape[0] - 1):
        start = colour_ptr[col]
        count = colour_ptr[col + 1] - start
        for ch in prange(n_chunks):
            lo = start + (count * ch) // n_chunks
            hi = start + (count * (ch + 1)) // n_chunks
            buf = scratch[ch]
            k = 0
            for ii in range(lo, hi):
                i = colour_nodes[ii]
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
