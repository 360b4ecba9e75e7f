"""Small structured meshes for examples, tests and benchmarks."""

from __future__ import annotations

import numpy as np


def grid_points(nx: int, ny: int, lx: float = 1.0, ly: float = 1.0) -> np.ndarray:
    """``(nx+1)*(ny+1)`` points of a regular grid on ``[0, lx] x [0, ly]``, x fastest."""
    x = np.linspace(0.0, lx, nx + 1)
    y = np.linspace(0.0, ly, ny + 1)
    X, Y = np.meshgrid(x, y)
    return np.column_stack([X.ravel(), Y.ravel()])


def _grid_quads(nx, ny):
    i, j = np.meshgrid(np.arange(nx), np.arange(ny))
    n0 = (j * (nx + 1) + i).ravel()
    return np.column_stack([n0, n0 + 1, n0 + nx + 2, n0 + nx + 1])


def rectangle_quads(nx: int, ny: int, lx: float = 1.0, ly: float = 1.0):
    """Structured quadrilateral mesh: ``(points, quads)``, counter-clockwise cells."""
    return grid_points(nx, ny, lx, ly), _grid_quads(nx, ny)


def rectangle_triangles(nx: int, ny: int, lx: float = 1.0, ly: float = 1.0, pattern: str = "alternate"):
    """Structured triangle mesh: each grid square split in two.

    ``pattern='alternate'`` flips the diagonal in a checkerboard (valence 4 and 8),
    ``'right'`` uses the same diagonal everywhere (valence 6).
    """
    q = _grid_quads(nx, ny)
    if pattern == "right":
        flip = np.zeros(len(q), bool)
    elif pattern == "alternate":
        i, j = np.meshgrid(np.arange(nx), np.arange(ny))
        flip = ((i + j) % 2 == 1).ravel()
    else:
        raise ValueError(f"unknown pattern {pattern!r}")
    a = np.where(flip[:, None], q[:, [0, 1, 3]], q[:, [0, 1, 2]])
    b = np.where(flip[:, None], q[:, [1, 2, 3]], q[:, [0, 2, 3]])
    return grid_points(nx, ny, lx, ly), np.concatenate([a, b])


def equilateral_triangles(nx: int, ny: int):
    """Mesh of equilateral triangles with unit edges (rows shifted by half an edge)."""
    rows = []
    for j in range(ny + 1):
        x = np.arange(nx + 1) + 0.5 * (j % 2)
        rows.append(np.column_stack([x, np.full(nx + 1, j * np.sqrt(3) / 2)]))
    pts = np.concatenate(rows)
    tris = []
    for j in range(ny):
        for i in range(nx):
            a = j * (nx + 1) + i
            b, c, d = a + 1, a + nx + 1, a + nx + 2
            if j % 2 == 0:
                tris += [[a, b, c], [b, d, c]]
            else:
                tris += [[a, b, d], [a, d, c]]
    return pts, np.array(tris)


def boundary_mask_rectangle(points: np.ndarray, tol: float = 1e-12) -> np.ndarray:
    """Nodes on the bounding box of ``points``."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    return np.any((np.abs(points - lo) < tol) | (np.abs(points - hi) < tol), axis=1)


def perturb(points: np.ndarray, amplitude: float, fixed: np.ndarray | None = None, seed: int = 0) -> np.ndarray:
    """Copy of ``points`` with free nodes moved uniformly in ``[-amplitude, amplitude]^dim``."""
    rng = np.random.default_rng(seed)
    out = np.array(points, dtype=float, copy=True)
    d = rng.uniform(-amplitude, amplitude, out.shape)
    if fixed is not None:
        d[fixed] = 0.0
    return out + d
