"""localsmooth: node-local variational mesh smoothing (Branets & Carey metric).

Public surface:

* :func:`smooth` and :class:`Smoother` (numpy arrays or meshio meshes in, out);
* :func:`quality` and :class:`QualityReport`;
* :func:`read` and :func:`write` (meshio, any format it knows);
* the exceptions of :mod:`localsmooth.errors`.
"""

from __future__ import annotations

from .errors import (
    InvalidMeshError,
    InvertedCellsError,
    LocalsmoothError,
    MeshReadError,
    MeshWriteError,
    UnsupportedCellTypeError,
)
from .io import read, write
from .quality import QualityReport
from .solve.driver import SmoothResult, Smoother, SweepRecord, smooth, smooth_points

__version__ = "0.1.0"


def quality(mesh_or_points, cells=None, *, theta=0.5, target="mean", hex_rule="corner") -> QualityReport:
    """Quality report of a mesh (see :class:`QualityReport`)."""
    return Smoother(mesh_or_points, cells, hex_rule=hex_rule).quality(theta=theta, target=target)


__all__ = [
    "InvalidMeshError", "InvertedCellsError", "LocalsmoothError", "MeshReadError", "MeshWriteError",
    "QualityReport", "SmoothResult", "Smoother", "SweepRecord", "UnsupportedCellTypeError",
    "quality", "read", "smooth", "smooth_points", "write", "__version__",
]
