"""Normalised mesh data: validate and convert user input once.

A :class:`MeshModel` is built from a :class:`meshio.Mesh` or from ``(points, cells)``
arrays. It holds the coordinates the smoother works on (``(n, 2)`` for planar meshes,
also when stored with a constant ``z``), the smoothed cells concatenated block after
block into one padded connectivity array with integer type codes, and enough
bookkeeping to write the result back in the input's own layout: every other cell
block (lines, vertices, surface facets of a volume mesh) is passed through
unchanged, and so are point, cell and field data and cell sets.

Orientation: the reference cells are positively oriented. For each cell type, if
the signed measures of its cells add up to a negative total (a mesh written
clockwise, or a format whose convention is mirrored), the internal vertex order of
that type is reversed; the connectivity written back is never changed. The total
is used rather than a count of cells because it is robust to folding: the signed
areas of a folded 2D mesh still add up to the area inside its boundary.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numba import prange

from . import cells as ct
from ._jit import njit_parallel
from .cells import BY_VERTEX_COUNT, HEX_RULES, HIGHER_ORDER
from .errors import InvalidMeshError, LocalsmoothWarning, UnsupportedCellTypeError
from .numbering import bounds, morton_keys, morton_order


@dataclass(frozen=True)
class Block:
    """One smoothed cell block: its position among the input blocks and its cells."""

    index: int  # position in the input's list of cell blocks
    cell_type: str  # meshio name
    start: int  # first internal cell index
    stop: int


@dataclass(frozen=True, eq=False)
class MeshModel:
    """Validated mesh in the form the smoother uses."""

    points: np.ndarray  # (n, dim) float64
    dim: int
    conn: np.ndarray  # (n_cells, max_v) int64, internal orientation, -1 padded
    ctype: np.ndarray  # (n_cells,) int64 codes
    blocks: tuple[Block, ...]
    lower_dim_nodes: np.ndarray  # bool (n,): nodes of pass-through cells
    source: Any = None  # the meshio.Mesh it came from, if any
    z: np.ndarray | None = None  # z column of a planar mesh given with 3 coordinates
    point_shape: tuple[int, int] = (0, 0)  # shape of the input points
    flipped: tuple[str, ...] = ()
    warnings: tuple[str, ...] = field(default=())
    #: per cell and local facet, the cells in the internal numbering (``cell_order``) and
    #: this model's orientation: the other cell on the facet (its internal number), or
    #: NO_NEIGHBOUR / SHARED (:func:`localsmooth.incidence.facet_neighbours`); None for a
    #: mesh too small for the compiled form (``incidence.use_compiled``)
    facet_neighbours: np.ndarray | None = None
    #: ``sum_q sigma_q det S_q`` of every cell in the internal numbering (row ``i``: cell
    #: ``cell_order[i]``), for the points in their frame (:func:`frame`): each cell's
    #: signed measure, as the orientation found it
    cell_measures: np.ndarray | None = None
    #: the internal numbering (:mod:`localsmooth.numbering`): the points sorted along a
    #: Z-order curve (:func:`localsmooth.numbering.morton_order`), and the cells by their
    #: nodes' places in that order
    node_order: np.ndarray | None = None
    cell_order: np.ndarray | None = None
    #: the cells in that numbering (:class:`Internal`), if kept (``keep_internal``)
    internal: "Internal | None" = None

    @property
    def n_points(self) -> int:
        return self.points.shape[0]

    @property
    def n_cells(self) -> int:
        return self.conn.shape[0]

    def describe_cell(self, c: int) -> str:
        """Readable name of internal cell ``c``: type, index within its block, block."""
        for b in self.blocks:
            if b.start <= c < b.stop:
                return f"{b.cell_type} {c - b.start} (cell block {b.index})"
        raise IndexError(c)

    def full_points(self, points2: np.ndarray) -> np.ndarray:
        """Coordinates in the input's layout (the constant ``z`` restored)."""
        if self.dim == 2 and self.point_shape[1] == 3:
            out = np.empty((points2.shape[0], 3))
            out[:, :2] = points2
            out[:, 2] = self.z
            return out
        return np.array(points2, dtype=float, copy=True)


def _is_block(b) -> bool:
    if hasattr(b, "type") and hasattr(b, "data"):
        return True
    return isinstance(b, (tuple, list)) and len(b) == 2 and isinstance(b[0], str)


def _as_blocks(cells, dim_hint):
    """Normalise the accepted forms of ``cells`` into a list of (type, array);
    ``dim_hint()``: the dimension a bare array's cells are taken to have."""
    if isinstance(cells, dict):
        return [(str(k), v) for k, v in cells.items()]
    if isinstance(cells, (list, tuple)) and len(cells) > 0 and all(_is_block(b) for b in cells):
        return [(str(b.type), b.data) if hasattr(b, "type") else (b[0], b[1]) for b in cells]
    try:
        arr = np.asarray(cells)
    except ValueError:
        arr = np.empty(0)
    if arr.ndim != 2:
        raise InvalidMeshError(
            "cells must be a 2D integer array of one cell type, a dict {cell_type: array} or a "
            f"list of (cell_type, array) blocks; got an array of shape {arr.shape}"
        )
    table = BY_VERTEX_COUNT[2 if dim_hint() == 2 else 3]
    if arr.shape[1] not in table:
        raise UnsupportedCellTypeError(
            f"cannot infer the cell type of {arr.shape[1]}-vertex cells in {dim_hint()}D; "
            "pass cells as a dict {cell_type: array}"
        )
    return [(table[arr.shape[1]], arr)]


def build_model(points, cells, *, hex_rule: str = "corner", source=None, name: str | None = None,
                keep_internal: bool = False) -> MeshModel:
    """Validate ``points`` and ``cells`` and build a :class:`MeshModel`.

    ``cells`` may be a 2D array of one cell type (inferred from its width), a dict
    ``{meshio type: array}``, a list of ``(type, array)`` pairs or meshio CellBlocks.
    ``name`` (a file name, say) prefixes error messages. ``keep_internal``: keep the
    cells in the internal numbering, with their incidence, that the orientation builds
    (:attr:`MeshModel.internal`: the smoother takes them over).
    """
    where = f"{name}: " if name else ""
    if hex_rule not in HEX_RULES:
        raise ValueError(f"hex_rule must be one of {HEX_RULES}, got {hex_rule!r}")
    try:
        pts = np.asarray(points, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidMeshError(f"{where}points are not numeric: {exc}") from None
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise InvalidMeshError(f"{where}points must have shape (n, 2) or (n, 3), got {pts.shape}")
    if pts.shape[0] == 0:
        raise InvalidMeshError(f"{where}the mesh is empty: it has no points")
    # if the sum is finite, every coordinate is (one pass, no mask); else the rows are checked
    bad = () if np.isfinite(np.sum(pts)) else np.flatnonzero(~np.all(np.isfinite(pts), axis=1))
    if len(bad):
        raise InvalidMeshError(
            f"{where}{bad.size} point(s) have NaN or infinite coordinates, first: "
            + ", ".join(f"node {i} {pts[i].tolist()}" for i in bad[:5])
        )
    n = pts.shape[0]
    # a bare array's cells: no volume cells in a plane
    blocks = _as_blocks(cells, lambda: 2 if _planar(pts) or _plane_normal(pts) is not None else 3)
    if not blocks or all(np.size(b[1]) == 0 for b in blocks):
        raise InvalidMeshError(f"{where}the mesh is empty: it has no cells")
    types_present = [t for t, _ in blocks]
    for t in types_present:
        if t in HIGHER_ORDER:
            raise UnsupportedCellTypeError(
                f"{where}cell type {t!r} is higher order; only linear cells are smoothed "
                f"({', '.join(ct.MESHIO_TYPES)})"
            )
    dims = {t: _cell_dim(t) for t in types_present}
    unknown = [t for t in dims if dims[t] is None]
    if unknown:
        raise UnsupportedCellTypeError(
            f"{where}unknown cell type(s) {', '.join(map(repr, unknown))} (meshio names are expected); "
            f"smoothed: {', '.join(ct.MESHIO_TYPES)}; passed through: vertex and line cells, and "
            "triangle and quad facets of a volume mesh"
        )
    has3 = any(t in ("tetra", "hexahedron", "wedge", "pyramid") for t in types_present)
    has2 = any(t in ("triangle", "quad") for t in types_present)
    if not (has2 or has3):
        raise UnsupportedCellTypeError(
            f"{where}no cell type that can be smoothed: the mesh has {sorted(set(types_present))}; "
            f"supported: {', '.join(ct.MESHIO_TYPES)}"
        )
    dim = 3 if has3 else 2
    smooth_types = ("tetra", "hexahedron", "wedge", "pyramid") if dim == 3 else ("triangle", "quad")
    msgs = []
    z = None
    if dim == 3 and pts.shape[1] != 3:
        raise InvalidMeshError(f"{where}volume cells need 3D points, got shape {pts.shape}")
    if dim == 2 and pts.shape[1] == 3:
        if not _planar(pts):
            zr = float(np.ptp(pts[:, 2]))
            normal = _plane_normal(pts)
            if normal is not None:
                raise InvalidMeshError(
                    f"{where}the surface mesh lies in a plane, but not in a z = const plane (its normal is "
                    f"({', '.join(f'{c:.3g}' for c in normal)}), z varies by {zr:.3g}); only meshes in a "
                    "z = const plane are smoothed as 2D meshes: rotate it into one"
                )
            raise InvalidMeshError(
                f"{where}the surface mesh is not planar (z varies by {zr:.3g}); only planar 2D "
                "meshes (constant z) and volume meshes are smoothed"
            )
        z = pts[:, 2].copy()
    xy = np.ascontiguousarray(pts[:, :dim]) if dim == 2 else np.ascontiguousarray(pts)

    type_parts, refs, passed = [], [], []
    lower = np.zeros(n, bool)  # the nodes of pass-through cells
    start = 0
    max_v = max(ct.N_VERTS[ct.MESHIO_TYPES[t]] for t in types_present if t in smooth_types)
    n_rows = sum(np.shape(d)[0] for t, d in blocks if t in smooth_types and np.ndim(d) == 2)
    conn = np.empty((n_rows, max_v), np.int64)  # filled block by block by _pack_cells
    for bi, (t, data) in enumerate(blocks):
        arr = np.asarray(data)
        if arr.size == 0:
            continue
        if arr.ndim != 2 or not np.issubdtype(arr.dtype, np.integer):
            if arr.ndim == 2 and np.issubdtype(arr.dtype, np.floating) and np.all(arr == np.round(arr)):
                arr = arr.astype(np.int64)
            else:
                raise InvalidMeshError(
                    f"{where}cell block {bi} ({t}) must be a 2D integer array, got {arr.dtype} {arr.shape}"
                )
        arr = np.ascontiguousarray(arr, dtype=np.int64)
        smoothed = t in smooth_types
        code = ct.MESHIO_TYPES.get(t, -1)
        if smoothed and arr.shape[1] != ct.N_VERTS[code]:
            raise InvalidMeshError(f"{where}cell block {bi} ({t}) has {arr.shape[1]} vertices per cell, "
                                   f"expected {ct.N_VERTS[code]}")
        if smoothed:
            status = pack_cells(arr, n, conn, start)  # 2 x (indices out of range) + (a node repeats)
            n_bad = int((status >> 1).sum())
            repeats = (status & 1).astype(bool)
        else:
            out_of_range = (arr < 0) | (arr >= n)
            n_bad = int(out_of_range.sum())
            lower[arr[~out_of_range]] = True
        if n_bad:
            ci = int(np.flatnonzero((arr < 0).any(axis=1) | (arr >= n).any(axis=1))[0])
            k = int(np.flatnonzero((arr[ci] < 0) | (arr[ci] >= n))[0])
            raise InvalidMeshError(
                f"{where}{n_bad} node index(es) out of range [0, {n}) in cell block {bi} "
                f"({t}); first: cell {ci} vertex {k} is {arr[ci, k]}"
            )
        if not smoothed:
            passed.append((bi, t, arr))
            continue
        rep = np.flatnonzero(repeats)
        if rep.size:
            raise InvalidMeshError(
                f"{where}{rep.size} degenerate {t} cell(s) repeat a node, first: "
                + ", ".join(f"cell {c} {arr[c].tolist()}" for c in rep[:5])
                + f" (cell block {bi})"
            )
        if code == ct.HEX and hex_rule == "bound":
            code = ct.HEX_BOUND
        type_parts.append(np.full(arr.shape[0], code, np.int64))
        refs.append(Block(bi, t, start, start + arr.shape[0]))
        start += arr.shape[0]
    conn = conn[:start]
    ctype = type_parts[0] if len(type_parts) == 1 else np.concatenate(type_parts)
    msgs += _passed_through(passed, dims, dim, conn, ctype)

    keys = morton_keys(xy)
    node_order = morton_order(xy, keys)
    types = np.array(sorted({int(part[0]) for part in type_parts}), np.int64)  # one code per block
    conn, flipped, orient_msgs, cell_order, nbr, measures, internal = _orient(xy, conn, ctype, dim, node_order, types)
    used = np.zeros(n, bool)  # the nodes of smoothed cells
    if internal.incidence is not None:
        used[node_order] = np.diff(internal.incidence[0]) > 0
    else:
        used[conn[conn >= 0]] = True
    n_unused = int(n - used.sum() - (lower & ~used).sum())
    if n_unused > 0:
        idx = np.flatnonzero(~used & ~lower)
        msgs.append(f"{n_unused} point(s) are used by no cell and stay where they are, first: {idx[:5].tolist()}")
    n_shared, ids = _shared_coordinates(xy, np.flatnonzero(used), (keys, node_order))
    del keys
    if n_shared:
        msgs.append(f"{n_shared} coordinate(s) are shared by several points, first points: {ids[:6].tolist()}")
    msgs += orient_msgs
    for m in msgs:
        warnings.warn(where + m, LocalsmoothWarning, stacklevel=3)

    model = MeshModel(
        points=xy, dim=dim, conn=conn, ctype=ctype, blocks=tuple(refs), lower_dim_nodes=lower,
        source=source, z=z, point_shape=pts.shape,
        flipped=tuple(flipped), warnings=tuple(msgs), facet_neighbours=nbr,
        cell_measures=measures, node_order=node_order, cell_order=cell_order,
        internal=internal if keep_internal else None,
    )
    return model


_CELL_DIMS = {"vertex": 0, "line": 1, "triangle": 2, "quad": 2, "polygon": 2,
              "tetra": 3, "hexahedron": 3, "wedge": 3, "pyramid": 3}


@njit_parallel
def _pack_cells(arr, n, out, start, status):
    """Copies the cells ``arr`` into the rows of ``out`` from ``start`` on (``-1``
    padded) and gives each cell's status: twice its node indices outside ``[0, n)``,
    plus one if it lists a node twice."""
    m, w = arr.shape
    for c in prange(m):
        s = 0
        for j in range(w):
            v = arr[c, j]
            if v < 0 or v >= n:
                s += 2
            for i in range(j):
                if arr[c, i] == v:
                    s |= 1
            out[start + c, j] = v
        for j in range(w, out.shape[1]):
            out[start + c, j] = -1
        status[c] = s


def pack_cells(arr: np.ndarray, n: int, out: np.ndarray, start: int) -> np.ndarray:
    """Copy the cells ``arr`` into the rows of ``out`` from ``start`` on (``-1`` padded)
    and give each cell's status: twice its node indices outside ``[0, n)``, plus one if
    it lists a node twice; compiled for :func:`localsmooth.incidence.use_compiled`
    sizes, by NumPy otherwise."""
    from .incidence import use_compiled

    m, w = arr.shape
    if use_compiled(m):
        status = np.empty(m, np.int64)
        _pack_cells(arr, n, out, start, status)
        return status
    out[start:start + m, :w] = arr
    out[start:start + m, w:] = -1
    status = 2 * ((arr < 0) | (arr >= n)).sum(axis=1)
    for j in range(w):
        for i in range(j):
            status |= arr[:, i] == arr[:, j]
    return status.astype(np.int64)


def _cell_dim(t: str):
    """Topological dimension of the meshio cell type ``t``, ``None`` if it is unknown."""
    if t in _CELL_DIMS:
        return _CELL_DIMS[t]
    if t.startswith("polyhedron"):
        return 3
    try:
        from meshio._mesh import topological_dimension
    except ImportError:  # pragma: no cover - meshio moved its table
        return None
    return topological_dimension.get(t)


def _passed_through(passed, dims, dim, conn, ctype):
    """Messages on the pass-through blocks ``(index, type, cells)`` that are not what a
    pass-through block is meant to be (vertices and lines, or in a volume mesh
    triangle and quad faces of its cells): they are not smoothed, their nodes held."""
    msgs = []
    held = "their nodes are held in place unless fix_lower_dim=False"
    faces = None
    for bi, t, arr in passed:
        d = dims[t]
        if d <= 1:
            continue
        if dim == 3 and t in ("triangle", "quad") and arr.shape[1] == (3 if t == "triangle" else 4):
            if faces is None:
                from .cells import facets

                faces = _row_keys(np.sort(facets(conn, ctype)[0], axis=1))
            own = np.full((arr.shape[0], 4), -1, np.int64)
            own[:, 4 - arr.shape[1]:] = np.sort(arr, axis=1)  # -1 padding first, as in the sorted faces
            stray = np.flatnonzero(~np.isin(_row_keys(own), faces))
            if stray.size:
                msgs.append(
                    f"{stray.size} of the {arr.shape[0]} {t} cell(s) of cell block {bi} are not faces of the "
                    "volume cells, first: " + ", ".join(f"cell {c} {arr[c].tolist()}" for c in stray[:5])
                    + f"; surface cells of a volume mesh are passed through, not smoothed, and {held}"
                )
            continue
        smoothed = "triangle and quad" if dim == 2 else "tetra, hexahedron, wedge and pyramid"
        msgs.append(
            f"{arr.shape[0]} {t} cell(s) (cell block {bi}) are not smoothed: a {dim}D mesh smooths only "
            f"{smoothed} cells; {held}"
        )
    return msgs


def _row_keys(a):
    """One comparable value per row of the integer array ``a``."""
    a = np.ascontiguousarray(a, dtype=np.int64)
    return a.view(np.dtype((np.void, 8 * a.shape[1]))).ravel()


def _shared_coordinates(xy, idx, morton=None):
    """Number of distinct coordinates that several of the points ``idx`` share, and
    those points (ascending): a lexicographic sort and a comparison of neighbours.
    ``morton``: the points' ``(keys, order)`` of :func:`morton_keys`, if known; points of
    one coordinate have one key, so only the runs of equal keys in that order are
    compared then."""
    if morton is not None:
        keys, order = morton
        ks = keys[order]
        eq = ks[1:] == ks[:-1]
        if not eq.any():
            return 0, np.zeros(0, np.int64)
        run = np.zeros(len(ks), bool)
        run[1:] |= eq
        run[:-1] |= eq
        candidate = np.zeros(len(ks), bool)
        candidate[order[run]] = True
        idx = idx[candidate[idx]]
    v = xy[idx]
    # sorted by x first: points of distinct x (most meshes) share no coordinates
    by_x = np.argsort(v[:, 0], kind="stable")
    sx = v[by_x, 0]
    eq = sx[1:] == sx[:-1]
    if not eq.any():
        return 0, np.zeros(0, np.int64)
    run = np.zeros(len(sx), bool)
    run[1:] |= eq
    run[:-1] |= eq
    idx, v = idx[np.sort(by_x[run])], v[np.sort(by_x[run])]  # the points whose x another point has
    order = np.lexsort(v.T[::-1])
    s = v[order]
    same = np.all(s[1:] == s[:-1], axis=1)  # row k+1 repeats row k
    if not same.any():
        return 0, np.zeros(0, np.int64)
    member = np.zeros(len(s), bool)
    member[1:] |= same
    member[:-1] |= same
    starts = same & ~np.concatenate(([False], same[:-1]))  # first repeat of each coordinate
    return int(starts.sum()), np.sort(idx[order[member]])


def _planar(pts) -> bool:
    if pts.shape[1] == 2:
        return True
    lo, hi = bounds(pts)  # one pass over the rows, not one per column
    span = hi - lo
    extent = max(float(span[0]), float(span[1]), 1e-300)
    return float(span[2]) <= 1e-10 * extent


def _plane_normal(pts):
    """Unit normal of the plane that the 3D points ``pts`` lie in (within the
    tolerance of :func:`_planar`), or ``None`` if there is none."""
    if pts.shape[1] != 3 or pts.shape[0] < 3:
        return None
    centred = pts - pts.mean(axis=0)
    extent = max(float(np.ptp(pts, axis=0).max()), 1e-300)
    normal = np.linalg.eigh(centred.T @ centred)[1][:, 0]  # the direction of least spread
    if float(np.abs(centred @ normal).max()) > 1e-10 * extent:
        return None
    if normal[int(np.argmax(np.abs(normal)))] < 0:
        normal = -normal
    return np.where(np.abs(normal) < 1e-12, 0.0, normal) + 0.0  # no -0 in messages


def frame(points) -> tuple[np.ndarray, float]:
    """The internal frame of a mesh: ``x_internal = (x - shift) / scale``, with ``scale``
    the power of two nearest the mesh's extent and ``shift`` zero unless the mesh lies far
    from the origin (then its centre, rounded to a multiple of ``scale``). Both steps are
    exact in floating point (a power-of-two division, and the subtraction of nearby
    numbers), so a mesh in its frame is the same mesh at unit size: results do not depend
    on the mesh's scale or position, and the kernels never meet sizes near over- or
    underflow."""
    pts = np.asarray(points, dtype=np.float64)
    lo, hi = bounds(pts)
    extent = float(np.max(hi - lo, initial=0.0))
    if not (np.isfinite(extent) and extent > 0.0):
        return np.zeros(pts.shape[1]), 1.0
    scale = float(np.ldexp(1.0, int(np.round(np.log2(extent)))))
    centre = 0.5 * (lo + hi)
    shift = np.round(centre / scale) * scale if np.abs(centre).max() > 4.0 * extent else np.zeros(pts.shape[1])
    return shift, scale


class Internal(NamedTuple):
    """The cells in the internal numbering (:mod:`localsmooth.numbering`): row ``i`` of
    ``conn`` is cell ``cell_order[i]`` of the model, node ``j`` is node
    ``node_order[j]``, with the model's orientation; ``incidence`` its ``(node_ptr,
    node_cell, node_corner)`` (:func:`localsmooth.incidence.node_cells`), ``None`` for a
    small mesh."""

    conn: np.ndarray
    ctype: np.ndarray
    incidence: tuple | None


def _orient(xy, conn, ctype, dim, node_order, types=None):
    """Orient the cells consistently per connected component, each component with a
    positive signed measure (:mod:`localsmooth.orientation`), working in the internal
    numbering (the cells sorted by their nodes' places in ``node_order``, so that a
    mesh numbered at random costs no more than one numbered row by row). Returns the
    connectivity (the model's cell order, the internal orientation), the names of the
    types with reversed cells, messages for the user, the cell order, the facet
    neighbours (internal numbering; ``None`` for a small mesh), the signed measures (in
    the frame of ``xy``, the internal cell order) and the :class:`Internal` cells.
    ``types``: the type codes present, ascending, if known (else counted)."""
    from .incidence import facet_neighbours, node_cells, use_compiled
    from .metric.evaluate import evaluate_measures
    from .numbering import cell_order_by_counting, cell_order_by_sorting, framed_points, renumbered_cells
    from .orientation import apply, orient

    m = conn.shape[0]
    n = xy.shape[0]
    if types is None:
        types = ct.types_present(ctype)
    fam = ct.family(dim, types)
    rank = np.empty_like(node_order)
    rank[node_order] = np.arange(n)
    large = use_compiled(m)
    cell_order = cell_order_by_counting(conn, rank) if large else cell_order_by_sorting(conn, rank)
    conn_i, ctype_i = renumbered_cells(conn, ctype, cell_order, rank)
    shift, scale = frame(xy)
    x_i = framed_points(xy, node_order, shift, scale, dim)  # signs of determinants at any scale
    vals = evaluate_measures(x_i, conn_i, ctype_i, dim, fam, types)
    incidence = node_cells(conn_i, ctype_i, n) if large else None  # small meshes: by sorting
    neighbours = None if incidence is None else facet_neighbours(conn_i, ctype_i, incidence, types)
    o = orient(conn_i, ctype_i, vals.det_sum, neighbours=neighbours)
    nbr = None if neighbours is None else neighbours[0]
    msgs = []
    if o.n_mixed:
        msgs.append(f"{o.n_mixed} cell(s) are written in the reverse vertex order of their neighbours; they are "
                    "reoriented internally (the connectivity written back is unchanged)")
    if o.n_components > 1 and 0 < o.n_turned < o.n_components:
        msgs.append(f"{o.n_turned} of {o.n_components} connected parts of the mesh are written with the opposite "
                    "orientation; they are reoriented internally (the connectivity written back is unchanged)")
    if o.conflicts:
        msgs.append(f"the cells cannot all be oriented consistently ({o.conflicts} shared facet(s) disagree "
                    "whatever the orientation): the mesh is not orientable")
    if o.flip.any():
        conn_i = apply(conn_i, ctype_i, o.flip)
        flip = np.zeros(m, bool)
        flip[cell_order[o.flip]] = True
        conn = apply(conn, ctype, flip)
        vals = evaluate_measures(x_i, conn_i, ctype_i, dim, fam, types)
        if nbr is not None:  # the reversed cells' facets and corners are numbered anew
            incidence = node_cells(conn_i, ctype_i, n)
            nbr = facet_neighbours(conn_i, ctype_i, incidence, types)[0]
    if ct.HEX in types or ct.HEX_BOUND in types:  # hexahedra written in another node order
        msgs += _twisted_hexahedra(ctype_i, vals)
    flipped = sorted({ct.NAMES[int(t)] for t in np.unique(ctype_i[o.flip])})
    return conn, flipped, msgs, cell_order, nbr, vals.det_sum, Internal(conn_i, ctype_i, incidence)


def _twisted_hexahedra(ctype, vals) -> list:
    """The message on hexahedra with corners of both orientations, if more than half of
    them have some: their nodes are probably in another order than VTK's."""
    hexes = (ctype == ct.HEX) | (ctype == ct.HEX_BOUND)
    twisted = hexes & (vals.n_inverted > 0) & (vals.n_inverted < ct.TABLES.n_q[ctype])
    if hexes.any() and twisted.sum() > 0.5 * hexes.sum():
        return [f"{int(twisted.sum())} of {int(hexes.sum())} hexahedra have corners of both orientations: "
                "their nodes are probably not in VTK's order (nodes 0-1-2-3 around the bottom face, "
                "4-5-6-7 above them in the same order)"]
    return []


def from_meshio(mesh, *, hex_rule: str = "corner", name: str | None = None, keep_internal: bool = False) -> MeshModel:
    """Build a :class:`MeshModel` from a :class:`meshio.Mesh`."""
    return build_model(mesh.points, mesh.cells, hex_rule=hex_rule, source=mesh, name=name,
                       keep_internal=keep_internal)


def cell_data_arrays(model: MeshModel, values: np.ndarray, fill=np.nan) -> list:
    """Per-block list of arrays (meshio ``cell_data`` layout) from internal per-cell values."""
    src = model.source
    out = []
    by_index = {b.index: b for b in model.blocks}
    for i, blk in enumerate(src.cells):
        b = by_index.get(i)
        if b is None:
            out.append(np.full(len(blk.data), fill, dtype=np.asarray(values).dtype if fill is not np.nan else float))
        else:
            out.append(np.asarray(values[b.start:b.stop]))
    return out


def result_mesh(model: MeshModel, points, report, share: bool = False):
    """The input's meshio mesh with new ``points`` and the quality cell data of ``report``
    (everything else kept: cells, point, cell and field data, point and cell sets). The
    cells and point data are copies, unless ``share`` (a caller that has no further use
    for the input mesh, such as the command line: 2 x 10^6 triangles' cells are 48 MB)."""
    import meshio

    src = model.source
    cell_data = {k: list(v) for k, v in src.cell_data.items()}
    cell_data["quality"] = cell_data_arrays(model, report.cell_q_theta)
    cell_data["quality_shape"] = cell_data_arrays(model, report.cell_q0)
    cell_data["det_min"] = cell_data_arrays(model, report.cell_det_min)
    return meshio.Mesh(
        points,
        [meshio.CellBlock(b.type, b.data if share else b.data.copy()) for b in src.cells],
        point_data={k: np.asarray(v) if share else np.array(v, copy=True) for k, v in src.point_data.items()},
        cell_data=cell_data,
        field_data=dict(src.field_data),
        point_sets={k: np.array(v, copy=True) for k, v in getattr(src, "point_sets", {}).items()},
        cell_sets={k: [_copy_set(a) for a in v] for k, v in getattr(src, "cell_sets", {}).items()},
        gmsh_periodic=getattr(src, "gmsh_periodic", None),
        info=getattr(src, "info", None),
    )


def _copy_set(a):
    """A copy of one block's entry of a cell set; meshio's Gmsh reader stores None for
    the blocks that have no such entry (bounding entities of points), kept as None."""
    return None if a is None else np.array(a, copy=True)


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
