"""A slow, obvious Gauss-Seidel sweep: the oracle of ``localsmooth.solve.sweep.sweep``.

Everything is recomputed from the coordinates with plain NumPy: the patch energy of
a node at a trial position is the sum over its cells' quadrature points of
``sigma E_theta(J W^-1)``; the gradient and Hessian come from central finite
differences of that energy; the feasibility cap uses that ``det S`` is affine in the
node's position along a line (evaluated at two points); the line search is the same
Armijo backtracking as the kernel's.
"""

import numpy as np

from localsmooth.cells import REFERENCE_VERTICES, TABLES, quadrature_columns


def point_matrices(x, cell, code):
    ref = REFERENCE_VERTICES[code]
    out = []
    for cols in quadrature_columns(code):
        J = np.stack([x[cell[hd]] - x[cell[tl]] for tl, hd in cols], axis=1)
        W = np.stack([ref[hd] - ref[tl] for tl, hd in cols], axis=1)
        out.append(J @ np.linalg.inv(W))
    return out


def cell_energy(x, cell, code, theta, v):
    n = x.shape[1]
    sigma = TABLES.sigma[code]
    total = 0.0
    for S in point_matrices(x, cell, code):
        d = np.linalg.det(S)
        if d <= 0:
            return np.inf
        beta = (np.trace(S.T @ S) / n) ** (n / 2) / d
        mu = 0.5 * (v / d + d / v)
        total += sigma * ((1 - theta) * beta + theta * mu)
    return total


def patch_cells(conn, node):
    return [c for c in range(len(conn)) if node in conn[c]]


def sweep(x, conn, ctype, colour_classes, theta, v, safety=0.9, armijo=1e-4, max_backtracks=30, fd=1e-5):
    """One sweep over ``colour_classes`` (a list of node lists), in place."""
    n = x.shape[1]
    for nodes in colour_classes:
        for i in nodes:
            cells = patch_cells(conn, i)
            cells_v = [conn[c][: TABLES.n_verts[ctype[c]]] for c in cells]
            h = min(np.linalg.norm(x[a] - x[b]) for cv in cells_v for a in cv for b in cv if a != b)
            base = x[i].copy()

            def energy(y):
                x[i] = y
                e = sum(cell_energy(x, cv, ctype[c], theta[c], v[c]) for c, cv in zip(cells, cells_v))
                x[i] = base
                return e

            def dets(y):
                x[i] = y
                out = [np.linalg.det(S) for c, cv in zip(cells, cells_v) for S in point_matrices(x, cv, ctype[c])]
                x[i] = base
                return np.array(out)

            e0 = energy(base)
            step = fd * h
            g = np.zeros(n)
            H = np.zeros((n, n))
            for a in range(n):
                ea = np.eye(n)[a] * step
                g[a] = (energy(base + ea) - energy(base - ea)) / (2 * step)
                for b in range(n):
                    eb = np.eye(n)[b] * step
                    H[a, b] = (energy(base + ea + eb) - energy(base + ea - eb)
                               - energy(base - ea + eb) + energy(base - ea - eb)) / (4 * step * step)
            p = -np.linalg.solve(H, g)
            gp = g @ p
            if not gp < 0:
                continue
            d0, d1 = dets(base), dets(base + p)
            slope = d1 - d0
            neg = slope < 0
            tmax = np.min(d0[neg] / -slope[neg]) if neg.any() else np.inf
            t = min(1.0, safety * tmax)
            for _ in range(max_backtracks):
                et = energy(base + t * p)
                if et < e0 and et <= e0 + armijo * t * gp:
                    x[i] = base + t * p
                    break
                t *= 0.5
    return x
