"""Reading and writing meshes through meshio (every format it knows).

Every file the package writes (meshes, the history CSV, figures) goes through
:func:`replacing`: it is written in a hidden temporary folder next to its target and
renamed into place when complete, so a file at the target is either the old one or the
whole new one, never a truncated mix.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ._files import replacing, unwritable  # noqa: F401 (used by the CLI)
from . import vtu
from .errors import MeshReadError, MeshWriteError
from .mesh import OWN_PREFIX, QUALITY_DATA, keep_input_cell_data  # noqa: F401 (used by the CLI)


def read(path, file_format: str | None = None):
    """Read a mesh file into a :class:`meshio.Mesh`; errors name the file.

    ``.msh`` files are read as Gmsh files, then as ANSYS files. VTU files of one piece
    whose arrays lie uncompressed in raw appended data, or inline in base64 (zlib or
    uncompressed: meshio's own), are read directly (:func:`localsmooth.vtu.read`, the
    zlib blocks in several threads), every other file by meshio.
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
    if (file_format or ("vtu" if path.lower().endswith(".vtu") else None)) == "vtu":
        try:
            mesh = vtu.read(path)  # raw appended or inline base64 arrays, read directly
        except vtu.TruncatedError as exc:
            raise MeshReadError(f"{path}: cannot be read as a mesh ({exc})") from exc
        except (OSError, ValueError) as exc:
            raise MeshReadError(f"{path}: cannot be read as a mesh ({type(exc).__name__}: {exc})") from exc
        if mesh is not None:
            return mesh
    for fmt in formats:
        try:
            return meshio.read(path, file_format=fmt)
        except (Exception, SystemExit) as exc:  # meshio raises many types, and may exit
            errors.append(f"{type(exc).__name__}: {exc}")
    raise MeshReadError(f"{path}: cannot be read as a mesh ({'; '.join(errors)})")


#: values of ``compression`` (:func:`write`, ``--compression``)
COMPRESSIONS = ("auto", "none", "zlib", "lzma")
#: ``compression='auto'`` compresses meshes of at most this many cells and leaves larger
#: ones uncompressed: zlib is single-threaded and takes several times as long as the
#: smoothing of a large mesh (README, "Large meshes"; bench/results/end_to_end.md)
AUTO_COMPRESS_MAX_CELLS = 200_000
#: the formats that compress, and how meshio names each compression in their writers
_COMPRESSORS = {
    "vtu": {"none": {"compression": None}, "zlib": {"compression": "zlib"}, "lzma": {"compression": "lzma"}},
    "xdmf": {"none": {"compression": None}, "zlib": {"compression": "gzip"}},
}


def compression_options(file_format: str | None, mesh, compression: str = "auto", name: str = "") -> dict:
    """The writer arguments of ``compression`` for ``file_format`` (meshio's name).

    ``'auto'`` is zlib (meshio's default) for meshes of at most
    :data:`AUTO_COMPRESS_MAX_CELLS` cells and none above; ``'none'``, ``'zlib'`` and
    ``'lzma'`` ask for that compression, and a format that cannot give it is refused
    (:class:`MeshWriteError` naming ``name``). Formats without compression take
    ``'auto'`` and ``'none'``."""
    if compression not in COMPRESSIONS:
        raise ValueError(f"compression must be one of {', '.join(COMPRESSIONS)}, got {compression!r}")
    kinds = _COMPRESSORS.get(file_format, {"none": {}})
    if compression == "auto":
        n_cells = sum(len(b.data) for b in mesh.cells)
        compression = "zlib" if n_cells <= AUTO_COMPRESS_MAX_CELLS and "zlib" in kinds else "none"
    if compression not in kinds:
        label = FORMAT_RULES[file_format].label if file_format in FORMAT_RULES else (file_format or "this format")
        have = ", ".join(k for k in COMPRESSIONS if k == "auto" or k in kinds)
        raise MeshWriteError(f"{name}: {label} files cannot be written with {compression} compression "
                             f"(possible: {have})")
    return dict(kinds[compression])


def check_compression(path, compression: str) -> None:
    """Raise (:class:`MeshWriteError`, naming ``path``) if a file of ``path``'s format
    cannot be written with ``compression``: a check made before a long run, which
    :func:`write` repeats."""
    name = os.fspath(path).lower()
    fmt = "gmsh" if name.endswith(".msh") else _EXTENSIONS.get(os.path.splitext(name)[1])
    if compression != "auto":
        compression_options(fmt, _NO_CELLS, compression, os.fspath(path))


class _NoCells:
    cells = ()


_NO_CELLS = _NoCells()


def write(path, mesh, file_format: str | None = None, *, overwrite_input: str | None = None,
          allow_lossy: bool = False, compression: str = "auto") -> None:
    """Write a :class:`meshio.Mesh` (``.msh`` as Gmsh 4.1, or 2.2 without entity data); refuses to replace ``overwrite_input``.

    ``overwrite_input``, if given, is the path the mesh was read from: writing onto
    it raises unless the caller has decided to overwrite (pass ``None``).
    ``compression`` (VTU: ``'none'``, ``'zlib'``, ``'lzma'``; XDMF: ``'none'``,
    ``'zlib'``): ``'auto'`` compresses meshes up to :data:`AUTO_COMPRESS_MAX_CELLS` cells
    and writes larger ones uncompressed, which is several times faster and a few times
    larger (see :func:`compression_options`). An uncompressed VTU file is written with
    its arrays as raw appended data (:mod:`localsmooth.vtu`), where the mesh allows.
    """
    name = os.fspath(path)
    fmt = target_format(path, mesh, file_format)
    kwargs = compression_options(fmt or file_format, mesh, compression, name)
    mesh = for_format(mesh, fmt, allow_lossy=allow_lossy, name=name)
    import meshio

    path = name
    if overwrite_input is not None and os.path.exists(path) and os.path.samefile(path, overwrite_input):
        raise MeshWriteError(f"{path}: refusing to overwrite the input file")
    if file_format is None and path.lower().endswith(".msh"):
        # Gmsh 4.1 needs entity information; without it write the 2.2 format
        file_format = "gmsh" if "gmsh:dim_tags" in mesh.point_data else "gmsh22"
    raw_vtu = fmt == "vtu" and kwargs == {"compression": None} and vtu.writable(mesh)
    try:
        with replacing(path) as tmp:
            if raw_vtu:  # meshio's uncompressed VTU is base64 text: this is several times faster
                vtu.write(tmp, mesh)
            else:
                meshio.write(tmp, mesh, file_format=file_format, **kwargs)
    except Exception as exc:
        raise MeshWriteError(f"{path}: cannot be written ({type(exc).__name__}: {exc})") from exc


# --- what each format holds -------------------------------------------------------
#
# Each rule below was found by writing a mesh with meshio and reading it back
# (tests/test_formats.py checks every one). ``for_format`` converts a mesh into what
# the target holds and names whatever it would lose.

#: cell data that every result carries (see :func:`localsmooth.mesh.result_mesh`); a
#: format without room for them is written without them, and that is no refusal:
#: ``localsmooth quality`` computes them again
DERIVED_CELL_DATA = QUALITY_DATA + tuple(OWN_PREFIX + n for n in QUALITY_DATA)

#: Gmsh's record of its geometric entities: kept where the target holds it, left out
#: without a refusal elsewhere. The physical tags (``gmsh:physical``) are user data.
GMSH_ENTITY_DATA = ("gmsh:dim_tags", "gmsh:geometrical")

_GMSH_TAGS = ("gmsh:physical", "gmsh:geometrical")
_MEDIT_REF = "medit:ref"
_BOUNDING = "gmsh:bounding_entities"


@dataclass(frozen=True)
class FormatRule:
    """What meshio writes to a format and reads back unchanged."""

    label: str  # the format's name in messages
    cell_types: frozenset | None = None  # the cell types it holds; None: all that meshio writes
    without_types: frozenset = frozenset()  # cell types it cannot hold
    point_data: str = "yes"  # "yes", "no" or "ref" (only integer ``medit:ref``)
    cell_data: str = "yes"  # "yes", "no", "ref" or "one-block" (only for a mesh of one cell block)
    components: frozenset | None = None  # numbers of components a value may have; None: any
    tags: str = "data"  # physical tags: "gmsh" (element tags), "medit" (references) or "data"
    pad_2: bool = False  # two-component arrays are written with a third, zero, component


_GMSH_COMPONENTS = frozenset({1, 3, 9})

#: rules by meshio format name; formats not listed are written as meshio writes them
FORMAT_RULES = {
    "gmsh": FormatRule("Gmsh 4.1", components=_GMSH_COMPONENTS, tags="gmsh", pad_2=True),
    # meshio's Gmsh 2.2 reader splits element data of several cell blocks after every
    # second cell (it counts the items of (type, cells) pairs), so they come back wrong
    "gmsh22": FormatRule("Gmsh 2.2", cell_data="one-block", components=_GMSH_COMPONENTS, tags="gmsh", pad_2=True),
    "vtu": FormatRule("VTU"),
    "vtk": FormatRule("VTK", pad_2=True),  # its writer, too, adds the third component (and warns)
    # meshio reads no vertex cells back from a mixed XDMF topology
    "xdmf": FormatRule("XDMF", without_types=frozenset({"vertex"}), components=frozenset({1, 2, 3, 6, 9})),
    "medit": FormatRule("Medit", cell_types=frozenset({"line", "triangle", "quad", "tetra", "wedge", "pyramid",
                                                        "hexahedron"}),
                        point_data="ref", cell_data="ref", components=frozenset({1}), tags="medit"),
    "ply": FormatRule("PLY", cell_types=frozenset({"vertex", "line", "triangle", "quad", "polygon"}),
                      cell_data="no", components=frozenset({1})),
    "obj": FormatRule("OBJ", cell_types=frozenset({"triangle", "quad"}), point_data="no", cell_data="no"),
    "off": FormatRule("OFF", cell_types=frozenset({"triangle"}), point_data="no", cell_data="no"),
    "stl": FormatRule("STL", cell_types=frozenset({"triangle"}), point_data="no", cell_data="no"),
}

_EXTENSIONS = {
    ".vtu": "vtu", ".vtk": "vtk", ".xdmf": "xdmf", ".xmf": "xdmf", ".mesh": "medit", ".meshb": "medit",
    ".ply": "ply", ".obj": "obj", ".off": "off", ".stl": "stl",
}


def target_format(path, mesh, file_format: str | None = None) -> str | None:
    """The meshio format :func:`write` writes ``mesh`` to ``path`` in; ``None`` when no
    rule of :data:`FORMAT_RULES` applies.

    A ``.msh`` file is Gmsh 2.2 when the mesh has no Gmsh entity data
    (``gmsh:dim_tags``) and the 2.2 format holds all its cell data, else Gmsh 4.1.
    """
    if file_format is not None:
        return {"vtk42": "vtk"}.get(file_format, file_format)
    name = os.fspath(path).lower()
    if name.endswith(".msh"):
        blocks = sum(1 for b in mesh.cells if len(b.data))
        data = [k for k in mesh.cell_data if k not in _GMSH_TAGS + (_MEDIT_REF,)]
        if "gmsh:dim_tags" in mesh.point_data or (blocks > 1 and data):
            return "gmsh"
        return "gmsh22"
    return _EXTENSIONS.get(os.path.splitext(name)[1])


def for_format(mesh, file_format: str | None, *, allow_lossy: bool = False, name: str | None = None):
    """A copy of the meshio ``mesh`` in the form that ``file_format`` holds.

    Physical tags move to where the format keeps them (Gmsh element tags
    ``gmsh:physical``, Medit references ``medit:ref``, or cell data), with defaults
    for the blocks that have none; Gmsh entity data are made consistent (see
    :func:`_gmsh41_entities`); arrays are converted where the writer needs it (bool to
    int8, integral tags to integers, two components to three for Gmsh). Whatever the
    format cannot hold raises :class:`MeshWriteError`, which names it, unless
    ``allow_lossy`` is true: then it is left out. ``name`` (the file) prefixes messages.
    """
    import meshio

    rule = FORMAT_RULES.get(file_format)
    if rule is None:
        return mesh
    where = f"{name}: " if name else ""
    blocks = [(b.type, np.asarray(b.data)) for b in mesh.cells]
    cell_data = {k: [np.asarray(a) for a in v] for k, v in mesh.cell_data.items()}
    point_data = {k: np.asarray(v) for k, v in mesh.point_data.items()}
    cell_sets = {k: list(v) for k, v in mesh.cell_sets.items()}
    lost = []

    _move_tags(rule, cell_data, point_data, where)

    # cell types
    keep = []
    for i, (t, data) in enumerate(blocks):
        held = (rule.cell_types is None or t in rule.cell_types) and t not in rule.without_types
        if not held and len(data):
            lost.append(f"{t} cells ({len(data)})")
        keep.append(held and (len(data) > 0 or rule.tags != "gmsh"))  # Gmsh writers need one cell a block
    if not all(keep):
        blocks = [b for b, k in zip(blocks, keep) if k]
        cell_data = {n: [a for a, k in zip(v, keep) if k] for n, v in cell_data.items()}
        cell_sets = {n: [a for a, k in zip(v, keep) if k] for n, v in cell_sets.items() if len(v) == len(keep)}

    # point data
    for key in list(point_data):
        if rule.tags == "gmsh" and key == "gmsh:dim_tags":
            continue
        arr = _held_array(rule, rule.point_data, key, point_data[key])
        if arr is not None:
            point_data[key] = arr
            continue
        if key not in GMSH_ENTITY_DATA:
            lost.append(f"point data {_describe(key, point_data[key])}")
        del point_data[key]

    # cell data
    one_block = rule.cell_data == "one-block" and len(blocks) > 1
    for key in list(cell_data):
        if rule.tags == "gmsh" and key in _GMSH_TAGS:
            continue
        arrs = [] if one_block else [_held_array(rule, rule.cell_data, key, a) for a in cell_data[key]]
        if arrs and all(a is not None for a in arrs):
            cell_data[key] = arrs
            continue
        if key not in GMSH_ENTITY_DATA + DERIVED_CELL_DATA:
            why = " (meshio reads Gmsh 2.2 element data back only for one cell block)" if one_block else ""
            lost.append(f"cell data {_describe(key, cell_data[key][0] if cell_data[key] else [])}{why}")
        del cell_data[key]

    if lost and not allow_lossy:
        raise MeshWriteError(
            f"{where}the {rule.label} format cannot hold {', '.join(lost)}; nothing was written "
            "(allow_lossy=True, or --allow-lossy on the command line, writes the file without them)"
        )

    field_data = dict(mesh.field_data)
    groups = _gmsh_group_sets(field_data, cell_sets)
    if rule.tags == "gmsh":
        field_data = {k: v for k, v in field_data.items() if _is_physical_name(v)}
        bounding = cell_sets.get(_BOUNDING)
        cell_sets = {}
        if file_format == "gmsh":
            blocks, cell_data, bounding = _gmsh41_entities(len(mesh.points), blocks, cell_data, point_data,
                                                           bounding, where)
            if bounding is not None:
                cell_sets[_BOUNDING] = bounding
        else:
            point_data.pop("gmsh:dim_tags", None)
            for key in _GMSH_TAGS:  # the writer would add zeros too, with a warning
                cell_data.setdefault(key, [np.zeros(len(d), np.int32) for _, d in blocks])
    else:
        cell_sets = {k: v for k, v in cell_sets.items() if k not in groups}
    return meshio.Mesh(
        mesh.points, blocks, point_data=point_data, cell_data=cell_data, field_data=field_data,
        point_sets=dict(mesh.point_sets), cell_sets=cell_sets,
        gmsh_periodic=mesh.gmsh_periodic if rule.tags == "gmsh" else None, info=mesh.info,
    )


def _describe(key, arr) -> str:
    arr = np.asarray(arr)
    if arr.ndim > 1:
        return f"{key!r} ({int(np.prod(arr.shape[1:]))} components)"
    return repr(key)


def _integral(arrs, key, where):
    """Integer copies of the tag arrays ``arrs``; raises if a value is not an integer."""
    out = []
    for a in arrs:
        a = np.asarray(a)
        if a.ndim == 2 and a.shape[1] == 1:
            a = a[:, 0]
        if a.ndim != 1 or (a.dtype.kind == "f" and not np.all(a == np.round(a))) or a.dtype.kind not in "iuf":
            raise MeshWriteError(f"{where}{key} must hold one integer per cell")
        out.append(a.astype(np.int64))
    return out


def _move_tags(rule, cell_data, point_data, where):
    """Put the physical tags where ``rule`` keeps them (in place)."""
    if rule.tags == "gmsh":
        if "gmsh:physical" not in cell_data and _MEDIT_REF in cell_data:
            cell_data["gmsh:physical"] = cell_data.pop(_MEDIT_REF)
        for key in _GMSH_TAGS:
            if key in cell_data:
                cell_data[key] = [a.astype(np.int32) for a in _integral(cell_data[key], key, where)]
    elif rule.tags == "medit":
        if _MEDIT_REF not in cell_data and "gmsh:physical" in cell_data:
            cell_data[_MEDIT_REF] = cell_data.pop("gmsh:physical")
        if _MEDIT_REF in cell_data:
            cell_data[_MEDIT_REF] = _integral(cell_data[_MEDIT_REF], _MEDIT_REF, where)
        if _MEDIT_REF in point_data:
            point_data[_MEDIT_REF] = _integral([point_data[_MEDIT_REF]], _MEDIT_REF, where)[0]


def _held_array(rule, kind, key, arr):
    """``arr`` as the format holds it, or None if it cannot."""
    if kind == "no" or (kind == "ref" and key != _MEDIT_REF):
        return None
    arr = np.asarray(arr)
    if arr.dtype == bool:
        arr = arr.astype(np.int8)
    if arr.dtype.kind not in "iuf" or arr.ndim == 0:
        return None
    if rule.pad_2 and arr.ndim == 2 and arr.shape[1] == 2:
        arr = np.column_stack([arr, np.zeros(len(arr), arr.dtype)])
    if rule.components is not None:
        if arr.ndim > 2 or (1 if arr.ndim == 1 else arr.shape[1]) not in rule.components:
            return None
        if rule.components == frozenset({1}) and arr.ndim == 2:
            arr = arr[:, 0]
    return arr


def _is_physical_name(value) -> bool:
    """Gmsh physical names are stored as field data ``[tag, dim]``."""
    v = np.asarray(value)
    return v.shape == (2,) and v.dtype.kind in "iu"


def _gmsh_group_sets(field_data, cell_sets):
    """Names of the cell sets that meshio's Gmsh reader derives from the physical
    groups and entities (the tags carry the same information)."""
    return {k for k in cell_sets if k == _BOUNDING or (k in field_data and _is_physical_name(field_data[k]))}


def _gmsh41_entities(n_points, blocks, cell_data, point_data, bounding, where):
    """Blocks, cell data (with the tags) and bounding entities that meshio's Gmsh 4.1
    writer writes and that its reader and Gmsh read back with the same tags; sets
    ``point_data["gmsh:dim_tags"]``.

    The writer puts each cell block into one entity (the block's first geometrical
    tag, its first physical tag), and writes only the entities that own a node
    (``gmsh:dim_tags``). So a block is split where its tags change (the order of the
    cells is kept); a block whose entity an earlier block has gets a new entity tag;
    missing tags get defaults (physical 0, a new entity); and the entity data of the
    nodes are put in the order meshio reads back (:func:`_sorted_entities`). A mesh
    without entity data gets as many nodes per entity as have its block as their
    lowest-dimensional one, assigned in node order: made up, but the nodes keep their
    numbers.
    """
    from meshio import CellBlock

    phys = cell_data.pop("gmsh:physical", None)
    geom = cell_data.pop("gmsh:geometrical", None)
    pieces = []  # (source block, start, stop)
    for i, (_, data) in enumerate(blocks):
        key = np.zeros((len(data), 2), np.int64)
        if phys is not None:
            key[:, 0] = phys[i]
        if geom is not None:
            key[:, 1] = geom[i]
        cuts = np.flatnonzero(np.any(key[1:] != key[:-1], axis=1)) + 1
        ends = np.concatenate([[0], cuts, [len(data)]])
        pieces += [(i, int(a), int(b)) for a, b in zip(ends[:-1], ends[1:])]
    dims = [CellBlock(t, d).dim for t, d in blocks]
    new_blocks = [(blocks[i][0], blocks[i][1][a:b]) for i, a, b in pieces]
    new_data = {k: [v[i][a:b] for i, a, b in pieces] for k, v in cell_data.items()}
    dim_tags = _given_dim_tags(point_data.get("gmsh:dim_tags"), n_points)

    # entity of each piece: its own geometrical tag where no earlier piece has it
    wanted = [(dims[i], int(geom[i][a]) if geom is not None else 0) for i, a, _ in pieces]
    entities = [None] * len(pieces)
    for k, e in enumerate(wanted):
        if e[1] > 0 and e not in entities:
            entities[k] = e
    top = {}
    known = [e for e in entities if e is not None]
    if dim_tags is not None:
        known += [tuple(int(x) for x in e) for e in np.unique(dim_tags, axis=0)]
    for d, t in known:
        top[d] = max(top.get(d, 0), t)
    for k, e in enumerate(entities):
        if e is None:
            d = wanted[k][0]
            top[d] = top.get(d, 0) + 1
            entities[k] = (d, top[d])

    if dim_tags is None:  # each node on the lowest-dimensional block that uses it, then in order
        dim_tags = np.full((n_points, 2), -1, np.int64)
        for k in sorted(range(len(pieces)), key=lambda k: entities[k][0]):
            nodes = np.unique(new_blocks[k][1])
            dim_tags[nodes[dim_tags[nodes, 0] < 0]] = entities[k]
        highest = max(range(len(pieces)), key=lambda k: (entities[k][0], -k))
        dim_tags[dim_tags[:, 0] < 0] = entities[highest]
    dim_tags = _sorted_entities(dim_tags, entities, where)
    point_data["gmsh:dim_tags"] = dim_tags

    new_data["gmsh:physical"] = [np.full(b - a, int(phys[i][a]) if phys is not None else 0, np.int32)
                                 for i, a, b in pieces]
    new_data["gmsh:geometrical"] = [np.full(len(blk[1]), e[1], np.int32) for blk, e in zip(new_blocks, entities)]

    new_bounding = None
    if isinstance(bounding, list) and len(bounding) == len(blocks):
        owned = {tuple(int(x) for x in e) for e in np.unique(dim_tags, axis=0)}
        new_bounding = []
        for k, (i, _, _) in enumerate(pieces):
            b = bounding[i]
            if b is None or entities[k] != wanted[k]:
                new_bounding.append(np.zeros(0, np.int32))
            else:
                b = np.asarray(b, dtype=np.int64).ravel()
                new_bounding.append(np.array([x for x in b if (dims[i] - 1, abs(int(x))) in owned], np.int32))
    return new_blocks, new_data, new_bounding


def _given_dim_tags(dim_tags, n_points):
    """Integer ``(n, 2)`` entity data per node, or None where there are none usable."""
    if dim_tags is None:
        return None
    dt = np.asarray(dim_tags)
    if dt.ndim == 2 and dt.shape[1] == 3 and dt.dtype.kind in "iuf" and not np.any(dt[:, 2]):
        dt = dt[:, :2]  # read from a VTK file, which writes two components as three
    if dt.shape != (n_points, 2) or dt.dtype.kind not in "iuf" or not np.all(dt == np.round(dt)):
        return None
    return dt.astype(np.int64)


def _sorted_entities(dim_tags, needed, where):
    """Entity data in which every entity of ``needed`` owns a node and the nodes come
    in the order of their entities, as ``(dim, tag)`` pairs sorted.

    meshio's writer lists the nodes entity by entity, and its reader takes them, and
    the values of the point data, in the order of the file; so only nodes numbered
    in the order of their entities are read back as they were. The entities keep
    their numbers of nodes, one node less for an entity next to one that had none;
    entity data that are already in order and cover ``needed`` are kept as they are.
    """
    order, counts = np.unique(dim_tags, axis=0, return_counts=True)
    ents = [tuple(int(x) for x in e) for e in order]
    count = dict(zip(ents, counts.tolist()))
    for e in needed:
        count.setdefault(e, 0)
    ents = sorted(count)
    counts = [count[e] for e in ents]
    for p, e in enumerate(ents):
        if counts[p] or e not in needed:
            continue
        donors = sorted((q for q in range(len(ents)) if counts[q] > 1), key=lambda q: abs(q - p))
        if not donors:
            raise MeshWriteError(f"{where}cannot be written as Gmsh 4.1: more entities than nodes")
        counts[donors[0]] -= 1
        counts[p] = 1
    return np.repeat(np.array(ents, np.int64).reshape(-1, 2), counts, axis=0)
