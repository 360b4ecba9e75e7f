"""Numba settings used by every kernel of the package, in one place.

``fastmath`` is enabled without ``nnan``/``ninf`` so that the barrier tests on
``det S`` and the infinities used for rejected trial points keep their meaning.
All kernels are cached on disk (``cache=True``), so only the first import on a
machine pays for compilation.
"""

from __future__ import annotations

import numba

FASTMATH = {"nsz", "arcp", "contract", "afn"}

#: meshes (or a process's piece of one) of fewer cells run the serial variants of the
#: kernels that have two, the sweep and the scan of the cells: the same loops, their
#: chunks one after another, which numba compiles in well under half the time (its
#: parallel transforms and the threads' function are most of a parallel kernel's), and
#: which give the same bits, the chunks being independent; below this size a sweep takes
#: about a millisecond on one thread
PARALLEL_MIN_CELLS = 10_000


def runs_parallel(n_cells: int) -> bool:
    """Whether a mesh of ``n_cells`` cells takes the parallel variant of a kernel."""
    return n_cells >= PARALLEL_MIN_CELLS


#: decorator for serial kernels
njit = numba.njit(cache=True, fastmath=FASTMATH, nogil=True, error_model="numpy")

#: the parallel transforms the kernels use: explicit ``prange`` loops only. The others
#: (array expressions, reductions, loop fusion) find nothing to do in our kernels but
#: cost compile time, the fusion pass's copy propagation above all
PARALLEL = {"prange": True, "fusion": False, "comprehension": False, "reduction": False, "inplace_binop": False,
            "setitem": False, "numpy": False, "stencil": False}


def njit_parallel(fn):
    """Decorator for kernels whose outer loop is a ``numba.prange``."""
    return numba.njit(cache=True, fastmath=FASTMATH, nogil=True, error_model="numpy", parallel=PARALLEL)(fn)


def njit_parallel_exact(fn):
    """:func:`njit_parallel` without ``fastmath``: for kernels whose arithmetic must
    round as NumPy's does (a division stays a division)."""
    return numba.njit(cache=True, nogil=True, error_model="numpy", parallel=PARALLEL)(fn)


#: decorator for the helpers that choose a path by a constant of the calling kernel (the
#: dimension, the cell family, the functional form): inlined at the Numba IR level, so
#: that the constant reaches them and the paths it rules out are left out before typing
#: (no reference counting happens per call either). Every call site copies the helper's
#: IR, so these stay small: the work is in the leaves (:data:`njit_leaf`).
njit_inline = numba.njit(cache=True, fastmath=FASTMATH, nogil=True, error_model="numpy", inline="always")

#: decorator for the leaves of the hot loops (the metric's value and derivatives at a
#: point, Jacobians, small solves, projections): compiled once, as functions of their
#: own, and inlined by LLVM (``alwaysinline``) into every kernel that calls them, which
#: then runs the same code as with IR inlining but compiles far faster: numba types and
#: lowers a leaf once, not once per call site and kernel variant
njit_leaf = numba.njit(cache=True, fastmath=FASTMATH, nogil=True, error_model="numpy", forceinline=True)


#: decorator for sums over the points of a patch (``solve.terms.patch_derivs_3d``):
#: compiled with reassociation too, so that the compiler may sum several points at once
#: (vector instructions), and inlined by LLVM into every caller like the leaves. Inlined,
#: not called: a called function of its own would exist twice in a process, its own
#: compiled body and the copy linked into (and optimised again with) each caller, which
#: reassociation lets round differently; which one a call reaches would then depend on
#: what the process compiled or loaded from the cache first. Inlined, each caller's sum
#: is fixed by that caller's compiled code, the same on every call and in every process,
#: so results do not depend on threads, nor on the cache
njit_reduce = numba.njit(cache=True, fastmath=FASTMATH | {"reassoc"}, nogil=True, error_model="numpy",
                         forceinline=True)
