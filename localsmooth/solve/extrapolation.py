"""Extrapolation of a multilevel cycle along its own displacement (docs/design.md section 7).

A cycle moves smooth distortions by a steady fraction of what is left, so its own
displacement is a good direction to go further along. With ``D`` the displacement of
the free nodes over the cycle (sliding and fixed nodes keep their place), the
iteration ends at ``x + s D`` for the factor ``s`` among ``1`` and the minimiser of the
parabola through ``I_h`` at ``s = -1, 0, 1`` (at most :data:`MAX_EXTRAPOLATION`; ``1/2``
where ``s = 1`` is refused) with the lowest ``I_h``, provided every quadrature point's
``det S`` stays positive there, ``Q_min`` stays at least the lower of its values before
and after the cycle, and ``I_h`` decreases; otherwise at ``x`` (:func:`extrapolate`).
Applied in the smooth phase only, from the second cycle after untangling on.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..cells import TABLES
from ..metric.evaluate import monitor_cells

#: extrapolate each multilevel cycle of the smooth phase, and the largest factor tried
CYCLE_EXTRAPOLATION = True
MAX_EXTRAPOLATION = 4.0


def extrapolation_factor(e_prev: float, e0: float, e1: float, s_max: float = MAX_EXTRAPOLATION) -> float | None:
    """The minimiser of the parabola through ``(-1, e_prev)``, ``(0, e0)``, ``(1, e1)``,
    capped at ``s_max``; ``None`` where the parabola does not open upwards or its
    minimiser is not positive (or a value is not finite)."""
    if not (np.isfinite(e_prev) and np.isfinite(e0) and np.isfinite(e1)):
        return None
    slope = 0.5 * (e1 - e_prev)
    curv = 0.5 * (e1 + e_prev) - e0
    if curv <= 0.0:
        return None
    s = -slope / (2.0 * curv)
    return min(float(s_max), s) if s > 0.0 else None


def extrapolate(energy: Callable[[float], float], e_prev: float, e0: float) -> float:
    """The extrapolation factor ``s`` of a cycle from the energies along ``x + s D``:
    ``e_prev`` at ``s = -1`` (the cycle's start), ``e0`` at ``s = 0`` (its end) and
    ``energy(s)`` (``inf`` for a trial that is refused). Tries ``s = 1``, then the
    parabola's minimiser (:func:`extrapolation_factor`; ``s = 1/2`` if ``s = 1`` was
    refused) and returns the factor of the lowest energy below ``e0``, or 0."""
    best_s, best_e = 0.0, e0
    e1 = energy(1.0)
    if e1 < best_e:
        best_s, best_e = 1.0, e1
    s = extrapolation_factor(e_prev, e0, e1) if np.isfinite(e1) else 0.5
    if s is not None and abs(s - 1.0) > 1e-3:
        es = energy(s)
        if es < best_e:
            best_s = s
    return best_s


def extrapolate_cycle(x, x_start, trial, unconstrained, e_prev, q_prev, topo, dim, cp, monitor, spare,
                      fam=None) -> float:
    """Extrapolate the cycle that took ``x_start`` (energy ``e_prev``, ``Q_min``
    ``q_prev``) to ``x`` (``monitor`` holds its monitor) by :func:`extrapolate`;
    ``x`` and ``monitor`` become those of the factor taken. Returns it (0: ``x`` kept).
    ``x_start`` is overwritten (it holds the displacement); ``trial`` and ``spare`` are
    scratch of the shapes of ``x`` and ``monitor``; ``fam``: the cell family (the scan
    kernel), if known."""
    d = x_start
    np.subtract(x, x_start, out=d)
    d[~unconstrained] = 0.0
    floor = min(float(monitor[:, 0].min()), q_prev)
    tried = {}

    def energy(s):
        np.multiply(d, s, out=trial)
        np.add(trial, x, out=trial)
        monitor_cells(trial, topo.conn, topo.ctype, TABLES, dim, cp, 0.0, spare, fam)
        if spare[:, 3].sum() or spare[:, 0].min() < floor:
            return np.inf
        tried[s] = spare.copy()
        return float(spare[:, 4].sum())

    s = extrapolate(energy, e_prev, float(monitor[:, 4].sum()))
    if s > 0.0:  # the trial's sum again, on the free nodes only (the others stay bit-identical)
        monitor[:] = tried[s]
        np.multiply(d, s, out=trial)
        np.add(x, trial, out=x, where=unconstrained[:, None])
    return s
