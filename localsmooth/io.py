"""Reading and writing meshes through meshio (every format it knows)."""

from __future__ import annotations

import os

from .errors import MeshReadError, MeshWriteError


def read(path, file_format: str | None = None):
    """Read a mesh file into a :class:`meshio.Mesh`; errors name the file.

    ``.msh`` files are read as Gmsh files, then as ANSYS files.
    """
    import meshio

    path = os.fspath(path)
    if not os.path.exists(path):
        raise MeshReadError(f"{path}: no such file")
    if os.path.isdir(path):
        raise MeshReadError(f"{path}: is a directory, not a mesh file")
    formats = [file_format]
    if file_format is None and path.lower().endswith(".msh"):
        formats = ["gmsh", "ansys"]  # .msh is Gmsh's far more often than ANSYS's
    errors = []
    for fmt in formats:
        try:
            return meshio.read(path, file_format=fmt)
        except (Exception, SystemExit) as exc:  # meshio raises many types, and may exit
            errors.append(f"{type(exc).__name__}: {exc}")
    raise MeshReadError(f"{path}: cannot be read as a mesh ({'; '.join(errors)})")


def write(path, mesh, file_format: str | None = None, *, overwrite_input: str | None = None) -> None:
    """Write a :class:`meshio.Mesh` (``.msh`` as Gmsh 4.1, or 2.2 without entity data); refuses to replace ``overwrite_input``.

    ``overwrite_input``, if given, is the path the mesh was read from: writing onto
    it raises unless the caller has decided to overwrite (pass ``None``).
    """
    import meshio

    path = os.fspath(path)
    if overwrite_input is not None and os.path.exists(path) and os.path.samefile(path, overwrite_input):
        raise MeshWriteError(f"{path}: refusing to overwrite the input file")
    if file_format is None and path.lower().endswith(".msh"):
        # Gmsh 4.1 needs entity information; without it write the 2.2 format
        file_format = "gmsh" if "gmsh:dim_tags" in mesh.point_data else "gmsh22"
    try:
        meshio.write(path, mesh, file_format=file_format)
    except Exception as exc:
        raise MeshWriteError(f"{path}: cannot be written ({type(exc).__name__}: {exc})") from exc
