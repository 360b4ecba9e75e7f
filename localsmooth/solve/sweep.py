"""The parallel Gauss-Seidel sweep: colour by colour, free and sliding nodes.

The sweep is compiled per *variant*: the cell family of the mesh
(:data:`localsmooth.cells.FAMILY_NAMES`) and whether any swept node slides. Each
variant is a kernel of its own, compiled the first time a mesh needs it and cached on
disk under its own name (``sweep_<family>[_slide]``), so a triangle mesh never compiles
the quadrilateral, 3D, hexahedron or sliding paths. The variants share one source
(:func:`_sweep_kernel`): the family, the dimension and the flag are constants of the
compiled code, and numba leaves out the branches they rule out before it types the
code. Both functional forms (barrier, and penalised while untangling: ``prm.eps > 0``)
are in every variant; the penalised one adds little code, the leaves it calls being
compiled once for all variants.

A kernel updates the chunks of a share of one or more colours; :class:`Sweep` runs the
colours one after another and, on meshes of at least
:data:`localsmooth._jit.PARALLEL_MIN_CELLS` cells, shares each colour's chunks out over
Python threads (the kernel releases the GIL; :func:`localsmooth._jit.run_shared`).
numba then compiles no parallel region, which took more than half of a parallel
kernel's compile time (the triangle sweep about 9 s against 4 s), and the code runs as
fast per thread (compiled with numba's parallel options: without them the same loops
ran about 3.5 times slower). The chunks of one colour share no cell, so the points are
the same, bit for bit, for any number of threads and in the calling thread alone (the
thread-count tests compare them: tests/test_threads.py, test_smooth.py,
test_smooth3d.py, test_sliding.py, test_multilevel.py).
"""

from __future__ import annotations

import numpy as np

from .._jit import njit_parallel, run_shared, runs_parallel, workers_for
from ..cells import F_HEX, F_MIXED_3D, F_TETRA, FAMILY_NAMES, HEX
from ..cells import family as cell_family
from ..topology.constraints import CALLABLE, UNCONSTRAINED
from .newton import line_search, newton_direction_2d, newton_direction_3d
from .sliding import slide_step_2d, slide_step_3d
from .terms import (
    HEX_LANES,
    HEX_SCRATCH,
    hex8_view,
    node_terms_2d,
    node_terms_3d,
    node_terms_hex8,
)


def parallel_sweep(n_cells: int) -> bool:
    """Whether a mesh (or a process's piece) of ``n_cells`` cells sweeps in parallel
    (:func:`localsmooth._jit.runs_parallel`)."""
    return runs_parallel(n_cells)


def kernel_name(fam: int, slide: bool) -> str:
    """The name of a sweep variant (and of its files in the numba cache)."""
    return "sweep_" + FAMILY_NAMES[fam] + ("_slide" if slide else "")


def _sweep_kernel(fam: int, slide: bool):
    """The compiled sweep of cell family ``fam``, with sliding nodes or not: the colours
    ``col_lo:col_hi``, in each the chunks ``first, first + step, ...``."""
    dim = 2 if fam < F_TETRA else 3
    # the hexahedron corner rule's vector path: in meshes that may have such cells
    hex_path = fam == F_HEX or fam == F_MIXED_3D

    # compiled with numba's parallel options over a plain loop: the code then ran about 3.5
    # times faster than the same loop compiled without them (the triangle sweep at 10^6
    # nodes), as fast per thread as a parallel region's, and no parallel region is compiled
    def sweep(x, topo, tab, colour_ptr, block_ptr, nodes, cp, prm, con, scratch, moved, col_lo, col_hi, first, step):
        eps = prm.eps
        n_chunks = scratch.shape[0]
        hex8 = False
        if hex_path:
            hex8 = (cp.one_type == HEX or cp.one_type < 0) and scratch.shape[1] * scratch.shape[2] >= HEX_SCRATCH
        for col in range(col_lo, col_hi):
            start = colour_ptr[col]
            count = colour_ptr[col + 1] - start
            for ch in range((n_chunks * first) // step, (n_chunks * (first + 1)) // step):
                b_lo = start + (count * ch) // n_chunks
                b_hi = start + (count * (ch + 1)) // n_chunks
                buf = scratch[ch]
                if hex_path:
                    flat, hb = hex8_view(buf)
                k = 0
                for ii in range(block_ptr[b_lo], block_ptr[b_hi]):
                    i = nodes[ii]
                    kind = UNCONSTRAINED
                    if slide:
                        kind = con.kind[i]
                        if kind == CALLABLE:
                            continue  # updated in Python after the sweep (sliding.callable_sweep)
                    e0 = g0 = g1 = g2 = 0.0
                    h00 = h01 = h02 = h11 = h12 = h22 = 0.0
                    b = buf
                    m = -2
                    if hex_path:
                        if hex8 and topo.node_ptr[i + 1] - topo.node_ptr[i] == HEX_LANES:
                            m, e0, g0, g1, g2, h00, h01, h02, h11, h12, h22 = node_terms_hex8(i, x, topo, tab, cp, flat,
                                                                                               hb, eps)
                            b = hb
                    if m == -2:
                        b = buf
                        if dim == 2:
                            m, e0, g0, g1, h00, h01, h11 = node_terms_2d(i, x, topo, tab, cp, buf, eps, fam)
                        else:
                            m, e0, g0, g1, g2, h00, h01, h02, h11, h12, h22 = node_terms_3d(i, x, topo, tab, cp, buf,
                                                                                             eps, fam)
                    if m <= 0:
                        continue
                    if slide:
                        if kind != UNCONSTRAINED:
                            if dim == 2:
                                k += slide_step_2d(i, x, b, m, e0, g0, g1, g2, h00, h01, h02, h11, h12, h22, prm, con)
                            else:
                                k += slide_step_3d(i, x, b, m, e0, g0, g1, g2, h00, h01, h02, h11, h12, h22, prm, con)
                            continue
                    if dim == 2:
                        p0, p1 = newton_direction_2d(g0, g1, h00, h01, h11)
                        p2 = 0.0
                    else:
                        p0, p1, p2 = newton_direction_3d(g0, g1, g2, h00, h01, h02, h11, h12, h22)
                    k += line_search(i, x, b, m, dim, e0, g0, g1, g2, p0, p1, p2, prm, eps)
                moved[ch] += k

    sweep.__name__ = sweep.__qualname__ = kernel_name(fam, slide)
    sweep.__doc__ = SWEEP_DOC
    return njit_parallel(sweep)


SWEEP_DOC = """Gauss-Seidel updates of the colours ``col_lo:col_hi``, in each the chunks ``first,
first + step, ...``; ``moved[chunk]`` counts moved nodes (added to).

The blocks of one colour (``colour_ptr``) share no cell, so its chunks are independent;
the nodes of a block (``nodes[block_ptr[b]:block_ptr[b+1]]``) are updated one after
another, in index order. ``scratch`` has shape ``(n_chunks, N_TERMS,
max_patch_points)`` (:func:`terms.term_buffers`): each colour is split into
``n_chunks`` contiguous runs of blocks. In a variant with sliding nodes, nodes whose
``con.kind`` is not ``UNCONSTRAINED`` slide on their constraint. A free node's Newton
step follows its terms in line, a sliding node's in the sliding step
(:mod:`localsmooth.solve.sliding`). A node in ``HEX_LANES`` hexahedra of the corner
rule has its terms computed by the vector path (:func:`terms.node_terms_hex8`) into
its own block of the same buffer."""


class Sweep:
    """One sweep over all colours by the compiled kernel of a variant (:func:`_sweep_kernel`),
    called like it without the colour and chunk arguments: ``parallel``, each colour's
    chunks shared out over numba's thread count of Python threads (every thread takes
    every ``threads``-th chunk; the colour's chunks are independent, so the points are
    the same for every thread count), the colours one after another; else every chunk
    in the calling thread."""

    def __init__(self, kernel, parallel: bool):
        self.kernel = kernel
        self.parallel = parallel
        self.__name__ = kernel.__name__

    @property
    def signatures(self):
        return self.kernel.signatures

    def __call__(self, x, topo, tab, colour_ptr, block_ptr, nodes, cp, prm, con, scratch, moved):
        moved[:] = 0
        n_col = colour_ptr.shape[0] - 1
        args = (x, topo, tab, colour_ptr, block_ptr, nodes, cp, prm, con, scratch, moved)
        workers = workers_for(scratch.shape[0]) if self.parallel else 1
        if workers <= 1:
            self.kernel(*args, 0, n_col, 0, 1)
            return
        for col in range(n_col):
            run_shared(self.kernel, args, workers, col, col + 1)


_KERNELS: dict = {}


def sweep_kernel(fam: int, slide: bool, parallel: bool = True) -> Sweep:
    """The sweep of a variant (its kernel made on first use, compiled at its first call),
    its colours' chunks shared out over threads or not."""
    key = (int(fam), bool(slide))
    k = _KERNELS.get(key)
    if k is None:
        k = _KERNELS[key] = _sweep_kernel(*key)
    return Sweep(k, bool(parallel))


def slides(con, nodes) -> bool:
    """Whether any of the swept ``nodes`` is not free: then the sweep needs the variant
    with sliding nodes (nodes on Python projectors are skipped by it)."""
    return bool(np.any(con.kind[nodes] != UNCONSTRAINED))


def sweep(x, topo, tab, dim, colour_ptr, block_ptr, nodes, cp, prm, con, scratch, moved, *, fam=None, slide=None,
          parallel=None):
    """One sweep by the variant that the mesh and ``prm`` need (:func:`sweep_kernel`).
    ``fam`` (the cell family), ``slide`` (:func:`slides`) and ``parallel``
    (:func:`parallel_sweep`) are found from the arrays unless given; a caller that
    sweeps many times gives them."""
    if fam is None:
        fam = cell_family(dim, topo.ctype)
    if slide is None:
        slide = slides(con, nodes)
    if parallel is None:
        parallel = parallel_sweep(topo.conn.shape[0])
    sweep_kernel(fam, slide, parallel)(x, topo, tab, colour_ptr, block_ptr, nodes, cp, prm, con, scratch, moved)
