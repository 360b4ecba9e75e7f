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
njit = numba.njit(cache=True, fastmath=FASTMATH, nogil=True)

def njit_parallel(fn):
    """Decorator for kernels whose outer loop is a ``numba.prange``."""
    return numba.njit(cache=True, fastmath=FASTMATH, nogil=True, parallel=True)(fn)
