"""The metric (paper eqs. 5-10, sections 3.1-3.2; docs/design.md sections 1, 2 and 6).

Everything is checked against the slow oracle in ``tests/naive.py`` (written from
the paper's formulas, not from the kernels) and against closed forms:

* ideal reference cells have ``Q_theta = 1``; the reference cells have unit edges
  and the measures that the weights ``sigma_q`` are built from;
* ``beta`` is invariant under rotation, translation and uniform scaling, ``mu`` is not;
* the paper's closed forms for triangles and tetrahedra (section 3.1);
* equivalence with MFEM's TMOP metrics 2, 56, 304 and 316 for ``v = 1``;
* the scalar kernels of :mod:`localsmooth.metric.local` by Taylor tests (rates 2, 3);
* the scalar kernels and the node patch kernels ``node_terms_2d/3d`` against
  derivatives of the oracle (complex-step gradient, exact to round-off; Hessian by
  fourth-order central differences of it), for every cell type and mixed meshes;
* the whole-mesh evaluation kernel against the oracle, per cell;
* the maximum principle (paper, Lemma 1) for bilinear quads and for trilinear hexes
  with the 64 "bound" matrices, and explicit hexahedra for which the 8-corner rule
  does NOT bound ``E_theta`` inside the cell.
"""

from __future__ import annotations

import itertools
import math
from typing import NamedTuple

import naive
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import localsmooth
from localsmooth import cells as ct
from localsmooth import generate
from localsmooth.cells import TABLES
from localsmooth.metric import evaluate as evaluate_mod
from localsmooth.metric import local
from localsmooth.metric.evaluate import evaluate
from localsmooth.solve import newton, terms

ALL_CODES = (ct.TRIANGLE, ct.QUAD, ct.TETRA, ct.HEX, ct.HEX_BOUND, ct.WEDGE, ct.PYRAMID)
DIM = {ct.TRIANGLE: 2, ct.QUAD: 2, ct.TETRA: 3, ct.HEX: 3, ct.HEX_BOUND: 3, ct.WEDGE: 3, ct.PYRAMID: 3}
S2, S3 = math.sqrt(2.0), math.sqrt(3.0)

HYP = settings(max_examples=40, deadline=None, derandomize=True,
               suppress_health_check=[HealthCheck.too_slow])


# ----------------------------------------------------------------------------
# helpers


def rotation(dim, angles):
    """Proper rotation: one angle in 2D, three Euler angles (z-y-z) in 3D."""
    def rz(a):
        c, s = math.cos(a), math.sin(a)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def ry(a):
        c, s = math.cos(a), math.sin(a)
        return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])

    if dim == 2:
        return rz(angles[0])[:2, :2]
    return rz(angles[0]) @ ry(angles[1]) @ rz(angles[2])


def run_evaluate(points, conn, ctype, theta, v):
    """The evaluation kernel on raw arrays (per-cell ``theta``, ``v``)."""
    conn = np.ascontiguousarray(conn, dtype=np.int64)
    ctype = np.ascontiguousarray(ctype, dtype=np.int64)
    m = conn.shape[0]
    th = np.broadcast_to(np.asarray(theta, float), (m,)).copy()
    vv = np.broadcast_to(np.asarray(v, float), (m,)).copy()
    dim = points.shape[1]
    return evaluate(np.ascontiguousarray(points, dtype=float), conn, ctype, dim, th, vv)


def single_cell(code):
    """Connectivity and type of a one-cell mesh whose points are the cell's vertices."""
    nv = naive.N_VERTICES[code]
    return np.arange(nv, dtype=np.int64)[None, :], np.array([code], np.int64)


def oracle_cells(points, conn, ctype, theta, v):
    """Oracle per-cell values as arrays, in the order of :class:`CellValues`."""
    th = np.broadcast_to(theta, (len(conn),))
    vv = np.broadcast_to(v, (len(conn),))
    rows = [naive.cell_values(points, conn[c], int(ctype[c]), float(th[c]), float(vv[c])) for c in range(len(conn))]
    return [np.array([r[k] for r in rows]) for k in range(6)]


def all_dets(points, conn, ctype):
    return np.array([naive.det(S) for c in range(len(conn))
                     for S in naive.S_matrices(points, conn[c], int(ctype[c]))])


# ----------------------------------------------------------------------------
# small 3D meshes (meshio / VTK vertex order)


def box_points(nx, ny, nz):
    """Grid points of ``[0, nx] x [0, ny] x [0, nz]`` with unit spacing, x fastest."""
    return np.array([(i, j, k) for k in range(nz + 1) for j in range(ny + 1) for i in range(nx + 1)], float)


def _vid(nx, ny):
    return lambda i, j, k: i + (nx + 1) * (j + (ny + 1) * k)


# local hex vertex -> offset in the cube (VTK order: bottom 0-3 counter-clockwise, top 4-7)
HEX_OFFSETS = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)]


def _cubes(nx, ny, nz):
    vid = _vid(nx, ny)
    for k in range(nz):
        for j in range(ny):
            for i in range(nx):
                yield {off: vid(i + off[0], j + off[1], k + off[2]) for off in HEX_OFFSETS}


def _oriented(points, cell, code, flip):
    """``cell`` or its mirror ``cell[flip]``, whichever has positive measure (oracle)."""
    cell = list(cell)
    dsum = sum(naive.det(S) for S in naive.S_matrices(points, cell, code))
    return cell if dsum > 0 else [cell[f] for f in flip]


def hex_mesh(nx, ny, nz):
    pts = box_points(nx, ny, nz)
    cells = [[c[o] for o in HEX_OFFSETS] for c in _cubes(nx, ny, nz)]
    return pts, {"hexahedron": np.array(cells)}


def tet_mesh(nx, ny, nz):
    """6 tetrahedra per cube (Kuhn subdivision along the main diagonal), all positive."""
    pts = box_points(nx, ny, nz)
    cells = []
    for c in _cubes(nx, ny, nz):
        for perm in itertools.permutations(range(3)):
            p = [0, 0, 0]
            verts = [c[tuple(p)]]
            for ax in perm:
                p[ax] = 1
                verts.append(c[tuple(p)])
            cells.append(_oriented(pts, verts, ct.TETRA, [0, 2, 1, 3]))
    return pts, {"tetra": np.array(cells)}


def _cube_wedges(c):
    a, b, cc, d = c[(0, 0, 0)], c[(1, 0, 0)], c[(1, 1, 0)], c[(0, 1, 0)]
    A, B, C, D = c[(0, 0, 1)], c[(1, 0, 1)], c[(1, 1, 1)], c[(0, 1, 1)]
    # bottom triangles counter-clockwise seen from above, the top ones above them
    return [[a, b, cc, A, B, C], [a, cc, d, A, C, D]]


def wedge_mesh(nx, ny, nz):
    pts = box_points(nx, ny, nz)
    cells = [w for c in _cubes(nx, ny, nz) for w in _cube_wedges(c)]
    return pts, {"wedge": np.array(cells)}


HEX_FACES = [(0, 1, 2, 3), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]


def _cube_pyramids(pts, c, centre):
    loc = [c[o] for o in HEX_OFFSETS]
    return [_oriented(pts, [loc[f] for f in face] + [centre], ct.PYRAMID, [0, 3, 2, 1, 4]) for face in HEX_FACES]


def pyramid_mesh(nx, ny, nz):
    """6 pyramids per cube, apex at the cube's centre (an extra node)."""
    pts = box_points(nx, ny, nz)
    cubes = list(_cubes(nx, ny, nz))
    centres = np.array([np.mean([pts[v] for v in c.values()], axis=0) for c in cubes])
    pts = np.vstack([pts, centres])
    n0 = len(pts) - len(cubes)
    cells = [p for q, c in enumerate(cubes) for p in _cube_pyramids(pts, c, n0 + q)]
    return pts, {"pyramid": np.array(cells)}


def mixed_mesh_3d():
    """Three cubes in a row: a hexahedron, two wedges, six pyramids around a centre
    node, and two tetrahedra capping the wedges (conforming where cells meet)."""
    pts = box_points(3, 1, 1)
    cubes = list(_cubes(3, 1, 1))
    hexes = [[cubes[0][o] for o in HEX_OFFSETS]]
    wedges = _cube_wedges(cubes[1])
    centre = np.mean([pts[v] for v in cubes[2].values()], axis=0)
    caps = np.array([[1.6, 0.35, 1.8], [1.4, 0.65, 1.8]])
    pts = np.vstack([pts, centre, caps])
    nc, n_cap = len(pts) - 3, len(pts) - 2
    pyramids = _cube_pyramids(pts, cubes[2], nc)
    tets = [_oriented(pts, [w[3], w[4], w[5], n_cap + t], ct.TETRA, [0, 2, 1, 3]) for t, w in enumerate(wedges)]
    return pts, [("hexahedron", np.array(hexes)), ("wedge", np.array(wedges)),
                 ("pyramid", np.array(pyramids)), ("tetra", np.array(tets))]


def mixed_mesh_2d():
    """A 3x3 quad grid with every other quad split into two triangles."""
    pts, quads = generate.rectangle_quads(3, 3)
    split = np.arange(len(quads)) % 2 == 0
    tris = np.concatenate([quads[split][:, [0, 1, 2]], quads[split][:, [0, 2, 3]]])
    return pts, [("quad", quads[~split]), ("triangle", tris)]


def perturbed_3d(pts, amplitude, seed):
    rng = np.random.default_rng(seed)
    return pts + rng.uniform(-amplitude, amplitude, pts.shape)


def mesh_case(name, mirror=False):
    """``(points, cells, hex_rule, edge length)`` of a small perturbed valid mesh; with
    ``mirror`` the points are reflected (x -> -x), so every cell is given negatively
    oriented and the model has to reverse the vertex order of each type."""
    pts, cells, rule, L = _mesh_case(name)
    if mirror:
        pts = pts * np.r_[-1.0, np.ones(pts.shape[1] - 1)]
    return pts, cells, rule, L


def _mesh_case(name):
    if name == "triangle":
        p, c = generate.rectangle_triangles(4, 4)
        return generate.perturb(p, 0.05, generate.boundary_mask_rectangle(p), seed=1), c, "corner", 0.25
    if name == "quad":
        p, c = generate.rectangle_quads(4, 3)
        return generate.perturb(p, 0.06, generate.boundary_mask_rectangle(p), seed=2), c, "corner", 0.25
    if name == "mixed2d":
        p, c = mixed_mesh_2d()
        return generate.perturb(p, 0.06, generate.boundary_mask_rectangle(p), seed=3), c, "corner", 1 / 3
    if name == "tetra":
        p, c = tet_mesh(2, 2, 2)
        return perturbed_3d(p, 0.1, 4), c, "corner", 1.0
    if name in ("hex", "hex_bound"):
        p, c = hex_mesh(2, 2, 2)
        return perturbed_3d(p, 0.15, 5), c, ("bound" if name == "hex_bound" else "corner"), 1.0
    if name == "wedge":
        p, c = wedge_mesh(2, 2, 2)
        return perturbed_3d(p, 0.1, 6), c, "corner", 1.0
    if name == "pyramid":
        p, c = pyramid_mesh(2, 1, 1)
        return perturbed_3d(p, 0.06, 7), c, "corner", 1.0
    if name in ("hex3", "hex_wedge"):  # eight nodes in eight cells; in hex_wedge the middle cube is two wedges
        p, c = hex_mesh(3, 3, 3)
        if name == "hex_wedge":
            h = c["hexahedron"]
            mid = h[13]
            assert np.allclose(p[mid].mean(axis=0), 0.5 * p.max(axis=0))
            c = {"hexahedron": np.delete(h, 13, axis=0), "wedge": mid[[[0, 1, 2, 4, 5, 6], [0, 2, 3, 4, 6, 7]]]}
        return perturbed_3d(p, 0.15, 9), c, "corner", 1.0
    if name in ("mixed3d", "mixed3d_bound"):
        p, c = mixed_mesh_3d()
        return perturbed_3d(p, 0.08, 8), c, ("bound" if name == "mixed3d_bound" else "corner"), 1.0
    raise ValueError(name)


MESHES = ("triangle", "quad", "mixed2d", "tetra", "hex", "hex_bound", "wedge", "pyramid", "mixed3d",
          "mixed3d_bound")


class Case(NamedTuple):
    """A small mesh as the kernels see it. ``Smoother`` may renumber nodes and cells
    internally (``node_order``); ``x``, ``conn``, ``ctype``, ``theta`` and ``v`` are in the
    numbering of ``sm.topology``, so the oracle sees exactly what the kernels see."""

    sm: object
    x: np.ndarray
    conn: np.ndarray
    ctype: np.ndarray
    theta: np.ndarray
    v: np.ndarray
    L: float  # edge length

    @property
    def dim(self):
        return self.x.shape[1]


def smoother_case(name, seed=0, mirror=False) -> Case:
    pts, cells, rule, L = mesh_case(name, mirror)
    sm = localsmooth.Smoother(pts, cells, hex_rule=rule)
    m = sm.model
    order = getattr(sm, "node_order", np.arange(m.n_points))
    x = np.ascontiguousarray(m.points[order], dtype=float)
    conn, ctype = sm.topology.conn, sm.topology.ctype
    dets = all_dets(x, conn, ctype)
    assert np.all(dets > 0), (
        f"{name} (mirror={mirror}): the model's cells are not all positively oriented (flipped: {m.flipped})")
    rng = np.random.default_rng(100 + seed)
    theta = rng.uniform(0.0, 0.9, m.n_cells)
    v = np.mean(dets) * rng.uniform(0.5, 2.0, m.n_cells)
    return Case(sm, x, conn, ctype, theta, v, L)


# ----------------------------------------------------------------------------
# reference cells and weights


EDGES = {
    ct.TRIANGLE: [(0, 1), (1, 2), (2, 0)],
    ct.QUAD: [(0, 1), (1, 2), (2, 3), (3, 0)],
    ct.TETRA: list(itertools.combinations(range(4), 2)),
    ct.HEX: [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)],
    ct.WEDGE: [(0, 1), (1, 2), (2, 0), (3, 4), (4, 5), (5, 3), (0, 3), (1, 4), (2, 5)],
    ct.PYRAMID: [(0, 1), (1, 2), (2, 3), (3, 0), (0, 4), (1, 4), (2, 4), (3, 4)],
}
EDGES[ct.HEX_BOUND] = EDGES[ct.HEX]


def _tet_volume(a, b, c, d):
    return abs(naive.det(np.column_stack([b - a, c - a, d - a]))) / 6.0


def _measure_by_decomposition(code):
    """Measure of the reference cell from its vertices, by simplex decomposition."""
    r = np.asarray(ct.REFERENCE_VERTICES[code], float)
    if code == ct.TRIANGLE:
        return abs(naive.det(np.column_stack([r[1] - r[0], r[2] - r[0]]))) / 2
    if code == ct.QUAD:
        return sum(abs(naive.det(np.column_stack([r[i] - r[0], r[i + 1] - r[0]]))) / 2 for i in (1, 2))
    if code == ct.TETRA:
        return _tet_volume(*r)
    if code == ct.PYRAMID:
        return _tet_volume(r[0], r[1], r[2], r[4]) + _tet_volume(r[0], r[2], r[3], r[4])
    if code == ct.WEDGE:
        return _tet_volume(r[0], r[1], r[2], r[3]) + _tet_volume(r[1], r[2], r[3], r[4]) + _tet_volume(r[2], r[3], r[4], r[5])
    # hexahedron: the 6 Kuhn tetrahedra of the unit cube
    idx = {tuple(int(t) for t in v): k for k, v in enumerate(r)}
    total = 0.0
    for perm in itertools.permutations(range(3)):
        p = [0, 0, 0]
        vs = [r[idx[tuple(p)]]]
        for ax in perm:
            p[ax] = 1
            vs.append(r[idx[tuple(p)]])
        total += _tet_volume(*vs)
    return total


@pytest.mark.parametrize("code", ALL_CODES)
def test_reference_cells_have_unit_edges_and_the_stated_measures(code):
    r = np.asarray(ct.REFERENCE_VERTICES[code], float)
    assert r.shape == (naive.N_VERTICES[code], DIM[code])
    for a, b in EDGES[code]:
        assert np.linalg.norm(r[a] - r[b]) == pytest.approx(1.0, rel=1e-14)
    assert _measure_by_decomposition(code) == pytest.approx(naive.REFERENCE_MEASURE[code], rel=1e-14)
    # the kernels' weights: sigma_q = |reference cell| / n_q
    n_q = len(ct.quadrature_columns(code))
    assert TABLES.n_q[code] == n_q
    assert TABLES.sigma[code] == pytest.approx(naive.REFERENCE_MEASURE[code] / n_q, rel=1e-14)


def test_number_of_quadrature_points():
    expected = {ct.TRIANGLE: 1, ct.QUAD: 4, ct.TETRA: 1, ct.HEX: 8, ct.HEX_BOUND: 64, ct.WEDGE: 6, ct.PYRAMID: 8}
    for code, n in expected.items():
        assert len(ct.quadrature_columns(code)) == n


# ----------------------------------------------------------------------------
# ideal cells


@pytest.mark.parametrize("code", ALL_CODES)
def test_ideal_reference_cell_has_quality_one(code):
    ref = np.asarray(ct.REFERENCE_VERTICES[code], float)
    n = DIM[code]
    for S in naive.S_matrices(ref, range(len(ref)), code):
        np.testing.assert_allclose(S, np.eye(n), atol=1e-14)
        for theta in (0.0, 0.4, 0.9):
            assert naive.q_theta(S, theta, 1.0) == pytest.approx(1.0, rel=1e-14)
    conn, ctype = single_cell(code)
    meas = naive.REFERENCE_MEASURE[code]
    for theta in (0.0, 0.4, 0.9):
        vals = run_evaluate(ref, conn, ctype, theta, 1.0)
        assert vals.q_theta[0] == pytest.approx(1.0, rel=1e-13)
        assert vals.q_0[0] == pytest.approx(1.0, rel=1e-13)
        assert vals.det_min[0] == pytest.approx(1.0, rel=1e-13)
        assert vals.n_inverted[0] == 0
        assert vals.energy[0] == pytest.approx(meas, rel=1e-13)  # sum_q sigma_q * 1
        assert vals.det_sum[0] == pytest.approx(meas, rel=1e-13)


@pytest.mark.parametrize("code", ALL_CODES)
def test_moved_ideal_cell_has_quality_one_with_its_own_size(code):
    """A rotated, translated, scaled ideal cell: Q_0 = 1, and Q_theta = 1 for v = s^n."""
    ref = np.asarray(ct.REFERENCE_VERTICES[code], float)
    n = DIM[code]
    R = rotation(n, (0.7, -1.1, 2.3))
    s = 2.5
    pts = s * ref @ R.T + np.arange(1, n + 1) * 3.0
    conn, ctype = single_cell(code)
    for S in naive.S_matrices(pts, range(len(pts)), code):
        np.testing.assert_allclose(S, s * R, atol=1e-13)
    vals = run_evaluate(pts, conn, ctype, 0.6, s ** n)
    assert vals.q_0[0] == pytest.approx(1.0, rel=1e-12)
    assert vals.q_theta[0] == pytest.approx(1.0, rel=1e-12)
    assert vals.det_sum[0] == pytest.approx(s ** n * naive.REFERENCE_MEASURE[code], rel=1e-12)
    # with the wrong size the dilation term is > 1: mu = (s^n + s^-n) / 2
    vals1 = run_evaluate(pts, conn, ctype, 0.6, 1.0)
    assert 1.0 / vals1.q_theta[0] == pytest.approx(0.4 + 0.6 * 0.5 * (s ** n + s ** -n), rel=1e-12)


# ----------------------------------------------------------------------------
# invariances


@HYP
@given(
    code=st.sampled_from(ALL_CODES),
    seed=st.integers(0, 10_000),
    angles=st.tuples(*[st.floats(-math.pi, math.pi)] * 3),
    scale=st.floats(0.05, 20.0),
    shift=st.tuples(*[st.floats(-100.0, 100.0)] * 3),
)
def test_beta_invariant_under_rotation_translation_and_scaling(code, seed, angles, scale, shift):
    n = DIM[code]
    rng = np.random.default_rng(seed)
    ref = np.asarray(ct.REFERENCE_VERTICES[code], float)
    pts = ref + rng.uniform(-0.12, 0.12, ref.shape)
    R = rotation(n, angles)
    moved = scale * pts @ R.T + np.array(shift[:n])
    cells = range(len(ref))
    S0 = naive.S_matrices(pts, cells, code)
    S1 = naive.S_matrices(moved, cells, code)
    for A, B in zip(S0, S1):
        assert naive.det(A) > 0
        assert naive.beta(B) == pytest.approx(naive.beta(A), rel=1e-9)
        # and mu is unchanged only if the target size scales with the cell
        assert naive.mu(B, scale ** n) == pytest.approx(naive.mu(A, 1.0), rel=1e-9)
    conn, ctype = single_cell(code)
    a = run_evaluate(pts, conn, ctype, 0.5, 1.0)
    b = run_evaluate(moved, conn, ctype, 0.5, scale ** n)
    assert b.q_0[0] == pytest.approx(a.q_0[0], rel=1e-9)
    assert b.q_theta[0] == pytest.approx(a.q_theta[0], rel=1e-9)


@HYP
@given(n=st.sampled_from((2, 3)), seed=st.integers(0, 10_000), scale=st.floats(0.1, 10.0))
def test_mu_is_not_scale_invariant(n, seed, scale):
    rng = np.random.default_rng(seed)
    S = np.eye(n) + rng.uniform(-0.3, 0.3, (n, n))
    d = naive.det(S)
    assert d > 0
    v = d  # S has the target size: mu = 1
    assert naive.mu(S, v) == pytest.approx(1.0, rel=1e-14)
    # scaling S by s multiplies det S by s^n: mu = (s^n + s^-n) / 2, > 1 unless s = 1
    assert naive.mu(scale * S, v) == pytest.approx(0.5 * (scale ** n + scale ** -n), rel=1e-12)
    if abs(scale - 1.0) > 1e-3:
        assert naive.mu(scale * S, v) > 1.0 + 1e-7
    # beta is, and mu is invariant under rotation
    R = rotation(n, (0.3, 1.2, -0.4))
    assert naive.mu(R @ S, v) == pytest.approx(1.0, rel=1e-12)
    assert naive.beta(scale * R @ S) == pytest.approx(naive.beta(S), rel=1e-12)


# ----------------------------------------------------------------------------
# closed forms of the paper, section 3.1


def _random_simplex(rng, n):
    while True:
        p = rng.uniform(-1.0, 1.0, (n + 1, n))
        M = np.column_stack([p[k] - p[0] for k in range(1, n + 1)])
        d = naive.det(M)
        if abs(d) > 0.05:
            if d < 0:
                p[[1, 2]] = p[[2, 1]]
            return p


@HYP
@given(seed=st.integers(0, 100_000), theta=st.floats(0.0, 0.99))
def test_triangle_closed_forms(seed, theta):
    rng = np.random.default_rng(seed)
    p = _random_simplex(rng, 2) * rng.uniform(0.2, 3.0)
    (x0, y0), (x1, y1), (x2, y2) = p
    A = 0.5 * ((x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0))
    l2 = sum(float(np.sum((p[a] - p[b]) ** 2)) for a, b in ((0, 1), (1, 2), (2, 0)))
    (S,) = naive.S_matrices(p, [0, 1, 2], ct.TRIANGLE)
    assert naive.det(S) == pytest.approx(4 * A / S3, rel=1e-12)
    assert naive.frobenius2(S) == pytest.approx(2.0 / 3.0 * l2, rel=1e-12)
    Q0 = 4 * S3 * A / l2
    E = (1 - theta) * l2 / (4 * S3 * A) + theta / 2 * (S3 / (4 * A) + 4 * A / S3)  # v = 1
    assert 1.0 / naive.beta(S) == pytest.approx(Q0, rel=1e-12)
    assert naive.e_theta(S, theta, 1.0) == pytest.approx(E, rel=1e-12)
    vals = run_evaluate(p, [[0, 1, 2]], [ct.TRIANGLE], theta, 1.0)
    assert vals.q_0[0] == pytest.approx(Q0, rel=1e-11)
    assert vals.q_theta[0] == pytest.approx(1.0 / E, rel=1e-11)
    assert vals.energy[0] == pytest.approx(S3 / 4 * E, rel=1e-11)
    assert vals.det_sum[0] == pytest.approx(A, rel=1e-11)  # sigma det S = (sqrt3/4)(4A/sqrt3)


@HYP
@given(seed=st.integers(0, 100_000), theta=st.floats(0.0, 0.99))
def test_tetrahedron_closed_forms(seed, theta):
    rng = np.random.default_rng(seed)
    p = _random_simplex(rng, 3) * rng.uniform(0.2, 3.0)
    V = naive.det(np.column_stack([p[1] - p[0], p[2] - p[0], p[3] - p[0]])) / 6.0
    l2 = sum(float(np.sum((p[a] - p[b]) ** 2)) for a, b in itertools.combinations(range(4), 2))
    (S,) = naive.S_matrices(p, [0, 1, 2, 3], ct.TETRA)
    assert naive.det(S) == pytest.approx(6 * S2 * V, rel=1e-12)
    assert naive.frobenius2(S) == pytest.approx(0.5 * l2, rel=1e-12)
    eta = 12 * (3 * V) ** (2.0 / 3.0) / l2
    Q0 = 1.0 / naive.beta(S)
    assert eta == pytest.approx(Q0 ** (2.0 / 3.0), rel=1e-12)
    E = (1 - theta) * (l2 / 6) ** 1.5 / (6 * S2 * V) + theta / 2 * (1 / (6 * S2 * V) + 6 * S2 * V)
    assert naive.e_theta(S, theta, 1.0) == pytest.approx(E, rel=1e-12)
    vals = run_evaluate(p, [[0, 1, 2, 3]], [ct.TETRA], theta, 1.0)
    assert vals.q_0[0] ** (2.0 / 3.0) == pytest.approx(eta, rel=1e-11)
    assert vals.q_theta[0] == pytest.approx(1.0 / E, rel=1e-11)
    assert vals.energy[0] == pytest.approx(S2 / 12 * E, rel=1e-11)
    assert vals.det_sum[0] == pytest.approx(V, rel=1e-11)  # (sqrt2/12)(6 sqrt2 V)


# ----------------------------------------------------------------------------
# equivalence with MFEM's TMOP metrics (v = 1)
#
# Checked against the metric comments in MFEM's fem/tmop.hpp (T is the
# target-to-physical Jacobian, our S = J W^{-1} with the ideal cell as target,
# |T| the Frobenius norm, tau = det T):
#   mu_2   (2D shape, "W = 0.5|J|^2 / det(J) - 1")                    -> beta = mu_2 + 1
#   mu_56  (2D area,  "W = 0.5(det(J) + 1/det(J)) - 1")               -> mu   = mu_56 + 1
#   mu_304 (3D shape, "W = |J|^3 / 3^(3/2) / det(J) - 1", = (I1b/3)^(3/2) - 1)
#                                                                      -> beta = mu_304 + 1
#   mu_316 (3D volume, "W = 0.5(det(J) + 1/det(J)) - 1")              -> mu   = mu_316 + 1
# so E_theta = (1 - theta)(mu_a + 1) + theta (mu_b + 1) with (a, b) = (2, 56) or (304, 316).


def mu_2(T):
    return float(np.sum(T * T)) / (2.0 * np.linalg.det(T)) - 1.0


def mu_56(T):
    t = np.linalg.det(T)
    return 0.5 * (t + 1.0 / t) - 1.0


def mu_304(T):
    return (float(np.sum(T * T)) / 3.0) ** 1.5 / np.linalg.det(T) - 1.0


mu_316 = mu_56


def positive_matrix(rng, n, spread):
    T = rng.uniform(-spread, spread, (n, n)) + np.eye(n)
    if np.linalg.det(T) < 0:
        T[:, 0] *= -1
    return T


@HYP
@given(n=st.sampled_from((2, 3)), seed=st.integers(0, 100_000), spread=st.floats(0.05, 3.0),
       theta=st.floats(0.0, 0.99), sigma=st.floats(0.01, 2.0))
def test_tmop_equivalence(n, seed, spread, theta, sigma):
    rng = np.random.default_rng(seed)
    T = positive_matrix(rng, n, spread)
    tau = np.linalg.det(T)
    assume(tau > 1e-3)
    shape, size = (mu_2, mu_56) if n == 2 else (mu_304, mu_316)
    E = (1 - theta) * (shape(T) + 1) + theta * (size(T) + 1)
    assert naive.beta(T) == pytest.approx(shape(T) + 1, rel=1e-11)
    assert naive.mu(T, 1.0) == pytest.approx(size(T) + 1, rel=1e-11)
    assert naive.e_theta(T, theta, 1.0) == pytest.approx(E, rel=1e-11)
    # the package's scalar functions of (tr, det)
    tr = float(np.sum(T * T))
    assert local.point_distortion(tr, tau, n) == pytest.approx(shape(T) + 1, rel=1e-11)
    assert local.point_energy(tr, tau, n, theta, 1.0) == pytest.approx(E, rel=1e-11)
    ca, ck, cl = sigma * (1 - theta), sigma * theta / 2, sigma * theta / 2
    assert local.weighted_energy(tr, tau, n, ca, ck, cl) == pytest.approx(sigma * E, rel=1e-11)


# ----------------------------------------------------------------------------
# scalar kernels: complex-step derivatives of the oracle and Taylor tests


def _cs_derivatives(f, x0, scale):
    """Complex-step gradient (exact to round-off: ``Im f(x + i h e_k) / h``) and the
    Hessian as fourth-order central differences of that gradient (step ``1e-3 scale``)."""
    n = x0.size
    hc = 1e-20 * scale
    e = np.eye(n)

    def grad(x):
        return np.array([np.imag(f(x + 1j * hc * e[k])) / hc for k in range(n)])

    s = 1e-3 * scale
    H = np.column_stack([
        (8 * (grad(x0 + s * e[l]) - grad(x0 - s * e[l])) - (grad(x0 + 2 * s * e[l]) - grad(x0 - 2 * s * e[l])))
        / (12 * s)
        for l in range(n)
    ])
    return grad(x0), 0.5 * (H + H.T)


def _slope(ts, rs):
    return np.polyfit(np.log(ts), np.log(rs), 1)[0]


@pytest.mark.parametrize("n", (2, 3))
@pytest.mark.parametrize("theta", (0.0, 0.3, 0.8, 0.97))
@pytest.mark.parametrize("seed", (0, 1, 2))
def test_weighted_derivs_taylor(n, theta, seed):
    rng = np.random.default_rng(1000 * n + seed)
    S = positive_matrix(rng, n, 0.6)
    while naive.det(S) < 0.05:
        S = positive_matrix(rng, n, 0.6)
    h = rng.normal(size=n)
    sigma, v = rng.uniform(0.05, 1.0), rng.uniform(0.3, 3.0)
    ca, ck, cl = sigma * (1 - theta), sigma * theta * v / 2, sigma * theta / (2 * v)
    a, b, gam, d = naive.frobenius2(S), S @ h, float(h @ h), naive.det(S)
    c = naive.cofactor(S) @ h

    def E(delta):
        return sigma * naive.e_theta(S + np.outer(delta, h), theta, v)

    # the rank-one structure the kernels rely on (docs/design.md section 2)
    delta = rng.normal(size=n) * 0.1
    Sd = S + np.outer(delta, h)
    assert naive.det(Sd) == pytest.approx(d + c @ delta, rel=1e-12, abs=1e-14)
    assert naive.frobenius2(Sd) == pytest.approx(a + 2 * b @ delta + gam * delta @ delta, rel=1e-12)

    if n == 2:
        e0, g0, g1, h00, h01, h11 = local.weighted_derivs_2d(a, b[0], b[1], gam, d, c[0], c[1], ca, ck, cl)
        g = np.array([g0, g1])
        H = np.array([[h00, h01], [h01, h11]])
    else:
        out = local.weighted_derivs_3d(a, b[0], b[1], b[2], gam, d, c[0], c[1], c[2], ca, ck, cl)
        e0, g = out[0], np.array(out[1:4])
        h00, h01, h02, h11, h12, h22 = out[4:]
        H = np.array([[h00, h01, h02], [h01, h11, h12], [h02, h12, h22]])
    assert e0 == pytest.approx(E(np.zeros(n)), rel=1e-12)
    assert local.weighted_energy(a, d, n, ca, ck, cl) == pytest.approx(e0, rel=1e-13)
    # against complex-step derivatives of the oracle (gradient exact to round-off)
    scale = math.sqrt(a / gam)
    g_cs, H_cs = _cs_derivatives(E, np.zeros(n), scale)
    assert np.linalg.norm(g - g_cs) <= 1e-12 * (np.linalg.norm(g) + e0 / scale), (g, g_cs)
    assert np.linalg.norm(H - H_cs) <= 1e-7 * (np.linalg.norm(H) + e0 / scale ** 2), (H, H_cs)
    E0 = E(np.zeros(n))
    for _ in range(3):
        p = rng.normal(size=n)
        p /= np.linalg.norm(p)
        # first step: |delta h^T| = 5% of |S|, and det S stays above half its value
        t0 = 0.05 * math.sqrt(a) / math.sqrt(gam)
        if abs(c @ p) > 0:
            t0 = min(t0, 0.5 * d / abs(c @ p))
        ts = t0 / 2.0 ** np.arange(7)
        r1, r2 = [], []
        for t in ts:
            Et = E(t * p)
            lin = E0 + t * (g @ p)
            r1.append(abs(Et - lin))
            r2.append(abs(Et - lin - 0.5 * t * t * (p @ H @ p)))
        assert abs(_slope(ts, r1) - 2.0) < 0.2, (r1, theta)
        assert abs(_slope(ts, r2) - 3.0) < 0.2, (r2, theta)


# ----------------------------------------------------------------------------
# the node patch kernels


def _node_terms(case, x, i, cp, buf):
    topo = case.sm.topology
    if case.dim == 2:
        m, e, g0, g1, h00, h01, h11 = terms.node_terms_2d(i, x, topo, TABLES, cp, buf, 0.0, case.sm.family)
        return m, e, np.array([g0, g1]), np.array([[h00, h01], [h01, h11]])
    m, e, g0, g1, g2, h00, h01, h02, h11, h12, h22 = terms.node_terms_3d(i, x, topo, TABLES, cp, buf, 0.0,
                                                                         case.sm.family)
    return m, e, np.array([g0, g1, g2]), np.array([[h00, h01, h02], [h01, h11, h12], [h02, h12, h22]])


def _kernel_inputs(case):
    cp = evaluate_mod.cell_params(case.theta, case.v, TABLES.sigma[case.ctype])
    return cp, terms.term_buffers(case.sm._max_pts)


def _test_nodes(case):
    """The 4 nodes in the most cells (interior nodes) and the first, middle and last node."""
    n = len(case.x)
    incidences = np.bincount(case.conn[case.conn >= 0], minlength=n)
    picks = list(np.argsort(-incidences, kind="stable")[:4]) + [0, n // 2, n - 1]
    return sorted(set(int(i) for i in picks))


@pytest.mark.parametrize("mirror", (False, True))
@pytest.mark.parametrize("name", MESHES)
def test_node_terms_match_the_oracle(name, mirror):
    case = smoother_case(name, mirror=mirror)
    x, conn, ctype, theta, v, L, dim = case.x, case.conn, case.ctype, case.theta, case.v, case.L, case.dim
    cp, buf = _kernel_inputs(case)
    rng = np.random.default_rng(7)
    cut = 0
    for i in _test_nodes(case):
        m, E, g, H = _node_terms(case, x, i, cp, buf)
        assert m == naive.node_point_count(conn, ctype, i)
        E_inv = naive.node_energy(x, conn, ctype, i, theta, v, involving_only=True)
        E_all = naive.node_energy(x, conn, ctype, i, theta, v)
        assert E == pytest.approx(E_inv, rel=1e-11)

        def f(p, i=i):
            y = x.astype(complex)
            y[i] += p
            return naive.node_energy(y, conn, ctype, i, theta, v)

        g_fd, H_fd = _cs_derivatives(f, np.zeros(dim), L)
        assert np.linalg.norm(g - g_fd) <= 1e-12 * (np.linalg.norm(g) + E_all / L), (i, g, g_fd)
        assert np.linalg.norm(H - H_fd) <= 1e-7 * (np.linalg.norm(H) + E_all / L ** 2), (i, H, H_fd)
        # energy differences, and the exact patch energy from the stored terms
        delta = rng.uniform(-0.02, 0.02, dim) * L
        y = x.copy()
        y[i] += delta
        _, E1, _, _ = _node_terms(case, y, i, cp, np.empty_like(buf))
        dE = naive.node_energy(y, conn, ctype, i, theta, v) - E_all
        assert E1 - E == pytest.approx(dE, rel=1e-8, abs=1e-12 * E_all)
        p = np.zeros(3)
        p[:dim] = delta
        pv = newton.patch_value(buf, m, dim, p[0], p[1], p[2], 0.0)
        assert pv == pytest.approx(naive.node_energy(y, conn, ctype, i, theta, v, involving_only=True), rel=1e-11)
        # the line search's first trial: the cap of first_step and the energy there in one
        # pass, for a step the cap leaves whole and one it cuts (a move of 2 patch sizes)
        prm = newton.sweep_params(0.9, 0.0)
        for q in (p, p * (2.0 * L / np.linalg.norm(p))):
            t, et = newton.first_trial(buf, m, dim, q[0], q[1], q[2], prm, 0.0)
            assert t == newton.first_step(buf, m, dim, q[0], q[1], q[2], prm, 0.0)
            if t == 1.0:  # the energy at the full step comes with it
                assert et == pytest.approx(newton.patch_value(buf, m, dim, *q, 0.0), rel=1e-13)
            else:  # where the cap binds it is left to the line search
                assert np.isnan(et)
            yt = x.copy()
            yt[i] += q[:dim]
            if np.any(all_dets(yt, conn, ctype) <= 0):
                assert t < 1.0
                cut += 1
            yt[i] = x[i] + t * q[:dim]
            assert np.all(all_dets(yt, conn, ctype) > 0)
    assert cut > 0  # the long step inverted a cell at some node, and was cut


@pytest.mark.parametrize("name", ("quad", "hex", "tetra", "mixed3d"))
def test_node_terms_with_coefficients_per_type(name):
    """With one ``theta`` and ``v`` for the whole mesh the coefficients are kept per cell
    type (``cell_params(..., ctype=...)``), and a single-type mesh takes the node terms'
    own path (for hexahedra without the dispatch per cell): the same terms, value,
    gradient and Hessian as with the coefficients stored per cell."""
    case = smoother_case(name)
    n = len(case.ctype)
    theta, v = np.full(n, 0.3), np.full(n, float(np.mean(case.v)))
    sig = TABLES.sigma[case.ctype]
    per_cell = evaluate_mod.cell_params(theta, v, sig)
    per_type = evaluate_mod.cell_params(theta, v, sig, ctype=case.ctype)
    assert per_cell.one_type < 0
    assert per_type.one_type == (case.ctype[0] if len(set(case.ctype)) == 1 else -1)
    for i in _test_nodes(case):
        buf1, buf2 = terms.term_buffers(case.sm._max_pts), terms.term_buffers(case.sm._max_pts)
        m1, e1, g1, H1 = _node_terms(case, case.x, i, per_cell, buf1)
        m2, e2, g2, H2 = _node_terms(case, case.x, i, per_type, buf2)
        assert m1 == m2 == naive.node_point_count(case.conn, case.ctype, i)
        assert e2 == pytest.approx(e1, rel=1e-14)
        np.testing.assert_allclose(g2, g1, rtol=1e-13, atol=1e-13 * np.abs(g1).max())
        np.testing.assert_allclose(H2, H1, rtol=1e-13, atol=1e-13 * np.abs(H1).max())
        rows = [terms.ROW_D, terms.ROW_C0, terms.ROW_C1, terms.ROW_CL]
        rows += [terms.ROW_C2, terms.ROW_A, terms.ROW_B0, terms.ROW_B1, terms.ROW_B2, terms.ROW_GAM, terms.ROW_CA3,
                 terms.ROW_CK, terms.ROW_CA] if case.dim == 3 else [terms.ROW_N0, terms.ROW_NB0, terms.ROW_NB1, terms.ROW_NG]
        np.testing.assert_allclose(buf2[rows, :m2], buf1[rows, :m1], rtol=1e-14)


def _penalised_node_energy(case, x, i, cp, eps):
    """The oracle's penalised energy of the points of node ``i``'s patch that involve it,
    with the kernels' coefficients and each cell's penalty ``eps * es``."""
    total = 0.0
    for c in np.flatnonzero(np.any(case.conn == i, axis=1)):
        code = int(case.ctype[c])
        cell = [int(k) for k in case.conn[c, :TABLES.n_verts[code]]]
        ca, ck, cl = evaluate_mod.coef(cp, c, code)
        Ss = naive.S_matrices(x, cell, code)
        for q in naive._points_involving(cell, code, i):
            total += local.penalised_energy(np.sum(Ss[q] ** 2), np.linalg.det(Ss[q]), case.dim, ca, ck, cl,
                                            eps * cp.es[c])
    return total


@pytest.mark.parametrize("name", MESHES)
def test_penalised_node_terms_match_the_oracle(name):
    """The penalised form (``eps > 0``, untangling) of ``node_terms_2d/3d`` on a patch with
    an inverted cell: its value is the oracle's penalised patch energy, its gradient the
    central differences of that energy and its Hessian the differences of the gradient;
    ``patch_value`` of the stored terms gives the energy of a displaced node."""
    case = smoother_case(name)
    cp, buf = _kernel_inputs(case)
    i = int(np.argmax(np.bincount(case.conn[case.conn >= 0])))  # an interior node
    x = case.x.copy()
    x[i] += 0.9 * case.L * np.array([1.0, -0.7, 0.4][:case.dim])  # folds some of its cells
    assert np.any(all_dets(x, case.conn, case.ctype) <= 0)
    eps = 0.05 * float(np.mean(case.v))
    topo, dim, L = case.sm.topology, case.dim, case.L

    def node_terms(y):
        if dim == 2:
            m, e, g0, g1, h00, h01, h11 = terms.node_terms_2d(i, y, topo, TABLES, cp, buf, eps, case.sm.family)
            return m, e, np.array([g0, g1]), np.array([[h00, h01], [h01, h11]])
        m, e, g0, g1, g2, h00, h01, h02, h11, h12, h22 = terms.node_terms_3d(i, y, topo, TABLES, cp, buf, eps,
                                                                             case.sm.family)
        return m, e, np.array([g0, g1, g2]), np.array([[h00, h01, h02], [h01, h11, h12], [h02, h12, h22]])

    m, E, g, H = node_terms(x)
    assert m == naive.node_point_count(case.conn, case.ctype, i)
    assert E == pytest.approx(_penalised_node_energy(case, x, i, cp, eps), rel=1e-12)
    h = 1e-5 * L
    g_fd, H_fd = np.zeros(dim), np.zeros((dim, dim))
    for j in range(dim):
        yp, ym = x.copy(), x.copy()
        yp[i, j] += h
        ym[i, j] -= h
        g_fd[j] = (_penalised_node_energy(case, yp, i, cp, eps) - _penalised_node_energy(case, ym, i, cp, eps)) / (2 * h)
        H_fd[:, j] = (node_terms(yp)[2] - node_terms(ym)[2]) / (2 * h)
    assert np.linalg.norm(g - g_fd) <= 1e-6 * np.linalg.norm(g), (g, g_fd)
    assert np.linalg.norm(H - H_fd) <= 1e-5 * np.linalg.norm(H), (H, H_fd)
    node_terms(x)  # the buffer holds x's terms again
    delta = np.zeros(3)
    delta[:dim] = 0.1 * L * np.array([-0.3, 0.5, 0.2][:dim])
    y = x.copy()
    y[i] += delta[:dim]
    assert newton.patch_value(buf, m, dim, *delta, eps) == pytest.approx(
        _penalised_node_energy(case, y, i, cp, eps), rel=1e-11)


def _terms_3d(fn, *args):
    m, e, g0, g1, g2, h00, h01, h02, h11, h12, h22 = fn(*args)
    return m, e, np.array([g0, g1, g2]), np.array([[h00, h01, h02], [h01, h11, h12], [h02, h12, h22]])


_HEX_ROWS = [terms.ROW_D, terms.ROW_C0, terms.ROW_C1, terms.ROW_C2, terms.ROW_CL, terms.ROW_A, terms.ROW_B0, terms.ROW_B1,
             terms.ROW_B2, terms.ROW_GAM, terms.ROW_CA3, terms.ROW_CK, terms.ROW_CA]


@pytest.mark.parametrize("mirror", (False, True))
@pytest.mark.parametrize("name", ("hex3", "hex_wedge"))
def test_hex_vector_path_gives_the_node_terms(name, mirror):
    """The vector path of nodes in eight hexahedra (``node_terms_hex8``, used by the
    sweep) against ``node_terms_3d``: the same points (columns of the term buffer, in
    another order), value, gradient and Hessian, in the barrier and the penalised form,
    with the coefficients per cell and per type; ``-1`` for an inverted patch; and ``-2``
    (not taken) where a node's eight cells are not all hexahedra of the corner rule."""
    case = smoother_case(name, mirror=mirror)
    x, topo, theta, v, max_pts = case.x, case.sm.topology, case.theta, case.v, case.sm._max_pts
    n = len(topo.ctype)
    sig = TABLES.sigma[topo.ctype]
    params = [evaluate_mod.cell_params(theta, v, sig),
              evaluate_mod.cell_params(np.full(n, 0.3), np.full(n, float(np.mean(v))), sig, ctype=topo.ctype)]
    eight = np.flatnonzero(np.diff(topo.node_ptr) == terms.HEX_LANES)
    taken = refused = 0
    for i in eight:
        all_hex = bool(np.all(topo.ctype[topo.node_cell[topo.node_ptr[i]:topo.node_ptr[i + 1]]] == ct.HEX))
        for cp in params:
            for eps in (0.0, 0.05 * float(np.mean(v))):
                buf1, buf2 = terms.term_buffers(max_pts), terms.term_buffers(max_pts)
                flat, hb = terms.hex8_view(buf2)
                assert hb.shape == (terms.N_TERMS, terms.HEX_COLS)
                m2, e2, g2, H2 = _terms_3d(terms.node_terms_hex8, i, x, topo, TABLES, cp, flat, hb, eps)
                if not all_hex:
                    assert m2 == -2
                    refused += 1
                    continue
                m1, e1, g1, H1 = _terms_3d(terms.node_terms_3d, i, x, topo, TABLES, cp, buf1, eps,
                                           case.sm.family)
                assert m1 == m2 == 32
                assert e2 == pytest.approx(e1, rel=1e-13)
                np.testing.assert_allclose(g2, g1, rtol=0, atol=1e-13 * np.abs(g1).max())
                np.testing.assert_allclose(H2, H1, rtol=0, atol=1e-13 * np.abs(H1).max())
                rows = _HEX_ROWS + ([terms.ROW_EPS] if eps > 0 else [])
                a1 = buf1[rows, :m1].T
                a2 = hb[rows, :m2].T
                a1 = a1[np.lexsort(a1.T[::-1])]
                a2 = a2[np.lexsort(a2.T[::-1])]
                np.testing.assert_allclose(a2, a1, rtol=1e-14, atol=1e-15)
                taken += 1
                # a far move inverts the patch: the barrier form reports it
                y = x.copy()
                y[i] += 3.0
                if eps == 0.0:
                    assert terms.node_terms_hex8(i, y, topo, TABLES, cp, flat, hb, eps)[0] == -1
    assert (taken, refused) == ((32, 0) if name == "hex3" else (0, 16))  # 8 or 4 nodes, 4 cases each


@pytest.mark.parametrize("name", ("quad", "hex"))
def test_node_terms_report_an_inverted_patch(name):
    case = smoother_case(name)
    cp, buf = _kernel_inputs(case)
    x = case.x.copy()
    i = _test_nodes(case)[0]
    x[i] += 3.0 * case.L  # far outside its patch
    assert np.any(all_dets(x, case.conn, case.ctype) <= 0)
    assert _node_terms(case, x, i, cp, buf)[0] == -1


# ----------------------------------------------------------------------------
# whole-mesh evaluation


@pytest.mark.parametrize("name", MESHES)
@pytest.mark.parametrize("invert", (False, True))
def test_evaluate_matches_the_oracle(name, invert):
    case = smoother_case(name, seed=1, mirror=invert)
    x, ctype, theta, v = case.x, case.ctype, case.theta, case.v
    conn = case.conn.copy()
    if invert:  # mirror the first cell: some or all of its points get det S < 0
        conn[0, [0, 1]] = conn[0, [1, 0]]
    vals = run_evaluate(x, conn, ctype, theta, v)
    ref = oracle_cells(x, conn, ctype, theta, v)
    for got, exp, what in zip(vals, ref, vals._fields):
        if what == "n_inverted":
            np.testing.assert_array_equal(got, exp, err_msg=what)
        else:
            np.testing.assert_allclose(got, exp, rtol=1e-10, atol=0, err_msg=what)
    if invert:
        assert vals.n_inverted[0] > 0 and np.isinf(vals.energy[0]) and vals.q_theta[0] == 0.0
    else:  # I_h (eq. 10)
        pairs = [(conn[c], int(ctype[c])) for c in range(len(conn))]
        assert vals.energy.sum() == pytest.approx(naive.mesh_energy(x, pairs, theta, v), rel=1e-11)


@pytest.mark.parametrize("name", MESHES)
def test_mirrored_mesh_is_reoriented_with_the_same_quality(name):
    """A reflection keeps every shape: after the model reverses the vertex order of the
    mirrored cells, each cell has the quality and size of the original one."""
    rng = np.random.default_rng(5)
    res = []
    for mirror in (False, True):
        sm = smoother_case(name, mirror=mirror).sm
        m = sm.model
        assert bool(m.flipped) == mirror
        th = rng.uniform(0, 0.9, m.n_cells) if not mirror else res[0][1]
        vals = run_evaluate(m.points, m.conn, m.ctype, th, 0.7)
        res.append((vals, th))
    (a, _), (b, _) = res
    for what in ("q_theta", "q_0", "energy", "det_sum"):
        np.testing.assert_allclose(getattr(b, what), getattr(a, what), rtol=1e-11, err_msg=what)


# ----------------------------------------------------------------------------
# quadrature points: the corner rule and the 64 combinational matrices


@pytest.mark.parametrize("code", (ct.QUAD, ct.HEX))
def test_corner_points_are_the_multilinear_jacobians_at_the_vertices(code):
    rng = np.random.default_rng(11)
    ref = np.asarray(ct.REFERENCE_VERTICES[code], float)
    X = ref + rng.uniform(-0.2, 0.2, ref.shape)
    Ss = naive.S_matrices(X, range(len(ref)), code)
    assert len(Ss) == len(ref)
    for k in range(len(ref)):
        np.testing.assert_allclose(Ss[k], naive.multilinear_S(X, ref[k]), atol=1e-14)


def _expected_vertex_sets(code):
    """Vertices each quadrature point should use, from the rules of docs/design.md section 1 and
    the module docstring of :mod:`localsmooth.cells` (one multiset entry per point)."""
    if code in (ct.TRIANGLE, ct.TETRA):
        return [frozenset(range(naive.N_VERTICES[code]))]
    if code == ct.WEDGE:  # corner k: its two triangle neighbours and the vertex above/below
        out = []
        for k in range(6):
            base = 0 if k < 3 else 3
            j = k - base
            out.append(frozenset({k, base + (j + 1) % 3, base + (j + 2) % 3, (k + 3) % 6}))
        return out
    if code == ct.PYRAMID:  # base corners: the two base neighbours and the apex; apex: 3 consecutive
        return ([frozenset({k, (k + 1) % 4, (k + 3) % 4, 4}) for k in range(4)]
                + [frozenset({4, k, (k + 1) % 4, (k + 2) % 4}) for k in range(4)])
    raise ValueError(code)


@pytest.mark.parametrize("code", (ct.TRIANGLE, ct.TETRA, ct.WEDGE, ct.PYRAMID))
def test_corner_rules_use_the_expected_vertices_and_cell_edges(code):
    edges = {frozenset(e) for e in EDGES[code]}
    got = []
    for cols in ct.quadrature_columns(code):
        if code not in (ct.TRIANGLE, ct.TETRA):
            assert all(frozenset(c) in edges for c in cols), cols  # every column is a cell edge
        got.append(frozenset(v for c in cols for v in c))
    assert sorted(map(sorted, got)) == sorted(map(sorted, _expected_vertex_sets(code)))


def test_column_layout_the_node_kernels_gather_directly():
    """The node kernels form the columns of triangles and tetrahedra as ``x_j - x_0`` and
    those of a quadrilateral's corners from its four edges, without the column table:
    that table must say the same, for every row of every local vertex."""
    for code, n, nv in ((ct.TRIANGLE, 2, 3), (ct.TETRA, 3, 4)):
        rows = TABLES.inc_cols[TABLES.inc_ptr[code * ct.MAX_V]:TABLES.inc_ptr[code * ct.MAX_V + nv]]
        assert len(rows) == nv  # one point, involving every vertex
        assert np.all(rows[:, :2 * n] == [v for j in range(n) for v in (j + 1, 0)])
    rows = TABLES.inc_cols[TABLES.inc_ptr[ct.QUAD * ct.MAX_V]:TABLES.inc_ptr[ct.QUAD * ct.MAX_V + 4]]
    assert len(rows) == 12  # three corners involve each vertex
    first = {tuple(r) for r in rows[:, 0:2]}
    second = {tuple(r) for r in rows[:, 2:4]}
    assert first == {(1, 0), (2, 3)} and second == {(3, 0), (2, 1)}
    # the coarse moves pick corner q's columns by q (multilevel._point_terms)
    corners = TABLES.q_cols[ct.QUAD * ct.MAX_Q:ct.QUAD * ct.MAX_Q + 4, :4]
    assert corners.tolist() == [[1, 0, 3, 0], [1, 0, 2, 1], [2, 3, 2, 1], [2, 3, 3, 0]]


def test_hexahedron_rows_are_unit():
    """The hexahedron kernels (``terms._hex_terms``, both rules, and the corner rule's
    ``terms.hex_corner_points``) rely on the reference columns being the unit axes:
    every incidence row has ``M = I``, ``det W^-1 = 1``, ``u = w = h`` with entries -1, 0
    or 1 and ``gamma`` the number of columns holding the node; 3 of a vertex's 4 corner
    points and 27 of its 37 bound matrices hold it in one column only."""
    for code, n_rows, n_single in ((ct.HEX, 4, 3), (ct.HEX_BOUND, 37, 27)):
        for k in range(8):
            lo, hi = TABLES.inc_ptr[code * ct.MAX_V + k], TABLES.inc_ptr[code * ct.MAX_V + k + 1]
            inc = TABLES.inc_data[lo:hi]
            assert len(inc) == n_rows
            np.testing.assert_array_equal(inc[:, ct.INC_M:ct.INC_M + 6], np.tile([1, 0, 0, 1, 0, 1], (n_rows, 1)))
            np.testing.assert_array_equal(inc[:, ct.INC_DETWI], 1.0)
            u = inc[:, ct.INC_U:ct.INC_U + 3]
            np.testing.assert_array_equal(u, inc[:, ct.INC_W:ct.INC_W + 3])
            assert set(np.unique(u)) <= {-1.0, 0.0, 1.0}
            np.testing.assert_array_equal(inc[:, ct.INC_GAM], np.count_nonzero(u, axis=1))
            assert np.count_nonzero(inc[:, ct.INC_GAM] == 1) == n_single


def test_hex_corner_table_names_the_neighbours_and_signs():
    """Row k of ``TABLES.hex_adj``: the vertices one step from corner k along reference
    axes 0, 1, 2, then two steps along axes (0, 1), (1, 2), (2, 0), then prod(1 - 2 xi)."""
    ref = np.asarray(ct.REFERENCE_VERTICES[ct.HEX], np.int64)
    assert TABLES.hex_adj.shape == (8, 7)
    for k in range(8):
        row = TABLES.hex_adj[k]
        for a in range(3):
            assert np.abs(ref[row[a]] - ref[k]).tolist() == np.eye(3, dtype=int)[a].tolist()
            two = np.eye(3, dtype=int)[a] + np.eye(3, dtype=int)[(a + 1) % 3]
            assert np.abs(ref[row[3 + a]] - ref[k]).tolist() == two.tolist()
        assert row[6] == np.prod(1 - 2 * ref[k])
        # the sign is that of the corner's Jacobian on the reference cell itself
        S = naive.S_matrices(ref.astype(float), range(8), ct.HEX)[k]
        assert np.sign(np.linalg.det(S)) == 1.0 and np.allclose(S, np.eye(3))
        e = np.array([ref[row[a]] - ref[k] for a in range(3)], float)
        assert row[6] * np.dot(e[0], np.cross(e[1], e[2])) == 1.0


@pytest.mark.parametrize("mirror", (False, True))
def test_hex_corner_points_are_exact(mirror):
    """``terms.hex_corner_points`` gives, for the four corner matrices that hold corner
    k (its own and its three neighbours'), ``tr(S^T S)(delta) = a + 2 b.delta + gamma
    |delta|^2`` and ``det S(delta) = d + c.delta`` exactly, when k moves by delta: checked
    against the oracle's corner matrices at random displacements, for every corner of
    random (and mirrored, all-negative) hexahedra."""
    rng = np.random.default_rng(31 + mirror)
    ref = np.asarray(ct.REFERENCE_VERTICES[ct.HEX], float)
    conn = np.arange(8, dtype=np.int64)[None, :]
    for _ in range(5):
        X = ref * rng.uniform(0.5, 2.0, 3) + rng.uniform(-0.25, 0.25, ref.shape)
        if mirror:
            X[:, 0] *= -1.0
        for k in range(8):
            adj = TABLES.hex_adj[k]
            owners = [k, adj[0], adj[1], adj[2]]
            P = np.array(terms.hex_corner_points(X, conn, 0, TABLES.hex_adj, k, *X[k])).reshape(4, 9)
            for delta in (np.zeros(3), rng.uniform(-0.3, 0.3, 3)):
                Y = X.copy()
                Y[k] += delta
                S = naive.S_matrices(Y, range(8), ct.HEX)
                for (a, b0, b1, b2, gam, d, c0, c1, c2), q in zip(P, owners):
                    b, c = np.array([b0, b1, b2]), np.array([c0, c1, c2])
                    assert a + 2.0 * b @ delta + gam * delta @ delta == pytest.approx(np.sum(S[q] ** 2), rel=1e-13)
                    assert d + c @ delta == pytest.approx(np.linalg.det(S[q]), rel=1e-12, abs=1e-13)
                    assert gam == (3.0 if q == k else 1.0)


def test_bound_points_are_the_64_combinational_matrices():
    """Column a of each matrix is one of the 4 cell edges parallel to reference axis a
    (paper, section 3.2), each combination once."""
    rng = np.random.default_rng(12)
    ref = np.asarray(ct.REFERENCE_VERTICES[ct.HEX], float)
    X = ref + rng.uniform(-0.2, 0.2, ref.shape)
    edges = [[X[j] - X[i] for i in range(8) for j in range(8)
              if ref[j, a] - ref[i, a] == 1 and np.all(np.delete(ref[j] - ref[i], a) == 0)] for a in range(3)]
    assert all(len(e) == 4 for e in edges)
    expected = sorted(tuple(np.column_stack(cols).ravel().round(12)) for cols in itertools.product(*edges))
    got = sorted(tuple(S.ravel().round(12)) for S in naive.S_matrices(X, range(8), ct.HEX_BOUND))
    assert got == expected


# ----------------------------------------------------------------------------
# maximum principle (paper, Lemma 1, eqs. 13-16)


def _random_quad(rng):
    ref = np.asarray(ct.REFERENCE_VERTICES[ct.QUAD], float)
    while True:
        X = ref + rng.uniform(-0.35, 0.35, ref.shape)
        Ss = naive.S_matrices(X, range(4), ct.QUAD)
        if min(naive.det(S) for S in Ss) > 1e-3:
            return X, Ss


def _assert_bounded_inside(rng, X, bound_S, n_points):
    """At random points inside the multilinear cell ``X``, ``E_theta`` stays below the
    largest value over the matrices ``bound_S`` (the maximum principle), for a few
    ``theta`` and target sizes."""
    for theta in (0.0, rng.uniform(0, 1), 0.95):
        v = rng.uniform(0.3, 3.0)
        bound = max(naive.e_theta(S, theta, v) for S in bound_S)
        for xi in rng.uniform(0, 1, (n_points, X.shape[1])):
            S = naive.multilinear_S(X, xi)
            assert naive.det(S) > 0
            assert naive.e_theta(S, theta, v) <= bound * (1 + 1e-12)


def test_maximum_principle_bilinear_quads():
    rng = np.random.default_rng(2)
    for _ in range(150):
        X, corners = _random_quad(rng)
        _assert_bounded_inside(rng, X, corners, 12)


def test_maximum_principle_trilinear_hexes_with_the_64_bound_matrices():
    rng = np.random.default_rng(3)
    ref = np.asarray(ct.REFERENCE_VERTICES[ct.HEX], float)
    n_cells = 0
    while n_cells < 40:
        X = ref + rng.uniform(-0.3, 0.3, ref.shape)
        bound_S = naive.S_matrices(X, range(8), ct.HEX_BOUND)
        if min(naive.det(S) for S in bound_S) <= 1e-3:
            continue
        n_cells += 1
        _assert_bounded_inside(rng, X, bound_S, 8)


# Hexahedra for which the 8-corner rule does not bound E_theta inside the cell.
#
# Found by the seeded random search in ``search_corner_counterexamples`` below
# (default_rng(2024), unit cube + uniform(-0.6, 0.6) vertex noise, 8 positive corner
# dets, 7^3 interior sample points, v = 1; coordinates rounded to 3 decimals and
# re-checked). At the interior point XI, E_theta exceeds the largest corner value for
# theta = 0, 0.5 and 0.9 (by about 7%, 9% and 13%); some of its 64 combinational
# matrices are inverted, so the 'bound' rule correctly rates this cell as invalid
# while the 'corner' rule rates it valid.
HEX_CORNER_COUNTEREXAMPLE = np.array([
    [-0.552, 0.123, 0.583],
    [0.834, -0.461, 0.128],
    [1.397, 0.532, 0.107],
    [0.141, 1.275, 0.093],
    [0.304, 0.107, 1.146],
    [1.179, -0.342, 1.191],
    [0.931, 0.597, 1.534],
    [-0.248, 1.070, 0.667],
])
HEX_CORNER_COUNTEREXAMPLE_XI = {0.0: (0.05, 0.5, 0.95), 0.5: (0.05, 0.35, 0.95), 0.9: (0.05, 0.35, 0.95)}

# A second one from the same search (amplitude 0.5) whose 64 combinational matrices
# are all positive: the corner rule fails (theta = 0.5, 0.9) where the bound rule holds.
HEX_CORNER_COUNTEREXAMPLE_VALID = np.array([
    [0.203, -0.246, -0.068],
    [1.260, 0.299, 0.304],
    [0.802, 1.462, -0.200],
    [0.038, 0.868, -0.495],
    [0.016, -0.154, 0.787],
    [0.576, 0.119, 1.035],
    [1.064, 1.042, 0.736],
    [0.130, 0.799, 1.256],
])
HEX_CORNER_COUNTEREXAMPLE_VALID_XI = (0.95, 0.35, 0.95)


def _corner_and_bound_max(X, theta, v):
    corner = max(naive.e_theta(S, theta, v) for S in naive.S_matrices(X, range(8), ct.HEX))
    bound = max(naive.e_theta(S, theta, v) for S in naive.S_matrices(X, range(8), ct.HEX_BOUND))
    return corner, bound


@pytest.mark.parametrize("theta", (0.0, 0.5, 0.9))
def test_hex_corner_rule_misses_the_interior_maximum(theta):
    X = HEX_CORNER_COUNTEREXAMPLE
    corners = naive.S_matrices(X, range(8), ct.HEX)
    assert min(naive.det(S) for S in corners) > 0.4
    corner, bound = _corner_and_bound_max(X, theta, 1.0)
    S = naive.multilinear_S(X, HEX_CORNER_COUNTEREXAMPLE_XI[theta])
    assert naive.det(S) > 0
    inside = naive.e_theta(S, theta, 1.0)
    assert inside > 1.05 * corner
    assert math.isinf(bound)  # some combinational matrix is inverted
    # the kernel reports exactly what each rule sees
    conn, _ = single_cell(ct.HEX)
    vc = run_evaluate(X, conn, [ct.HEX], theta, 1.0)
    vb = run_evaluate(X, conn, [ct.HEX_BOUND], theta, 1.0)
    assert vc.q_theta[0] == pytest.approx(1.0 / corner, rel=1e-12)
    assert vc.q_theta[0] > 1.0 / inside  # the corner rule overrates the cell
    assert vc.n_inverted[0] == 0 and vb.n_inverted[0] > 0 and vb.q_theta[0] == 0.0


@pytest.mark.parametrize("theta", (0.5, 0.9))
def test_hex_corner_rule_fails_where_the_bound_rule_holds(theta):
    X = HEX_CORNER_COUNTEREXAMPLE_VALID
    assert min(naive.det(S) for S in naive.S_matrices(X, range(8), ct.HEX_BOUND)) > 0.1
    corner, bound = _corner_and_bound_max(X, theta, 1.0)
    inside = naive.e_theta(naive.multilinear_S(X, HEX_CORNER_COUNTEREXAMPLE_VALID_XI), theta, 1.0)
    assert corner < inside <= bound


def twisted_cube(phi):
    """Unit cube whose top face is rotated by ``phi`` about the vertical axis through its centre."""
    X = np.asarray(ct.REFERENCE_VERTICES[ct.HEX], float).copy()
    c, s = math.cos(phi), math.sin(phi)
    for k in range(4, 8):
        x, y = X[k, 0] - 0.5, X[k, 1] - 0.5
        X[k, 0], X[k, 1] = 0.5 + c * x - s * y, 0.5 + s * x + c * y
    return X


def test_twisted_hex_closed_form_counterexample():
    """Top face twisted by phi, u = sin^2(phi/2): every corner matrix has det 1 and
    tr(S^T S) = 3 + 2u; at the centre the two horizontal columns are the averages of the
    bottom and top edges (length cos(phi/2)) and the vertical one is e_z, so det = 1 - u
    and tr = 3 - 2u. For phi = 60 deg, theta = 0.9, v = 1 the centre exceeds every
    corner, while all 64 combinational matrices stay positive and bound it (Lemma 1)."""
    phi, theta = math.pi / 3, 0.9
    u = math.sin(phi / 2) ** 2
    X = twisted_cube(phi)
    corners = naive.S_matrices(X, range(8), ct.HEX)
    e_corner = (1 - theta) * (1 + 2 * u / 3) ** 1.5 + theta * 1.0
    for S in corners:
        assert naive.det(S) == pytest.approx(1.0, rel=1e-12)
        assert naive.e_theta(S, theta, 1.0) == pytest.approx(e_corner, rel=1e-12)
    S = naive.multilinear_S(X, (0.5, 0.5, 0.5))
    assert naive.det(S) == pytest.approx(1 - u, rel=1e-12)
    e_centre = (1 - theta) * (1 - 2 * u / 3) ** 1.5 / (1 - u) + theta * 0.5 * ((1 - u) + 1 / (1 - u))
    assert naive.e_theta(S, theta, 1.0) == pytest.approx(e_centre, rel=1e-12)
    assert e_centre > e_corner
    bound_S = naive.S_matrices(X, range(8), ct.HEX_BOUND)
    assert min(naive.det(S) for S in bound_S) > 0
    assert e_centre <= max(naive.e_theta(S, theta, 1.0) for S in bound_S)


def search_corner_counterexamples(n_trials=3000, amplitude=0.6, seed=2024, thetas=(0.0, 0.5, 0.9)):
    """The seeded search that found the pinned hexahedra (not run by pytest)."""
    rng = np.random.default_rng(seed)
    ref = np.asarray(ct.REFERENCE_VERTICES[ct.HEX], float)
    g = np.linspace(0.05, 0.95, 7)
    found = []
    for _ in range(n_trials):
        X = ref + rng.uniform(-amplitude, amplitude, ref.shape)
        corners = naive.S_matrices(X, range(8), ct.HEX)
        if min(naive.det(S) for S in corners) <= 0:
            continue
        for theta in thetas:
            e_c = max(naive.e_theta(S, theta, 1.0) for S in corners)
            e_i, xi = max((naive.e_theta(naive.multilinear_S(X, xi), theta, 1.0), xi)
                          for xi in itertools.product(g, g, g))
            if e_i > e_c:
                found.append((theta, e_i / e_c, xi, X))
    return found


if __name__ == "__main__":
    for theta, ratio, xi, X in search_corner_counterexamples(n_trials=300):
        print(theta, ratio, xi)
        print(np.array2string(X, precision=3, separator=", "))


# ----------------------------------------------------------------------------
# the reports' percentiles


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-10, 10, allow_nan=False), min_size=1, max_size=400),
       st.integers(0, 3), st.sampled_from([2, 7, 4096]))
def test_percentiles_are_numpys_to_the_bit(values, repeat, bins):
    """The compiled order statistics (the threshold lowered so that every array takes
    them; few bins so that bins hold many values) against ``np.percentile``: ties,
    constant arrays, and any percentile between 0 and 100."""
    from localsmooth.metric import quality

    a = np.array(values * (1 + repeat))
    ps = (0, 1, 5, 25, 50, 77.7, 100)
    ref = {p: float(v) for p, v in zip(ps, np.percentile(a, list(ps)))}
    old = quality.SELECT_MIN_VALUES, quality.SELECT_BINS
    quality.SELECT_MIN_VALUES, quality.SELECT_BINS = 1, bins
    try:
        assert quality.percentiles(a, ps) == ref
    finally:
        quality.SELECT_MIN_VALUES, quality.SELECT_BINS = old


def test_percentiles_of_large_arrays_and_the_fallbacks():
    from localsmooth.metric import quality

    rng = np.random.default_rng(4)
    n = quality.SELECT_MIN_VALUES
    for a in (rng.uniform(0.2, 1.0, n + 3), np.r_[np.ones(n), rng.uniform(size=n // 2)], np.full(n, 0.5),
              np.r_[rng.uniform(size=n), np.nan], np.r_[rng.uniform(size=n), -np.inf]):
        ref = dict(zip(quality.PERCENTILES, np.percentile(a, list(quality.PERCENTILES))))
        got = quality.percentiles(a)
        assert all(got[p] == ref[p] or (np.isnan(got[p]) and np.isnan(ref[p])) for p in ref)
    stats, ok = quality.order_statistics(np.full(10, 2.0), np.array([0, 9]), 16)
    assert not ok  # no width: the caller sorts


@pytest.mark.parametrize("kind", ["tri", "quad", "mixed2d", "tet", "hex", "hybrid"])
def test_measures_without_per_cell_parameters_are_evaluate_s(kind):
    """The orientation's evaluation (theta 0, v 1 stored per type, two per-cell arrays)
    gives evaluate's signed measures and inverted points, bit for bit, also with the
    cells' values written in another order (dest)."""
    from localsmooth import generate as g
    from localsmooth.cells import TABLES
    from localsmooth.mesh import build_model
    from localsmooth.metric import evaluate as ev

    if kind in ("tet", "hex", "hybrid"):
        p, cells = g.box_mesh(3, kind)
    elif kind == "mixed2d":
        d = g.demo_mesh()
        p, cells = d.points[:, :2], {b.type: b.data for b in d.cells}
    else:
        p, c = (g.rectangle_triangles if kind == "tri" else g.rectangle_quads)(6, 5)
        p, cells = p, {"triangle" if kind == "tri" else "quad": c}
    m = build_model(p, cells)
    rng = np.random.default_rng(4)
    x = m.points + rng.normal(size=m.points.shape) * 0.1 * np.ptp(m.points, axis=0)  # some cells inverted
    n = m.n_cells
    full = ev.evaluate(x, m.conn, m.ctype, m.dim, np.zeros(n), np.ones(n))
    got = ev.evaluate_measures(x, m.conn, m.ctype, m.dim)
    assert np.array_equal(got.det_sum, full.det_sum) and np.array_equal(got.n_inverted, full.n_inverted)
    assert got.q_theta.size == 0 and full.n_inverted.any() and (full.n_inverted == 0).any()
    perm = rng.permutation(n)
    moved = ev.evaluate(x, m.conn, m.ctype, m.dim, np.zeros(n), np.ones(n), dest=perm)
    for a, b in zip(moved, full):
        assert np.array_equal(a[perm], b)
    cp = ev.cell_params(np.zeros(n), np.ones(n), TABLES.sigma[m.ctype], ctype=m.ctype)
    again = ev.evaluate(x, m.conn, m.ctype, m.dim, None, None, cp=cp)
    for a, b in zip(again, full):
        assert np.array_equal(a, b)


@pytest.mark.parametrize("per_cell", [False, True])
@pytest.mark.parametrize("types", [[0], [1], [0, 1], [2], [3, 5, 6], [4]])
def test_cell_params_from_the_types_are_those_from_per_cell_weights(types, per_cell):
    """``sigma=None`` (each type's weight looked up per type) gives the parameters of the
    per-cell weights ``TABLES.sigma[ctype]``, stored per type or per cell alike."""
    from localsmooth.metric.evaluate import cell_params

    rng = np.random.default_rng(len(types))
    ctype = np.asarray(types, np.int64)[rng.integers(0, len(types), 200)]
    theta = np.full(200, 0.3)
    v = rng.uniform(0.5, 2.0, 200) if per_cell else np.full(200, 1.5)
    es = v / v.mean()
    a = cell_params(theta, v, TABLES.sigma[ctype], es, ctype=ctype)
    b = cell_params(theta, v, None, es, ctype=ctype)
    assert a.by_cell == b.by_cell == per_cell and a.one_type == b.one_type
    for name in a._fields:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y), name
        else:
            assert x == y, name
