"""Reading and writing meshes through meshio (every format it knows)."""

from __future__ import annotations

import os

from .errors import MeshReadError, MeshWriteError


def read(path, file_format: str | None = None):
    """Read a mesh file into a :class:`meshio.Mesh`; errors name the file."""
    import meshio

    path = os.fspath(path)
    if not os.path.exists(path):
        raise MeshReadError(f"{path}: no such file")
    if os.path.isdir(path):
        raise MeshReadError(f"{path}: is a directory, not a mesh file")
    try:
        return meshio.read(path, file_format=file_format)
    except Exception as exc:  # meshio raises many types for unreadable input
        raise MeshReadError(f"{path}: cannot be read as a mesh ({type(exc).__name__}: {exc})") from exc


def write(path, mesh, file_format: str | None = None, *, overwrite_input: str | None = None) -> None:
    """Write a :class:`meshio.Mesh`; refuses to replace ``overwrite_input`` by accident.

    ``overwrite_input``, if given, is the path the mesh was read from: writing onto
    it raises unless the caller has decided to overwrite (pass ``None``).
    """
    import meshio

    path = os.fspath(path)
    if overwrite_input is not None and os.path.exists(path) and os.path.samefile(path, overwrite_input):
        raise MeshWriteError(f"{path}: refusing to overwrite the input file")
    try:
        meshio.write(path, mesh, file_format=file_format)
    except Exception as exc:
        raise MeshWriteError(f"{path}: cannot be written ({type(exc).__name__}: {exc})") from exc
