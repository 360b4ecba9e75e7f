"""The parallel Gauss-Seidel sweep: colour by colour, free and sliding nodes.

The sweep is compiled per *variant*: the cell family of the mesh
(:data:`localsmooth.cells.FAMILY_NAMES`), whether any swept node slides, and whether
the chunks of a colour run in parallel. Each variant is a kernel of its own, compiled
the first time a mesh needs it and cached on disk under its own name
(``sweep_<family>[_slide][_serial]``), so a triangle mesh never compiles the
quadrilateral, 3D, hexahedron or sliding paths. Meshes of fewer than
:data:`localsmooth._jit.PARALLEL_MIN_CELLS` cells take the serial variant: the same
loops, the chunks one after another, which numba compiles in well under half the time
of the parallel one, for sweeps of about a millisecond; the chunks of one colour share
no cell, so both variants give the same points, bit for bit (the thread-count tests
compare them: tests/test_threads.py, test_smooth.py, test_smooth3d.py,
test_sliding.py, test_multilevel.py). The variants share one source
(:func:`_sweep_kernel`): the family, the dimension and the flag are constants of the
compiled code, and numba leaves out the branches they rule out before it types the
code. Both functional forms (barrier, and penalised while untangling: ``prm.eps > 0``)
are in every variant; the penalised one adds little code, the leaves it calls being
compiled once for all variants.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from .._jit import njit, njit_parallel, runs_parallel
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


def kernel_name(fam: int, slide: bool, parallel: bool = True) -> str:
    """The name of a sweep variant (and of its files in the numba cache)."""
    return "sweep_" + FAMILY_NAMES[fam] + ("_slide" if slide else "") + ("" if parallel else "_serial")


def _sweep_kernel(fam: int, slide: bool, parallel: bool = True):
    """The sweep variant for cell family ``fam``, with sliding nodes or not, parallel
    over the chunks of a colour or not."""
    dim = 2 if fam < F_TETRA else 3
    # the hexahedron corner rule's vector path: in meshes that may have such cells
    hex_path = fam == F_HEX or fam == F_MIXED_3D

    def sweep(x, topo, tab, colour_ptr, block_ptr, nodes, cp, prm, con, scratch, moved):
        eps = prm.eps
        n_chunks = scratch.shape[0]
        hex8 = False
        if hex_path:
            hex8 = (cp.one_type == HEX or cp.one_type < 0) and scratch.shape[1] * scratch.shape[2] >= HEX_SCRATCH
        for ch in range(n_chunks):
            moved[ch] = 0
        for col in range(colour_ptr.shape[0] - 1):
            start = colour_ptr[col]
            count = colour_ptr[col + 1] - start
            for ch in prange(n_chunks):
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

    sweep.__name__ = sweep.__qualname__ = kernel_name(fam, slide, parallel)
    sweep.__doc__ = SWEEP_DOC
    return njit_parallel(sweep) if parallel else njit(sweep)


SWEEP_DOC = """One Gauss-Seidel sweep over all colours; ``moved[chunk]`` counts moved nodes.

The blocks of one colour (``colour_ptr``) share no cell, so they run in parallel; the
nodes of a block (``nodes[block_ptr[b]:block_ptr[b+1]]``) are updated one after
another, in index order. ``scratch`` has shape ``(n_chunks, N_TERMS,
max_patch_points)`` (:func:`terms.term_buffers`): each colour is split into
``n_chunks`` contiguous runs of blocks. In a variant with sliding nodes, nodes whose
``con.kind`` is not ``UNCONSTRAINED`` slide on their constraint. Every node's terms
are gathered here, in the ``prange`` body, whose arrays numba marks as not aliasing
each other where its alias analysis finds no aliases (a separately compiled function
gathered them about half as fast); a free node's Newton step follows in line, a
sliding node's in the sliding step (:mod:`localsmooth.solve.sliding`). A node in
``HEX_LANES`` hexahedra of the corner rule has its terms computed by the vector path
(:func:`terms.node_terms_hex8`) into its own block of the same buffer."""

_KERNELS: dict = {}


def sweep_kernel(fam: int, slide: bool, parallel: bool = True):
    """The compiled sweep variant (made on first use; compiled at its first call)."""
    key = (int(fam), bool(slide), bool(parallel))
    k = _KERNELS.get(key)
    if k is None:
        k = _KERNELS[key] = _sweep_kernel(*key)
    return k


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
