"""Every option of a smoothing run and its default, in one place.

:class:`Options` is a frozen dataclass: ``Options()`` holds the defaults, and
``Options(...).replace(...)`` or :meth:`Options.from_kwargs` give a checked variant.
:class:`~localsmooth.Smoother`, :func:`~localsmooth.smooth`, the command line, the demo
and the reference Newton solver all read their defaults from here.

Two kinds of options: those in :data:`SETUP` shape what :class:`~localsmooth.Smoother`
builds once per connectivity (the boundary classes, the ordering and colouring, the
hexahedron rule) and are given to it; the others govern each call of
:meth:`~localsmooth.Smoother.smooth` and may be given to either (a smoother's own
values are the defaults of its calls).

An *iteration* is what the monitor records once: one fine Gauss-Seidel sweep, or one
multilevel cycle (sweeps over coarse levels, then fine sweeps). ``max_iterations``
counts iterations; :attr:`~localsmooth.SmoothResult.sweeps` counts the fine sweeps.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass

import numpy as np

CRITERIA = ("both", "qmin", "energy")
CYCLES = ("adaptive", "full")
TARGETS = ("mean", "initial")
UNTANGLE = ("auto", "always", "never")
BOUNDARY = ("fixed", "slide")
HEX_RULES = ("corner", "bound")

#: names that were renamed, and their new names (still accepted, with a warning)
RENAMED = {"max_sweeps": "max_iterations", "max_untangle_sweeps": "max_untangle_iterations"}


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _choice(name, value, allowed):
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")


def _count(name, value, low=0):
    if not _is_int(value) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")


def _non_negative(name, value):
    try:
        ok = float(value) >= 0.0 and math.isfinite(float(value))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")


@dataclass(frozen=True)
class Options:
    """Options of a smoothing run (defaults as listed; the README's options table shows them too).

    Metric: ``theta`` (weight of the dilation term, in ``[0, 1)``; a scalar or one value
    per cell), ``target`` (``'mean'``, ``'initial'``, a positive size or one per cell),
    ``hex_rule`` (``'corner'`` or ``'bound'`` quadrature of hexahedra).

    Stopping: ``max_iterations`` of the smooth phase; ``tol`` on the change of ``Q_min``
    and ``energy_tol`` on the relative decrease of ``I_h`` between iterations, combined by
    ``criterion`` (``'both'``, ``'qmin'``, ``'energy'``); ``tol=0`` runs exactly
    ``max_iterations`` iterations.

    Untangling: ``untangle`` (``'auto'``: folded input is untangled first; ``'always'``;
    ``'never'``: folded input is refused), ``max_untangle_iterations``, and
    ``untangle_margin``: the untangle phase ends once every cell has ``det S`` above this
    fraction of its target size.

    The node step: ``safety``, the largest fraction of the feasibility cap that a first
    trial step may take, in ``(0, 1)``.

    Multilevel: ``levels`` (``'auto'`` or the largest number of levels of a cycle, 1 for
    single-level sweeps) and ``cycle`` (``'adaptive'``: the coarse levels that pay;
    ``'full'``: every level in every cycle).

    Boundary: ``boundary`` (``'fixed'`` or ``'slide'``), ``feature_angle`` (degrees in
    ``(0, 180)`` above which the boundary has a corner or a ridge), ``fix_lower_dim``
    (hold the nodes of pass-through cells), ``detect_boundary`` (find the boundary from
    the facets used by one cell).

    Parallel: ``threads`` (``None``: numba's default), ``reorder`` (work on a
    space-filling-curve order internally), ``block_size`` (nodes per block of the
    parallel sweep; ``None``: chosen from the mesh size). Results do not depend on
    ``threads``.
    """

    theta: object = 0.5
    target: object = "mean"
    hex_rule: str = "corner"
    max_iterations: int = 100
    tol: float = 1e-4
    energy_tol: float = 1e-6
    criterion: str = "both"
    untangle: str = "auto"
    max_untangle_iterations: int = 200
    untangle_margin: float = 1e-3
    safety: float = 0.9
    levels: object = "auto"
    cycle: str = "adaptive"
    boundary: str = "fixed"
    feature_angle: float = 30.0
    fix_lower_dim: bool = True
    detect_boundary: bool = True
    threads: int | None = None
    reorder: bool = True
    block_size: int | None = None

    def __post_init__(self):
        _choice("hex_rule", self.hex_rule, HEX_RULES)
        _choice("criterion", self.criterion, CRITERIA)
        _choice("untangle", self.untangle, UNTANGLE)
        _choice("cycle", self.cycle, CYCLES)
        _choice("boundary", self.boundary, BOUNDARY)
        _count("max_iterations", self.max_iterations)
        _count("max_untangle_iterations", self.max_untangle_iterations)
        for name in ("tol", "energy_tol", "untangle_margin"):
            _non_negative(name, getattr(self, name))
        if not (isinstance(self.safety, (int, float, np.floating)) and 0.0 < self.safety < 1.0):
            raise ValueError(f"safety must lie in (0, 1), got {self.safety!r}")
        if not (isinstance(self.feature_angle, (int, float, np.floating)) and 0.0 < self.feature_angle < 180.0):
            raise ValueError(f"feature_angle must lie in (0, 180) degrees, got {self.feature_angle!r}")
        if not (self.levels == "auto" if isinstance(self.levels, str) else _is_int(self.levels) and self.levels >= 1):
            raise ValueError(f"levels must be 'auto' or an integer >= 1, got {self.levels!r}")
        if self.threads is not None:
            _count("threads", self.threads, 1)
        if self.block_size is not None:
            _count("block_size", self.block_size, 1)
        if isinstance(self.target, str):
            _choice("target", self.target, TARGETS)
        # theta and numeric targets, which may be per cell, are checked against the mesh
        # (localsmooth.metric.evaluate.theta_per_cell and target_sizes)

    @classmethod
    def from_kwargs(cls, base: "Options | None" = None, **kwargs) -> "Options":
        """``base`` (default ``Options()``) with the options in ``kwargs`` replaced;
        unknown names raise :class:`TypeError`, renamed ones warn and are mapped."""
        kwargs = _renamed(kwargs)
        unknown = sorted(set(kwargs) - set(FIELDS))
        if unknown:
            raise TypeError(f"unknown option(s) {', '.join(unknown)}; the options are: {', '.join(FIELDS)}")
        base = cls() if base is None else base
        return dataclasses.replace(base, **kwargs) if kwargs else base

    def replace(self, **kwargs) -> "Options":
        """A copy with some options changed (checked like the constructor)."""
        return Options.from_kwargs(self, **kwargs)

    def run_options(self) -> dict:
        """The options that govern each smoothing call (not those in :data:`SETUP`)."""
        return {f: getattr(self, f) for f in FIELDS if f not in SETUP}


def _renamed(kwargs: dict) -> dict:
    out = dict(kwargs)
    for old, new in RENAMED.items():
        if old in out:
            if new in out:
                raise TypeError(f"{old} and {new} given together; {old} is the old name of {new}")
            warnings.warn(f"{old} is now called {new} (an iteration is one fine sweep or one multilevel cycle)",
                          DeprecationWarning, stacklevel=4)
            out[new] = out.pop(old)
    return out


#: every option's name, in the order of :class:`Options`
FIELDS = tuple(f.name for f in dataclasses.fields(Options))
#: the options that :class:`~localsmooth.Smoother` needs at set-up
SETUP = ("hex_rule", "boundary", "feature_angle", "fix_lower_dim", "detect_boundary", "reorder", "block_size")
#: the defaults
DEFAULTS = Options()
