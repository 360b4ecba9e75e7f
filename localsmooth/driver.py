"""The driver: a :class:`Smoother` builds what depends on the connectivity once, then
runs iterations under the global monitor.

:class:`Smoother` builds the CSR adjacency, the boundary and constraint classes, the
space-filling order and the block colouring once; :meth:`Smoother.smooth` can then be
called many times on new point positions. :func:`smooth` is the one-call form,
:func:`smooth_points` the arrays-in, arrays-out form.

A run (:meth:`Smoother.smooth`): a folded input first goes through the untangle phase
on the penalised functional (:mod:`localsmooth.solve.untangle`) until no point is
inverted and every cell has ``det S > untangle_margin * v``; then the smooth phase on
the barrier functional, which can never fold the mesh again, until a stopping rule
holds (:mod:`localsmooth.solve.stopping`). Each iteration is a fine sweep or a
multilevel cycle (:mod:`localsmooth.solve.iteration`); which coarse levels a cycle
visits is decided by :class:`~localsmooth.solve.multilevel.LevelSchedule`. ``levels='auto'``
allows every level on meshes with at least :data:`AUTO_LEVELS_MIN_NODES` moving nodes;
the hierarchy is built the first time a cycle needs it and kept by the smoother. The
untangle phase that does not succeed returns its best iterate (fewest inverted points,
then largest min ``det S``; never one with more inverted points than the input) with
``reason='tangled'``.
"""

from __future__ import annotations

import time
import warnings
from contextlib import contextmanager
from dataclasses import replace
from typing import Callable, NamedTuple

import numba
import numpy as np

from .cells import TABLES
from .cells import family as cell_family
from .errors import InvalidMeshError, InvertedCellsError, LocalsmoothWarning
from .geometry import SHAPES, framed
from .mesh import MeshModel, build_model, frame, from_meshio, keep_input_cell_data, result_mesh
from .metric.evaluate import (
    cell_params,
    evaluate,
    monitor_cells,
    monitor_chunks,
    target_sizes,
    theta_per_cell,
)
from .metric.quality import QualityReport
from .options import DEFAULTS, SETUP, Options
from .result import IterationRecord, SmoothResult
from .solve.iteration import Iterations
from .solve.multilevel import LevelSchedule, build_hierarchy
from .solve.stopping import converged as converged_rule
from .solve.sweep import slides
from .solve.untangle import BestIterate, penalty
from .topology.adjacency import Topology, max_patch_points, node_adjacency, patch_points
from .topology.boundary import boundary_facets, facet_nodes, nonmanifold_message, open_facets
from .topology.colouring import block_colouring
from .topology.constraints import (
    CALLABLE,
    CLASS_NAMES,
    UNCONSTRAINED,
    build_constraints,
    constraints_from_entities,
)
from .numbering import framed_points, locality_orders, renumbered_cells, unframed_points

#: constraint classes whose nodes move
MOVING = ("interior", "curve", "surface", "ridge", "analytic")
#: the most levels of a cycle under levels='auto'
MAX_LEVELS = 30
#: levels='auto' below this many moving nodes: single-level sweeps
AUTO_LEVELS_MIN_NODES = 64


def default_block_size(n_moving: int, dim: int) -> int:
    """``min(cap, max(16, n_moving // 64))`` with ``cap`` 16384 in 2D and 1024 in 3D:
    large blocks keep a sweep's memory accesses local on large meshes, smaller ones on
    small meshes leave every colour blocks to share among threads. It depends on the
    mesh only, never on the number of threads."""
    cap = 16384 if dim == 2 else 1024
    return min(cap, max(16, n_moving // 64))


class _Laps:
    """Seconds between calls, by name: ``lap("name")`` closes the phase ``name``."""

    def __init__(self, t0):
        self.t = t0
        self.seconds = {}

    def __call__(self, name):
        t = time.perf_counter()
        self.seconds[name] = t - self.t
        self.t = t


class SweepPlan(NamedTuple):
    """What an iteration needs of the smoother (internal numbering)."""

    topology: Topology
    dim: int
    colour_ptr: np.ndarray
    block_ptr: np.ndarray
    colour_nodes: np.ndarray
    projectors: tuple  # (function, node ids) of the nodes on Python projectors
    max_points: int  # quadrature points of the largest patch
    unconstrained: Callable[[], np.ndarray]  # mask of the moving nodes that do not slide
    family: int  # the cell family (localsmooth.cells.F_*): which compiled kernels it takes
    slide: bool  # whether a swept node slides (the sweep variant with sliding nodes)


class _Start(NamedTuple):
    """A run's state before its first iteration (:meth:`Smoother._start`)."""

    x: np.ndarray
    theta: np.ndarray
    theta_scalar: float | None
    v: np.ndarray
    before: QualityReport
    phase: str
    v_mean: float
    cp: object
    eps: float
    history: list


@contextmanager
def thread_limit(n):
    if n is None:
        yield
        return
    n = int(n)
    if not 1 <= n <= numba.config.NUMBA_NUM_THREADS:
        raise ValueError(f"threads must be between 1 and {numba.config.NUMBA_NUM_THREADS}, got {n}")
    old = numba.get_num_threads()
    numba.set_num_threads(n)
    try:
        yield
    finally:
        numba.set_num_threads(old)


def _node_mask(spec, n, what) -> np.ndarray:
    mask = np.zeros(n, bool)
    if spec is None:
        return mask
    arr = np.asarray(spec)
    if arr.dtype == bool:
        if arr.shape != (n,):
            raise InvalidMeshError(f"{what} mask must have shape ({n},), got {arr.shape}")
        return arr.copy()
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        raise InvalidMeshError(f"{what} must be node indices or a boolean mask")
    arr = arr.ravel().astype(np.int64)
    bad = arr[(arr < 0) | (arr >= n)]
    if bad.size:
        raise InvalidMeshError(f"{what} node index {int(bad[0])} out of range [0, {n})")
    mask[arr] = True
    return mask


class Smoother:
    """Reusable node-local variational smoother for one connectivity.

    Parameters
    ----------
    mesh_or_points
        A :class:`meshio.Mesh`, a :class:`~localsmooth.mesh.MeshModel`, or the point
        coordinates ``(n, 2)`` / ``(n, 3)`` (then ``cells`` is required).
    cells
        Cells in any form :func:`localsmooth.mesh.build_model` accepts.
    fixed
        Extra nodes held fixed (indices or boolean mask), besides the boundary.
    regions
        One label per cell (caller's cell order), e.g. material ids: facets between
        regions are kept like boundaries. Default for a meshio mesh: its
        ``gmsh:physical`` cell data, else its cell sets, if any.
    geometry
        Geometry that nodes slide on exactly: analytic shapes
        (:mod:`localsmooth.geometry`) or Python projectors ``f(points (m, dim)) ->
        (m, dim)``; each entry a shape or projector (attached to the boundary nodes
        on it) or ``(nodes, shape)``.
    entities
        An explicit constraint structure instead of the classification from the
        boundary facets: a dict with ``node_dim`` (entity dimension of every node),
        ``segments`` ((m, 2) node ids of the curves) and ``triangles`` / ``tri_entity``
        (surface triangles and their surface ids). Used by
        :func:`localsmooth.gmsh_model.smooth_model`.
    name
        A name for messages (the file name, say).
    options, **kwargs
        An :class:`~localsmooth.Options` and/or options by name. The set-up options
        (``hex_rule``, ``boundary``, ``feature_angle``, ``fix_lower_dim``,
        ``detect_boundary``, ``reorder``, ``block_size``) shape what is built here; the
        others become the defaults of :meth:`smooth`. ``reorder`` works internally on
        nodes sorted along a space-filling curve (:mod:`localsmooth.numbering`);
        inputs and results always use the caller's numbering. ``block_size`` is the
        number of nodes per block of the parallel Gauss-Seidel sweep: consecutive
        movable nodes (in the internal order) form a block, blocks are coloured so that
        blocks of one colour share no cell, the blocks of a colour run in parallel and
        the nodes of a block one after another; default :func:`default_block_size`.
        Results do not depend on the number of threads for any block size.

    comm
        An ``mpi4py`` communicator for a distributed run (``localsmooth[mpi]``;
        :mod:`localsmooth.distributed`): every process of ``comm`` builds the smoother
        and calls :meth:`smooth` together; the mesh and the points are read on process 0
        only (the others may give ``None``), which sets up, hands every process its piece
        and gets the result. Records and points have the same bits on any number of
        processes, as in a run without ``comm``.
    partition
        How a distributed run shares the sweep's blocks out: ``'blocks'`` (runs of the
        space-filling order, the default) or ``'metis'`` (METIS on the blocks' conflict
        graph; needs pymetis). It changes which process sweeps what, never the result.

    Attributes ``boundary``, ``fixed``, ``free`` and ``colour`` (the colour of the
    node's block) are per node in the caller's numbering; ``topology``,
    ``colour_ptr``, ``block_ptr`` and ``colour_nodes`` are the kernels' arrays in the
    internal numbering (``node_order[i]`` is the caller's id of internal node ``i``,
    ``cell_order[c]`` that of internal cell ``c``).
    """

    def __init__(self, mesh_or_points, cells=None, *, fixed=None, regions=None, geometry=(), entities=None,
                 name: str | None = None, options: Options | None = None, comm=None, partition: str = "blocks",
                 **kwargs):
        self.comm = comm
        if comm is not None:
            from .distributed import set_up_distributed

            set_up_distributed(self, comm, lambda: self._set_up(mesh_or_points, cells, fixed, regions, geometry,
                                                                entities, name, options, kwargs), partition)
            return
        self._set_up(mesh_or_points, cells, fixed, regions, geometry, entities, name, options, kwargs)

    def _set_up(self, mesh_or_points, cells, fixed, regions, geometry, entities, name, options, kwargs):
        t_start = time.perf_counter()
        self.options = opts = Options.from_kwargs(options, **kwargs)
        hex_rule, boundary, feature_angle = opts.hex_rule, opts.boundary, opts.feature_angle
        if isinstance(mesh_or_points, MeshModel):
            model = mesh_or_points
        elif cells is None and hasattr(mesh_or_points, "cells") and hasattr(mesh_or_points, "points"):
            model = from_meshio(mesh_or_points, hex_rule=hex_rule, name=name, keep_internal=True)
        else:
            if cells is None:
                raise TypeError("cells are required when points are given as an array")
            model = build_model(mesh_or_points, cells, hex_rule=hex_rule, name=name, keep_internal=True)
        internal = model.internal  # the model's cells in the internal numbering: taken over, not kept twice
        if internal is not None and model is not mesh_or_points:
            model = replace(model, internal=None)
        self.model = model
        lap = _Laps(t_start)
        lap("model")
        self.name = name
        n = model.n_points
        # the internal frame (see frame); determinants scale with unit = scale ** dim
        self._shift, self._scale = frame(model.points)
        with np.errstate(over="ignore", under="ignore"):  # a 3D mesh near 1e150 has sizes beyond floats
            self._unit = float(np.float64(self._scale) ** model.dim)
        own = opts.reorder and model.cell_order is not None  # the model's internal numbering
        if own:
            self.node_order, self.cell_order = model.node_order, model.cell_order
        elif opts.reorder:
            self.node_order, self.cell_order = locality_orders(model.points, model.conn, model.node_order)
        else:
            self.node_order, self.cell_order = np.arange(n), np.arange(model.n_cells)
        lap("ordering")
        self._node_rank = np.empty_like(self.node_order)
        self._node_rank[self.node_order] = np.arange(n)
        self._cell_rank = np.empty_like(self.cell_order)
        self._cell_rank[self.cell_order] = np.arange(model.n_cells)
        if own and internal is not None:
            conn, ctype, incidence = internal
        else:
            conn, ctype = renumbered_cells(model.conn, model.ctype, self.cell_order, self._node_rank)
            incidence = None
        ptr, ncell, ncorner = node_adjacency(conn, ctype, n) if incidence is None else incidence
        del internal, incidence
        self.topology = Topology(conn, ctype, ptr, ncell, ncorner)
        lap("renumbering")
        x_int = framed_points(model.points, self.node_order, self._shift, self._scale, model.dim)
        held = _node_mask(fixed, n, "fixed")[self.node_order]
        if opts.fix_lower_dim:
            held |= model.lower_dim_nodes[self.node_order]
        movable = (np.diff(ptr) > 0) & ~held
        regions = self._regions(regions)
        known = None  # the boundary off the model's facet neighbours (its internal numbering)
        if model.facet_neighbours is not None and model.cell_order is not None:
            known = open_facets(model.facet_neighbours, ctype, None) if own else \
                open_facets(model.facet_neighbours, model.ctype[model.cell_order], self._cell_rank[model.cell_order])
        bf, _, bad = boundary_facets(conn, ctype, (ptr, ncell, ncorner), open_=known)
        if bad.size and entities is None and opts.detect_boundary:
            warnings.warn((f"{name}: " if name else "") + nonmanifold_message(bad, self.node_order),
                          LocalsmoothWarning, stacklevel=3)
        on_boundary = facet_nodes(n, bf, bad)  # internal numbering
        lap("boundary")
        shapes, shape_nodes, projectors = self._shapes(geometry, on_boundary)
        if entities is not None:
            r = self._node_rank
            self.constraints, cls = constraints_from_entities(
                x_int, model.dim, movable,
                np.asarray(entities["node_dim"])[self.node_order],
                r[np.asarray(entities["segments"], np.int64).reshape(-1, 2)],
                r[np.asarray(entities["triangles"], np.int64).reshape(-1, 3)],
                np.asarray(entities["tri_entity"], np.int64))
        else:
            self.constraints, cls = build_constraints(
                x_int, conn, ctype, model.dim, movable,
                slide=boundary == "slide", feature_angle=feature_angle, regions=regions,
                shapes=shapes, shape_nodes=[m_[self.node_order] for m_ in shape_nodes],
                callable_nodes=[m_[self.node_order] for _, m_ in projectors],
                detect_boundary=opts.detect_boundary, facets_of_boundary=(bf, bad))
        # nodes bound to Python projectors, internal ids (a node's last binding wins)
        kind = self.constraints.kind
        self._projectors = []
        for fn, m_ in projectors:
            ids = np.flatnonzero(m_[self.node_order] & (kind == CALLABLE))
            if ids.size:
                self._projectors.append((fn, ids))
        is_moving = np.zeros(len(CLASS_NAMES), bool)  # a table by class, not np.isin's sort
        is_moving[[CLASS_NAMES.index(c) for c in MOVING]] = True
        moving = is_moving[cls]
        lap("constraints")
        block_size = opts.block_size
        if block_size is None:
            block_size = default_block_size(int(moving.sum()), model.dim)
        self.block_size = int(block_size)
        self.colour_ptr, self.block_ptr, self.colour_nodes, colour = block_colouring(
            conn, TABLES.n_verts[ctype], moving, self.block_size, (ptr, ncell))
        lap("colouring")
        self._max_pts = max_patch_points(conn, ctype, ptr, ncell, ncorner)
        self._initial_loc = self.constraints.loc.copy()
        # per node, in the caller's numbering
        self._cls = cls  # the node classes, internal numbering (node_class: the caller's names)
        counts = np.bincount(cls, minlength=len(CLASS_NAMES))
        self._class_counts = {name: int(counts[k]) for k, name in sorted(enumerate(CLASS_NAMES), key=lambda e: e[1])
                              if counts[k]}
        self.boundary = on_boundary[self._node_rank]
        self.free = moving[self._node_rank]
        self.fixed = ~self.free
        self.colour = colour[self._node_rank]
        self._hierarchy = None
        #: called once before the hierarchy is built (``localsmooth.ahead``), or None
        self._before_hierarchy = None
        self._fine_cost_value = None
        self._n_quadrature = None  # the quadrature points of the cells, counted on first report
        #: the result mesh shares the input mesh's cells and point data instead of copying them
        #: (the command line, which has no further use for its input)
        self._result_shares_input = False
        # one type code per block (the blocks of a hexahedron rule share one): no pass over the cells
        self.family = cell_family(model.dim, [model.ctype[b.start] for b in model.blocks if b.stop > b.start])
        self.plan = SweepPlan(self.topology, model.dim, self.colour_ptr, self.block_ptr, self.colour_nodes,
                              tuple(self._projectors), self._max_pts, self._unconstrained, self.family,
                              slides(self.constraints, self.colour_nodes))
        lap("plan")
        #: wall time of building this smoother (model, ordering, adjacency, boundary, colouring), s
        self.setup_seconds = time.perf_counter() - t_start
        #: its phases, s: ``model`` (validation, the internal numbering, orientation, facet
        #: neighbours), ``ordering`` and ``renumbering`` (the internal numbering, when the
        #: model's cannot be taken over: ``reorder=False`` or a model built without it),
        #: ``boundary``, ``constraints``, ``colouring``, ``plan`` (the rest)
        self.setup_timings = lap.seconds
        self._hierarchy_seconds = 0.0

    def _regions(self, regions):
        m = self.model
        if regions is None and m.source is not None and "gmsh:physical" in m.source.cell_data:
            data = m.source.cell_data["gmsh:physical"]
            regions = np.concatenate([np.asarray(data[b.index]) for b in m.blocks])
        elif regions is None and m.source is not None and getattr(m.source, "cell_sets", None):
            # one label per combination of the meshio cell sets a cell belongs to
            member = np.zeros((m.n_cells, len(m.source.cell_sets)), bool)
            for j, per_block in enumerate(m.source.cell_sets.values()):
                for b in m.blocks:
                    if b.index < len(per_block) and len(per_block[b.index]):
                        member[b.start + np.asarray(per_block[b.index], dtype=np.int64), j] = True
            regions = np.unique(member, axis=0, return_inverse=True)[1].ravel()
        if regions is None:
            return None
        r = np.asarray(regions).ravel()
        if r.shape != (m.n_cells,):
            raise InvalidMeshError(f"regions must have one label per cell ({m.n_cells}), got {r.shape}")
        r = r[self.cell_order]
        return r if np.unique(r).size > 1 else None

    def _shapes(self, geometry, on_boundary):
        """Analytic shapes with their node masks, and Python projectors with theirs
        (masks in the caller's numbering; ``on_boundary`` in the internal one)."""
        m = self.model
        shapes, masks, projectors = [], [], []
        if not geometry:
            return shapes, masks, projectors
        bnd = on_boundary[self._node_rank]
        scale = float(np.ptp(m.points, axis=0).max()) or 1.0
        for entry in geometry:
            nodes, shape = (None, entry) if not isinstance(entry, tuple) else entry
            if isinstance(shape, SHAPES):
                distance = shape.distance
            elif callable(shape):
                fn = shape

                def distance(x, fn=fn):
                    return np.linalg.norm(np.asarray(fn(x), dtype=float) - x, axis=1)
            else:
                raise TypeError("geometry entries must be shapes of localsmooth.geometry or callables "
                                f"projecting (m, dim) points, got {shape!r}")
            if nodes is None:
                mask = bnd & (distance(m.points) <= 1e-9 * scale)
                if not mask.any():
                    what = repr(shape) if isinstance(shape, SHAPES) else \
                        f"projector {getattr(shape, '__qualname__', repr(shape))}"
                    warnings.warn((f"{self.name}: " if self.name else "") + f"geometry {what}: no boundary node "
                                  f"lies on it (within {1e-9 * scale:.3g}), so it is ignored",
                                  LocalsmoothWarning, stacklevel=4)
            elif callable(nodes):
                mask = np.asarray(nodes(m.points), dtype=bool)
            else:
                mask = _node_mask(nodes, m.n_points, "geometry")
            if isinstance(shape, SHAPES):
                shapes.append(framed(shape, self._shift, self._scale))
                masks.append(mask)
            else:
                projectors.append((self._framed_projector(shape), mask))
        return shapes, masks, projectors

    def _framed_projector(self, fn):
        """The user's projector ``fn`` (caller's coordinates) in the internal frame."""
        shift, scale = self._shift, self._scale
        if scale == 1.0 and not shift.any():
            return fn

        def projector(y):
            return (np.asarray(fn(y * scale + shift), dtype=float) - shift) / scale

        return projector

    def class_counts(self) -> dict:
        """Number of nodes of each constraint class (``CLASS_NAMES``)."""
        return dict(self._class_counts)

    # ------------------------------------------------------------------
    @property
    def node_class(self) -> np.ndarray:
        """The constraint class of every node (``CLASS_NAMES``), in the caller's numbering."""
        return np.asarray(CLASS_NAMES, dtype=object)[self._cls[self._node_rank]]

    @property
    def n_colours(self) -> int:
        return self.colour_ptr.size - 1

    def _points(self, points) -> np.ndarray:
        """Validated coordinates as a new C array in the internal numbering."""
        m = self.model
        if points is None:
            return framed_points(m.points, self.node_order, self._shift, self._scale, m.dim)
        arr = np.asarray(points, dtype=np.float64)
        cols = m.point_shape[1] or m.dim  # the layout the mesh was given in; (n, dim) as well
        if arr.ndim != 2 or arr.shape[0] != m.n_points or arr.shape[1] not in (cols, m.dim):
            also = f" (or ({m.n_points}, {m.dim}))" if cols != m.dim else ""
            raise InvalidMeshError(f"points must have shape ({m.n_points}, {cols}) like the mesh's own "
                                   f"points{also}, got {arr.shape}")
        bad = np.flatnonzero(~np.all(np.isfinite(arr[:, : m.dim]), axis=1))
        if bad.size:
            raise InvalidMeshError(f"{bad.size} point(s) have NaN or infinite coordinates, first nodes: {bad[:5].tolist()}")
        if arr.shape[1] > m.dim:  # a planar mesh with its z column: z is kept, so it must be the mesh's
            dz = np.abs(arr[:, 2] - m.z)
            tol = 1e-10 * max(float(np.ptp(m.points, axis=0).max()), 1e-300)
            off = np.flatnonzero(~(dz <= tol))
            if off.size:
                finite = dz[off][np.isfinite(dz[off])]
                by = f"by up to {finite.max():.3g}" if finite.size else "NaN or infinite"
                raise InvalidMeshError(
                    f"the z column of points differs from the planar mesh's z at {off.size} node(s), first: "
                    f"{off[:5].tolist()} ({by}); only x and y of a 2D mesh are smoothed and z is kept, so it "
                    f"must be the mesh's own z (or give ({m.n_points}, 2) points)")
        return framed_points(arr, self.node_order, self._shift, self._scale, m.dim)

    def _theta(self, theta) -> tuple[np.ndarray, float | None]:
        """``theta`` per cell in the internal cell order, and the scalar it was."""
        arr, scalar = theta_per_cell(theta, self.model.n_cells)
        if scalar is not None:  # the same value in every cell: no reordering to do
            return arr, scalar
        return np.ascontiguousarray(arr[self.cell_order]), scalar

    def target_sizes(self, points, target) -> np.ndarray:
        """Per-cell target size ``v`` (caller's cell order) for ``target`` = 'mean',
        'initial', a number or an array, on ``points`` (caller's numbering)."""
        return self._target(self._points(points), target)[self._cell_rank] * self._unit

    def _target(self, x, target, own_points=False) -> np.ndarray:
        """Target sizes in the internal cell order, for internal coordinates ``x``
        (``own_points``: ``x`` are the model's own points, whose cell measures the
        model holds)."""
        t = self.topology
        if not isinstance(target, str):  # a size in the caller's units
            target = np.asarray(target, dtype=float) / self._unit
            if target.ndim == 1 and len(target) == self.model.n_cells:
                target = target[self.cell_order]
        measures = None
        m = self.model
        if own_points and isinstance(target, str) and m.cell_measures is not None:
            # the same frame: shift, scale = frame(points); the model's in its internal order
            measures = m.cell_measures
            if self.cell_order is not m.cell_order:
                by_cell = np.empty_like(measures)
                by_cell[m.cell_order] = measures
                measures = by_cell[self.cell_order]
        return np.ascontiguousarray(target_sizes(x, t.conn, t.ctype, self.model.dim, target, measures))

    def _evaluate(self, x, th, v, eps=0.0):
        t = self.topology
        return evaluate(x, t.conn, t.ctype, self.model.dim, th, v, eps, fam=self.family)

    def _report(self, x, th, v, th_scalar, cp=None):
        """Quality report of internal coordinates ``x`` (``theta`` and ``v`` in the internal
        cell order; ``cp``: their cell parameters, if built), and its per-cell values in
        the caller's cell order (the kernel puts each cell's values there, without a
        gather of each array)."""
        m, t = self.model, self.topology
        if cp is None:
            cp = cell_params(th, v, None, ctype=t.ctype)
        vals = evaluate(x, t.conn, t.ctype, m.dim, th, v, fam=self.family, cp=cp, dest=self.cell_order)
        user = vals
        if self._unit != 1.0:  # determinants in the caller's units
            user = user._replace(det_min=user.det_min * self._unit, det_sum=user.det_sum * self._unit)
        if self._n_quadrature is None:  # one type per block
            self._n_quadrature = sum((b.stop - b.start) * int(TABLES.n_q[m.ctype[b.start]]) for b in m.blocks
                                     if b.stop > b.start)
        return QualityReport.from_values(user, m.ctype, th_scalar, self.class_counts(), self._n_quadrature), vals

    def quality(self, points=None, *, theta=DEFAULTS.theta, target=DEFAULTS.target) -> QualityReport:
        """Quality report of ``points`` (default: the model's own points)."""
        x = self._points(points)
        th, th_scalar = self._theta(theta)
        return self._report(x, th, self._target(x, target), th_scalar)[0]

    def inverted_error(self, report: QualityReport) -> InvertedCellsError:
        bad = np.flatnonzero(report.cell_inverted)
        where = tuple(self.model.describe_cell(int(c)) for c in bad[:10])
        where_file = f"{self.name}: " if self.name else ""
        return InvertedCellsError(
            f"{where_file}{bad.size} cell(s) are inverted or degenerate (det S <= 0 at "
            f"{report.n_inverted_points} quadrature point(s)); first: " + "; ".join(where),
            cells=bad, where=where,
        )

    def describe_inverted(self, report: QualityReport, points=None, limit: int = 10) -> tuple:
        """Readable descriptions of the first ``limit`` inverted cells of ``report``."""
        m = self.model
        x = m.points if points is None else np.asarray(points)[:, : m.dim]
        out = []
        for c in np.flatnonzero(report.cell_inverted)[:limit]:
            verts = m.conn[c][m.conn[c] >= 0]
            centre = ", ".join(f"{v:.6g}" for v in x[verts].mean(axis=0))
            out.append(f"{m.describe_cell(int(c))} at ({centre})")
        return tuple(out)

    def smooth(self, points=None, *, callback: Callable[[IterationRecord], object] | None = None,
               snapshot: Callable[[int, np.ndarray], object] | None = None, options: Options | None = None,
               **kwargs) -> SmoothResult:
        """Smooth ``points`` (default: the model's points) and return a :class:`SmoothResult`.

        The options (:class:`~localsmooth.Options`) default to the smoother's own; the
        set-up options cannot change here. ``untangle``: ``'auto'`` untangles inverted
        input first (docs/design.md section 4), ``'always'`` starts in the untangle phase
        in any case, ``'never'`` refuses inverted input with :class:`InvertedCellsError`.
        ``max_iterations`` bounds the smooth phase, ``max_untangle_iterations`` the
        untangle phase.

        The input array is never modified. ``callback(record)`` is called after every
        iteration; returning ``False`` stops the run. ``snapshot(iteration, points)``
        receives the coordinates (caller's numbering and layout) after every iteration,
        for time series of the convergence.
        """
        if self.comm is not None:
            from .distributed import smooth_distributed

            return smooth_distributed(self, points, callback, snapshot, options, kwargs)
        t_start = time.perf_counter()
        opts = self._run_options(options, kwargs)
        st = self._start(points, opts)
        x, th, th_scalar, v, before, cp, history = st.x, st.theta, st.theta_scalar, st.v, st.before, st.cp, st.history
        phase, eps, v_mean, unit = st.phase, st.eps, st.v_mean, self._unit
        n_levels = self._levels(opts.levels)
        max_iterations, max_untangle = opts.max_iterations, opts.max_untangle_iterations
        reason, converged = "max_iterations", False
        if self.colour_nodes.size == 0:
            reason, converged, max_iterations, max_untangle = "no_free_nodes", before.n_inverted_points == 0, 0, 0
        t_loop = time.perf_counter()
        hierarchy_before = self._hierarchy_seconds
        with thread_limit(opts.threads):
            # the stopping rule's energy test, which the probe's horizon is measured against
            e_tol = float(opts.energy_tol) if opts.criterion != "qmin" and opts.tol != 0 else 0.0
            schedule = LevelSchedule(self.hierarchy, n_levels, self._fine_cost, opts.cycle,
                                     before.n_inverted_points, e_tol) if n_levels > 1 else None
            # each run starts from the nodes' initial places on the geometry
            con = self.constraints._replace(loc=self._initial_loc.copy())
            # the fine sweep's chunks share out blocks that are independent: any count gives
            # the same result, so it follows the thread count
            sweep_chunks = max(8, 4 * numba.get_num_threads())
            it = Iterations(self.plan, x, cp, con, schedule, sweep_chunks, opts.safety)

            stop_asked = None if callback is None else (lambda rec: callback(rec) is False)
            snap = None if snapshot is None else (lambda k: snapshot(k, self._caller_points(x, points)))
            reason, converged, n_untangle = run_phases(
                it, x, history, opts, phase, eps, v_mean, before.n_inverted_points, before.det_min, unit,
                max_iterations, max_untangle, reason, converged, schedule, stop_asked, snap)
        t_end = time.perf_counter()
        hierarchy = self._hierarchy_seconds - hierarchy_before
        timings = {"setup": self.setup_seconds, "before": t_loop - t_start,
                   "iterations": t_end - t_loop - hierarchy, "hierarchy": hierarchy}
        return self._result(x, points, th, v, th_scalar, before, history, converged, reason, n_untangle, timings,
                            t_end, tuple(it.timings), cp)

    def _start(self, points, opts) -> "_Start":
        """What a run needs before its first iteration: the internal coordinates, theta
        and the target sizes per cell, the report before, the phase it starts in, its
        penalty, the cell parameters and the input record."""
        m = self.model
        x = self._points(points)
        th, th_scalar = self._theta(opts.theta)
        v = self._target(x, opts.target, own_points=points is None)
        v_mean = float(v.mean())
        es = v / v_mean  # the penalty of each cell relative to its own target size
        cp = cell_params(th, v, None, es, ctype=self.topology.ctype)
        before, vals = self._report(x, th, v, th_scalar, cp)  # vals: per cell, the caller's order
        if before.n_inverted_points and opts.untangle == "never":
            raise self.inverted_error(before)
        phase = "untangle" if (opts.untangle == "always" or before.n_inverted_points) else "smooth"
        eps = 0.0
        e0 = before.energy
        if phase == "untangle":
            eps = penalty(float(np.min(vals.det_min / es[self._cell_rank], initial=np.inf)), v_mean)
            if eps:
                mon0 = np.empty((monitor_chunks(self.topology.conn.shape[0]), 5))
                monitor_cells(x, self.topology.conn, self.topology.ctype, TABLES, m.dim, cp, eps, mon0, self.family)
                e0 = float(mon0[:, 4].sum())
        history = [IterationRecord(0, before.q_theta_min, before.q0_min, before.det_min,
                                   before.n_inverted_points, e0, 0, 0.0, phase, eps * self._unit)]
        return _Start(x, th, th_scalar, v, before, phase, v_mean, cp, eps, history)

    def _run_options(self, options, kwargs) -> Options:
        """The options of one call: ``options`` (default: the smoother's) with ``kwargs``
        replaced; the set-up options must stay those the smoother was built with."""
        opts = Options.from_kwargs(self.options if options is None else options, **kwargs)
        changed = [f for f in SETUP if getattr(opts, f) != getattr(self.options, f)]
        if changed:
            raise ValueError(f"{', '.join(changed)}: set-up option(s) of the Smoother; "
                             "build a new Smoother to change them")
        return opts

    def _caller_points(self, x, points):
        """Internal coordinates ``x`` in the caller's numbering and layout."""
        m = self.model
        if points is None:  # the mesh's own layout: a planar mesh's z kept
            out = np.empty((m.n_points, m.point_shape[1] if m.dim == 2 and m.point_shape[1] == 3 else m.dim))
            if out.shape[1] > m.dim:
                out[:, m.dim:] = m.z[:, None]
        else:
            out = np.array(np.asarray(points, dtype=np.float64), dtype=np.float64, copy=True)
        return unframed_points(x, self._node_rank, self._shift, self._scale, out)

    def _result(self, x, points, th, v, th_scalar, before, history, converged, reason, n_untangle, timings, t_end,
                iteration_timings=(), cp=None):
        m = self.model
        after = self._report(x, th, v, th_scalar, cp)[0]
        out_points = self._caller_points(x, points)
        mesh = None
        if m.source is not None and points is None:
            mesh = result_mesh(m, out_points, after, share=self._result_shares_input)
            keep_input_cell_data(mesh, m.source)  # the input's own 'quality' & co. stay
        start_points = m.points if points is None else np.asarray(points)
        inverted = self.describe_inverted(after, out_points) if after.n_inverted_points else ()
        timings["after"] = time.perf_counter() - t_end
        return SmoothResult(out_points, tuple(history), converged, reason, before, after, mesh, m,
                            start_points, n_untangle, inverted, timings, iteration_timings)

    def _unconstrained(self) -> np.ndarray:
        """Mask of the moving nodes that are free (not sliding on a constraint)."""
        mask = np.zeros(self.model.n_points, bool)
        nodes = self.colour_nodes
        mask[nodes[self.constraints.kind[nodes] == UNCONSTRAINED]] = True
        return mask

    def _fine_cost(self) -> float:
        """Work of one fine sweep for the level schedule: the quadrature points over the
        patches of the nodes it moves."""
        if self._fine_cost_value is None:
            t = self.topology
            pts = patch_points(t.ctype, t.node_ptr, t.node_cell, t.node_corner)
            self._fine_cost_value = float(pts[self.colour_nodes].sum())
        return self._fine_cost_value

    def hierarchy(self):
        """The coarse levels of the multilevel cycle (:mod:`localsmooth.solve.multilevel`),
        built on first use and kept: they depend on the connectivity only. Nodes that
        slide or are fixed take no part in coarse moves."""
        if self._hierarchy is None:
            t0 = time.perf_counter()
            if self._before_hierarchy is not None:  # e.g. the command line's wait for its kernels
                self._before_hierarchy()
            self._hierarchy = build_hierarchy(self.topology, self._unconstrained())
            self._hierarchy_seconds += time.perf_counter() - t0
        return self._hierarchy

    def _levels(self, levels) -> int:
        """Largest number of levels of a cycle for the ``levels`` option (the hierarchy
        itself is built when a cycle first needs it)."""
        if isinstance(levels, str):  # 'auto' (Options checks the value)
            return MAX_LEVELS if self.colour_nodes.size >= AUTO_LEVELS_MIN_NODES else 1
        return int(levels)


def run_phases(it, x, history, opts, phase, eps, v_mean, n_inverted, det_min, unit, max_iterations, max_untangle,
               reason, converged, schedule, stop_asked=None, snapshot=None, catch_interrupts=True):
    """The iterations of a run after its input record ``history[0]``: the untangle phase
    (if ``phase`` is 'untangle'), then the smooth phase until a stopping rule holds.
    ``it`` makes the records (:class:`~localsmooth.solve.iteration.Iterations`, or a
    distributed run's :class:`~localsmooth.solve.distributed.DistributedIterations`,
    whose records every process makes alike); ``x`` its coordinates, updated in place.
    ``stop_asked(record)`` true stops the run (the callback), ``snapshot(k)`` is called
    after each record. An interrupt (Ctrl-C) ends the run with the last record's state
    (``reason='interrupted'``) if ``catch_interrupts``, else it propagates (a distributed
    run: its processes could not agree on the state to return). Returns ``(reason,
    converged, untangle iterations)``."""
    n_untangle = 0
    # the state of the last record: an interrupt can come in the midst of an iteration
    x_rec = x.copy()

    def record(k, eps, phase):
        rec = it.step(k, eps, phase, history[-1])
        if unit != 1.0:  # determinants and the penalty in the caller's units
            rec = replace(rec, det_min=rec.det_min * unit, eps=rec.eps * unit)
        history.append(rec)
        x_rec[:] = x
        if snapshot is not None:
            snapshot(k)
        return rec

    best = BestIterate(x, n_inverted, det_min) if phase == "untangle" else None
    in_untangle = False
    try:
        k = 0
        if phase == "untangle" and max_untangle > 0:
            in_untangle = True
            met = False
            for k in range(1, max_untangle + 1):
                rec = record(k, eps, "untangle")
                n_untangle = k
                best.update(x, rec.n_inverted, rec.det_min)
                if stop_asked is not None and stop_asked(rec):
                    reason = "callback"
                    break
                dv_min = it.min_relative_det  # min over cells of det S / v
                if rec.n_inverted == 0 and dv_min > opts.untangle_margin:
                    met = True
                    break
                if best.stalled:
                    break
                eps = penalty(dv_min * v_mean, v_mean)  # min det S / es, es = v / v_mean
            if not met:
                x[:] = best.x
                x_rec[:] = x
            in_untangle = False
        if phase == "untangle" and best.n_inverted > 0 and reason == "max_iterations":
            reason = "tangled"
        if reason == "max_iterations":
            # barrier form from here on: no iteration can fold the mesh again
            for k in range(k + 1, k + max_iterations + 1):
                rec = record(k, 0.0, "smooth")
                if stop_asked is not None and stop_asked(rec):
                    reason = "callback"
                    break
                stop = converged_rule(rec, history[-2], opts.criterion, opts.tol, opts.energy_tol)
                if stop and schedule is not None and not schedule.confirmed(rec.levels):
                    continue  # the next cycle visits every level; it must converge too
                if stop:
                    reason, converged = stop, True
                    break
    except (KeyboardInterrupt, SystemError) as exc:
        # Ctrl-C inside a compiled function can reach here as the dispatcher's
        # SystemError, caused by the KeyboardInterrupt
        if not isinstance(exc, KeyboardInterrupt) and not isinstance(exc.__cause__, KeyboardInterrupt):
            raise
        if not catch_interrupts:
            raise
        reason = "interrupted"
        x[:] = best.x if in_untangle else x_rec
    return reason, converged, n_untangle


def smooth(mesh_or_points, cells=None, **options) -> SmoothResult:
    """Smooth a mesh in one call.

    ``mesh_or_points`` is a :class:`meshio.Mesh` (the result then carries a new
    ``mesh`` with the smoothed points and ``quality``, ``quality_shape`` and
    ``det_min`` cell data) or an array of points with ``cells``. ``options`` are the
    data arguments of :class:`Smoother` (``fixed``, ``regions``, ``geometry``, ...)
    and any :class:`~localsmooth.Options` by name (``theta``, ``target``,
    ``max_iterations``, ``boundary``, ...), and ``callback`` / ``snapshot`` as in
    :meth:`Smoother.smooth`.
    """
    run = {k: options.pop(k) for k in ("callback", "snapshot") if k in options}
    return Smoother(mesh_or_points, cells, **options).smooth(**run)


def smooth_points(points, cells, **options) -> np.ndarray:
    """Arrays in, arrays out: the smoothed coordinates (same shape as ``points``).

    ``cells``: one integer array (the cell type follows from its width and the
    dimension), a dict ``{meshio type: array}`` or a list of ``(type, array)``
    blocks. ``fixed``: node indices or a boolean mask held in place; the boundary is
    detected and held as well unless ``detect_boundary=False``. Other options as in
    :func:`smooth`. For repeated calls on one connectivity build a
    :class:`Smoother` once and call its :meth:`Smoother.smooth`.
    """
    return smooth(points, cells, **options).points


def quality(mesh_or_points, cells=None, *, theta=DEFAULTS.theta, target=DEFAULTS.target,
            hex_rule=DEFAULTS.hex_rule) -> QualityReport:
    """Quality report of a mesh (see :class:`~localsmooth.metric.quality.QualityReport`),
    evaluated directly on the mesh: no ordering, colouring or boundary classes are built."""
    if isinstance(mesh_or_points, MeshModel):
        model = mesh_or_points
    elif cells is None and hasattr(mesh_or_points, "cells") and hasattr(mesh_or_points, "points"):
        model = from_meshio(mesh_or_points, hex_rule=hex_rule)
    else:
        if cells is None:
            raise TypeError("cells are required when points are given as an array")
        model = build_model(mesh_or_points, cells, hex_rule=hex_rule)
    x = np.ascontiguousarray(model.points, dtype=np.float64)
    th, th_scalar = theta_per_cell(theta, model.n_cells)
    v = target_sizes(x, model.conn, model.ctype, model.dim, target)
    vals = evaluate(x, model.conn, model.ctype, model.dim, th, v)
    return QualityReport.from_values(vals, model.ctype, th_scalar)
