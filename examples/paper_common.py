"""Shared helpers of the ``paper_*.py`` examples (the Branets-Carey figures).

Each example exposes ``compute(...)`` (numbers only; the tests call it with small
meshes) and ``main(out_dir)`` (full-size meshes, VTU files under ``out_dir`` and the
PNG under ``docs/paper/``). The examples import the ``localsmooth`` of the checkout
they sit in.
"""

from __future__ import annotations

import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

DOCS = os.path.join(ROOT, "docs", "paper")
OUT = "paper-output"


def signed_areas(points, cells) -> np.ndarray:
    """Signed area of triangles (3 columns) or quads (4 columns, from the diagonals)."""
    x = np.asarray(points, float)[:, :2]
    c = np.asarray(cells)
    if c.shape[1] == 3:
        a, b = x[c[:, 1]] - x[c[:, 0]], x[c[:, 2]] - x[c[:, 0]]
    else:
        a, b = x[c[:, 2]] - x[c[:, 0]], x[c[:, 3]] - x[c[:, 1]]
    return 0.5 * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])


def log_spread(values) -> float:
    """Standard deviation of ``log(values / mean)``: 0 for equal cells."""
    v = np.asarray(values, float)
    return float(np.std(np.log(v / v.mean())))


def write_vtu(out_dir, name, points, cell_type, cells, **cell_data):
    """Write one cell block with per-cell data as ``out_dir/name.vtu``."""
    import meshio

    os.makedirs(out_dir, exist_ok=True)
    pts = np.asarray(points, float)
    if pts.shape[1] == 2:
        pts = np.column_stack([pts, np.zeros(len(pts))])
    data = {k: [np.asarray(v, float)] for k, v in cell_data.items()}
    path = os.path.join(out_dir, f"{name}.vtu")
    meshio.write(path, meshio.Mesh(pts, [(cell_type, np.asarray(cells))], cell_data=data))
    return path


def figure(*args, **kwargs):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(*args, **kwargs)


def save(fig, name, dpi=70):
    """Save ``docs/paper/name.png`` and close the figure."""
    import matplotlib.pyplot as plt

    os.makedirs(DOCS, exist_ok=True)
    path = os.path.join(DOCS, f"{name}.png")
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def out_dir_from_argv(default=OUT):
    return sys.argv[1] if len(sys.argv) > 1 else default
