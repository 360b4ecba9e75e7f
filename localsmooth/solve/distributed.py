"""One process's share of a distributed run: its sweeps, its exchanges, the monitor.

Every process holds a :class:`~localsmooth.topology.partition.Piece` of the mesh and
sweeps its own blocks colour by colour with the single process's kernels: in each colour
first the blocks with nodes that other processes hold as ghosts, then it starts sending
those nodes and receiving its own ghosts of that colour (persistent point-to-point
requests, made once), sweeps its other blocks of the colour meanwhile, and waits.
A node is therefore updated from the same values, in the same order, as in the single
process, and the sweep's result has the same bits on any number of processes.

The monitor evaluates the process's own monitor chunks; minima and counts are reduced
over the processes, and the energy is the sum, in chunk order, of every chunk's partial
sum (gathered to every process), as the single process adds them. Every process thus
makes the same record, and the stopping rules take the same decisions everywhere.

``comm`` is an ``mpi4py`` communicator; this module imports ``mpi4py`` only when a
distributed run makes its exchanges, and the single-process code never does.
"""

from __future__ import annotations

import time

import numpy as np

from ..cells import TABLES
from ..metric.evaluate import monitor_cells
from ..result import IterationRecord
from .newton import sweep_params
from .sweep import parallel_sweep, sweep_kernel
from .terms import term_buffers


def _mpi():
    from mpi4py import MPI

    return MPI


class Halo:
    """The ghost exchanges of one piece, colour by colour (persistent requests)."""

    def __init__(self, comm, piece, dim: int):
        MPI = _mpi()
        self.MPI = MPI
        self.comm = comm
        self._colours = []
        self.bytes_sent = 0  # per sweep
        self.messages = 0  # per sweep
        for c, (sends, recvs) in enumerate(zip(piece.send, piece.recv)):
            reqs, packs, unpacks = [], [], []
            for peer, ids in recvs:
                buf = np.empty((ids.size, dim))
                reqs.append(comm.Recv_init(buf, source=peer, tag=c))
                unpacks.append((ids, buf))
            for peer, ids in sends:
                buf = np.empty((ids.size, dim))
                reqs.append(comm.Send_init(buf, dest=peer, tag=c))
                packs.append((ids, buf))
                self.bytes_sent += buf.nbytes
                self.messages += 1
            self._colours.append((reqs, packs, unpacks))

    def start(self, x, colour: int) -> None:
        """Start sending this process's nodes of ``colour`` that are ghosts elsewhere and
        receiving its ghosts of ``colour``."""
        reqs, packs, _ = self._colours[colour]
        if reqs:
            for ids, buf in packs:
                np.take(x, ids, axis=0, out=buf)
            self.MPI.Prequest.Startall(reqs)

    def finish(self, x, colour: int) -> None:
        """Wait for the exchange of ``colour`` and put the ghosts received into ``x``."""
        reqs, _, unpacks = self._colours[colour]
        if reqs:
            self.MPI.Prequest.Waitall(reqs)
            for ids, buf in unpacks:
                x[ids] = buf

    def exchange(self, x, colour: int) -> None:
        self.start(x, colour)
        self.finish(x, colour)

    def free(self) -> None:
        for reqs, _, _ in self._colours:
            for r in reqs:
                r.Free()
        self._colours = []


class DistributedIterations:
    """The iterations of one process (single-level: fine sweeps only), with the interface
    of :class:`~localsmooth.solve.iteration.Iterations` that the driver's run loop uses."""

    def __init__(self, plan, x, cp, con, comm, halo, chunks, bounds, n_chunks: int, sweep_chunks: int,
                 safety: float, interface_end):
        self.plan = plan
        self.x = x
        self.cp = cp
        self.con = con
        self.comm = comm
        self.halo = halo
        self.safety = float(safety)
        self.scratch = term_buffers(plan.max_points, sweep_chunks)
        self.moved = np.zeros(sweep_chunks, np.int64)
        self._bounds = np.ascontiguousarray(bounds, dtype=np.int64)
        self._local = {"untangle": np.empty((chunks.size, 6)), "smooth": np.empty((chunks.size, 5))}
        # where each chunk's partial sum lands in the gathered array: processes in order
        sizes = np.asarray(comm.allgather(int(chunks.size)), np.int64)
        self._counts = sizes
        self._order = np.concatenate(comm.allgather(np.asarray(chunks, np.int64)))
        self._energies = np.empty(int(sizes.sum()))
        self._chunk_energy = np.empty(n_chunks)
        cptr = plan.colour_ptr
        # per colour: its interface blocks (nodes that are ghosts elsewhere), then the others
        self._colour_ptrs = [(np.array([cptr[c], interface_end[c]]), np.array([interface_end[c], cptr[c + 1]]))
                             for c in range(cptr.size - 1)]
        self._rel = np.inf
        self.timings = []

    def step(self, k: int, eps: float, phase: str, prev: IterationRecord) -> IterationRecord:
        MPI = self.halo.MPI
        t0 = time.perf_counter()
        plan, x, cp, con = self.plan, self.x, self.cp, self.con
        topo = plan.topology
        prm = sweep_params(self.safety, eps)
        sweep = sweep_kernel(plan.family, plan.slide, parallel_sweep(plan.topology.conn.shape[0]))
        moved = self.moved
        n_moved = 0
        t_fine = time.perf_counter()
        for c, (edge, inner) in enumerate(self._colour_ptrs):
            sweep(x, topo, TABLES, edge, plan.block_ptr, plan.colour_nodes, cp, prm, con, self.scratch, moved)
            n_moved += int(moved.sum())
            self.halo.start(x, c)  # the exchange runs while the inner blocks are swept
            sweep(x, topo, TABLES, inner, plan.block_ptr, plan.colour_nodes, cp, prm, con, self.scratch, moved)
            n_moved += int(moved.sum())
            self.halo.finish(x, c)
        t_monitor = time.perf_counter()
        local = self._local["untangle" if phase == "untangle" else "smooth"]
        if local.shape[0]:
            monitor_cells(x, topo.conn, topo.ctype, TABLES, plan.dim, cp, float(eps), local, plan.family,
                          self._bounds)
        rel = local.shape[1] > 5
        mins = np.array([local[:, 0].min(initial=np.inf), local[:, 1].min(initial=np.inf),
                         local[:, 2].min(initial=np.inf), local[:, 5].min(initial=np.inf) if rel else np.inf])
        # with each minimum, whether it is NaN anywhere: numpy's min keeps a NaN, MPI's may not
        sums = np.concatenate([[local[:, 3].sum(), float(n_moved)], np.isnan(mins)])
        comm = self.comm
        comm.Allreduce(MPI.IN_PLACE, mins, op=MPI.MIN)
        comm.Allreduce(MPI.IN_PLACE, sums, op=MPI.SUM)
        mins[sums[2:] > 0] = np.nan
        e_local = np.ascontiguousarray(local[:, 4])
        comm.Allgatherv(e_local, [self._energies, self._counts])
        self._chunk_energy[self._order] = self._energies
        if rel:
            self._rel = float(mins[3])
        t_done = time.perf_counter()
        self.timings.append({"schedule": 0.0, "levels": (), "fine": t_monitor - t_fine, "monitor": t_done - t_monitor,
                             "extrapolation": 0.0})
        return IterationRecord(k, float(mins[0]), float(mins[1]), float(mins[2]), int(sums[0]),
                               float(self._chunk_energy.sum()), int(sums[1]), time.perf_counter() - t0, phase,
                               float(eps), levels=1, sweeps=1, extrapolation=0.0)

    @property
    def min_relative_det(self) -> float:
        return self._rel
