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
