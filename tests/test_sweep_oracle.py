"""The sweep kernel against the slow oracle of ``naive_sweep``."""

import naive_sweep
import numba
import numpy as np
import pytest
from meshes import perturbed

from localsmooth import Smoother
from localsmooth import generate as g
from localsmooth.cells import TABLES
from localsmooth.metric import evaluate as evaluate_mod
from localsmooth.solve import newton, terms
from localsmooth.solve.sweep import sweep


def kernel_and_oracle(sm, theta, n_sweeps):
    tp = sm.topology
    x0 = sm._points(None)
    th = np.full(sm.model.n_cells, theta)
    v = sm._target(x0, "mean")
    cp = evaluate_mod.cell_params(th, v, TABLES.sigma[tp.ctype])
    prm = newton.sweep_params(0.9, 0.0)
    scratch = terms.term_buffers(sm._max_pts, 4)
    moved = np.zeros(4, np.int64)
    xk = x0.copy()
    xo = x0.copy()
    # the kernel's order of updates: colour by colour, block by block, node by node
    bp, cptr = sm.block_ptr, sm.colour_ptr
    classes = [sm.colour_nodes[bp[cptr[c]]:bp[cptr[c + 1]]] for c in range(sm.n_colours)]
    for _ in range(n_sweeps):
        sweep(xk, tp, TABLES, sm.model.dim, sm.colour_ptr, sm.block_ptr, sm.colour_nodes, cp, prm, sm.constraints, scratch, moved)
        naive_sweep.sweep(xo, tp.conn, tp.ctype, classes, th, v)
    return x0, xk, xo


@pytest.mark.parametrize("kind", ["tri", "quad", "mixed"])
@pytest.mark.parametrize("theta", [0.1, 0.7])
def test_sweep_matches_oracle_2d(kind, theta):
    pts, cells, _ = perturbed(kind, 4, 0.24, 3)
    sm = Smoother(pts, cells)
    x0, xk, xo = kernel_and_oracle(sm, theta, 2)
    h = 1.0 / 4
    assert np.abs(xk - x0).max() > 1e-3 * h  # it did move
    np.testing.assert_allclose(xk, xo, rtol=0, atol=1e-6 * h)


@pytest.mark.parametrize("kind", ["tet", "hex", "wedge", "pyramid", "hybrid"])
def test_sweep_matches_oracle_3d(kind):
    pts, cells = g.box_mesh(3, kind)
    sm0 = Smoother(pts, cells)
    p2 = g.perturb_valid(pts, cells, 0.25, fixed=sm0.boundary, seed=2, h=1 / 3)
    sm = Smoother(p2, cells)
    x0, xk, xo = kernel_and_oracle(sm, 0.4, 1)
    assert np.abs(xk - x0).max() > 1e-3 / 3
    np.testing.assert_allclose(xk, xo, rtol=0, atol=1e-6 / 3)


def _sweeps(sm, cp, n_sweeps):
    prm = newton.sweep_params(0.9, 0.0)
    scratch = terms.term_buffers(sm._max_pts, 4)
    moved = np.zeros(4, np.int64)
    x = sm._points(None)
    for _ in range(n_sweeps):
        sweep(x, sm.topology, TABLES, sm.model.dim, sm.colour_ptr, sm.block_ptr, sm.colour_nodes, cp, prm,
              sm.constraints, scratch, moved)
    return x


@pytest.mark.parametrize("kind", ["tri", "quad", "mixed", "tet", "hex", "hybrid"])
def test_coefficients_per_type_give_the_same_sweep(kind):
    """With one theta and one v the coefficients are stored per cell type (what the
    driver passes; single-type meshes also load them once per node): the same sweep,
    bit for bit, as with the coefficients stored per cell."""
    if kind in ("tet", "hex", "hybrid"):
        pts, cells = g.box_mesh(3, kind)
        sm0 = Smoother(pts, cells)
        pts = g.perturb_valid(pts, cells, 0.25, fixed=sm0.boundary, seed=2, h=1 / 3)
    else:
        pts, cells, _ = perturbed(kind, 5, 0.24, 3)
    sm = Smoother(pts, cells)
    tp = sm.topology
    th = np.full(sm.model.n_cells, 0.3)
    v = sm._target(sm._points(None), "mean")
    per_cell = evaluate_mod.cell_params(th, v, TABLES.sigma[tp.ctype])
    per_type = evaluate_mod.cell_params(th, v, TABLES.sigma[tp.ctype], ctype=tp.ctype)
    assert per_cell.by_cell and per_cell.one_type == -1
    assert not per_type.by_cell and per_type.ca.shape[0] == max(2, tp.ctype.max() + 1)
    # one numba type for every layout and mesh: the kernels are compiled once
    assert numba.typeof(per_type) == numba.typeof(per_cell)
    one_cell = evaluate_mod.cell_params(th[:1], v[:1], TABLES.sigma[tp.ctype[:1]], ctype=tp.ctype[:1])
    assert numba.typeof(one_cell) == numba.typeof(per_cell)
    single = np.all(tp.ctype == tp.ctype[0])
    assert per_type.one_type == (tp.ctype[0] if single else -1)
    for c in range(0, sm.model.n_cells, 7):
        t = tp.ctype[c]
        assert evaluate_mod.coef(per_type, c, t) == evaluate_mod.coef(per_cell, c, t)
    xa = _sweeps(sm, per_cell, 2)
    xb = _sweeps(sm, per_type, 2)
    assert np.abs(xa - sm._points(None)).max() > 1e-3 / 5  # it did move
    assert np.array_equal(xa, xb)
    # a per-cell theta or v keeps the coefficients per cell
    th[0] = 0.4
    assert evaluate_mod.cell_params(th, v, TABLES.sigma[tp.ctype], ctype=tp.ctype).by_cell


def _direction(n, g, H):
    u = H[np.triu_indices(n)]
    if n == 2:
        return np.array(newton.newton_direction_2d(g[0], g[1], u[0], u[1], u[2]))
    return np.array(newton.newton_direction_3d(g[0], g[1], g[2], *u))


def _shifted_oracle(g, H):
    """``-(H + s I)^{-1} g`` for the first shift ``s`` of ``0, 1e-6 tr, 1e-5 tr, ...`` (8 tries)
    that leaves ``H + s I`` clearly positive definite (Cholesky with the kernels' relative
    margin), else ``-g / tr`` (``tr`` replaced by 1 unless positive)."""
    n = len(g)
    tr = np.trace(H) if np.trace(H) > 0 else 1.0
    shift = 0.0
    for _ in range(8):
        A = H + shift * np.eye(n)
        try:
            L = np.linalg.cholesky(A)
            if np.all(np.diag(L) ** 2 > 1e-14 * np.diag(A)):
                return -np.linalg.solve(A, g)
        except np.linalg.LinAlgError:
            pass
        shift = 1e-6 * tr if shift == 0.0 else 10.0 * shift
    return -g / tr


@pytest.mark.parametrize("n", [2, 3])
def test_newton_direction_solves_the_shifted_system(n):
    rng = np.random.default_rng(11 + n)
    kinds = {"spd": 0, "indefinite": 0, "negative": 0}
    for _ in range(300):
        g = rng.normal(size=n)
        Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
        kind = rng.choice(list(kinds))
        lam = rng.uniform(0.1, 10.0, n) * 10.0 ** rng.uniform(-3, 3)
        if kind == "indefinite":
            lam[0] = -lam[0] * 1e-7  # a slightly negative eigenvalue: one of the shifts fixes it
        elif kind == "negative":
            lam = -lam  # no shift of the eight helps: the scaled gradient direction
        H = (Q * lam) @ Q.T
        H = 0.5 * (H + H.T)
        kinds[kind] += 1
        p = _direction(n, g, H)
        np.testing.assert_allclose(p, _shifted_oracle(g, H), rtol=1e-8, atol=1e-12 * np.abs(p).max())
        assert g @ p < 0  # a descent direction in every case
    assert min(kinds.values()) > 50


def test_laplacian_sweep_matches_definition():
    """The benchmarks' floor (bench/laplacian.py) moves each node to the mean of its patch."""
    from bench.laplacian import laplacian_sweep

    pts, cells, _ = perturbed("mixed", 5, 0.24, 1)
    sm = Smoother(pts, cells)
    tp = sm.topology
    x = sm._points(None)
    y = x.copy()
    laplacian_sweep(y, tp, TABLES, 2, sm.colour_ptr, sm.block_ptr, sm.colour_nodes, 3)
    z = x.copy()
    for c in range(sm.n_colours):
        for i in sm.colour_nodes[sm.block_ptr[sm.colour_ptr[c]]:sm.block_ptr[sm.colour_ptr[c + 1]]]:
            others = [j for cell in tp.conn for j in cell[cell >= 0] if i in cell and j != i]
            z[i] = z[others].mean(axis=0)
    np.testing.assert_allclose(y, z, rtol=0, atol=1e-14)


@pytest.mark.parametrize("eps", [0.0, 0.05])
@pytest.mark.parametrize("kind", ["mixed", "hybrid"])
def test_monitor_matches_the_per_cell_evaluation(kind, eps):
    from localsmooth.metric.evaluate import evaluate

    if kind == "mixed":
        pts, cells, fixed = perturbed("mixed", 9, 0.24, 4)
        pts, _ = g.tangle(pts, ~fixed, 0.05, (2.0, 3.0), h=1 / 9, seed=2)  # some inverted cells
    else:
        pts, cells = g.box_mesh(3, "hybrid")
        pts, _ = g.tangle(pts, ~ls_boundary(pts, cells), 0.1, (1.0, 2.0), h=1 / 3, seed=2)
    sm = Smoother(pts, cells)
    tp = sm.topology
    x = sm._points(None)
    th = np.linspace(0.1, 0.8, sm.model.n_cells)
    v = sm._target(x, "initial")
    vals = evaluate(x, tp.conn, tp.ctype, sm.model.dim, th, v, eps)
    out = np.empty((7, 6))
    evaluate_mod.monitor_cells(x, tp.conn, tp.ctype, TABLES, sm.model.dim,
                          evaluate_mod.cell_params(th, v, TABLES.sigma[tp.ctype]), eps, out)
    assert out[:, 5].min() == np.min(vals.det_min / v) < 0  # the optional column: min det S / v
    assert out[:, 0].min() == vals.q_theta.min() or out[:, 0].min() == pytest.approx(vals.q_theta.min(), rel=1e-14)
    assert out[:, 1].min() == pytest.approx(vals.q_0.min(), rel=1e-14)
    assert out[:, 2].min() == vals.det_min.min()
    assert out[:, 3].sum() == vals.n_inverted.sum() > 0
    energy = out[:, 4].sum()
    if eps == 0.0:
        assert np.isinf(energy) and np.isinf(vals.energy.sum())
    else:
        assert energy == pytest.approx(vals.energy.sum(), rel=1e-12)


def ls_boundary(pts, cells):
    return Smoother(pts, cells).boundary


def test_monitor_energy_on_a_valid_mesh():
    from localsmooth.metric.evaluate import evaluate

    pts, cells, _ = perturbed("mixed", 9, 0.24, 5)
    sm = Smoother(pts, cells)
    tp = sm.topology
    x = sm._points(None)
    th = np.full(sm.model.n_cells, 0.4)
    v = sm._target(x, "mean")
    vals = evaluate(x, tp.conn, tp.ctype, 2, th, v)
    out = np.empty((5, 5))
    evaluate_mod.monitor_cells(x, tp.conn, tp.ctype, TABLES, 2, evaluate_mod.cell_params(th, v, TABLES.sigma[tp.ctype]), 0.0, out)
    assert out[:, 3].sum() == 0
    assert out[:, 4].sum() == pytest.approx(vals.energy.sum(), rel=1e-12)
    assert out[:, 0].min() == pytest.approx(vals.q_theta.min(), rel=1e-14)
    res = sm.smooth(max_iterations=3, tol=0)
    assert res.history[-1].energy == pytest.approx(res.after.energy, rel=1e-12)
    assert res.history[-1].q_min == pytest.approx(res.after.q_theta_min, rel=1e-14)
