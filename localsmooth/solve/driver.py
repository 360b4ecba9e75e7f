"""The smoothing driver: topology and colouring once, then sweeps under a monitor.

:class:`Smoother` builds everything that depends only on the connectivity (CSR
adjacency, boundary, colouring, buffers) once; :meth:`Smoother.smooth` can then be
called many times on new point positions. :func:`smooth` is the one-call form.

Stopping rules, checked after every sweep by the global monitor:

* ``criterion='qmin'``: the paper's rule, ``|Q_min(k) - Q_min(k-1)| < tol``;
* ``criterion='energy'``: ``I_h(k-1) - I_h(k) < energy_tol * I_h(k)``;
* ``criterion='both'`` (default): both of the above hold;
* a sweep in which no node moved (a fixed point) always stops;
* ``max_sweeps`` stops without convergence (reported, not an error).

``tol=0`` disables the convergence tests: exactly ``max_sweeps`` sweeps run.

Untangling (paper section 5, DESIGN.md section 4). A mesh with any non-positive
``det S`` first goes through an *untangle* phase on the penalised functional, in
which ``det S`` is replaced by ``chi_eps(det S) = (d + sqrt(d^2 + eps^2)) / 2``
wherever it divides. The schedule, recomputed before every sweep from the cells' ``det S``:

    eps = max(EPS_FLOOR * v_mean, EPS_NEGATIVE * max(0, -min_c (min det S)_c / s_c))

and cell ``c`` uses ``s_c * eps`` with ``s_c = v_c / v_mean`` (its target size relative
to the mean; 1 for a global target), so ``eps`` follows the most negative determinant
(relative to the cell's own size) down and ends at a small fraction of every cell's
target size. A single global ``eps`` would be far larger than the cells of a thin
boundary layer under ``target='initial'``, and the penalised size term would then
reward folding them. As soon as no point is inverted and every cell has
``det S > untangle_margin * v`` (its own target size), the driver switches to the
barrier form (the *smooth* phase), which can never fold the mesh again. The
untangle phase stops unsuccessfully after ``max_untangle_sweeps`` sweeps or when
neither the fewest inverted points nor the largest min ``det S`` seen so far has
improved for ``UNTANGLE_PATIENCE`` sweeps; the best iterate (fewest inverted
points, then largest min ``det S``) is returned (never one with more inverted
points than the input) with ``reason='tangled'``.

Multilevel cycles (:mod:`localsmooth.solve.multilevel`, DESIGN.md section 7). With
``levels`` above 1 (or ``'auto'``) a record may follow a *cycle*: sweeps over coarse
levels, coarsest first, each moving whole smooth bumps of nodes with the node
kernel's exact step, then :data:`CYCLE_FINE_SWEEPS` fine sweeps (one where no coarse
level is visited). In the smooth phase the cycle is then *extrapolated*: with ``D`` the
displacement of the free nodes over the cycle (sliding nodes keep their place on their
constraint), the record ends at ``x + s D`` for the factor ``s`` among ``1`` and the
minimiser of the parabola through ``I_h`` at ``s = -1, 0, 1`` (at most
:data:`MAX_EXTRAPOLATION`; ``1/2`` where ``s = 1`` is refused) with the lowest ``I_h``,
provided every quadrature point's ``det S`` stays positive there, ``Q_min`` stays at
least the lower of its values before and after the cycle, and ``I_h`` decreases;
otherwise at ``x`` (:func:`extrapolate`). A cycle moves smooth distortions by a steady fraction of
what is left, so its own displacement is a good direction to go further along: on the
smooth bulge it cut the cycles to ``Q_min`` within 1 % from 6 to 3 (10^6 triangles) and
from 4 to 2 (quads), for two evaluations of ``I_h`` per cycle. Which coarse levels a
cycle visits is
decided by :class:`LevelSchedule`: none while the fine sweeps make good progress,
those that pay once they stall, all of them in the untangle phase. ``'auto'`` allows
every level on meshes with at least ``AUTO_LEVELS_MIN_NODES`` moving nodes; the
hierarchy is built the first time a cycle needs it and kept by the
:class:`Smoother`.
"""

from __future__ import annotations

import csv
import math
import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable, Sequence

import numba
import numpy as np

from ..errors import InvalidMeshError, InvertedCellsError
from ..mesh import MeshModel, build_model, from_meshio
from ..metric.cells import TABLES
from ..quality import QualityReport, cell_weights, evaluate
from ..topology.adjacency import max_patch_points, node_adjacency, patch_points
from ..topology.boundary import boundary_facets, facet_nodes
from ..geometry import SHAPES
from ..topology.colouring import block_colouring
from ..topology.constraints import CLASS_NAMES, build_constraints, constraints_from_entities
from ..topology.ordering import locality_orders
from . import kernels
from .multilevel import build_hierarchy, coarse_scratch, coarse_sweep
from .sliding import CALLABLE, FREE, callable_sweep
from .sweep import sweep

CRITERIA = ("both", "qmin", "energy")
CYCLES = ("adaptive", "full")
TARGETS = ("mean", "initial")
UNTANGLE = ("auto", "always", "never")
BOUNDARY = ("fixed", "slide")


def default_block_size(n_moving: int, dim: int) -> int:
    """``min(cap, max(16, n_moving // 64))`` with ``cap`` 16384 in 2D and 1024 in 3D:
    the sizes measured fastest on large meshes (bench/results/README.md), smaller
    on small meshes so that every colour still has blocks to share among threads.
    It depends on the mesh only, never on the number of threads."""
    cap = 16384 if dim == 2 else 1024
    return min(cap, max(16, n_moving // 64))
MOVING = ("interior", "curve", "surface", "ridge", "analytic")
EPS_FLOOR = 1e-3
EPS_NEGATIVE = 1.0
UNTANGLE_PATIENCE = 25
MONITOR_CHUNKS = 64  # fixed, so that the monitor's sums do not depend on the thread count
MAX_LEVELS = 30
AUTO_LEVELS_MIN_NODES = 64  # levels="auto" below this many moving nodes: single-level sweeps
PROBE_RATIO = 0.9
#: coarse levels are not probed while the fine sweeps' geometric decay predicts fewer than
#: this many sweeps to the energy test: a probe (the hierarchy's set-up and a cycle over
#: every level) costs 15 to 55 fine sweeps on the benchmark's meshes and about 80 on a
#: twisted hexahedral block, so it cannot pay there (LevelSchedule.sweeps_left)
PROBE_HORIZON = 30.0
UNTANGLE_HALVING = 0.5
PAYOFF = 0.5
#: fine sweeps after the coarse levels of a multilevel cycle: the fine sweep is cheap
#: next to a coarse level (about a tenth at 10^6 triangles) and the error left near fixed
#: boundaries, where the coarse weights taper, is what the last cycles remove (10^5 smooth
#: triangles: Q_min within 1 % after 6 cycles with one fine sweep, 4 with three)
CYCLE_FINE_SWEEPS = 3
#: extrapolate each multilevel cycle of the smooth phase (module docstring), and the
#: largest factor tried
CYCLE_EXTRAPOLATION = True
MAX_EXTRAPOLATION = 4.0
MAX_WAIT = 16  # fixed, so that the monitor's sums do not depend on the thread count


class LevelSchedule:
    """Which coarse levels a multilevel cycle visits (coarsest first, then the fine
    sweeps).

    ``cycle='full'`` visits every level in every cycle. ``cycle='adaptive'`` decides
    from what each level paid: a level's *rate* is the decrease of ``I_h`` it
    achieved per unit of work (twice its support's quadrature points, the cost of
    its two passes), compared with the rate of the fine sweep in the same cycle
    (per point of the moving nodes' patches). Coarse levels are *probed* only once
    the fine sweeps stall, i.e. a fine sweep gains more than :data:`PROBE_RATIO` of
    what the previous one gained (a smooth, mesh-wide distortion: the ratio is
    about 1; local distortion: the ratio stays well below until convergence) and
    the gains, decaying at that ratio, would take at least :data:`PROBE_HORIZON` more
    sweeps to meet the energy test (:meth:`sweeps_left`); the hierarchy is built at the
    first probe. Once coarse levels have been used,
    convergence (the stopping rule) reached after a cycle that left levels out is
    only accepted when a following cycle over every level meets it as well. A level stays in the cycle while its
    rate is at least :data:`PAYOFF` times the fine rate; after a visit that did not
    pay it waits 1, 2, 4, ... cycles (up to :data:`MAX_WAIT`) before the next probe.
    All quantities are sums in a fixed order, so the schedule, like the sweeps,
    does not depend on the number of threads. In the untangle phase the first sweeps
    are fine sweeps; once a sweep leaves more than :data:`UNTANGLE_HALVING` of the
    previous sweep's inverted points (the folds are not local), every level is visited
    in every remaining untangle cycle: the penalised functional changes with ``eps``
    from sweep to sweep, so rates are not comparable there, and coarse moves are what
    spreads a folded mesh out (the collapsed annulus of the paper's section 6.3
    unfolds in 2 to 4 cycles at every size against 21 to 314 single-level sweeps).
    The first sweep of the smooth phase after untangling is not rated: its change of
    the monitored energy spans the switch from the penalised to the barrier functional,
    and counting it made the stall test probe the coarse levels at once.
    """

    def __init__(self, build, max_levels: int, fine_cost, cycle: str = "adaptive",
                 n_inverted: int = 0, energy_tol: float = 0.0):
        self._build = build
        self._energy_tol = energy_tol  # of the stopping rule; 0: no energy test (no horizon)
        self._energy = None  # I_h of the last rated record
        self.max_levels = max_levels
        self.cycle = cycle
        self.hier = None
        self.n = 0
        self._fine_cost = fine_cost  # called when a coarse level is first rated (the Smoother caches it)
        self.fine_gains: list = []
        self._full_next = False
        self._untangle_slow = False
        self._inverted = n_inverted  # of the input, then of the last untangle sweep
        self._phase = "smooth"  # of the previous record

    @property
    def fine_cost(self) -> float:
        """Work of one fine sweep (quadrature points over the moving nodes' patches)."""
        return max(1.0, float(self._fine_cost()))

    def _ensure(self):
        if self.hier is None:
            self.hier = self._build()
            self.n = min(self.max_levels, self.hier.n_levels) - 1
            self.costs = [2.0 * max(1.0, float(lev.dof_points.sum())) for lev in self.hier.levels[: self.n]]
            self.active = [False] * self.n
            self.next_probe = [0] * self.n
            self.wait = [1] * self.n
        return self.n

    def confirmed(self, visited_levels: int) -> bool:
        """Whether convergence seen after a cycle of ``visited_levels`` levels stands;
        if not (coarse levels were left out), the next cycle visits every level."""
        if self.hier is None or visited_levels >= self.n + 1:
            return True  # no coarse level was ever needed, or all were visited
        self._full_next = True
        return False

    def levels_for(self, k: int, phase: str) -> tuple:
        if phase != "smooth" and self.cycle != "full" and not self._untangle_slow:
            return ()
        if phase != "smooth" or self.cycle == "full" or self._full_next:
            self._full_next = False
            return tuple(range(self._ensure() - 1, -1, -1))
        g = self.fine_gains
        slow = len(g) >= 2 and g[-1] > PROBE_RATIO * g[-2] and self.sweeps_left() >= PROBE_HORIZON
        if self.hier is None and not slow:
            return ()
        return tuple(i for i in range(self._ensure() - 1, -1, -1)
                     if self.active[i] or (slow and k >= self.next_probe[i]))

    def sweeps_left(self) -> float:
        """Fine sweeps until one gains less than ``energy_tol * I_h`` (the stopping rule's
        energy test), if every sweep gains ``r`` times what the previous one gained, with
        ``r`` the ratio of the last two rated gains: ``log(energy_tol I_h / g) / log(r)``;
        infinite if the gains do not decay, if there is no energy test or no rated energy."""
        g = self.fine_gains
        if len(g) < 2 or self._energy is None or not self._energy_tol > 0.0:
            return math.inf
        stop = self._energy_tol * abs(self._energy)
        r = g[-1] / g[-2] if g[-2] > 0.0 else math.inf
        if not r < 1.0 or not stop > 0.0:
            return math.inf
        if g[-1] <= stop:
            return 0.0
        return math.log(stop / g[-1]) / math.log(r)

    def update(self, k: int, phase: str, visited, gains, fine_gain: float, n_inverted: int = 0,
               n_fine: int = 1, energy: float | None = None) -> None:
        """Rate the record ``k``: ``gains`` of the coarse levels ``visited``, and
        ``fine_gain`` of its ``n_fine`` fine sweeps (compared per sweep); ``energy`` is
        the record's ``I_h`` (for :meth:`sweeps_left`)."""
        self._energy = energy
        switched, self._phase = self._phase != phase, phase
        if phase != "smooth":
            self.fine_gains = []
            # coarse levels join the untangle phase once a sweep fails to halve the folds
            self._untangle_slow = self._untangle_slow or n_inverted > UNTANGLE_HALVING * self._inverted
            self._inverted = n_inverted
            return
        if switched:
            return  # its energy change is not a gain of the barrier functional alone
        self.fine_gains.append(max(0.0, fine_gain) / n_fine)
        if not visited:
            return
        fine_rate = max(0.0, fine_gain) / (n_fine * self.fine_cost)
        for i, g in zip(visited, gains):
            if g > 0.0 and g / self.costs[i] >= PAYOFF * fine_rate:
                self.active[i], self.wait[i] = True, 1
            else:
                self.active[i] = False
                self.next_probe[i] = k + self.wait[i]
                self.wait[i] = min(2 * self.wait[i], MAX_WAIT)


@dataclass(frozen=True)
class SweepRecord:
    """Monitor record after one sweep (sweep 0 is the input mesh)."""

    sweep: int
    q_min: float  # min Q_theta over all quadrature points, eq. (17)
    q0_min: float  # min Q_0
    det_min: float  # min det S
    n_inverted: int  # inverted quadrature points
    energy: float  # I_h, eq. (10); in the untangle phase the penalised functional
    moved: int  # nodes that moved in this sweep
    seconds: float  # wall time of the sweep and its evaluation
    phase: str = "smooth"  # 'untangle' (penalised form) or 'smooth' (barrier form)
    eps: float = 0.0  # the penalty parameter of the sweep (0 in the smooth phase)
    levels: int = 1  # levels of the cycle this record follows (1: a plain fine sweep)
    extrapolation: float = 0.0  # factor s of the cycle's extrapolation x + s D (0: none)


HISTORY_FIELDS = tuple(SweepRecord.__dataclass_fields__)


@dataclass(frozen=True, eq=False)
class SmoothResult:
    """Outcome of a smoothing run."""

    points: np.ndarray  # smoothed coordinates, in the layout of the input points
    history: tuple[SweepRecord, ...]
    converged: bool
    reason: str  # 'qmin', 'energy', 'both', 'stationary', 'max_sweeps', 'callback', 'interrupted',
    #              'no_free_nodes', 'tangled'
    before: QualityReport
    after: QualityReport
    mesh: object = None  # meshio.Mesh with the new points and quality cell data, for meshio input
    model: MeshModel | None = None
    input_points: np.ndarray | None = None  # the coordinates smoothing started from (not a copy)
    untangle_sweeps: int = 0  # sweeps spent in the untangle phase
    inverted: tuple = ()  # descriptions (type, index, block, centroid) of cells still inverted

    @property
    def valid(self) -> bool:
        """True if no quadrature point of the result is inverted."""
        return self.after.n_inverted_points == 0

    @property
    def sweeps(self) -> int:
        return len(self.history) - 1

    def history_arrays(self) -> dict:
        """The history as a dict of NumPy arrays, one per field."""
        return {f: np.array([getattr(r, f) for r in self.history]) for f in HISTORY_FIELDS}

    def write_history(self, path) -> None:
        """Write the history as CSV (one row per sweep, sweep 0 = input)."""
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(HISTORY_FIELDS)
            for r in self.history:
                w.writerow([repr(getattr(r, f)) if isinstance(getattr(r, f), float) else getattr(r, f)
                            for f in HISTORY_FIELDS])


def extrapolation_factor(e_prev: float, e0: float, e1: float, s_max: float = MAX_EXTRAPOLATION) -> float | None:
    """The minimiser of the parabola through ``(-1, e_prev)``, ``(0, e0)``, ``(1, e1)``,
    capped at ``s_max``; ``None`` where the parabola does not open upwards or its
    minimiser is not positive (or a value is not finite)."""
    if not (np.isfinite(e_prev) and np.isfinite(e0) and np.isfinite(e1)):
        return None
    slope = 0.5 * (e1 - e_prev)
    curv = 0.5 * (e1 + e_prev) - e0
    if curv <= 0.0:
        return None
    s = -slope / (2.0 * curv)
    return min(float(s_max), s) if s > 0.0 else None


def extrapolate(energy: Callable[[float], float], e_prev: float, e0: float) -> float:
    """The extrapolation factor ``s`` of a cycle from the energies along ``x + s D``:
    ``e_prev`` at ``s = -1`` (the cycle's start), ``e0`` at ``s = 0`` (its end) and
    ``energy(s)`` (``inf`` for a trial that is refused). Tries ``s = 1``, then the
    parabola's minimiser (:func:`extrapolation_factor`; ``s = 1/2`` if ``s = 1`` was
    refused) and returns the factor of the lowest energy below ``e0``, or 0."""
    best_s, best_e = 0.0, e0
    e1 = energy(1.0)
    if e1 < best_e:
        best_s, best_e = 1.0, e1
    s = extrapolation_factor(e_prev, e0, e1) if np.isfinite(e1) else 0.5
    if s is not None and abs(s - 1.0) > 1e-3:
        es = energy(s)
        if es < best_e:
            best_s = s
    return best_s


@contextmanager
def _threads(n):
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
    detect_boundary
        Find the boundary from the facets used by one cell (default). With
        ``False`` only ``fixed`` (and pass-through cell) nodes are held, for callers
        who know their boundary: then every other node is interior.
    hex_rule
        ``'corner'`` (default: the 8 corner matrices) or ``'bound'`` (the 64
        combinational matrices, whose extremes bound the metric inside a trilinear cell)
        quadrature for hexahedra; the corner rule reaches the same guaranteed interior
        quality on the benchmark's blocks in a tenth of the time or less (README, "Cells
        and quadrature").
    fix_lower_dim
        Hold the nodes of pass-through cells (lines and vertices of a 2D mesh,
        facets of a volume mesh) fixed, so embedded curves and surfaces keep
        their shape (default ``True``).
    boundary
        ``'fixed'`` (default, as in the paper) or ``'slide'``: boundary nodes move
        along the original boundary (curves in 2D; surfaces and ridges in 3D),
        corners stay (see :mod:`localsmooth.topology.constraints`).
    feature_angle
        Angle in degrees above which the boundary turns at a corner (2D) or two
        boundary faces meet at a ridge (3D); default 30.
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
    reorder
        Work internally on nodes sorted along a space-filling curve and cells
        sorted by their first node (default ``True``; see
        :mod:`localsmooth.topology.ordering`). Inputs and results always use the
        caller's numbering.
    block_size
        Nodes per block of the parallel Gauss-Seidel sweep: consecutive movable
        nodes (in the internal, space-filling order) form a block, blocks are
        coloured so that blocks of one colour share no cell, the blocks of a colour
        run in parallel and the nodes of a block one after another. Large blocks
        keep the memory accesses local (measured: 1.5 times faster sweeps on 10^6
        triangles, twice as fast on tetrahedra); ``1`` is the classical node
        colouring. Default: :func:`default_block_size`. Results do not depend on the
        number of threads for any block size.

    Attributes ``boundary``, ``fixed``, ``free`` and ``colour`` (the colour of the
    node's block) are per node in the caller's numbering; ``topology``,
    ``colour_ptr``, ``block_ptr`` and ``colour_nodes`` are the kernels' arrays in the
    internal numbering (``node_order[i]`` is the caller's id of internal node ``i``,
    ``cell_order[c]`` that of internal cell ``c``).
    """

    def __init__(self, mesh_or_points, cells=None, *, fixed=None, detect_boundary: bool = True,
                 hex_rule: str = "corner",
                 fix_lower_dim: bool = True, boundary: str = "fixed", feature_angle: float = 30.0,
                 regions=None, geometry=(), entities=None, reorder: bool = True, block_size: int | None = None,
                 name: str | None = None):
        if isinstance(mesh_or_points, MeshModel):
            model = mesh_or_points
        elif cells is None and hasattr(mesh_or_points, "cells") and hasattr(mesh_or_points, "points"):
            model = from_meshio(mesh_or_points, hex_rule=hex_rule, name=name)
        else:
            if cells is None:
                raise TypeError("cells are required when points are given as an array")
            model = build_model(mesh_or_points, cells, hex_rule=hex_rule, name=name)
        self.model = model
        self.name = name
        n = model.n_points
        if reorder:
            self.node_order, self.cell_order = locality_orders(model.points, model.conn)
        else:
            self.node_order, self.cell_order = np.arange(n), np.arange(model.n_cells)
        self._node_rank = np.empty_like(self.node_order)
        self._node_rank[self.node_order] = np.arange(n)
        self._cell_rank = np.empty_like(self.cell_order)
        self._cell_rank[self.cell_order] = np.arange(model.n_cells)
        src = model.conn[self.cell_order]
        conn = np.where(src >= 0, self._node_rank[np.maximum(src, 0)], -1)
        ctype = np.ascontiguousarray(model.ctype[self.cell_order])
        ptr, ncell, ncorner = node_adjacency(conn, ctype, n)
        self.topology = kernels.Topology(conn, ctype, ptr, ncell, ncorner)
        if boundary not in BOUNDARY:
            raise ValueError(f"boundary must be one of {BOUNDARY}, got {boundary!r}")
        if not 0.0 < feature_angle < 180.0:
            raise ValueError("feature_angle must lie in (0, 180) degrees")
        held = _node_mask(fixed, n, "fixed")[self.node_order]
        if fix_lower_dim:
            held |= model.lower_dim_nodes[self.node_order]
        movable = (np.diff(ptr) > 0) & ~held
        regions = self._regions(regions)
        bf, _, bad = boundary_facets(conn, ctype)
        on_boundary = facet_nodes(n, bf, bad)  # internal numbering
        shapes, shape_nodes, projectors = self._shapes(geometry, on_boundary)
        if entities is not None:
            r = self._node_rank
            self.constraints, cls = constraints_from_entities(
                np.ascontiguousarray(model.points[self.node_order]), model.dim, movable,
                np.asarray(entities["node_dim"])[self.node_order],
                r[np.asarray(entities["segments"], np.int64).reshape(-1, 2)],
                r[np.asarray(entities["triangles"], np.int64).reshape(-1, 3)],
                np.asarray(entities["tri_entity"], np.int64))
        else:
            self.constraints, cls = build_constraints(
                np.ascontiguousarray(model.points[self.node_order]), conn, ctype, model.dim, movable,
                slide=boundary == "slide", feature_angle=feature_angle, regions=regions,
                shapes=shapes, shape_nodes=[m_[self.node_order] for m_ in shape_nodes],
                callable_nodes=[m_[self.node_order] for _, m_ in projectors],
                detect_boundary=detect_boundary, facets_of_boundary=(bf, bad))
        # nodes bound to Python projectors, internal ids (a node's last binding wins)
        kind = self.constraints.kind
        self._projectors = []
        for fn, m_ in projectors:
            ids = np.flatnonzero(m_[self.node_order] & (kind == CALLABLE))
            if ids.size:
                self._projectors.append((fn, ids))
        moving = np.isin(cls, [CLASS_NAMES.index(c) for c in MOVING])
        if block_size is None:
            block_size = default_block_size(int(moving.sum()), model.dim)
        if int(block_size) < 1:
            raise ValueError("block_size must be >= 1")
        self.block_size = int(block_size)
        self.colour_ptr, self.block_ptr, self.colour_nodes, colour = block_colouring(
            conn, TABLES.n_verts[ctype], moving, self.block_size)
        self._max_pts = max_patch_points(conn, ctype, ptr, ncell, ncorner)
        self._weights = cell_weights(ctype)
        self._initial_loc = self.constraints.loc.copy()
        # per node, in the caller's numbering
        self.node_class = np.asarray(CLASS_NAMES, dtype=object)[cls[self._node_rank]]
        counts = np.bincount(cls, minlength=len(CLASS_NAMES))
        self._class_counts = {name: int(counts[k]) for k, name in sorted(enumerate(CLASS_NAMES), key=lambda e: e[1])
                              if counts[k]}
        self.boundary = on_boundary[self._node_rank]
        self.free = moving[self._node_rank]
        self.fixed = ~self.free
        self.colour = colour[self._node_rank]
        self._hierarchy = None
        self._fine_cost_value = None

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
            elif callable(nodes):
                mask = np.asarray(nodes(m.points), dtype=bool)
            else:
                mask = _node_mask(nodes, m.n_points, "geometry")
            if isinstance(shape, SHAPES):
                shapes.append(shape)
                masks.append(mask)
            else:
                projectors.append((shape, mask))
        return shapes, masks, projectors

    def class_counts(self) -> dict:
        """Number of nodes of each constraint class (``CLASS_NAMES``)."""
        return dict(self._class_counts)

    # ------------------------------------------------------------------
    @property
    def n_colours(self) -> int:
        return self.colour_ptr.size - 1

    def _points(self, points) -> np.ndarray:
        """Validated coordinates as a new C array in the internal numbering."""
        m = self.model
        if points is None:
            return np.ascontiguousarray(m.points[self.node_order], dtype=np.float64)
        arr = np.asarray(points, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[0] != m.n_points or arr.shape[1] < m.dim:
            raise InvalidMeshError(f"points must have shape ({m.n_points}, {m.dim}), got {arr.shape}")
        bad = np.flatnonzero(~np.all(np.isfinite(arr[:, : m.dim]), axis=1))
        if bad.size:
            raise InvalidMeshError(f"{bad.size} point(s) have NaN or infinite coordinates, first nodes: {bad[:5].tolist()}")
        return np.ascontiguousarray(arr[self.node_order, : m.dim], dtype=np.float64)

    def _theta(self, theta) -> tuple[np.ndarray, float | None]:
        m = self.model.n_cells
        th = np.asarray(theta, dtype=float)
        if th.ndim == 0:
            arr = np.full(m, float(th))
            scalar = float(th)
        elif th.shape == (m,):
            arr = np.ascontiguousarray(th)
            scalar = None
        else:
            raise InvalidMeshError(f"theta must be a scalar or have one value per cell ({m}), got shape {th.shape}")
        if not np.all((arr >= 0.0) & (arr < 1.0)):
            raise InvalidMeshError("theta must lie in [0, 1)")
        return np.ascontiguousarray(arr[self.cell_order]), scalar

    def target_sizes(self, points, target) -> np.ndarray:
        """Per-cell target size ``v`` (caller's cell order) for ``target`` = 'mean',
        'initial', a number or an array, on ``points`` (caller's numbering)."""
        return self._target(self._points(points), target)[self._cell_rank]

    def _target(self, x, target) -> np.ndarray:
        """Target sizes in the internal cell order, for internal coordinates ``x``."""
        m = self.model
        conn, ctype = self.topology.conn, self.topology.ctype
        if isinstance(target, str):
            if target not in TARGETS:
                raise ValueError(f"target must be one of {TARGETS}, a positive number or an array, got {target!r}")
            vals = evaluate(x, conn, ctype, m.dim, np.zeros(m.n_cells), np.ones(m.n_cells))
            mean = float(vals.det_sum.sum() / self._weights.sum())
            if not mean > 0:
                raise InvalidMeshError("the mean cell size of the mesh is not positive")
            if target == "mean":
                return np.full(m.n_cells, mean)
            v = vals.det_sum / self._weights
            return np.where(v > 0, v, mean)
        arr = np.asarray(target, dtype=float)
        v = np.full(m.n_cells, float(arr)) if arr.ndim == 0 else np.ascontiguousarray(arr)
        if v.shape != (m.n_cells,):
            raise InvalidMeshError(f"target sizes must be a scalar or one per cell ({m.n_cells}), got shape {arr.shape}")
        if not np.all(np.isfinite(v) & (v > 0)):
            raise InvalidMeshError("target sizes must be positive and finite")
        return np.ascontiguousarray(v[self.cell_order])

    def _evaluate(self, x, th, v, eps=0.0):
        t = self.topology
        return evaluate(x, t.conn, t.ctype, self.model.dim, th, v, eps)

    def _report(self, vals, th_scalar) -> QualityReport:
        """Quality report with per-cell arrays in the caller's cell order."""
        user = type(vals)(*(a[self._cell_rank] for a in vals))
        return QualityReport.from_values(user, self.model.ctype, th_scalar, self.class_counts())

    def quality(self, points=None, *, theta=0.5, target="mean") -> QualityReport:
        """Quality report of ``points`` (default: the model's own points)."""
        x = self._points(points)
        th, th_scalar = self._theta(theta)
        return self._report(self._evaluate(x, th, self._target(x, target)), th_scalar)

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

    def smooth(
        self,
        points=None,
        *,
        theta=0.5,
        target="mean",
        max_sweeps: int = 100,
        tol: float = 1e-4,
        energy_tol: float = 1e-6,
        criterion: str = "both",
        threads: int | None = None,
        callback: Callable[[SweepRecord], object] | None = None,
        snapshot: Callable[[int, np.ndarray], object] | None = None,
        untangle: str = "auto",
        max_untangle_sweeps: int = 200,
        untangle_margin: float = 1e-3,
        safety: float = 0.9,
        levels="auto",
        cycle: str = "adaptive",
    ) -> SmoothResult:
        """Smooth ``points`` (default: the model's points) and return a :class:`SmoothResult`.

        ``untangle``: ``'auto'`` untangles inverted input first (see the module
        docstring), ``'always'`` starts in the untangle phase in any case, ``'never'``
        refuses inverted input with :class:`InvertedCellsError`. ``max_sweeps``
        bounds the smooth phase, ``max_untangle_sweeps`` the untangle phase.

        The input array is never modified. ``callback(record)`` is called after every
        sweep; returning ``False`` stops the run. ``snapshot(sweep, points)`` receives
        the coordinates (caller's numbering and layout) after every sweep, for time
        series of the convergence.
        """
        if criterion not in CRITERIA:
            raise ValueError(f"criterion must be one of {CRITERIA}, got {criterion!r}")
        if untangle not in UNTANGLE:
            raise ValueError(f"untangle must be one of {UNTANGLE}, got {untangle!r}")
        if int(max_sweeps) < 0 or int(max_untangle_sweeps) < 0:
            raise ValueError("max_sweeps and max_untangle_sweeps must be >= 0")
        if tol < 0 or energy_tol < 0 or untangle_margin < 0:
            raise ValueError("tolerances must be >= 0")
        if not 0 < safety < 1:
            raise ValueError("safety must lie in (0, 1)")
        m = self.model
        x = self._points(points)
        n_levels = self._levels(levels)
        if cycle not in CYCLES:
            raise ValueError(f"cycle must be one of {CYCLES}, got {cycle!r}")
        th, th_scalar = self._theta(theta)
        v = self._target(x, target)
        vals = self._evaluate(x, th, v)
        before = self._report(vals, th_scalar)
        if before.n_inverted_points and untangle == "never":
            raise self.inverted_error(before)
        phase = "untangle" if (untangle == "always" or before.n_inverted_points) else "smooth"
        v_mean = float(v.mean())
        es = v / v_mean  # the penalty of each cell relative to its own target size
        cp = kernels.cell_params(th, v, TABLES.sigma[self.topology.ctype], es, ctype=self.topology.ctype)
        eps = self._eps(float(np.min(vals.det_min / es, initial=np.inf)), v_mean) if phase == "untangle" else 0.0
        if eps:
            mon0 = np.empty((MONITOR_CHUNKS, 5))
            kernels.monitor_cells(x, self.topology.conn, self.topology.ctype, TABLES, m.dim, cp, eps, mon0)
            e0 = float(mon0[:, 4].sum())
        else:
            e0 = before.energy
        history = [SweepRecord(0, before.q_theta_min, before.q0_min, before.det_min,
                               before.n_inverted_points, e0, 0, 0.0, phase, eps)]
        # each run starts from the nodes' initial places on the geometry
        con = self.constraints._replace(loc=self._initial_loc.copy())
        reason, converged = "max_sweeps", False
        n_untangle = 0
        if self.colour_nodes.size == 0:
            reason, converged, max_sweeps, max_untangle_sweeps = "no_free_nodes", before.n_inverted_points == 0, 0, 0
        with _threads(threads):
            n_chunks = max(8, 4 * numba.get_num_threads())
            scratch = kernels.term_buffers(self._max_pts, n_chunks)
            moved = np.zeros(n_chunks, np.int64)

            monitor = np.empty((MONITOR_CHUNKS, 6))  # with min det S / v, for the untangle phase
            ml = n_levels > 1
            coarse = None  # the coarse sweeps' scratch, made when a cycle first visits a coarse level
            x_start = trial = free_moving = None  # the extrapolation's arrays, made at its first cycle
            spare = np.empty_like(monitor)
            # the stopping rule's energy test, which the probe's horizon is measured against
            e_tol = float(energy_tol) if criterion != "qmin" and tol != 0 else 0.0
            schedule = LevelSchedule(self.hierarchy, n_levels, self._fine_cost, cycle,
                                     before.n_inverted_points, e_tol) if ml else None

            def one_sweep(k, eps, phase):
                nonlocal coarse, x_start, trial, free_moving
                t0 = time.perf_counter()
                prm = kernels.SweepParams(float(safety), 1e-4, 30, float(eps))
                n_moved = 0
                visited = schedule.levels_for(k, phase) if schedule is not None else ()
                # the cycle's start must be a record of the barrier functional
                extrap = CYCLE_EXTRAPOLATION and bool(visited) and phase == history[-1].phase == "smooth"
                if extrap:
                    if x_start is None:
                        x_start, trial = np.empty_like(x), np.empty_like(x)
                        free_moving = self._free_moving()
                    x_start[:] = x
                gains = []
                if visited and coarse is None:
                    rows = max(int(lev.dof_points.max(initial=1)) for lev in schedule.hier.levels)
                    coarse = coarse_scratch(n_chunks, m.n_points, rows)
                for li in visited:
                    g, n_l = coarse_sweep(x, self.topology, TABLES, m.dim, schedule.hier.levels[li], cp, prm, *coarse)
                    gains.append(g)
                    n_moved += n_l
                n_fine = CYCLE_FINE_SWEEPS if visited else 1
                for _ in range(n_fine):
                    sweep(x, self.topology, TABLES, m.dim, self.colour_ptr, self.block_ptr, self.colour_nodes,
                          cp, prm, con, scratch, moved)
                    for fn, ids in self._projectors:
                        moved[0] += callable_sweep(x, ids, fn, self.topology, TABLES, cp, prm, scratch[0], m.dim)
                    n_moved += int(moved.sum())
                kernels.monitor_cells(x, self.topology.conn, self.topology.ctype, TABLES, m.dim, cp, float(eps),
                                      monitor)
                e_cycle = float(monitor[:, 4].sum())
                factor = 0.0
                if extrap and monitor[:, 3].sum() == 0:
                    factor = self._extrapolate(x, x_start, trial, free_moving, history[-1].energy,
                                               history[-1].q_min, cp, monitor, spare)
                rec = SweepRecord(k, float(monitor[:, 0].min()), float(monitor[:, 1].min()),
                                  float(monitor[:, 2].min()), int(monitor[:, 3].sum()),
                                  float(monitor[:, 4].sum()), n_moved,
                                  time.perf_counter() - t0, phase, float(eps), 1 + len(visited), factor)
                if schedule is not None:
                    # the extrapolation's decrease is left out of the fine sweeps' gain
                    schedule.update(k, phase, visited, gains, history[-1].energy - sum(gains) - e_cycle,
                                    rec.n_inverted, n_fine, rec.energy)
                history.append(rec)
                if snapshot is not None:
                    xs = x[self._node_rank]
                    snapshot(k, m.full_points(xs) if points is None else _restore_layout(points, xs))
                return rec

            best_x = x.copy() if phase == "untangle" else None
            best_key = (before.n_inverted_points, -before.det_min)
            in_untangle = False
            try:
                k = 0
                met = False
                if phase == "untangle" and max_untangle_sweeps > 0:
                    in_untangle = True
                    since_best = 0
                    best_n, best_d = before.n_inverted_points, before.det_min  # progress, separately
                    for k in range(1, int(max_untangle_sweeps) + 1):
                        rec = one_sweep(k, eps, "untangle")
                        n_untangle = k
                        key = (rec.n_inverted, -rec.det_min)
                        if key < best_key:
                            best_key = key
                            best_x[:] = x
                        # progress: fewer inverted points, or a less negative worst determinant
                        if rec.n_inverted < best_n or rec.det_min > best_d:
                            since_best = 0
                        else:
                            since_best += 1
                        best_n, best_d = min(best_n, rec.n_inverted), max(best_d, rec.det_min)
                        if callback is not None and callback(rec) is False:
                            reason = "callback"
                            break
                        # min over cells of det S / v, from the sweep's monitor
                        dv_min = float(monitor[:, 5].min())
                        if rec.n_inverted == 0 and dv_min > untangle_margin:
                            met = True
                            break
                        if since_best >= UNTANGLE_PATIENCE:
                            break
                        eps = self._eps(dv_min * v_mean, v_mean)  # min det S / es, es = v / v_mean
                    in_untangle = False
                    if not met:
                        x[:] = best_x
                if phase == "untangle" and best_key[0] > 0 and reason == "max_sweeps":
                    reason = "tangled"
                if reason == "max_sweeps":
                    # barrier form from here on: no sweep can fold the mesh again
                    for k in range(k + 1, k + int(max_sweeps) + 1):
                        rec = one_sweep(k, 0.0, "smooth")
                        if callback is not None and callback(rec) is False:
                            reason = "callback"
                            break
                        stop = self._converged(history, criterion, tol, energy_tol)
                        if stop and schedule is not None and not schedule.confirmed(rec.levels):
                            continue  # the next cycle visits every level; it must converge too
                        if stop:
                            reason, converged = stop, True
                            break
            except KeyboardInterrupt:
                reason = "interrupted"
                if in_untangle:
                    x[:] = best_x
        after = self._report(self._evaluate(x, th, v), th_scalar)
        x = x[self._node_rank]  # back to the caller's numbering
        out_points = m.full_points(x) if points is None else _restore_layout(points, x)
        mesh = _result_mesh(m, out_points, after) if (m.source is not None and points is None) else None
        start_points = m.points if points is None else np.asarray(points)
        inverted = self.describe_inverted(after, x) if after.n_inverted_points else ()
        return SmoothResult(out_points, tuple(history), converged, reason, before, after, mesh, m,
                            start_points, n_untangle, inverted)

    def _free_moving(self) -> np.ndarray:
        """Mask of the moving nodes that are free (not sliding on a constraint)."""
        mask = np.zeros(self.model.n_points, bool)
        nodes = self.colour_nodes
        mask[nodes[self.constraints.kind[nodes] == FREE]] = True
        return mask

    def _extrapolate(self, x, x_start, trial, free_moving, e_prev, q_prev, cp, monitor, spare) -> float:
        """Extrapolate the cycle that took ``x_start`` (energy ``e_prev``, ``Q_min``
        ``q_prev``) to ``x`` (``monitor`` holds its monitor) by :func:`extrapolate`;
        ``x`` and ``monitor`` become those of the factor taken. Returns it (0: ``x`` kept).
        ``x_start`` is overwritten (it holds the displacement)."""
        d = x_start
        np.subtract(x, x_start, out=d)
        d[~free_moving] = 0.0
        topo, dim = self.topology, self.model.dim
        floor = min(float(monitor[:, 0].min()), q_prev)
        tried = {}

        def energy(s):
            np.multiply(d, s, out=trial)
            np.add(trial, x, out=trial)
            kernels.monitor_cells(trial, topo.conn, topo.ctype, TABLES, dim, cp, 0.0, spare)
            if spare[:, 3].sum() or spare[:, 0].min() < floor:
                return np.inf
            tried[s] = spare.copy()
            return float(spare[:, 4].sum())

        s = extrapolate(energy, e_prev, float(monitor[:, 4].sum()))
        if s > 0.0:  # the trial's sum again, on the free nodes only (the others stay bit-identical)
            monitor[:] = tried[s]
            np.multiply(d, s, out=trial)
            np.add(x, trial, out=x, where=free_moving[:, None])
        return s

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
            self._hierarchy = build_hierarchy(self.topology, self._free_moving())
        return self._hierarchy

    def _levels(self, levels) -> int:
        """Largest number of levels of a cycle for the ``levels`` option (the hierarchy
        itself is built when a cycle first needs it)."""
        if isinstance(levels, str) and levels == "auto":
            return MAX_LEVELS if self.colour_nodes.size >= AUTO_LEVELS_MIN_NODES else 1
        if isinstance(levels, (bool, np.bool_)) or not isinstance(levels, (int, np.integer)) or levels < 1:
            raise ValueError(f"levels must be 'auto' or an integer >= 1, got {levels!r}")
        return int(levels)

    @staticmethod
    def _eps(det_min, v_mean) -> float:
        """The penalty parameter for the next untangle sweep (module docstring)."""
        return max(EPS_FLOOR * v_mean, EPS_NEGATIVE * max(0.0, -float(det_min)))

    @staticmethod
    def _converged(history: Sequence[SweepRecord], criterion, tol, energy_tol):
        cur, prev = history[-1], history[-2]
        if prev.phase != "smooth":
            return None
        if cur.moved == 0:
            return "stationary"
        if tol == 0:
            return None
        q_ok = abs(cur.q_min - prev.q_min) < tol
        e_ok = (prev.energy - cur.energy) < energy_tol * abs(cur.energy)
        if criterion == "qmin" and q_ok:
            return "qmin"
        if criterion == "energy" and e_ok:
            return "energy"
        if criterion == "both" and q_ok and e_ok:
            return "both"
        return None


def _restore_layout(points, x):
    arr = np.asarray(points, dtype=np.float64)
    out = np.array(arr, dtype=np.float64, copy=True)
    out[:, : x.shape[1]] = x
    return out


def cell_data_arrays(model: MeshModel, values: np.ndarray, fill=np.nan) -> list:
    """Per-block list of arrays (meshio ``cell_data`` layout) from internal per-cell values."""
    src = model.source
    out = []
    by_index = {b.index: b for b in model.blocks}
    for i, blk in enumerate(src.cells):
        b = by_index.get(i)
        if b is None:
            out.append(np.full(len(blk.data), fill, dtype=np.asarray(values).dtype if fill is not np.nan else float))
        else:
            out.append(np.asarray(values[b.start:b.stop]))
    return out


def _result_mesh(model: MeshModel, points, report: QualityReport):
    import meshio

    src = model.source
    cell_data = {k: list(v) for k, v in src.cell_data.items()}
    cell_data["quality"] = cell_data_arrays(model, report.cell_q_theta)
    cell_data["quality_shape"] = cell_data_arrays(model, report.cell_q0)
    cell_data["det_min"] = cell_data_arrays(model, report.cell_det_min)
    return meshio.Mesh(
        points,
        [meshio.CellBlock(b.type, b.data.copy()) for b in src.cells],
        point_data={k: np.array(v, copy=True) for k, v in src.point_data.items()},
        cell_data=cell_data,
        field_data=dict(src.field_data),
        point_sets={k: np.array(v, copy=True) for k, v in getattr(src, "point_sets", {}).items()},
        cell_sets={k: [np.array(a, copy=True) for a in v] for k, v in getattr(src, "cell_sets", {}).items()},
    )


SMOOTHER_OPTIONS = ("fixed", "detect_boundary", "hex_rule", "fix_lower_dim", "boundary", "feature_angle",
                    "regions", "geometry", "entities", "reorder", "block_size", "name")


def smooth(mesh_or_points, cells=None, **options) -> SmoothResult:
    """Smooth a mesh in one call.

    ``mesh_or_points`` is a :class:`meshio.Mesh` (the result then carries a new
    ``mesh`` with the smoothed points and ``quality``, ``quality_shape`` and
    ``det_min`` cell data) or an array of points with ``cells``. ``options`` are
    those of :class:`Smoother` (``fixed``, ``boundary``, ...) and of
    :meth:`Smoother.smooth` (``theta``, ``target``, ``max_sweeps``, ...).
    """
    setup = {k: options.pop(k) for k in SMOOTHER_OPTIONS if k in options}
    return Smoother(mesh_or_points, cells, **setup).smooth(**options)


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
