"""Small meshes shared by the tests."""

from contextlib import contextmanager

import numpy as np

from localsmooth import _jit
from localsmooth import generate as g


@contextmanager
def parallel_kernels(on: bool = True):
    """Meshes of any size take the parallel variants of the sweep and the cells' scan
    (``on``), or the serial ones (``on=False``): the thread-count tests' meshes are
    smaller than :data:`localsmooth._jit.PARALLEL_MIN_CELLS`, which takes the serial."""
    before = _jit.PARALLEL_MIN_CELLS
    _jit.PARALLEL_MIN_CELLS = 0 if on else 2**62
    try:
        yield
    finally:
        _jit.PARALLEL_MIN_CELLS = before


def perturbed(kind: str, n: int = 8, amplitude: float = 0.2, seed: int = 0):
    """Perturbed structured 2D mesh: ``(points, cells, boundary mask)``.

    ``kind`` is 'tri', 'quad' or 'mixed' (lower half triangles, upper half quads).
    Free nodes move by up to ``amplitude`` times the spacing in each coordinate, which
    keeps every cell valid for ``amplitude < 0.25``: an edge vector changes by at
    most ``2 amplitude`` per coordinate, so a corner determinant stays above
    ``(1 - 2a)^2 - (2a)^2 = 1 - 4a`` (quads); the right triangles of a split square
    have the same corner.
    """
    if kind == "tri":
        p, c = g.rectangle_triangles(n, n)
        cells = {"triangle": c}
    elif kind == "quad":
        p, c = g.rectangle_quads(n, n)
        cells = {"quad": c}
    elif kind == "mixed":
        p, q = g.rectangle_quads(n, n)
        centre_y = p[q].mean(axis=1)[:, 1]
        low = q[centre_y < 0.5]
        tris = np.concatenate([low[:, [0, 1, 2]], low[:, [0, 2, 3]]])
        cells = {"triangle": tris, "quad": q[centre_y >= 0.5]}
    else:
        raise ValueError(kind)
    fixed = g.boundary_mask_rectangle(p)
    return g.perturb(p, amplitude / n, fixed, seed=seed), cells, fixed
