"""The compiled incidences (node to cells, facet neighbours, the cell order) against
plain NumPy and Python forms that sort or hash every facet."""

from collections import defaultdict

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from localsmooth import generate as g
from localsmooth.cells import FACETS, FLIP, TABLES
from localsmooth.incidence import SHARED, facet_neighbours, node_cells
from localsmooth.mesh import build_model
from localsmooth.orientation import facet_pairs, neighbour_pairs, neighbour_pairs_reference
from localsmooth.topology.boundary import boundary_facets, boundary_facets_by_sorting
from localsmooth.numbering import cell_order_by_counting, cell_order_by_sorting, morton_order


def _meshes():
    out = {}
    p, c = g.rectangle_triangles(5, 4)
    out["tri"] = (p, {"triangle": c})
    p, c = g.rectangle_quads(5, 4)
    out["quad"] = (p, {"quad": c})
    d = g.demo_mesh()
    out["mixed2d"] = (d.points[:, :2], {b.type: b.data for b in d.cells})
    for kind in ("tet", "hex", "wedge", "pyramid", "hybrid"):
        out[kind] = g.box_mesh(3, kind)
    return out


MESHES = _meshes()


def _model(name):
    p, cells = MESHES[name]
    return build_model(p, cells)


def _shuffled(conn, ctype, seed, reverse=0.0):
    """The cells in a random order, a fraction of them in reverse vertex order."""
    rng = np.random.default_rng(seed)
    perm = rng.permutation(conn.shape[0])
    conn, ctype = conn[perm].copy(), ctype[perm].copy()
    for c in np.flatnonzero(rng.random(conn.shape[0]) < reverse):
        f = FLIP[int(ctype[c])]
        conn[c, : len(f)] = conn[c, f]
    return conn, ctype


def _oracle_neighbours(conn, ctype):
    """Per (cell, facet): the other cells with the same vertex set and the senses, by a
    dictionary of sorted vertex tuples."""
    groups = defaultdict(list)
    for c in range(conn.shape[0]):
        for f, verts in enumerate(FACETS[int(ctype[c])]):
            v = [int(conn[c, j]) for j in verts]
            k = v.index(min(v))
            if len(v) == 2:
                sense = 1 if v[0] < v[1] else -1
            else:
                sense = 1 if v[(k + 1) % len(v)] < v[(k - 1) % len(v)] else -1
            groups[tuple(sorted(v))].append((c, f, sense))
    return groups


@pytest.mark.parametrize("name", sorted(MESHES))
@pytest.mark.parametrize("seed", [0, 1])
def test_facet_neighbours_match_a_dictionary_of_facets(name, seed):
    m = _model(name)
    conn, ctype = _shuffled(m.conn, m.ctype, seed, reverse=0.3)
    nbr, same = facet_neighbours(conn, ctype)
    groups = _oracle_neighbours(conn, ctype)
    seen = 0
    for members in groups.values():
        for c, f, sense in members:
            others = [(c2, s2) for c2, f2, s2 in members if (c2, f2) != (c, f)]
            if not others:
                assert nbr[c, f] == -1
            elif len(others) == 1:
                assert nbr[c, f] == others[0][0]
                assert same[c, f] == (sense == others[0][1])
            else:
                assert nbr[c, f] == SHARED
            seen += 1
    assert seen == sum(len(FACETS[int(t)]) for t in ctype)
    # the columns past a type's facets say "no neighbour"
    n_f = np.array([len(FACETS[int(t)]) for t in ctype])
    assert np.all(nbr[np.arange(nbr.shape[1])[None, :] >= n_f[:, None]] == -1)


def test_facet_neighbours_of_a_non_manifold_edge_and_a_degenerate_cell():
    tris = np.array([[0, 1, 2, -1], [1, 0, 3, -1], [0, 1, 4, -1], [2, 3, 5, -1], [6, 6, 7, -1]])
    nbr, same = facet_neighbours(tris, np.zeros(5, np.int64))
    # edge (0, 1) has three cells; cell 3 shares none of its edges; cell 4 repeats node 6:
    # its edges (6, 7) and (7, 6) are one edge traversed both ways
    assert nbr[0, 0] == nbr[1, 0] == nbr[2, 0] == SHARED
    assert np.all(nbr[3] == -1)
    assert nbr[4, 0] == -1 and nbr[4, 1] == 4 and nbr[4, 2] == 4 and not same[4, 1]
    for a, b, s in (neighbour_pairs(nbr, same), neighbour_pairs_reference(nbr, same)):
        assert [(int(x), int(y)) for x, y in zip(a, b)] == [(4, 4)]


@pytest.mark.parametrize("name", sorted(MESHES))
def test_neighbour_pairs_are_the_sorted_facet_pairs(name):
    m = _model(name)
    conn, ctype = _shuffled(m.conn, m.ctype, 3, reverse=0.4)
    nbr_same = facet_neighbours(conn, ctype)
    a, b, same = neighbour_pairs(*nbr_same)
    for got, want in zip((a, b, same), neighbour_pairs_reference(*nbr_same)):  # the same pairs, in the same order
        assert np.array_equal(got, want)
    ra, rb, rsame = facet_pairs(conn, ctype)
    got = {(min(x, y), max(x, y), bool(s)) for x, y, s in zip(a, b, same)}
    want = {(min(x, y), max(x, y), bool(s)) for x, y, s in zip(ra, rb, rsame)}
    assert got == want and len(a) == len(ra)
    assert same.any()  # the reversed cells disagree with some neighbour


@pytest.mark.parametrize("name", sorted(MESHES))
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_boundary_facets_are_those_of_the_sorting_form(name, seed):
    m = _model(name)
    conn, ctype = _shuffled(m.conn, m.ctype, seed, reverse=0.2)
    keep = np.random.default_rng(seed).random(conn.shape[0]) < 0.8  # holes: inner boundaries
    conn, ctype = conn[keep], ctype[keep]
    got = boundary_facets(conn, ctype)
    want = boundary_facets_by_sorting(conn, ctype)
    for x, y in zip(got, want):
        assert x.dtype == y.dtype and np.array_equal(x, y)
    # the same with the neighbours and the adjacency given
    ptr, cell, corner = node_cells(conn, ctype, int(conn.max()) + 1)
    again = boundary_facets(conn, ctype, (ptr, cell, corner), facet_neighbours(conn, ctype)[0])
    for x, y in zip(again, want):
        assert np.array_equal(x, y)


def test_boundary_facets_with_non_manifold_faces():
    p, cells = g.box_mesh(2, "tet")
    m = build_model(p, cells)
    # a copy of the first tetrahedron's face (0 1 2) with a new apex: three cells on that face
    extra = np.array([[m.conn[0, 0], m.conn[0, 2], m.conn[0, 1], m.conn.max() + 1]])
    conn = np.vstack([m.conn, extra, extra[:, [1, 0, 2, 3]]])
    ctype = np.full(conn.shape[0], m.ctype[0])
    got, want = boundary_facets(conn, ctype), boundary_facets_by_sorting(conn, ctype)
    assert want[2].shape[0] >= 1
    for x, y in zip(got, want):
        assert np.array_equal(x, y)


@given(st.integers(0, 2**32 - 1), st.sampled_from(sorted(MESHES)), st.sampled_from([None, 1, 2, 3, 7, 500]))
def test_node_cells_are_the_stable_sort_of_the_incidences(seed, name, runs):
    """By one run of the cells or by several at once (more runs than cells included)."""
    m = _model(name)
    conn, ctype = _shuffled(m.conn, m.ctype, seed)
    if seed % 3 == 0:  # a cell that lists a node twice
        conn = np.vstack([conn, conn[:1]])
        conn[-1, 1] = conn[-1, 0]
        ctype = np.r_[ctype, ctype[:1]]
    n = m.n_points
    ptr, cell, corner = node_cells(conn, ctype, n, runs=runs)
    nv = TABLES.n_verts[ctype]
    mask = np.arange(conn.shape[1])[None, :] < nv[:, None]
    nodes = conn[mask]
    order = np.argsort(nodes, kind="stable")
    cells_of = np.broadcast_to(np.arange(conn.shape[0])[:, None], conn.shape)[mask]
    corners = np.broadcast_to(np.arange(conn.shape[1])[None, :], conn.shape)[mask]
    assert np.array_equal(ptr, np.r_[0, np.cumsum(np.bincount(nodes, minlength=n))])
    assert np.array_equal(cell, cells_of[order]) and np.array_equal(corner, corners[order])


@given(st.integers(0, 2**32 - 1), st.sampled_from(sorted(MESHES)), st.booleans())
def test_cell_order_is_the_lexicographic_sort(seed, name, duplicates):
    m = _model(name)
    conn, ctype = _shuffled(m.conn, m.ctype, seed, reverse=0.5)
    if duplicates:  # ties keep the input order
        conn = np.vstack([conn, conn[::3]])
    order = morton_order(m.points)
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    assert np.array_equal(cell_order_by_counting(conn, rank), cell_order_by_sorting(conn, rank))


@pytest.mark.parametrize("name", ["tri", "mixed2d", "tet", "hybrid"])
def test_small_and_large_mesh_paths_build_the_same_smoother(name, monkeypatch):
    """Below COMPILED_MIN_CELLS the set-up sorts; above it, it takes the compiled
    incidences: the model, the boundary, the order, the colouring and the result agree."""
    import warnings

    import localsmooth as ls
    from localsmooth import incidence

    p, cells = MESHES[name]
    # some cells written in reverse order: the orientation has work to do
    cells = {t: (np.array(c, copy=True) if t in ("triangle", "quad", "tetra", "hexahedron", "wedge", "pyramid")
                 else c) for t, c in cells.items()}
    first = next(t for t in cells if t in ("triangle", "tetra", "hexahedron", "quad"))
    from localsmooth.cells import MESHIO_TYPES
    cells[first][::3] = cells[first][::3][:, FLIP[MESHIO_TYPES[first]]]

    def build():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sm = ls.Smoother(p, cells)
            return sm, sm.smooth(max_iterations=3, tol=0, levels=1)

    assert not incidence.use_compiled(sum(len(c) for c in cells.values()))
    small, r_small = build()
    monkeypatch.setattr(incidence, "COMPILED_MIN_CELLS", 0)
    large, r_large = build()
    assert large.model.facet_neighbours is not None and small.model.facet_neighbours is None
    assert small.model.flipped and small.model.flipped == large.model.flipped
    assert np.array_equal(small.model.conn, large.model.conn)
    for attr in ("node_order", "cell_order", "boundary", "free", "colour", "colour_ptr", "block_ptr", "colour_nodes"):
        assert np.array_equal(getattr(small, attr), getattr(large, attr)), attr
    assert np.array_equal(r_small.points, r_large.points)


@given(st.integers(0, 2**32 - 1), st.sampled_from(sorted(MESHES)), st.booleans())
def test_renumbered_cells(seed, name, large):
    from localsmooth import incidence
    from localsmooth.numbering import renumbered_cells

    m = _model(name)
    conn, ctype = _shuffled(m.conn, m.ctype, seed)
    rng = np.random.default_rng(seed)
    node_rank = rng.permutation(m.n_points)
    cell_order = rng.permutation(conn.shape[0])
    old = incidence.COMPILED_MIN_CELLS
    incidence.COMPILED_MIN_CELLS = 0 if large else old  # the compiled form or NumPy's
    try:
        new_conn, new_ctype = renumbered_cells(conn, ctype, cell_order, node_rank)
    finally:
        incidence.COMPILED_MIN_CELLS = old
    want_conn = np.where(conn[cell_order] >= 0, node_rank[np.maximum(conn[cell_order], 0)], -1)
    assert np.array_equal(new_conn, want_conn) and np.array_equal(new_ctype, ctype[cell_order])
    assert new_conn.dtype == new_ctype.dtype == np.int64


@pytest.mark.parametrize("dim", [2, 3])
def test_compiled_bounds_and_morton_keys_are_numpy_s(dim):
    from localsmooth.numbering import bounds, morton_keys

    rng = np.random.default_rng(dim)
    n = 120_000  # compiled (incidence.use_compiled)
    for pts in (rng.normal(size=(n, dim)) * 1e3,
                rng.integers(-3, 4, (n, dim)) * 0.25,  # ties, -0.0 and 0.0
                np.full((n, dim), 2.5)):  # no extent
        lo, hi = bounds(pts)
        assert np.array_equal(lo, pts.min(axis=0)) and np.array_equal(hi, pts.max(axis=0))
        keys = morton_keys(pts, compiled=True)
        assert np.array_equal(keys, morton_keys(pts, compiled=False))
        eq = np.all(pts[:, None, :] == pts[None, :9, :], axis=2)
        assert np.all((keys[:, None] == keys[None, :9])[eq])  # equal points, equal keys
    pts = rng.normal(size=(n, dim))
    pts[5, dim - 1] = np.nan
    lo, hi = bounds(pts)
    assert np.isnan(lo[dim - 1]) and np.isnan(hi[dim - 1]) and np.isfinite(lo[0])
    lo, hi = bounds(np.zeros((0, dim)))
    assert np.all(lo == np.inf) and np.all(hi == -np.inf)
