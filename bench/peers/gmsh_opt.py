"""Gmsh's mesh optimisers (``gmsh.model.mesh.optimize``) on localsmooth's meshes.

Gmsh's optimisers act only on nodes classified on model entities: a mesh merely
read from a VTK file has no entities, so that Laplace2D and Relocate2D leave it
alone and nothing tells them which nodes are on the boundary. This module builds a
discrete model around the mesh:

* 2D: a real (built-in kernel) geometry. The boundary edges are chained into
  loops, each loop cut at its corners (a turn of more than ``feature_angle``; a
  loop without two corners is cut at two opposite nodes) into polylines through
  its boundary nodes, between model points at the corners; the loops bound one
  plane surface. Corner nodes go on the model points, the other boundary nodes on
  the polylines and the interior nodes on the surface, each with its parametric
  coordinates (Relocate2D and Laplace2D work in the surface's parametric plane; a
  discrete surface parametrized by ``createGeometry()`` was tried first, and
  Gmsh's 2D methods then leave quadrilateral meshes unchanged);
* 3D: the boundary faces form one discrete surface carrying every boundary node,
  the cells one discrete volume carrying the interior nodes.

Boundary nodes (model points, curves, and in 3D the surface) are never moved by
these methods; only nodes inside the highest-dimensional entity move. Methods are
applied with ``force=True`` (also to discrete entities, which Netgen skips
otherwise); a method that changes the nodes or the connectivity (Netgen's
optimiser swaps and remeshes) raises ``RuntimeError``: its output is not the same
mesh relocated. The time
reported is that of the ``optimize()`` call alone (model construction, node and
element transfer excluded).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

METHODS_2D = ("Laplace2D", "Relocate2D", "UntangleMeshGeometry")
METHODS_3D = ("Relocate3D", "Netgen", "UntangleMeshGeometry")
GMSH_ELEMENT = {"triangle": 2, "quad": 3, "tetra": 4, "hexahedron": 5}
FACES = {  # boundary facets of each 3D type, outward for positive cells (meshio order)
    "tetra": ((0, 2, 1), (0, 1, 3), (1, 2, 3), (0, 3, 2)),
    "hexahedron": ((0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)),
}


class GmshResult(NamedTuple):
    points: np.ndarray
    seconds: float  # wall time of gmsh.model.mesh.optimize() alone
    method: str
    niter: int


def boundary_loops(cells: np.ndarray) -> list[np.ndarray]:
    """Closed loops of boundary nodes of a 2D mesh (one cell array, positively
    oriented), each in the order of the boundary edges."""
    c = np.asarray(cells, dtype=np.int64)
    k = c.shape[1]
    e = np.vstack([c[:, [i, (i + 1) % k]] for i in range(k)])
    key = np.sort(e, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    b = e[cnt[inv.ravel()] == 1]
    nxt = dict(zip(b[:, 0].tolist(), b[:, 1].tolist()))
    if len(nxt) != len(b):
        raise ValueError("the boundary is not manifold (a node starts two boundary edges)")
    loops, seen = [], set()
    for start in b[:, 0].tolist():
        if start in seen:
            continue
        loop = [start]
        seen.add(start)
        n = nxt[start]
        while n != start:
            loop.append(n)
            seen.add(n)
            n = nxt[n]
        loops.append(np.array(loop, np.int64))
    return loops


def _corners(xy, loop, feature_angle):
    prev = xy[np.roll(loop, 1)]
    cur = xy[loop]
    nxt = xy[np.roll(loop, -1)]
    a, b = cur - prev, nxt - cur
    cos = np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    idx = np.flatnonzero(cos < np.cos(np.radians(feature_angle)))
    if idx.size < 2:
        idx = np.unique(np.concatenate([idx, [0, loop.size // 2]])) if idx.size == 0 else \
            np.unique([idx[0], (idx[0] + loop.size // 2) % loop.size])
    return idx


def build_model_2d(gmsh, points, cells, ctype, feature_angle=30.0):
    """The 2D model described in the module docstring (current gmsh model)."""
    xy = np.asarray(points, float)[:, :2]
    xyz = np.column_stack([xy, np.zeros(len(xy))])
    geo = gmsh.model.geo
    on_boundary = np.zeros(len(xy), bool)
    loops, areas, corner_of = [], [], {}
    for loop in boundary_loops(cells):
        on_boundary[loop] = True
        a, b = xy[loop], xy[np.roll(loop, -1)]
        areas.append(0.5 * float(np.sum(a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1])))
        ptag = {int(i): geo.addPoint(*xyz[i]) for i in loop}
        cut = _corners(xy, loop, feature_angle)
        curves = []
        for j in range(cut.size):
            i0, i1 = cut[j], cut[(j + 1) % cut.size]
            run = loop[i0:i1 + 1] if i1 > i0 else np.concatenate([loop[i0:], loop[: i1 + 1]])
            curves.append((geo.addPolyline([ptag[int(i)] for i in run]), run))
        for i in cut:
            corner_of[int(loop[i])] = ptag[int(loop[i])]
        loops.append((geo.addCurveLoop([c for c, _ in curves]), curves))
    order = np.argsort(areas)[::-1]  # the outer loop (positive area) first, holes after
    sf = geo.addPlaneSurface([loops[k][0] for k in order])
    geo.synchronize()
    for node, pt in corner_of.items():
        gmsh.model.mesh.addNodes(0, pt, [node + 1], xyz[node].tolist())
    for _, curves in loops:
        for ct, run in curves:
            inner = run[1:-1]
            if inner.size:
                u = gmsh.model.getParametrization(1, ct, xyz[inner].ravel().tolist())
                gmsh.model.mesh.addNodes(1, ct, (inner + 1).tolist(), xyz[inner].ravel().tolist(), u)
            seg = np.column_stack([run[:-1], run[1:]]) + 1
            gmsh.model.mesh.addElementsByType(ct, 1, [], seg.ravel().tolist())
    inner = np.flatnonzero(~on_boundary)
    uv = gmsh.model.getParametrization(2, sf, xyz[inner].ravel().tolist())
    gmsh.model.mesh.addNodes(2, sf, (inner + 1).tolist(), xyz[inner].ravel().tolist(), uv)
    gmsh.model.mesh.addElementsByType(sf, GMSH_ELEMENT[ctype], [], (np.asarray(cells) + 1).ravel().tolist())
    return sf


def build_model_3d(gmsh, points, cells, ctype):
    """The discrete 3D model described in the module docstring (current gmsh model)."""
    xyz = np.asarray(points, float)[:, :3]
    c = np.asarray(cells, np.int64)
    f = np.vstack([c[:, list(face)] for face in FACES[ctype]])
    key = np.sort(f, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    bf = f[cnt[inv.ravel()] == 1]
    bn = np.unique(bf)
    sf = gmsh.model.addDiscreteEntity(2)
    gmsh.model.mesh.addNodes(2, sf, (bn + 1).tolist(), xyz[bn].ravel().tolist())
    gmsh.model.mesh.addElementsByType(sf, 2 if bf.shape[1] == 3 else 3, [], (bf + 1).ravel().tolist())
    vol = gmsh.model.addDiscreteEntity(3, -1, [sf])
    mask = np.ones(len(xyz), bool)
    mask[bn] = False
    inner = np.flatnonzero(mask)
    gmsh.model.mesh.addNodes(3, vol, (inner + 1).tolist(), xyz[inner].ravel().tolist())
    gmsh.model.mesh.addElementsByType(vol, GMSH_ELEMENT[ctype], [], (c + 1).ravel().tolist())
    return vol


def optimize(points, cells, ctype: str, method: str, *, niter: int = 1, feature_angle: float = 30.0,
             threads: int = 1) -> GmshResult:
    """Optimise a single-type mesh with one of Gmsh's methods; returns the new points
    (the caller's numbering; node ``i`` has Gmsh tag ``i + 1``)."""
    import gmsh

    pts = np.asarray(points, float)
    dim = 2 if ctype in ("triangle", "quad") else 3
    allowed = METHODS_2D if dim == 2 else METHODS_3D
    if method not in allowed:
        raise ValueError(f"method must be one of {allowed} for {ctype}, got {method!r}")
    if ctype not in GMSH_ELEMENT:
        raise ValueError(f"unsupported cell type {ctype!r}")
    was = gmsh.isInitialized()
    if not was:
        gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("General.NumThreads", int(threads))
        gmsh.option.setNumber("Mesh.Renumber", 0)  # keep node tags = caller ids + 1
        gmsh.model.add("localsmooth_peer")
        if dim == 2:
            build_model_2d(gmsh, pts, cells, ctype, feature_angle)
        else:
            build_model_3d(gmsh, pts, cells, ctype)
        t0 = time.perf_counter()
        # force: apply the method to discrete entities too (Netgen skips them otherwise)
        gmsh.model.mesh.optimize(method, force=True, niter=int(niter))
        seconds = time.perf_counter() - t0
        tags, coords, _ = gmsh.model.mesh.getNodes()
        tags = np.asarray(tags, np.int64)
        _, enodes = gmsh.model.mesh.getElementsByType(GMSH_ELEMENT[ctype])
        new_cells = np.asarray(enodes, np.int64).reshape(-1, np.asarray(cells).shape[1]) - 1
        if (tags.size != len(pts) or tags.min() != 1 or tags.max() != len(pts)
                or not np.array_equal(np.unique(np.sort(new_cells, axis=1), axis=0),
                                      np.unique(np.sort(np.asarray(cells), axis=1), axis=0))):
            raise RuntimeError(f"Gmsh's {method} changed the nodes or the connectivity ({tags.size} nodes, "
                               f"{len(new_cells)} cells after, {len(pts)} and {len(cells)} before): "
                               "not a relocation of the same mesh")
        out = np.empty((len(pts), 3))
        out[tags - 1] = np.asarray(coords).reshape(-1, 3)
        gmsh.model.remove()
    finally:
        if not was:
            gmsh.finalize()
    return GmshResult(out[:, : pts.shape[1]].copy(), seconds, method, int(niter))
