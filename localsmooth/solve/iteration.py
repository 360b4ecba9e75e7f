"""One iteration of a run: a fine sweep, or a multilevel cycle, and its monitor record.

A multilevel cycle (levels chosen by :class:`~localsmooth.solve.multilevel.LevelSchedule`)
sweeps the coarse levels, coarsest first, then runs :data:`CYCLE_FINE_SWEEPS` fine
sweeps; in the smooth phase it is then extrapolated
(:mod:`localsmooth.solve.extrapolation`). The monitor evaluates the mesh once per
iteration, after it.
"""

from __future__ import annotations

import time

import numpy as np

from ..cells import TABLES
from ..metric.evaluate import chunk_bounds, monitor_cells, monitor_chunks
from ..result import IterationRecord
from .extrapolation import CYCLE_EXTRAPOLATION, extrapolate_cycle
from .multilevel import coarse_scratch, coarse_sweep
from .newton import sweep_params
from .sliding import callable_sweep
from .sweep import parallel_sweep, sweep_kernel
from .terms import term_buffers

#: fine sweeps after the coarse levels of a multilevel cycle: the fine sweep is cheap
#: next to a coarse level, and the error left near fixed boundaries, where the coarse
#: weights taper, is what the last cycles remove
CYCLE_FINE_SWEEPS = 3
#: chunks of a coarse sweep: fixed, so that its partial sums (the levels' gains, the wide
#: updates' energies) and which colours take the wide updates do not depend on the
#: number of threads (the fine sweep's chunks only share out independent blocks, so
#: they follow the thread count)
COARSE_CHUNKS = 16
#: the parts of an iteration's time in :attr:`Iterations.timings`, s: ``schedule`` (the
#: level schedule's choice, and the hierarchy's set-up when the iteration builds it),
#: ``levels`` (``(level, seconds)`` of each coarse level visited, coarsest first; the fine
#: level is 0), ``fine`` (the fine sweeps), ``monitor``, ``extrapolation``
TIMING_KEYS = ("schedule", "levels", "fine", "monitor", "extrapolation")


class Iterations:
    """The state of one run between its iterations.

    ``x`` (internal numbering) is updated in place by :meth:`step`; ``monitor`` holds the
    last iteration's chunk values (in the untangle phase with the sixth column, min
    ``det S / v``). ``plan`` is the smoother's sweep plan: ``topology``, ``dim``,
    ``colour_ptr``, ``block_ptr``, ``colour_nodes``, ``projectors``, ``max_points`` and
    ``unconstrained()`` (the mask of the moving nodes that do not slide).
    """

    def __init__(self, plan, x, cp, con, schedule, n_chunks: int, safety: float):
        self.plan = plan
        self.x = x
        self.cp = cp
        self.con = con
        self.schedule = schedule
        self.n_chunks = n_chunks
        self.safety = float(safety)
        self.scratch = term_buffers(plan.max_points, n_chunks)
        self.moved = np.zeros(n_chunks, np.int64)
        # the monitor of the untangle phase has a sixth column, min det S / v, which the smooth
        # phase does not need (and saves a division per cell without)
        n_cells = plan.topology.conn.shape[0]
        rows = monitor_chunks(n_cells)
        self._bounds = chunk_bounds(n_cells, rows)
        self._monitors = {"untangle": np.empty((rows, 6)), "smooth": np.empty((rows, 5))}
        self.monitor = self._monitors["untangle"]
        self._spare = np.empty_like(self._monitors["smooth"])
        self._coarse = None  # the coarse sweeps' scratch, made when a cycle first visits a coarse level
        self._x_start = self._trial = self._unconstrained = None  # the extrapolation's, made at its first cycle
        #: where each iteration's time went, one dict per :meth:`step` (:data:`TIMING_KEYS`)
        self.timings = []

    def step(self, k: int, eps: float, phase: str, prev: IterationRecord) -> IterationRecord:
        """Iteration ``k`` in ``phase`` with penalty ``eps`` after record ``prev``."""
        t0 = time.perf_counter()
        plan, x, cp, schedule = self.plan, self.x, self.cp, self.schedule
        topo, dim = plan.topology, plan.dim
        prm = sweep_params(self.safety, eps)
        n_moved = 0
        visited = schedule.levels_for(k, phase) if schedule is not None else ()
        t_sched = time.perf_counter()
        # the cycle's start must be a record of the barrier functional
        extrap = CYCLE_EXTRAPOLATION and bool(visited) and phase == prev.phase == "smooth"
        if extrap:
            if self._x_start is None:
                self._x_start, self._trial = np.empty_like(x), np.empty_like(x)
                self._unconstrained = plan.unconstrained()
            self._x_start[:] = x
        gains = []
        if visited and self._coarse is None:
            rows = max(int(lev.dof_points.max(initial=1)) for lev in schedule.hier.levels)
            self._coarse = coarse_scratch(COARSE_CHUNKS, x.shape[0], rows)
        level_seconds = []
        for li in visited:
            t_l = time.perf_counter()
            g, n_l = coarse_sweep(x, topo, TABLES, dim, schedule.hier.levels[li], cp, prm, *self._coarse)
            level_seconds.append((li + 1, time.perf_counter() - t_l))
            gains.append(g)
            n_moved += n_l
        t_fine = time.perf_counter()
        n_fine = CYCLE_FINE_SWEEPS if visited else 1
        moved = self.moved
        sweep = sweep_kernel(plan.family, plan.slide, parallel_sweep(topo.conn.shape[0]))
        for _ in range(n_fine):
            sweep(x, topo, TABLES, plan.colour_ptr, plan.block_ptr, plan.colour_nodes, cp, prm, self.con,
                  self.scratch, moved)
            for fn, ids in plan.projectors:
                moved[0] += callable_sweep(x, ids, fn, topo, TABLES, cp, prm, self.scratch[0], dim)
            n_moved += int(moved.sum())
        t_monitor = time.perf_counter()
        monitor = self.monitor = self._monitors["untangle" if phase == "untangle" else "smooth"]
        monitor_cells(x, topo.conn, topo.ctype, TABLES, dim, cp, float(eps), monitor, plan.family, self._bounds)
        e_cycle = float(monitor[:, 4].sum())
        t_extrap = time.perf_counter()
        factor = 0.0
        if extrap and monitor[:, 3].sum() == 0:
            factor = extrapolate_cycle(x, self._x_start, self._trial, self._unconstrained, prev.energy,
                                       prev.q_min, topo, dim, cp, monitor, self._spare, plan.family)
        t_done = time.perf_counter()
        self.timings.append({"schedule": t_sched - t0, "levels": tuple(level_seconds), "fine": t_monitor - t_fine,
                             "monitor": t_extrap - t_monitor, "extrapolation": t_done - t_extrap})
        rec = IterationRecord(k, float(monitor[:, 0].min()), float(monitor[:, 1].min()),
                              float(monitor[:, 2].min()), int(monitor[:, 3].sum()),
                              float(monitor[:, 4].sum()), n_moved, time.perf_counter() - t0, phase,
                              float(eps), levels=1 + len(visited), sweeps=n_fine, extrapolation=factor)
        if schedule is not None:
            # the extrapolation's decrease is left out of the fine sweeps' gain
            schedule.update(k, phase, visited, gains, prev.energy - sum(gains) - e_cycle,
                            rec.n_inverted, n_fine, rec.energy)
        return rec

    @property
    def min_relative_det(self) -> float:
        """Min over cells of ``min det S / v`` after the last iteration (of the untangle phase)."""
        return float(self._monitors["untangle"][:, 5].min())
