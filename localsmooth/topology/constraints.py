"""Constraint classes of nodes and the boundary geometry sliding nodes follow.

Classes (per node): ``interior`` (free), ``curve`` (2D boundary node, slides along
the boundary polyline), ``surface`` (3D boundary node, slides on the boundary
triangulation of its patch), ``ridge`` (3D node on a feature edge, slides along the
ridge polyline), ``corner`` (fixed), ``analytic`` (slides on a user shape),
``fixed`` (held by the user, by a fixed boundary, or as a node of a pass-through
cell).

Classification from the boundary facets and the feature angle: a 2D boundary node
where the boundary turns by more than the angle, or where other than two boundary
edges meet, is a corner. In 3D a boundary edge is a ridge when the normals of its
two faces differ by more than the angle (or when other than two boundary faces
share it); ridge nodes with other than two ridge edges are corners. Facets between
cells of different regions (material interfaces) count as boundary facets, so
regions keep their shapes.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..cells import facets
from .boundary import boundary_facets, facet_nodes

#: constraint kind of a moving node in the sweep (``Constraints.kind``): unconstrained (an
#: interior node, moving in every direction), or sliding on a
#: polyline, a surface triangulation, an analytic shape or a Python projector
UNCONSTRAINED, POLYLINE, SURFACE, ANALYTIC, CALLABLE = 0, 1, 2, 3, 4


class Constraints(NamedTuple):
    kind: np.ndarray  # (n,) int64 constraint class of each (internal) node
    loc: np.ndarray  # (n,) int64 current segment / triangle / shape of the node (updated)
    gx: np.ndarray  # (n, 3) original coordinates, the geometry sliding nodes stay on
    seg: np.ndarray  # (ns, 2) polyline segments (node ids)
    node_seg_ptr: np.ndarray  # CSR node -> segments
    node_seg: np.ndarray
    corner: np.ndarray  # (n,) bool: a polyline walk never passes these nodes
    tri: np.ndarray  # (nt, 3) boundary triangles (node ids)
    tri_patch: np.ndarray  # (nt,) surface patch of each triangle
    node_tri_ptr: np.ndarray  # CSR node -> triangles
    node_tri: np.ndarray
    shape_kind: np.ndarray  # (nsh,) geometry codes
    shape_par: np.ndarray  # (nsh, 10) parameters


CLASS_NAMES = ("interior", "curve", "surface", "ridge", "corner", "analytic", "fixed")
DEFAULT_FEATURE_ANGLE = 30.0


def interface_facets(conn, ctype, regions):
    """Facets between two cells of different regions (one copy, first cell's orientation)."""
    f, owner = facets(conn, ctype)
    n = int(conn.max()) + 2
    srt = np.sort(f, axis=1)
    if f.shape[1] == 2:
        key = srt[:, 0] * n + srt[:, 1]
        order = np.argsort(key, kind="stable")
        ks = key[order]
        same = ks[1:] == ks[:-1]
    else:
        order = np.lexsort(srt.T[::-1])
        ks = srt[order]
        same = np.all(ks[1:] == ks[:-1], axis=1)
    i = np.flatnonzero(same)
    a, b = order[i], order[i + 1]
    diff = regions[owner[a]] != regions[owner[b]]
    return f[a[diff]]


def _csr(items: np.ndarray, n: int):
    """CSR node -> row ids for an (m, k) array of node ids (-1 ignored)."""
    rows = np.repeat(np.arange(items.shape[0]), items.shape[1])
    nodes = items.ravel()
    keep = nodes >= 0
    rows, nodes = rows[keep], nodes[keep]
    order = np.argsort(nodes, kind="stable")
    ptr = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(nodes, minlength=n), out=ptr[1:])
    return ptr, np.ascontiguousarray(rows[order], dtype=np.int64)


def _edge_corners(points, seg, n, angle_deg, on_curve):
    """Corners of a polyline network: nodes with other than two segments, or turning
    by more than the angle."""
    count = np.bincount(seg.ravel(), minlength=n)
    corner = on_curve & (count != 2)
    ptr, rows = _csr(seg, n)
    cosmax = np.cos(np.radians(angle_deg))
    two = np.flatnonzero(on_curve & (count == 2))
    for v in two:
        s1, s2 = rows[ptr[v]:ptr[v + 1]]
        d1 = points[seg[s1, 1]] - points[seg[s1, 0]]
        d2 = points[seg[s2, 1]] - points[seg[s2, 0]]
        # orient both along the path through v: into v, then out of v
        if seg[s1, 1] != v:
            d1 = -d1
        if seg[s2, 0] != v:
            d2 = -d2
        c = d1 @ d2 / (np.linalg.norm(d1) * np.linalg.norm(d2))
        if c < cosmax:
            corner[v] = True
    return corner


def build_constraints(points, conn, ctype, dim, movable, *, slide, feature_angle=DEFAULT_FEATURE_ANGLE,
                      regions=None, shapes=(), shape_nodes=(), callable_nodes=(), detect_boundary=True,
                      facets_of_boundary=None):
    """Constraint arrays (internal numbering) and the class name of every node.

    ``movable``: nodes that are not held (not user-fixed, not of pass-through
    cells, used by a cell). ``slide``: boundary nodes slide (else they are fixed).
    ``shapes``/``shape_nodes``: analytic shapes and the boolean masks of the nodes
    attached to each; ``callable_nodes``: masks of nodes bound to Python projectors;
    ``facets_of_boundary``: ``(boundary, nonmanifold)`` facets of
    :func:`~localsmooth.topology.boundary.boundary_facets` if already computed.
    Returns ``(Constraints, class_index (n,) into CLASS_NAMES)``.
    """
    n = points.shape[0]
    gx = np.zeros((n, 3))
    gx[:, :dim] = points
    if facets_of_boundary is None:
        bf, _, bad = boundary_facets(conn, ctype)
    else:
        bf, bad = facets_of_boundary
    parts = [bf, bad]
    if regions is not None:
        parts.append(interface_facets(conn, ctype, regions))
    allf = np.concatenate(parts)
    on_boundary = facet_nodes(n, allf)
    if not detect_boundary:
        on_boundary[:] = False
        allf = allf[:0]
    cls = np.where(movable, 0, 6)
    # held boundary nodes (user-fixed, Gmsh model points, ...) end polylines like corners
    kind = np.zeros(n, np.int64)
    loc = np.zeros(n, np.int64)
    seg = np.zeros((1, 2), np.int64)
    tri = np.zeros((1, 3), np.int64)
    tri_patch = np.zeros(1, np.int64)
    corner = np.zeros(n, bool)
    if dim == 2:
        seg = np.ascontiguousarray(allf[:, :2])
        if slide:
            corner = _edge_corners(gx, seg, n, feature_angle, on_boundary)
    else:
        faces = allf
        is_tri = faces[:, 3] < 0
        tri = np.concatenate([faces[is_tri][:, :3], faces[~is_tri][:, [0, 1, 2]], faces[~is_tri][:, [0, 2, 3]]])
        face_of_tri = np.concatenate([np.flatnonzero(is_tri), np.flatnonzero(~is_tri), np.flatnonzero(~is_tri)])
        if slide:
            seg, corner, tri_patch = _ridges(gx, faces, tri, face_of_tri, feature_angle, on_boundary, n)
    corner |= on_boundary & ~movable
    boundary_movable = on_boundary & movable
    if slide:
        if dim == 2:
            sl = boundary_movable & ~corner
            kind[sl] = POLYLINE
            cls[sl] = 1
        else:
            ridge_node = np.zeros(n, bool)
            ridge_node[seg.ravel()] = True
            ridge_node &= seg.shape[0] > 0
            rn = boundary_movable & ridge_node & ~corner
            sn = boundary_movable & ~ridge_node
            kind[rn] = POLYLINE
            cls[rn] = 3
            kind[sn] = SURFACE
            cls[sn] = 2
        cls[boundary_movable & corner] = 4
    else:
        cls[boundary_movable] = 6
    seg_ptr, seg_rows = _csr(seg, n) if seg.size else (np.zeros(n + 1, np.int64), np.zeros(1, np.int64))
    tri_ptr, tri_rows = _csr(tri, n)
    poly = kind == POLYLINE
    loc[poly] = seg_rows[seg_ptr[np.flatnonzero(poly)]]
    surf = kind == SURFACE
    loc[surf] = tri_rows[tri_ptr[np.flatnonzero(surf)]]
    shape_kind = np.zeros(max(1, len(shapes)), np.int64)
    shape_par = np.zeros((max(1, len(shapes)), 10))
    for j, (shape, mask) in enumerate(zip(shapes, shape_nodes)):
        code, par = shape.pack()
        shape_kind[j] = code
        shape_par[j] = par
        sel = mask & movable
        kind[sel] = ANALYTIC
        loc[sel] = j
        cls[sel] = 5
    for mask in callable_nodes:
        sel = mask & movable
        kind[sel] = CALLABLE
        cls[sel] = 5
    con = Constraints(kind, loc, gx, np.ascontiguousarray(seg, dtype=np.int64), seg_ptr, seg_rows, corner,
                      np.ascontiguousarray(tri, dtype=np.int64), np.ascontiguousarray(tri_patch, dtype=np.int64),
                      tri_ptr, tri_rows, shape_kind, shape_par)
    return con, cls


def _ridges(gx, faces, tri, face_of_tri, angle_deg, on_boundary, n):
    """Ridge segments, corner nodes and the surface patch of every triangle."""
    # face normals (quads: cross product of the diagonals)
    is_tri = faces[:, 3] < 0
    a, b, c = gx[faces[:, 0]], gx[faces[:, 1]], gx[faces[:, 2]]
    d = np.where(is_tri[:, None], a, gx[np.maximum(faces[:, 3], 0)])
    nrm = np.where(is_tri[:, None], np.cross(b - a, c - a), np.cross(c - a, d - b))
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    # the edges of every face
    edges, owner = [], []
    for k in range(4):
        nxt = np.where(is_tri, (k + 1) % 3, (k + 1) % 4)
        valid = is_tri & (k < 3) | ~is_tri
        idx = np.flatnonzero(valid)
        e = np.column_stack([faces[idx, k], faces[idx, nxt[idx]]])
        edges.append(e)
        owner.append(idx)
    edges = np.concatenate(edges)
    owner = np.concatenate(owner)
    key = np.sort(edges, axis=1)
    kk = key[:, 0] * (n + 1) + key[:, 1]
    order = np.argsort(kk, kind="stable")
    ks = kk[order]
    start = np.r_[0, np.flatnonzero(ks[1:] != ks[:-1]) + 1, ks.size]
    cosmax = np.cos(np.radians(angle_deg))
    ridge = []
    for g in range(start.size - 1):
        mem = order[start[g]:start[g + 1]]
        if mem.size != 2 or nrm[owner[mem[0]]] @ nrm[owner[mem[1]]] < cosmax:
            ridge.append(key[mem[0]])
    seg = np.array(ridge, dtype=np.int64).reshape(-1, 2)
    count = np.bincount(seg.ravel(), minlength=n) if seg.size else np.zeros(n, np.int64)
    corner = (count > 0) & (count != 2)
    # a ridge node whose two ridge edges turn sharply is a corner too
    if seg.size:
        corner |= _edge_corners(gx, seg, n, angle_deg, count == 2) & (count == 2)
    # surface patches: triangles connected across non-ridge edges
    ridge_keys = set((seg[:, 0] * (n + 1) + seg[:, 1]).tolist()) if seg.size else set()
    parent = np.arange(tri.shape[0])

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    tedges = np.concatenate([np.sort(tri[:, [0, 1]], axis=1), np.sort(tri[:, [1, 2]], axis=1),
                             np.sort(tri[:, [2, 0]], axis=1)])
    towner = np.tile(np.arange(tri.shape[0]), 3)
    tk = tedges[:, 0] * (n + 1) + tedges[:, 1]
    order = np.argsort(tk, kind="stable")
    ts = tk[order]
    for j in np.flatnonzero(ts[1:] == ts[:-1]):
        if int(ts[j]) in ridge_keys:
            continue
        ra, rb = find(towner[order[j]]), find(towner[order[j + 1]])
        if ra != rb:
            parent[ra] = rb
    patch = np.array([find(i) for i in range(tri.shape[0])], dtype=np.int64)
    return seg, corner, patch


def constraints_from_entities(points, dim, movable, node_dim, segments, triangles, tri_entity):
    """Constraints from an explicit entity structure (for example a Gmsh model's):
    nodes of entity dimension 0 are corners, of dimension 1 slide on the given
    segments (curves), of dimension 2 in a volume mesh slide on the given triangles,
    grouped into patches by ``tri_entity``; nodes of the mesh dimension are free.
    All arrays are in the internal numbering."""
    n = points.shape[0]
    gx = np.zeros((n, 3))
    gx[:, :dim] = points
    seg = np.ascontiguousarray(np.asarray(segments, np.int64).reshape(-1, 2))
    tri = np.ascontiguousarray(np.asarray(triangles, np.int64).reshape(-1, 3))
    if tri.shape[0] == 0:
        tri = np.zeros((1, 3), np.int64)
        tri_entity = np.zeros(1, np.int64)
    corner = (node_dim == 0) | ((node_dim < dim) & ~movable)
    kind = np.zeros(n, np.int64)
    cls = np.where(movable, 0, 6)
    curve = movable & (node_dim == 1) & (dim >= 2) & (node_dim < dim)
    surf = movable & (node_dim == 2) & (dim == 3)
    kind[curve] = POLYLINE
    kind[surf] = SURFACE
    cls[curve] = 1 if dim == 2 else 3
    cls[surf] = 2
    cls[movable & (node_dim == 0)] = 4
    seg_ptr, seg_rows = _csr(seg, n) if seg.size else (np.zeros(n + 1, np.int64), np.zeros(1, np.int64))
    tri_ptr, tri_rows = _csr(tri, n)
    loc = np.zeros(n, np.int64)
    if curve.any():
        if np.any(np.diff(seg_ptr)[curve] == 0):
            raise ValueError("a node on a curve entity has no segment of that curve")
        loc[curve] = seg_rows[seg_ptr[np.flatnonzero(curve)]]
    if surf.any():
        loc[surf] = tri_rows[tri_ptr[np.flatnonzero(surf)]]
    con = Constraints(kind, loc, gx, seg, seg_ptr, seg_rows, corner, tri,
                      np.ascontiguousarray(tri_entity, dtype=np.int64), tri_ptr, tri_rows,
                      np.zeros(1, np.int64), np.zeros((1, 10)))
    return con, cls
