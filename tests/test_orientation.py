"""Orientation is a property of the connectivity: cells written in reverse vertex order
are reoriented (with a warning), parts written with opposite orientations are each
turned, and genuinely folded cells are left for the untangler."""

import warnings

import numpy as np
import pytest

import localsmooth as ls
from localsmooth import generate as g
from localsmooth.cells import FLIP, MESHIO_TYPES
from localsmooth.mesh import build_model
from localsmooth.orientation import facet_pairs


def _reverse(cells: dict, frac: float, seed: int) -> dict:
    """A copy of ``cells`` with a random fraction of each block written in reverse order."""
    rng = np.random.default_rng(seed)
    out = {}
    for t, c in cells.items():
        c = np.array(c, copy=True)
        if t not in MESHIO_TYPES:  # lines and vertices pass through
            out[t] = c
            continue
        pick = rng.random(len(c)) < frac
        c[pick] = c[pick][:, FLIP[MESHIO_TYPES[t]]]
        out[t] = c
    return out


def _model(p, cells):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m = build_model(p, cells)
    return m, [str(w.message) for w in caught]


def test_facet_pairs_see_disagreeing_neighbours():
    p = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    good = np.array([[0, 1, 2, -1], [1, 3, 2, -1]])
    bad = np.array([[0, 1, 2, -1], [1, 2, 3, -1]])
    ctype = np.zeros(2, np.int64)
    a, b, same = facet_pairs(good, ctype)
    assert sorted([int(a[0]), int(b[0])]) == [0, 1] and same.tolist() == [False]
    assert facet_pairs(bad, ctype)[2].tolist() == [True]
    del p


@pytest.mark.parametrize("kind", ["tri", "quad", "mixed", "tet", "hex", "wedge", "pyramid", "hybrid"])
def test_cells_in_reverse_order_are_reoriented(kind):
    if kind in ("tri", "quad"):
        p, c = (g.rectangle_triangles if kind == "tri" else g.rectangle_quads)(8, 8)
        cells = {"triangle" if kind == "tri" else "quad": c}
    elif kind == "mixed":  # triangles and quadrilaterals
        demo = g.demo_mesh()
        p, cells = demo.points[:, :2], {b.type: b.data for b in demo.cells}
    else:
        p, cells = g.box_mesh(3, kind)
    ref, ref_msgs = _model(p, cells)
    assert not any("reverse" in m for m in ref_msgs)
    m, msgs = _model(p, _reverse(cells, 0.3, 1))
    np.testing.assert_array_equal(m.conn, ref.conn)  # the internal order of the consistent mesh
    assert any("reverse vertex order of their neighbours" in s for s in msgs), msgs
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert ls.quality(p, _reverse(cells, 0.3, 1)).n_inverted_points == 0


def test_whole_mesh_written_clockwise_is_turned_without_a_word():
    p, t = g.rectangle_triangles(6, 6)
    ref, _ = _model(p, {"triangle": t})
    m, msgs = _model(p, {"triangle": t[:, [0, 2, 1]]})
    np.testing.assert_array_equal(m.conn, ref.conn)
    assert m.flipped == ("triangle",)
    assert not any("reverse" in s or "opposite" in s for s in msgs)


def test_two_parts_with_opposite_orientations():
    p, t = g.rectangle_triangles(5, 5)
    q = p + np.array([3.0, 0.0])
    pts = np.vstack([p, q])
    both = np.vstack([t, t[:, [0, 2, 1]] + len(p)])
    ref, _ = _model(pts, {"triangle": np.vstack([t, t + len(p)])})
    m, msgs = _model(pts, {"triangle": both})
    np.testing.assert_array_equal(m.conn, ref.conn)
    assert any("1 of 2 connected parts" in s for s in msgs), msgs


def test_folded_cells_are_not_reoriented():
    """A folded mesh keeps a consistent connectivity: nothing is reversed, the folds stay
    for the untangler."""
    p, t = g.rectangle_triangles(12, 12)
    free = ~g.boundary_mask_rectangle(p)
    pt, _ = g.tangle(p, free, fraction=0.05, h=1 / 12, seed=3)
    ref, _ = _model(p, {"triangle": t})
    m, msgs = _model(pt, {"triangle": t})
    np.testing.assert_array_equal(m.conn, ref.conn)
    assert m.flipped == ()
    assert ls.quality(pt, {"triangle": t}).n_inverted_points > 0


def test_smoothing_a_mesh_with_reversed_cells_equals_smoothing_the_consistent_one():
    p, t = g.rectangle_triangles(10, 10)
    pp = g.perturb(p, 0.25 / 10, fixed=g.boundary_mask_rectangle(p), seed=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = ls.smooth(pp, {"triangle": _reverse({"triangle": t}, 0.2, 5)["triangle"]}, max_iterations=5, levels=1)
    b = ls.smooth(pp, {"triangle": t}, max_iterations=5, levels=1)
    assert a.valid and a.before.n_inverted_points == 0
    np.testing.assert_array_equal(a.points, b.points)


def test_twisted_hexahedra_are_named():
    p, cells = g.box_mesh(3, "hex")
    h = cells["hexahedron"][:, [0, 1, 3, 2, 4, 5, 7, 6]]  # not VTK's order: every cell twisted
    _, msgs = _model(p, {"hexahedron": h})
    assert any("VTK's order" in s for s in msgs), msgs


def test_components_of_a_long_chain():
    """Union-find with parity on a chain of 200 000 cells, each pair told to differ:
    one component whose parities alternate, and a contradicting pair counted (the path
    compression and union by size keep this linear)."""
    from localsmooth.orientation import _components

    n = 200_000
    a = np.arange(n - 1, dtype=np.int64)[::-1].copy()  # joined from the far end: the deepest trees
    b = a + 1
    differ = np.ones(n - 1, bool)
    root, rel, conflicts = _components(n, a, b, differ)
    assert np.unique(root).size == 1 and conflicts == 0
    assert np.all(rel ^ rel[0] == np.arange(n) % 2)
    root, rel, conflicts = _components(n, np.append(a, 0), np.append(b, 2), np.append(differ, True))
    assert conflicts == 1  # 0 and 2 have the same parity along the chain
