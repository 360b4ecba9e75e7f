"""Validation of user input: every error names what is wrong and where."""

import numpy as np
import pytest
from meshes import perturbed

from localsmooth import (
    InvalidMeshError,
    InvertedCellsError,
    Smoother,
    UnsupportedCellTypeError,
    quality,
)
from localsmooth import generate as g
from localsmooth.mesh import build_model


def tri_mesh():
    p, c = g.rectangle_triangles(3, 3)
    return p, c


def test_nan_coordinates_name_the_node():
    p, c = tri_mesh()
    p[5, 1] = np.nan
    with pytest.raises(InvalidMeshError, match=r"node 5"):
        build_model(p, c)
    p[5, 1] = np.inf
    with pytest.raises(InvalidMeshError, match=r"NaN or infinite"):
        build_model(p, c)


def test_index_out_of_range_names_block_and_cell():
    p, c = tri_mesh()
    c = c.copy()
    c[4, 2] = len(p) + 3
    with pytest.raises(InvalidMeshError, match=r"cell block 0 \(triangle\).*cell 4 vertex 2 is 19"):
        build_model(p, {"triangle": c})
    c[4, 2] = -1
    with pytest.raises(InvalidMeshError, match=r"out of range"):
        build_model(p, c)


def test_empty_meshes():
    with pytest.raises(InvalidMeshError, match="no points"):
        build_model(np.empty((0, 2)), np.empty((0, 3), int))
    p, _ = tri_mesh()
    with pytest.raises(InvalidMeshError, match="no cells"):
        build_model(p, {"triangle": np.empty((0, 3), int)})


def test_no_supported_cells_lists_types():
    p, _ = tri_mesh()
    with pytest.raises(UnsupportedCellTypeError, match=r"\['line', 'vertex'\].*supported: triangle, quad"):
        build_model(p, [("line", np.array([[0, 1]])), ("vertex", np.array([[2]]))])


def test_higher_order_cells_are_refused():
    p, _ = tri_mesh()
    with pytest.raises(UnsupportedCellTypeError, match="triangle6"):
        build_model(p, {"triangle6": np.array([[0, 1, 2, 3, 4, 5]])})


def test_non_planar_surface_is_refused_constant_z_accepted():
    p, c = tri_mesh()
    p3 = np.column_stack([p, np.full(len(p), 2.5)])
    m = build_model(p3, c)
    assert m.dim == 2 and m.points.shape[1] == 2
    assert np.array_equal(m.full_points(m.points)[:, 2], p3[:, 2])
    p3[3, 2] = 2.6
    with pytest.raises(InvalidMeshError, match="not planar"):
        build_model(p3, c)


def test_repeated_node_in_a_cell():
    p, c = tri_mesh()
    c = c.copy()
    c[2] = [1, 1, 5]
    with pytest.raises(InvalidMeshError, match=r"degenerate triangle.*cell 2 \[1, 1, 5\]"):
        build_model(p, c)


def test_duplicate_and_unused_points_warn():
    p, c = tri_mesh()
    p = np.vstack([p, [[5.0, 5.0]]])
    with pytest.warns(UserWarning, match=r"1 point\(s\) are used by no cell.*\[16\]"):
        sm = Smoother(p, c)
    assert not sm.free[16]
    p2, c2 = tri_mesh()
    p2 = np.vstack([p2, p2[5]])
    c2 = np.vstack([c2, [[16, 6, 10]]])
    with pytest.warns(UserWarning, match="shared by several points"):
        build_model(p2, c2)


@pytest.mark.parametrize("dim", [2, 3])
def test_shared_coordinates_against_a_pairwise_check(dim):
    from localsmooth.mesh import _shared_coordinates

    rng = np.random.default_rng(dim)
    xy = rng.integers(0, 4, (60, dim)).astype(float)  # many repeats on a small lattice
    xy[rng.random(60) < 0.3] *= -1.0  # -0.0 equals 0.0
    idx = np.flatnonzero(rng.random(60) < 0.8)
    v = xy[idx]
    eq = np.all(v[:, None, :] == v[None, :, :], axis=2)
    shared = eq.sum(axis=1) > 1
    distinct = {tuple(r + 0.0) for r in v[shared]}
    n, ids = _shared_coordinates(xy, idx)
    assert n == len(distinct) > 0
    assert np.array_equal(ids, idx[shared])
    assert _shared_coordinates(xy[:1], np.array([0]))[0] == 0


def test_degenerate_geometry_is_reported_with_ids():
    p, c = tri_mesh()
    p = p.copy()
    p[5] = p[6]  # collapses the triangles between them... and makes duplicates
    with pytest.warns(UserWarning):
        sm = Smoother(p, c)
    rep = sm.quality()
    assert rep.n_inverted_cells > 0
    with pytest.raises(InvertedCellsError, match="inverted or degenerate") as err:
        sm.smooth(untangle="never")
    bad = err.value.cells
    assert len(bad) == rep.n_inverted_cells
    for b in bad:
        assert 5 in c[b] or 6 in c[b]


def test_cells_forms_accepted():
    p, c = tri_mesh()
    import meshio

    for cells in (c, {"triangle": c}, [("triangle", c)], [meshio.CellBlock("triangle", c)], c.tolist()):
        m = build_model(p, cells)
        assert m.n_cells == len(c)
    m = build_model(p, c.astype(np.int16))
    assert m.conn.dtype == np.int64
    with pytest.raises(UnsupportedCellTypeError, match="cannot infer"):
        build_model(p, np.zeros((2, 7), int))
    with pytest.raises(InvalidMeshError, match="2D integer array"):
        build_model(p, {"triangle": np.zeros(3, int)})


def test_bad_options():
    pts, cells, _ = perturbed("tri", 4)
    sm = Smoother(pts, cells)
    with pytest.raises(InvalidMeshError, match=r"theta must lie in \[0, 1\)"):
        sm.smooth(theta=1.0)
    with pytest.raises(InvalidMeshError, match="one value per cell"):
        sm.smooth(theta=np.zeros(3))
    with pytest.raises(ValueError, match="target must be one of"):
        sm.smooth(target="median")
    with pytest.raises(InvalidMeshError, match="positive"):
        sm.smooth(target=-1.0)
    with pytest.raises(ValueError, match="criterion"):
        sm.smooth(criterion="fast")
    with pytest.raises(InvalidMeshError, match="out of range"):
        Smoother(pts, cells, fixed=[1000])
    with pytest.raises(InvalidMeshError, match="points must have shape"):
        sm.smooth(pts[:-1])
    with pytest.raises(ValueError, match="hex_rule"):
        quality(pts, cells, hex_rule="middle")


@pytest.mark.parametrize("large", [False, True])
def test_pack_cells_copies_and_flags(large, monkeypatch):
    from localsmooth import incidence
    from localsmooth.mesh import pack_cells

    if large:  # the compiled form
        monkeypatch.setattr(incidence, "COMPILED_MIN_CELLS", 0)
    arr = np.array([[0, 1, 2], [3, 3, 4], [5, -1, 9], [7, 7, 7], [2, 1, 0]], np.int64)
    out = np.full((7, 4), 99, np.int64)
    status = pack_cells(arr, 8, out, 1)
    assert status.tolist() == [0, 1, 4, 1, 0]  # 2 x out of range + repeats
    assert np.array_equal(out[1:6, :3], arr) and np.all(out[1:6, 3] == -1)
    assert np.all(out[0] == 99) and np.all(out[6] == 99)
