"""Plots: the user's matplotlib backend is never changed; files are still written."""

import importlib.util

import matplotlib
import matplotlib.pyplot as plt
import meshio
import numpy as np
import pytest

import localsmooth as ls
from localsmooth import plot

from meshes import perturbed

INLINE = "module://matplotlib_inline.backend_inline"


@pytest.fixture(params=["template", INLINE])
def backend(request):
    """A backend other than the file backends (Agg, PDF, ...): matplotlib's template
    backend, and the Jupyter inline backend where it is installed."""
    name = request.param
    if name == INLINE and importlib.util.find_spec("matplotlib_inline") is None:
        pytest.skip("matplotlib_inline is not installed")
    old = matplotlib.get_backend()
    plt.close("all")
    matplotlib.use(name)
    yield name
    plt.close("all")
    matplotlib.use(old)


@pytest.fixture(scope="module")
def result():
    pts, cells, _ = perturbed("mixed", 6, 0.24, 3)
    mesh = meshio.Mesh(np.column_stack([pts, np.zeros(len(pts))]), list(cells.items()))
    return ls.smooth(mesh, max_iterations=4, tol=0)


def test_before_after_to_a_file_keeps_the_backend(backend, result, tmp_path):
    path = tmp_path / "ba.png"
    fig = plot.before_after(result, path, title="t")
    assert matplotlib.get_backend() == backend
    assert path.stat().st_size > 10_000 and path.read_bytes()[:4] == b"\x89PNG"
    # the figure was drawn outside pyplot: nothing is left open in the user's session
    assert plt.get_fignums() == []
    assert len(fig.axes) >= 4 and fig.axes[0].get_title().startswith("before: Q_min")


def test_interactive_figures_use_the_backend_in_use(backend, result):
    fig = plot.before_after(result)
    assert matplotlib.get_backend() == backend
    assert plt.get_fignums() == [fig.number]
    ax = plot.plot_histogram([result.before, result.after], ["before", "after"])
    ax2 = plot.plot_history(result.history)
    axes = plot.plot_minima(result.history)
    ax3 = plot.plot_mesh(result.model, values=result.after.cell_q_theta)
    assert matplotlib.get_backend() == backend
    figs = [fig, ax.figure, ax2.figure, axes[0].figure, ax3.figure]
    assert plt.get_fignums() == [f.number for f in figs]
    assert len({id(f) for f in figs}) == 5


def test_figures_count_iterations(tmp_path):
    """A multilevel iteration runs several fine sweeps: the figures count iterations."""
    pts, cells, _ = perturbed("tri", 12, 0.2, 1)
    res = ls.smooth(pts, cells, levels=30, cycle="full", max_iterations=2, tol=0)
    assert res.sweeps > res.iterations == 2
    fig = plot.before_after(res, tmp_path / "f.png")
    assert fig.axes[1].get_title().startswith("after 2 iterations:") or any(
        a.get_title().startswith("after 2 iterations:") for a in fig.axes)
    ax = plot.plot_history(res.history)
    assert ax.get_xlabel() == "iteration"
    np.testing.assert_array_equal(ax.lines[0].get_xdata(), [0, 1, 2])
