"""The parallel Gauss-Seidel sweep: colour by colour, free and sliding nodes."""

from __future__ import annotations

from numba import prange

from .._jit import njit_parallel
from ..cells import HEX
from ..topology.constraints import CALLABLE, UNCONSTRAINED
from .newton import line_search, newton_direction_2d, newton_direction_3d
from .sliding import slide_step
from .terms import (
    HEX_LANES,
    HEX_SCRATCH,
    hex8_view,
    node_terms_2d,
    node_terms_3d,
    node_terms_hex8,
)


@njit_parallel
def sweep(x, topo, tab, dim, colour_ptr, block_ptr, nodes, cp, prm, con, scratch, moved):
    """One Gauss-Seidel sweep over all colours; ``moved[chunk]`` counts moved nodes.

    The blocks of one colour (``colour_ptr``) share no cell, so they run in
    parallel; the nodes of a block (``nodes[block_ptr[b]:block_ptr[b+1]]``) are
    updated one after another, in index order. ``scratch`` has shape
    ``(n_chunks, N_TERMS, max_patch_points)`` (:func:`terms.term_buffers`): each colour is split into
    ``n_chunks`` contiguous runs of blocks. Nodes whose ``con.kind`` is not ``UNCONSTRAINED``
    slide on their constraint. Every node's terms are gathered here, in the ``prange``
    body, whose arrays numba marks as not aliasing each other where its alias analysis
    finds no aliases (a separately compiled function gathered them about half as fast); a
    free node's Newton step follows in line, a sliding node's in :func:`sliding.slide_step`.
    A node in ``HEX_LANES`` hexahedra of the corner rule has its terms computed by the
    vector path (:func:`terms.node_terms_hex8`) into its own block of the same buffer.
    """
    n_chunks = scratch.shape[0]
    # hexahedra of the corner rule may be in the mesh: nodes with HEX_LANES cells take
    # the vector path (terms.node_terms_hex8), if the buffers are large enough
    hex8 = dim == 3 and (cp.one_type == HEX or cp.one_type < 0) and scratch.shape[1] * scratch.shape[2] >= HEX_SCRATCH
    for ch in range(n_chunks):
        moved[ch] = 0
    for col in range(colour_ptr.shape[0] - 1):
        start = colour_ptr[col]
        count = colour_ptr[col + 1] - start
        for ch in prange(n_chunks):
            b_lo = start + (count * ch) // n_chunks
            b_hi = start + (count * (ch + 1)) // n_chunks
            buf = scratch[ch]
            flat, hb = hex8_view(buf)
            k = 0
            for ii in range(block_ptr[b_lo], block_ptr[b_hi]):
                i = nodes[ii]
                kind = con.kind[i]
                if kind == CALLABLE:
                    continue  # updated in Python after the sweep (sliding.callable_sweep)
                e0 = g0 = g1 = g2 = 0.0
                h00 = h01 = h02 = h11 = h12 = h22 = 0.0
                b = buf
                m = -2
                if hex8 and topo.node_ptr[i + 1] - topo.node_ptr[i] == HEX_LANES:
                    m, e0, g0, g1, g2, h00, h01, h02, h11, h12, h22 = node_terms_hex8(i, x, topo, tab, cp, flat, hb,
                                                                                       prm.eps)
                    b = hb
                if m == -2:
                    b = buf
                    if dim == 2:
                        m, e0, g0, g1, h00, h01, h11 = node_terms_2d(i, x, topo, tab, cp, buf, prm.eps)
                    else:
                        m, e0, g0, g1, g2, h00, h01, h02, h11, h12, h22 = node_terms_3d(i, x, topo, tab, cp, buf,
                                                                                         prm.eps)
                if m <= 0:
                    continue
                if kind != UNCONSTRAINED:
                    k += slide_step(i, x, b, m, e0, g0, g1, g2, h00, h01, h02, h11, h12, h22, prm, con, dim)
                    continue
                if dim == 2:
                    p0, p1 = newton_direction_2d(g0, g1, h00, h01, h11)
                    p2 = 0.0
                else:
                    p0, p1, p2 = newton_direction_3d(g0, g1, g2, h00, h01, h02, h11, h12, h22)
                k += line_search(i, x, b, m, dim, e0, g0, g1, g2, p0, p1, p2, prm)
            moved[ch] += k
