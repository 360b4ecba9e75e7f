"""The untangle phase's penalty schedule and its record of the best iterate
(paper section 5, docs/design.md section 4).

While a mesh is folded, ``det S`` is replaced by ``chi_eps(det S) = (d + sqrt(d^2 +
eps^2)) / 2`` wherever it divides (:func:`localsmooth.metric.local.chi`). Before every
iteration the penalty follows the most negative determinant, relative to each cell's
own target size, down to a small fraction of it (:func:`penalty`); cell ``c`` uses
``s_c * eps`` with ``s_c = v_c / v_mean``. A single global ``eps`` would be far larger
than the cells of a thin boundary layer under ``target='initial'``, and the penalised
size term would then reward folding them.
"""

from __future__ import annotations

import numpy as np

#: the penalty never falls below this fraction of the mean target size
EPS_FLOOR = 1e-3
#: the penalty's multiple of the most negative relative determinant
EPS_NEGATIVE = 1.0
#: iterations without progress (fewer inverted points or a larger min det S) before the
#: untangle phase gives up
UNTANGLE_PATIENCE = 25


def penalty(det_min: float, v_mean: float) -> float:
    """``eps = max(EPS_FLOOR v_mean, EPS_NEGATIVE max(0, -det_min))`` for the next
    untangle iteration, ``det_min`` the minimum over cells of ``min det S / s_c``."""
    return max(EPS_FLOOR * v_mean, EPS_NEGATIVE * max(0.0, -float(det_min)))


class BestIterate:
    """The best state of the untangle phase (fewest inverted points, then the largest
    min ``det S``), and whether the phase still makes progress: the phase stops after
    :data:`UNTANGLE_PATIENCE` iterations in which neither the fewest inverted points nor
    the largest min ``det S`` seen so far has improved (each counted separately)."""

    def __init__(self, x: np.ndarray, n_inverted: int, det_min: float):
        self.x = x.copy()
        self.key = (n_inverted, -det_min)
        self._n, self._d = n_inverted, det_min
        self.since = 0

    def update(self, x: np.ndarray, n_inverted: int, det_min: float) -> None:
        key = (n_inverted, -det_min)
        if key < self.key:
            self.key = key
            self.x[:] = x
        if n_inverted < self._n or det_min > self._d:
            self.since = 0
        else:
            self.since += 1
        self._n, self._d = min(self._n, n_inverted), max(self._d, det_min)

    @property
    def stalled(self) -> bool:
        return self.since >= UNTANGLE_PATIENCE

    @property
    def n_inverted(self) -> int:
        return self.key[0]
