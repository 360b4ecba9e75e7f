"""Distributed runs: the pieces of a partition cover the mesh and sweep like one process
(emulated here, in one process, without MPI), and ``mpiexec -n 1, 2, 3, 4`` gives the
single process's points and records to the bit (tests/mpi_cases.py; skipped where
mpi4py or mpiexec is missing)."""

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import localsmooth as ls
from localsmooth import generate as g
from localsmooth.cells import TABLES
from localsmooth.metric.evaluate import cell_params, chunk_bounds, monitor_cells, monitor_chunks
from localsmooth.solve.newton import sweep_params
from localsmooth.solve.sweep import parallel_sweep, sweep_kernel
from localsmooth.solve.terms import term_buffers
from localsmooth.topology.adjacency import Topology
from localsmooth.topology.partition import block_graph, geometry_nodes, local_constraints, partition

from meshes import perturbed

HERE = Path(__file__).resolve().parent


def _smoother(kind, **kw):
    if kind in ("tri", "mixed"):
        p, c, _ = perturbed(kind, n=16, amplitude=0.2)
    else:
        p, c = g.box_mesh(4, kind)
        p = g.perturb_valid(p, c, 0.25, seed=1)
    return ls.Smoother(p, c, block_size=4, **kw)


def _pieces(sm, n_parts, chunks=None, method="blocks"):
    t = sm.topology
    rows = chunks or monitor_chunks(t.conn.shape[0])
    bounds = chunk_bounds(t.conn.shape[0], rows)
    geo = geometry_nodes(sm.constraints) if sm.plan.slide else None
    owner, pieces = partition(t, sm.colour_ptr, sm.block_ptr, sm.colour_nodes, sm.model.n_points, n_parts, bounds, geo,
                              method)
    return owner, pieces, bounds


def _has_pymetis():
    try:
        import pymetis  # noqa: F401
    except ImportError:
        return False
    return True


NEEDS_METIS = pytest.mark.skipif(not _has_pymetis(), reason="pymetis is not installed (pip install pymetis)")
METHODS = ["blocks", pytest.param("metis", marks=NEEDS_METIS)]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("kind", ["tri", "hybrid"])
@pytest.mark.parametrize("n_parts", [1, 2, 3, 5, 40])
def test_pieces_cover_the_mesh(kind, n_parts, method):
    """Every moving node and every monitor chunk has exactly one owner; a piece holds
    every cell of its nodes' patches, in the single process's order; its blocks are the
    single process's; what one piece sends is what its peer receives. The default
    partition gives each part one range of the internal order."""
    sm = _smoother(kind)
    t = sm.topology
    owner, pieces, bounds = _pieces(sm, n_parts, method=method)
    assert owner.shape == (sm.model.n_points,) and owner.min() >= 0 and owner.max() < n_parts
    if method == "blocks":
        assert np.all(np.diff(owner) >= 0)
    owned = np.concatenate([p.nodes[p.owned] for p in pieces])
    assert np.array_equal(np.sort(owned), np.sort(sm.colour_nodes))
    assert np.array_equal(np.sort(np.concatenate([p.chunks for p in pieces])), np.arange(bounds.shape[0]))
    for p in pieces:
        assert np.all(owner[p.nodes[p.owned]] == p.part)
        for i in p.owned:  # the patch of an owned node: the same cells, corners and order
            g_i = p.nodes[i]
            lo, hi = p.node_ptr[i], p.node_ptr[i + 1]
            glo, ghi = t.node_ptr[g_i], t.node_ptr[g_i + 1]
            assert np.array_equal(p.cells[p.node_cell[lo:hi]], t.node_cell[glo:ghi])
            assert np.array_equal(p.node_corner[lo:hi], t.node_corner[glo:ghi])
        local = np.where(p.conn >= 0, p.nodes[np.maximum(p.conn, 0)], -1)
        assert np.array_equal(local, t.conn[p.cells])
        for k, c in enumerate(p.chunks):
            lo, hi = p.bounds[k]
            assert np.array_equal(p.cells[lo:hi], np.arange(bounds[c, 0], bounds[c, 1]))
    for p in pieces:  # per colour, the blocks with nodes other pieces hold as ghosts first
        sent = np.zeros(p.nodes.size, bool)
        for per_colour in p.send:
            for _, ids in per_colour:
                sent[ids] = True
        for c in range(sm.n_colours):
            flags = [sent[p.colour_nodes[p.block_ptr[b]:p.block_ptr[b + 1]]].any()
                     for b in range(p.colour_ptr[c], p.colour_ptr[c + 1])]
            k = p.interface_end[c] - p.colour_ptr[c]
            assert all(flags[:k]) and not any(flags[k:])
    for c in range(sm.n_colours):
        mine = [p.nodes[p.colour_nodes[p.block_ptr[p.colour_ptr[c]]:p.block_ptr[p.colour_ptr[c + 1]]]]
                for p in pieces]
        whole = sm.colour_nodes[sm.block_ptr[sm.colour_ptr[c]]:sm.block_ptr[sm.colour_ptr[c + 1]]]
        assert np.array_equal(np.sort(np.concatenate(mine)), np.sort(whole))
        for p in pieces:
            for q, ids in p.recv[c]:
                sent = dict(pieces[q].send[c])[p.part]
                assert np.array_equal(p.nodes[ids], pieces[q].nodes[sent])
                assert np.all(owner[p.nodes[ids]] == q)


def _emulated_sweeps(sm, n_parts, n_sweeps, exchange=True, chunks=None, method="blocks"):
    """Sweeps of the pieces, colour by colour, ghosts copied between them as the
    distributed run sends them; returns the owned nodes' coordinates put together and
    the pieces' monitor rows of the last state."""
    _, pieces, bounds = _pieces(sm, n_parts, chunks, method)
    t = sm.topology
    x0 = sm._points(None)
    th = np.full(t.conn.shape[0], 0.3)
    v = np.full(t.conn.shape[0], 1.0 / t.conn.shape[0])
    cp = cell_params(th, v, TABLES.sigma[t.ctype], ctype=t.ctype)
    prm = sweep_params(0.9)
    kern = sweep_kernel(sm.family, sm.plan.slide, parallel_sweep(t.conn.shape[0]))  # the variant a run takes
    scratch, moved = term_buffers(sm._max_pts, 4), np.zeros(4, np.int64)
    # the single process
    x = x0.copy()
    con = sm.constraints._replace(loc=sm._initial_loc.copy())
    for _ in range(n_sweeps):
        kern(x, t, TABLES, sm.colour_ptr, sm.block_ptr, sm.colour_nodes, cp, prm, con, scratch, moved)
    rows = bounds.shape[0]
    whole = np.empty((rows, 5))
    monitor_cells(x, t.conn, t.ctype, TABLES, sm.model.dim, cp, 0.0, whole, sm.family, bounds)
    # the pieces
    xs = [np.ascontiguousarray(x0[p.nodes]) for p in pieces]
    cons = [local_constraints(con._replace(loc=sm._initial_loc.copy()), p.nodes) for p in pieces]
    topos = [Topology(p.conn, p.ctype, p.node_ptr, p.node_cell, p.node_corner) for p in pieces]
    cps = [cp._replace(theta=cp.theta[p.cells], v=cp.v[p.cells], es=cp.es[p.cells]) for p in pieces]
    for _ in range(n_sweeps):
        for c in range(sm.n_colours):
            for p, xl, tl, cl, cpl in zip(pieces, xs, topos, cons, cps):
                kern(xl, tl, TABLES, np.ascontiguousarray(p.colour_ptr[c:c + 2]), p.block_ptr, p.colour_nodes, cpl,
                     prm, cl, scratch, moved)
            if exchange:
                for p, xl in zip(pieces, xs):
                    for q, ids in p.recv[c]:
                        xl[ids] = xs[q][dict(pieces[q].send[c])[p.part]]
    out = x0.copy()
    parts = np.empty((rows, 5))
    for p, xl, tl, cpl in zip(pieces, xs, topos, cps):
        out[p.nodes[p.owned]] = xl[p.owned]
        mine = np.empty((p.chunks.size, 5))
        monitor_cells(xl, tl.conn, tl.ctype, TABLES, sm.model.dim, cpl, 0.0, mine, sm.family, p.bounds)
        parts[p.chunks] = mine
    return x, out, whole, parts


@pytest.mark.parametrize("kind,kw", [("tri", {}), ("mixed", {}), ("hex", {"boundary": "slide"}),
                                     ("hybrid", {"boundary": "slide"})])
@pytest.mark.parametrize("n_parts,method", [(2, "blocks"), (3, "blocks"), (7, "blocks"),
                                             pytest.param(3, "metis", marks=NEEDS_METIS)])
def test_pieces_sweep_like_one_process(kind, kw, n_parts, method):
    """Three sweeps of the pieces with their ghost exchanges give the single process's
    coordinates, and the pieces' monitor chunks its monitor rows, to the bit, however
    the blocks are shared out."""
    sm = _smoother(kind, **kw)
    x, out, whole, parts = _emulated_sweeps(sm, n_parts, 3, method=method)
    assert not np.array_equal(x, sm._points(None))  # the sweeps moved nodes
    assert np.array_equal(out, x)
    assert np.array_equal(parts, whole)


@given(kind=st.sampled_from(["tri", "quad"]), n=st.integers(3, 11), seed=st.integers(0, 1000),
       n_parts=st.integers(1, 9), block_size=st.integers(1, 12), chunks=st.sampled_from([None, 5, 97]),
       slide=st.booleans())
def test_any_partition_sweeps_like_one_process(kind, n, seed, n_parts, block_size, chunks, slide):
    """Property: for any small mesh, block size, number of parts and monitor chunks, two
    sweeps of the pieces give the single process's coordinates and monitor rows."""
    p, c, _ = perturbed(kind, n=n, amplitude=0.2, seed=seed)
    sm = ls.Smoother(p, c, block_size=block_size, boundary="slide" if slide else "fixed")
    x, out, whole, parts = _emulated_sweeps(sm, n_parts, 2, chunks=chunks)
    assert np.array_equal(out, x) and np.array_equal(parts, whole)


def test_without_the_exchanges_the_pieces_sweep_otherwise():
    """The ghost exchanges matter: without them the pieces' sweeps differ."""
    sm = _smoother("tri")
    x, out, _, _ = _emulated_sweeps(sm, 3, 2, exchange=False)
    assert not np.array_equal(out, x)


def test_monitor_chunks_many_pieces():
    """More chunks than the default (as on meshes beyond 64 * 16384 cells) share out the
    same way: the pieces' rows are the single process's."""
    sm = _smoother("tri")
    x, out, whole, parts = _emulated_sweeps(sm, 4, 1, chunks=200)
    assert np.array_equal(out, x) and np.array_equal(parts, whole)


def test_block_graph():
    """The blocks' conflict graph: two blocks are neighbours when a cell has nodes of both,
    each pair listed both ways."""
    sm = _smoother("tri")
    t = sm.topology
    xadj, adjncy = block_graph(t.conn, sm.colour_ptr, sm.block_ptr, sm.colour_nodes, sm.model.n_points)
    n_blocks = sm.block_ptr.size - 1
    block = np.full(sm.model.n_points, -1)
    block[sm.colour_nodes] = np.repeat(np.arange(n_blocks), np.diff(sm.block_ptr))
    want = set()
    for cell in t.conn:
        bs = {int(block[v]) for v in cell if v >= 0 and block[v] >= 0}
        want |= {(a, b) for a in bs for b in bs if a != b}
    got = {(a, int(b)) for a in range(n_blocks) for b in adjncy[xadj[a]:xadj[a + 1]]}
    assert got == want and len(want) > 0


def test_chunk_bounds():
    b = chunk_bounds(10, 4)
    assert b.tolist() == [[0, 2], [2, 5], [5, 7], [7, 10]]
    assert monitor_chunks(10) == 64 and monitor_chunks(64 * 16384) == 64 and monitor_chunks(64 * 16384 + 1) == 65


def test_single_process_runs_do_not_import_mpi():
    code = ("import sys, localsmooth as ls\n"
            "from localsmooth import generate as g\n"
            "p, t = g.rectangle_triangles(6, 6)\n"
            "ls.smooth(p, t, max_iterations=2)\n"
            "print('mpi4py' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def _mpiexec():
    """The launcher of the MPI library installed with this interpreter (the mpich wheel
    puts it beside it), else the one on PATH."""
    here = Path(sys.executable).parent / "mpiexec"
    return str(here) if here.exists() else shutil.which("mpiexec")


def _mpi_missing():
    try:
        import mpi4py  # noqa: F401
    except ImportError:
        return "mpi4py is not installed (pip install localsmooth[mpi])"
    if _mpiexec() is None:
        return "no mpiexec beside the interpreter or on PATH (pip install mpich)"
    return None


@pytest.mark.skipif(_mpi_missing() is not None, reason=str(_mpi_missing()))
@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_mpiexec_matches_one_process(n, tmp_path):
    """Under ``mpiexec -n`` 1 to 4, triangle, quad, mixed, tetrahedral, hexahedral and
    hybrid meshes, sliding boundaries (the polyline, an analytic circle, a surface),
    untangling, per-cell targets and theta, regions, cells in the caller's order with
    METIS's parts, a mesh of fewer blocks than processes and one without moving nodes give
    the single process's points and records; so do a run stopped by process 0's callback,
    its snapshots and a second run of the same smoother, and an error on process 0 (in
    the set-up of a run, or raised by its callback) reaches every process."""
    out = tmp_path / "report.json"
    env = dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1")
    proc = subprocess.run([_mpiexec(), "-n", str(n), sys.executable, str(HERE / "mpi_cases.py"), str(out)],
                          capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads(out.read_text())
    api = report.pop("api")
    assert api["callback"] and api["same_points"] and api["same_history"] and api["snapshots"], api
    assert api["errors"] == ["InvertedCellsError"] + ["DistributedSetupError"] * (n - 1)
    assert api["callback_errors"] == ["RuntimeError"] + ["DistributedSetupError"] * (n - 1)
    assert len(report) == 15
    for name, r in report.items():
        assert r["same_points"] and r["same_history"], (name, r)
        assert r["reason"] == r["dist_reason"]
        assert r["q_gain"] > 0 or name == "all_fixed"
    assert report["tangled"]["untangle"] > 0 and report["all_fixed"]["reason"] == "no_free_nodes"


@pytest.mark.skipif(_mpi_missing() is not None, reason=str(_mpi_missing()))
def test_mpiexec_command_line(tmp_path):
    """``mpiexec -n 3 localsmooth smooth IN OUT`` writes the single process's points (with
    the input's point data), says that it ran on 3 processes, and an unreadable input
    ends every process with the read error instead of leaving them waiting."""
    import meshio

    from localsmooth.cli import EXIT_READ, main

    p, c, _ = perturbed("quad", n=12, amplitude=0.2)
    src = tmp_path / "in.vtu"
    meshio.Mesh(p, c, point_data={"id": np.arange(len(p), dtype=float)}).write(src)
    extra = ["--levels", "1", "--max-iterations", "4", "-q"]
    assert main(["smooth", str(src), str(tmp_path / "one.vtu"), "--history", str(tmp_path / "one.csv"),
                 "--steps", str(tmp_path / "one_{:02d}.vtu")] + extra) == 0
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    proc = subprocess.run([_mpiexec(), "-n", "3", sys.executable, "-m", "localsmooth", "smooth", str(src),
                           str(tmp_path / "three.vtu"), "--history", str(tmp_path / "three.csv"),
                           "--steps", str(tmp_path / "three_{:02d}.vtu")] + extra
                          + (["--partition", "metis"] if _has_pymetis() else []), capture_output=True, text=True,
                          env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "3 processes" in proc.stdout
    one, three = meshio.read(tmp_path / "one.vtu"), meshio.read(tmp_path / "three.vtu")
    assert np.array_equal(one.points, three.points) and not np.array_equal(one.points, p)
    assert np.array_equal(three.point_data["id"], np.arange(len(p)))
    for k in range(1, 5):  # the meshes after every iteration
        assert np.array_equal(meshio.read(tmp_path / f"one_{k:02d}.vtu").points,
                              meshio.read(tmp_path / f"three_{k:02d}.vtu").points)

    def history(name):  # the records but their wall times
        rows = list(csv.DictReader(open(tmp_path / name)))
        return [{k: v for k, v in r.items() if k != "seconds"} for r in rows]

    assert history("one.csv") == history("three.csv") and len(history("one.csv")) == 5
    # a command the processes do not run together: process 0 alone, the others end at once
    proc = subprocess.run([_mpiexec(), "-n", "3", sys.executable, "-m", "localsmooth", "quality", str(src)],
                          capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.count(f"{src}: {len(p)} points") == 1
    (tmp_path / "bad.vtu").write_text("not a mesh")
    proc = subprocess.run([_mpiexec(), "-n", "3", sys.executable, "-m", "localsmooth", "smooth",
                           str(tmp_path / "bad.vtu"), str(tmp_path / "x.vtu")], capture_output=True, text=True,
                          env=env, timeout=300)
    assert proc.returncode == EXIT_READ, (proc.returncode, proc.stderr[-2000:])
    assert "bad.vtu" in proc.stderr and not (tmp_path / "x.vtu").exists()
