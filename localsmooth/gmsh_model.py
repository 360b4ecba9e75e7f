"""Smoothing the mesh of the current Gmsh model in place (Gmsh Python API).

Usable right after ``gmsh.model.mesh.generate()``::

    import gmsh, localsmooth.gmsh_model as lsg
    ...
    gmsh.model.mesh.generate(2)
    result = lsg.smooth_model(theta=0.5)

Nodes keep their tags and entity classification. Nodes on model points are
fixed; nodes on model curves slide along the curve's mesh segments, nodes on
model surfaces of a volume mesh on the surface's mesh triangles (never across a
model point, curve or other surface), nodes inside the model's highest-dimension
entities are free. With ``snap=True`` (default) every node on a curve or surface
is finally projected onto the model geometry itself (``gmsh.model.getClosestPoint``),
node by node, keeping a projection only where every cell around the node stays
valid; its parametric coordinates are updated with it.
"""

from __future__ import annotations

import numpy as np

from .errors import UnsupportedCellTypeError
from .driver import SmoothResult, Smoother

#: Gmsh element type codes of the linear cells that are smoothed
GMSH_TYPES = {2: ("triangle", 3), 3: ("quad", 4), 4: ("tetra", 4), 5: ("hexahedron", 8),
              6: ("wedge", 6), 7: ("pyramid", 5)}


def _model_arrays(gmsh, dim):
    tags, coords, _ = gmsh.model.mesh.getNodes()
    tags = np.asarray(tags, dtype=np.int64)
    xyz = np.asarray(coords, dtype=float).reshape(-1, 3)
    dense = np.full(int(tags.max()) + 1, -1, np.int64)
    dense[tags] = np.arange(tags.size)
    cells = {}
    for etype, _etags, enodes in zip(*gmsh.model.mesh.getElements(dim)):
        if int(etype) not in GMSH_TYPES:
            name = gmsh.model.mesh.getElementProperties(int(etype))[0]
            raise UnsupportedCellTypeError(f"Gmsh element type {etype} ({name}) is not a linear cell that "
                                           "localsmooth smooths; generate a first-order mesh")
        name, nv = GMSH_TYPES[int(etype)]
        arr = dense[np.asarray(enodes, dtype=np.int64).reshape(-1, nv)]
        cells[name] = np.vstack([cells[name], arr]) if name in cells else arr
    node_dim = np.full(tags.size, dim, np.int64)
    node_entity = [None] * tags.size
    for edim, etag in gmsh.model.getEntities():
        if edim >= dim:
            continue
        ntags, _, _ = gmsh.model.mesh.getNodes(edim, etag)
        idx = dense[np.asarray(ntags, dtype=np.int64)]
        node_dim[idx] = np.minimum(node_dim[idx], edim)
        for i in idx:
            node_entity[i] = (edim, etag)
    segments, triangles, tri_entity = [], [], []
    for _, ctag in gmsh.model.getEntities(1):
        for etype, _, enodes in zip(*gmsh.model.mesh.getElements(1, ctag)):
            if int(etype) == 1:
                segments.append(dense[np.asarray(enodes, dtype=np.int64).reshape(-1, 2)])
    if dim == 3:
        for _, stag in gmsh.model.getEntities(2):
            for etype, _, enodes in zip(*gmsh.model.mesh.getElements(2, stag)):
                e = dense[np.asarray(enodes, dtype=np.int64)]
                if int(etype) == 2:
                    t = e.reshape(-1, 3)
                elif int(etype) == 3:
                    q = e.reshape(-1, 4)
                    t = np.vstack([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
                else:
                    continue
                triangles.append(t)
                tri_entity.append(np.full(len(t), stag))
    entities = {
        "node_dim": node_dim,
        "segments": np.vstack(segments) if segments else np.zeros((0, 2), np.int64),
        "triangles": np.vstack(triangles) if triangles else np.zeros((0, 3), np.int64),
        "tri_entity": np.concatenate(tri_entity) if tri_entity else np.zeros(0, np.int64),
    }
    return tags, xyz, cells, entities, node_entity


def smooth_model(*, dim: int | None = None, snap: bool = True, **options) -> SmoothResult:
    """Smooth the mesh of the current Gmsh model and write the coordinates back.

    ``dim``: the dimension of the cells to smooth (default: the model's). Other
    options: any :class:`~localsmooth.Options` by name (``theta``, ``target``,
    ``max_iterations``, ...) and ``callback`` / ``snapshot`` as in
    :meth:`localsmooth.Smoother.smooth`. Returns the :class:`~localsmooth.SmoothResult` (before the
    final snap onto the geometry, which the Gmsh model then holds).
    """
    import gmsh

    if dim is None:
        dim = gmsh.model.getDimension()
    tags, xyz, cells, entities, node_entity = _model_arrays(gmsh, dim)
    pts = xyz if dim == 3 else xyz  # planar models keep their z
    run = {k: options.pop(k) for k in ("callback", "snapshot") if k in options}
    sm = Smoother(pts, cells, entities=entities, **{"detect_boundary": False, **options})
    res = sm.smooth(**run)
    new = np.array(res.points, dtype=float)
    if new.shape[1] == 2:
        new = np.column_stack([new, xyz[:, 2]])
    param = [[] for _ in range(tags.size)]
    if snap:
        new, param = _snap(gmsh, sm, new, node_entity)
    for i, tag in enumerate(tags):
        if node_entity[i] is None or node_entity[i][0] == 0:
            if not np.array_equal(new[i], xyz[i]):
                gmsh.model.mesh.setNode(int(tag), new[i].tolist(), [])
            continue
        gmsh.model.mesh.setNode(int(tag), new[i].tolist(), param[i])
    return res


def _snap(gmsh, sm, new, node_entity):
    """Project curve and surface nodes onto the model geometry where that keeps every
    cell valid; returns the coordinates and the nodes' parametric coordinates."""
    dim = sm.model.dim
    snapped = new.copy()
    param = [[] for _ in range(len(new))]
    groups = {}
    for i, ent in enumerate(node_entity):
        if ent is not None and ent[0] >= 1:
            groups.setdefault(ent, []).append(i)
    for (edim, etag), idx in groups.items():
        idx = np.asarray(idx)
        closest, par = gmsh.model.getClosestPoint(edim, etag, new[idx].ravel().tolist())
        snapped[idx] = np.asarray(closest).reshape(-1, 3)
        par = np.asarray(par).reshape(len(idx), -1)
        for k, i in enumerate(idx):
            param[i] = par[k].tolist()
    # undo the projection of the nodes of any cell that it inverts
    for _ in range(10):
        rep = sm.quality(snapped[:, :dim])
        if rep.n_inverted_points == 0:
            break
        bad = np.unique(sm.model.conn[rep.cell_inverted > 0])
        bad = bad[bad >= 0]
        moved = bad[np.any(snapped[bad] != new[bad], axis=1)]
        if moved.size == 0:
            break
        snapped[moved] = new[moved]
        for i in moved:
            ent = node_entity[i]
            param[i] = list(gmsh.model.getParametrization(ent[0], ent[1], new[i].tolist()))
    return snapped, param
