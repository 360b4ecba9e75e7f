"""Plots (matplotlib, imported lazily): mesh coloured by quality, histograms, history.

Every function takes an optional ``ax`` and returns the axes it drew on. The
matplotlib backend is never changed: figures made here without an ``ax`` are pyplot
figures of the backend in use (inline in Jupyter, a window in an interactive
session), and figures that are only written to a file (``before_after(result,
path)``, the command line's ``--plot``) are :class:`matplotlib.figure.Figure`
objects with their own canvas, outside pyplot.
"""

from __future__ import annotations

import numpy as np


def _plt():
    import matplotlib.pyplot as plt

    return plt


def file_figure(**kwargs):
    """A figure for writing to a file: not registered with pyplot, so it needs no
    backend, leaves the one in use alone and is freed with its last reference."""
    from matplotlib.figure import Figure

    return Figure(**kwargs)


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

    from .cells import TABLES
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
    (relative to its first finite value) against iterations, from a result's history."""
    ax = _ax(ax)
    k = np.array([r.iteration for r in history])
    ax.plot(k, [r.q_min for r in history], "o-", ms=3, label="Q_min")
    ax.plot(k, [r.q0_min for r in history], "s--", ms=3, label="Q_0 min")
    det = np.array([r.det_min for r in history])
    ax.plot(k, det / np.abs(det).max(), "^:", ms=3, label="J_min / max |J_min|")
    ax.set_xlabel("iteration")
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
    the quality histograms and the history; saved to ``path`` if given.

    With ``path`` the figure is made outside pyplot (see :func:`file_figure`);
    without it, it is a pyplot figure of the backend in use."""
    model = result.model
    fig = file_figure(figsize=(12, 10)) if path is not None else _plt().figure(figsize=(12, 10))
    axes = fig.subplots(2, 2)
    plot_mesh(model, np.asarray(result.input_points)[:, : model.dim], result.before.cell_q_theta, ax=axes[0, 0])
    axes[0, 0].set_title(f"before: Q_min {result.before.q_theta_min:.3f}")
    plot_mesh(model, np.asarray(result.points)[:, : model.dim], result.after.cell_q_theta, ax=axes[0, 1])
    axes[0, 1].set_title(f"after {result.iterations} iterations: Q_min {result.after.q_theta_min:.3f}")
    plot_histogram([result.before, result.after], ["before", "after"], ax=axes[1, 0])
    plot_history(result.history, ax=axes[1, 1])
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    if path is not None:  # whole or not at all: written aside, then renamed into place
        from ._files import replacing

        with replacing(path) as tmp:
            fig.savefig(tmp, dpi=110)
    return fig


def vertex_quality_map(vertices, moving: int, xs, ys, *, theta: float = 0.0, target: float = 1.0,
                       cell_type: str | None = None) -> np.ndarray:
    """Quality of one cell as a function of the position of one of its vertices.

    ``vertices`` are the cell's vertices ``(k, 2)`` in meshio order (3: triangle, 4:
    quad); vertex ``moving`` is placed at every point of the grid ``xs x ys``. Returns
    an array ``(len(ys), len(xs))`` of the cell's quality under the library's metric:
    ``Q_theta`` of the worst quadrature point (for a quad the lower bound of Lemma 1,
    the minimum over its four corner matrices), with target size ``target`` (``v``),
    0 where the cell is degenerate or inverted. Not plotted; see
    :func:`plot_vertex_quality`.
    """
    from .cells import MESHIO_TYPES, TABLES
    from .metric.evaluate import evaluate

    verts = np.asarray(vertices, dtype=float)
    if verts.ndim != 2 or verts.shape[1] != 2 or verts.shape[0] not in (3, 4):
        raise ValueError("vertices must be an array (3, 2) or (4, 2)")
    if cell_type is None:
        cell_type = "triangle" if verts.shape[0] == 3 else "quad"
    code = MESHIO_TYPES[cell_type]
    if TABLES.n_verts[code] != verts.shape[0]:
        raise ValueError(f"a {cell_type} has {TABLES.n_verts[code]} vertices, got {verts.shape[0]}")
    if not 0 <= moving < verts.shape[0]:
        raise ValueError(f"moving must be a vertex index in [0, {verts.shape[0]})")
    if not 0.0 <= theta < 1.0 or not target > 0:
        raise ValueError("theta must lie in [0, 1) and target be positive")
    X, Y = np.meshgrid(np.asarray(xs, float), np.asarray(ys, float))
    grid = np.column_stack([X.ravel(), Y.ravel()])
    k = verts.shape[0]
    others = [i for i in range(k) if i != moving]
    # fixed vertices first, then one copy of the moving vertex per grid point
    pts = np.ascontiguousarray(np.vstack([verts[others], grid]))
    conn = np.empty((grid.shape[0], k), np.int64)
    for col, i in enumerate(others):
        conn[:, i] = col
    conn[:, moving] = len(others) + np.arange(grid.shape[0])
    m = conn.shape[0]
    vals = evaluate(pts, conn, np.full(m, code, np.int64), 2, np.full(m, float(theta)), np.full(m, float(target)))
    return vals.q_theta.reshape(X.shape)


def plot_vertex_quality(vertices, moving: int, xs, ys, *, theta: float = 0.0, target: float = 1.0,
                        levels=(0.2, 0.4, 0.6, 0.8, 0.9, 0.95), ax=None, filled: bool = True,
                        cmap="viridis", colorbar: bool = True):
    """Level sets of a cell's quality as a function of one vertex's position (the
    paper's Figs. 1 and 3): contours of :func:`vertex_quality_map`, with the fixed
    vertices marked."""
    ax = _ax(ax)
    Q = vertex_quality_map(vertices, moving, xs, ys, theta=theta, target=target)
    X, Y = np.meshgrid(xs, ys)
    if filled:
        cf = ax.contourf(X, Y, Q, levels=[0.0, *levels, 1.0], cmap=cmap, vmin=0.0, vmax=1.0)
        if colorbar:
            ax.figure.colorbar(cf, ax=ax, label="Q_theta", shrink=0.8)
    cs = ax.contour(X, Y, Q, levels=list(levels), colors="k", linewidths=0.6)
    ax.clabel(cs, fmt="%.2g", fontsize=7)
    verts = np.asarray(vertices, float)
    fixed = np.delete(verts, moving, axis=0)
    ax.plot(fixed[:, 0], fixed[:, 1], "ro", ms=4)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    return ax


def plot_minima(histories, labels=None, *, targets=1.0, axes=None, marker="o"):
    """``Q_min`` and ``J_min`` against iterations for one or several runs (the paper's
    Figs. 7 and 9), on two axes (made side by side if ``axes`` is None).

    ``J_min`` is the minimum ``det S`` over all quadrature points (``det_min`` of the
    history) divided by the run's target size ``v`` (``targets``: one number, or one
    per run), so 1 means the smallest cell has the target size. Returns the axes.
    """
    if axes is None:
        plt = _plt()
        _, axes = plt.subplots(1, 2, figsize=(10, 4))
    histories = list(histories)
    if histories and hasattr(histories[0], "q_min"):  # one history, not a list of them
        histories = [histories]
    labels = labels or [f"run {i}" for i in range(len(histories))]
    targets = np.broadcast_to(np.asarray(targets, float), (len(histories),))
    for h, lab, v in zip(histories, labels, targets):
        k = np.array([r.iteration for r in h])
        axes[0].plot(k, [r.q_min for r in h], marker + "-", ms=3, label=lab)
        axes[1].plot(k, np.array([r.det_min for r in h]) / v, marker + "-", ms=3, label=lab)
    axes[0].set_ylabel("Q_min")
    axes[1].set_ylabel("J_min = min det S / v")
    for ax in axes:
        ax.set_xlabel("iteration")
        ax.grid(alpha=0.3)
        ax.legend()
    return axes


def plot_cutaway(model, points=None, values=None, *, ax=None, centre=(0.0, 0.0, 0.0), octant=(1, 1, 1),
                 cmap="viridis", vmin=0.0, vmax=1.0, label="Q_theta", colorbar=True, elev=25.0, azim=35.0,
                 linewidth=0.2):
    """3D cutaway of a volume mesh (the paper's Fig. 12): the cells whose centroid lies
    in one octant around ``centre`` are removed (``octant`` gives the sign of each
    coordinate) and the boundary faces of the remaining cells are drawn, coloured by
    ``values`` (one per cell) of their cell; the faces of the layers of cells next to
    the three cut planes face the viewer."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from .topology.boundary import boundary_facets

    if model.dim != 3:
        raise ValueError("plot_cutaway needs a 3D mesh")
    if ax is None:
        plt = _plt()
        fig = plt.figure(figsize=(6, 6))
        ax = fig.add_subplot(projection="3d")
    x = model.points if points is None else np.asarray(points, float)[:, :3]
    conn = model.conn
    cent = np.array([x[c[c >= 0]].mean(axis=0) for c in conn])
    sign = np.asarray(octant, float)
    cut = np.all((cent - np.asarray(centre, float)) * sign > 0, axis=1)
    keep = np.flatnonzero(~cut)
    f, owner, _ = boundary_facets(conn[keep], model.ctype[keep])
    polys = [x[r[r >= 0]] for r in f]
    pc = Poly3DCollection(polys, edgecolor="k", linewidth=linewidth, cmap=cmap)
    if values is not None:
        pc.set_array(np.asarray(values, float)[keep][owner])
        pc.set_clim(vmin, vmax)
    else:
        pc.set_facecolor("0.85")
    ax.add_collection3d(pc)
    lo, hi = x.min(axis=0), x.max(axis=0)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(hi - lo)
    ax.view_init(elev=elev, azim=azim)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    if values is not None and colorbar:
        ax.figure.colorbar(pc, ax=ax, label=label, shrink=0.6)
    return ax
