"""Mesh files in every format: what a format holds comes back, the rest is refused.

Gmsh files with physical groups, point and cell data and boundary line blocks go
through ``localsmooth smooth`` into every other format, and back; each file written
is read again with meshio (and, for ``.msh``, with Gmsh) and compared. A format that
cannot hold part of the mesh makes the write fail with exit code 5 and a message
naming that part, unless ``--allow-lossy`` is given.
"""

import io
import os

import meshio
import numpy as np
import pytest

import localsmooth as ls
from localsmooth.cli import EXIT_OK, EXIT_WRITE, main
from localsmooth.io import FORMAT_RULES


GROUPS = {(2, 10): "left", (2, 11): "right", (1, 20): "bottom", (1, 21): "top"}
DIM = {"vertex": 0, "line": 1, "triangle": 2, "quad": 2, "tetra": 3, "hexahedron": 3, "wedge": 3, "pyramid": 3}


def run(*argv):
    out, err = io.StringIO(), io.StringIO()
    code = main([str(a) for a in argv], out=out, err=err)
    return code, out.getvalue(), err.getvalue()


def _gmsh_file(gmsh, path, version, element_data, corner=False):
    """Two unit squares side by side, triangles on the left and quads on the right,
    with physical surfaces and physical lines on the bottom and top (and a physical
    point on a corner if ``corner``); written by Gmsh in the MSH ``version``, with a
    node view ``temperature`` (half the node tag) and, if ``element_data``, an
    element view ``material`` (element tag + 0.25)."""
    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("squares")
        occ = gmsh.model.occ
        occ.addRectangle(0, 0, 0, 1, 1)
        occ.addRectangle(1, 0, 0, 1, 1)
        occ.fragment([(2, 1)], [(2, 2)])
        occ.synchronize()
        gmsh.model.mesh.setSize(gmsh.model.getEntities(0), 0.5)
        gmsh.model.mesh.setRecombine(2, 2)
        gmsh.model.addPhysicalGroup(2, [1], 10, name="left")
        gmsh.model.addPhysicalGroup(2, [2], 11, name="right")
        height = {c: occ.getCenterOfMass(1, c)[1] for _, c in gmsh.model.getEntities(1)}
        gmsh.model.addPhysicalGroup(1, [c for c, y in height.items() if abs(y) < 1e-9], 20, name="bottom")
        gmsh.model.addPhysicalGroup(1, [c for c, y in height.items() if abs(y - 1) < 1e-9], 21, name="top")
        if corner:
            gmsh.model.addPhysicalGroup(0, [1], 30, name="corner")
        gmsh.model.mesh.generate(2)
        gmsh.option.setNumber("Mesh.MshFileVersion", version)
        gmsh.write(str(path))
        gmsh.option.setNumber("PostProcessing.SaveMesh", 0)  # views append only their data
        nodes = gmsh.model.mesh.getNodes()[0]
        view = gmsh.view.add("temperature")
        gmsh.view.addModelData(view, 0, "squares", "NodeData", nodes, [[0.5 * t] for t in nodes])
        gmsh.view.write(view, str(path), append=True)
        if element_data:  # the elements written: those of the physical groups, in tag order
            saved = {(d, e) for d, p in gmsh.model.getPhysicalGroups() for e in gmsh.model.getEntitiesForPhysicalGroup(d, p)}
            tags = np.sort(np.concatenate([t for e in saved for t in gmsh.model.mesh.getElements(*e)[1]]))
            view = gmsh.view.add("material")
            gmsh.view.addModelData(view, 0, "squares", "ElementData", tags, [[t + 0.25] for t in tags])
            gmsh.view.write(view, str(path), append=True)
    finally:
        gmsh.finalize()


def _has_h5py():
    try:
        import h5py  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """The test mesh in every input format: Gmsh 2.2 (meshio cannot read element
    data of several blocks from it, so it has point data only) and 4.1 as Gmsh
    writes them; VTU, VTK, XDMF with the tags as cell data and Medit with them as
    references, as meshio writes them."""
    gmsh = pytest.importorskip("gmsh")
    d = tmp_path_factory.mktemp("inputs")
    files = {"msh22": d / "in22.msh", "msh41": d / "in41.msh"}
    _gmsh_file(gmsh, files["msh22"], 2.2, element_data=False)
    _gmsh_file(gmsh, files["msh41"], 4.1, element_data=True)
    files["msh41_corner"] = d / "corner41.msh"
    _gmsh_file(gmsh, files["msh41_corner"], 4.1, element_data=True, corner=True)
    base = meshio.read(files["msh41"])
    cells = [(b.type, b.data) for b in base.cells]
    data = {"point_data": {"temperature": base.point_data["temperature"]},
            "cell_data": {k: base.cell_data[k] for k in ("material", "gmsh:physical", "gmsh:geometrical")}}
    for fmt in ("vtu", "vtk") + (("xdmf",) if _has_h5py() else ()):
        files[fmt] = d / f"in.{fmt}"
        meshio.write(files[fmt], meshio.Mesh(base.points, cells, **data))
    files["mesh"] = d / "in.mesh"
    refs = {"point_data": {"medit:ref": np.arange(len(base.points)) + 100},  # one per node: it tells them apart
            "cell_data": {"medit:ref": base.cell_data["gmsh:physical"]}}
    meshio.write(files["mesh"], meshio.Mesh(base.points, cells, **refs))
    return files


def _runs(mesh):
    """Runs of consecutive cell blocks of one type (readers merge them)."""
    out = []
    for i, b in enumerate(mesh.cells):
        if out and out[-1][0] == b.type:
            out[-1][1].append(i)
        else:
            out.append((b.type, [i]))
    return out


def _cells(mesh):
    return [(t, np.concatenate([mesh.cells[i].data for i in idx])) for t, idx in _runs(mesh)]


def _cell_values(mesh, key):
    return [np.concatenate([np.asarray(mesh.cell_data[key][i]).ravel() for i in idx]) for _, idx in _runs(mesh)]


def _tag_key(fmt, source_key):
    return {"msh": "gmsh:physical", "mesh": "medit:ref"}.get(fmt, source_key)


def _gmsh_groups(path):
    """Physical groups as Gmsh reads them: (dim, tag) -> (name, number of elements)."""
    import gmsh

    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.open(str(path))
        out = {}
        for d, t in gmsh.model.getPhysicalGroups():
            n = sum(len(tags) for e in gmsh.model.getEntitiesForPhysicalGroup(d, t)
                    for tags in gmsh.model.mesh.getElements(d, e)[1])
            out[(d, t)] = (gmsh.model.getPhysicalName(d, t), n)
        return out
    finally:
        gmsh.finalize()


def test_result_keeps_what_meshio_read_from_gmsh(inputs):
    """The result of a run holds the input's Gmsh cell sets as read (None for the
    bounding entities of a point) and its periodic data; it used to turn None into
    an object array, on which the VTU and VTK writers failed."""
    m = ls.read(inputs["msh41_corner"])
    m.gmsh_periodic = [[1, (2, 4), None, np.array([[0, 1]])]]
    out = ls.smooth(m, max_iterations=2).mesh
    assert out.cell_sets["gmsh:bounding_entities"][0] is None
    for a, b in zip(m.cell_sets["gmsh:bounding_entities"][1:], out.cell_sets["gmsh:bounding_entities"][1:]):
        assert np.array_equal(a, b)
    for a, b in zip(m.cell_sets["left"], out.cell_sets["left"]):
        assert np.array_equal(a, b)
    assert out.gmsh_periodic is m.gmsh_periodic


def test_gmsh_groups_of_points_lines_and_surfaces_reach_every_format(tmp_path, inputs):
    """A Gmsh 4.1 result with a physical point: VTU, VTK and Gmsh files keep the
    vertex cell and every tag (VTU and VTK used to fail with an IndexError); XDMF
    and Medit cannot hold the vertex cell and say so."""
    m = ls.read(inputs["msh41_corner"])
    out = ls.smooth(m, max_iterations=2).mesh
    for ext in ("vtu", "vtk", "msh"):
        ls.write(tmp_path / f"out.{ext}", out)
        back = meshio.read(tmp_path / f"out.{ext}")
        assert [b.type for b in back.cells][:2] == ["vertex", "line"]
        assert np.array_equal(np.concatenate(back.cell_data["gmsh:physical"]),
                              np.concatenate(m.cell_data["gmsh:physical"]))
        assert np.array_equal(back.cell_data["gmsh:physical"][0], [30])
    for ext, label in (("xdmf", "XDMF"), ("mesh", "Medit")):
        with pytest.raises(ls.MeshWriteError, match=f"the {label} format cannot hold vertex cells \\(1\\)"):
            ls.write(tmp_path / f"out.{ext}", out)
        assert not (tmp_path / f"out.{ext}").exists()


def test_gmsh_files_from_gmsh_keep_names_and_entities(tmp_path, inputs):
    """A Gmsh 4.1 file smoothed to ``.msh``: physical names, the entity of every
    block and every node, and the bounding entities are those of the input."""
    dst = tmp_path / "out.msh"
    code, _, err = run("smooth", inputs["msh41"], dst, "-q", "--max-iterations", "2")
    assert code == EXIT_OK, err
    ref, back = meshio.read(inputs["msh41"]), meshio.read(dst)
    assert {k: v.tolist() for k, v in back.field_data.items()} == {k: v.tolist() for k, v in ref.field_data.items()}
    assert np.array_equal(back.point_data["gmsh:dim_tags"], ref.point_data["gmsh:dim_tags"])
    for key in ("gmsh:physical", "gmsh:geometrical"):
        for a, b in zip(ref.cell_data[key], back.cell_data[key]):
            assert np.array_equal(a, b)
    for a, b in zip(ref.cell_sets["gmsh:bounding_entities"], back.cell_sets["gmsh:bounding_entities"]):
        assert (a is None and b is None) or np.array_equal(a, b)


def test_gmsh22_merged_blocks_are_split_by_entity(tmp_path, inputs):
    """meshio reads all line elements of a Gmsh 2.2 file as one block (four curves
    here); written as 4.1, each entity becomes a block, and the tags stay with the
    cells."""
    dst = tmp_path / "out.msh"
    code, _, err = run("smooth", inputs["msh22"], dst, "-q", "--max-iterations", "2")
    assert code == EXIT_OK, err
    ref, back = meshio.read(inputs["msh22"]), meshio.read(dst)
    assert [b.type for b in ref.cells] == ["line", "triangle", "quad"]
    assert [b.type for b in back.cells] == ["line"] * 4 + ["triangle", "quad"]
    assert "gmsh:dim_tags" in back.point_data
    lines = np.concatenate(ref.cell_data["gmsh:geometrical"][:1])
    assert [int(g[0]) for g in back.cell_data["gmsh:geometrical"][:4]] == list(dict.fromkeys(lines.tolist()))
    for key in ("gmsh:physical", "gmsh:geometrical"):
        assert np.array_equal(np.concatenate(back.cell_data[key]), np.concatenate(ref.cell_data[key]))


def test_quality_write_to_msh_reads_back(tmp_path, inputs):
    """``localsmooth quality --write`` to ``.msh`` from Gmsh 2.2 (the file used to be
    unreadable by meshio and by ``localsmooth quality`` itself)."""
    dst = tmp_path / "q.msh"
    code, _, err = run("quality", inputs["msh22"], "--write", dst)
    assert code == EXIT_OK, err
    code, out, err = run("quality", dst)
    assert code == EXIT_OK, err
    assert "20 points" in out
    back = meshio.read(dst)
    assert sorted(back.cell_data) == ["det_min", "gmsh:geometrical", "gmsh:physical", "quality", "quality_shape"]


# --- Gmsh details -----------------------------------------------------------------

def _squares(n=3):
    """Triangles (left) and quads (right) with a line block on the bottom: points,
    blocks, physical tags."""
    x, y = np.meshgrid(np.linspace(0, 2, 2 * n + 1), np.linspace(0, 1, n + 1))
    pts = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    w = 2 * n + 1
    tri, quad = [], []
    for j in range(n):
        for i in range(2 * n):
            a, b, c, d = j * w + i, j * w + i + 1, (j + 1) * w + i + 1, (j + 1) * w + i
            if i < n:
                tri += [[a, b, c], [a, c, d]]
            else:
                quad.append([a, b, c, d])
    line = [[i, i + 1] for i in range(2 * n)]
    blocks = [("triangle", np.array(tri)), ("quad", np.array(quad)), ("line", np.array(line))]
    return pts, blocks, [np.full(len(b[1]), t) for b, t in zip(blocks, (10, 11, 20))]


def test_blocks_sharing_an_entity_get_entities_of_their_own(tmp_path):
    """A Gmsh surface meshed with triangles and quads gives two blocks of one entity,
    which meshio's Gmsh 4.1 writer refuses; the quads get a new entity, and the
    physical tags (and Gmsh's groups) are kept."""
    pytest.importorskip("gmsh")
    pts, blocks, phys = _squares()
    phys[1][:] = 10  # one physical surface of both cell types
    geom = [np.full(len(b[1]), g) for b, g in zip(blocks, (1, 1, 1))]
    dim_tags = np.column_stack([np.full(len(pts), 2), np.ones(len(pts), int)])
    dim_tags[:7] = (1, 1)  # the bottom row lies on curve 1
    m = meshio.Mesh(pts, blocks, point_data={"gmsh:dim_tags": dim_tags},
                    cell_data={"gmsh:physical": phys, "gmsh:geometrical": geom})
    with pytest.raises(ValueError, match="non-unique"):
        meshio.write(tmp_path / "direct.msh", m, file_format="gmsh")
    ls.write(tmp_path / "out.msh", m)
    back = meshio.read(tmp_path / "out.msh")
    assert [b.type for b in back.cells] == ["triangle", "quad", "line"]
    assert [int(g[0]) for g in back.cell_data["gmsh:geometrical"]] == [1, 2, 1]
    for a, b in zip(phys, back.cell_data["gmsh:physical"]):
        assert np.array_equal(a, b)
    assert _gmsh_groups(tmp_path / "out.msh") == {(2, 10): ("", 18 + 9), (1, 20): ("", 6)}


def test_meshes_without_tags_or_entities_are_written_as_gmsh41(tmp_path):
    """Without Gmsh data, every block gets an entity, and each entity as many nodes
    as have its block as their lowest-dimensional one, in node order (the nodes keep
    their order); physical tag 0 means none."""
    pytest.importorskip("gmsh")
    pts, blocks, _ = _squares()
    m = meshio.Mesh(pts, blocks, cell_data={"material": [np.arange(len(b[1])) * 1.5 for b in blocks]})
    ls.write(tmp_path / "out.msh", m)
    back = meshio.read(tmp_path / "out.msh")
    assert [int(g[0]) for g in back.cell_data["gmsh:geometrical"]] == [1, 2, 1]
    assert all(np.all(p == 0) for p in back.cell_data["gmsh:physical"])
    for a, b in zip(m.cell_data["material"], back.cell_data["material"]):
        assert np.array_equal(a, b)
    assert np.array_equal(back.points, pts)
    dim_tags = back.point_data["gmsh:dim_tags"]
    n_tri = len(np.unique(blocks[0][1]))  # the quads' left column is the triangles' too
    assert dim_tags.tolist() == [[1, 1]] * 7 + [[2, 1]] * (n_tri - 4) + [[2, 2]] * (len(pts) - 7 - n_tri + 4)


def test_gmsh22_on_request(tmp_path):
    """``file_format='gmsh22'``: tags are kept on every block; other cell data only
    for a mesh of one block (meshio splits them wrongly otherwise)."""
    pts, blocks, phys = _squares()
    material = [np.arange(len(b[1])) + 0.5 for b in blocks]
    m = meshio.Mesh(pts, blocks, cell_data={"gmsh:physical": phys, "material": material})
    with pytest.raises(ls.MeshWriteError, match=r"Gmsh 2\.2 format cannot hold cell data 'material' \(meshio reads"):
        ls.write(tmp_path / "a.msh", m, file_format="gmsh22")
    assert not (tmp_path / "a.msh").exists()
    ls.write(tmp_path / "a.msh", m, file_format="gmsh22", allow_lossy=True)
    back = meshio.read(tmp_path / "a.msh")
    assert np.array_equal(np.concatenate(back.cell_data["gmsh:physical"]), np.concatenate(phys))
    assert "material" not in back.cell_data
    one = meshio.Mesh(pts, blocks[:1], cell_data={"material": material[:1]})
    ls.write(tmp_path / "b.msh", one)  # no Gmsh data, one block: 2.2
    assert (tmp_path / "b.msh").read_bytes().startswith(b"$MeshFormat\n2.2")
    assert np.array_equal(meshio.read(tmp_path / "b.msh").cell_data["material"][0], material[0])


def test_gmsh_pads_two_components_and_refuses_four(tmp_path):
    pts, blocks, _ = _squares()
    n = len(pts)
    two = np.column_stack([np.arange(n), -np.arange(n)]).astype(float)
    ls.write(tmp_path / "a.msh", meshio.Mesh(pts, blocks, point_data={"velocity": two}))
    back = meshio.read(tmp_path / "a.msh").point_data["velocity"]
    assert np.array_equal(back[:, :2], two) and np.all(back[:, 2] == 0)
    m = meshio.Mesh(pts, blocks, point_data={"velocity": two, "q": np.ones((n, 4))})
    with pytest.raises(ls.MeshWriteError, match=r"Gmsh 2\.2 format cannot hold point data 'q' \(4 components\)"):
        ls.write(tmp_path / "b.msh", m)
    assert not (tmp_path / "b.msh").exists()


# --- formats that cannot hold the mesh --------------------------------------------

def _vtu(tmp_path, blocks, **data):
    pts = _squares()[0]
    path = tmp_path / "in.vtu"
    meshio.write(path, meshio.Mesh(pts, blocks, **data))
    return path


def test_triangles_without_data_go_to_off_and_stl(tmp_path):
    """The quality fields are left out where a format has no cell data; nothing
    else is lost, so that is no refusal."""
    pts, blocks, _ = _squares()
    src = _vtu(tmp_path, blocks[:1])
    for fmt in ("off", "stl"):
        dst = tmp_path / f"out.{fmt}"
        code, _, err = run("smooth", src, dst, "-q", "--max-iterations", "2")
        assert code == EXIT_OK, err
        back = meshio.read(dst)
        assert [(b.type, len(b.data)) for b in back.cells] == [("triangle", 18)]
        if fmt == "off":
            assert np.array_equal(back.cells[0].data, blocks[0][1])


def test_write_refuses_from_python_too(tmp_path):
    pts, blocks, _ = _squares()
    m = meshio.Mesh(pts, blocks)
    with pytest.raises(ls.MeshWriteError, match=r"out\.stl: the STL format cannot hold quad cells \(9\), line"):
        ls.write(tmp_path / "out.stl", m)
    assert not (tmp_path / "out.stl").exists()
    ls.write(tmp_path / "out.stl", m, allow_lossy=True)
    assert [b.type for b in meshio.read(tmp_path / "out.stl").cells] == ["triangle"]


# --- the rules against meshio's own readers ---------------------------------------

_EXT = {"gmsh": ".msh", "gmsh22": ".msh", "medit": ".mesh"}
_TYPES = {"vertex": [[0]], "line": [[0, 1]], "quad": [[0, 1, 5, 4]], "tetra": [[0, 1, 4, 8]],
          "pyramid": [[0, 1, 5, 4, 8]], "wedge": [[0, 1, 4, 8, 9, 12]], "hexahedron": [[0, 1, 5, 4, 8, 9, 13, 12]]}


def _grid():
    x, y, z = np.meshgrid(np.arange(4.0), np.arange(4.0), np.arange(2.0), indexing="ij")
    return np.column_stack([x.ravel(order="F"), y.ravel(order="F"), z.ravel(order="F")])


def _comes_back(path, fmt, mesh, direct):
    """Read ``mesh`` back after writing it directly with meshio or with localsmooth;
    None if the write or the read fails."""
    try:
        if direct:
            meshio.write(path, mesh, file_format=fmt)
        else:
            ls.write(path, mesh, file_format=fmt)
        return meshio.read(path)
    except Exception:
        return None
    finally:
        for p in (path, os.path.splitext(path)[0] + ".h5"):
            if os.path.exists(p):
                os.remove(p)


def _same_values(a, b):
    """Values of ``a`` in ``b``; ``b`` may have more, zero, components (padding)."""
    a = np.asarray(a).astype(float).reshape(len(a), -1)
    b = np.asarray(b).astype(float).reshape(len(b), -1)
    return b.shape[1] >= a.shape[1] and np.array_equal(b[:, :a.shape[1]], a) and not np.any(b[:, a.shape[1]:])


@pytest.mark.parametrize("fmt", sorted(FORMAT_RULES))
def test_format_rules_match_what_meshio_reads_back(tmp_path, fmt):
    """What a rule says a format holds comes back through ``localsmooth.write``; what
    it says the format cannot hold does not come back when meshio writes it, and
    ``localsmooth.write`` refuses it."""
    if fmt == "xdmf":
        pytest.importorskip("h5py")
    rule = FORMAT_RULES[fmt]
    path = str(tmp_path / ("m" + _EXT.get(fmt, "." + fmt)))
    pts = _grid()
    tri = ("triangle", np.array([[0, 1, 5], [0, 5, 4]]))
    for t, conn in _TYPES.items():
        m = meshio.Mesh(pts, [tri, (t, np.array(conn))])
        held = (rule.cell_types is None or t in rule.cell_types) and t not in rule.without_types
        back = _comes_back(path, fmt, m, direct=not held)
        same = back is not None and [(b.type, len(b.data)) for b in back.cells] == [("triangle", 2), (t, 1)] and \
            all(np.allclose(back.points[b.data], pts[c.data], atol=1e-6) for b, c in zip(back.cells, m.cells))
        assert same == held, t
        if not held:
            with pytest.raises(ls.MeshWriteError, match=f"format cannot hold {t} cells"):
                ls.write(path, m, file_format=fmt)

    n = len(pts)
    for comps in (1, 2, 3, 4, 6, 9, "bool", "ref", "big"):
        if comps == "bool":
            arr, key = np.arange(n) % 2 == 0, "flag"
        elif comps == "big":  # beyond 32 bits
            arr, key = np.arange(n, dtype=np.int64) + 2**40, "id"
        elif comps == "ref":
            arr, key = np.arange(n) + 1, "medit:ref"
        else:
            arr, key = (np.arange(n * comps) * 0.5).reshape(n, comps) if comps > 1 else np.arange(n) * 0.5, "v"
        for kind in ("point", "cell"):
            if kind == "point":
                m = meshio.Mesh(pts, [tri], point_data={key: arr})
            else:
                tri3 = ("triangle", np.array([[0, 1, 5], [0, 5, 4], [1, 2, 6]]))  # 3: see "gmsh22" in io.py
                m = meshio.Mesh(pts, [tri3, ("line", np.array([[2, 3]]))], cell_data={key: [arr[:3], arr[3:4]]})
            got = rule.point_data if kind == "point" else rule.cell_data
            held = got == "yes" or (got == "ref" and key == "medit:ref")
            if held and rule.components is not None and comps not in ("bool", "ref", "big"):
                held = comps in rule.components or (rule.pad_2 and comps == 2)
            read_as = key
            if rule.tags == "gmsh" and kind == "cell" and key == "medit:ref":  # references become physical tags
                held, read_as = True, "gmsh:physical"
            back = _comes_back(path, fmt, m, direct=not held)
            data = None if back is None else (back.point_data if kind == "point" else back.cell_data).get(read_as)
            if data is not None and kind == "cell":
                data = np.concatenate([np.asarray(x).reshape(len(x), -1) for x in data])
            values = arr if kind == "point" else arr[:4]
            assert (data is not None and _same_values(values, data)) == held, (kind, comps)
            if not held:
                with pytest.raises(ls.MeshWriteError, match=f"format cannot hold (.*, )?{kind} data '{key}'"):
                    ls.write(path, m, file_format=fmt)


# --- refusals and --allow-lossy on the command line -------------------------------

IN_FORMATS = ["msh22", "msh41", "vtu", "vtk", "xdmf", "mesh"]
OUT_FORMATS = ["msh", "vtu", "vtk", "xdmf", "mesh"]


@pytest.mark.parametrize("out_fmt", OUT_FORMATS)
@pytest.mark.parametrize("in_fmt", IN_FORMATS)
def test_smooth_from_every_format_to_every_format(tmp_path, inputs, in_fmt, out_fmt):
    if "xdmf" in (in_fmt, out_fmt):
        pytest.importorskip("h5py")
    src, dst = inputs[in_fmt], tmp_path / f"out.{out_fmt}"
    ref = meshio.read(src)
    user_point = [k for k in ("temperature",) if k in ref.point_data]
    user_cell = [k for k in ("material",) if k in ref.cell_data]
    argv = ["smooth", src, dst, "-q", "--max-iterations", "2"]
    if out_fmt == "mesh" and user_point + user_cell:  # Medit holds integer references only
        code, _, err = run(*argv)
        assert code == EXIT_WRITE, err
        assert "Medit format cannot hold" in err
        assert all(repr(k) in err for k in user_point + user_cell)
        assert "gmsh:" not in err  # the tags become references, entity data are Gmsh's own
        assert not dst.exists()
        argv.append("--allow-lossy")
    code, _, err = run(*argv)
    assert code == EXIT_OK, err
    back = meshio.read(dst)

    # nodes: told apart by a value of their own; only Gmsh 4.1 files may store them in another order
    assert len(back.points) == len(ref.points)
    key = "medit:ref" if in_fmt == "mesh" else "temperature"
    if key in back.point_data:
        ids, back_ids = ref.point_data[key], np.asarray(back.point_data[key]).ravel()
        order = np.argsort(ids)
        perm = order[np.searchsorted(ids[order], back_ids)]
        assert np.array_equal(ids[perm], back_ids)
    else:
        assert out_fmt == "mesh"
        perm = np.arange(len(ref.points))
    if out_fmt != "msh" or in_fmt == "msh41":
        assert np.array_equal(perm, np.arange(len(ref.points)))

    # the same cells of each type in the same order, with the same physical tags
    ref_cells, back_cells = _cells(ref), _cells(back)
    assert [t for t, _ in back_cells] == [t for t, _ in ref_cells]
    for (_, a), (_, b) in zip(ref_cells, back_cells):
        assert np.array_equal(perm[b], a)
    source_tags = "medit:ref" if in_fmt == "mesh" else "gmsh:physical"
    tags = _cell_values(back, _tag_key(out_fmt, source_tags))
    for a, b in zip(_cell_values(ref, source_tags), tags):
        assert np.array_equal(a.astype(np.int64), b.astype(np.int64))

    # user data and the quality, where the format holds them
    if out_fmt != "mesh":
        for k in user_point:
            assert np.array_equal(np.asarray(back.point_data[k]).ravel(), ref.point_data[k][perm])
        for k in user_cell:
            for a, b in zip(_cell_values(ref, k), _cell_values(back, k)):
                assert np.array_equal(a, b)
        for (t, _), q in zip(back_cells, _cell_values(back, "quality")):
            assert np.all((q > 0) & (q <= 1)) if t in ("triangle", "quad") else np.all(np.isnan(q))
    else:
        assert sorted(back.cell_data) == ["medit:ref"]

    if out_fmt == "msh":
        expected = {}
        for (t, _), values in zip(ref_cells, _cell_values(ref, source_tags)):
            for tag in np.unique(values):
                name = GROUPS[(DIM[t], int(tag))] if in_fmt.startswith("msh") else ""
                n = expected.get((DIM[t], int(tag)), (name, 0))[1]
                expected[(DIM[t], int(tag))] = (name, n + int(np.sum(values == tag)))
        assert _gmsh_groups(dst) == expected
        assert set(expected) == set(GROUPS)


@pytest.mark.parametrize("fmt", ["off", "stl", "obj", "mesh", "xdmf"])
def test_cell_types_a_format_cannot_hold_are_refused(tmp_path, fmt):
    if fmt == "xdmf":
        pytest.importorskip("h5py")
    _, blocks, _ = _squares()
    if fmt == "xdmf":  # mixed topologies cannot have vertices
        blocks, lost = blocks + [("vertex", np.array([[0], [6]]))], "vertex cells (2)"
    elif fmt == "mesh":  # Medit holds the 2D blocks and lines, not vertices
        blocks, lost = blocks + [("vertex", np.array([[0], [6]]))], "vertex cells (2)"
    elif fmt == "obj":
        lost = "line cells (6)"
    else:
        lost = "quad cells (9), line cells (6)"
    src, dst = _vtu(tmp_path, blocks), tmp_path / f"out.{fmt}"
    code, _, err = run("smooth", src, dst, "-q", "--max-iterations", "2")
    assert code == EXIT_WRITE
    assert f"format cannot hold {lost}; nothing was written" in err
    assert "--allow-lossy" in err
    assert not dst.exists()
    code, _, err = run("smooth", src, dst, "-q", "--max-iterations", "2", "--allow-lossy")
    assert code == EXIT_OK, err
    back = meshio.read(dst)
    kept = [t for t, _ in blocks if t not in lost]
    assert sorted({b.type for b in back.cells}) == sorted(set(kept))


def test_data_a_format_cannot_hold_is_refused(tmp_path):
    """PLY keeps scalar point data, not vectors, and no cell data."""
    pts, blocks, phys = _squares()
    n = len(pts)
    src = _vtu(tmp_path, blocks, point_data={"temperature": np.arange(n) / 2, "velocity": np.ones((n, 3))},
               cell_data={"material": [np.arange(len(b[1])) for b in blocks], "gmsh:physical": phys})
    dst = tmp_path / "out.ply"
    code, _, err = run("smooth", src, dst, "-q", "--max-iterations", "2")
    assert code == EXIT_WRITE
    assert ("PLY format cannot hold point data 'velocity' (3 components), cell data 'material', "
            "cell data 'gmsh:physical'; nothing was written") in err
    assert not dst.exists()
    code, _, err = run("quality", src, "--write", dst)
    assert code == EXIT_WRITE and "cell data 'material'" in err and not dst.exists()
    code, _, err = run("quality", src, "--write", dst, "--allow-lossy")
    assert code == EXIT_OK, err
    back = meshio.read(dst)
    assert sorted(back.point_data) == ["temperature"] and back.cell_data == {}
    assert np.array_equal(back.point_data["temperature"], np.arange(n) / 2)


def test_steps_follow_allow_lossy(tmp_path):
    """``--steps`` snapshots are refused like the output, before the run starts."""
    _, blocks, _ = _squares()
    src = _vtu(tmp_path, blocks[1:2])  # quads only
    pattern = str(tmp_path / "s_{}.off")
    code, _, err = run("smooth", src, tmp_path / "o.vtu", "-q", "--max-iterations", "2", "--steps", pattern)
    assert code == EXIT_WRITE and "OFF format cannot hold quad cells (9)" in err
    assert not (tmp_path / "s_0.off").exists() and not (tmp_path / "o.vtu").exists()
    code, _, err = run("smooth", src, tmp_path / "o.vtu", "-q", "--max-iterations", "2", "--steps", pattern,
                       "--allow-lossy")
    assert code == EXIT_OK, err
    assert (tmp_path / "s_0.off").exists() and (tmp_path / "o.vtu").exists()
