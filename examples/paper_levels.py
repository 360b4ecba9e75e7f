"""Paper Figs. 1 and 3: level sets of the local quality as a function of one vertex.

Fig. 1: ``Q_theta`` of the triangle with the fixed edge (0,0)-(0,1) and third vertex
(x, y), for theta = 0, 0.2, 0.5, 0.8 (target size v = 1, the size of the unit-edge
equilateral reference triangle). Fig. 3: the lower bound of ``Q_theta`` (the minimum
over the four corner matrices, Lemma 1) of the quad with vertices (0,0), (1,0),
(x, y), (0,1). Both are computed with the library's own evaluation kernel
(:func:`localsmooth.plot.vertex_quality_map`).

Run ``python examples/paper_levels.py`` to write ``docs/paper/fig01_triangle.png``
and ``docs/paper/fig03_quad.png``.
"""

from __future__ import annotations

import numpy as np

from paper_common import figure, save

from localsmooth.plot import plot_vertex_quality, vertex_quality_map

TRIANGLE = np.array([[0.0, 0.0], [0.5, 0.5], [0.0, 1.0]])  # vertex 1 moves; x > 0 is counter-clockwise
QUAD = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])  # vertex 2 moves
THETAS = (0.0, 0.2, 0.5, 0.8)
LEVELS = (0.5, 0.7, 0.9)


def triangle_closed_form(x, y, theta):
    """The paper's E_theta of the triangle (0,0), (x,y), (0,1), inverted to Q (v = 1)."""
    A = 0.5 * x
    l2 = 1.0 + x ** 2 + y ** 2 + x ** 2 + (y - 1) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        E = (1 - theta) * l2 / (4 * np.sqrt(3) * A) + 0.5 * theta * (np.sqrt(3) / (4 * A) + 4 * A / np.sqrt(3))
        return np.where(A > 0, 1.0 / E, 0.0)


def bilinear_quality(corners, xi, eta, theta, v=1.0):
    """Q_theta of the bilinear quad map at reference points (xi, eta): S = J (W = I)."""
    p0, p1, p2, p3 = (np.asarray(c, float) for c in corners)
    xi, eta = np.asarray(xi)[..., None], np.asarray(eta)[..., None]
    dx = (1 - eta) * (p1 - p0) + eta * (p2 - p3)
    dy = (1 - xi) * (p3 - p0) + xi * (p2 - p1)
    det = dx[..., 0] * dy[..., 1] - dx[..., 1] * dy[..., 0]
    fro = (dx ** 2).sum(-1) + (dy ** 2).sum(-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        E = (1 - theta) * 0.5 * fro / det + 0.5 * theta * (v / det + det / v)
        return np.where(det > 0, 1.0 / E, 0.0)


def compute(n: int = 121):
    """Level-set areas and the checks of Figs. 1 and 3 on an ``n x n`` grid."""
    xs = np.linspace(-0.5, 2.5, n)
    ys = np.linspace(-1.0, 2.0, n)
    cell = (xs[1] - xs[0]) * (ys[1] - ys[0])
    X, Y = np.meshgrid(xs, ys)
    tri = {th: vertex_quality_map(TRIANGLE, 1, xs, ys, theta=th) for th in THETAS}
    closed = max(float(np.abs(tri[th] - triangle_closed_form(X, Y, th)).max()) for th in THETAS)
    tri_area = {th: {c: float((q > c).sum() * cell) for c in LEVELS} for th, q in tri.items()}
    # fairness: degenerate triangles (x = 0) and vertices far out have quality -> 0
    eps_x = np.array([1e-3, 1e-6])
    fair_small = max(float(vertex_quality_map(TRIANGLE, 1, eps_x, [0.5], theta=th).max()) for th in THETAS)
    fair_far = max(float(vertex_quality_map(TRIANGLE, 1, [1e3], [0.5], theta=th).max()) for th in THETAS)
    fair_line = max(float(vertex_quality_map(TRIANGLE, 1, [0.0], ys, theta=th).max()) for th in THETAS)
    best = {th: float(vertex_quality_map(TRIANGLE, 1, [np.sqrt(3) / 2], [0.5], theta=th)[0, 0]) for th in THETAS}

    qx = np.linspace(-0.5, 2.5, n)
    quad = {th: vertex_quality_map(QUAD, 2, qx, qx, theta=th) for th in (0.0, 0.5, 0.8)}
    QX, QY = np.meshgrid(qx, qx)
    convex = (QX + QY > 1) & (QX > 0) & (QY > 0)
    zero_outside = max(float(q[QX + QY <= 1 - 1e-9].max()) for q in quad.values())
    symmetry = max(float(np.abs(q - q.T).max()) for q in quad.values())
    unit = {th: float(vertex_quality_map(QUAD, 2, [1.0], [1.0], theta=th)[0, 0]) for th in quad}
    # the corner bound never exceeds the quality inside the cell (maximum principle)
    rng = np.random.default_rng(0)
    xi, eta = rng.uniform(0, 1, (2, 64))
    margin = np.inf
    for th, q in quad.items():
        for i, j in zip(*np.nonzero(convex & (q > 0))):
            if (i + j) % 7:
                continue  # a subsample keeps this cheap
            corners = [QUAD[0], QUAD[1], (qx[j], qx[i]), QUAD[3]]
            margin = min(margin, float(bilinear_quality(corners, xi, eta, th).min() - q[i, j]))
    quad_area = {th: {c: float((q > c).sum() * (qx[1] - qx[0]) ** 2) for c in LEVELS} for th, q in quad.items()}
    return {"triangle_area": tri_area, "closed_form_error": closed, "fair_small": fair_small,
            "fair_far": fair_far, "fair_line": fair_line, "triangle_best": best,
            "quad_area": quad_area, "quad_zero_nonconvex": zero_outside, "quad_symmetry": symmetry,
            "quad_unit": unit, "bound_margin": margin}


def main(out_dir=None):
    xs = np.linspace(-0.5, 2.5, 241)
    ys = np.linspace(-1.0, 2.0, 241)
    fig, axes = figure(1, 4, figsize=(16, 4.2))
    for ax, th in zip(axes, THETAS):
        plot_vertex_quality(TRIANGLE, 1, xs, ys, theta=th, ax=ax, colorbar=False)
        ax.set_title(f"theta = {th}")
    fig.suptitle("Fig. 1: Q_theta of the triangle (0,0), (0,1), (x,y) as a function of (x,y)")
    fig.tight_layout()
    save(fig, "fig01_triangle")
    qx = np.linspace(-0.5, 2.5, 241)
    fig, axes = figure(1, 3, figsize=(13, 4.4))
    for ax, th in zip(axes, (0.0, 0.5, 0.8)):
        plot_vertex_quality(QUAD, 2, qx, qx, theta=th, ax=ax, colorbar=False)
        ax.set_title(f"theta = {th}")
    fig.suptitle("Fig. 3: lower bound of Q_theta of the quad (0,0), (1,0), (x,y), (0,1)")
    fig.tight_layout()
    save(fig, "fig03_quad")


if __name__ == "__main__":
    r = compute()
    print("triangle areas {Q > c}:", r["triangle_area"])
    print("quad areas {Q > c}:", r["quad_area"])
    print({k: v for k, v in r.items() if not k.endswith("area")})
    main()
