"""A mesh generator's relaxation step: the same connectivity smoothed many times.

A toy generator moves the nodes of a triangle mesh with a time-dependent swirl
(as a moving-boundary or ALE code would) and relaxes the mesh after each step with
a reusable :class:`localsmooth.Smoother`, which keeps the adjacency, colouring and
compiled kernels between calls.
"""

from __future__ import annotations

import numpy as np

import localsmooth as ls
from localsmooth import generate as g


def swirl(points, t):
    c = points - 0.5
    r = np.linalg.norm(c, axis=1)
    a = 2.0 * t * np.exp(-12 * r**2)
    rot = np.column_stack([np.cos(a) * c[:, 0] - np.sin(a) * c[:, 1], np.sin(a) * c[:, 0] + np.cos(a) * c[:, 1]])
    return 0.5 + rot


def run(n=40, steps=10):
    points, tris = g.rectangle_triangles(n, n)
    base = points.copy()
    sm = ls.Smoother(points, tris)
    q_raw, q_smooth = [], []
    for k in range(1, steps + 1):
        moved = swirl(base, 0.1 * k)  # what the generator would do without relaxation
        q_raw.append(ls.quality(moved, tris).q_theta_min)
        res = sm.smooth(moved, max_iterations=10)
        q_smooth.append(res.after.q_theta_min)
    return q_raw, q_smooth


if __name__ == "__main__":
    raw, smooth = run()
    for k, (a, b) in enumerate(zip(raw, smooth), 1):
        print(f"step {k:2d}: Q_min without relaxation {a:.3f}, with {b:.3f}")
