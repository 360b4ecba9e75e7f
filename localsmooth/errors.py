"""Exceptions raised at the edges of the package (kernels never raise)."""

from __future__ import annotations


class LocalsmoothError(Exception):
    """Base class of every error raised by localsmooth."""


class LocalsmoothWarning(UserWarning):
    """Input that localsmooth accepts but partly ignores or handles in a way that may
    not be what was meant (cells that are not smoothed, a shape on no node, ...)."""


class MeshReadError(LocalsmoothError, OSError):
    """A mesh file could not be read (missing, unreadable or of an unknown format)."""


class MeshWriteError(LocalsmoothError, OSError):
    """A mesh file could not be written."""


class InvalidMeshError(LocalsmoothError, ValueError):
    """The mesh data are not usable: empty, bad indices, non-finite coordinates, ..."""


class UnsupportedCellTypeError(InvalidMeshError):
    """The mesh holds no cell type that can be smoothed, or one that cannot be handled."""


class InvertedCellsError(InvalidMeshError):
    """Cells with a non-positive Jacobian determinant at some quadrature point.

    ``cells`` holds the internal (concatenated) indices of the offending cells and
    ``where`` a readable description of the first ones.
    """

    def __init__(self, message: str, cells=(), where=()):
        super().__init__(message)
        self.cells = cells
        self.where = where
