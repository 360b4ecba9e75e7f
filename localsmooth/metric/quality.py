"""The quality report of a mesh state: per-cell values and the mesh's statistics.

Statistics are taken over the cells' worst quadrature points, so ``Q_min`` equals the
paper's eq. (17), the minimum over all quadrature points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._jit import njit, njit_leaf
from ..cells import TABLES
from .evaluate import CellValues

PERCENTILES = (1, 5, 25, 50)

#: arrays of at least this many values take their percentiles from :func:`order_statistics`
#: (``np.percentile``'s partition below: compiling the selection is not worth it there)
SELECT_MIN_VALUES = 100_000

#: bins of the histogram of :func:`order_statistics`
SELECT_BINS = 4096


@njit
def _histogram(a, bins):
    """``(lo, hi, scale, count)``: the extremes of ``a`` and, if their distance is
    positive and finite, ``scale`` (bins per unit) and ``count[b]`` the number of values
    in the bins before ``b`` of ``bins`` equal bins between them (:func:`_bin_of`;
    ``count`` has ``bins + 1`` entries)."""
    n = a.size
    lo = a[0]
    hi = a[0]
    for i in range(n):
        v = a[i]
        lo = min(lo, v)
        hi = max(hi, v)
    count = np.zeros(bins + 1, np.int64)
    width = hi - lo
    if not (width > 0.0 and width < np.inf):
        return lo, hi, 0.0, count
    scale = bins / width
    for i in range(n):
        count[_bin_of(a[i], lo, scale, bins) + 1] += 1
    for b in range(bins):
        count[b + 1] += count[b]
    return lo, hi, scale, count


@njit_leaf
def _bin_of(v, lo, scale, bins):
    return min(bins - 1, int((v - lo) * scale))


@njit
def _collect(a, lo, scale, bins, fill, n_vals):
    """The values of the bins ``b`` with ``fill[b] >= 0``, each bin's from ``fill[b]`` on
    in the order of ``a`` (``fill`` is advanced past them); ``lo``, ``scale`` of
    :func:`_histogram`."""
    vals = np.empty(n_vals)
    for i in range(a.size):
        b = _bin_of(a[i], lo, scale, bins)
        if fill[b] >= 0:
            vals[fill[b]] = a[i]
            fill[b] += 1
    return vals


def order_statistics(a, ranks, bins):
    """``sort(a)[ranks]`` (``ranks`` ascending) of an array without NaN, exactly: a
    histogram of ``a`` over ``bins`` equal bins between its extremes (the bin of a value
    is monotone in the value), then a sort of the values of the bins that hold the
    ranks only. Returns ``(values, True)``, or ``(undefined, False)`` if the extremes
    are equal or their distance is not finite (the caller falls back to a sort). The
    two passes over ``a`` are compiled; the few values of the bins that hold the ranks
    are sorted by NumPy."""
    ranks = np.asarray(ranks, dtype=np.int64)
    lo, hi, scale, count = _histogram(a, int(bins))
    width = hi - lo
    if not (width > 0.0 and width < np.inf):
        return np.empty(ranks.size), False
    rank_bin = np.searchsorted(count, ranks, side="right") - 1
    held = np.unique(rank_bin)
    sizes = count[held + 1] - count[held]
    start = np.zeros(held.size + 1, np.int64)
    np.cumsum(sizes, out=start[1:])
    fill = np.full(int(bins), -1, np.int64)
    fill[held] = start[:-1]
    vals = _collect(a, lo, scale, int(bins), fill, int(start[-1]))
    for k in range(held.size):
        vals[start[k]:start[k + 1]].sort()
    offset = np.full(int(bins), -1, np.int64)
    offset[held] = start[:-1]
    return vals[offset[rank_bin] + ranks - count[rank_bin]], True


def percentiles(a, ps=PERCENTILES) -> dict:
    """``{p: np.percentile(a, p)}`` for the percentiles ``ps`` (method 'linear'), to the
    bit: arrays of at least :data:`SELECT_MIN_VALUES` values without NaN take the two
    order statistics of each from :func:`order_statistics` and interpolate them as
    NumPy does; others call ``np.percentile``."""
    a = np.ascontiguousarray(a, dtype=float)
    n = a.size
    if n >= SELECT_MIN_VALUES and not np.isnan(a).any():
        q = np.true_divide(np.asarray(ps), 100)
        virtual = (n - 1) * q
        prev = np.floor(virtual)
        nxt = prev + 1
        prev_i = np.clip(prev, 0, n - 1).astype(np.int64)
        next_i = np.clip(nxt, 0, n - 1).astype(np.int64)
        ranks = np.unique(np.concatenate([prev_i, next_i]))
        stats, ok = order_statistics(a, ranks, SELECT_BINS)
        if ok:
            lo_v = stats[np.searchsorted(ranks, prev_i)]
            hi_v = stats[np.searchsorted(ranks, next_i)]
            t = virtual - prev
            diff = hi_v - lo_v
            res = np.where(t >= 0.5, hi_v - diff * (1 - t), lo_v + diff * t)
            return {p: float(v) for p, v in zip(ps, res)}
    return {p: float(v) for p, v in zip(ps, np.percentile(a, list(ps)))}


@dataclass(frozen=True, eq=False)
class QualityReport:
    """Quality of one mesh state.

    Statistics are over cells (each cell's worst quadrature point). ``cell_*``
    arrays follow the model's cell order (the smoothed blocks of the input,
    concatenated in their order), not the smoother's internal locality order.
    """

    theta: float | None  # None when theta varies per cell
    n_cells: int
    n_quadrature_points: int
    q_theta_min: float
    q_theta_mean: float
    q_theta_percentiles: dict
    q0_min: float
    q0_mean: float
    q0_percentiles: dict
    det_min: float
    n_inverted_points: int
    n_inverted_cells: int
    energy: float
    cell_q_theta: np.ndarray
    cell_q0: np.ndarray
    cell_det_min: np.ndarray
    cell_inverted: np.ndarray
    node_classes: dict | None = None  # number of nodes of each constraint class

    @classmethod
    def from_values(cls, vals: CellValues, ctype, theta, node_classes=None,
                    n_quadrature_points: int | None = None) -> "QualityReport":
        """The report of the per-cell values ``vals`` of cells of types ``ctype``
        (``n_quadrature_points``: their number of quadrature points, if known)."""
        qt, q0 = vals.q_theta, vals.q_0
        pct = percentiles
        if n_quadrature_points is None:
            n_quadrature_points = int(np.bincount(ctype, minlength=TABLES.n_q.size) @ TABLES.n_q)
        return cls(
            theta=theta,
            n_cells=int(qt.size),
            n_quadrature_points=int(n_quadrature_points),
            q_theta_min=float(qt.min()),
            q_theta_mean=float(qt.mean()),
            q_theta_percentiles=pct(qt),
            q0_min=float(q0.min()),
            q0_mean=float(q0.mean()),
            q0_percentiles=pct(q0),
            det_min=float(vals.det_min.min()),
            n_inverted_points=int(vals.n_inverted.sum()),
            n_inverted_cells=int(np.count_nonzero(vals.n_inverted)),
            energy=float(vals.energy.sum()),
            cell_q_theta=qt,
            cell_q0=q0,
            cell_det_min=vals.det_min,
            cell_inverted=vals.n_inverted,
            node_classes=node_classes,
        )

    def rows(self) -> list[tuple[str, str]]:
        """``(label, value)`` rows of the summary table."""
        th = "per cell" if self.theta is None else f"{self.theta:g}"
        rows = [
            ("cells", f"{self.n_cells}"),
            ("quadrature points", f"{self.n_quadrature_points}"),
            (f"Q_theta min (theta={th})", f"{self.q_theta_min:.6f}"),
            ("Q_theta mean", f"{self.q_theta_mean:.6f}"),
        ]
        rows += [(f"Q_theta p{p}", f"{v:.6f}") for p, v in self.q_theta_percentiles.items()]
        rows += [("Q_0 min", f"{self.q0_min:.6f}"), ("Q_0 mean", f"{self.q0_mean:.6f}")]
        rows += [(f"Q_0 p{p}", f"{v:.6f}") for p, v in self.q0_percentiles.items()]
        rows += [
            ("min det S", f"{self.det_min:.6g}"),
            ("inverted points", f"{self.n_inverted_points}"),
            ("inverted cells", f"{self.n_inverted_cells}"),
            ("I_h", f"{self.energy:.10g}"),
        ]
        if self.node_classes:
            rows += [(f"nodes: {k}", f"{v}") for k, v in sorted(self.node_classes.items())]
        return rows

    def table(self, after: "QualityReport | None" = None) -> str:
        """The summary as text; with ``after``, a before/after table."""
        rows = self.rows()
        width = max(len(r[0]) for r in rows)
        if after is None:
            return "\n".join(f"{k:<{width}}  {v:>16}" for k, v in rows)
        rows2 = after.rows()
        head = f"{'':<{width}}  {'before':>16}  {'after':>16}"
        lines = [head] + [f"{k:<{width}}  {v:>16}  {w:>16}" for (k, v), (_, w) in zip(rows, rows2)]
        return "\n".join(lines)

    def as_dict(self) -> dict:
        """Scalar statistics as a plain dict."""
        out = {k: getattr(self, k) for k in (
            "theta", "n_cells", "n_quadrature_points", "q_theta_min", "q_theta_mean", "q0_min",
            "q0_mean", "det_min", "n_inverted_points", "n_inverted_cells", "energy")}
        out.update({f"q_theta_p{p}": v for p, v in self.q_theta_percentiles.items()})
        out.update({f"q0_p{p}": v for p, v in self.q0_percentiles.items()})
        return out
