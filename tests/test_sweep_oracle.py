"""The sweep kernel against the slow oracle of ``naive_sweep``."""

import numpy as np
import pytest

from localsmooth import Smoother
from localsmooth import generate as g
from localsmooth.metric.cells import TABLES
from localsmooth.solve import kernels
from localsmooth.solve.sweep import sweep

import naive_sweep
from meshes import perturbed


def kernel_and_oracle(sm, theta, n_sweeps):
    tp = sm.topology
    x0 = sm._points(None)
    th = np.full(sm.model.n_cells, theta)
    v = sm._target(x0, "mean")
    cp = kernels.cell_params(th, v, TABLES.sigma[tp.ctype])
    prm = kernels.SweepParams(0.9, 1e-4, 30, 0.0)
    scratch = np.empty((4, sm._max_pts, kernels.N_TERMS))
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


def test_laplacian_sweep_matches_definition():
    pts, cells, _ = perturbed("mixed", 5, 0.24, 1)
    sm = Smoother(pts, cells)
    tp = sm.topology
    x = sm._points(None)
    y = x.copy()
    kernels.laplacian_sweep(y, tp, TABLES, 2, sm.colour_ptr, sm.block_ptr, sm.colour_nodes, 3)
    z = x.copy()
    for c in range(sm.n_colours):
        for i in sm.colour_nodes[sm.block_ptr[sm.colour_ptr[c]]:sm.block_ptr[sm.colour_ptr[c + 1]]]:
            others = [j for cell in tp.conn for j in cell[cell >= 0] if i in cell and j != i]
            z[i] = z[others].mean(axis=0)
    np.testing.assert_allclose(y, z, rtol=0, atol=1e-14)
