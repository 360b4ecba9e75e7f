"""Volume and hybrid meshes: the smoothing invariants of the 2D suite, in 3D."""

import meshio
import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from meshes import parallel_kernels

import localsmooth as ls
from localsmooth import generate as g
from localsmooth.cli import EXIT_OK, main

ROUNDOFF = 1e-13  # see test_smooth.py
KINDS = ["hex", "tet", "wedge", "pyramid", "hybrid"]


def perturbed_box(kind, n=4, amplitude=0.3, seed=0):
    pts, cells = g.box_mesh(n, kind)
    sm = ls.Smoother(pts, cells)
    return g.perturb_valid(pts, cells, amplitude, fixed=sm.boundary, seed=seed, h=1.0 / n), cells, sm.boundary


def test_box_meshes_are_valid_conforming_and_ideal_where_expected():
    for kind in KINDS:
        pts, cells = g.box_mesh(4, kind)
        sm = ls.Smoother(pts, cells)
        on_box = np.any(np.isclose(pts, 0) | np.isclose(pts, 1), axis=1)
        assert np.array_equal(sm.boundary, on_box), kind  # no internal facet is unmatched
        rep = sm.quality()
        assert rep.n_inverted_points == 0
    # unit cubes are ideal hexahedra, under both rules
    p, c = g.box_mesh(3, "hex")
    for rule in ("corner", "bound"):
        rep = ls.quality(p, c, hex_rule=rule, theta=0.3)
        assert rep.q_theta_min == pytest.approx(1.0, abs=1e-12)
        assert rep.energy == pytest.approx(27.0, rel=1e-12)


@settings(max_examples=8)
@given(kind=st.sampled_from(KINDS), seed=st.integers(0, 2**16), theta=st.floats(0.0, 0.9),
       target=st.sampled_from(["mean", "initial"]), rule=st.sampled_from(["corner", "bound"]))
def test_smoothing_invariants_3d(kind, seed, theta, target, rule):
    pts, cells, fixed = perturbed_box(kind, 3, 0.3, seed)
    res = ls.smooth(pts, cells, theta=theta, target=target, hex_rule=rule, max_iterations=6, tol=0)
    e = np.array([r.energy for r in res.history])
    assert all(r.n_inverted == 0 and r.det_min > 0 for r in res.history)
    assert np.all(e[1:] <= e[:-1] * (1 + ROUNDOFF))
    assert np.array_equal(res.points[fixed], pts[fixed])
    assert res.after.q_theta_min >= res.before.q_theta_min or res.after.energy < res.before.energy


@pytest.mark.parametrize("kind", KINDS)
def test_smoothing_recovers_quality(kind):
    pts, cells, _ = perturbed_box(kind, 4, 0.3, 3)
    ideal = ls.quality(*g.box_mesh(4, kind), theta=0.5)
    res = ls.smooth(pts, cells, theta=0.5, max_iterations=60)
    assert res.converged
    assert res.after.q_theta_min > res.before.q_theta_min + 0.3
    # a perturbed structured mesh returns close to the structured one
    assert res.after.q_theta_min > 0.9 * ideal.q_theta_min


def twisted_hex_box(n=4, angle=0.6):
    pts, cells = g.box_mesh(n, "hex")
    x, y, z = (pts - 0.5).T
    a = angle * (z + 0.5)
    tw = np.column_stack([x * np.cos(a) - y * np.sin(a), x * np.sin(a) + y * np.cos(a), z])
    return tw, cells


def test_hex_rules_both_smooth_a_twisted_block():
    pts, cells = twisted_hex_box()
    sm = ls.Smoother(pts, cells)
    p2 = g.perturb_valid(pts, cells, 0.25, fixed=sm.boundary, seed=8, h=0.25)
    for rule in ("corner", "bound"):
        res = ls.smooth(p2, cells, hex_rule=rule, max_iterations=80)
        assert res.converged and res.after.n_inverted_points == 0
        q_corner = ls.quality(res.points, cells, hex_rule="corner")
        q_bound = ls.quality(res.points, cells, hex_rule="bound")
        # the 8 corner matrices are among the 64: the bound rule's minimum is lower
        assert q_bound.q_theta_min <= q_corner.q_theta_min
        assert q_bound.q_theta_min > ls.quality(p2, cells, hex_rule="bound").q_theta_min + 0.2


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 threads")
@pytest.mark.parametrize("kind", ["tet", "hex", "hybrid"])
def test_thread_count_independence_3d(kind):
    pts, cells, _ = perturbed_box(kind, 5, 0.3, 4)
    sm = ls.Smoother(pts, cells)
    with parallel_kernels():
        r1 = sm.smooth(max_iterations=4, tol=0, threads=1)
        r2 = sm.smooth(max_iterations=4, tol=0, threads=2)
    with parallel_kernels(False):  # the serial variants: the same bits
        r3 = sm.smooth(max_iterations=4, tol=0)
    assert np.array_equal(r1.points, r2.points) and np.array_equal(r1.points, r3.points)


def test_volume_mesh_with_surface_cells_round_trip(tmp_path):
    pts, cells, fixed = perturbed_box("hybrid", 3, 0.3, 2)
    from localsmooth.topology.boundary import boundary_facets
    sm = ls.Smoother(pts, cells)
    f, _, _ = boundary_facets(sm.model.conn, sm.model.ctype)
    tris = f[f[:, 3] < 0][:, :3]
    blocks = list(cells.items()) + [("triangle", tris)]
    mesh = meshio.Mesh(pts, blocks, point_data={"id": np.arange(len(pts))})
    src, dst = tmp_path / "v.vtu", tmp_path / "o.vtu"
    ls.write(src, mesh)
    code = main(["smooth", str(src), str(dst), "-q", "--hex-rule", "bound"])
    assert code == EXIT_OK
    out = ls.read(dst)
    assert [b.type for b in out.cells] == [b.type for b in mesh.cells]
    assert np.array_equal(out.point_data["id"], mesh.point_data["id"])
    assert np.array_equal(out.points[fixed], pts[fixed])
    assert ls.quality(out).q_theta_min > ls.quality(mesh).q_theta_min


def test_3d_inverted_cell_named():
    pts, cells = g.box_mesh(3, "tet")
    centre = np.argmin(np.linalg.norm(pts - 0.5, axis=1))
    pts = pts.copy()
    pts[centre] += [0.6, 0.6, 0.6]
    with pytest.raises(ls.InvertedCellsError, match="tetra"):
        ls.smooth(pts, cells, untangle="never")
