"""MFEM's TMOP as an external oracle of the functional and of its minimum.

With the combo metric ``(1-theta) mu_2 + theta mu_56`` (2D) or ``(1-theta) mu_304 +
theta mu_316`` (3D), the ideal-shape-equal-size target with volume scale
``1/|K_ref|`` and the corner quadrature, TMOP's energy is exactly
``v (I_h - sum_c |K_c|)`` (bench/peers/tmop.py derives it), on every cell type TMOP
supports; and TMOP's Newton solver and localsmooth's sweeps reach the same minimum.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mfem")

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench.peers import tmop  # noqa: E402
from localsmooth import generate  # noqa: E402
from localsmooth.driver import Smoother  # noqa: E402
from localsmooth.metric.evaluate import cell_weights  # noqa: E402

NV = {"triangle": 3, "quad": 4, "tetra": 4, "hexahedron": 8}


def _mesh(kind, seed, amplitude=0.3):
    """A perturbed mesh (every node, the boundary too, so that the minimum is not a
    regular grid), its Smoother and single-type connectivity (oriented)."""
    if kind == "triangle":
        p, c = generate.rectangle_triangles(7, 6, lx=1.3)
        cells, h = {"triangle": c}, 1.0 / 7
    elif kind == "quad":
        p, c, _ = generate.annulus(n_radial=5, n_around=9)
        cells, h = {"quad": c}, 0.2
    elif kind == "tetra":
        p, cells = generate.box_mesh(3, kind="tet")
        h = 1.0 / 3
    else:
        p, cells = generate.box_mesh((3, 3, 2), kind="hex")
        h = 1.0 / 3
    rng = np.random.default_rng(seed)
    q = p + rng.uniform(-amplitude * h, amplitude * h, p.shape) * 0.5
    sm = Smoother(q, cells)
    conn = sm.model.conn[:, : NV[kind]]
    assert sm.quality(q).n_inverted_points == 0
    return q, sm, conn


KINDS = ("triangle", "quad", "tetra", "hexahedron")


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("seed", (0, 1))
@pytest.mark.parametrize("theta", (0.0, 0.3, 0.7, 0.95))
def test_energy_is_affine_in_I_h(kind, seed, theta):
    q, sm, conn = _mesh(kind, seed)
    prob = tmop.TmopProblem(q, conn, theta=theta, fixed=sm.fixed)
    v = prob.target_size
    total_ref = float(np.sum(cell_weights(sm.topology.ctype)))
    I_h = sm.quality(q, theta=theta, target=v).energy
    F = prob.energy()
    assert F == pytest.approx(v * (I_h - total_ref), rel=1e-10)
    # and at a second, different mesh state of the same problem (the target stays)
    rng = np.random.default_rng(100 + seed)
    q2 = q.copy()
    q2[sm.free] += rng.uniform(-0.02, 0.02, (int(sm.free.sum()), q.shape[1]))
    assert prob.energy(q2) == pytest.approx(v * (sm.quality(q2, theta=theta, target=v).energy - total_ref),
                                            rel=1e-10)


@pytest.mark.parametrize("kind", ("triangle", "quad", "tetra"))
def test_target_size_is_the_mean_target(kind):
    """On simplices and bilinear quads the mean corner ``det S`` is the exact mean
    volume, so TMOP's equal-size target is localsmooth's ``target='mean'``."""
    q, sm, conn = _mesh(kind, 3)
    v = tmop.TmopProblem(q, conn, fixed=sm.fixed).target_size
    assert sm.target_sizes(q, "mean")[0] == pytest.approx(v, rel=1e-12)


def test_hex_target_size_is_the_centre_rule_volume():
    """On trilinear hexahedra MFEM's element volume (which its equal-size target
    averages) is the one-point rule, ``det J`` at the cell centre; neither the exact
    volume (the 2x2x2 Gauss rule integrates the trilinear ``det J`` exactly) nor the
    corner rule's mean ``det S`` (localsmooth's ``target='mean'``) equal it on a
    distorted mesh, so the affine relation needs ``target=target_size`` there."""
    q, sm, conn = _mesh("hexahedron", 4)
    v = tmop.TmopProblem(q, conn, fixed=sm.fixed).target_size
    X = q[conn]  # (m, 8, 3), VTK order
    r = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                  [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)

    def det_j(pt):
        """det J of the trilinear map of every cell at the reference point ``pt``."""
        f = np.where(r == 1, pt, 1 - pt)
        s = np.where(r == 1, 1.0, -1.0)
        dN = np.stack([s[:, 0] * f[:, 1] * f[:, 2], f[:, 0] * s[:, 1] * f[:, 2],
                       f[:, 0] * f[:, 1] * s[:, 2]], axis=1)  # (8, 3)
        return np.linalg.det(np.einsum("mkd,ke->mde", X, dN))

    assert v == pytest.approx(det_j(np.full(3, 0.5)).mean(), rel=1e-12)
    g = (0.5 - 0.5 / np.sqrt(3), 0.5 + 0.5 / np.sqrt(3))
    exact = sum(0.125 * det_j(np.array([a, b, c])) for a in g for b in g for c in g).mean()
    assert abs(exact / v - 1) > 1e-6
    assert abs(sm.target_sizes(q, "mean")[0] / v - 1) > 1e-6


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("theta", (0.2, 0.8))
def test_same_minimum(kind, theta):
    """TMOP's Newton and localsmooth's sweeps, from the same start to convergence,
    end at the same I_h (1e-6 relative) and the same nodes."""
    q, sm, conn = _mesh(kind, 5)
    prob = tmop.TmopProblem(q, conn, theta=theta, fixed=sm.fixed)
    v = prob.target_size
    res_t = prob.optimize(rel_tol=1e-12)
    assert res_t.converged
    assert res_t.energy_after < res_t.energy_before
    res_l = sm.smooth(q, theta=theta, target=v, tol=1e-10, energy_tol=1e-13, max_iterations=4000)
    assert res_l.converged
    I_t = sm.quality(res_t.points, theta=theta, target=v).energy
    I_l = res_l.after.energy
    assert I_l < sm.quality(q, theta=theta, target=v).energy
    assert I_t == pytest.approx(I_l, rel=1e-6)
    scale = np.ptp(q, axis=0).max()
    assert np.abs(res_t.points - res_l.points).max() < 1e-4 * scale
    # fixed nodes stayed
    assert np.array_equal(res_t.points[sm.fixed], q[sm.fixed])


def test_shape_metric_runs_and_keeps_the_mesh_valid():
    q, sm, conn = _mesh("quad", 6)
    res = tmop.optimize(q, conn, fixed=sm.fixed, metric="shape", rel_tol=1e-8)
    rep = sm.quality(res.points)
    assert rep.n_inverted_points == 0
    assert rep.q0_min > sm.quality(q).q0_min


def test_bad_input():
    p, c = generate.rectangle_quads(2, 2)
    with pytest.raises(ValueError, match="cell type"):
        tmop.TmopProblem(p, np.zeros((2, 5), int))
    with pytest.raises(ValueError, match="metric"):
        tmop.TmopProblem(p, c, metric="nope")
    with pytest.raises(ValueError, match="theta"):
        tmop.TmopProblem(p, c, theta=1.0)
