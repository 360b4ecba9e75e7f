"""Uncompressed VTU files with raw appended data: the fast writer for large meshes.

meshio writes the arrays of an uncompressed VTU file inline, base64-encoded, through
an XML tree: about one second for 10^6 triangles with their quality data, longer than
one sweep over them. The VTK XML format also lets each array's bytes follow the XML
as they lie in memory (``<AppendedData encoding="raw">``, each array preceded by its
length in bytes as a ``UInt64``), which VTK and ParaView read directly and meshio
reads too. :func:`write` writes that form in a few hundredths of a second per 10^6
cells; :func:`writable` says which meshes it takes (every other mesh goes to meshio's
writer, see :func:`localsmooth.io.write`). meshio reads such files by encoding their
data in base64 first, twice as slowly as its own; :func:`read` reads them directly. It
also reads the inline base64 form of meshio's own writer (zlib-compressed by default):
it parses only the XML around the arrays and decompresses the zlib blocks in several
threads, where meshio parses the whole text as XML and decompresses block by block in
one. Every other file it hands back to meshio.

What is written is what meshio's VTU writer writes: the points (a zero third
coordinate added to 2D points), the cells in meshio's order of blocks (the wedge's
nodes reordered to VTK's order, as meshio does), the point data and the cell data
(each name's blocks joined). meshio's VTU writer keeps no field data, and neither does
this one. tests/test_vtu.py reads both writers' files back with meshio and VTK, and
:func:`read`'s meshes against meshio's.
"""

from __future__ import annotations

import binascii
import os
import sys
import threading
import zlib
from xml.etree import ElementTree
from xml.sax.saxutils import quoteattr

import numpy as np

#: VTK's cell type numbers of the meshio cell types this writer takes (VTK's
#: vtkCellType.h); other types go to meshio's writer
VTK_CELL_TYPES = {
    "vertex": 1, "line": 3, "triangle": 5, "quad": 9, "tetra": 10, "hexahedron": 12, "wedge": 13,
    "pyramid": 14, "line3": 21, "triangle6": 22, "quad8": 23, "tetra10": 24, "hexahedron20": 25,
    "quad9": 28, "hexahedron27": 29,
}
#: node orders that differ between meshio and VTK: VTK's node k is meshio's node order[k]
VTK_NODE_ORDER = {"wedge": np.array([0, 2, 1, 3, 5, 4])}

#: the meshio cell type of each VTK cell type number of :data:`VTK_CELL_TYPES`
MESHIO_CELL_TYPES = {v: k for k, v in VTK_CELL_TYPES.items()}
#: nodes per cell of each VTK cell type number of :data:`VTK_CELL_TYPES`
_NODES = {1: 1, 3: 2, 5: 3, 9: 4, 10: 4, 12: 8, 13: 6, 14: 5, 21: 3, 22: 6, 23: 8, 24: 10, 25: 20, 28: 9, 29: 27}

#: VTK's names of the array types this writer takes
_VTK_TYPES = {
    np.dtype(t): n for t, n in [
        (np.float32, "Float32"), (np.float64, "Float64"), (np.int8, "Int8"), (np.int16, "Int16"),
        (np.int32, "Int32"), (np.int64, "Int64"), (np.uint8, "UInt8"), (np.uint16, "UInt16"),
        (np.uint32, "UInt32"), (np.uint64, "UInt64"),
    ]
}


def _array_ok(a) -> bool:
    a = np.asarray(a)
    return a.dtype.newbyteorder("=") in _VTK_TYPES and a.ndim in (1, 2)


def writable(mesh) -> bool:
    """Whether :func:`write` takes ``mesh``: cells of the types in
    :data:`VTK_CELL_TYPES` only, point and cell data of plain numeric arrays of one or two
    dimensions, and no point or cell sets (meshio turns those into data arrays by its
    own rule)."""
    if getattr(mesh, "point_sets", None) or getattr(mesh, "cell_sets", None):
        return False
    if np.asarray(mesh.points).ndim != 2 or np.asarray(mesh.points).shape[1] not in (2, 3):
        return False
    if not _array_ok(mesh.points) or np.asarray(mesh.points).dtype.kind != "f":
        return False
    for b in mesh.cells:
        d = np.asarray(b.data)
        if b.type not in VTK_CELL_TYPES or d.ndim != 2 or d.dtype.kind not in "iu":
            return False
    if not all(_array_ok(v) for v in mesh.point_data.values()):
        return False
    return all(_array_ok(a) for v in mesh.cell_data.values() for a in v)


def _cell_arrays(mesh):
    """(connectivity, offsets, types) of meshio's VTU writer for ``mesh``'s blocks."""
    blocks = [np.asarray(b.data) for b in mesh.cells]
    dtype = np.result_type(*[d.dtype for d in blocks]) if blocks else np.dtype(np.int64)
    n = [len(d) for d in blocks]
    conn = np.empty(sum(d.size for d in blocks), dtype)
    offsets = np.empty(sum(n), dtype)
    types = np.empty(sum(n), np.uint8)
    at = c0 = 0
    for b, d in zip(mesh.cells, blocks):
        order = VTK_NODE_ORDER.get(b.type)
        conn[at:at + d.size].reshape(d.shape)[...] = d if order is None else d[:, order]
        offsets[c0:c0 + len(d)] = at + d.shape[1] * np.arange(1, len(d) + 1, dtype=dtype)
        types[c0:c0 + len(d)] = VTK_CELL_TYPES[b.type]
        at += d.size
        c0 += len(d)
    return conn, offsets, types


def write(path, mesh) -> None:
    """Write ``mesh`` (a :class:`meshio.Mesh` that :func:`writable` takes) to ``path`` as
    an uncompressed VTU file with raw appended data (``header_type="UInt64"``, the
    machine's byte order)."""
    points = np.asarray(mesh.points)
    if points.shape[1] == 2:
        points = np.column_stack([points, np.zeros(len(points), points.dtype)])
    conn, offsets, types = _cell_arrays(mesh)

    arrays = []  # the appended arrays in file order
    lines = []

    def data_array(name, a):
        a = np.ascontiguousarray(a, dtype=np.asarray(a).dtype.newbyteorder("="))
        offset = sum(8 + x.nbytes for x in arrays)
        comps = f' NumberOfComponents="{a.shape[1]}"' if a.ndim == 2 else ""
        lines.append(f'      <DataArray type="{_VTK_TYPES[a.dtype]}" Name={quoteattr(str(name))}{comps} '
                     f'format="appended" offset="{offset}"/>')
        arrays.append(a)

    lines.append(f'    <Piece NumberOfPoints="{len(points)}" NumberOfCells="{len(types)}">')
    lines.append("     <Points>")
    data_array("Points", points)
    lines.append("     </Points>")
    lines.append("     <Cells>")
    data_array("connectivity", conn)
    data_array("offsets", offsets)
    data_array("types", types)
    lines.append("     </Cells>")
    if mesh.point_data:
        lines.append("     <PointData>")
        for name, a in mesh.point_data.items():
            data_array(name, a)
        lines.append("     </PointData>")
    if mesh.cell_data:
        lines.append("     <CellData>")
        for name, blocks in mesh.cell_data.items():
            data_array(name, np.concatenate([np.asarray(b) for b in blocks]))
        lines.append("     </CellData>")
    lines.append("    </Piece>")
    order = "LittleEndian" if sys.byteorder == "little" else "BigEndian"
    head = ('<?xml version="1.0"?>\n'
            f'<VTKFile type="UnstructuredGrid" version="1.0" byte_order="{order}" header_type="UInt64">\n'
            "  <UnstructuredGrid>\n" + "\n".join(lines) + "\n  </UnstructuredGrid>\n"
            '  <AppendedData encoding="raw">\n   _')
    with open(path, "wb") as f:
        f.write(head.encode())
        for a in arrays:
            f.write(np.uint64(a.nbytes).tobytes())
            if a.nbytes:
                f.write(memoryview(a.reshape(-1)).cast("B"))
        f.write(b"\n  </AppendedData>\n</VTKFile>\n")


_APPENDED = b"<AppendedData"


class TruncatedError(ValueError):
    """A raw appended VTU file whose arrays run past its end (a cut-off copy or write)."""


def read(path):
    """The :class:`meshio.Mesh` that ``meshio.read`` gives for ``path``, or ``None`` where
    this reader leaves the file to meshio. It reads one piece of an unstructured grid,
    with cells of the types of :data:`VTK_CELL_TYPES`, whose arrays either all lie
    uncompressed in raw appended data (the files :func:`write` writes, and VTK's own with
    compression off) or all lie inline in base64, uncompressed or zlib-compressed
    (meshio's own files, and VTK's with ``SetDataModeToBinary``); anything else, and any
    file whose arrays do not decode as their headers say, goes to meshio. Raw appended
    arrays are views of one buffer holding the file; every array is writable. Raises
    :class:`TruncatedError` if a raw appended file's arrays run past its end."""
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        head = f.read(min(size, 1 << 16))
        at = head.find(_APPENDED)
        if at < 0:
            if not _inline_candidate(head):
                return None
            return _read_inline(head + f.read())
        end = head.find(b">", at)
        start = head.find(b"_", end)
        if end < 0 or start < 0:
            return None
        buf = bytearray(size - start - 1)
        f.seek(start + 1)
        if f.readinto(buf) != len(buf):
            return None
    try:
        root = ElementTree.fromstring(head[:end + 1] + b"</AppendedData></VTKFile>")
    except ElementTree.ParseError:
        return None
    app = root.find("AppendedData")
    if root.get("compressor") or app is None or app.get("encoding") != "raw":
        return None
    header, order = _header_and_order(root)
    if header is None:
        return None

    def data(da):
        t = _TYPES_BY_NAME.get(da.get("type"))
        if da.tag != "DataArray" or da.get("format") != "appended" or t is None:
            raise LookupError
        offset = int(da.get("offset"))
        if offset < 0:
            raise ValueError
        if offset + header.itemsize > len(buf):
            raise TruncatedError(f"array {da.get('Name')!r} starts at byte {offset} of the appended data, "
                                 f"which has {len(buf)}: the file is truncated")
        nbytes = int(np.frombuffer(buf, header, 1, offset)[0])
        if offset + header.itemsize + nbytes > len(buf):
            raise TruncatedError(f"array {da.get('Name')!r} ({nbytes} bytes at byte {offset}) runs past the end "
                                 f"of the appended data ({len(buf)} bytes): the file is truncated")
        a = np.frombuffer(buf, t.newbyteorder(order), nbytes // t.itemsize, offset + header.itemsize)
        return a if a.dtype.isnative else a.astype(a.dtype.newbyteorder("="))

    return _piece_mesh(root, data)


#: VTK's array type names and their NumPy types
_TYPES_BY_NAME = {n: t for t, n in _VTK_TYPES.items()}
_DATA_ARRAY = b"<DataArray"
_SPACE = b" \t\r\n"


def _inline_candidate(head: bytes) -> bool:
    """Whether a file whose first bytes are ``head`` may be one :func:`_read_inline`
    takes: not compressed otherwise than by zlib, and its first array (if within
    ``head``) in base64, so that an ASCII or LZMA file is not read whole twice."""
    root_at = head.find(b"<VTKFile")
    if root_at < 0:
        return False
    root_tag = head[root_at:head.find(b">", root_at) + 1]
    if b"compressor=" in root_tag and b'compressor="vtkZLibDataCompressor"' not in root_tag:
        return False
    first = head.find(_DATA_ARRAY)
    if first < 0:
        return True
    end = head.find(b">", first)
    return end < 0 or b'format="binary"' in head[first:end]


def _header_and_order(root):
    """The header type (a NumPy type in the file's byte order) and the byte order
    (``<`` or ``>``) of the VTK file ``root``, or ``(None, None)``."""
    order = {"LittleEndian": "<", "BigEndian": ">"}.get(root.get("byte_order", "LittleEndian"))
    header = {"UInt32": np.uint32, "UInt64": np.uint64}.get(root.get("header_type", "UInt32"))
    if order is None or header is None:
        return None, None
    return np.dtype(header).newbyteorder(order), order


def _piece_mesh(root, data, finish=None):
    """The mesh of the one piece of the unstructured grid ``root``, its arrays by
    ``data(DataArray element)`` (``finish()``, if given, called once all are asked for:
    what fills them); ``None`` where the layout is not the one these readers take."""
    import meshio

    grid = root.find("UnstructuredGrid")
    if root.get("type") != "UnstructuredGrid" or grid is None or [c.tag for c in grid] != ["Piece"]:
        return None

    def shaped(da):
        a = data(da)
        return a.reshape(-1, int(da.get("NumberOfComponents"))) if "NumberOfComponents" in da.attrib else a

    piece = grid[0]
    try:
        sections = {c.tag: c for c in piece}
        if set(sections) - {"Points", "Cells", "PointData", "CellData"} or len(sections) != len(piece):
            return None
        n_points = int(piece.get("NumberOfPoints"))
        points = shaped(sections["Points"][0])
        cell_arrays = {da.get("Name"): shaped(da) for da in sections["Cells"]}
        point_data = {da.get("Name"): shaped(da) for da in sections.get("PointData", [])}
        cell_raw = {da.get("Name"): shaped(da) for da in sections.get("CellData", [])}
        if finish is not None:
            finish()
        points = points.reshape(n_points, -1)
    except TruncatedError:
        raise
    except (LookupError, ValueError, TypeError):
        return None
    if set(cell_arrays) != {"connectivity", "offsets", "types"}:
        return None
    conn, offsets, types = cell_arrays["connectivity"], cell_arrays["offsets"], cell_arrays["types"]
    if len(offsets) != len(types):
        return None
    breaks = np.flatnonzero(types[1:] != types[:-1]) + 1
    starts, stops = np.r_[0, breaks], np.r_[breaks, len(types)]
    cells, cell_data = [], {k: [] for k in cell_raw}
    for s0, s1 in zip(starts, stops):
        t = int(types[s0])
        if t not in MESHIO_CELL_TYPES:
            return None
        m = _NODES[t]
        first = int(offsets[s0 - 1]) if s0 else 0
        expect = first + m * np.arange(1, s1 - s0 + 1)
        if not np.array_equal(offsets[s0:s1], expect):
            return None
        block = conn[first:first + m * (s1 - s0)].reshape(-1, m)
        name = MESHIO_CELL_TYPES[t]
        order = VTK_NODE_ORDER.get(name)
        if order is not None:
            block = block[:, np.argsort(order)]
        cells.append(meshio.CellBlock(name, block))
        for k, a in cell_raw.items():
            cell_data[k].append(a[s0:s1])
    return meshio.Mesh(points, cells, point_data=point_data, cell_data=cell_data)


def _inline_texts(data: bytes):
    """``(skeleton, texts)``: the file ``data`` with the text of every ``DataArray``
    element cut out (the XML left to parse is small), and those texts (memoryviews,
    surrounding white space left out) in document order; ``None`` if an element is not
    closed. An element's text is what precedes its first child or its end (base64 holds
    no ``<``; VTK puts ``InformationKey`` elements after the data)."""
    view = memoryview(data)
    parts, texts = [], []
    pos = cur = 0
    while True:
        i = data.find(_DATA_ARRAY, cur)
        if i < 0:
            break
        j = data.find(b">", i)
        if j < 0:
            return None
        cur = j + 1
        if data[j - 1] == ord("/"):  # an empty element, <DataArray .../>
            texts.append(view[0:0])
            continue
        k = data.find(b"<", j)  # the text ends at the element's end or at its first child element
        if k < 0:
            return None
        a, b = j + 1, k
        while a < b and data[a] in _SPACE:
            a += 1
        while b > a and data[b - 1] in _SPACE:
            b -= 1
        parts.append(view[pos:j + 1])
        texts.append(view[a:b])
        pos = cur = k
    parts.append(view[pos:])
    return b"".join(parts), texts


def _b64_chars(n_bytes: int) -> int:
    """Characters of ``n_bytes`` bytes in base64, padding included."""
    return 4 * -(-n_bytes // 3)


def _inflate(tasks) -> None:
    """Decompress zlib blocks ``(source, start, stop, target, at, size)`` into
    ``target[at:at + size]``; a block of another size raises ``ValueError``."""
    for source, c0, c1, target, at, size in tasks:
        block = zlib.decompress(source[c0:c1])
        if len(block) != size:
            raise ValueError("a block decompresses to a size its header does not give")
        target[at:at + size] = block


def _inflate_all(tasks, threads: int) -> None:
    """:func:`_inflate` of every block, in up to ``threads`` threads (zlib releases the
    interpreter while it decompresses) over runs of blocks of about equal compressed
    size; the result does not depend on the number of threads."""
    if not tasks:
        return
    weight = np.cumsum([t[2] - t[1] for t in tasks])
    threads = max(1, min(threads, len(tasks) // 8))
    cuts = [0] + [int(np.searchsorted(weight, weight[-1] * k / threads)) for k in range(1, threads)] + [len(tasks)]
    runs = [tasks[a:b] for a, b in zip(cuts[:-1], cuts[1:]) if b > a]
    if len(runs) == 1:
        _inflate(runs[0])
        return
    errors = []

    def run(part):
        try:
            _inflate(part)
        except Exception as exc:  # handed to the caller below
            errors.append(exc)

    workers = [threading.Thread(target=run, args=(part,)) for part in runs[1:]]
    for w in workers:
        w.start()
    run(runs[0])
    for w in workers:
        w.join()
    if errors:
        raise ValueError(str(errors[0]))


def _threads() -> int:
    try:
        return max(1, min(4, len(os.sched_getaffinity(0))))
    except (AttributeError, OSError):  # pragma: no cover - no affinity on this system
        return max(1, min(4, os.cpu_count() or 1))


def _read_inline(data: bytes):
    """:func:`read` of a file whose arrays lie inline in base64 (``format="binary"``),
    zlib-compressed (``compressor="vtkZLibDataCompressor"``) or not."""
    cut = _inline_texts(data)
    if cut is None:
        return None
    skeleton, texts = cut
    try:
        root = ElementTree.fromstring(skeleton)
    except ElementTree.ParseError:
        return None
    elements = list(root.iter("DataArray"))
    compressor = root.get("compressor")
    header, order = _header_and_order(root)
    if len(elements) != len(texts) or compressor not in (None, "vtkZLibDataCompressor") or header is None:
        return None
    text_of = {id(e): t for e, t in zip(elements, texts)}
    hs = header.itemsize
    tasks = []
    swapped = []  # arrays filled in the file's byte order, to be made native after

    def data(da):
        t = _TYPES_BY_NAME.get(da.get("type"))
        if da.get("format") != "binary" or t is None:
            raise LookupError
        text = text_of[id(da)]
        file_type = t.newbyteorder(order)
        if compressor is None:  # the byte count, then the bytes: one base64 string or two
            raw = binascii.a2b_base64(text)
            if len(raw) < hs:
                raise ValueError
            nbytes = int(np.frombuffer(raw, header, 1)[0])
            raw = binascii.a2b_base64(text[_b64_chars(hs):]) if len(raw) == hs and nbytes else raw[hs:]
            if len(raw) < nbytes or nbytes % t.itemsize:
                raise ValueError
            a = np.frombuffer(bytearray(raw[:nbytes]), file_type)
            return a if a.dtype.isnative else a.astype(a.dtype.newbyteorder("="))
        first = binascii.a2b_base64(text[:_b64_chars(hs)])
        if len(first) < hs:
            raise ValueError
        n_blocks = int(np.frombuffer(first, header, 1)[0])
        chars = _b64_chars(hs * (3 + n_blocks))
        head = np.frombuffer(binascii.a2b_base64(text[:chars]), header)
        if head.size < 3 + n_blocks:
            raise ValueError
        full, last = int(head[1]), int(head[2])
        sizes = head[3:3 + n_blocks].astype(np.int64)
        blob = memoryview(binascii.a2b_base64(text[chars:]))
        if int(sizes.sum()) != len(blob):
            raise ValueError
        nbytes = (n_blocks - 1) * full + (last or full) if n_blocks else 0
        if nbytes % t.itemsize:
            raise ValueError
        a = np.empty(nbytes // t.itemsize, t)
        target = memoryview(a).cast("B")
        ends = np.cumsum(sizes)
        for k in range(n_blocks):
            size = full if k < n_blocks - 1 or not last else last
            tasks.append((blob, int(ends[k] - sizes[k]), int(ends[k]), target, k * full, size))
        if not file_type.isnative:
            swapped.append(a)
        return a

    def finish():
        try:
            _inflate_all(tasks, _threads())
        except zlib.error as exc:
            raise ValueError(str(exc)) from None
        for a in swapped:
            a.byteswap(inplace=True)

    try:
        return _piece_mesh(root, data, finish)
    except binascii.Error:
        return None
