"""The benchmarks' floor: a Gauss-Seidel sweep of plain neighbour averaging.

No node-local method can beat it: the node moves to the mean of the other vertices of
its patch cells, over the same adjacency, blocks and colours as the library's sweep.
It does not guard validity and is not part of the library.
"""

from __future__ import annotations

from numba import prange

from localsmooth._jit import njit_parallel


@njit_parallel
def laplacian_sweep(x, topo, tab, dim, colour_ptr, block_ptr, nodes, n_chunks):
    """Gauss-Seidel sweep of neighbour averaging: each node moves to the mean of the
    other vertices of its patch cells (each counted once per cell), with the blocks and
    colours of :func:`localsmooth.solve.sweep.sweep`."""
    for col in range(colour_ptr.shape[0] - 1):
        start = colour_ptr[col]
        count = colour_ptr[col + 1] - start
        for ch in prange(n_chunks):
            b_lo = start + (count * ch) // n_chunks
            b_hi = start + (count * (ch + 1)) // n_chunks
            for ii in range(block_ptr[b_lo], block_ptr[b_hi]):
                i = nodes[ii]
                s0 = 0.0
                s1 = 0.0
                s2 = 0.0
                cnt = 0
                for e in range(topo.node_ptr[i], topo.node_ptr[i + 1]):
                    c = topo.node_cell[e]
                    nv = tab.n_verts[topo.ctype[c]]
                    for k in range(nv):
                        j = topo.conn[c, k]
                        if j != i:
                            s0 += x[j, 0]
                            s1 += x[j, 1]
                            if dim == 3:
                                s2 += x[j, 2]
                            cnt += 1
                if cnt > 0:
                    x[i, 0] = s0 / cnt
                    x[i, 1] = s1 / cnt
                    if dim == 3:
                        x[i, 2] = s2 / cnt
