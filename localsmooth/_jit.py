"""Numba settings used by every kernel of the package, in one place.

``fastmath`` is enabled without ``nnan``/``ninf`` so that the barrier tests on
``det S`` and the infinities used for rejected trial points keep their meaning.
All kernels are cached on disk (``cache=True``), so only the first import on a
machine pays for compilation.
"""

from __future__ import annotations

import numba

FASTMATH = {"nsz", "arcp", "contract", "afn"}

#: decorator for serial kernels
njit = numba.njit(cache=True, fastmath=FASTMATH, nogil=True, error_model="numpy")

def njit_parallel(fn):
    """Decorator for kernels whose outer loop is a ``numba.prange``."""
    return numba.njit(cache=True, fastmath=FASTMATH, nogil=True, error_model="numpy", parallel=True)(fn)


#: decorator for helpers that take arrays and are called in hot loops: inlined at
#: the Numba IR level, so that no reference counting happens per call
njit_inline = numba.njit(cache=True, fastmath=FASTMATH, nogil=True, error_model="numpy", inline="always")


#: decorator for sums over the points of a patch (``solve.terms.patch_derivs_3d``): called, not
#: inlined, and compiled with reassociation too, so that the compiler may sum several
#: points at once (vector instructions); the order of the sum is then fixed by the
#: compiled code, the same on every call, so results still do not depend on threads
njit_reduce = numba.njit(cache=True, fastmath=FASTMATH | {"reassoc"}, nogil=True, error_model="numpy")
