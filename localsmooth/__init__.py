"""localsmooth: node-local variational mesh smoothing (Branets & Carey metric).

Public surface:

* :func:`smooth`, :func:`smooth_points` and :class:`Smoother` (numpy arrays or meshio
  meshes in, out), with :class:`SmoothResult` and its :class:`IterationRecord` history;
* :class:`Options`, every option and its default;
* :func:`quality` and :class:`QualityReport`;
* :func:`read` and :func:`write` (meshio, any format it knows);
* the exceptions of :mod:`localsmooth.errors`.
"""

from __future__ import annotations

from .driver import Smoother, quality, smooth, smooth_points
from .errors import (
    InvalidMeshError,
    InvertedCellsError,
    LocalsmoothError,
    LocalsmoothWarning,
    MeshReadError,
    MeshWriteError,
    UnsupportedCellTypeError,
)
from .io import read, write
from .metric.quality import QualityReport
from .options import Options
from .result import IterationRecord, SmoothResult

__version__ = "0.1.0"

__all__ = [
    "InvalidMeshError", "InvertedCellsError", "IterationRecord", "LocalsmoothError", "LocalsmoothWarning",
    "MeshReadError",
    "MeshWriteError", "Options", "QualityReport", "SmoothResult", "Smoother", "UnsupportedCellTypeError",
    "quality", "read", "smooth", "smooth_points", "write", "__version__",
]
