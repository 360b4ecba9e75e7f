"""Smoothing invariants and closed-form outcomes of the node-local smoother."""

import numba
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from meshes import parallel_kernels, perturbed

from localsmooth import InvertedCellsError, Smoother, smooth
from localsmooth import generate as g
from localsmooth.cells import QUAD, REFERENCE_MEASURE, TRIANGLE

# I_h is summed over cells by a separate evaluation pass; the exact patch decrease of
# every accepted node move can be hidden by round-off of that sum when a sweep changes
# I_h by less than this relative amount (near convergence).
ROUNDOFF = 1e-13


def hexagon(dx=0.2, dy=-0.1):
    ang = np.arange(6) * np.pi / 3
    pts = np.vstack([[dx, dy], np.column_stack([np.cos(ang), np.sin(ang)])])
    tris = np.array([[0, 1 + k, 1 + (k + 1) % 6] for k in range(6)])
    return pts, tris


def quad_patch(dx=0.23, dy=0.31):
    p, q = g.rectangle_quads(2, 2, 2.0, 2.0)
    p[4] += (dx, dy)
    return p, q


@pytest.mark.parametrize("theta", [0.0, 0.2, 0.8])
def test_free_node_of_regular_hexagon_returns_to_centre(theta):
    pts, tris = hexagon()
    res = smooth(pts, tris, theta=theta, max_iterations=60, tol=0)
    assert res.reason == "stationary" or res.sweeps == 60
    np.testing.assert_allclose(res.points[0], [0.0, 0.0], atol=1e-9)
    # every cell is ideal at the optimum: E = 1 at every point, I_h = sum of weights
    assert res.after.energy == pytest.approx(6 * REFERENCE_MEASURE[TRIANGLE], rel=1e-12)
    assert res.after.q_theta_min == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("theta", [0.0, 0.5, 0.9])
def test_free_node_of_square_patch_returns_to_centre(theta):
    pts, quads = quad_patch()
    res = smooth(pts, quads, theta=theta, max_iterations=60, tol=0)
    np.testing.assert_allclose(res.points[4], [1.0, 1.0], atol=1e-9)
    assert res.after.energy == pytest.approx(4 * REFERENCE_MEASURE[QUAD], rel=1e-12)


def test_ideal_mesh_is_a_fixed_point():
    pts, tris = g.equilateral_triangles(8, 6)
    for theta in (0.0, 0.5):
        res = smooth(pts, tris, theta=theta, max_iterations=5, tol=0)
        np.testing.assert_allclose(res.points, pts, atol=1e-12, rtol=0)
        assert res.after.q_theta_min == pytest.approx(1.0, abs=1e-12)
    p, q = g.rectangle_quads(6, 5)
    res = smooth(p, q, max_iterations=5, tol=0)
    np.testing.assert_allclose(res.points, p, atol=1e-12, rtol=0)


def _check_invariants(res, pts, fixed):
    hist = res.history
    assert all(r.n_inverted == 0 and r.det_min > 0 for r in hist)
    e = np.array([r.energy for r in hist])
    assert np.all(np.isfinite(e))
    assert np.all(e[1:] <= e[:-1] * (1 + ROUNDOFF)), np.diff(e).max()
    assert np.array_equal(res.points[fixed], pts[fixed])  # bit-identical
    assert res.after.energy <= res.before.energy


@given(
    kind=st.sampled_from(["tri", "quad", "mixed"]),
    n=st.integers(3, 9),
    amplitude=st.floats(0.05, 0.24),
    seed=st.integers(0, 2**16),
    theta=st.floats(0.0, 0.95),
    target=st.sampled_from(["mean", "initial"]),
)
def test_smoothing_invariants(kind, n, amplitude, seed, theta, target):
    pts, cells, fixed = perturbed(kind, n, amplitude, seed)
    res = smooth(pts, cells, theta=theta, target=target, max_iterations=12, tol=0)
    _check_invariants(res, pts, fixed)


@given(seed=st.integers(0, 2**16), n_fixed=st.integers(1, 10))
def test_user_fixed_nodes_do_not_move(seed, n_fixed):
    pts, cells, fixed = perturbed("mixed", 7, 0.24, seed)
    rng = np.random.default_rng(seed)
    extra = rng.choice(np.flatnonzero(~fixed), n_fixed, replace=False)
    sm = Smoother(pts, cells, fixed=extra)
    assert not sm.free[extra].any()
    res = sm.smooth(max_iterations=5, tol=0)
    assert np.array_equal(res.points[extra], pts[extra])
    assert np.array_equal(res.points[fixed], pts[fixed])
    moved = np.flatnonzero(np.any(res.points != pts, axis=1))
    assert set(moved) <= set(np.flatnonzero(sm.free))


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 threads")
@given(kind=st.sampled_from(["tri", "quad", "mixed"]), seed=st.integers(0, 2**16), theta=st.floats(0, 0.9))
def test_result_does_not_depend_on_thread_count(kind, seed, theta):
    pts, cells, _ = perturbed(kind, 16, 0.24, seed)
    sm = Smoother(pts, cells)
    with parallel_kernels():
        r1 = sm.smooth(theta=theta, max_iterations=6, tol=0, threads=1)
        r2 = sm.smooth(theta=theta, max_iterations=6, tol=0, threads=2)
    with parallel_kernels(False):  # the serial variants: the same bits
        r3 = sm.smooth(theta=theta, max_iterations=6, tol=0)
    assert np.array_equal(r1.points, r2.points) and np.array_equal(r1.points, r3.points)
    assert [h.energy for h in r1.history] == [h.energy for h in r2.history] == [h.energy for h in r3.history]


def test_tol_zero_runs_exactly_max_iterations():
    pts, cells, _ = perturbed("tri", 6)
    res = smooth(pts, cells, max_iterations=7, tol=0)
    assert res.sweeps == 7 and res.reason == "max_iterations" and not res.converged


def test_stopping_rules():
    pts, cells, _ = perturbed("quad", 10, 0.24, 3)
    sm = Smoother(pts, cells)
    r = sm.smooth(criterion="qmin", tol=1e-3, max_iterations=200)
    assert r.converged and r.reason == "qmin"
    h = r.history
    assert abs(h[-1].q_min - h[-2].q_min) < 1e-3
    assert all(abs(h[k].q_min - h[k - 1].q_min) >= 1e-3 for k in range(1, len(h) - 1))
    r = sm.smooth(criterion="energy", energy_tol=1e-5, max_iterations=200)
    assert r.converged and r.reason == "energy"
    h = r.history
    assert h[-2].energy - h[-1].energy < 1e-5 * h[-1].energy
    r = sm.smooth(max_iterations=200)
    assert r.converged and r.reason == "both"
    r = sm.smooth(max_iterations=2)
    assert not r.converged and r.reason == "max_iterations"


def test_smoothing_improves_perturbed_meshes():
    for kind in ("tri", "quad", "mixed"):
        pts, cells, _ = perturbed(kind, 12, 0.24, 1)
        res = smooth(pts, cells, theta=0.5, max_iterations=100)
        assert res.converged
        assert res.after.q_theta_min > res.before.q_theta_min + 0.2
        assert res.after.q0_min > 0.75


def test_callback_receives_records_and_can_stop():
    pts, cells, _ = perturbed("tri", 6)
    seen = []

    def cb(rec):
        seen.append(rec.iteration)
        return rec.iteration < 3

    res = smooth(pts, cells, max_iterations=50, tol=0, callback=cb)
    assert seen == [1, 2, 3] and res.reason == "callback" and res.sweeps == 3


def test_input_points_are_not_modified_and_smoother_is_reusable():
    pts, cells, _ = perturbed("mixed", 8, 0.24, 2)
    keep = pts.copy()
    sm = Smoother(pts, cells)
    r1 = sm.smooth(max_iterations=4, tol=0)
    assert np.array_equal(pts, keep)
    pts2, _, _ = perturbed("mixed", 8, 0.24, 9)
    keep2 = pts2.copy()
    r2 = sm.smooth(pts2, max_iterations=4, tol=0)
    assert np.array_equal(pts2, keep2)
    assert np.array_equal(r2.input_points, pts2)
    fresh = Smoother(pts, cells).smooth(pts2, max_iterations=4, tol=0)
    assert np.array_equal(r2.points, fresh.points)  # reuse leaves no state behind
    assert not np.array_equal(r1.points, r2.points)


def test_theta_and_target_arrays_match_scalars():
    pts, cells, _ = perturbed("mixed", 7, 0.24, 4)
    sm = Smoother(pts, cells)
    n = sm.model.n_cells
    ref = sm.smooth(theta=0.3, target="mean", max_iterations=3, tol=0)
    vmean = sm.target_sizes(sm.model.points, "mean")[0]
    r = sm.smooth(theta=np.full(n, 0.3), target=np.full(n, vmean), max_iterations=3, tol=0)
    assert np.array_equal(ref.points, r.points)
    r = sm.smooth(theta=0.3, target=vmean, max_iterations=3, tol=0)
    assert np.array_equal(ref.points, r.points)
    assert ref.after.theta == 0.3
    varying = sm.smooth(theta=np.linspace(0, 0.9, n), max_iterations=3, tol=0)
    assert varying.after.theta is None


def test_target_initial_keeps_grading():
    # quads graded geometrically in x: column widths shrink by 0.8 from left to right
    n = 12
    p, q, w = g.graded_quads(n, 0.8)
    fixed = g.boundary_mask_rectangle(p)
    p2 = g.perturb(p, 0.2 * w.min(), fixed, seed=5)
    middle_row = (np.arange(len(q)) // n) == n // 2  # farthest from the fixed boundary

    def log_grading(pts):
        a, b = pts[q[:, 1]] - pts[q[:, 0]], pts[q[:, 3]] - pts[q[:, 0]]
        area = np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])[middle_row]
        return np.log(area.max() / area.min())

    g0 = log_grading(p)
    keep = smooth(p2, q, theta=0.8, target="initial", max_iterations=200)
    flat = smooth(p2, q, theta=0.8, target="mean", max_iterations=200)
    # measured: 0.78 g0 kept with per-cell targets, 0.12 g0 with the global mean
    assert log_grading(keep.points) > 0.6 * g0
    assert log_grading(flat.points) < 0.2 * g0


def test_inverted_input_is_refused_with_cell_ids():
    pts, cells, _ = perturbed("tri", 5, 0.1, 0)
    c = cells["triangle"]
    # push an interior node across the opposite edge of one of its triangles
    i = c[len(c) // 2][0]
    pts[i] += 10.0 / 5
    with pytest.raises(InvertedCellsError) as err:
        smooth(pts, cells, untangle="never")
    assert len(err.value.cells) > 0
    assert "triangle" in str(err.value) and "inverted" in str(err.value)


def test_clockwise_mesh_is_reoriented_not_refused():
    pts, cells, fixed = perturbed("quad", 6, 0.24, 1)
    q = cells["quad"][:, ::-1].copy()
    res = smooth(pts, q, max_iterations=10, tol=0)
    ref = smooth(pts, cells["quad"], max_iterations=10, tol=0)
    assert res.model.flipped == ("quad",)
    np.testing.assert_allclose(res.points, ref.points, rtol=0, atol=1e-14)


def test_no_free_nodes():
    pts, tris = hexagon()
    res = smooth(pts, tris, fixed=[0])
    assert res.reason == "no_free_nodes" and res.sweeps == 0
    assert np.array_equal(res.points, pts)


def test_result_does_not_depend_on_numbering():
    # the internal locality ordering depends only on the geometry: a renumbered mesh
    # gives the same smoothed mesh, bit for bit, renumbered
    pts, cells, _ = perturbed("mixed", 10, 0.24, 6)
    rng = np.random.default_rng(1)
    perm = rng.permutation(len(pts))
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(pts))
    shuffled = {t: inv[c][rng.permutation(len(c))] for t, c in cells.items()}
    a = smooth(pts, cells, max_iterations=8, tol=0)
    b = smooth(pts[perm], shuffled, max_iterations=8, tol=0)
    assert np.array_equal(a.points[perm], b.points)
    # without reordering the result differs only by the sweep order
    c = Smoother(pts, cells, reorder=False).smooth(max_iterations=100)
    d = Smoother(pts, cells).smooth(max_iterations=100)
    assert c.after.energy == pytest.approx(d.after.energy, rel=1e-5)
