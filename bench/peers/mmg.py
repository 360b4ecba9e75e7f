"""Mmg's relocation-only optimisation of triangle and tetrahedron meshes.

Runs the ``mmg2d_O3`` / ``mmg3d_O3`` executables shipped in the ``mmgpy`` package
with ``-optim -noinsert -noswap -nosurf``: no point is inserted or deleted, no edge
or face is flipped, the boundary is left alone, so only interior nodes move and the
connectivity stays that of the input (checked). The boundary edges (2D) or faces
(3D) are written as required entities and their nodes as required vertices, so
the boundary is held fixed as for every other tool.

Time. ``seconds`` is Mmg's own ``MMG2DLIB`` / ``MMG3DLIB: ELAPSED TIME``, the time
of the library call (analysis of the mesh, the optimisation, packing the result),
file reading and writing excluded; ``process_seconds`` is the wall time of the
whole process including start-up and file I/O. Writing and reading the files on
the Python side is never included.
"""

from __future__ import annotations

import os
import re
import subprocess
import tempfile
import time
from typing import NamedTuple

import numpy as np

EXE = {"triangle": "mmg2d_O3", "tetra": "mmg3d_O3"}
FLAGS = ("-optim", "-noinsert", "-noswap", "-nosurf")


class MmgResult(NamedTuple):
    points: np.ndarray
    seconds: float  # Mmg's optimisation time (see the module docstring)
    process_seconds: float  # the whole Mmg process, file I/O included
    log: str


def executable(ctype: str) -> str:
    """Path of the Mmg executable for ``ctype`` shipped in mmgpy."""
    if ctype not in EXE:
        raise ValueError(f"Mmg relocation supports triangles and tetrahedra, not {ctype!r}")
    try:
        import mmgpy
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("the Mmg peer needs the mmgpy package: pip install mmgpy") from exc
    path = mmgpy._find_mmg_executable(EXE[ctype])
    if path is None:  # pragma: no cover
        raise FileNotFoundError(f"{EXE[ctype]} not found in the mmgpy installation")
    return path


def _boundary(cells, ctype):
    c = np.asarray(cells, np.int64)
    if ctype == "triangle":
        f = np.vstack([c[:, [0, 1]], c[:, [1, 2]], c[:, [2, 0]]])
    else:
        f = np.vstack([c[:, [0, 2, 1]], c[:, [0, 1, 3]], c[:, [1, 2, 3]], c[:, [0, 3, 2]]])
    key = np.sort(f, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return f[cnt[inv.ravel()] == 1]


def write_medit(path, points, cells, ctype) -> None:
    """Medit ``.mesh`` (ASCII, version 2) with the boundary as required entities."""
    pts = np.asarray(points, float)
    c = np.asarray(cells, np.int64)
    dim = 2 if ctype == "triangle" else 3
    bnd = _boundary(c, ctype)
    bn = np.unique(bnd)
    with open(path, "w") as fh:
        fh.write(f"MeshVersionFormatted 2\nDimension {dim}\nVertices\n{len(pts)}\n")
        np.savetxt(fh, np.column_stack([pts[:, :dim], np.zeros(len(pts))]), fmt=["%.17g"] * dim + ["%d"])
        name = "Triangles" if dim == 2 else "Tetrahedra"
        fh.write(f"{name}\n{len(c)}\n")
        np.savetxt(fh, np.column_stack([c + 1, np.zeros(len(c), np.int64)]), fmt="%d")
        bname, rname = ("Edges", "RequiredEdges") if dim == 2 else ("Triangles", "RequiredTriangles")
        fh.write(f"{bname}\n{len(bnd)}\n")
        np.savetxt(fh, np.column_stack([bnd + 1, np.ones(len(bnd), np.int64)]), fmt="%d")
        fh.write(f"{rname}\n{len(bnd)}\n")
        np.savetxt(fh, np.arange(1, len(bnd) + 1), fmt="%d")
        fh.write(f"RequiredVertices\n{len(bn)}\n")
        np.savetxt(fh, bn + 1, fmt="%d")
        fh.write("End\n")


def read_medit(path, dim, n_cells_kind):
    """Vertices and the cells of the kind ``n_cells_kind`` ('Triangles' or
    'Tetrahedra') of a Medit ASCII file."""
    with open(path) as fh:
        tokens = fh.read().split()
    out, i = {}, 0
    while i < len(tokens):
        t = tokens[i]
        if t in ("Vertices", "Triangles", "Tetrahedra"):
            n = int(tokens[i + 1])
            width = {"Vertices": dim + 1, "Triangles": 4, "Tetrahedra": 5}[t]
            arr = np.array(tokens[i + 2:i + 2 + n * width], dtype=float).reshape(n, width)
            out.setdefault(t, arr)
            i += 2 + n * width
        else:
            i += 1
    return out["Vertices"][:, :dim], out[n_cells_kind][:, :-1].astype(np.int64) - 1


_LIB_TIME = re.compile(r"MMG[23]DLIB: ELAPSED TIME\s+([0-9.]+)s")


def optimize(points, cells, ctype: str = "triangle", *, timeout: float | None = None,
             extra_args=()) -> MmgResult:
    """Relocation-only Mmg run; returns the new points in the caller's numbering.

    Raises ``RuntimeError`` when Mmg fails or changes the connectivity."""
    exe = executable(ctype)
    pts = np.asarray(points, float)
    dim = 2 if ctype == "triangle" else 3
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = os.path.join(tmp, "in.mesh"), os.path.join(tmp, "out.mesh")
        write_medit(src, pts, cells, ctype)
        cmd = [exe, "-v", "1", *FLAGS, *extra_args, "-in", src, "-out", dst]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        wall = time.perf_counter() - t0
        log = proc.stdout + proc.stderr
        if proc.returncode != 0 or not os.path.exists(dst):
            raise RuntimeError(f"{os.path.basename(exe)} failed (exit {proc.returncode}):\n{log[-2000:]}")
        new_pts, new_cells = read_medit(dst, dim, "Triangles" if dim == 2 else "Tetrahedra")
    if new_pts.shape[0] != pts.shape[0] or not np.array_equal(
            np.sort(np.sort(new_cells, axis=1), axis=0), np.sort(np.sort(np.asarray(cells), axis=1), axis=0)):
        raise RuntimeError("Mmg changed the connectivity in relocation-only mode")
    m = _LIB_TIME.search(log)
    out = pts.copy()
    out[:, :dim] = new_pts
    return MmgResult(out, float(m.group(1)) if m else wall, wall, log)
