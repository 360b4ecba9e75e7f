"""Smoke tests of the benchmark's peers (Gmsh optimisers, Mmg relocation) and of the
comparison's case generator: boundary held, numbering kept, quality measured by
localsmooth's evaluator improves."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from localsmooth import generate  # noqa: E402
from localsmooth.solve.driver import Smoother  # noqa: E402


def _perturbed(kind, seed=0):
    if kind == "triangle":
        p, c = generate.rectangle_triangles(10, 10)
        h = 0.1
    elif kind == "quad":
        p, c = generate.rectangle_quads(10, 10)
        h = 0.1
    else:
        p, cells = generate.box_mesh(4, kind="tet" if kind == "tetra" else "hex")
        c, h = cells["tetra" if kind == "tetra" else "hexahedron"], 0.25
    sm = Smoother(p, {kind: c})
    q = generate.perturb_valid(p, {kind: c}, 0.25, fixed=~sm.free, seed=seed, h=h)
    return q, c, sm


def test_boundary_loops_of_a_plate_with_holes():
    gmsh_opt = pytest.importorskip("bench.peers.gmsh_opt")
    p, c, _ = generate.annulus(n_radial=3, n_around=8)
    loops = gmsh_opt.boundary_loops(c)
    assert len(loops) == 1 and loops[0].size == 2 * 9 + 2 * 2
    # two separate squares: two loops, each of the 8 boundary nodes of a 2x2 grid
    p2, c2 = generate.rectangle_quads(2, 2)
    cc = np.vstack([c2, c2 + len(p2)])
    assert sorted(len(lp) for lp in gmsh_opt.boundary_loops(cc)) == [8, 8]


@pytest.mark.parametrize("kind,method", [("triangle", "Relocate2D"), ("quad", "Relocate2D"),
                                         ("quad", "Laplace2D"), ("tetra", "Relocate3D")])
def test_gmsh_optimisers_move_interior_nodes_only(kind, method):
    pytest.importorskip("gmsh")
    from bench.peers import gmsh_opt

    q, c, sm = _perturbed(kind)
    r = gmsh_opt.optimize(q, c, kind, method, niter=3)
    assert r.points.shape == q.shape
    assert np.array_equal(r.points[sm.fixed], q[sm.fixed])
    assert np.abs(r.points[sm.free] - q[sm.free]).max() > 1e-4
    v = sm.target_sizes(q, "mean")
    assert sm.quality(r.points, target=v).q_theta_min > sm.quality(q, target=v).q_theta_min
    assert r.seconds >= 0


@pytest.mark.parametrize("kind", ("triangle", "tetra"))
def test_mmg_relocation_keeps_connectivity_and_boundary(kind):
    pytest.importorskip("mmgpy")
    from bench.peers import mmg

    q, c, sm = _perturbed(kind, seed=1)
    r = mmg.optimize(q, c, kind)
    assert np.abs(r.points[sm.fixed] - q[sm.fixed]).max() < 1e-12
    assert np.abs(r.points[sm.free] - q[sm.free]).max() > 1e-4
    v = sm.target_sizes(q, "mean")
    assert sm.quality(r.points, target=v).q0_min > sm.quality(q, target=v).q0_min
    assert 0 <= r.seconds <= r.process_seconds
    with pytest.raises(ValueError, match="triangles and tetrahedra"):
        mmg.optimize(q, c, "quad")


def test_compare_cases_are_deterministic_and_valid():
    from bench import compare

    for dist in ("random", "smooth", "tangled"):
        spec = dict(kind="quad", nodes=400, distortion=dist)
        q1, cells, fixed, h = compare.make_case(spec)
        q2, _, _, _ = compare.make_case(spec)
        assert np.array_equal(q1, q2)
        p, _, _ = compare.structured("quad", 400)
        assert np.array_equal(q1[fixed], p[fixed])
        inv = Smoother(q1, cells).quality(q1).n_inverted_cells
        assert (inv > 0) == (dist == "tangled")
