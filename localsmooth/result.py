"""What a smoothing run returns: the monitor's records and the result."""

from __future__ import annotations

import csv
from dataclasses import dataclass, field

import numpy as np

from ._files import replacing
from .mesh import MeshModel
from .metric.quality import QualityReport


@dataclass(frozen=True)
class IterationRecord:
    """The monitor's record after one iteration (iteration 0 is the input mesh): one fine
    sweep, or one multilevel cycle (``levels`` > 1: sweeps over the coarse levels, then
    ``sweeps`` fine sweeps)."""

    iteration: int
    q_min: float  # min Q_theta over all quadrature points, eq. (17)
    q0_min: float  # min Q_0
    det_min: float  # min det S
    n_inverted: int  # inverted quadrature points
    energy: float  # I_h, eq. (10); in the untangle phase the penalised functional
    moved: int  # node moves in this iteration (coarse moves count their dof's nodes)
    seconds: float  # wall time of the iteration and its evaluation
    phase: str = "smooth"  # 'untangle' (penalised form) or 'smooth' (barrier form)
    eps: float = 0.0  # the penalty parameter of the iteration (0 in the smooth phase)
    levels: int = 1  # levels of the cycle this record follows (1: a plain fine sweep)
    sweeps: int = 0  # fine sweeps of the iteration (0 for the input record)
    extrapolation: float = 0.0  # factor s of the cycle's extrapolation x + s D (0: none)


HISTORY_FIELDS = tuple(IterationRecord.__dataclass_fields__)


@dataclass(frozen=True, eq=False)
class SmoothResult:
    """Outcome of a smoothing run."""

    points: np.ndarray  # smoothed coordinates, in the layout of the input points
    history: tuple[IterationRecord, ...]
    converged: bool
    reason: str  # 'qmin', 'energy', 'both', 'stationary', 'max_iterations', 'callback', 'interrupted',
    #              'no_free_nodes', 'tangled'
    before: QualityReport
    after: QualityReport
    mesh: object = None  # meshio.Mesh with the new points and quality cell data, for meshio input
    model: MeshModel | None = None
    input_points: np.ndarray | None = None  # the coordinates smoothing started from (not a copy)
    untangle_iterations: int = 0  # iterations of the untangle phase
    inverted: tuple = ()  # descriptions (type, index, block, centroid) of cells still inverted
    #: wall time of each phase, s: ``setup`` (building the Smoother, once per Smoother and
    #: shared by its runs), ``before`` (validation, target sizes, the report before),
    #: ``iterations`` (sweeps, cycles and their monitor), ``hierarchy`` (the multilevel
    #: hierarchy, built by the first cycle that needs it), ``after`` (the report after
    #: and the result mesh)
    timings: dict = field(default_factory=dict)
    #: where the time of each iteration went (history[1:]), one dict each:
    #: ``schedule``, ``levels`` (``(level, seconds)`` per coarse level visited), ``fine``,
    #: ``monitor``, ``extrapolation`` (:data:`localsmooth.solve.iteration.TIMING_KEYS`)
    iteration_timings: tuple = ()

    @property
    def valid(self) -> bool:
        """True if no quadrature point of the result is inverted."""
        return self.after.n_inverted_points == 0

    @property
    def iterations(self) -> int:
        """Iterations run (the records after the input's)."""
        return len(self.history) - 1

    @property
    def sweeps(self) -> int:
        """Fine sweeps run, over all iterations (a multilevel cycle has several)."""
        return sum(r.sweeps for r in self.history[1:])

    def history_arrays(self) -> dict:
        """The history as a dict of NumPy arrays, one per field."""
        return {f: np.array([getattr(r, f) for r in self.history]) for f in HISTORY_FIELDS}

    def write_history(self, path) -> None:
        """Write the history as CSV (one row per iteration, iteration 0 = input); the
        file appears whole or not at all (:func:`localsmooth._files.replacing`)."""
        with replacing(path) as tmp, open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(HISTORY_FIELDS)
            for r in self.history:
                w.writerow([repr(getattr(r, f)) if isinstance(getattr(r, f), float) else getattr(r, f)
                            for f in HISTORY_FIELDS])
