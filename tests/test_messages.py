"""Nothing accepted in silence: input that is partly ignored gets a warning naming
what, how much and why; arguments that would give a wrong result are refused
before any work starts."""

import numpy as np
import pytest

from localsmooth import generate as g
from localsmooth.geometry import Circle, Cylinder, Line, Plane, Sphere, parse
from localsmooth.mesh import build_model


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
    from localsmooth.errors import LocalsmoothWarning

    assert issubclass(LocalsmoothWarning, UserWarning)
    p, c = g.rectangle_triangles(3, 3)
    p = np.vstack([p, [[5.0, 5.0]]])
    with pytest.warns(LocalsmoothWarning, match=r"1 point\(s\) are used by no cell and stay where they are"):
        build_model(p, c)
