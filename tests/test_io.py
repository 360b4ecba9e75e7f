"""Mesh files in and out: data survive, the input is never overwritten unless asked."""

import meshio
import numpy as np
import pytest
from meshes import perturbed

import localsmooth as ls
from localsmooth import generate as g

FORMATS = ["vtu", "vtk", "msh", "mesh"]


def mesh_2d(kind, z=None):
    pts, cells, _ = perturbed(kind, 6, 0.24, 11)
    n = len(pts)
    if z is not None:
        pts = np.column_stack([pts, np.full(n, z)])
    blocks = [(k, v) for k, v in cells.items()]
    edge = np.flatnonzero(np.isclose(pts[:, 1], 0.0))
    blocks.append(("line", np.column_stack([edge[:-1], edge[1:]])))
    blocks.append(("vertex", np.array([[0], [n - 1]])))
    cell_data = {"material": [np.arange(len(b[1]), dtype=np.int32) + 10 * i for i, b in enumerate(blocks)]}
    return meshio.Mesh(
        pts, blocks,
        point_data={"temperature": np.linspace(0, 1, n), "vec": np.tile([1.0, 2.0, 3.0], (n, 1))},
        cell_data=cell_data,
        field_data={"inlet": np.array([1, 1])},
        cell_sets={"left": [np.array([0, 1], dtype=np.int64)] + [np.array([], dtype=np.int64)] * (len(blocks) - 1)},
    )


@pytest.mark.parametrize("kind", ["tri", "quad", "mixed"])
def test_result_mesh_keeps_everything(kind):
    m = mesh_2d(kind, z=1.25)
    res = ls.smooth(m, max_iterations=5, tol=0)
    out = res.mesh
    assert out.points.shape == m.points.shape
    assert np.all(out.points[:, 2] == 1.25)
    assert not np.array_equal(out.points, m.points)
    assert [b.type for b in out.cells] == [b.type for b in m.cells]
    for a, b in zip(out.cells, m.cells):
        assert np.array_equal(a.data, b.data)
    assert np.array_equal(out.point_data["temperature"], m.point_data["temperature"])
    assert np.array_equal(out.point_data["vec"], m.point_data["vec"])
    for a, b in zip(out.cell_data["material"], m.cell_data["material"]):
        assert np.array_equal(a, b)
    assert np.array_equal(out.field_data["inlet"], m.field_data["inlet"])
    assert np.array_equal(out.cell_sets["left"][0], m.cell_sets["left"][0])
    # quality as cell data: values on smoothed blocks, NaN on pass-through blocks
    q = out.cell_data["quality"]
    for blk, arr in zip(out.cells, q):
        assert len(arr) == len(blk.data)
        if blk.type in ("line", "vertex"):
            assert np.all(np.isnan(arr))
        else:
            assert np.all((arr > 0) & (arr <= 1))
    assert np.nanmin(np.concatenate(q)) == pytest.approx(res.after.q_theta_min)
    # nodes of the pass-through line and vertex cells are held
    held = np.unique(np.concatenate([m.cells[-2].data.ravel(), m.cells[-1].data.ravel()]))
    assert np.array_equal(out.points[held], m.points[held])
    # the source mesh object is untouched, and the result's cells and point data are its own
    assert np.array_equal(m.points, mesh_2d(kind, z=1.25).points)
    assert not any(np.shares_memory(a.data, b.data) for a, b in zip(out.cells, m.cells))
    assert not np.shares_memory(out.point_data["vec"], m.point_data["vec"])
    # the command line's smoother shares them (its input is only read after the run)
    sm = ls.Smoother(m, max_iterations=1)
    sm._result_shares_input = True
    shared = sm.smooth().mesh
    assert all(a.data is b.data for a, b in zip(shared.cells, m.cells))
    assert np.shares_memory(shared.point_data["vec"], m.point_data["vec"])


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("kind", ["tri", "quad", "mixed"])
def test_round_trip_through_files(tmp_path, fmt, kind):
    full = mesh_2d(kind, z=0.0)
    # Medit holds no vertex cells (io.write refuses to drop them): leave them out there
    m = meshio.Mesh(full.points, [b for b in full.cells if not (fmt == "mesh" and b.type == "vertex")])
    src = tmp_path / f"in.{fmt}"
    ls.write(src, m)
    back = ls.read(src)
    res = ls.smooth(back, max_iterations=3, tol=0)
    dst = tmp_path / f"out.{fmt}"
    out = res.mesh
    ls.write(dst, out)
    again = ls.read(dst)
    np.testing.assert_allclose(again.points[:, :2], res.points[:, :2], rtol=0, atol=1e-12)
    smoothed = {b.type: b.data for b in again.cells if b.type in ("triangle", "quad")}
    for b in m.cells:
        if b.type in smoothed:
            assert np.array_equal(smoothed[b.type], b.data)
    # quality of the written file equals the reported quality
    assert ls.quality(again).q_theta_min == pytest.approx(res.after.q_theta_min, rel=1e-9)


def test_data_survive_a_vtu_file(tmp_path):
    m = mesh_2d("mixed", z=0.5)
    res = ls.smooth(m, max_iterations=3, tol=0)
    ls.write(tmp_path / "o.vtu", res.mesh)
    back = ls.read(tmp_path / "o.vtu")
    assert np.array_equal(back.points, res.mesh.points)
    assert np.array_equal(back.point_data["temperature"], m.point_data["temperature"])
    for a, b in zip(back.cell_data["material"], m.cell_data["material"]):
        assert np.array_equal(a, b)
    for a, b in zip(back.cell_data["quality"], res.mesh.cell_data["quality"]):
        np.testing.assert_array_equal(a, b)


def test_read_errors_name_the_file(tmp_path):
    with pytest.raises(ls.MeshReadError, match="no such file"):
        ls.read(tmp_path / "missing.vtu")
    bad = tmp_path / "garbage.vtu"
    bad.write_text("this is not a mesh")
    with pytest.raises(ls.MeshReadError, match="garbage.vtu: cannot be read"):
        ls.read(bad)
    with pytest.raises(ls.MeshReadError, match="is a directory"):
        ls.read(tmp_path)


def test_write_refuses_to_overwrite_input(tmp_path):
    m = mesh_2d("tri")
    src = tmp_path / "a.vtu"
    ls.write(src, m)
    before = src.read_bytes()
    with pytest.raises(ls.MeshWriteError, match="refusing to overwrite the input"):
        ls.write(src, m, overwrite_input=str(src))
    assert src.read_bytes() == before
    with pytest.raises(ls.MeshWriteError):
        ls.write(tmp_path / "no" / "such" / "dir.vtu", m)


def test_bundled_demo_mesh_matches_its_generator():
    from localsmooth.cli import demo_path

    m = ls.read(demo_path())
    ref = g.demo_mesh()
    np.testing.assert_allclose(m.points, ref.points, rtol=0, atol=1e-15)
    assert [b.type for b in m.cells] == [b.type for b in ref.cells]
    rep = ls.quality(m)
    assert rep.n_inverted_points == 0 and rep.n_cells == 864


def _vtu_compressor(path):
    """The ``compressor`` attribute of a VTU file's root element, '' if none."""
    import xml.etree.ElementTree as ET

    with open(path, "rb") as fh:
        head = fh.read(4096).decode("latin-1")
    start = head.index("<VTKFile")
    root = ET.fromstring(head[start: head.index(">", start) + 1].rstrip(">") + "/>")
    return root.get("compressor", "")


def _same_data(a, b):
    assert np.allclose(a.points, b.points, rtol=0, atol=0)
    assert [c.type for c in a.cells] == [c.type for c in b.cells]
    assert all(np.array_equal(x.data, y.data) for x, y in zip(a.cells, b.cells))
    assert set(a.point_data) == set(b.point_data) and set(a.cell_data) == set(b.cell_data)
    for k in a.point_data:
        assert np.array_equal(a.point_data[k], b.point_data[k])
    for k in a.cell_data:  # NaN: the quality of the line and vertex cells
        assert all(np.array_equal(x, y, equal_nan=x.dtype.kind == "f") for x, y in zip(a.cell_data[k], b.cell_data[k]))


@pytest.mark.parametrize("compression,compressor", [("none", ""), ("zlib", "vtkZLibDataCompressor"),
                                                    ("lzma", "vtkLZMADataCompressor")])
def test_vtu_compression_is_what_was_asked_and_loses_nothing(tmp_path, compression, compressor):
    m = ls.smooth(mesh_2d("mixed", z=0.5), max_iterations=3, tol=0).mesh
    path = tmp_path / "out.vtu"
    ls.write(path, m, compression=compression)
    assert _vtu_compressor(path) == compressor
    back = meshio.read(path)
    ref_path = tmp_path / "ref.vtu"
    ls.write(ref_path, m)  # meshio's own default (zlib) at this size
    assert _vtu_compressor(ref_path) == "vtkZLibDataCompressor"
    _same_data(back, meshio.read(ref_path))
    assert "left" in back.cell_data and "temperature" in back.point_data and "quality" in back.cell_data


def test_auto_compression_leaves_large_meshes_uncompressed(tmp_path, monkeypatch):
    from localsmooth import io as lio

    m = mesh_2d("tri")
    n_cells = sum(len(b.data) for b in m.cells)
    monkeypatch.setattr(lio, "AUTO_COMPRESS_MAX_CELLS", n_cells)
    ls.write(tmp_path / "small.vtu", m)
    assert _vtu_compressor(tmp_path / "small.vtu") == "vtkZLibDataCompressor"
    monkeypatch.setattr(lio, "AUTO_COMPRESS_MAX_CELLS", n_cells - 1)
    ls.write(tmp_path / "large.vtu", m)
    assert _vtu_compressor(tmp_path / "large.vtu") == ""
    assert (tmp_path / "large.vtu").stat().st_size > (tmp_path / "small.vtu").stat().st_size
    _same_data(meshio.read(tmp_path / "large.vtu"), meshio.read(tmp_path / "small.vtu"))


@pytest.mark.parametrize("compression", ["none", "zlib"])
def test_xdmf_compression_round_trips(tmp_path, compression):
    pytest.importorskip("h5py")
    m = ls.smooth(mesh_2d("quad"), max_iterations=2, tol=0).mesh
    m = meshio.Mesh(m.points, [b for b in m.cells if b.type == "quad"],
                    point_data=m.point_data,
                    cell_data={k: [v[i] for i, b in enumerate(m.cells) if b.type == "quad"]
                               for k, v in m.cell_data.items()})
    ls.write(tmp_path / "out.xdmf", m, compression=compression)
    import h5py

    with h5py.File(tmp_path / "out.h5") as h5:
        filters = {h5[k].compression for k in h5}
    assert filters == ({None} if compression == "none" else {"gzip"})
    _same_data(meshio.read(tmp_path / "out.xdmf"), m)


@pytest.mark.parametrize("name,compression", [("out.xdmf", "lzma"), ("out.msh", "zlib"), ("out.vtk", "lzma"),
                                              ("out.mesh", "none")])
def test_compression_a_format_cannot_give_is_refused(tmp_path, name, compression):
    m = mesh_2d("tri")
    if name.endswith(".mesh"):  # Medit has no compression: 'none' is what it writes anyway
        ls.write(tmp_path / name, m, compression=compression, allow_lossy=True)
        return
    with pytest.raises(ls.MeshWriteError, match=rf"{name}: .* cannot be written with {compression} compression"):
        ls.write(tmp_path / name, m, compression=compression)
    assert not (tmp_path / name).exists()
    with pytest.raises(ValueError, match="compression must be one of"):
        ls.write(tmp_path / "x.vtu", m, compression="gzip")
