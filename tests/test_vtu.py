"""The raw appended VTU writer: its files read back, with meshio and with VTK, as
meshio's own uncompressed VTU files do."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import meshio

from localsmooth import io, vtu
from localsmooth.errors import MeshReadError

#: nodes per cell of every type the writer takes
NODES = {"vertex": 1, "line": 2, "triangle": 3, "quad": 4, "tetra": 4, "hexahedron": 8, "wedge": 6,
         "pyramid": 5, "line3": 3, "triangle6": 6, "quad8": 8, "tetra10": 10, "hexahedron20": 20,
         "quad9": 9, "hexahedron27": 27}


ODD = 'big-endian & <odd> "name"'


def _mesh(dim=3, seed=0, odd=ODD):
    """Every cell type the writer takes (random connectivity: the files do not care
    about geometry), point and cell data of several types and shapes; ``odd`` names a
    big-endian array (meshio's own writer leaves XML's special characters unescaped)."""
    rng = np.random.default_rng(seed)
    n = 60
    points = rng.random((n, dim))
    cells = [(t, rng.integers(0, n, (k + 2, m))) for k, (t, m) in enumerate(NODES.items())]
    sizes = [len(c) for _, c in cells]
    point_data = {
        "scalar": rng.random(n), "vector": rng.random((n, 3)), "pair": rng.random((n, 2)).astype(np.float32),
        "id": np.arange(n, dtype=np.int32), "flag": (np.arange(n) % 2).astype(np.uint8),
        odd: rng.random(n).astype(">f8"),
    }
    cell_data = {
        "quality": [rng.random(s) for s in sizes],
        "tag": [np.full(s, k, dtype=np.int64) for k, s in enumerate(sizes)],
        "normal": [rng.random((s, 3)) for s in sizes],
    }
    return meshio.Mesh(points, cells, point_data=point_data, cell_data=cell_data)


def _same(a, b):
    """meshio meshes ``a`` and ``b`` hold the same arrays, of the same types."""
    assert a.points.dtype == b.points.dtype and np.array_equal(a.points, b.points)
    assert [c.type for c in a.cells] == [c.type for c in b.cells]
    for ca, cb in zip(a.cells, b.cells):
        assert ca.data.dtype == cb.data.dtype and np.array_equal(ca.data, cb.data), ca.type
    assert list(a.point_data) == list(b.point_data)
    for k in a.point_data:
        assert a.point_data[k].dtype == b.point_data[k].dtype and np.array_equal(a.point_data[k], b.point_data[k]), k
    assert list(a.cell_data) == list(b.cell_data)
    for k in a.cell_data:
        for x, y in zip(a.cell_data[k], b.cell_data[k]):
            assert x.dtype == y.dtype and np.array_equal(x, y), k


@pytest.mark.parametrize("dim", [2, 3])
def test_meshio_reads_the_same_mesh_as_from_its_own_writer(tmp_path, dim):
    mesh = _mesh(dim)
    assert vtu.writable(mesh)
    vtu.write(tmp_path / "raw.vtu", mesh)
    vtu.write(tmp_path / "plain.vtu", _mesh(dim, odd="big-endian"))
    meshio.write(tmp_path / "meshio.vtu", _mesh(dim, odd="big-endian"), compression=None)
    raw = meshio.read(tmp_path / "raw.vtu")
    _same(meshio.read(tmp_path / "plain.vtu"), meshio.read(tmp_path / "meshio.vtu"))
    # and both are the mesh written (2D points with a zero third coordinate)
    expect = np.column_stack([mesh.points, np.zeros(len(mesh.points))]) if dim == 2 else mesh.points
    assert np.array_equal(raw.points, expect)
    for c, (t, d) in zip(raw.cells, [(b.type, b.data) for b in mesh.cells]):
        assert c.type == t and np.array_equal(c.data, d)
    for k, a in mesh.point_data.items():
        assert np.array_equal(raw.point_data[k], a), k
    for k, a in mesh.cell_data.items():
        assert all(np.array_equal(x, y) for x, y in zip(raw.cell_data[k], a)), k
    assert b'<AppendedData encoding="raw">' in (tmp_path / "raw.vtu").read_bytes()[:4000]


def test_vtk_reads_the_cells_and_data_written(tmp_path):
    vtk = pytest.importorskip("vtk")
    from vtk.util.numpy_support import vtk_to_numpy

    mesh = _mesh(3, seed=1)
    vtu.write(tmp_path / "m.vtu", mesh)
    reader = vtk.vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(tmp_path / "m.vtu"))
    reader.Update()
    assert reader.GetErrorCode() == 0
    grid = reader.GetOutput()
    n_cells = sum(len(b.data) for b in mesh.cells)
    assert grid.GetNumberOfPoints() == len(mesh.points) and grid.GetNumberOfCells() == n_cells
    assert np.array_equal(vtk_to_numpy(grid.GetPoints().GetData()), mesh.points)
    # the cells' types and nodes in VTK's order: the wedge's reordered, every other type as given
    k = 0
    for b in mesh.cells:
        order = vtu.VTK_NODE_ORDER.get(b.type, np.arange(b.data.shape[1]))
        for row in b.data:
            ids = grid.GetCell(k).GetPointIds()
            assert [ids.GetId(j) for j in range(ids.GetNumberOfIds())] == list(row[order]), b.type
            assert grid.GetCellType(k) == vtu.VTK_CELL_TYPES[b.type]
            k += 1
    for name, a in mesh.point_data.items():
        got = vtk_to_numpy(grid.GetPointData().GetArray(name))
        assert np.array_equal(got, a.astype(a.dtype.newbyteorder("="))), name
    for name, blocks in mesh.cell_data.items():
        assert np.array_equal(vtk_to_numpy(grid.GetCellData().GetArray(name)), np.concatenate(blocks)), name


def test_what_the_writer_leaves_to_meshio():
    m = _mesh()
    assert vtu.writable(m)
    polygon = meshio.Mesh(m.points, [("polygon", np.array([[0, 1, 2, 3, 4]]))])
    assert not vtu.writable(polygon)
    tensor = meshio.Mesh(m.points, [("triangle", np.array([[0, 1, 2]]))],
                         point_data={"t": np.zeros((len(m.points), 3, 3))})
    assert not vtu.writable(tensor)
    text = meshio.Mesh(m.points, [("triangle", np.array([[0, 1, 2]]))], cell_data={"s": [np.array(["a"])]})
    assert not vtu.writable(text)
    sets = meshio.Mesh(m.points, [("triangle", np.array([[0, 1, 2]]))], cell_sets={"s": [np.array([0])]})
    assert not vtu.writable(sets)


def _triangles(n_side):
    x, y = np.meshgrid(np.linspace(0, 1, n_side), np.linspace(0, 1, n_side))
    i = np.arange(n_side - 1)
    a = (i[None, :] + n_side * i[:, None]).ravel()
    tri = np.concatenate([np.c_[a, a + 1, a + n_side + 1], np.c_[a, a + n_side + 1, a + n_side]])
    return np.c_[x.ravel(), y.ravel()], tri


def test_io_write_takes_the_raw_writer_only_uncompressed(tmp_path, monkeypatch):
    p, tri = _triangles(6)
    mesh = meshio.Mesh(p, [("triangle", tri)], cell_data={"quality": [np.linspace(0, 1, len(tri))]})
    io.write(tmp_path / "none.vtu", mesh, compression="none")
    io.write(tmp_path / "zlib.vtu", mesh, compression="zlib")
    io.write(tmp_path / "auto.vtu", mesh)  # a small mesh: compressed
    assert b'encoding="raw"' in (tmp_path / "none.vtu").read_bytes()
    for name in ("zlib", "auto"):
        head = (tmp_path / f"{name}.vtu").read_bytes()[:2000]
        assert b'encoding="raw"' not in head and b"vtkZLibDataCompressor" in head
    for name in ("none", "zlib", "auto"):
        back = meshio.read(tmp_path / f"{name}.vtu")
        assert np.array_equal(back.points[:, :2], p) and np.array_equal(back.cells[0].data, tri)
        assert np.array_equal(back.cell_data["quality"][0], mesh.cell_data["quality"][0])
    # above the size that 'auto' compresses, the raw writer
    monkeypatch.setattr(io, "AUTO_COMPRESS_MAX_CELLS", len(tri) - 1)
    io.write(tmp_path / "large.vtu", mesh)
    assert b'encoding="raw"' in (tmp_path / "large.vtu").read_bytes()
    # a mesh with cell sets goes to meshio's writer, which keeps the sets as cell data
    sets = meshio.Mesh(p, [("triangle", tri)], cell_sets={"left": [np.arange(3)]})
    io.write(tmp_path / "sets.vtu", sets, compression="none")
    assert b'encoding="raw"' not in (tmp_path / "sets.vtu").read_bytes()
    assert "left" in meshio.read(tmp_path / "sets.vtu").cell_data


@pytest.mark.parametrize("dim", [2, 3])
def test_the_reader_gives_what_meshio_reads(tmp_path, dim):
    mesh = _mesh(dim, seed=2)
    vtu.write(tmp_path / "m.vtu", mesh)
    got = vtu.read(tmp_path / "m.vtu")
    _same(got, meshio.read(tmp_path / "m.vtu"))
    got.points[0, 0] = -1.0  # the arrays are the caller's to change
    # localsmooth.read takes it; files it does not read directly go to meshio
    _same(io.read(tmp_path / "m.vtu"), meshio.read(tmp_path / "m.vtu"))
    # meshio's own files: base64 inline, zlib-compressed (its default) or not; lzma is meshio's to read
    for name, compression in (("zlib.vtu", "zlib"), ("base64.vtu", None), ("lzma.vtu", "lzma")):
        meshio.write(tmp_path / name, _mesh(dim, odd="x"), compression=compression)
        got = vtu.read(tmp_path / name)
        assert (got is None) == (compression == "lzma")
        _same(io.read(tmp_path / name), meshio.read(tmp_path / name))
        if got is not None:
            _same(got, meshio.read(tmp_path / name))
            got.points[0, 0] = -1.0
            got.cells[0].data[0, 0] = 7
            for a in got.point_data.values():
                a[0] = 0


def test_the_reader_reads_what_vtk_writes(tmp_path):
    vtk = pytest.importorskip("vtk")
    p, tri = _triangles(5)
    grid = vtk.vtkUnstructuredGrid()
    pts = vtk.vtkPoints()
    for x, y in p:
        pts.InsertNextPoint(x, y, 0.0)
    grid.SetPoints(pts)
    for t in tri:
        grid.InsertNextCell(vtk.VTK_TRIANGLE, 3, [int(i) for i in t])
    q = vtk.vtkDoubleArray()
    q.SetName("q")
    for k in range(len(tri)):
        q.InsertNextValue(k / 10)
    grid.GetCellData().AddArray(q)
    w = vtk.vtkXMLUnstructuredGridWriter()
    w.SetFileName(str(tmp_path / "vtk.vtu"))
    w.SetInputData(grid)
    w.SetDataModeToAppended()
    w.EncodeAppendedDataOff()
    w.SetCompressorTypeToNone()
    w.Write()
    got = vtu.read(tmp_path / "vtk.vtu")
    assert got is not None
    assert np.array_equal(got.points[:, :2], p) and np.array_equal(got.cells[0].data, tri)
    assert np.array_equal(got.cell_data["q"][0], np.arange(len(tri)) / 10)
    _same(got, meshio.read(tmp_path / "vtk.vtu"))


def test_a_truncated_file_is_refused_by_name(tmp_path):
    p, tri = _triangles(5)
    mesh = meshio.Mesh(p, [("triangle", tri)], cell_data={"q": [np.linspace(0, 1, len(tri))]})
    vtu.write(tmp_path / "whole.vtu", mesh)
    data = (tmp_path / "whole.vtu").read_bytes()
    (tmp_path / "cut.vtu").write_bytes(data[: len(data) - 200])  # the last arrays cut short
    with pytest.raises(vtu.TruncatedError, match="'q'.*runs past the end"):
        vtu.read(tmp_path / "cut.vtu")
    with pytest.raises(MeshReadError, match=r"cut\.vtu.*truncated"):
        io.read(tmp_path / "cut.vtu")


def _big_mesh(n=30000, seed=4):
    """A mesh whose arrays span many compression blocks of meshio's 32 KiB."""
    rng = np.random.default_rng(seed)
    tri = rng.integers(0, n, (2 * n, 3))
    return meshio.Mesh(rng.random((n, 3)), [("triangle", tri[: n]), ("quad", rng.integers(0, n, (n // 2, 4))),
                                            ("triangle", tri[n:])],
                       point_data={"u": rng.random(n)}, cell_data={"c": [rng.random(n), rng.random(n // 2),
                                                                         rng.random(n)]})


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_the_compressed_reader_in_threads_gives_what_meshio_reads(tmp_path, monkeypatch, threads):
    """The blocks of zlib-compressed arrays decompressed in 1, 2 or 3 threads: the same
    mesh as meshio's reader gives, block boundaries and all."""
    mesh = _big_mesh()
    meshio.write(tmp_path / "big.vtu", mesh)
    data = (tmp_path / "big.vtu").read_bytes()
    assert b'compressor="vtkZLibDataCompressor"' in data[:500] and data.count(b"<DataArray") == 6
    monkeypatch.setattr(vtu, "_threads", lambda: threads)
    _same(vtu.read(tmp_path / "big.vtu"), meshio.read(tmp_path / "big.vtu"))


def test_the_reader_reads_what_vtk_writes_inline(tmp_path):
    """VTK's own inline (base64) files, zlib-compressed and not, with 64- and 32-bit
    headers, blocks of 4 KiB and the InformationKey elements VTK adds: what meshio
    reads."""
    vtk = pytest.importorskip("vtk")
    p, tri = _triangles(40)
    grid = vtk.vtkUnstructuredGrid()
    pts = vtk.vtkPoints()
    pts.SetDataTypeToDouble()
    for x, y in p:
        pts.InsertNextPoint(x, y, 0.0)
    grid.SetPoints(pts)
    for t in tri:
        grid.InsertNextCell(vtk.VTK_TRIANGLE, 3, [int(i) for i in t])
    q = vtk.vtkDoubleArray()
    q.SetName("q")
    for k in range(len(tri)):
        q.InsertNextValue(k / 10)
    grid.GetCellData().AddArray(q)
    for name, compressed, header in (("z.vtu", True, 64), ("n.vtu", False, 64), ("z32.vtu", True, 32)):
        w = vtk.vtkXMLUnstructuredGridWriter()
        w.SetFileName(str(tmp_path / name))
        w.SetInputData(grid)
        w.SetDataModeToBinary()
        w.SetHeaderTypeToUInt64() if header == 64 else w.SetHeaderTypeToUInt32()
        w.SetCompressorTypeToZLib() if compressed else w.SetCompressorTypeToNone()
        w.SetBlockSize(4096)  # several blocks per array
        w.Write()
        got = vtu.read(tmp_path / name)
        assert got is not None, name
        assert np.array_equal(got.points[:, :2], p) and np.array_equal(got.cells[0].data, tri)
        assert np.array_equal(got.cell_data["q"][0], np.arange(len(tri)) / 10)
        _same(got, meshio.read(tmp_path / name))


def test_a_corrupt_compressed_file_goes_to_meshio_and_is_refused_by_name(tmp_path):
    """A file whose compressed bytes do not decompress as their header says is left to
    meshio, whose error names the file; one cut short likewise."""
    meshio.write(tmp_path / "good.vtu", _big_mesh(3000))
    data = bytearray((tmp_path / "good.vtu").read_bytes())
    at = data.find(b"<DataArray")
    at = data.find(b">", at) + 400
    data[at:at + 8] = b"AAAAAAAA" if data[at:at + 8] != b"AAAAAAAA" else b"BBBBBBBB"  # inside the first array's blocks
    (tmp_path / "bad.vtu").write_bytes(bytes(data))
    assert vtu.read(tmp_path / "bad.vtu") is None
    with pytest.raises(MeshReadError, match=r"bad\.vtu"):
        io.read(tmp_path / "bad.vtu")
    (tmp_path / "cut.vtu").write_bytes(bytes(data[: len(data) // 2]))
    assert vtu.read(tmp_path / "cut.vtu") is None
    with pytest.raises(MeshReadError, match=r"cut\.vtu"):
        io.read(tmp_path / "cut.vtu")


def test_what_the_inline_reader_leaves_to_meshio(tmp_path):
    """meshio files this reader does not take: field data, polygons, ASCII arrays; io.read
    gives meshio's mesh for them. Point and cell sets, which meshio writes as cell data, it
    reads as meshio does."""
    p, tri = _triangles(6)
    meshio.write(tmp_path / "polygon.vtu", meshio.Mesh(p, [("triangle", tri), ("polygon", np.array([[0, 1, 7, 6, 5]]))]))
    meshio.write(tmp_path / "plain.vtu", meshio.Mesh(p, [("triangle", tri)]))
    field = (b'<UnstructuredGrid>\n<FieldData>\n<DataArray type="Float64" Name="f" NumberOfTuples="2" '
             b'format="ascii">1 2</DataArray>\n</FieldData>')  # meshio's writer writes none
    (tmp_path / "field.vtu").write_bytes((tmp_path / "plain.vtu").read_bytes().replace(b"<UnstructuredGrid>", field))
    assert list(meshio.read(tmp_path / "field.vtu").field_data) == ["f"]
    meshio.write(tmp_path / "ascii.vtu", meshio.Mesh(p, [("triangle", tri)]), binary=False)
    assert not vtu._inline_candidate((tmp_path / "ascii.vtu").read_bytes()[:65536])  # not read whole first
    for name in ("field.vtu", "polygon.vtu", "ascii.vtu"):
        assert vtu.read(tmp_path / name) is None, name
        got, ref = io.read(tmp_path / name), meshio.read(tmp_path / name)
        _same(got, ref)
        assert list(got.field_data) == list(ref.field_data)
    meshio.write(tmp_path / "sets.vtu", meshio.Mesh(p, [("triangle", tri)], cell_sets={"left": [np.arange(3)]}))
    _same(vtu.read(tmp_path / "sets.vtu"), meshio.read(tmp_path / "sets.vtu"))


_DTYPES = (np.float64, np.float32, np.int64, np.int32, np.uint8, np.int16)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n_points=st.integers(1, 3000), n_blocks=st.integers(1, 4),
       compression=st.sampled_from(["zlib", None]), big_endian=st.booleans())
def test_the_inline_reader_reads_what_meshio_reads(tmp_path_factory, seed, n_points, n_blocks, compression,
                                                   big_endian):
    """Random meshes (points, blocks of random cell types and sizes, point and cell data
    of several types and shapes, one array big-endian) written by meshio's writer, zlib or
    uncompressed: the inline reader gives meshio's mesh, array for array."""
    rng = np.random.default_rng(seed)
    types = list(NODES)
    cells = []
    for _ in range(n_blocks):
        t = types[rng.integers(len(types))]
        cells.append((t, rng.integers(0, n_points, (int(rng.integers(1, 2000)), NODES[t]))))
    sizes = [len(c) for _, c in cells]

    def data(n):
        dt = _DTYPES[rng.integers(len(_DTYPES))]
        shape = (n,) if rng.random() < 0.5 else (n, int(rng.integers(1, 4)))
        return (rng.random(shape) * 100).astype(dt)

    point_data = {f"p{k}": data(n_points) for k in range(int(rng.integers(0, 3)))}
    dt = _DTYPES[rng.integers(len(_DTYPES))]
    cell_data = {f"c{k}": [(rng.random(s) * 100).astype(dt) for s in sizes] for k in range(int(rng.integers(0, 3)))}
    if big_endian and point_data:
        point_data["p0"] = point_data["p0"].astype(point_data["p0"].dtype.newbyteorder(">"))
    path = tmp_path_factory.mktemp("inline") / "m.vtu"
    meshio.write(path, meshio.Mesh(rng.random((n_points, 3)), cells, point_data=point_data, cell_data=cell_data),
                 compression=compression)
    got = vtu.read(path)
    assert got is not None
    _same(got, meshio.read(path))
