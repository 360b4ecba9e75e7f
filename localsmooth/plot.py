"""Plots (matplotlib, imported lazily): mesh coloured by quality, histograms, history.

Every function takes an optional ``ax`` and returns the axes it drew on. Figures
are made with the non-interactive Agg backend when no backend is chosen yet.
"""

from __future__ import annotations

import numpy as np


def _plt():
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "pdf", "svg", "ps", "cairo"):
        try:
            matplotlib.use("Agg", force=False)
        except Exception:  # pragma: no cover - a GUI backend is already in use
            pass
    import matplotlib.pyplot as plt

    return plt


def _ax(ax):
    if ax is None:
        plt = _plt()
        _, ax = plt.subplots()
    return ax


def plot_mesh(model, points=None, values=None, *, ax=None, cmap="viridis", vmin=0.0, vmax=1.0,
              edgecolor="k", linewidth=0.3, colorbar=True, label="Q_theta"):
    """Draw a 2D mesh, cells coloured by ``values`` (one per internal cell).

    ``model`` is a :class:`~localsmooth.mesh.MeshModel` (for example ``Smoother.model``
    or ``SmoothResult.model``). 3D meshes are drawn as the projection of their
    boundary facets onto the x-y plane.
    """
    from matplotlib.collections import PolyCollection

    from .metric.cells import TABLES
    from .topology.boundary import boundary_facets

    ax = _ax(ax)
    x = model.points if points is None else np.asarray(points)[:, : model.dim]
    if model.dim == 2:
        polys = [x[c[: TABLES.n_verts[t]]] for c, t in zip(model.conn, model.ctype)]
        vals = values
    else:
        f, owner, _ = boundary_facets(model.conn, model.ctype)
        polys = [x[r[r >= 0]][:, :2] for r in f]
        vals = None if values is None else np.asarray(values)[owner]
    pc = PolyCollection(polys, edgecolor=edgecolor, linewidth=linewidth, cmap=cmap)
    if vals is not None:
        pc.set_array(np.asarray(vals, float))
        pc.set_clim(vmin, vmax)
    else:
        pc.set_facecolor("none")
    ax.add_collection(pc)
    ax.autoscale_view()
    ax.set_aspect("equal")
    if vals is not None and colorbar:
        ax.figure.colorbar(pc, ax=ax, label=label, shrink=0.8)
    return ax


def plot_histogram(reports, labels=None, *, ax=None, bins=40, which="q_theta"):
    """Histogram of per-cell quality for one or several :class:`QualityReport` objects."""
    ax = _ax(ax)
    if not isinstance(reports, (list, tuple)):
        reports = [reports]
    labels = labels or [f"mesh {i}" for i in range(len(reports))]
    for rep, lab in zip(reports, labels):
        vals = rep.cell_q_theta if which == "q_theta" else rep.cell_q0
        ax.hist(vals, bins=bins, range=(0, 1), alpha=0.55, label=f"{lab} (min {vals.min():.3f})")
    ax.set_xlabel("Q_theta" if which == "q_theta" else "Q_0")
    ax.set_ylabel("cells")
    ax.legend()
    return ax


def plot_history(history, *, ax=None, energy=True):
    """``Q_min``, ``Q_0`` min, ``J_min`` (min det S) and, on a second axis, ``I_h``
    (relative to its first finite value) against sweeps, from a result's history."""
    ax = _ax(ax)
    k = np.array([r.sweep for r in history])
    ax.plot(k, [r.q_min for r in history], "o-", ms=3, label="Q_min")
    ax.plot(k, [r.q0_min for r in history], "s--", ms=3, label="Q_0 min")
    det = np.array([r.det_min for r in history])
    ax.plot(k, det / np.abs(det).max(), "^:", ms=3, label="J_min / max |J_min|")
    ax.set_xlabel("sweep")
    ax.set_ylabel("quality, scaled J_min")
    lines, labels = ax.get_legend_handles_labels()
    if energy:
        e = np.array([r.energy for r in history], dtype=float)
        finite = np.isfinite(e)
        if finite.any():
            ax2 = ax.twinx()
            ax2.plot(k[finite], e[finite] / e[finite][0], "-", color="C4", label="I_h / I_h(first)")
            ax2.set_ylabel("I_h (relative)", color="C4")
            l2, lab2 = ax2.get_legend_handles_labels()
            lines, labels = lines + l2, labels + lab2
    ax.legend(lines, labels, loc="center right")
    return ax


def before_after(result, path=None, *, title=None):
    """Figure with the mesh before and after smoothing (coloured by cell quality),
    the quality histograms and the history; saved to ``path`` if given."""
    plt = _plt()
    model = result.model
    fig, axes = plt.subplots(2, 2, figsize=(12, 10))
    plot_mesh(model, np.asarray(result.input_points)[:, : model.dim], result.before.cell_q_theta, ax=axes[0, 0])
    axes[0, 0].set_title(f"before: Q_min {result.before.q_theta_min:.3f}")
    plot_mesh(model, np.asarray(result.points)[:, : model.dim], result.after.cell_q_theta, ax=axes[0, 1])
    axes[0, 1].set_title(f"after {result.sweeps} sweeps: Q_min {result.after.q_theta_min:.3f}")
    plot_histogram([result.before, result.after], ["before", "after"], ax=axes[1, 0])
    plot_history(result.history, ax=axes[1, 1])
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig
