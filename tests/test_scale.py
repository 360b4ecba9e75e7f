"""The functional is invariant under scaling and translation, and so is the result:
a mesh scaled by any factor from 1e-150 to 1e150, or moved far from the origin, is
smoothed to the scaled and moved unit result (to round-off), with the same number of
iterations; reports give sizes in the caller's units."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import localsmooth as ls
from localsmooth import generate as g


def _tri():
    p, t = g.rectangle_triangles(12, 12)
    return g.perturb(p, 0.3 / 12, fixed=g.boundary_mask_rectangle(p), seed=4), {"triangle": t}


def _tet():
    p, c = g.box_mesh(4, "tet")
    return g.perturb_valid(p, c, 0.2, seed=5), c


def _run(p, c, **kw):
    return ls.smooth(p, c, threads=1, **kw)


@pytest.fixture(scope="module")
def unit_tri():
    p, c = _tri()
    return p, c, _run(p, c, max_iterations=30)


@pytest.mark.parametrize("s", [2.0 ** -300, 0.25, 2.0 ** 400])
def test_power_of_two_scales_give_the_same_bits(unit_tri, s):
    p, c, ref = unit_tri
    res = _run(p * s, c, max_iterations=30)
    assert res.iterations == ref.iterations and res.reason == ref.reason
    np.testing.assert_array_equal(res.points, ref.points * s)
    assert [r.energy for r in res.history] == [r.energy for r in ref.history]
    assert res.after.det_min == ref.after.det_min * s * s
    assert res.history[-1].det_min == ref.history[-1].det_min * s * s


@pytest.mark.parametrize("s,t", [(1e-150, 0.0), (1e-100, 0.0), (3.7, 0.0), (1e150, 0.0), (1.0, 1e9), (1e-3, 1e5)])
def test_any_scale_and_offset_give_the_unit_result(unit_tri, s, t):
    p, c, ref = unit_tri
    q = p * s + t
    res = _run(q, c, max_iterations=30)
    assert res.valid and abs(res.iterations - ref.iterations) <= 1
    back = (res.points - t) / s
    # round-off of the coordinates: of order 1e-16 of the mesh, or of the offset's ulp
    tol = 1e-12 + 8 * np.spacing(abs(t)) / s
    np.testing.assert_allclose(back, ref.points, rtol=0, atol=max(tol, 1e-9 if t else 1e-12))
    fixed = ~ls.Smoother(p, c).free
    np.testing.assert_array_equal(res.points[fixed], q[fixed])  # fixed nodes keep their bits
    # the input's own round-off (the offset's ulp) moves Q by as much
    assert res.after.q_theta_min == pytest.approx(ref.after.q_theta_min, rel=max(1e-9, 100 * tol))


@pytest.mark.parametrize("s", [1e-150, 1e80, 1e150])
def test_tetrahedra_at_extreme_scales(s):
    p, c = _tet()
    ref = _run(p, c, max_iterations=20)
    res = _run(p * s, c, max_iterations=20)
    assert res.iterations == ref.iterations and res.reason == ref.reason
    np.testing.assert_allclose(res.points / s, ref.points, rtol=0, atol=1e-12)
    assert res.after.q_theta_min == pytest.approx(ref.after.q_theta_min, rel=1e-12)


def test_numeric_targets_are_in_the_callers_units():
    p, c = _tri()
    s = 1e40
    a = _run(p, c, target=0.01, max_iterations=10)
    b = _run(p * s, c, target=0.01 * s * s, max_iterations=10)
    np.testing.assert_allclose(b.points / s, a.points, rtol=0, atol=1e-12)
    sm = ls.Smoother(p * s, c)
    v = sm.target_sizes(None, "mean")
    assert v[0] == pytest.approx(ls.Smoother(p, c).target_sizes(None, "mean")[0] * s * s, rel=1e-12)


def test_sliding_on_an_analytic_shape_at_scale():
    from localsmooth.geometry import Circle

    pts, quads, bnd = g.annulus(n_radial=4, n_around=24)
    cells = {"quad": quads}
    outer_ring = np.hypot(pts[:, 0], pts[:, 1]) > 1.99
    pts = g.perturb(pts, 0.03, fixed=bnd & ~outer_ring, seed=1)
    r = np.hypot(pts[:, 0], pts[:, 1])
    pts[outer_ring] *= (2.0 / r[outer_ring])[:, None]  # the outer ring moved along the circle of radius 2
    kw = dict(boundary="slide", max_iterations=8)
    a = _run(pts, cells, geometry=[Circle((0.0, 0.0), 2.0)], **kw)
    s, t = 1e30, np.array([5e31, -3e31])
    b = _run(pts * s + t, cells, geometry=[Circle(tuple(t), 2.0 * s)], **kw)
    np.testing.assert_allclose((b.points - t) / s, a.points, rtol=0, atol=1e-9)
    outer = np.hypot(*(b.points - t).T) / s > 1.9
    np.testing.assert_allclose(np.hypot(*((b.points[outer] - t) / s).T), 2.0, rtol=1e-9)


@settings(max_examples=12, deadline=None)
@given(st.integers(-140, 140), st.floats(-1e6, 1e6, allow_nan=False), st.floats(-1e6, 1e6, allow_nan=False))
def test_scaling_and_translating_the_input_scales_and_translates_the_output(e, tx, ty):
    p, c = _tri()
    s = 3.0 * 10.0 ** e
    t = np.array([tx, ty]) * s
    ref = _run(p, c, max_iterations=6, tol=0, levels=1)
    res = _run(p * s + t, c, max_iterations=6, tol=0, levels=1)
    back = (res.points - t) / s
    tol = 1e-11 + 8 * float(np.spacing(np.abs(t).max())) / s
    np.testing.assert_allclose(back, ref.points, rtol=0, atol=max(tol, 1e-11))
