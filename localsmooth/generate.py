"""Small structured meshes for examples, tests and benchmarks."""

from __future__ import annotations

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
    from .mesh import _FLIP
    from .metric import cells as ct
    from .quality import cell_measures

    out = {}
    for t, arr in cells.items():
        code = ct.MESHIO_TYPES[t]
        nv = arr.shape[1]
        signed = cell_measures(np.ascontiguousarray(points, dtype=float), arr, np.full(len(arr), code), points.shape[1])
        arr = arr.copy()
        neg = signed < 0
        arr[neg] = arr[neg][:, _FLIP[code][:nv]]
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
    from .quality import evaluate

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
