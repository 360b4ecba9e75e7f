"""Nothing accepted in silence: input that is partly ignored gets a warning naming
what, how much and why; arguments that would give a wrong result are refused
before any work starts."""

import warnings

import numpy as np
import pytest

from localsmooth import InvalidMeshError, Smoother, UnsupportedCellTypeError
from localsmooth import generate as g
from localsmooth.cells import TETRA
from localsmooth.errors import LocalsmoothWarning
from localsmooth.geometry import Circle, Cylinder, Line, Plane, Sphere, parse
from localsmooth.mesh import build_model
from localsmooth.topology.boundary import boundary_facets


@pytest.mark.parametrize("text, message", [
    ("circle:0,0,-1", r"geometry 'circle:0,0,-1': Circle radius must be finite and positive, got -1\.0"),
    ("circle:0,0,0", r"Circle radius must be finite and positive, got 0\.0"),
    ("circle:nan,0,1", r"geometry 'circle:nan,0,1': Circle center must be finite"),
    ("circle:0,0,inf", r"Circle radius must be finite and positive, got inf"),
    ("circle:0,0,0,0,0,0,1", r"Circle normal must be a non-zero vector"),
    ("line:0,0,0,0", r"Line direction must be a non-zero vector"),
    ("line:0,inf,1,0", r"Line point must be finite"),
    ("plane:0,0,0,0,0,0", r"Plane normal must be a non-zero vector"),
    ("plane:0,0,0,nan,0,1", r"Plane normal must be finite"),
    ("sphere:0,0,0,-2", r"Sphere radius must be finite and positive"),
    ("cylinder:0,0,0,0,0,0,1", r"Cylinder axis must be a non-zero vector"),
    ("cylinder:0,0,0,0,0,1,nan", r"Cylinder radius must be finite and positive"),
])
def test_parse_refuses_bad_parameters(text, message):
    with pytest.raises(ValueError, match=message):
        parse(text)


def test_shape_constructors_refuse_bad_parameters():
    with pytest.raises(ValueError, match=r"Circle radius must be finite and positive, got -1"):
        Circle((0, 0), -1)
    with pytest.raises(ValueError, match=r"Circle center must be finite"):
        Circle((np.nan, 0), 1)
    with pytest.raises(ValueError, match=r"Circle normal must be a 2D or 3D vector"):
        Circle((0, 0), 1, normal=(1,))
    with pytest.raises(ValueError, match=r"Sphere radius must be a number"):
        Sphere((0, 0, 0), "big")
    with pytest.raises(ValueError, match=r"Line direction must be a non-zero vector"):
        Line((0, 0), (0, 0))
    with pytest.raises(ValueError, match=r"Plane point must be finite"):
        Plane((0, 0, np.inf), (0, 0, 1))
    with pytest.raises(ValueError, match=r"Cylinder radius must be finite and positive"):
        Cylinder((0, 0, 0), (0, 0, 1), 0.0)
    # good parameters still give the shapes
    assert parse("circle:0,0,1") == Circle((0.0, 0.0), 1.0)
    assert parse("cylinder:0,0,0,0,0,1,2") == Cylinder((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 2.0)


def test_existing_mesh_warnings_are_localsmooth_warnings():
    assert issubclass(LocalsmoothWarning, UserWarning)
    p, c = g.rectangle_triangles(3, 3)
    p = np.vstack([p, [[5.0, 5.0]]])
    with pytest.warns(LocalsmoothWarning, match=r"1 point\(s\) are used by no cell and stay where they are"):
        build_model(p, c)


def test_unknown_cell_type_is_refused():
    p, c = g.rectangle_triangles(3, 3)
    with pytest.raises(UnsupportedCellTypeError,
                       match=r"unknown cell type\(s\) 'quadrilateral' .*smoothed: triangle, quad, tetra"):
        build_model(p, {"triangle": c, "quadrilateral": np.array([[0, 1, 5, 4]])})
    with pytest.raises(UnsupportedCellTypeError, match=r"unknown cell type\(s\) 'quadrilateral'"):
        build_model(p, {"quadrilateral": np.array([[0, 1, 5, 4]])})


def test_polygons_beside_triangles_warn_they_are_not_smoothed():
    p, c = g.rectangle_triangles(3, 3)
    # the first square of the grid as one polygon, its two triangles dropped
    with pytest.warns(LocalsmoothWarning,
                      match=r"^1 polygon cell\(s\) \(cell block 1\) are not smoothed: a 2D mesh smooths only "
                            r"triangle and quad cells; their nodes are held in place unless fix_lower_dim=False$"):
        m = build_model(p, [("triangle", c[2:]), ("polygon", np.array([[0, 1, 5, 4]]))])
    assert m.n_cells == len(c) - 2 and m.lower_dim_nodes[[0, 1, 4, 5]].all()
    assert "1 polygon cell(s)" in m.warnings[0]


def test_lines_and_vertices_in_2d_pass_through_without_a_word():
    p, c = g.rectangle_triangles(3, 3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m = build_model(p, [("triangle", c), ("line", np.array([[0, 1], [1, 2]])), ("vertex", np.array([[0]]))])
    assert m.warnings == ()


def _tets_with_faces():
    p, c = g.box_mesh(2, "tet")
    tet = c["tetra"]
    bf, _, _ = boundary_facets(tet, np.full(len(tet), TETRA))
    return p, tet, bf[:, :3]


def test_surface_triangles_that_are_faces_of_the_tetrahedra_pass_silently():
    p, tet, faces = _tets_with_faces()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m = build_model(p, [("tetra", tet), ("triangle", faces[:, ::-1]), ("line", faces[:3, :2])])
    assert m.dim == 3 and m.warnings == ()


def test_triangles_that_are_not_faces_of_the_tetrahedra_warn():
    p, tet, faces = _tets_with_faces()
    # node 13 is the cube's centre: no tetrahedron has the face (0, 8, 13) with
    # both 0 and 8 corners of the cube
    stray = np.array([[0, 8, 13], [0, 26, 13]])
    assert not any(set(s) <= set(t) for s in stray.tolist() for t in tet.tolist())
    with pytest.warns(LocalsmoothWarning,
                      match=r"^2 of the \d+ triangle cell\(s\) of cell block 1 are not faces of the volume cells, "
                            r"first: cell \d+ \[0, 8, 13\], cell \d+ \[0, 26, 13\]; surface cells of a volume mesh "
                            r"are passed through, not smoothed, and their nodes are held in place"):
        build_model(p, [("tetra", tet), ("triangle", np.vstack([faces, stray]))])


def test_polygons_in_a_volume_mesh_warn():
    p, tet, _ = _tets_with_faces()
    with pytest.warns(LocalsmoothWarning,
                      match=r"^1 polygon cell\(s\) \(cell block 1\) are not smoothed: a 3D mesh smooths only "
                            r"tetra, hexahedron, wedge and pyramid cells"):
        build_model(p, [("tetra", tet), ("polygon", np.array([[0, 1, 2, 5, 4]]))])


@pytest.mark.parametrize("cells_of", [lambda c: c, lambda c: {"quad": c}])
def test_a_mesh_in_the_xz_plane_is_refused_naming_z_const(cells_of):
    p, c = g.rectangle_quads(3, 3)
    xz = np.column_stack([p[:, 0], np.full(len(p), 2.0), p[:, 1]])
    with pytest.raises(InvalidMeshError,
                       match=r"lies in a plane, but not in a z = const plane \(its normal is \(0, 1, 0\), z varies "
                             r"by 1\); only meshes in a z = const plane are smoothed as 2D meshes"):
        build_model(xz, cells_of(c))
    bent = xz.copy()
    bent[5, 1] += 0.1  # no longer in any plane (a bare 4-column array would be read as tetrahedra)
    with pytest.raises(InvalidMeshError, match=r"the surface mesh is not planar \(z varies by 1\)"):
        build_model(bent, {"quad": c})


def test_points_with_another_column_count_are_refused():
    p, c = g.rectangle_triangles(3, 3)
    sm = Smoother(p, c)
    with pytest.raises(InvalidMeshError, match=r"points must have shape \(16, 2\) like the mesh's own points, "
                                               r"got \(16, 3\)"):
        sm.smooth(np.column_stack([p, np.zeros(len(p))]))
    p3, c3 = g.box_mesh(2, "tet")
    sm3 = Smoother(p3, c3)
    with pytest.raises(InvalidMeshError, match=r"points must have shape \(27, 3\) like the mesh's own points, "
                                               r"got \(27, 4\)"):
        sm3.smooth(np.column_stack([p3, np.ones(len(p3))]))
    with pytest.raises(InvalidMeshError, match=r"points must have shape \(27, 3\)"):
        sm3.quality(p3[:, :2])


def test_planar_mesh_with_z_refuses_points_off_its_plane():
    p, c = g.rectangle_triangles(3, 3)
    p3 = np.column_stack([p, np.full(len(p), 2.5)])
    sm = Smoother(p3, c)
    moved = p3.copy()
    moved[[3, 7], 2] = [2.6, 0.0]
    with pytest.raises(InvalidMeshError,
                       match=r"the z column of points differs from the planar mesh's z at 2 node\(s\), first: "
                             r"\[3, 7\] \(by up to 2\.5\); only x and y of a 2D mesh are smoothed and z is kept"):
        sm.smooth(moved)
    moved[7, 2] = np.nan
    with pytest.raises(InvalidMeshError, match=r"at 2 node\(s\), first: \[3, 7\] \(by up to 0\.1\)"):
        sm.smooth(moved)
    with pytest.raises(InvalidMeshError, match=r"points must have shape \(16, 3\) like the mesh's own points "
                                               r"\(or \(16, 2\)\), got \(16, 4\)"):
        sm.smooth(np.column_stack([p3, p3[:, :1]]))
    # its own z, or x and y alone, are accepted
    assert sm.quality(p3).n_inverted_points == 0
    assert sm.quality(p).n_inverted_points == 0


def test_non_manifold_edges_warn_naming_them():
    p, c = g.rectangle_triangles(3, 3)
    # a third triangle on the interior edge (5, 6), over a new node
    p = np.vstack([p, [[0.5, 0.2]]])
    c = np.vstack([c, [[6, 5, 16]]])
    with pytest.warns(LocalsmoothWarning,
                      match=r"^sheet: 1 non-manifold edge\(s\) \(three or more cells on one edge\), first by their "
                            r"nodes: \[5, 6\]; the boundary detection and the sliding assume a manifold mesh: the "
                            r"nodes of these edges are treated as boundary nodes$"):
        sm = Smoother(p, c, name="sheet")
    assert sm.boundary[[5, 6]].all()


def test_non_manifold_faces_warn_naming_them():
    # three tetrahedra on the face (0, 1, 2), and three on the face (0, 1, 6)
    p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.2, 0.2, 1], [0.2, 0.2, -1], [0.3, 0.3, 2], [0.5, -1, 0.5],
                  [0.5, -0.5, -2]], float)
    tets = np.array([[0, 1, 2, 3], [0, 2, 1, 4], [0, 1, 2, 5], [0, 1, 3, 6], [0, 6, 1, 7], [0, 1, 6, 4]])
    with pytest.warns(LocalsmoothWarning,
                      match=r"^2 non-manifold face\(s\) \(three or more cells on one face\), first by their nodes: "
                            r"\[0, 1, 2\], \[0, 1, 6\]; the boundary detection and the sliding assume a manifold "
                            r"mesh: the nodes of these faces are treated as boundary nodes$"):
        Smoother(p, tets, reorder=False)


def test_manifold_meshes_raise_no_non_manifold_warning():
    p, c = g.box_mesh(2, "tet")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Smoother(p, c)
        Smoother(*g.rectangle_quads(3, 3))


def test_a_shape_on_no_boundary_node_warns():
    p, c = g.rectangle_triangles(3, 3)  # the unit square
    with pytest.warns(LocalsmoothWarning,
                      match=r"^geometry Circle\(center=\(0\.5, 0\.5\), radius=2\.0, normal=\(0\.0, 0\.0, 1\.0\)\): "
                            r"no boundary node lies on it \(within 1e-09\), so it is ignored$"):
        sm = Smoother(p, c, boundary="slide", geometry=[Circle((0.5, 0.5), 2.0)])
    assert sm.class_counts().get("analytic", 0) == 0

    def far(x):
        return x + 5.0

    with pytest.warns(LocalsmoothWarning, match=r"geometry projector .*far: no boundary node lies on it"):
        Smoother(p, c, boundary="slide", geometry=[far])
    with warnings.catch_warnings():  # a shape the boundary lies on: no word
        warnings.simplefilter("error")
        sm = Smoother(p, c, boundary="slide", geometry=[Line((0, 0), (1, 0))])
    assert sm.class_counts()["analytic"] > 0


@pytest.mark.parametrize("text, message", [("circle:0,0,-1", "Circle radius must be finite and positive"),
                                           ("circle:nan,0,1", "Circle center must be finite")])
def test_cli_geometry_with_bad_parameters_is_a_usage_error(tmp_path, capsys, text, message):
    import io

    from localsmooth.cli import EXIT_USAGE, main

    err = io.StringIO()
    try:
        code = main(["smooth", str(tmp_path / "in.vtu"), str(tmp_path / "out.vtu"), "--geometry", text],
                    out=io.StringIO(), err=err)
    except SystemExit as exc:
        code = exc.code
    assert code == EXIT_USAGE
    assert message in err.getvalue() + capsys.readouterr().err
