"""Reading and writing meshes through meshio (every format it knows).

Every file the package writes (meshes, the history CSV, figures) goes through
:func:`replacing`: it is written in a hidden temporary folder next to its target and
renamed into place when complete, so a file at the target is either the old one or the
whole new one, never a truncated mix.
"""

from __future__ import annotations

import os
import shutil
import stat
import tempfile
from contextlib import contextmanager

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
        with replacing(path) as tmp:
            meshio.write(tmp, mesh, file_format=file_format)
    except Exception as exc:
        raise MeshWriteError(f"{path}: cannot be written ({type(exc).__name__}: {exc})") from exc


@contextmanager
def replacing(path):
    """Context manager for writing ``path`` whole or not at all.

    Yields a temporary path with the same file name as ``path`` (so writers that pick
    the format from the extension, or name side files after it, such as XDMF's ``.h5``,
    behave as for ``path``) inside a new hidden folder ``.NAME.tmp-XXXX`` next to
    ``path``. When the block ends normally, every file written in that folder is
    renamed into the folder of ``path`` with :func:`os.replace` (``path`` itself last)
    and the temporary folder removed; on any exception, ``KeyboardInterrupt``
    included, the temporary folder is removed and an existing file at ``path`` stays
    as it was. A symbolic link at ``path`` is kept: its target is replaced. A
    replaced file keeps its permission bits.
    """
    target = os.path.realpath(os.fspath(path))
    folder, name = os.path.split(target)
    why = unwritable(target)
    if why:
        raise OSError(why)
    tmp_dir = tempfile.mkdtemp(prefix=f".{name}.tmp-", dir=folder)
    try:
        tmp = os.path.join(tmp_dir, name)
        yield tmp
        if not os.path.isfile(tmp):
            raise OSError("the writer wrote no file")
        try:
            os.chmod(tmp, stat.S_IMODE(os.stat(target).st_mode))
        except FileNotFoundError:
            pass
        for other in sorted(os.listdir(tmp_dir)):  # side files first, the file itself last
            if other != name:
                os.replace(os.path.join(tmp_dir, other), os.path.join(folder, other))
        os.replace(tmp, target)
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)


def unwritable(path) -> str | None:
    """Why ``path`` cannot be written as a file (its folder missing, not a folder or not
    writable, or ``path`` a folder or a file without write permission), or None."""
    path = os.path.realpath(os.fspath(path))
    folder = os.path.dirname(path)
    if not os.path.exists(folder):
        return f"the folder {folder} does not exist"
    if not os.path.isdir(folder):
        return f"{folder} is not a folder"
    if not os.access(folder, os.W_OK | os.X_OK):
        return f"the folder {folder} is not writable"
    if os.path.isdir(path):
        return "it is a folder"
    if os.path.exists(path) and not os.access(path, os.W_OK):
        return "the file exists and is not writable"
    return None


#: the cell data localsmooth adds to the meshes it writes
QUALITY_DATA = ("quality", "quality_shape", "det_min")
#: the prefix of localsmooth's cell data whose plain name the input already uses
OWN_PREFIX = "localsmooth:"


def keep_input_cell_data(mesh, source) -> dict:
    """Give back to ``mesh`` the input's own cell data named like localsmooth's.

    ``mesh`` is the output built from ``source`` (the input mesh), its arrays of
    :data:`QUALITY_DATA` filled by localsmooth. For each of those names that
    ``source`` has too, the input's array is kept under its name and localsmooth's is
    moved to ``OWN_PREFIX + name`` (``localsmooth:quality``, ...), replacing an input
    array of that name (localsmooth's own, from an earlier run). Changes ``mesh`` in
    place; returns ``{name: new name}`` of the arrays moved.
    """
    moved = {}
    for name in QUALITY_DATA:
        if name in source.cell_data and name in mesh.cell_data:
            mesh.cell_data[OWN_PREFIX + name] = mesh.cell_data[name]
            mesh.cell_data[name] = list(source.cell_data[name])
            moved[name] = OWN_PREFIX + name
    return moved
