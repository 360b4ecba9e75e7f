"""Distributed runs over MPI (``localsmooth[mpi]``): the same records and points, to the
bit, on any number of processes.

Every process of the communicator builds ``Smoother(..., comm=comm)`` and calls its
``smooth`` together. Process 0 reads the mesh and builds the smoother as a single
process does (ordering, boundary classes, block colouring), cuts the nodes into one
range of whole blocks per process (:mod:`localsmooth.topology.partition`) and hands
each process its piece: its cells, their nodes, its blocks of every colour, its monitor
chunks and its ghost exchanges. The others hold their piece only. Each run then goes

* on process 0: the validation, the target sizes, the report before and the input
  record, as in a single process; each process gets its coordinates and cell
  parameters;
* on every process: the untangle and smooth phases of the single process
  (:func:`localsmooth.driver.run_phases`), with the iterations of
  :class:`~localsmooth.solve.distributed.DistributedIterations`, whose sweeps update the
  single process's nodes from the same values and whose records are the same on every
  process;
* on process 0: the points gathered, the report after and the result (the others get
  a result with the records and no points or reports).

Limits of this step: process 0 holds the whole mesh while it sets up and reports (the
others hold their pieces); coarse levels are not distributed, so ``levels`` is 1 (a
run that asks for more is told so); nodes on Python projectors cannot slide (analytic
shapes and the boundary can).
"""

from __future__ import annotations

import time
import warnings
import weakref

import numba
import numpy as np

from .driver import SweepPlan, run_phases, thread_limit
from .errors import LocalsmoothWarning
from .metric.evaluate import CellParams, chunk_bounds, monitor_chunks
from .result import SmoothResult
from .solve.distributed import DistributedIterations, Halo
from .topology.adjacency import Topology
from .topology.partition import PARTITION_METHODS, geometry_nodes, local_constraints, partition

#: what a process other than 0 holds of a run that failed on process 0
_FAILED = "failed"
#: the tag of the pieces' and runs' hand-out
_HAND_OUT = 7


class DistributedSetupError(RuntimeError):
    """Process 0 could not set up or start a distributed run (its own error says why)."""


def _check(comm, action):
    """Run ``action`` on process 0 and tell every process whether it failed; re-raise
    its error there, and a :class:`DistributedSetupError` on the others."""
    rank = comm.Get_rank()
    if rank == 0:
        try:
            value = action()
        except BaseException as exc:
            comm.bcast((_FAILED, f"{type(exc).__name__}: {exc}"), root=0)
            try:
                exc.told_processes = True  # the others know: they stop without waiting
            except AttributeError:
                pass
            raise
        comm.bcast(("ok", None), root=0)
        return value
    status, msg = comm.bcast(None, root=0)
    if status == _FAILED:
        raise DistributedSetupError(f"process 0 stopped: {msg}")
    return None


def _release(halo) -> None:
    """Free a distributed smoother's persistent requests (a local call: the processes
    need not free theirs together)."""
    halo.free()


def _shared(comm, action):
    """``action()`` on process 0 (its error raised on every process, as :func:`_check`
    raises it) and its value on every process."""
    value = _check(comm, action)
    return comm.bcast(value if comm.Get_rank() == 0 else None, root=0)


def _hand_out(comm, shares):
    """Process ``r`` gets ``shares[r]`` (given on process 0): sent one by one, and process
    0's own share kept as it is, without a copy."""
    if comm.Get_rank() == 0:
        for r in range(1, comm.Get_size()):
            comm.send(shares[r], dest=r, tag=_HAND_OUT)
        return shares[0]
    return comm.recv(source=0, tag=_HAND_OUT)


def cancel_run(comm, why: str) -> None:
    """On process 0, in place of :meth:`Smoother.smooth`: tell the other processes, which
    wait in theirs, that the run does not start (they raise
    :class:`DistributedSetupError`)."""
    comm.bcast((_FAILED, why), root=0)


def set_up_distributed(sm, comm, set_up, method: str = "blocks") -> None:
    """Build smoother ``sm`` over ``comm``: ``set_up()`` (the single process's set-up) on
    process 0, then every process's piece (``method``: how the blocks are shared out,
    :data:`~localsmooth.topology.partition.PARTITION_METHODS`)."""
    t0 = time.perf_counter()
    # the smoother's own messages never meet the caller's: a duplicate of the communicator
    comm = sm.comm = comm.Dup()
    rank, size = comm.Get_rank(), comm.Get_size()

    def on_root():
        if method not in PARTITION_METHODS:
            raise ValueError(f"partition must be one of {', '.join(PARTITION_METHODS)}, got {method!r}")
        set_up()
        if sm._projectors:
            raise ValueError("nodes on Python projectors cannot slide in a distributed run; give the geometry "
                             "as analytic shapes (localsmooth.geometry) or run in one process")
        t = sm.topology
        n_cells = t.conn.shape[0]
        rows = monitor_chunks(n_cells)
        geo = geometry_nodes(sm.constraints) if sm.plan.slide else None
        owner, pieces = partition(t, sm.colour_ptr, sm.block_ptr, sm.colour_nodes, sm.model.n_points, size,
                                  chunk_bounds(n_cells, rows), geo, method)
        common = dict(dim=sm.model.dim, family=sm.family, slide=sm.plan.slide, max_points=sm._max_pts, rows=rows,
                      unit=sm._unit, options=sm.options, n_points=sm.model.n_points,
                      n_moving=int(sm.colour_nodes.size))
        sm._owned_global = [p.nodes[p.owned] for p in pieces]
        sm._piece_cells = [p.cells for p in pieces]
        sm._piece_nodes = [p.nodes for p in pieces]
        return [(p, local_constraints(sm.constraints, p.nodes), common) for p in pieces]

    shares = _check(comm, on_root)
    piece, con, common = _hand_out(comm, shares)
    if rank != 0:
        sm.options = common["options"]
        sm.model = None
        sm.name = None
        sm._unit = common["unit"]
        sm.setup_seconds = 0.0
        sm.setup_timings = {}
    sm._piece = piece
    sm._local_con = con
    sm._common = common
    topo = Topology(piece.conn, piece.ctype, piece.node_ptr, piece.node_cell, piece.node_corner)
    sm._local_plan = SweepPlan(topo, common["dim"], piece.colour_ptr, piece.block_ptr, piece.colour_nodes,
                                (), common["max_points"], None, common["family"], common["slide"])
    sm._halo = Halo(comm, piece, common["dim"])
    # the processes on this machine share its cores: each takes its part of numba's threads
    # unless a run asks for a number (results do not depend on it)
    local = comm.Split_type(sm._halo.MPI.COMM_TYPE_SHARED)
    sm._default_threads = max(1, numba.config.NUMBA_NUM_THREADS // local.Get_size())
    local.Free()
    weakref.finalize(sm, _release, sm._halo)  # before MPI is finalized at exit
    if rank == 0:
        sm.setup_seconds = time.perf_counter() - t0


def _local_params(cp, cells) -> dict:
    """The cell parameters of the local ``cells`` (internal ids), as plain arrays to send."""
    rows = slice(None) if not cp.by_cell else cells
    coef = np.stack([cp.ca, cp.ck, cp.cl], axis=1)[rows]
    if not cp.by_cell:
        coef = coef[: len(cp.ca)]
    return dict(theta=cp.theta[cells], v=cp.v[cells], es=cp.es[cells], coef=coef, by_cell=cp.by_cell,
                one_type=cp.one_type)


def _params(d) -> CellParams:
    """The :class:`CellParams` of :func:`_local_params`'s arrays, laid out as
    :func:`~localsmooth.metric.evaluate.cell_params` lays them out (the coefficients
    interleaved, at least two rows): the kernels then take the types they were compiled
    for."""
    n = d["coef"].shape[0]
    k = np.zeros((max(2, n), 3))
    k[:n] = d["coef"]
    return CellParams(np.ascontiguousarray(d["theta"]), np.ascontiguousarray(d["v"]), k[:, 0], k[:, 1], k[:, 2],
                      np.array(d["es"], dtype=np.float64), bool(d["by_cell"]), int(d["one_type"]))


def smooth_distributed(sm, points, callback, snapshot, options, kwargs) -> SmoothResult:
    """:meth:`Smoother.smooth` of a smoother built over a communicator (every process
    calls it; the points are given on process 0)."""
    comm = sm.comm
    rank = comm.Get_rank()
    piece = sm._piece
    t_start = time.perf_counter()

    def on_root():
        opts = sm._run_options(options, kwargs)
        if opts.threads is not None and not 1 <= int(opts.threads) <= numba.config.NUMBA_NUM_THREADS:
            raise ValueError(f"threads must be between 1 and {numba.config.NUMBA_NUM_THREADS}, got {opts.threads}")
        if sm._levels(opts.levels) > 1:
            warnings.warn(f"levels={opts.levels!r}: coarse levels are not distributed yet, so a distributed run "
                          "sweeps the fine level only (levels=1)", LocalsmoothWarning, stacklevel=5)
        st = sm._start(points, opts)
        cps = [_local_params(st.cp, cells) for cells in sm._piece_cells]
        xs = [np.ascontiguousarray(st.x[nodes]) for nodes in sm._piece_nodes]
        run = dict(opts=opts, phase=st.phase, eps=st.eps, v_mean=st.v_mean, record=st.history[0],
                   n_inverted=st.before.n_inverted_points, det_min=st.before.det_min,
                   callback=callback is not None, snapshot=snapshot is not None)
        return st, [(run, x_l, cp_l) for x_l, cp_l in zip(xs, cps)]

    started = _check(comm, on_root)
    st, shares = started if rank == 0 else (None, None)
    run, x, cp = _hand_out(comm, shares)
    cp = _params(cp)
    opts = run["opts"]
    history = [run["record"]]
    max_iterations, max_untangle = opts.max_iterations, opts.max_untangle_iterations
    reason, converged = "max_iterations", False
    if sm._common["n_moving"] == 0:
        reason, converged, max_iterations, max_untangle = "no_free_nodes", run["n_inverted"] == 0, 0, 0
    owned = piece.owned

    def gather_points():
        parts = comm.gather(np.ascontiguousarray(x[owned]), root=0)
        if rank != 0:
            return None
        xg = st.x.copy()
        for ids, xp in zip(sm._owned_global, parts):
            xg[ids] = xp
        return xg

    stop_asked = None
    if run["callback"]:  # process 0's callback; its answer (or its error) reaches every process
        def stop_asked(rec):
            return _shared(comm, lambda: callback(rec) is False)

    snap = None
    if run["snapshot"]:
        def snap(k):
            xg = gather_points()
            _check(comm, lambda: snapshot(k, sm._caller_points(xg, points)))

    t_loop = time.perf_counter()
    # the threads a run asks for, at most this process's (results do not depend on them)
    threads = sm._default_threads if opts.threads is None else min(int(opts.threads), numba.config.NUMBA_NUM_THREADS)
    with thread_limit(threads):
        con = sm._local_con._replace(loc=sm._local_con.loc.copy())
        sweep_chunks = max(8, 4 * numba.get_num_threads())
        it = DistributedIterations(sm._local_plan, x, cp, con, comm, sm._halo, piece.chunks, piece.bounds,
                                   sm._common["rows"], sweep_chunks, opts.safety, piece.interface_end)
        reason, converged, n_untangle = run_phases(
            it, x, history, opts, run["phase"], run["eps"], run["v_mean"], run["n_inverted"], run["det_min"],
            sm._unit, max_iterations, max_untangle, reason, converged, None, stop_asked, snap,
            catch_interrupts=False)
    t_end = time.perf_counter()
    xg = gather_points()
    timings = {"setup": sm.setup_seconds, "before": t_loop - t_start, "iterations": t_end - t_loop, "hierarchy": 0.0}
    if rank != 0:
        return SmoothResult(None, tuple(history), converged, reason, None, None, untangle_iterations=n_untangle,
                            timings=timings, iteration_timings=tuple(it.timings))
    return sm._result(xg, points, st.theta, st.v, st.theta_scalar, st.before, history, converged, reason, n_untangle,
                      timings, t_end, tuple(it.timings))


def exchange_volume(sm) -> tuple[int, int]:
    """``(bytes, messages)`` this process sends per sweep in its ghost exchanges."""
    return sm._halo.bytes_sent, sm._halo.messages
