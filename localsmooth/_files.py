"""Writing a file whole or not at all."""

from __future__ import annotations

import os
import shutil
import stat
import tempfile
from contextlib import contextmanager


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
