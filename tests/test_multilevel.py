"""Multilevel coarse moves: hierarchy invariants, exactness of a coarse move against
the NumPy oracle, the barrier and monotone I_h at every level, thread independence,
mesh-independent cycle counts and agreement with the global Newton reference."""

import naive
import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from meshes import parallel_kernels, perturbed

import localsmooth as ls
from localsmooth import generate as g
from localsmooth.cells import QUAD, TABLES, TRIANGLE
from localsmooth.global_newton import newton
from localsmooth.metric import evaluate as evaluate_mod
from localsmooth.solve import extrapolation, iteration, terms
from localsmooth.solve import newton as nwt
from localsmooth.solve.multilevel import coarse, hierarchy
from localsmooth.solve.multilevel.schedule import PROBE_HORIZON, LevelSchedule


def bulge(points, a=0.12):
    """The smooth mesh-wide distortion of the unit square (or cube): boundary fixed."""
    p = np.array(points, dtype=float, copy=True)
    x, y = p[:, 0].copy(), p[:, 1].copy()
    if p.shape[1] == 2:
        s = np.sin(np.pi * x)
        p[:, 0] = x + a * s * np.sin(np.pi * y)
        p[:, 1] = y + a * s * np.sin(2 * np.pi * y)
        return p
    z = p[:, 2].copy()
    s = np.sin(np.pi * x) * np.sin(np.pi * z)
    p[:, 0] = x + a * s * np.sin(np.pi * y)
    p[:, 1] = y + a * s * np.sin(2 * np.pi * y)
    p[:, 2] = z + a * np.sin(np.pi * x) * np.sin(np.pi * y) * np.sin(2 * np.pi * z)
    return p


def square(kind, n):
    p, c = (g.rectangle_triangles if kind == "tri" else g.rectangle_quads)(n, n)
    return bulge(p), c


def box(kind, n):
    p, c = g.box_mesh(n, kind)
    return bulge(np.asarray(p, float), 0.08), c


def internal(sm, points=None, per_type=False):
    """Internal coordinates, cell parameters (theta 0.5, mean target) of a Smoother:
    coefficients per cell, or per cell type (``per_type``, as the driver stores them)."""
    pts = sm.model.points if points is None else points
    x = np.ascontiguousarray(np.asarray(pts, float)[sm.node_order][:, : sm.model.dim])
    th, _ = sm._theta(0.5)
    v = sm._target(x, "mean")
    ctype = sm.topology.ctype if per_type else None
    return x, evaluate_mod.cell_params(th, v, TABLES.sigma[sm.topology.ctype], ctype=ctype)


def energy(sm, x, cp):
    return float(sm._evaluate(x, cp.theta, cp.v).energy.sum())


def scratch(n_nodes, n_chunks=8, buffer=coarse.COARSE_BUFFER):
    return coarse.coarse_scratch(n_chunks, n_nodes, buffer, buffer)


MESHES = {
    "tri": lambda: square("tri", 12),
    "quad": lambda: square("quad", 12),
    "mixed": lambda: perturbed("mixed", 12, 0.2)[:2],
    "tet": lambda: box("tet", 5),
    "hex": lambda: box("hex", 5),
    "hybrid": lambda: box("hybrid", 4),
}


# ----------------------------------------------------------------------------
# the hierarchy


@pytest.mark.parametrize("kind", sorted(MESHES))
def test_hierarchy_weights_colouring(kind):
    pts, cells = MESHES[kind]()
    sm = ls.Smoother(pts, cells)
    h = sm.hierarchy()
    assert h.n_levels >= 2
    n = sm.model.n_points
    free = np.zeros(n, bool)
    free[sm.colour_nodes] = True
    counts = [n] + h.dof_counts()
    assert all(b < a for a, b in zip(counts, counts[1:]))  # every level coarser
    conn, nv = sm.topology.conn, TABLES.n_verts[sm.topology.ctype]
    for lev in h.levels:
        w = np.zeros((n, lev.dof_ptr.size - 1))
        for a in range(lev.dof_ptr.size - 1):
            sl = slice(lev.dof_ptr[a], lev.dof_ptr[a + 1])
            w[lev.dof_node[sl], a] = lev.dof_w[sl]
        assert np.all((w >= 0) & (w <= 1))
        assert not w[~free].any()  # held nodes take no part
        assert np.all(w.sum(axis=1) <= 1 + 1e-6)  # a partition of unity, tapered at held nodes
        check_blocks(sm, lev)
        # support point counts
        touched = np.array([(w[cell[:k]] > 0).any(axis=0) for cell, k in zip(conn, nv)])  # (cells, dofs)
        assert np.array_equal(lev.dof_points, TABLES.n_q[sm.topology.ctype] @ touched)


def check_blocks(sm, lev):
    """The level's blocks are runs of consecutive dofs holding every dof once, and no
    cell touches the supports of two blocks of one colour."""
    n_dofs = lev.dof_ptr.size - 1
    assert np.array_equal(np.sort(lev.dofs), np.arange(n_dofs))
    t = sm.topology
    for c in range(lev.colour_ptr.size - 1):
        touched = []
        for b in range(lev.colour_ptr[c], lev.colour_ptr[c + 1]):
            ds = lev.dofs[lev.block_ptr[b]:lev.block_ptr[b + 1]]
            assert ds.size and np.array_equal(ds, np.arange(ds[0], ds[0] + ds.size))
            nodes = np.unique(np.concatenate([lev.dof_node[lev.dof_ptr[a]:lev.dof_ptr[a + 1]] for a in ds]))
            cells = np.concatenate([t.node_cell[t.node_ptr[j]:t.node_ptr[j + 1]] for j in nodes])
            touched.append(np.unique(cells))
        touched = np.concatenate(touched)
        assert np.unique(touched).size == touched.size


@pytest.mark.parametrize("kind", ["tri", "quad", "tet"])
def test_blocks_of_neighbouring_dofs(kind):
    """On a mesh large enough for blocks of several dofs, the blocks of one colour
    still share no cell, and a coarse sweep's reported decrease is the true one."""
    pts, cells = square(kind, 99) if kind != "tet" else box(kind, 16)
    sm = ls.Smoother(pts, cells)
    x, cp = internal(sm)
    h = sm.hierarchy()
    sizes = [int(np.diff(lev.block_ptr).max()) for lev in h.levels]
    assert sizes[0] == hierarchy.block_size(h.dof_counts()[0], sm.colour_nodes.size) > 1
    for lev in h.levels:
        check_blocks(sm, lev)
    wk, de, cbuf, dn, gain, part = scratch(x.shape[0])
    prm = nwt.sweep_params(0.9, 0.0)
    base = energy(sm, x, cp)
    dec, n_moved = coarse.coarse_sweep(x, sm.topology, TABLES, sm.model.dim, h.levels[0], cp, prm, wk, de, cbuf, dn, gain,
                                   part)
    assert n_moved > 0 and base - energy(sm, x, cp) == pytest.approx(dec, rel=1e-6)


def _csr(a):
    """CSR ``(ptr, col, val)`` of a dense non-negative matrix."""
    ptr = np.concatenate([[0], np.cumsum((a > 0).sum(axis=1))]).astype(np.int64)
    r, c = np.nonzero(a)
    return ptr, c.astype(np.int64), a[r, c]


def _dense(ptr, col, val, shape):
    out = np.zeros(shape)
    for i in range(shape[0]):
        cols = col[ptr[i]:ptr[i + 1]]
        assert np.unique(cols).size == cols.size  # no repeated column in a row
        out[i, cols] = val[ptr[i]:ptr[i + 1]]
    return out


@pytest.mark.parametrize("drop", [0.0, 0.05])
@pytest.mark.parametrize("shape", ["sparse", "wide"])
def test_compose_is_the_sparse_product(drop, shape):
    """The parallel weight product against a dense product, over many chunks (rows of 7
    per chunk), with and without dropped entries; ``wide``: rows of ``F`` with one entry
    each and dense rows of ``P``, so the product has many more entries than ``F``."""
    rng = np.random.default_rng(5)

    def rand(rows, cols, density):
        return rng.uniform(0, 1, (rows, cols)) * (rng.uniform(size=(rows, cols)) < density)

    fa, pa = (rand(300, 80, 0.05), rand(80, 40, 0.1)) if shape == "sparse" else (rand(300, 80, 0.02), rand(80, 40, 0.9))
    if shape == "wide":
        fa[np.arange(300), rng.integers(0, 80, 300)] = 0.5
    (f_ptr, f_col, f_val), (p_ptr, p_col, p_val) = _csr(fa), _csr(pa)
    ptr, col, val = hierarchy.compose(f_ptr, f_col.astype(np.int32), f_val, p_ptr, p_col.astype(np.int32), p_val, 40,
                                      drop, rows_per_chunk=7)  # int32 columns, as the set-up's
    out = _dense(ptr, col, val, (300, 40))
    ref = fa @ pa
    ref[ref < drop] = 0.0
    assert np.count_nonzero(ref) == col.size
    if shape == "wide":
        assert col.size > 3 * np.count_nonzero(fa)
    np.testing.assert_allclose(out, ref, rtol=1e-14, atol=0)


@pytest.mark.parametrize("kind", sorted(MESHES))
def test_graphs_against_sets(kind):
    """The edge graph of the cells and the graph of the aggregates, against sets of the
    cell edges and of the aggregates' neighbours: rows ascending, no loops."""
    from localsmooth.cells import EDGES

    pts, cells = MESHES[kind]()
    t = ls.Smoother(pts, cells).topology
    n = t.node_ptr.size - 1
    nbrs = [set() for _ in range(n)]
    for cell, code in zip(t.conn, t.ctype):
        for a, b in EDGES[int(code)]:
            nbrs[cell[a]].add(int(cell[b]))
            nbrs[cell[b]].add(int(cell[a]))
    ptr, adj = hierarchy.node_graph(t)
    assert [list(adj[ptr[i]:ptr[i + 1]]) for i in range(n)] == [sorted(s) for s in nbrs]
    agg = np.random.default_rng(1).integers(0, n // 3, n)
    agg = np.unique(agg, return_inverse=True)[1].astype(np.int64)
    na = int(agg.max()) + 1
    q_ptr, q_adj = hierarchy.coarse_graph(ptr, adj, agg, na)
    ref = [set() for _ in range(na)]
    for i in range(n):
        ref[agg[i]].update(int(agg[j]) for j in nbrs[i] if agg[j] != agg[i])
    assert [list(q_adj[q_ptr[a]:q_ptr[a + 1]]) for a in range(na)] == [sorted(s) for s in ref]


def test_transpose_and_jacobi():
    rng = np.random.default_rng(3)
    a = rng.uniform(0, 1, (57, 23)) * (rng.uniform(size=(57, 23)) < 0.2)
    t_ptr, rows, vals = hierarchy.transpose(*_csr(a), 23)
    assert rows.dtype == np.int32 and vals.dtype == np.float32
    assert np.array_equal(_dense(t_ptr, rows, vals.astype(float), (23, 57)), a.T.astype(np.float32))
    assert all(np.all(np.diff(rows[t_ptr[c]:t_ptr[c + 1]]) > 0) for c in range(23))
    # I - omega D^-1 L of a path graph with a held node
    ptr = np.array([0, 1, 3, 5, 6], np.int64)
    adj = np.array([1, 0, 2, 1, 3, 2], np.int64)
    held = np.array([False, False, True, False])
    j = _dense(*hierarchy._jacobi(ptr, adj, held, 0.5), (4, 4))
    np.testing.assert_array_equal(j, [[0.5, 0.5, 0, 0], [0.25, 0.5, 0.25, 0], [0, 0, 0, 0], [0, 0, 0.5, 0.5]])


@pytest.mark.parametrize("kind", sorted(MESHES))
def test_block_conflicts_against_cells(kind):
    """The blocks' conflict matrix: blocks ``p`` and ``q`` conflict exactly when some cell
    touches the supports of a dof of each (blocks of 3 dofs)."""
    pts, cells = MESHES[kind]()
    sm = ls.Smoother(pts, cells)
    t = sm.topology
    nv = TABLES.n_verts[t.ctype]
    for lev in sm.hierarchy().levels:
        n_dofs = lev.dof_ptr.size - 1
        phi_ptr, phi_dof, _ = hierarchy.transpose(lev.dof_ptr, lev.dof_node.astype(np.int64),
                                                   lev.dof_w.astype(float), t.node_ptr.size - 1)
        points, conflict = hierarchy.support_and_conflicts(phi_ptr, phi_dof.astype(np.int64), n_dofs, 3, t)
        assert np.array_equal(points, lev.dof_points)
        ref = np.zeros_like(conflict)
        for cell, k in zip(t.conn, nv):
            blocks = {int(phi_dof[f]) // 3 for v in cell[:k] for f in range(phi_ptr[v], phi_ptr[v + 1])}
            for p_ in blocks:
                for q_ in blocks:
                    ref[p_, q_] = 1
        assert np.array_equal(conflict, ref)


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 threads")
def test_hierarchy_does_not_depend_on_the_thread_count():
    pts, cells = square("tri", 40)
    built = []
    for k in (1, 2):
        numba.set_num_threads(k)
        try:
            built.append(hierarchy.build_hierarchy(ls.Smoother(pts, cells).topology,
                                                   ls.Smoother(pts, cells)._unconstrained()))
        finally:
            numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    for a, b in zip(*(h.levels for h in built)):
        assert all(np.array_equal(x, y) for x, y in zip(a, b))


@pytest.mark.parametrize("drop", [0.0, hierarchy.DROP])
def test_partition_of_unity_without_held_nodes(drop, monkeypatch):
    monkeypatch.setattr(hierarchy, "DROP", drop)
    p, c = g.rectangle_triangles(10, 10)
    sm = ls.Smoother(p, c, detect_boundary=False)
    for lev in sm.hierarchy().levels:
        s = np.bincount(lev.dof_node, weights=lev.dof_w.astype(float), minlength=sm.model.n_points)
        # exact (to float32) without dropping; dropped weights lose at most a few DROP
        assert np.all(s <= 1 + 1e-6) and np.all(s >= 1 - 1e-6 - 10 * drop)
        if drop == 0.0:
            assert np.allclose(s, 1.0, atol=1e-6)


def test_hierarchy_built_once_and_only_when_needed():
    pts, cells, _ = perturbed("tri", 16, 0.2)
    sm = ls.Smoother(pts, cells)
    r = sm.smooth(levels="auto")  # local distortion: the fine sweeps never stall
    assert sm._hierarchy is None
    assert all(rec.levels == 1 for rec in r.history)
    h = sm.hierarchy()
    sm.smooth(levels=4, cycle="full", max_iterations=2, tol=0)
    assert sm.hierarchy() is h


# ----------------------------------------------------------------------------
# one coarse move, against the NumPy oracle


@pytest.mark.parametrize("kind", sorted(MESHES))
def test_coarse_move_derivatives_and_gain(kind):
    pts, cells = MESHES[kind]()
    sm = ls.Smoother(pts, cells)
    x, cp = internal(sm)
    dim = sm.model.dim
    lev = sm.hierarchy().levels[0]
    a = int(np.argmax(np.diff(lev.dof_ptr)))
    sl = slice(lev.dof_ptr[a], lev.dof_ptr[a + 1])
    nodes, w = lev.dof_node[sl], lev.dof_w[sl].astype(float)
    dense = np.zeros(x.shape[0])
    dense[nodes] = w
    buf = terms.term_buffers(coarse.COARSE_BUFFER)
    m, e0, g0, g1, g2, h00, h01, h02, h11, h12, h22 = coarse._gather(
        dense, x, sm.topology, TABLES, dim, lev, cp, 0.0, np.empty(8), buf, True, lev.dof_ptr[a], lev.dof_ptr[a + 1])
    assert m > 0
    grad = np.array([g0, g1, g2][:dim])
    hess = np.array([[h00, h01, h02], [h01, h11, h12], [h02, h12, h22]])[:dim, :dim]
    base = energy(sm, x, cp)

    def moved(delta):
        y = x.copy()
        y[nodes] += w[:, None] * delta
        return y

    def I(delta):
        return energy(sm, moved(delta), cp)

    rng = np.random.default_rng(3)
    u = rng.normal(size=dim)
    u /= np.linalg.norm(u)
    h = 1e-4 * np.ptp(x, axis=0).max() / 12
    # central differences of the global I_h along the coarse move
    fd_g = (I(h * u) - I(-h * u)) / (2 * h)
    fd_h = (I(h * u) - 2 * base + I(-h * u)) / h**2
    assert fd_g == pytest.approx(grad @ u, rel=1e-5, abs=1e-7 * abs(base))
    assert fd_h == pytest.approx(u @ hess @ u, rel=1e-4)
    # the patch energy stored in the buffer is exact for any displacement
    d = 0.3 * h * 10 * u
    exact = nwt.patch_value(buf, m, dim, *np.pad(d, (0, 3 - dim)), 0.0)
    assert exact - e0 == pytest.approx(I(d) - base, rel=1e-7, abs=1e-12 * abs(base))
    # the NumPy oracle agrees with the kernels' evaluation of I_h along the move
    codes = sm.topology.ctype
    conn_list = [(cell[:TABLES.n_verts[t]], int(t)) for cell, t in zip(sm.topology.conn, codes)]
    y = moved(d)
    assert naive.mesh_energy(y, conn_list, 0.5, float(cp.v[0])) == pytest.approx(I(d), rel=1e-10)
    # the move as a whole: the reported decrease is the true decrease of I_h
    wk, de, cbuf, dn, gain, part = scratch(x.shape[0])
    prm = nwt.sweep_params(0.9, 0.0)
    y = x.copy()
    dec, n_moved = coarse.coarse_sweep(y, sm.topology, TABLES, dim, lev, cp, prm, wk, de, cbuf, dn, gain, part)
    assert n_moved > 0 and dec > 0
    assert base - energy(sm, y, cp) == pytest.approx(dec, rel=1e-6)
    assert not dn.any()  # the per-thread scratch is left zeroed


@pytest.mark.parametrize("kind", ["tri", "quad"])
@pytest.mark.parametrize("eps", [0.0, 0.05])
def test_compact_passes_match_the_general_passes(kind, eps):
    """On an all-triangle or all-quadrilateral mesh with per-type coefficients the
    coarse passes take their compact form (``_gather_triangles``, ``_trials_triangles``,
    ``_gather_quads``, ``_trials_quads``); with per-cell coefficients the general one.
    Both give the same sums, the same stored point terms, the same infeasible steps (a
    long step that inverts cells) and the same penalised form."""
    pts, cells = square(kind, 16)
    sm = ls.Smoother(pts, cells)
    x, cp_cell = internal(sm)
    _, cp_type = internal(sm, per_type=True)
    assert cp_cell.one_type < 0 and cp_type.one_type == (TRIANGLE if kind == "tri" else QUAD)
    prm = nwt.sweep_params(0.9, eps)
    for lev in sm.hierarchy().levels[:2]:
        a = int(np.argmax(np.diff(lev.dof_ptr)))
        lo, hi = lev.dof_ptr[a], lev.dof_ptr[a + 1]
        dense = np.zeros(x.shape[0])
        dense[lev.dof_node[lo:hi]] = lev.dof_w[lo:hi]
        bufs = [np.zeros((terms.N_TERMS, int(lev.dof_points[a]))) for _ in range(2)]
        out = [coarse._gather(dense, x, sm.topology, TABLES, 2, lev, cp, eps, np.empty(8), buf, True, lo, hi)
               for cp, buf in zip((cp_cell, cp_type), bufs)]
        assert out[0][0] == out[1][0] > 0
        np.testing.assert_allclose(out[1][1:], out[0][1:], rtol=1e-12, atol=1e-12 * abs(out[0][1]))
        m = out[0][0]
        np.testing.assert_allclose(bufs[1][:m], bufs[0][:m], rtol=1e-12, atol=1e-14)
        g = np.array(out[0][2:4])
        for scale in (1e-3, 10.0):
            step = -scale * g / np.linalg.norm(g) * np.ptp(x, axis=0).max()
            res = []
            for cp in (cp_cell, cp_type):
                de = np.zeros(coarse.TRIAL_BATCH)
                s_min = coarse._trials(dense, x, sm.topology, TABLES, 2, lev, cp, prm, np.empty(8), de, 0, 0,
                                   step[0], step[1], 0.0, lo, hi)
                res.append((s_min, de))
            assert res[0][0] == res[1][0]
            if scale > 1 and eps == 0.0:
                assert res[0][0] > 0  # the long step inverts cells: infeasible in the barrier form
            k = res[0][0]
            np.testing.assert_allclose(res[1][1][k:], res[0][1][k:], rtol=1e-10,
                                       atol=1e-12 * abs(out[0][1]))
        # and the exact energy change at a feasible step, from the NumPy evaluation
        if eps == 0.0:
            de = np.zeros(coarse.TRIAL_BATCH)
            step = -1e-3 * g / np.linalg.norm(g) * np.ptp(x, axis=0).max()
            coarse._trials(dense, x, sm.topology, TABLES, 2, lev, cp_type, prm, np.empty(8), de, 0, 0,
                       step[0], step[1], 0.0, lo, hi)
            y = x.copy()
            y[lev.dof_node[lo:hi]] += lev.dof_w[lo:hi, None].astype(float) * step
            assert de[0] == pytest.approx(energy(sm, y, cp_type) - energy(sm, x, cp_type), rel=1e-7)


@pytest.mark.parametrize("per_type", [False, True])
def test_trial_step_path_matches_buffered_path(per_type):
    """A support too large for the buffer takes the trial-step line search (and, in a
    colour with few dofs, the parallel split over its nodes): still exact and monotone."""
    pts, cells = square("tri", 24)
    sm = ls.Smoother(pts, cells)
    x, cp = internal(sm, per_type=per_type)
    prm = nwt.sweep_params(0.9, 0.0)
    for lev in sm.hierarchy().levels:
        for buffer in (coarse.COARSE_BUFFER, 1):
            wk, de, cbuf, dn, gain, part = scratch(x.shape[0], buffer=buffer)
            y = x.copy()
            e_before = energy(sm, y, cp)
            dec, _ = coarse.coarse_sweep(y, sm.topology, TABLES, 2, lev, cp, prm, wk, de, cbuf, dn, gain, part)
            assert e_before - energy(sm, y, cp) == pytest.approx(dec, rel=1e-6, abs=1e-12 * e_before)
            assert dec >= 0 and sm._evaluate(y, cp.theta, cp.v).n_inverted.sum() == 0


# ----------------------------------------------------------------------------
# guarantees at every level


def _levels_monotone(pts, cells, eps=0.0):
    sm = ls.Smoother(pts, cells)
    x, cp = internal(sm, pts)
    dim = sm.model.dim
    prm = nwt.sweep_params(0.9, eps)
    wk, de, cbuf, dn, gain, part = scratch(x.shape[0])
    e = energy(sm, x, cp)
    for _ in range(2):
        for lev in sm.hierarchy().levels[::-1]:
            coarse.coarse_sweep(x, sm.topology, TABLES, dim, lev, cp, prm, wk, de, cbuf, dn, gain, part)
            vals = sm._evaluate(x, cp.theta, cp.v)
            assert vals.n_inverted.sum() == 0
            e_new = float(vals.energy.sum())
            assert e_new <= e * (1 + 1e-13)
            e = e_new
    return sm, x


@settings(max_examples=12, deadline=None)
@given(kind=st.sampled_from(["tri", "quad", "mixed", "tet", "hex", "hybrid"]),
       amp=st.floats(0.0, 0.24), smooth=st.booleans(), seed=st.integers(0, 2**16))
def test_valid_stays_valid_and_energy_never_rises_at_every_level(kind, amp, smooth, seed):
    if kind in ("tri", "quad", "mixed"):
        pts, cells, fixed = perturbed(kind, 10, amp, seed)
        if smooth:
            pts = bulge(pts, 0.1)
    else:
        pts, cells = g.box_mesh(4, kind)
        pts = np.asarray(pts, float)
        if smooth:
            pts = bulge(pts, 0.06)
        pts = g.perturb_valid(pts, cells, amp, seed=seed)
    sm, x = _levels_monotone(pts, cells)
    held = ~np.isin(np.arange(sm.model.n_points), sm.colour_nodes)
    x0 = np.asarray(pts, float)[sm.node_order][:, : sm.model.dim]
    assert np.array_equal(x[held], x0[held])  # fixed nodes bit-identical


@settings(max_examples=10, deadline=None)
@given(kind=st.sampled_from(["tri", "quad", "mixed", "tet", "hex"]), amp=st.floats(0.0, 0.24),
       bump=st.floats(0.0, 0.12), seed=st.integers(0, 2**16))
def test_extrapolated_cycles_keep_the_invariants(kind, amp, bump, seed):
    """Full cycles with their extrapolation: valid at every record, I_h never rises, the
    fixed nodes bit-identical, every record's monitor that of its mesh."""
    if kind in ("tri", "quad", "mixed"):
        pts, cells, _ = perturbed(kind, 10, amp, seed)
        pts = bulge(pts, bump)
    else:
        pts, cells = g.box_mesh(4, kind)
        pts = g.perturb_valid(bulge(np.asarray(pts, float), bump / 2), cells, amp, seed=seed)
    sm = ls.Smoother(pts, cells)
    seen = []
    res = sm.smooth(levels=10, cycle="full", max_iterations=4, tol=0, snapshot=lambda k, p: seen.append(p.copy()))
    e = [r.energy for r in res.history]
    assert all(b <= a * (1 + 1e-13) for a, b in zip(e, e[1:]))
    v = sm.target_sizes(pts, "mean")  # the run's target: the input's mean size
    for rec, p in zip(res.history[1:], seen):
        q = sm.quality(p, target=v)
        assert q.n_inverted_points == 0 and rec.n_inverted == 0
        assert rec.energy == pytest.approx(q.energy, rel=1e-11)
        assert rec.q_min == pytest.approx(q.q_theta_min, rel=1e-11)
    assert np.array_equal(res.points[sm.fixed], np.asarray(pts, float)[sm.fixed])


def test_smooth_history_monotone_and_fixed_nodes_with_levels():
    pts, cells = square("quad", 20)
    res = ls.smooth(pts, cells, levels=10, cycle="full", max_iterations=8, tol=0)
    e = [r.energy for r in res.history]
    assert all(b <= a * (1 + 1e-13) for a, b in zip(e, e[1:]))
    assert res.valid and all(r.levels > 1 for r in res.history[1:])
    b = g.boundary_mask_rectangle(pts)
    assert np.array_equal(res.points[b], pts[b])


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 threads")
@pytest.mark.parametrize("kind", ["tri", "hex"])
def test_thread_count_independence(kind):
    pts, cells = square(kind, 16) if kind == "tri" else box(kind, 5)
    sm = ls.Smoother(pts, cells)
    with parallel_kernels():
        out = [sm.smooth(levels=20, cycle=cy, threads=t, max_iterations=5, tol=0).points
               for cy in ("full", "adaptive") for t in (1, 2)]
    with parallel_kernels(False):  # the serial variants of the sweep and the scan: the same bits
        out += [sm.smooth(levels=20, cycle=cy, max_iterations=5, tol=0).points for cy in ("full", "adaptive")]
    assert np.array_equal(out[0], out[1]) and np.array_equal(out[2], out[3])
    assert np.array_equal(out[0], out[4]) and np.array_equal(out[2], out[5])


def test_sliding_nodes_take_no_part_in_coarse_moves():
    p, q, b = g.annulus(8, 24)
    sm = ls.Smoother(bulge(p / 2.5 + 0.5, 0.02), q, boundary="slide")
    sliding = sm.constraints.kind[np.arange(sm.model.n_points)] != 0
    for lev in sm.hierarchy().levels:
        assert not np.isin(lev.dof_node, np.flatnonzero(sliding)).any()
    r = sm.smooth(levels=10, cycle="full", max_iterations=5, tol=0)
    assert r.valid


def test_option_errors():
    pts, cells = square("tri", 6)
    sm = ls.Smoother(pts, cells)
    for bad in (0, -1, 1.5, "two", True):
        with pytest.raises(ValueError, match="levels"):
            sm.smooth(levels=bad)
    with pytest.raises(ValueError, match="cycle"):
        sm.smooth(levels=3, cycle="w")


def test_levels_one_is_the_single_level_sweep():
    pts, cells = square("tri", 12)
    sm = ls.Smoother(pts, cells)
    a = sm.smooth(levels=1, max_iterations=5, tol=0)
    b = ls.Smoother(pts, cells).smooth(levels=1, max_iterations=5, tol=0)
    assert np.array_equal(a.points, b.points) and sm._hierarchy is None


# ----------------------------------------------------------------------------
# what multilevel is for


def cycles_to(res, e_final, rel=1e-6):
    return next(r.iteration for r in res.history if r.energy <= e_final * (1 + rel))


@pytest.mark.parametrize("kind,sizes", [("tri", (16, 32, 64)), ("quad", (16, 32, 64)),
                                        ("tet", (10, 20)), ("hex", (5, 10, 15))])
def test_cycle_count_does_not_grow_with_the_mesh(kind, sizes, monkeypatch):
    """Counted with one fine sweep per cycle, so that the count measures the coarse
    levels: with the default's three the fine sweeps do more of the work on the small
    meshes, whose counts then rise to the bound from below (quads 3, 5, 5). The
    default is checked not to need more cycles than that on the largest mesh. The runs
    stop once a cycle lowers ``I_h`` by less than 1e-10 of itself (the minimum then
    known to about 1e-11 relative, far inside the 1e-6 the counts use)."""
    counts, single = [], []
    for n in sizes:
        pts, cells = square(kind, n) if kind in ("tri", "quad") else box(kind, n)
        sm = ls.Smoother(pts, cells)
        monkeypatch.setattr(iteration, "CYCLE_FINE_SWEEPS", 1)
        ref = sm.smooth(levels=30, cycle="full", max_iterations=60, criterion="energy", energy_tol=1e-10)
        assert ref.reason == "energy"
        e_final = ref.history[-1].energy
        counts.append(cycles_to(ref, e_final))
        one = sm.smooth(levels=1, max_iterations=counts[-1], tol=0)
        single.append(one.history[-1].energy / e_final - 1)
    # bounded: never more cycles on the larger mesh (one cycle of slack for rounding)
    assert all(b <= a + 1 for a, b in zip(counts, counts[1:])), counts
    assert max(counts) <= 20
    # while as many single-level sweeps leave the larger meshes ever further from the minimum
    assert single[-1] > single[0] and single[-1] > 1e-4, single
    monkeypatch.undo()
    default = sm.smooth(levels=30, cycle="full", max_iterations=60, criterion="energy", energy_tol=1e-10)
    assert cycles_to(default, min(e_final, default.history[-1].energy)) <= counts[-1]


def test_extrapolation_factor_is_the_parabola_minimiser():
    for b, c in [(-2.0, 1.5), (-0.3, 0.1), (-1.0, 0.05)]:
        e = [3.0 + b * s + c * s * s for s in (-1.0, 0.0, 1.0)]
        assert extrapolation.extrapolation_factor(*e, s_max=100.0) == pytest.approx(-b / (2 * c), rel=1e-12)
    assert extrapolation.extrapolation_factor(3.5, 3.0, 2.52, s_max=2.0) == 2.0  # capped (minimiser 24.5)
    assert extrapolation.extrapolation_factor(1.0, 3.0, 2.0) is None  # opens downwards
    assert extrapolation.extrapolation_factor(1.0, 0.5, 3.0) is None  # minimiser below 0
    assert extrapolation.extrapolation_factor(np.inf, 1.0, 0.5) is None


def test_extrapolate_takes_the_lowest_accepted_trial():
    tried = []

    def bowl(s, m=1.6):
        tried.append(s)
        return (s - m) ** 2

    assert extrapolation.extrapolate(bowl, bowl(-1), bowl(0)) == pytest.approx(1.6, rel=1e-12)
    assert tried[2:] == [1.0, pytest.approx(1.6)]
    # s = 1 refused (an inverted point, or Q_min below its floor): s = 1/2 instead
    assert extrapolation.extrapolate(lambda s: np.inf if s >= 1 else (s - 0.4) ** 2, 1.96, 0.16) == 0.5
    # no trial lowers the energy: the cycle's end is kept
    assert extrapolation.extrapolate(lambda s: 1.0 + s * s, 2.0, 1.0) == 0.0
    # the parabola's minimiser is worse than s = 1: s = 1 is kept
    assert extrapolation.extrapolate(lambda s: {1.0: 0.5}.get(s, 0.9), 2.0, 1.0) == 1.0


def test_cycle_extrapolation_moves_the_free_nodes_along_the_cycle(monkeypatch):
    """The record ends at x + s (x - x_start) on the free nodes, with a lower I_h than the
    cycle's end, and no lower Q_min than before or after the cycle; the rest is unmoved."""
    pts, cells = square("tri", 64)
    sm = ls.Smoother(pts, cells)
    ext = sm.smooth(levels=30, cycle="full", max_iterations=1, tol=0)
    monkeypatch.setattr(iteration, "CYCLE_EXTRAPOLATION", False)
    plain = sm.smooth(levels=30, cycle="full", max_iterations=1, tol=0)
    s = ext.history[1].extrapolation
    assert s > 0 and plain.history[1].extrapolation == 0
    free = sm.free
    x0, x1 = np.asarray(pts, float), plain.points
    assert np.array_equal(ext.points[free], (x1 + s * (x1 - x0))[free])
    assert np.array_equal(ext.points[~free], x0[~free])
    rec = ext.history[1]
    assert rec.energy < plain.history[1].energy
    assert rec.energy == pytest.approx(sm.quality(ext.points).energy, rel=1e-12)
    assert rec.q_min >= min(ext.history[0].q_min, plain.history[1].q_min)
    assert rec.q_min == pytest.approx(sm.quality(ext.points).q_theta_min, rel=1e-12)


@pytest.mark.parametrize("kind", ["tri", "quad"])
def test_extrapolation_saves_cycles_on_the_smooth_bulge(kind, monkeypatch):
    pts, cells = square(kind, 64)
    sm = ls.Smoother(pts, cells)
    ext = sm.smooth(levels=30, cycle="full", max_iterations=25, tol=0)
    monkeypatch.setattr(iteration, "CYCLE_EXTRAPOLATION", False)
    plain = sm.smooth(levels=30, cycle="full", max_iterations=25, tol=0)
    e_final = min(ext.history[-1].energy, plain.history[-1].energy)
    assert ext.history[-1].energy == pytest.approx(plain.history[-1].energy, rel=1e-9)  # the same minimum
    assert cycles_to(ext, e_final) < cycles_to(plain, e_final)
    assert sum(r.extrapolation > 0 for r in ext.history) >= 10


@pytest.mark.parametrize("kind", ["tri", "quad", "hex"])
def test_same_minimum_as_global_newton(kind):
    pts, cells = square(kind, 10) if kind in ("tri", "quad") else box(kind, 4)
    sm = ls.Smoother(pts, cells)
    ml_res = sm.smooth(levels=10, cycle="full", max_iterations=200, tol=0, energy_tol=1e-13, criterion="energy")
    nw = newton(sm, max_iter=60, tol=0, energy_tol=1e-14, criterion="energy")
    assert ml_res.history[-1].energy == pytest.approx(nw.history[-1].energy, rel=1e-8)


def test_same_minimum_with_per_cell_targets():
    p, c, widths = g.graded_quads(16, 0.85)
    pts = g.perturb(p, 0.2 * widths.min(), g.boundary_mask_rectangle(p), seed=2)
    sm = ls.Smoother(pts, c)
    a = sm.smooth(levels=10, cycle="full", target="initial", theta=0.3, max_iterations=300, tol=0,
                  energy_tol=1e-13, criterion="energy")
    nw = newton(sm, target="initial", theta=0.3, max_iter=60, tol=0, energy_tol=1e-14, criterion="energy")
    assert a.history[-1].energy == pytest.approx(nw.history[-1].energy, rel=1e-8)


def test_coarse_moves_unfold_the_collapsed_annulus_in_few_cycles():
    counts = {}
    for nr, na in [(6, 18), (12, 36), (24, 72)]:
        pts, quads, b = g.annulus(nr, na)
        folded = pts.copy()
        folded[~b] = 0.0
        with pytest.warns(UserWarning, match="shared"):
            res = ls.smooth(folded, quads, theta=0.2, levels=30, max_iterations=200)
        assert res.valid and res.untangle_iterations > 0
        counts[nr] = next(r.iteration for r in res.history if r.n_inverted == 0)
    # single-level sweeps need 21, 80 and 314 sweeps here (bench/results/untangle.md)
    assert max(counts.values()) <= 5, counts


def test_auto_uses_coarse_levels_for_smooth_distortion_only():
    pts, cells = square("tri", 48)
    res = ls.smooth(pts, cells, max_iterations=60)
    assert any(r.levels > 1 for r in res.history) and res.converged
    # convergence is confirmed by a cycle over every level
    assert res.history[-1].levels == max(r.levels for r in res.history)
    one = ls.smooth(pts, cells, levels=1, max_iterations=len(res.history) - 1, tol=0)
    assert res.after.q_theta_min > one.after.q_theta_min + 0.1
    rnd, c2, _ = perturbed("tri", 48, 0.2)
    r2 = ls.smooth(rnd, c2)
    assert all(r.levels == 1 for r in r2.history)


def test_schedule_does_not_rate_the_sweep_across_the_phase_switch():
    """The first smooth-phase record's energy change spans the switch from the
    penalised to the barrier functional: it must not count as a fine-sweep gain (it
    made the stall test probe the coarse levels right after every untangling)."""
    sm = ls.Smoother(*square("tri", 8))
    built = []

    def build():
        built.append(1)
        return sm.hierarchy()

    sch = LevelSchedule(build, 30, lambda: 1.0, "adaptive", n_inverted=100)
    assert sch.levels_for(1, "untangle") == ()
    sch.update(1, "untangle", (), [], 5.0, n_inverted=10)  # folds more than halved: local
    # the switch record: its "gain" (penalised energy minus barrier energy) is negative
    assert sch.levels_for(2, "smooth") == ()
    sch.update(2, "smooth", (), [], -3.0)
    assert sch.fine_gains == []
    sch.update(3, "smooth", (), [], 1.0)
    assert sch.levels_for(4, "smooth") == ()  # one rated gain: no stall test yet
    sch.update(4, "smooth", (), [], 0.5)  # the gains halve: local distortion
    assert sch.levels_for(5, "smooth") == () and not built
    sch.update(5, "smooth", (), [], 0.49)  # stalled: the next cycle probes every level
    assert sch.levels_for(6, "smooth") == tuple(range(sm.hierarchy().n_levels - 2, -1, -1))
    assert built == [1]


def test_schedule_does_not_probe_within_the_horizon():
    """Stalled fine sweeps start a probe only if their gains, decaying at the ratio of the
    last two, would need at least ``PROBE_HORIZON`` more sweeps to meet the energy test
    (``sweeps_left = log(energy_tol I_h / g) / log(r)``); without an energy test the
    horizon is infinite and the stall test alone decides."""
    sm = ls.Smoother(*square("tri", 8))
    built = []

    def build():
        built.append(1)
        return sm.hierarchy()

    energy, tol = 1000.0, 1e-6
    # r = 0.92, g = 0.0092: log(1e-3 / 0.0092) / log(0.92) = 26.6 sweeps left
    sch = LevelSchedule(build, 30, lambda: 1.0, "adaptive", energy_tol=tol)
    sch.update(1, "smooth", (), [], 0.01, energy=energy)
    sch.update(2, "smooth", (), [], 0.0092, energy=energy)
    assert sch.sweeps_left() == pytest.approx(np.log(tol * energy / 0.0092) / np.log(0.92), rel=1e-12)
    assert 26 < sch.sweeps_left() < PROBE_HORIZON
    assert sch.levels_for(3, "smooth") == () and not built
    # a hundredth of the energy (larger relative gains): 81 sweeps left, beyond the horizon
    sch.update(3, "smooth", (), [], 0.0092 * 0.92, energy=energy / 100)
    assert sch.sweeps_left() == pytest.approx(np.log(tol * energy / 100 / (0.0092 * 0.92)) / np.log(0.92), rel=1e-12)
    assert sch.sweeps_left() > 2 * PROBE_HORIZON
    assert sch.levels_for(4, "smooth") == tuple(range(sm.hierarchy().n_levels - 2, -1, -1)) and built == [1]
    # no energy test (criterion 'qmin' or tol = 0): the stall test alone
    sch2 = LevelSchedule(build, 30, lambda: 1.0, "adaptive", energy_tol=0.0)
    sch2.update(1, "smooth", (), [], 0.01, energy=energy)
    sch2.update(2, "smooth", (), [], 0.0092, energy=energy)
    assert sch2.sweeps_left() == np.inf and sch2.levels_for(3, "smooth") != ()
    # gains that do not decay: infinitely many sweeps left
    sch3 = LevelSchedule(build, 30, lambda: 1.0, "adaptive", energy_tol=tol)
    sch3.update(1, "smooth", (), [], 0.01, energy=energy)
    sch3.update(2, "smooth", (), [], 0.0101, energy=energy)
    assert sch3.sweeps_left() == np.inf


def test_auto_keeps_single_level_sweeps_after_untangling_a_local_fold():
    """A randomly perturbed mesh with a few folded nodes: after the untangling sweeps the
    default (``levels='auto'``) keeps to the fine sweeps, as on the unfolded mesh."""
    pts, cells, _ = perturbed("quad", 40, 0.2, 1)
    sm = ls.Smoother(pts, cells)
    q, _ = g.tangle(pts, sm.free, fraction=0.004, distance=(1.0, 2.0), h=1 / 40, seed=1)
    r = sm.smooth(q)
    assert r.untangle_iterations > 0 and r.valid and r.converged
    assert all(rec.levels == 1 for rec in r.history)
    assert sm._hierarchy is None


def test_iterations_and_sweeps_are_counted_apart(tmp_path):
    """An iteration with coarse levels is one record but three fine sweeps: ``tol=0`` runs
    exactly ``max_iterations`` iterations, ``res.sweeps`` counts the fine sweeps, and the
    history says which iteration ran how many."""
    pts, cells = square("tri", 24)
    sm = ls.Smoother(pts, cells)
    res = sm.smooth(levels=30, cycle="full", max_iterations=2, tol=0)
    assert res.iterations == 2 and len(res.history) == 3
    assert [r.iteration for r in res.history] == [0, 1, 2]
    assert [r.sweeps for r in res.history] == [0, iteration.CYCLE_FINE_SWEEPS, iteration.CYCLE_FINE_SWEEPS]
    assert res.sweeps == 2 * iteration.CYCLE_FINE_SWEEPS
    assert all(r.levels > 1 for r in res.history[1:])
    single = sm.smooth(levels=1, max_iterations=4, tol=0)
    assert single.iterations == single.sweeps == 4
    res.write_history(tmp_path / "h.csv")
    head = (tmp_path / "h.csv").read_text().splitlines()
    cols = head[0].split(",")
    assert cols[0] == "iteration" and "sweeps" in cols and "levels" in cols
    assert [row.split(",")[cols.index("sweeps")] for row in head[1:]] == ["0", "3", "3"]


def test_second_process_leaves_the_coarse_moves_in_the_cache():
    """``python -m localsmooth.ahead triangle`` (the command line's second process,
    localsmooth.ahead) exits 0 with the triangle family's hierarchy and coarse moves in
    the cache. Last in this file, whose tests have compiled those kernels already: the
    process loads them rather than compiling them again next to the test workers."""
    import subprocess
    import sys

    from localsmooth import ahead

    r = subprocess.run([sys.executable, "-m", "localsmooth.ahead", "triangle"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    assert ahead.cached("triangle")
