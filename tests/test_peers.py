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
from localsmooth.driver import Smoother  # noqa: E402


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


def test_compare_merge_combines_runs_and_keeps_the_later_duplicate(tmp_path):
    import json

    from bench import compare

    r1 = compare.worker(dict(kind="quad", nodes=100, distortion="random", tool="localsmooth-1t"))
    r2 = compare.worker(dict(kind="quad", nodes=400, distortion="random", tool="localsmooth-1t"))
    assert r1["status"] == r2["status"] == "ok"
    stale = dict(r1, seconds=123.0)  # the same case and tool, from an earlier run
    info = compare.machine()
    for name, rows, note in (("a", [stale], "first"), ("b", [r1, r2], "")):
        (tmp_path / f"{name}.json").write_text(json.dumps(dict(machine=info, args=dict(note=note), command=name,
                                                               results=rows)))
    stem = tmp_path / "both"
    assert compare.main(["--merge", str(tmp_path / "a.json"), str(tmp_path / "b.json"), "--out", str(stem)]) == 0
    merged = json.loads(stem.with_suffix(".json").read_text())["results"]
    assert sorted(r["n_nodes"] for r in merged) == sorted([r1["n_nodes"], r2["n_nodes"]])
    assert all(r["seconds"] != 123.0 for r in merged)
    md = stem.with_suffix(".md").read_text()
    assert f"quad, {r1['n_nodes']} nodes, random" in md and f"quad, {r2['n_nodes']} nodes, random" in md
    assert "`a.json`" in md and "its note: first" in md
    assert (tmp_path / "both_time.png").stat().st_size > 0
