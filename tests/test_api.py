"""The array API for mesh generators, repeated calls, the Gmsh model API, time series."""

import io

import meshio
import numpy as np
import pytest
from meshes import perturbed

import localsmooth as ls
from localsmooth import driver
from localsmooth import generate as g
from localsmooth.cli import EXIT_OK, main
from localsmooth.metric import evaluate as evaluate_mod
from localsmooth.solve import sweep as sweep_module


@pytest.mark.parametrize("dtype", [np.int8, np.int16, np.int32, np.uint32, np.int64])
def test_smooth_points_integer_dtypes(dtype):
    pts, cells, fixed = perturbed("tri", 6, 0.2, 1)
    ref = ls.smooth_points(pts, cells["triangle"])
    got = ls.smooth_points(pts, cells["triangle"].astype(dtype))
    assert got.shape == pts.shape and got.dtype == np.float64
    assert np.array_equal(got, ref)
    assert np.array_equal(got[fixed], pts[fixed])


def test_smooth_points_input_forms():
    pts, cells, fixed = perturbed("mixed", 6, 0.2, 2)
    blocks = list(cells.items())
    a = ls.smooth_points(pts, cells)
    b = ls.smooth_points(pts, blocks)
    c = ls.smooth_points(pts, [meshio.CellBlock(t, v) for t, v in blocks])
    assert np.array_equal(a, b) and np.array_equal(a, c)
    # planar points in 3 columns: z kept
    p3 = np.column_stack([pts, np.full(len(pts), 7.0)])
    d = ls.smooth_points(p3, cells)
    assert d.shape == p3.shape and np.all(d[:, 2] == 7.0) and np.array_equal(d[:, :2], a)
    # quads from the width of the array, tets and hexes in 3D
    pq, cq, _ = perturbed("quad", 5, 0.2, 3)
    assert np.array_equal(ls.smooth_points(pq, cq["quad"]), ls.smooth_points(pq, {"quad": cq["quad"]}))
    for kind, width in (("tet", 4), ("hex", 8)):
        p, c = g.box_mesh(3, kind)
        arr = next(iter(c.values()))
        assert arr.shape[1] == width
        out = ls.smooth_points(p, arr)
        assert np.array_equal(out, p)  # a structured box is a fixed point


def test_boundary_given_by_the_caller():
    pts, cells, fixed = perturbed("tri", 8, 0.2, 4)
    auto = ls.smooth_points(pts, cells)
    by_mask = ls.smooth_points(pts, cells, fixed=fixed, detect_boundary=False)
    by_index = ls.smooth_points(pts, cells, fixed=np.flatnonzero(fixed), detect_boundary=False)
    assert np.array_equal(auto, by_mask) and np.array_equal(auto, by_index)
    # without a boundary and without fixed nodes everything moves
    free_all = ls.Smoother(pts, cells, detect_boundary=False)
    assert free_all.free.all()


def test_smooth_points_errors():
    pts, cells, _ = perturbed("tri", 4)
    with pytest.raises(ls.InvalidMeshError, match=r"shape \(n, 2\) or \(n, 3\)"):
        ls.smooth_points(np.zeros((5, 4)), cells)
    with pytest.raises(ls.InvalidMeshError, match="2D integer array"):
        ls.smooth_points(pts, np.arange(6))
    with pytest.raises(ls.UnsupportedCellTypeError, match="cannot infer"):
        ls.smooth_points(pts, np.zeros((3, 5), int))
    with pytest.raises(ls.InvalidMeshError, match="out of range"):
        ls.smooth_points(pts, cells, fixed=[10**6])
    sm = ls.Smoother(pts, cells)
    with pytest.raises(ls.InvalidMeshError, match="points must have shape"):
        sm.smooth(np.zeros((3, 2)))


def test_repeated_calls_reuse_topology_and_compiled_kernels(monkeypatch):
    pts, cells, _ = perturbed("mixed", 10, 0.2, 5)
    built = []
    real = driver.node_adjacency
    monkeypatch.setattr(driver, "node_adjacency", lambda *a: built.append(1) or real(*a))
    sm = ls.Smoother(pts, cells)
    sm.smooth(max_iterations=2)
    kernels_used = (sweep_module.sweep_kernel(sm.family, False, False), evaluate_mod.SERIAL_SCAN_KERNELS[sm.family])
    compiled = [len(k.signatures) for k in kernels_used]
    assert min(compiled) > 0  # the small mesh's variants, the serial ones
    for seed in range(3):
        p2, _, _ = perturbed("mixed", 10, 0.2, 10 + seed)
        r = sm.smooth(p2, max_iterations=2)
        assert r.after.n_inverted_points == 0
    assert built == [1]  # the adjacency was built once
    assert [len(k.signatures) for k in kernels_used] == compiled  # and nothing was compiled again


def test_gmsh_model_in_place():
    gmsh = pytest.importorskip("gmsh")
    from localsmooth import gmsh_model

    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("plate")
        occ = gmsh.model.occ
        r = occ.addRectangle(0, 0, 0, 2, 1)
        d = occ.addDisk(0.7, 0.5, 0, 0.25, 0.25)
        occ.cut([(2, r)], [(2, d)])
        occ.synchronize()
        gmsh.option.setNumber("Mesh.MeshSizeMax", 0.1)
        gmsh.model.mesh.generate(2)
        rng = np.random.default_rng(0)
        tags, coords, _ = gmsh.model.mesh.getNodes(2, -1, includeBoundary=False)
        for t, x in zip(tags, coords.reshape(-1, 3)):
            gmsh.model.mesh.setNode(int(t), (x + np.r_[rng.uniform(-0.025, 0.025, 2), 0]).tolist(), [])
        all_tags_before = np.sort(gmsh.model.mesh.getNodes()[0])

        def min_sicn():
            _, etags, _ = gmsh.model.mesh.getElements(2)
            return min(np.min(gmsh.model.mesh.getElementQualities(e, "minSICN")) for e in etags)

        before = min_sicn()
        res = gmsh_model.smooth_model(max_iterations=100)
        after = min_sicn()
        assert res.valid and after > before + 0.2
        assert np.array_equal(np.sort(gmsh.model.mesh.getNodes()[0]), all_tags_before)
        for dim, tag in gmsh.model.getEntities(1):
            nt, nc, _ = gmsh.model.mesh.getNodes(dim, tag, includeBoundary=True)
            closest, _ = gmsh.model.getClosestPoint(dim, tag, list(nc))
            assert np.abs(np.asarray(closest) - nc).max() < 1e-12
        for dim, tag in gmsh.model.getEntities(0):
            nt, nc, _ = gmsh.model.mesh.getNodes(dim, tag)
            assert np.allclose(nc, gmsh.model.getValue(dim, tag, []))
    finally:
        gmsh.finalize()


def test_cli_steps_time_series(tmp_path):
    pts, cells, _ = perturbed("tri", 6, 0.2, 6)
    src = tmp_path / "in.vtu"
    ls.write(src, meshio.Mesh(pts, list(cells.items())))
    pattern = str(tmp_path / "step_{:03d}.vtu")
    code = main(["smooth", str(src), str(tmp_path / "o.vtu"), "-q", "--max-iterations", "4", "--tol", "0",
                 "--steps", pattern], out=io.StringIO(), err=io.StringIO())
    assert code == EXIT_OK
    files = sorted(tmp_path.glob("step_*.vtu"))
    assert [f.name for f in files] == [f"step_{k:03d}.vtu" for k in range(5)]
    last = ls.read(files[-1])
    np.testing.assert_array_equal(last.points, ls.read(tmp_path / "o.vtu").points)
    err = io.StringIO()
    assert main(["smooth", str(src), str(tmp_path / "o.vtu"), "--steps", "x_{0}_{1}.vtu"],
                out=io.StringIO(), err=err) == 2


def test_ctrl_c_stops_after_the_current_sweep(tmp_path, monkeypatch):
    pts, cells, _ = perturbed("tri", 8, 0.2, 7)

    def interrupt(rec):
        if rec.iteration == 2:
            raise KeyboardInterrupt

    res = ls.smooth(pts, cells, max_iterations=50, tol=0, callback=interrupt)
    assert res.reason == "interrupted" and res.sweeps == 2 and res.valid
    two = ls.smooth(pts, cells, max_iterations=2, tol=0)
    assert np.array_equal(res.points, two.points)
    # the CLI still writes the mesh of the last complete sweep, and says so
    import localsmooth.cli as cli

    monkeypatch.setattr(cli, "_progress", lambda err, started=None: interrupt)
    src = tmp_path / "in.vtu"
    ls.write(src, meshio.Mesh(pts, list(cells.items())))
    err = io.StringIO()
    code = main(["smooth", str(src), str(tmp_path / "o.vtu"), "--tol", "0"], out=io.StringIO(), err=err)
    assert code == 130 and "interrupted" in err.getvalue()
    np.testing.assert_array_equal(ls.read(tmp_path / "o.vtu").points[:, :2], two.points)


def test_quality_evaluates_without_building_a_smoother(monkeypatch):
    """``ls.quality`` evaluates the mesh directly: no ordering, colouring or constraints."""
    pts, cells, _ = perturbed("mixed", 6, 0.2, 3)
    expected = ls.Smoother(pts, cells).quality(theta=0.3, target="initial")

    def refuse(*args, **kwargs):
        raise AssertionError("quality() built smoother set-up")

    for name in ("locality_orders", "block_colouring", "build_constraints", "node_adjacency"):
        monkeypatch.setattr(driver, name, refuse)
    rep = ls.quality(pts, cells, theta=0.3, target="initial")
    assert rep.n_cells == expected.n_cells
    np.testing.assert_allclose(rep.cell_q_theta, expected.cell_q_theta, rtol=1e-12)
    np.testing.assert_array_equal(rep.cell_inverted, expected.cell_inverted)
    assert rep.energy == pytest.approx(expected.energy, rel=1e-12)
    assert rep.q_theta_min == pytest.approx(expected.q_theta_min, rel=1e-12)


def test_free_nodes_and_unconstrained_nodes_are_named_apart():
    """``Smoother.free`` is every node that moves (interior and sliding); the sweep's
    constraint kind of a node that moves in every direction is ``UNCONSTRAINED``."""
    from localsmooth.topology import constraints

    assert not hasattr(constraints, "FREE")
    pts, cells, _ = perturbed("tri", 6, 0.2, 2)
    sm = ls.Smoother(pts, cells, boundary="slide")
    moving = np.isin(sm.node_class, driver.MOVING)
    np.testing.assert_array_equal(sm.free, moving)
    assert (sm.node_class[sm.free] == "curve").any()
    kind = np.empty_like(sm.constraints.kind)
    kind[sm.node_order] = sm.constraints.kind  # caller's numbering
    interior = sm.node_class[sm.free] == "interior"
    assert np.all((kind[sm.free] == constraints.UNCONSTRAINED) == interior)


def test_timings_of_a_run():
    from localsmooth import generate as g

    p, c = g.rectangle_triangles(12, 12)
    q = g.perturb(p, 0.02, g.boundary_mask_rectangle(p), seed=3)
    sm = ls.Smoother(q, c)
    res = sm.smooth(max_iterations=4, tol=0, levels=3, cycle="full")
    t = res.timings
    assert set(t) == {"setup", "before", "iterations", "hierarchy", "after"}
    assert all(v >= 0 for v in t.values()) and t["setup"] == sm.setup_seconds
    phases = sm.setup_timings  # the set-up's phases add up to it
    assert list(phases) == ["model", "ordering", "renumbering", "boundary", "constraints", "colouring", "plan"]
    assert all(v >= 0 for v in phases.values()) and sum(phases.values()) <= sm.setup_seconds
    assert sum(phases.values()) == pytest.approx(sm.setup_seconds, abs=1e-3)
    assert t["hierarchy"] > 0  # the first cycle built it
    records = sum(r.seconds for r in res.history[1:])
    assert records <= t["iterations"] + t["hierarchy"] + 1e-3
    again = sm.smooth(max_iterations=4, tol=0, levels=3, cycle="full")
    assert again.timings["hierarchy"] == 0.0  # kept by the smoother
    # each iteration's parts: every coarse level, coarsest first, then the fine sweeps
    for res_, built in ((res, True), (again, False)):
        parts = res_.iteration_timings
        assert len(parts) == res_.iterations == 4
        for rec, part in zip(res_.history[1:], parts):
            assert [lv for lv, _ in part["levels"]] == list(range(rec.levels - 1, 0, -1)) and rec.levels > 1
            total = part["schedule"] + sum(s for _, s in part["levels"]) + part["fine"] + part["monitor"] \
                + part["extrapolation"]
            assert 0 < total <= rec.seconds and min(s for _, s in part["levels"]) > 0
        # the first cycle's schedule built the hierarchy
        assert (parts[0]["schedule"] >= res.timings["hierarchy"]) == built
    single = sm.smooth(max_iterations=2, tol=0, levels=1)
    assert [p_["levels"] for p_ in single.iteration_timings] == [(), ()]
