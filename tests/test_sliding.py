"""Boundary nodes that slide on the original boundary, in 2D and 3D."""

import io

import meshio
import numba
import numpy as np
import pytest
from meshes import parallel_kernels

import localsmooth as ls
from localsmooth import generate as g
from localsmooth.cli import EXIT_OK, main
from localsmooth.geometry import Circle, Line, Plane, Sphere, parse


def square_with_slid_boundary(n=10, seed=0):
    """Unit-square quads whose boundary nodes were moved along the boundary."""
    p, q = g.rectangle_quads(n, n)
    rng = np.random.default_rng(seed)
    x = p.copy()
    on_x = (np.isclose(p[:, 1], 0) | np.isclose(p[:, 1], 1)) & ~(np.isclose(p[:, 0], 0) | np.isclose(p[:, 0], 1))
    on_y = (np.isclose(p[:, 0], 0) | np.isclose(p[:, 0], 1)) & ~(np.isclose(p[:, 1], 0) | np.isclose(p[:, 1], 1))
    x[on_x, 0] += rng.uniform(-0.35, 0.35, on_x.sum()) / n
    x[on_y, 1] += rng.uniform(-0.35, 0.35, on_y.sum()) / n
    inner = ~g.boundary_mask_rectangle(p)
    x[inner] += rng.uniform(-0.2, 0.2, (inner.sum(), 2)) / n
    return x, q


def area(x, q):
    a, b = x[q[:, 2]] - x[q[:, 0]], x[q[:, 3]] - x[q[:, 1]]
    return 0.5 * np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum()


def test_classification_2d():
    x, q = square_with_slid_boundary()
    sm = ls.Smoother(x, q, boundary="slide")
    assert sm.class_counts() == {"corner": 4, "curve": 36, "interior": 81}
    corners = np.flatnonzero(sm.node_class == "corner")
    assert set(map(tuple, np.round(x[corners]))) == {(0, 0), (1, 0), (0, 1), (1, 1)}
    # a feature angle above 90 degrees makes the square's corners slide too
    assert "corner" not in ls.Smoother(x, q, boundary="slide", feature_angle=120).class_counts()
    assert ls.Smoother(x, q).class_counts() == {"fixed": 40, "interior": 81}


def test_sliding_square_keeps_domain_and_improves_quality():
    x, q = square_with_slid_boundary()
    fixed = ls.smooth(x, q, max_iterations=200)
    slide = ls.Smoother(x, q, boundary="slide")
    res = slide.smooth(max_iterations=200)
    y = res.points
    on_edge = np.min(np.abs(np.stack([y[:, 0], y[:, 1], 1 - y[:, 0], 1 - y[:, 1]])), axis=0)
    assert on_edge[slide.boundary].max() <= 1e-12 * 0.1
    corners = slide.node_class == "corner"
    assert np.array_equal(y[corners], x[corners])
    assert area(y, q) == pytest.approx(area(x, q), rel=1e-12)
    assert not np.array_equal(y[slide.boundary], x[slide.boundary])
    # measured: 0.697 with a fixed boundary, 0.99999 sliding (the square grid)
    assert fixed.after.q_theta_min < 0.75
    assert res.after.q_theta_min > 0.999
    assert res.after.node_classes == {"corner": 4, "curve": 36, "interior": 81}


L_EDGES = [  # (constant axis, value, range of the other coordinate) of the L-shape's edges
    (1, 0.0, (0.0, 2.0)), (0, 2.0, (0.0, 1.0)), (1, 1.0, (1.0, 2.0)),
    (0, 1.0, (1.0, 2.0)), (1, 2.0, (0.0, 1.0)), (0, 0.0, (0.0, 2.0)),
]


def test_nodes_never_cross_a_corner():
    # an L-shaped domain, boundary nodes crowded along the edges, 6 corners
    p, q = g.rectangle_quads(8, 8, 2.0, 2.0)
    keep = ~((p[q].mean(axis=1)[:, 0] > 1) & (p[q].mean(axis=1)[:, 1] > 1))
    q = q[keep]
    used = np.unique(q)
    remap = -np.ones(len(p), int)
    remap[used] = np.arange(used.size)
    p, q = p[used], remap[q]
    p = p + np.where(np.isclose(p % 1, 0), 0, 0.2 * 0.25 * np.sin(7 * p))  # move along the edges
    sm = ls.Smoother(p, q, boundary="slide")
    assert sm.class_counts()["corner"] == 6
    res = sm.smooth(max_iterations=100)
    assert res.before.n_inverted_points == 0
    y = res.points
    curve = np.flatnonzero(sm.node_class == "curve")
    assert curve.size == 32 - 6  # perimeter 8 at spacing 0.25, minus the corners
    for i in curve:
        (axis, value, (lo, hi)), = [e for e in L_EDGES if p[i, e[0]] == e[1]
                                    and e[2][0] < p[i, 1 - e[0]] < e[2][1]]
        assert y[i, axis] == value
        assert lo < y[i, 1 - axis] < hi
    assert area(y, q) == pytest.approx(area(p, q), rel=1e-12)
    assert res.after.q_theta_min > ls.smooth(p, q, max_iterations=100).after.q_theta_min


@pytest.mark.parametrize("theta", [0.2, 0.8])
def test_paper_case_6_2_half_disk(theta):
    p, q, arc, dia = g.half_disk()
    sm = ls.Smoother(p, q, fixed=arc, boundary="slide")
    res = sm.smooth(theta=theta, max_iterations=300)
    assert res.converged and res.valid
    assert np.all(res.points[dia, 1] == 0.0) or np.abs(res.points[dia, 1]).max() < 1e-15
    assert np.array_equal(res.points[arc], p[arc])
    assert np.abs(res.points[dia, 0] - p[dia, 0]).max() > 0.01  # the diameter nodes did slide
    # the same with the diameter as an analytic line
    sm2 = ls.Smoother(p, q, fixed=arc, geometry=[(dia, Line((0, 0), (1, 0)))])
    res2 = sm2.smooth(theta=theta, max_iterations=300)
    np.testing.assert_allclose(res2.points, res.points, rtol=0, atol=1e-12)
    assert res.after.q_theta_min > res.before.q_theta_min


def test_analytic_circle_keeps_nodes_on_it():
    pts, cells, lines = g.plate_with_hole(n_around=32, n_radial=8, jitter=0.3)
    hole = np.unique(lines[: len(lines) // 2])
    # move the hole's nodes along the circle, unevenly
    ang = np.arctan2(pts[hole, 1], pts[hole, 0]) + np.random.default_rng(1).uniform(-0.06, 0.06, hole.size)
    pts[hole] = 0.3 * np.column_stack([np.cos(ang), np.sin(ang)])
    circle = Circle((0.0, 0.0), 0.3)
    sm = ls.Smoother(pts, cells, geometry=[circle])  # attached to the boundary nodes on it
    assert sm.class_counts()["analytic"] == hole.size
    res = sm.smooth(max_iterations=100)
    r = np.linalg.norm(res.points[hole], axis=1)
    assert np.abs(r - 0.3).max() < 4e-16
    assert not np.allclose(res.points[hole], pts[hole])
    fixed = ls.smooth(pts, cells, max_iterations=100)
    assert res.after.q_theta_min >= fixed.after.q_theta_min


def box_with_slid_surface(kind, n=5, seed=0):
    """Box mesh whose nodes moved within their faces and edges, keeping every cell valid."""
    p, c = g.box_mesh(n, kind)
    rng = np.random.default_rng(seed)
    pinned = np.isclose(p, 0) | np.isclose(p, 1)
    d = rng.uniform(-0.3, 0.3, p.shape) / n
    d[pinned] = 0
    conn = ls.Smoother(p, c).model.conn
    for _ in range(20):
        rep = ls.quality(p + d, c)
        if rep.n_inverted_points == 0:
            return p + d, c, pinned
        bad = np.unique(conn[rep.cell_inverted > 0])
        d[bad[bad >= 0]] *= 0.5
    raise AssertionError("no valid perturbation")


@pytest.mark.parametrize("kind", ["hex", "tet", "hybrid"])
def test_3d_surface_and_ridge_sliding(kind):
    x, c, pinned = box_with_slid_surface(kind)
    sm = ls.Smoother(x, c, boundary="slide")
    counts = sm.class_counts()
    assert counts["corner"] == 8 and counts["ridge"] == 12 * 4 and counts["surface"] == 6 * 16
    res = sm.smooth(max_iterations=100)
    y = res.points
    assert res.before.n_inverted_points == 0
    assert res.valid and all(r.n_inverted == 0 for r in res.history)
    assert np.array_equal(np.where(pinned, y, 0.0), np.where(pinned, x, 0.0))  # faces, ridges kept exactly
    corners = sm.node_class == "corner"
    assert np.array_equal(y[corners], x[corners])
    fixed = ls.smooth(x, c, max_iterations=100)
    assert res.after.q_theta_min > fixed.after.q_theta_min + 0.3


def test_3d_analytic_sphere_and_plane():
    p, c = g.box_mesh(4, "tet")
    x = p - 0.5
    # map the cube onto a ball: boundary nodes onto the sphere of radius 0.5
    r_inf = np.abs(x).max(axis=1)
    bnd = np.isclose(r_inf, 0.5)
    scale = np.where(r_inf > 0, r_inf / np.maximum(np.linalg.norm(x, axis=1), 1e-300), 0.0)
    ball = x * scale[:, None]
    sm = ls.Smoother(ball, c, geometry=[Sphere((0, 0, 0), 0.5)])
    assert sm.class_counts()["analytic"] == bnd.sum()
    res = sm.smooth(max_iterations=60)
    assert res.valid
    assert np.abs(np.linalg.norm(res.points[bnd], axis=1) - 0.5).max() < 1e-15
    assert res.after.q_theta_min >= ls.smooth(ball, c, max_iterations=60).after.q_theta_min - 1e-12
    # a plane given with an index array
    y, c2, _ = box_with_slid_surface("hex", 4)
    face = np.flatnonzero(np.isclose(y[:, 2], 0.0) & ~np.isclose(y[:, 0], 0) & ~np.isclose(y[:, 0], 1)
                          & ~np.isclose(y[:, 1], 0) & ~np.isclose(y[:, 1], 1))
    res = ls.Smoother(y, c2, geometry=[(face, Plane((0, 0, 0), (0, 0, 1)))]).smooth(max_iterations=30)
    assert np.all(res.points[face, 2] == 0.0) and not np.array_equal(res.points[face], y[face])


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 threads")
def test_sliding_is_thread_count_independent():
    x, c, _ = box_with_slid_surface("hybrid", 5, 3)
    sm = ls.Smoother(x, c, boundary="slide")
    with parallel_kernels():
        a = sm.smooth(max_iterations=6, tol=0, threads=1)
        b = sm.smooth(max_iterations=6, tol=0, threads=2)
    with parallel_kernels(False):  # the serial variants: the same bits
        s = sm.smooth(max_iterations=6, tol=0)
    assert np.array_equal(a.points, b.points) and np.array_equal(a.points, s.points)


def test_material_interfaces_are_kept():
    x, q = square_with_slid_boundary(10, 2)
    centre = x[q].mean(axis=1)
    regions = (centre[:, 0] > 0.5).astype(int)
    sm = ls.Smoother(x, q, boundary="slide", regions=regions)
    res = sm.smooth(max_iterations=100)
    # the interface x = 0.5 is a boundary: its nodes stay on the initial polyline
    interface = np.flatnonzero(np.isin(np.arange(len(x)), q[regions == 0]) & np.isin(np.arange(len(x)), q[regions == 1]))
    assert interface.size == 11
    assert sm.class_counts()["corner"] == 6
    init = x[interface]
    order = np.argsort(init[:, 1])
    poly = init[order]
    def dist(y, a, b):
        t = np.clip((y - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
        return np.linalg.norm(y - (a + t * (b - a)))

    for yv in res.points[interface]:
        assert min(dist(yv, poly[k], poly[k + 1]) for k in range(len(poly) - 1)) < 1e-12
    # with a fixed boundary the interface is fixed too
    res_f = ls.Smoother(x, q, regions=regions).smooth(max_iterations=20)
    assert np.array_equal(res_f.points[interface], x[interface])


def test_cli_slide_and_geometry(tmp_path):
    x, q = square_with_slid_boundary()
    src = tmp_path / "sq.vtu"
    ls.write(src, meshio.Mesh(x, [("quad", q)]))
    out = io.StringIO()
    code = main(["smooth", str(src), str(tmp_path / "o.vtu"), "--boundary", "slide", "-q"], out=out, err=io.StringIO())
    assert code == EXIT_OK
    assert "nodes: curve" in out.getvalue() and "boundary=slide" in out.getvalue()
    assert ls.quality(ls.read(tmp_path / "o.vtu")).q_theta_min > 0.999
    out = io.StringIO()
    code = main(["quality", str(src), "--boundary", "slide", "--feature-angle", "120"], out=out, err=io.StringIO())
    assert code == EXIT_OK and "nodes: curve" in out.getvalue() and "corner" not in out.getvalue()
    assert parse("circle:0,0,1") == Circle((0.0, 0.0), 1.0)
    assert isinstance(parse("sphere:0,0,0,2"), Sphere)
    err = io.StringIO()
    code = main(["smooth", str(src), str(tmp_path / "o2.vtu"), "--geometry", "blob:1"], out=io.StringIO(), err=err)
    assert code == 2 and "blob:1" in err.getvalue()


def test_python_projector():
    pts, cells, lines = g.plate_with_hole(n_around=32, n_radial=8, jitter=0.3)
    hole = np.unique(lines[: len(lines) // 2])
    ang = np.arctan2(pts[hole, 1], pts[hole, 0]) + np.random.default_rng(1).uniform(-0.06, 0.06, hole.size)
    pts[hole] = 0.3 * np.column_stack([np.cos(ang), np.sin(ang)])
    calls = []

    def onto_circle(x):
        calls.append(len(x))
        return 0.3 * x / np.linalg.norm(x, axis=1)[:, None]

    sm = ls.Smoother(pts, cells, geometry=[onto_circle])
    assert sm.class_counts()["analytic"] == hole.size
    res = sm.smooth(max_iterations=100)
    assert calls and res.valid
    assert np.abs(np.linalg.norm(res.points[hole], axis=1) - 0.3).max() < 1e-15
    exact = ls.Smoother(pts, cells, geometry=[Circle((0, 0), 0.3)]).smooth(max_iterations=100)
    assert res.after.q_theta_min == pytest.approx(exact.after.q_theta_min, rel=1e-3)
    with pytest.raises(TypeError, match="geometry entries"):
        ls.Smoother(pts, cells, geometry=[42])


def test_tet_box_volume_is_kept():
    x, c, _ = box_with_slid_surface("tet", 5, 4)
    res = ls.Smoother(x, c, boundary="slide").smooth(max_iterations=60)
    t = c["tetra"]
    vol = lambda y: np.abs(np.einsum("ij,ij->i", np.cross(y[t[:, 1]] - y[t[:, 0]], y[t[:, 2]] - y[t[:, 0]]),  # noqa: E731
                                     y[t[:, 3]] - y[t[:, 0]])).sum() / 6
    assert vol(res.points) == pytest.approx(vol(x), rel=1e-12)
    assert vol(x) == pytest.approx(1.0, rel=1e-12)


def test_hex_ball_slides_on_its_triangulated_surface():
    p, c = g.box_mesh(4, "hex")
    x = p - 0.5
    r_inf = np.abs(x).max(axis=1)
    ball = x * np.where(r_inf > 0, r_inf / np.maximum(np.linalg.norm(x, axis=1), 1e-300), 0.0)[:, None]
    sm = ls.Smoother(ball, c, boundary="slide", feature_angle=60.0)
    counts = sm.class_counts()
    assert counts.get("surface", 0) > 0
    res = sm.smooth(max_iterations=60)
    assert res.valid and all(r.n_inverted == 0 for r in res.history)
    # every sliding node is on the original boundary triangulation (quads split in two)
    from localsmooth.topology.boundary import boundary_facets
    f, _, _ = boundary_facets(sm.model.conn, sm.model.ctype)
    tris = np.concatenate([f[:, [0, 1, 2]], f[:, [0, 2, 3]]])
    A, B, C = ball[tris[:, 0]], ball[tris[:, 1]], ball[tris[:, 2]]

    def dist_to_triangles(y):
        best = np.inf
        for a, b, cc in zip(A, B, C):
            # sample-free exact distance via barycentric clamp on the plane, then edges
            n = np.cross(b - a, cc - a)
            n /= np.linalg.norm(n)
            q = y - ((y - a) @ n) * n
            m = np.column_stack([b - a, cc - a])
            uv = np.linalg.lstsq(m, q - a, rcond=None)[0]
            if uv.min() >= 0 and uv.sum() <= 1:
                best = min(best, abs((y - a) @ n))
            else:
                for s, e in ((a, b), (b, cc), (cc, a)):
                    t = np.clip((y - s) @ (e - s) / ((e - s) @ (e - s)), 0, 1)
                    best = min(best, np.linalg.norm(y - (s + t * (e - s))))
        return best

    sliding = np.flatnonzero(np.isin(sm.node_class, ["surface", "ridge"]))
    assert max(dist_to_triangles(res.points[i]) for i in sliding) < 1e-12 * 0.25
    assert not np.allclose(res.points[sliding], ball[sliding])
