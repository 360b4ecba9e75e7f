"""Small structured meshes for examples, tests and benchmarks."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


def grid_points(nx: int, ny: int, lx: float = 1.0, ly: float = 1.0) -> np.ndarray:
    """``(nx+1)*(ny+1)`` points of a regular grid on ``[0, lx] x [0, ly]``, x fastest."""
    x = np.linspace(0.0, lx, nx + 1)
    y = np.linspace(0.0, ly, ny + 1)
    X, Y = np.meshgrid(x, y)
    return np.column_stack([X.ravel(), Y.ravel()])


def _grid_quads(nx, ny):
    i, j = np.meshgrid(np.arange(nx), np.arange(ny))
    n0 = (j * (nx + 1) + i).ravel()
    return np.column_stack([n0, n0 + 1, n0 + nx + 2, n0 + nx + 1])


def rectangle_quads(nx: int, ny: int, lx: float = 1.0, ly: float = 1.0):
    """Structured quadrilateral mesh: ``(points, quads)``, counter-clockwise cells."""
    return grid_points(nx, ny, lx, ly), _grid_quads(nx, ny)


def rectangle_triangles(nx: int, ny: int, lx: float = 1.0, ly: float = 1.0, pattern: str = "alternate"):
    """Structured triangle mesh: each grid square split in two.

    ``pattern='alternate'`` flips the diagonal in a checkerboard (valence 4 and 8),
    ``'right'`` uses the same diagonal everywhere (valence 6).
    """
    q = _grid_quads(nx, ny)
    if pattern == "right":
        flip = np.zeros(len(q), bool)
    elif pattern == "alternate":
        i, j = np.meshgrid(np.arange(nx), np.arange(ny))
        flip = ((i + j) % 2 == 1).ravel()
    else:
        raise ValueError(f"unknown pattern {pattern!r}")
    a = np.where(flip[:, None], q[:, [0, 1, 3]], q[:, [0, 1, 2]])
    b = np.where(flip[:, None], q[:, [1, 2, 3]], q[:, [0, 2, 3]])
    return grid_points(nx, ny, lx, ly), np.concatenate([a, b])


def graded_quads(n: int = 12, ratio: float = 0.8):
    """Unit-square quads whose column widths shrink geometrically by ``ratio`` from
    left to right (rows uniform): ``(points, quads, widths)``."""
    w = ratio ** np.arange(n)
    x = np.r_[0, np.cumsum(w)] / w.sum()
    p, q = rectangle_quads(n, n)
    p[:, 0] = x[np.rint(p[:, 0] * n).astype(int)]
    return p, q, w / w.sum()


def equilateral_triangles(nx: int, ny: int):
    """Mesh of equilateral triangles with unit edges (rows shifted by half an edge)."""
    rows = []
    for j in range(ny + 1):
        x = np.arange(nx + 1) + 0.5 * (j % 2)
        rows.append(np.column_stack([x, np.full(nx + 1, j * np.sqrt(3) / 2)]))
    pts = np.concatenate(rows)
    tris = []
    for j in range(ny):
        for i in range(nx):
            a = j * (nx + 1) + i
            b, c, d = a + 1, a + nx + 1, a + nx + 2
            if j % 2 == 0:
                tris += [[a, b, c], [b, d, c]]
            else:
                tris += [[a, b, d], [a, d, c]]
    return pts, np.array(tris)


def boundary_mask_rectangle(points: np.ndarray, tol: float = 1e-12) -> np.ndarray:
    """Nodes on the bounding box of ``points``."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    return np.any((np.abs(points - lo) < tol) | (np.abs(points - hi) < tol), axis=1)


def perturb(points: np.ndarray, amplitude: float, fixed: np.ndarray | None = None, seed: int = 0) -> np.ndarray:
    """Copy of ``points`` with free nodes moved uniformly in ``[-amplitude, amplitude]^dim``."""
    rng = np.random.default_rng(seed)
    out = np.array(points, dtype=float, copy=True)
    d = rng.uniform(-amplitude, amplitude, out.shape)
    if fixed is not None:
        d[fixed] = 0.0
    return out + d


def plate_with_hole(n_around: int = 48, n_radial: int = 12, radius: float = 0.3, jitter: float = 0.35, seed: int = 7):
    """Mixed triangle/quad mesh of the square ``[-1, 1]^2`` with a central circular hole.

    Rings of ``n_around`` nodes run from the hole (``radius``) to the square; the inner
    half of the rings is split into triangles, the outer half kept as quads. Interior
    nodes are moved at random by up to ``jitter`` times the local spacing (seeded),
    keeping every cell valid. Returns ``(points (n, 2), {'triangle': ..., 'quad': ...},
    boundary lines (m, 2))``.
    """
    if n_around % 4:
        raise ValueError("n_around must be a multiple of 4")
    th = 2 * np.pi * np.arange(n_around) / n_around
    circle = radius * np.column_stack([np.cos(th), np.sin(th)])
    square = np.column_stack([np.cos(th), np.sin(th)]) / np.maximum(np.abs(np.cos(th)), np.abs(np.sin(th)))[:, None]
    s = np.linspace(0.0, 1.0, n_radial + 1)
    s = s ** 1.3  # finer near the hole
    pts = np.concatenate([(1 - sj) * circle + sj * square for sj in s])
    na = n_around
    tris, quads = [], []
    for j in range(n_radial):
        for i in range(na):
            a = j * na + i
            b = j * na + (i + 1) % na
            q = [a, b, b + na, a + na]  # counter-clockwise (radial out, then around)
            if j < n_radial // 2:
                if (i + j) % 2:
                    tris += [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]
                else:
                    tris += [[q[0], q[1], q[3]], [q[1], q[2], q[3]]]
            else:
                quads.append(q)
    tris = np.array(tris)
    quads = np.array(quads)
    # counter-clockwise: check and fix the convention once
    def area(c):
        p = pts[c]
        return 0.5 * ((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 2, 0] - p[:, 0, 0]) * (p[:, 1, 1] - p[:, 0, 1]))
    if area(tris).mean() < 0:
        tris = tris[:, [0, 2, 1]]
    if area(quads[:, :3]).mean() < 0:
        quads = quads[:, [0, 3, 2, 1]]
    rng = np.random.default_rng(seed)
    interior = np.arange(na, n_radial * na)
    h = np.linalg.norm(pts[interior] - pts[interior - na], axis=1)
    d = rng.uniform(-1, 1, (interior.size, 2)) * (jitter * h)[:, None]
    base = pts.copy()
    for _ in range(20):
        pts[interior] = base[interior] + d
        bad = _nonpositive_corners(pts, tris, quads)
        if bad.size == 0:
            break
        shrink = np.isin(interior, bad)
        d[shrink] *= 0.5
    lines = np.concatenate([
        np.column_stack([np.arange(na), (np.arange(na) + 1) % na]),
        n_radial * na + np.column_stack([np.arange(na), (np.arange(na) + 1) % na]),
    ])
    return pts, {"triangle": tris, "quad": quads}, lines


def _nonpositive_corners(pts, tris, quads):
    """Nodes of triangles or quads with a non-positive corner determinant."""
    bad = []
    for c in (tris, quads):
        k = c.shape[1]
        for j in range(k):
            p0, p1, p2 = pts[c[:, j]], pts[c[:, (j + 1) % k]], pts[c[:, (j - 1) % k]]
            det = (p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1]) - (p2[:, 0] - p0[:, 0]) * (p1[:, 1] - p0[:, 1])
            bad.append(c[det <= 0].ravel())
    return np.unique(np.concatenate(bad))


def demo_mesh():
    """The mesh bundled as ``localsmooth/data/demo.vtu`` (a :class:`meshio.Mesh`)."""
    import meshio

    pts, cells, lines = plate_with_hole()
    n_hole = lines.shape[0] // 2
    pts3 = np.column_stack([pts, np.zeros(len(pts))])
    mesh = meshio.Mesh(
        pts3,
        [("triangle", cells["triangle"]), ("quad", cells["quad"]), ("line", lines)],
        point_data={"node_id": np.arange(len(pts), dtype=np.int64)},
        cell_data={"region": [np.zeros(len(cells["triangle"]), np.int64),
                              np.ones(len(cells["quad"]), np.int64),
                              np.r_[np.full(n_hole, 10), np.full(n_hole, 11)].astype(np.int64)]},
        field_data={"hole": np.array([10, 1]), "outer": np.array([11, 1])},
    )
    return mesh


# ----------------------------------------------------------------------------
# 3D


def _grid3(nx, ny, nz, lx=1.0, ly=1.0, lz=1.0):
    x = np.linspace(0, lx, nx + 1)
    y = np.linspace(0, ly, ny + 1)
    z = np.linspace(0, lz, nz + 1)
    Z, Y, X = np.meshgrid(z, y, x, indexing="ij")
    return np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])


_KUHN = [(0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)]

_PYRAMID_FACES = {
    "z0": [(0, 0, 0), (0, 1, 0), (1, 1, 0), (1, 0, 0)],
    "z1": [(0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)],
    "y0": [(0, 0, 0), (1, 0, 0), (1, 0, 1), (0, 0, 1)],
    "y1": [(0, 1, 0), (0, 1, 1), (1, 1, 1), (1, 1, 0)],
    "x0": [(0, 0, 0), (0, 0, 1), (0, 1, 1), (0, 1, 0)],
    "x1": [(1, 0, 0), (1, 1, 0), (1, 1, 1), (1, 0, 1)],
}


def _fill(kind, c, centre=None):
    """Cells filling the cubes whose corner node arrays are ``c[a, b, c]``.

    Returns a list of (meshio type, (m, nv) array) pairs.
    """
    st = lambda verts: np.column_stack([c[v] for v in verts])  # noqa: E731
    if kind == "hex":
        return [("hexahedron", st([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0),
                                   (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)]))]
    if kind == "tet":  # Kuhn: 6 tets around the diagonal 000-111, conforming across cubes
        out = []
        for perm in _KUHN:
            p = [0, 0, 0]
            verts = [tuple(p)]
            for ax in perm:
                p[ax] = 1
                verts.append(tuple(p))
            out.append(("tetra", st(verts)))
        return out
    if kind == "wedge":  # two prisms along z, split by the xy diagonal 00-11 (as Kuhn)
        tris = ([(0, 0), (1, 0), (1, 1)], [(0, 0), (1, 1), (0, 1)])
        return [("wedge", st([(a, b, 0) for a, b in t] + [(a, b, 1) for a, b in t])) for t in tris]
    if kind in ("pyramid", "pyramid_tet_top"):
        out = []
        for name, f in _PYRAMID_FACES.items():
            if kind == "pyramid_tet_top" and name == "z1":
                # top face split along 001-111, matching the Kuhn tets above
                a, b, cc, d = (c[v] for v in [(0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)])
                out += [("tetra", np.column_stack([a, b, cc, centre])),
                        ("tetra", np.column_stack([a, cc, d, centre]))]
            else:
                out.append(("pyramid", np.column_stack([c[v] for v in f] + [centre])))
        return out
    raise ValueError(f"unknown cube fill {kind!r}")


def _assemble(points, cell_list):
    cells = {}
    for t, v in cell_list:
        cells.setdefault(t, []).append(v)
    cells = {t: np.concatenate(v).astype(np.int64) for t, v in cells.items()}
    return orient_positive(points, cells)


def orient_positive(points, cells: dict) -> dict:
    """Copy of ``cells`` with every cell of negative signed measure reversed."""
    from .cells import FLIP
    from . import cells as ct
    from .metric.evaluate import cell_measures

    out = {}
    for t, arr in cells.items():
        code = ct.MESHIO_TYPES[t]
        nv = arr.shape[1]
        signed = cell_measures(np.ascontiguousarray(points, dtype=float), arr, np.full(len(arr), code), points.shape[1])
        arr = arr.copy()
        neg = signed < 0
        arr[neg] = arr[neg][:, FLIP[code][:nv]]
        out[t] = arr
    return out


def box_mesh(n: int | tuple, kind: str = "hex"):
    """Structured mesh of the unit cube: ``(points, {meshio type: cells})``.

    ``kind``: 'hex'; 'tet' (6 Kuhn tetrahedra per cube); 'wedge' (2 prisms per cube);
    'pyramid' (6 pyramids per cube around an added centre node); 'hybrid': hexahedra
    and wedges side by side in the lower third, pyramids (each cube's top pyramid
    split into two tetrahedra under the tetrahedra) beside wedges in the middle
    third, and Kuhn tetrahedra in the upper third, conforming everywhere.
    """
    nx, ny, nz = (n, n, n) if np.isscalar(n) else n
    pts = _grid3(nx, ny, nz)
    K, J, I = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    I, J, K = I.ravel(), J.ravel(), K.ravel()
    if kind == "hybrid":
        layer = 3 * K // nz
        left = I < nx // 2
        top = 3 * (K + 1) // nz > 1
        fills = np.where(layer == 2, "tet", np.where(~left, "wedge", np.where(
            layer == 0, "hex", np.where(top, "pyramid_tet_top", "pyramid"))))
    else:
        fills = np.full(I.size, kind)
    cell_list = []
    extra = []
    n_pts = len(pts)
    for fill in np.unique(fills):
        sel = fills == fill
        i, j, k = I[sel], J[sel], K[sel]
        c = {(a, b, cc): ((k + cc) * (ny + 1) + (j + b)) * (nx + 1) + (i + a)
             for a in (0, 1) for b in (0, 1) for cc in (0, 1)}
        centre = None
        if fill.startswith("pyramid"):
            centre = n_pts + np.arange(i.size)
            n_pts += i.size
            extra.append(0.5 * (pts[c[0, 0, 0]] + pts[c[1, 1, 1]]))
        cell_list += _fill(str(fill), c, centre)
    if extra:
        pts = np.vstack([pts] + extra)
    return pts, _assemble(pts, cell_list)


def perturb_valid(points, cells, amplitude: float, fixed=None, seed: int = 0, h: float | None = None):
    """Random displacement of free nodes by up to ``amplitude * h`` per coordinate,
    halved for the nodes of any cell it would invert, until every cell is valid."""
    from .mesh import build_model
    from .metric.evaluate import evaluate

    rng = np.random.default_rng(seed)
    pts = np.array(points, dtype=float, copy=True)
    if h is None:
        h = float(np.ptp(pts[:, 0])) / max(1.0, np.cbrt(len(pts)) if pts.shape[1] == 3 else np.sqrt(len(pts)))
    d = rng.uniform(-amplitude * h, amplitude * h, pts.shape)
    if fixed is not None:
        d[fixed] = 0.0
    model = build_model(pts, cells)
    m = model.n_cells
    for _ in range(30):
        x = np.ascontiguousarray(pts + d)
        vals = evaluate(x, model.conn, model.ctype, model.dim, np.zeros(m), np.ones(m))
        bad = vals.n_inverted > 0
        if not bad.any():
            return x
        nodes = np.unique(model.conn[bad][model.conn[bad] >= 0])
        d[nodes] *= 0.5
    raise RuntimeError("could not perturb the mesh validly")


def annulus(n_radial: int = 8, n_around: int = 24, r_inner: float = 1.0, r_outer: float = 2.0,
            angle: float = np.pi):
    """Polar quad grid of an annular sector (a semicircular annulus by default).

    Returns ``(points, quads, boundary mask)``; nodes run around first, then outwards.
    """
    t = np.linspace(0.0, angle, n_around + 1)
    r = np.linspace(r_inner, r_outer, n_radial + 1)
    R, T = np.meshgrid(r, t, indexing="ij")
    pts = np.column_stack([(R * np.cos(T)).ravel(), (R * np.sin(T)).ravel()])
    na = n_around + 1
    j, i = np.meshgrid(np.arange(n_radial), np.arange(n_around), indexing="ij")
    a = (j * na + i).ravel()
    quads = np.column_stack([a, a + na, a + na + 1, a + 1])  # counter-clockwise
    jj, ii = np.meshgrid(np.arange(n_radial + 1), np.arange(na), indexing="ij")
    boundary = ((jj == 0) | (jj == n_radial) | (ii == 0) | (ii == n_around)).ravel()
    if angle >= 2 * np.pi - 1e-12:
        raise ValueError("use an angle below 2 pi (the sector's ends are not joined)")
    return pts, quads, boundary


def tangle(points, free, fraction: float = 0.05, distance=(2.0, 3.0), h: float = 1.0, seed: int = 0):
    """Copy of ``points`` with a ``fraction`` of the ``free`` nodes thrown a random
    distance in ``distance * h`` in a random direction (seeded): a folded mesh."""
    rng = np.random.default_rng(seed)
    pts = np.array(points, dtype=float, copy=True)
    idx = np.flatnonzero(free)
    pick = rng.choice(idx, max(1, int(round(fraction * idx.size))), replace=False)
    dim = pts.shape[1]
    u = rng.normal(size=(pick.size, dim))
    u /= np.linalg.norm(u, axis=1)[:, None]
    pts[pick] += u * rng.uniform(*distance, size=(pick.size, 1)) * h
    return pts, pick


def half_disk(n: int = 8, m: int = 4, n_radial: int = 6, a: float = 0.35, b: float = 0.25, h: float = 0.45):
    """The paper's half-disk quad grid (Figs. 6-7): a trapezoid block on the diameter
    joined to an annular block that reaches the unit semicircle.

    The trapezoid has its base ``[-a, a]`` on the diameter, its top ``[-b, b]`` at
    height ``h``, ``n`` cells across and ``m`` up; the annular block has ``2m + n``
    cells around and ``n_radial`` outwards. The top corners of the trapezoid are
    interior nodes of valence 3. Returns ``(points, quads, arc_nodes, diameter_nodes)``
    (boolean masks; the two ends of the diameter are in both).
    """
    s = np.arange(n + 1) / n
    t = np.arange(m + 1) / m
    S, T = np.meshgrid(s, t)  # (m+1, n+1), row j = height
    X = (1 - T) * (-a + 2 * a * S) + T * (-b + 2 * b * S)
    Y = T * h
    trap = np.column_stack([X.ravel(), Y.ravel()])
    tid = lambda i, j: j * (n + 1) + i  # noqa: E731
    quads = [[tid(i, j), tid(i + 1, j), tid(i + 1, j + 1), tid(i, j + 1)] for j in range(m) for i in range(n)]
    ring = [tid(0, j) for j in range(m + 1)] + [tid(i, m) for i in range(1, n + 1)] + [tid(n, j) for j in range(m - 1, -1, -1)]
    k_total = len(ring) - 1  # 2m + n cells around
    phi = np.pi * (1 - np.arange(k_total + 1) / k_total)
    arc = np.column_stack([np.cos(phi), np.sin(phi)])
    pts = [trap]
    ids = np.empty((n_radial + 1, k_total + 1), np.int64)
    ids[0] = ring
    nxt = len(trap)
    for r in range(1, n_radial + 1):
        rho = r / n_radial
        layer = (1 - rho) * trap[ring] + rho * arc
        pts.append(layer)
        ids[r] = nxt + np.arange(k_total + 1)
        nxt += k_total + 1
    pts = np.concatenate(pts)
    for r in range(n_radial):
        for k in range(k_total):
            quads.append([ids[r, k], ids[r, k + 1], ids[r + 1, k + 1], ids[r + 1, k]])
    cells = orient_positive(pts, {"quad": np.array(quads, dtype=np.int64)})
    arc_nodes = np.zeros(len(pts), bool)
    arc_nodes[ids[n_radial]] = True
    diameter = np.isclose(pts[:, 1], 0.0, atol=1e-14)
    return pts, cells["quad"], arc_nodes, diameter


# ----------------------------------------------------------------------------
# Meshes of the paper's numerical examples (section 6)


def v_domain_triangles(n: int = 8, m: int = 4, slope: float = 1.0, thickness: float = 0.5,
                       width: float = 1.0):
    """Triangles of the nonconvex V-shaped domain of the paper's Fig. 4.

    The domain is ``{(x, y): |x| <= width, slope |x| <= y <= slope |x| + thickness}``:
    two arms of constant vertical thickness meeting on the symmetry line ``x = 0``,
    with a convex corner (the tip) at ``(0, 0)`` and a reentrant corner at
    ``(0, thickness)``. Nodes lie on ``2n + 1`` vertical lines (``n`` cells per arm)
    and ``m + 1`` sheared rows; each cell of this grid is split into two triangles
    along the diagonal that runs away from the symmetry line (so the mesh is mirror
    symmetric). Returns ``(points, triangles, boundary mask, tip node, reentrant node)``.
    """
    if n < 1 or m < 1:
        raise ValueError("n and m must be >= 1")
    if slope < 0 or thickness <= 0 or width <= 0:
        raise ValueError("slope must be >= 0, thickness and width > 0")
    x = np.linspace(-width, width, 2 * n + 1)
    t = np.linspace(0.0, thickness, m + 1)
    X, T = np.meshgrid(x, t)  # (m+1, 2n+1), row j = height
    pts = np.column_stack([X.ravel(), (slope * np.abs(X) + T).ravel()])
    nid = lambda i, j: j * (2 * n + 1) + i  # noqa: E731
    tris = []
    for j in range(m):
        for i in range(2 * n):
            a, b, c, d = nid(i, j), nid(i + 1, j), nid(i + 1, j + 1), nid(i, j + 1)
            if i < n:  # left arm: diagonal b-d
                tris += [[a, b, d], [b, c, d]]
            else:  # right arm: diagonal a-c (mirror image)
                tris += [[a, b, c], [a, c, d]]
    tris = orient_positive(pts, {"triangle": np.array(tris, dtype=np.int64)})["triangle"]
    J, I = np.meshgrid(np.arange(m + 1), np.arange(2 * n + 1), indexing="ij")
    boundary = ((I == 0) | (I == 2 * n) | (J == 0) | (J == m)).ravel()
    return pts, tris, boundary, nid(n, 0), nid(n, m)


def _zip_rings(ids_a, ang_a, ids_b, ang_b):
    """Triangles between two closed rings of nodes (angles increasing, in
    ``[a0, a0 + 2 pi)``): march around, always advancing the ring whose next node
    comes first in angle."""
    na, nb = len(ids_a), len(ids_b)
    ea = np.r_[ang_a, ang_a[0] + 2 * np.pi]
    eb = np.r_[ang_b, ang_b[0] + 2 * np.pi]
    i = j = 0
    tris = []
    while i < na or j < nb:
        adv_a = j >= nb or (i < na and ea[i + 1] <= eb[j + 1])
        if adv_a:
            tris.append([ids_a[i % na], ids_a[(i + 1) % na], ids_b[j % nb]])
            i += 1
        else:
            tris.append([ids_a[i % na], ids_b[(j + 1) % nb], ids_b[j % nb]])
            j += 1
    return tris


def ring_triangles(counts, radii=None, twist: float = 0.0):
    """Triangulated disk from rings of nodes: the paper's grids with nodes of
    changing valence (Fig. 5).

    Ring ``k`` has ``counts[k]`` equally spaced nodes on the circle of radius
    ``radii[k]`` (default ``k / (len(counts) - 1)``); ``counts[0] == 1`` puts one node at
    the centre. Consecutive rings are joined by the triangles of a march around both
    rings, so where the counts do not grow by 6 per ring the interior nodes get
    valences other than 6. Ring ``k`` is turned by ``k * twist`` of its own spacing.
    Returns ``(points, triangles, boundary mask)``: the outer ring is the boundary.
    """
    counts = [int(c) for c in counts]
    if len(counts) < 2 or counts[0] < 1 or any(c < 3 for c in counts[1:]):
        raise ValueError("counts: at least two rings, the first of 1 (centre) or >= 3 nodes, the others >= 3")
    if counts[0] == 2:
        raise ValueError("the first ring must have 1 node (centre) or at least 3")
    k = len(counts)
    radii = np.arange(k) / (k - 1) if radii is None else np.asarray(radii, float)
    if radii.shape != (k,) or np.any(np.diff(radii) <= 0) or radii[0] < 0 or (counts[0] > 1 and radii[0] == 0):
        raise ValueError("radii must increase, one per ring")
    pts, ids, angs = [], [], []
    nxt = 0
    for r, (c, rad) in enumerate(zip(counts, radii)):
        if c == 1:
            if r:
                raise ValueError("only the first ring may be a single node")
            pts.append(np.zeros((1, 2)))
            ids.append(np.array([nxt]))
            angs.append(np.zeros(1))
        else:
            a = 2 * np.pi * (np.arange(c) + r * twist) / c
            pts.append(rad * np.column_stack([np.cos(a), np.sin(a)]))
            ids.append(nxt + np.arange(c))
            angs.append(a)
        nxt += c
    pts = np.concatenate(pts)
    tris = []
    for r in range(k - 1):
        if counts[r] == 1:
            ring = ids[r + 1]
            tris += [[ids[r][0], ring[i], ring[(i + 1) % len(ring)]] for i in range(len(ring))]
        else:
            tris += _zip_rings(ids[r], angs[r], ids[r + 1], angs[r + 1])
    tris = orient_positive(pts, {"triangle": np.array(tris, dtype=np.int64)})["triangle"]
    boundary = np.zeros(len(pts), bool)
    boundary[ids[-1]] = True
    return pts, tris, boundary


def hex_ball(n: int = 4, n_shell: int = 4, a: float = 0.5, radius: float = 1.0):
    """Hexahedral mesh of a ball: an interior cube block joined to a spherical-shell
    block (the 3D analogue of :func:`half_disk`, the paper's Fig. 12).

    The cube ``[-a, a]^3`` has ``n`` cells per edge; the shell has ``n_shell`` layers of
    hexahedra between the cube's surface and the sphere of ``radius``, each cube
    surface node joined by a straight line to its radial projection on the sphere.
    The cube's 8 corners are interior nodes of valence 4 (4 hexahedra instead of 8)
    and the nodes on its 12 edges have 6. Returns ``(points, hexahedra, sphere mask)``.
    """
    if n < 1 or n_shell < 1:
        raise ValueError("n and n_shell must be >= 1")
    if not 0 < a * np.sqrt(3) < radius:
        raise ValueError("the cube must lie inside the sphere (0 < a sqrt(3) < radius)")
    pts, cells = box_mesh(n, "hex")
    cube = 2 * a * pts - a
    hexes = [cells["hexahedron"]]
    N = n + 1
    gid = lambda i, j, k: (k * N + j) * N + i  # noqa: E731
    # the six faces of the cube: node ids (N, N) ordered so that the in-plane axes
    # and the outward normal form a right-handed triple
    r = np.arange(N)
    I, J = np.meshgrid(r, r, indexing="ij")
    faces = [gid(n, I, J), gid(0, J, I), gid(J, n, I), gid(I, 0, J), gid(I, J, n), gid(J, I, 0)]
    surf = np.unique(np.concatenate([f.ravel() for f in faces]))
    rank = np.full(len(cube), -1, np.int64)
    rank[surf] = np.arange(surf.size)
    ns = surf.size
    c = cube[surf]
    layers = [cube]
    for s in range(1, n_shell + 1):
        t = s / n_shell
        layers.append((1 - t) * c + t * radius * c / np.linalg.norm(c, axis=1)[:, None])
    points = np.concatenate(layers)
    layer_id = lambda nodes, s: nodes if s == 0 else len(cube) + (s - 1) * ns + rank[nodes]  # noqa: E731
    for f in faces:
        q = np.stack([f[:-1, :-1], f[1:, :-1], f[1:, 1:], f[:-1, 1:]], axis=-1).reshape(-1, 4)
        for s in range(n_shell):
            lo, hi = layer_id(q, s), layer_id(q, s + 1)
            hexes.append(np.column_stack([lo, hi]))
    out = _assemble(points, [("hexahedron", h) for h in hexes])
    sphere = np.zeros(len(points), bool)
    sphere[len(cube) + (n_shell - 1) * ns:] = True
    return points, out["hexahedron"], sphere


class BoundaryLayerMesh(NamedTuple):
    """Result of :func:`airfoil_blocks`."""

    points: np.ndarray  # (n, 2), with the folded nodes displaced
    quads: np.ndarray  # (m, 4) counter-clockwise
    wall: np.ndarray  # bool (n,): nodes on the bodies' surfaces
    outer: np.ndarray  # bool (n,): nodes on the outer rectangle
    wall_cells: np.ndarray  # (k,) the first-layer cells (one wall edge each)
    wall_edges: np.ndarray  # (k, 2) the wall edge of each first-layer cell
    folded: np.ndarray  # ids of the displaced nodes
    unfolded_points: np.ndarray  # the same mesh before the displacement


def naca_thickness(x, t: float = 0.12):
    """Half thickness of the symmetric NACA 4-digit profile of relative thickness ``t``
    at chord fractions ``x`` in [0, 1] (closed trailing edge)."""
    x = np.asarray(x, float)
    return 5 * t * (0.2969 * np.sqrt(x) - 0.1260 * x - 0.3516 * x ** 2 + 0.2843 * x ** 3 - 0.1036 * x ** 4)


def _airfoil_outline(centre, chord, angle, t, n=4001):
    """Closed counter-clockwise outline (trailing edge, upper side, leading edge,
    lower side), rotated nose up by ``angle`` radians about its mid-chord."""
    s = np.linspace(0.0, 1.0, n)
    xu = 0.5 * (1 + np.cos(np.pi * s))  # 1 -> 0 over the upper side
    up = np.column_stack([xu, naca_thickness(xu, t)])
    lo = np.column_stack([xu[::-1], -naca_thickness(xu[::-1], t)])[1:-1]
    p = (np.concatenate([up, lo]) - [0.5, 0.0]) * chord
    c, sn = np.cos(-angle), np.sin(-angle)
    return p @ np.array([[c, sn], [-sn, c]]) + np.asarray(centre, float)


def _at_fractions(poly, u):
    """Points at arclength fractions ``u`` of a closed polyline."""
    closed = np.vstack([poly, poly[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(seg)] / seg.sum()
    return np.column_stack([np.interp(u, s, closed[:, 0]), np.interp(u, s, closed[:, 1])])


def _box_perimeter(x0, y0, u):
    """Points at fractions ``u`` of the unit box's perimeter, counter-clockwise from
    the middle of its right side."""
    L = (4 * np.asarray(u) + 0.5) % 4.0  # arclength from the box's lower right corner
    out = np.empty((len(L), 2))
    for k, l in enumerate(L):
        side, f = int(l // 1), l % 1
        out[k] = [(1.0, f), (1.0 - f, 1.0), (0.0, 1.0 - f), (f, 0.0)][min(side, 3)]
    return out + [x0, y0]


def geometric_fractions(n: int, first: float) -> np.ndarray:
    """``n + 1`` fractions from 0 to 1 whose steps grow geometrically from ``first``."""
    if not 0 < first < 1.0 / n:
        raise ValueError("first must lie in (0, 1/n) for a growing sequence")
    lo, hi = 1.0, 2.0
    while (hi - 1) / (hi ** n - 1) > first:
        hi *= 2
    for _ in range(200):  # bisection on the ratio q: (q - 1) / (q^n - 1) = first
        q = 0.5 * (lo + hi)
        if (q - 1) / (q ** n - 1) > first:
            lo = q
        else:
            hi = q
    q = 0.5 * (lo + hi)
    return (q ** np.arange(n + 1) - 1) / (q ** n - 1)


def airfoil_blocks(nx: int = 5, ny: int = 3, m: int = 8, n_layers: int = 10, first: float = 2e-3,
                   bodies=((1, 1, 0.7, 8.0, 0.12), (2, 1, 0.6, -4.0, 0.15), (3, 1, 0.55, 14.0, 0.10)),
                   n_folded: int = 3, seed: int = 4):
    """Block-structured quad mesh around airfoil-like bodies with a very thin
    boundary layer and a few folded cells (the paper's Figs. 10-11, generated here).

    The rectangle ``[0, nx] x [0, ny]`` is cut into unit blocks of ``m x m`` cells. A
    block named in ``bodies`` by ``(i, j, chord, angle in degrees, relative
    thickness)`` holds a symmetric NACA profile at its centre and an O-grid: ``4m``
    nodes on the profile, equally spaced in arclength, are joined by straight lines
    to the ``4m`` nodes of the block's boundary, with ``n_layers`` cells on each line
    graded geometrically so that the first cell takes the fraction ``first`` of the
    line. The blocks conform; a corner of an O-grid block is a node of valence 5 (6
    where two O-grid blocks meet). Then ``n_folded`` nodes of bodiless blocks (seeded
    choice) are moved by 1.6 cell widths, folding the cells around them. Wall and
    outer boundary nodes are flagged for holding fixed.
    """
    if m < 2 or m % 2:
        raise ValueError("m must be even and >= 2")
    body_at = {(int(b[0]), int(b[1])): b for b in bodies}
    if len(body_at) != len(bodies) or not all(0 <= i < nx and 0 <= j < ny for i, j in body_at):
        raise ValueError("bodies must lie in distinct blocks of the nx x ny grid")
    frac = geometric_fractions(n_layers, first)
    u = np.arange(4 * m) / (4 * m)
    pts, quads, wall_raw, plain_raw, bl_cells = [], [], [], [], []
    nxt = n_cells = 0
    k = np.arange(4 * m)
    for j in range(ny):
        for i in range(nx):
            if (i, j) in body_at:
                _, _, chord, angle, t = body_at[i, j]
                surf = _at_fractions(_airfoil_outline((i + 0.5, j + 0.5), chord, np.radians(angle), t), u)
                box = _box_perimeter(i, j, u)
                # lines leave the wall along its normal (the bisector at the trailing
                # edge) and bend towards their node on the block's boundary
                tang = np.roll(surf, -1, axis=0) - np.roll(surf, 1, axis=0)
                normal = np.column_stack([tang[:, 1], -tang[:, 0]])
                normal /= np.linalg.norm(normal, axis=1)[:, None]
                span = np.linalg.norm(box - surf, axis=1)[:, None]
                g_ = frac[:, None, None]
                lines = surf[None] + g_ * ((1 - g_) * (span * normal)[None] + g_ * (box - surf)[None])
                ids = nxt + np.arange(lines.shape[0] * lines.shape[1]).reshape(lines.shape[:2])
                pts.append(lines.reshape(-1, 2))
                nxt += ids.size
                for r in range(n_layers):
                    cells = np.column_stack([ids[r, k], ids[r, (k + 1) % (4 * m)],
                                             ids[r + 1, (k + 1) % (4 * m)], ids[r + 1, k]])
                    if r == 0:
                        bl_cells.append(n_cells + k)
                    quads.append(cells)
                    n_cells += len(cells)
                wall_raw.append(ids[0])
            else:
                p, q = rectangle_quads(m, m, 1.0, 1.0)
                pts.append(p + [i, j])
                quads.append(q + nxt)
                n_cells += len(q)
                inside = (p[:, 0] > 0) & (p[:, 0] < 1) & (p[:, 1] > 0) & (p[:, 1] < 1)
                plain_raw.append(nxt + np.flatnonzero(inside))
                nxt += len(p)
    pts = np.concatenate(pts)
    # merge the nodes that blocks share (same coordinates up to round-off), keeping
    # the nodes in the order of their first appearance
    key = np.round(pts * 1e9).astype(np.int64)
    _, first_id, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    order = np.argsort(first_id)
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    new_id = rank[inverse]
    points = pts[first_id[order]]
    quads = orient_positive(points, {"quad": new_id[np.concatenate(quads)]})["quad"]
    bl = np.concatenate(bl_cells) if bl_cells else np.empty(0, np.int64)
    wall = np.zeros(len(points), bool)
    for w in wall_raw:
        wall[new_id[w]] = True
    outer = ((np.abs(points[:, 0]) < 1e-9) | (np.abs(points[:, 0] - nx) < 1e-9)
             | (np.abs(points[:, 1]) < 1e-9) | (np.abs(points[:, 1] - ny) < 1e-9))
    edges = np.empty((bl.size, 2), np.int64)
    for e, c in enumerate(bl):
        cq = quads[c]
        on = wall[cq]
        k = [a for a in range(4) if on[a] and on[(a + 1) % 4]]
        if len(k) != 1:
            raise RuntimeError("a first-layer cell without one wall edge")
        edges[e] = [cq[k[0]], cq[(k[0] + 1) % 4]]
    candidates = np.unique(new_id[np.concatenate(plain_raw)]) if plain_raw else np.empty(0, np.int64)
    rng = np.random.default_rng(seed)
    folded = np.sort(rng.choice(candidates, min(n_folded, candidates.size), replace=False))
    moved = points.copy()
    h = 1.0 / m
    ang = rng.uniform(0, 2 * np.pi, folded.size)
    moved[folded] += 1.6 * h * np.column_stack([np.cos(ang), np.sin(ang)])
    return BoundaryLayerMesh(moved, quads, wall, outer, bl, edges, folded, points)
