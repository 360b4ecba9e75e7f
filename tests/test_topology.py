import numpy as np
import pytest
from meshes import perturbed

from localsmooth import Smoother
from localsmooth import generate as g
from localsmooth.cells import TABLES
from localsmooth.topology.adjacency import node_adjacency
from localsmooth.topology.boundary import boundary_facets, boundary_nodes
from localsmooth.topology.colouring import (
    block_colouring,
    check_block_colouring,
    check_colouring,
)


@pytest.mark.parametrize("kind", ["tri", "quad", "mixed"])
def test_adjacency_matches_brute_force(kind):
    pts, cells, _ = perturbed(kind, 5)
    sm = Smoother(pts, cells)
    conn, ctype = sm.model.conn, sm.model.ctype
    ptr, cell, corner = node_adjacency(conn, ctype, len(pts))
    for i in range(len(pts)):
        expect = sorted(c for c in range(len(conn)) if i in conn[c, : TABLES.n_verts[ctype[c]]])
        got = cell[ptr[i]:ptr[i + 1]]
        assert list(got) == expect
        assert np.all(conn[got, corner[ptr[i]:ptr[i + 1]]] == i)


@pytest.mark.parametrize("kind", ["tri", "quad", "mixed"])
def test_node_colouring_is_proper_and_covers_free_nodes(kind):
    pts, cells, fixed = perturbed(kind, 12)
    sm = Smoother(pts, cells, block_size=1)  # one node per block: the classical node colouring
    nv = TABLES.n_verts[sm.model.ctype]
    assert check_colouring(sm.model.conn, nv, sm.colour)
    assert np.array_equal(sm.colour >= 0, sm.free)
    assert np.array_equal(sm.free, ~fixed)
    assert np.array_equal(sm.block_ptr, np.arange(sm.free.sum() + 1))
    for c in range(sm.n_colours):
        cls = sm.colour_nodes[sm.colour_ptr[c]:sm.colour_ptr[c + 1]]  # internal numbering
        assert np.all(np.diff(cls) > 0)
        assert np.all(sm.colour[sm.node_order[cls]] == c)
    assert np.array_equal(np.sort(sm.node_order[sm.colour_nodes]), np.flatnonzero(sm.free))
    tp = sm.topology
    internal = np.full(len(pts), -1)
    internal[sm.colour_nodes] = np.repeat(np.arange(sm.n_colours), np.diff(sm.colour_ptr))
    assert check_colouring(tp.conn, TABLES.n_verts[tp.ctype], internal)


@pytest.mark.parametrize("kind", ["tri", "quad", "mixed"])
@pytest.mark.parametrize("block_size", [2, 7, 64])
def test_block_colouring_is_proper(kind, block_size):
    pts, cells, fixed = perturbed(kind, 14)
    sm = Smoother(pts, cells, block_size=block_size)
    tp = sm.topology
    nv = TABLES.n_verts[tp.ctype]
    assert check_block_colouring(tp.conn, nv, sm.colour_nodes, sm.block_ptr, sm.colour_ptr)
    sizes = np.diff(sm.block_ptr)
    assert sizes.max() == block_size and sizes.min() >= 1
    for b in range(len(sizes)):
        blk = sm.colour_nodes[sm.block_ptr[b]:sm.block_ptr[b + 1]]
        assert np.all(np.diff(blk) > 0)  # a block is a run of consecutive movable nodes
    assert np.array_equal(np.sort(sm.node_order[sm.colour_nodes]), np.flatnonzero(sm.free))
    # the check does fail on a bad colouring: two neighbouring blocks given one colour
    bad_ptr = np.array([0, len(sizes)])
    assert not check_block_colouring(tp.conn, nv, sm.colour_nodes, sm.block_ptr, bad_ptr)


def _greedy_block_colours_oracle(conn, nv, active, block_size):
    """Per node, the colour of its block by a plain greedy colouring of the blocks in
    order (conflicts: two blocks with nodes in one cell), with Python sets."""
    act = np.flatnonzero(active)
    block = {int(i): k // block_size for k, i in enumerate(act)}
    conflicts = {b: set() for b in range(-(-act.size // block_size))}
    for row, n in zip(conn, nv):
        bs = {block[int(v)] for v in row[:n] if int(v) in block}
        for b in bs:
            conflicts[b] |= bs - {b}
    colour = {}
    for b in sorted(conflicts):
        used = {colour[o] for o in conflicts[b] if o in colour}
        colour[b] = min(set(range(len(used) + 1)) - used)
    out = np.full(active.size, -1)
    for i, b in block.items():
        out[i] = colour[b]
    return out


@pytest.mark.parametrize("kind", ["tri", "quad", "mixed", "tet", "hybrid"])
@pytest.mark.parametrize("block_size", [1, 3, 50])
def test_block_colouring_is_the_plain_greedy_colouring(kind, block_size):
    if kind in ("tet", "hybrid"):
        pts, cells = g.box_mesh(4, kind)
        sm = Smoother(pts, cells, block_size=block_size)
    else:
        pts, cells, _ = perturbed(kind, 9)
        sm = Smoother(pts, cells, block_size=block_size)
    tp = sm.topology
    nv = TABLES.n_verts[tp.ctype]
    active = np.zeros(len(pts), bool)
    active[sm.colour_nodes] = True
    want = _greedy_block_colours_oracle(tp.conn, nv, active, block_size)
    assert np.array_equal(sm.colour[sm.node_order], want)
    # without the node adjacency, and with few slots per block (asked again with more)
    from localsmooth.topology import colouring

    nbr, count = colouring.block_conflicts(tp.conn, nv, active, block_size)
    got = colouring.block_colouring(tp.conn, nv, active, block_size)[3]
    assert np.array_equal(got, want)
    block_of = np.where(active, np.cumsum(active) - 1, -1) // block_size
    for parallel in (False, True):  # a small mesh's serial form, a large one's parallel loop
        nbr2, small = np.empty((count.size, 2), np.int64), np.zeros(count.size, np.int64)
        args = (tp.conn, nv, tp.node_ptr, tp.node_cell, np.flatnonzero(active), block_size, block_of, nbr2, small)
        if parallel:
            colouring._block_neighbours_parallel(*args, 3)
        else:
            colouring._block_neighbours(0, count.size, *args)
        assert np.all(small >= np.minimum(count, 3)) and np.array_equal(small[count <= 2], count[count <= 2])


def test_check_colouring_detects_conflict():
    pts, cells, _ = perturbed("tri", 4)
    sm = Smoother(pts, cells, block_size=1)
    nv = TABLES.n_verts[sm.model.ctype]
    colour = sm.colour.copy()
    assert check_colouring(sm.model.conn, nv, colour)
    # give two free vertices of one cell the same colour
    c = next(c for c in sm.model.conn[:, :3] if np.count_nonzero(sm.free[c]) >= 2)
    a, b = [v for v in c if sm.free[v]][:2]
    colour[a] = colour[b]
    assert not check_colouring(sm.model.conn, nv, colour)


def test_greedy_colouring_of_structured_triangles_uses_few_colours():
    # right-diagonal triangles: every node has 6 neighbours, greedy needs at most 7 colours
    p, c = g.rectangle_triangles(20, 20, pattern="right")
    sm = Smoother(p, c, block_size=1)
    assert 3 <= sm.n_colours <= 7
    conn, ctype = sm.model.conn, sm.model.ctype
    cptr, bptr, nodes, col = block_colouring(conn, TABLES.n_verts[ctype], np.ones(len(p), bool), 1)
    assert check_colouring(conn, TABLES.n_verts[ctype], col)
    assert bptr[-1] == len(p) and np.array_equal(np.sort(nodes), np.arange(len(p)))
    assert cptr[-1] == len(p)


def test_boundary_of_rectangle():
    for kind in ("tri", "quad", "mixed"):
        pts, cells, fixed = perturbed(kind, 6)
        sm = Smoother(pts, cells)
        assert np.array_equal(sm.boundary, fixed)
    p, q = g.rectangle_quads(3, 2)
    b, owner, bad = boundary_facets(q, np.ones(len(q), np.int64))
    assert len(b) == 2 * (3 + 2) and len(bad) == 0
    # every boundary edge keeps its cell's orientation (counter-clockwise: interior on the left)
    for e, c in zip(b, owner):
        mid = p[q[c]].mean(axis=0)
        a, bb = p[e[0]], p[e[1]]
        cross = (bb[0] - a[0]) * (mid[1] - a[1]) - (bb[1] - a[1]) * (mid[0] - a[0])
        assert cross > 0


def test_boundary_of_hex_block():
    n = 3
    idx = lambda i, j, k: (k * (n + 1) + j) * (n + 1) + i  # noqa: E731
    hexes = []
    for k in range(n):
        for j in range(n):
            for i in range(n):
                hexes.append([idx(i, j, k), idx(i + 1, j, k), idx(i + 1, j + 1, k), idx(i, j + 1, k),
                              idx(i, j, k + 1), idx(i + 1, j, k + 1), idx(i + 1, j + 1, k + 1), idx(i, j + 1, k + 1)])
    hexes = np.array(hexes)
    from localsmooth.cells import HEX

    mask = boundary_nodes(hexes, np.full(len(hexes), HEX), (n + 1) ** 3)
    g3 = np.array([[i, j, k] for k in range(n + 1) for j in range(n + 1) for i in range(n + 1)])
    expect = np.any((g3 == 0) | (g3 == n), axis=1)
    assert np.array_equal(mask, expect)


def test_nonmanifold_edge_nodes_are_fixed():
    # three triangles sharing edge (0, 1) (nodes 2, 3, 4 on both sides of it)
    tris = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    b, _, bad = boundary_facets(tris, np.zeros(3, np.int64))
    assert len(bad) == 1 and set(bad[0][:2]) == {0, 1}
    assert boundary_nodes(tris, np.zeros(3, np.int64), 5)[[0, 1]].all()


@pytest.mark.parametrize("kind", ["tri", "quad", "tet", "hybrid"])
def test_open_facets_compiled_and_by_numpy(kind, monkeypatch):
    """The compiled open facets (large meshes) are NumPy's: the facets without a
    neighbour by cell then facet, the cells of non-manifold facets ascending, in the
    cells' own numbering or in another."""
    from localsmooth import incidence
    from localsmooth.mesh import build_model
    from localsmooth.topology.boundary import open_facets

    if kind in ("tet", "hybrid"):
        pts, cells = g.box_mesh(4, kind)
    else:
        pts, cells, _ = perturbed(kind, 9)
    m = build_model(pts, cells)
    nbr, _ = incidence.facet_neighbours(m.conn, m.ctype)
    nbr[3, 1] = incidence.SHARED  # as if non-manifold
    nbr[len(nbr) // 2, 0] = incidence.SHARED
    rank = np.random.default_rng(2).permutation(len(nbr))
    want = [open_facets(nbr, m.ctype), open_facets(nbr, m.ctype, rank)]
    assert want[0][0].size > 0 and want[0][2].tolist() == sorted({3, len(nbr) // 2})
    monkeypatch.setattr(incidence, "COMPILED_MIN_CELLS", 0)
    got = [open_facets(nbr, m.ctype), open_facets(nbr, m.ctype, rank)]
    for w, gt in zip(want, got):
        for a, b in zip(w, gt):
            assert a.dtype == b.dtype and np.array_equal(a, b)
