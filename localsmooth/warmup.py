"""Compiling the kernels ahead of time (``localsmooth compile``), for images and CI.

numba compiles a kernel the first time a mesh needs it and caches it on disk; a run
compiles only the kernels of its mesh's cell family (:data:`localsmooth.cells.FAMILY_NAMES`),
of the options it uses (sliding nodes, untangling) and, when a cycle first runs, the
multilevel kernels. :func:`compile_kernels` runs each kernel of the families asked for
once on a small mesh, so that later runs load them all from the cache.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from typing import Callable, NamedTuple

import numpy as np

from . import _jit
from . import generate as g
from . import incidence
from .cells import (
    F_HEX,
    F_MIXED_2D,
    F_MIXED_3D,
    F_QUAD,
    F_TETRA,
    F_TRIANGLE,
    FAMILY_NAMES,
    TABLES,
)
from .driver import Smoother
from .metric.evaluate import SCAN_KERNELS, cell_params
from .metric.quality import SELECT_BINS, order_statistics
from .numbering import unframed_points
from .solve.multilevel import coarse_scratch, coarse_sweep
from .solve.newton import sweep_params
from .solve.sweep import kernel_name, sweep_kernel
from .solve.terms import term_buffers

#: the cell names ``localsmooth compile --cells`` takes, and the family of a mesh of that type alone
CELL_FAMILIES = {"triangle": F_TRIANGLE, "quad": F_QUAD, "tetra": F_TETRA, "hexahedron": F_HEX,
                 "wedge": F_MIXED_3D, "pyramid": F_MIXED_3D}


def families_for(cells) -> list:
    """The families a mesh of some of ``cells`` (names of :data:`CELL_FAMILIES`) may
    need: each type's own, and the mixed family of a dimension with two types named."""
    unknown = [c for c in cells if c not in CELL_FAMILIES]
    if unknown:
        raise ValueError(f"unknown cell type {unknown[0]!r}; expected some of {', '.join(CELL_FAMILIES)}")
    fams = {CELL_FAMILIES[c] for c in cells}
    if len({c for c in cells if c in ("triangle", "quad")}) > 1:
        fams.add(F_MIXED_2D)
    if len({c for c in cells if c in ("tetra", "hexahedron", "wedge", "pyramid")}) > 1:
        fams.add(F_MIXED_3D)
    return sorted(fams)


def _split_quads(quads: np.ndarray, every: int = 2) -> dict:
    """Every ``every``-th quadrilateral cut into two triangles: a conforming mixed mesh."""
    cut = np.arange(len(quads)) % every == 0
    q = quads[cut]
    tris = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    return {"triangle": tris, "quad": quads[~cut]}


def sample_mesh(fam: int, n: int = 4):
    """A small valid mesh of family ``fam``: ``(points, cells)``."""
    if fam == F_TRIANGLE:
        return g.rectangle_triangles(n, n)
    if fam == F_QUAD:
        p, q = g.rectangle_quads(n, n)
        return p, {"quad": q}
    if fam == F_MIXED_2D:
        p, q = g.rectangle_quads(n, n)
        return p, _split_quads(q)
    kind = {F_TETRA: "tet", F_HEX: "hex", F_MIXED_3D: "hybrid"}[fam]
    return g.box_mesh(max(n - 1, 3) if fam != F_MIXED_3D else 3, kind)


class Step(NamedTuple):
    name: str  # what was compiled
    seconds: float
    compiled: int  # functions numba compiled (0: everything came from the cache)


@contextmanager
def _counting():
    """Counts numba's compilations in the block (top-level and nested alike)."""
    from numba.core import event

    seen = []

    class Listener(event.Listener):
        def on_start(self, ev):
            seen.append(1)

        def on_end(self, ev):
            pass

    listener = Listener()
    event.register("numba:compile", listener)
    try:
        yield seen
    finally:
        event.unregister("numba:compile", listener)


def _timed(name: str, fn: Callable[[], object], report) -> Step:
    with _counting() as seen:
        t0 = time.perf_counter()
        fn()
        step = Step(name, time.perf_counter() - t0, len(seen))
    if report is not None:
        report(step)
    return step


def _internal_points(sm) -> np.ndarray:
    """The smoother's points in its internal numbering (the kernels run on any
    coordinates of the mesh: only the compiled code matters here)."""
    return np.ascontiguousarray(sm.model.points[sm.node_order][:, : sm.model.dim], dtype=np.float64)


def _run_variants(fam: int, report) -> list:
    steps = []
    name = FAMILY_NAMES[fam]
    p, cells = sample_mesh(fam)
    holder = {}

    def setup():
        holder["free"] = Smoother(p, cells)  # the small mesh's serial scan
        holder["slide"] = Smoother(p, cells, boundary="slide")
        before = _jit.PARALLEL_MIN_CELLS
        _jit.PARALLEL_MIN_CELLS = 0
        try:
            holder["free"].quality()  # and the parallel scan of large meshes
        finally:
            _jit.PARALLEL_MIN_CELLS = before

    steps.append(_timed(f"set-up and quality scans ({name})", setup, report))
    for slide in (False, True):
        for parallel in (False, True):  # small meshes take the serial variant, large ones the parallel
            sm = holder["slide" if slide else "free"]
            tp = sm.topology
            x = _internal_points(sm)
            n = tp.ctype.size
            cp = cell_params(np.full(n, 0.5), np.ones(n), TABLES.sigma[tp.ctype], ctype=tp.ctype)
            chunks = 8
            scratch = term_buffers(sm.plan.max_points, chunks)
            moved = np.zeros(chunks, np.int64)
            kernel = sweep_kernel(fam, slide, parallel)

            def call(kernel=kernel, x=x, sm=sm, tp=tp, cp=cp, scratch=scratch, moved=moved):
                for eps in (0.0, 1e-3):  # the barrier and the penalised form
                    kernel(x.copy(), tp, TABLES, sm.colour_ptr, sm.block_ptr, sm.colour_nodes, cp,
                           sweep_params(0.9, eps), sm.constraints, scratch, moved)

            steps.append(_timed(kernel_name(fam, slide, parallel), call, report))
    return steps


def _run_large_setup(report) -> Step:
    """The set-up kernels that only meshes of at least
    :data:`localsmooth.incidence.COMPILED_MIN_CELLS` cells use (smaller ones sort or
    take NumPy's forms): a small mesh set up as a large one is; and the reports'
    percentile selection of as many cells (:data:`localsmooth.metric.quality.SELECT_MIN_VALUES`)."""
    p, tri = g.rectangle_triangles(4, 4)

    def call():
        before = incidence.COMPILED_MIN_CELLS
        incidence.COMPILED_MIN_CELLS = 0
        try:
            sm = Smoother(p, {"triangle": tri})
            unframed_points(np.zeros((p.shape[0], 2)), np.arange(p.shape[0]), np.zeros(2), 1.0,
                            np.empty((p.shape[0], 2)))
            # by runs of cells, whatever the number of threads here
            incidence.node_cells(sm.topology.conn, sm.topology.ctype, p.shape[0], runs=2)
        finally:
            incidence.COMPILED_MIN_CELLS = before
        order_statistics(np.linspace(0.0, 1.0, 16), np.array([0, 5], np.int64), SELECT_BINS)
        return sm

    return _timed("set-up of large meshes (model, incidence, facet neighbours, orders, colouring, percentiles)",
                  call, report)


#: the coarse family (``solve.multilevel.coarse.CF_NAMES``) of each cell family
COARSE_FAMILY = {F_TRIANGLE: "triangle", F_QUAD: "quad", F_MIXED_2D: "2d", F_TETRA: "3d", F_HEX: "3d",
                 F_MIXED_3D: "3d"}


def _run_multilevel(fam: int, report, wide: bool = True) -> Step:
    """The hierarchy's kernels and the coarse moves of the coarse family of ``fam``:
    both functional forms, through the buffered supports and, with ``wide`` and a
    buffer of a few points (the supports of large meshes do not fit theirs), the wide
    updates."""
    p, cells = sample_mesh(fam, 10 if fam < F_TETRA else 6)
    sm = Smoother(p, cells)

    def call():
        hier = sm.hierarchy()
        if not hier.levels:
            return
        x = _internal_points(sm)
        tp = sm.topology
        n = tp.ctype.size
        cp = cell_params(np.full(n, 0.5), np.ones(n), TABLES.sigma[tp.ctype], ctype=tp.ctype)
        rows = max(int(lev.dof_points.max(initial=1)) for lev in hier.levels)
        for buffer in (rows, 4) if wide else (rows,):
            scratch = coarse_scratch(16, x.shape[0], rows, buffer)
            for eps in (0.0, 1e-3):
                coarse_sweep(x, tp, TABLES, sm.model.dim, hier.levels[-1], cp, sweep_params(0.9, eps), *scratch)

    return _timed(f"multilevel, {COARSE_FAMILY[fam]} coarse moves (hierarchy and coarse levels)", call, report)


def work_units(families=None, *, multilevel: bool = True) -> list:
    """The units of :func:`compile_kernels`, in its order: ``'large'`` (the set-up of
    large meshes), ``'f<code>'`` (the set-up, scans and sweeps of family ``code``) and
    ``'m<code>'`` (the multilevel kernels of the coarse family of ``code``, on a mesh of
    that family: the first family of each coarse family)."""
    fams = sorted(set(range(len(FAMILY_NAMES)) if families is None else families))
    units = (["large"] if fams else []) + [f"f{fam}" for fam in fams]
    if multilevel:
        done = set()
        for fam in fams:
            if COARSE_FAMILY[fam] not in done:
                done.add(COARSE_FAMILY[fam])
                units.append(f"m{fam}")
    return units


#: rough seconds of each unit from an empty cache (`localsmooth compile --all` on a
#: 2-core AMD EPYC machine), to share the units out between processes
UNIT_SECONDS = {"large": 17.0, "f0": 36.0, "f1": 35.0, "f2": 39.0, "f3": 40.0, "f4": 58.0, "f5": 62.0,
                "m0": 29.0, "m1": 20.0, "m2": 18.0, "m3": 22.0, "m4": 22.0, "m5": 22.0}


def share_units(units, jobs: int) -> list:
    """``units`` in at most ``jobs`` groups of about equal :data:`UNIT_SECONDS` (the
    longest first, each to the group with the least so far), each group in the order
    of ``units``; no empty groups."""
    groups = [[] for _ in range(max(1, min(int(jobs), len(units))))]
    load = [0.0] * len(groups)
    for u in sorted(units, key=lambda u: -UNIT_SECONDS.get(u, 30.0)):
        g = load.index(min(load))
        groups[g].append(u)
        load[g] += UNIT_SECONDS.get(u, 30.0)
    return [sorted(g, key=units.index) for g in groups if g]


def run_units(units, report=None) -> list:
    """Run the :func:`work_units` ``units``; returns the :class:`Step` list."""
    steps = []
    for u in units:
        if u == "large":
            steps.append(_run_large_setup(report))
        elif u[0] == "f":
            steps.extend(_run_variants(int(u[1:]), report))
        elif u[0] == "m":
            steps.append(_run_multilevel(int(u[1:]), report))
        else:
            raise ValueError(f"unknown unit {u!r}")
    return steps


def compile_kernels(families=None, *, multilevel: bool = True, report=None) -> list:
    """Compile (or load from the cache) every kernel that meshes of ``families``
    (``F_*`` codes; default all) need: the set-up kernels of large meshes, the set-up
    and the quality scans of each family (serial for small meshes, parallel for large
    ones), each sweep variant (with sliding nodes or not, serial or parallel) and, with
    ``multilevel``, the multilevel kernels.
    ``report(step)`` is called after each step; returns the :class:`Step` list."""
    return run_units(work_units(families, multilevel=multilevel), report)


#: a family whose sample mesh takes each coarse family's moves (``solve.multilevel.coarse.CF_NAMES``)
COARSE_SAMPLE = {"triangle": F_TRIANGLE, "quad": F_QUAD, "2d": F_MIXED_2D, "3d": F_TETRA}


def compile_cycle_kernels(coarse_family: str, report=None) -> Step:
    """Compile (or load from the cache) what a run's multilevel cycles need in the coarse
    family ``coarse_family`` (``'triangle'``, ``'quad'``, ``'2d'``, ``'3d'``): the
    hierarchy's kernels and the coarse moves of supports that fit their buffer (the
    wide updates, which only the coarsest levels of very large meshes take, are left
    to the run)."""
    return _run_multilevel(COARSE_SAMPLE[coarse_family], report, wide=False)


def cache_location() -> str:
    """Where numba keeps this package's compiled kernels (the first kernel's cache
    directory; ``NUMBA_CACHE_DIR`` if set)."""
    try:
        return str(SCAN_KERNELS[F_TRIANGLE]._cache._cache_path)
    except AttributeError:  # pragma: no cover - numba internals moved
        import numba

        return numba.config.CACHE_DIR or "(next to the package, or the user cache directory)"
