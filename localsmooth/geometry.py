"""Analytic boundary geometry that sliding nodes follow exactly.

Each shape projects a point onto itself and gives the tangent directions there.
Attach shapes to nodes with ``Smoother(..., boundary='slide', geometry=[...])``:
each entry is a shape (applied to the boundary nodes lying on it, within ``1e-9``
of the mesh size) or a pair ``(nodes, shape)`` with ``nodes`` an index array, a
boolean mask or a predicate ``f(points) -> mask``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

# codes used by the kernels; parameters are packed into 10 floats
LINE, CIRCLE, PLANE, SPHERE, CYLINDER = 1, 2, 3, 4, 5
N_PARAMS = 10


def _unit(v):
    v = np.asarray(v, dtype=float)
    n = np.linalg.norm(v)
    if not n > 0:
        raise ValueError("direction vectors must be non-zero")
    return v / n


def _vec3(v):
    v = np.asarray(v, dtype=float).ravel()
    if v.size not in (2, 3):
        raise ValueError(f"expected a 2D or 3D vector, got {v}")
    return np.r_[v, 0.0] if v.size == 2 else v


def _check(shape, points=(), directions=(), radii=()):
    """Refuse, naming the parameter, non-finite coordinates, zero or non-finite
    direction vectors and radii that are not finite and positive."""
    name = type(shape).__name__
    for field_ in points + directions:
        value = getattr(shape, field_)
        try:
            v = _vec3(value)
        except (TypeError, ValueError):
            raise ValueError(f"{name} {field_} must be a 2D or 3D vector, got {value!r}") from None
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{name} {field_} must be finite, got {value!r}")
        if field_ in directions and not np.linalg.norm(v) > 0:
            raise ValueError(f"{name} {field_} must be a non-zero vector, got {value!r}")
    for field_ in radii:
        value = getattr(shape, field_)
        try:
            r = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{name} {field_} must be a number, got {value!r}") from None
        if not (np.isfinite(r) and r > 0):
            raise ValueError(f"{name} {field_} must be finite and positive, got {value!r}")


@dataclass(frozen=True)
class Line:
    """The straight line through ``point`` along ``direction``."""

    point: tuple
    direction: tuple

    def __post_init__(self):
        _check(self, ("point",), ("direction",))

    def pack(self):
        return LINE, np.r_[_vec3(self.point), _unit(_vec3(self.direction)), 0, 0, 0, 0][:N_PARAMS]

    def distance(self, x):
        p, d = _vec3(self.point), _unit(_vec3(self.direction))
        r = _pad(x) - p
        return np.linalg.norm(r - np.outer(r @ d, d), axis=1)


@dataclass(frozen=True)
class Circle:
    """The circle of ``radius`` about ``center``; in 3D in the plane normal to ``normal``."""

    center: tuple
    radius: float
    normal: tuple = (0.0, 0.0, 1.0)

    def __post_init__(self):
        _check(self, ("center",), ("normal",), ("radius",))

    def pack(self):
        return CIRCLE, np.r_[_vec3(self.center), _unit(_vec3(self.normal)), float(self.radius), 0, 0, 0][:N_PARAMS]

    def distance(self, x):
        c, n = _vec3(self.center), _unit(_vec3(self.normal))
        r = _pad(x) - c
        axial = r @ n
        radial = np.linalg.norm(r - np.outer(axial, n), axis=1)
        return np.hypot(axial, radial - self.radius)


@dataclass(frozen=True)
class Plane:
    """The plane through ``point`` with normal ``normal`` (3D)."""

    point: tuple
    normal: tuple

    def __post_init__(self):
        _check(self, ("point",), ("normal",))

    def pack(self):
        return PLANE, np.r_[_vec3(self.point), _unit(_vec3(self.normal)), 0, 0, 0, 0][:N_PARAMS]

    def distance(self, x):
        return np.abs((_pad(x) - _vec3(self.point)) @ _unit(_vec3(self.normal)))


@dataclass(frozen=True)
class Sphere:
    """The sphere of ``radius`` about ``center`` (3D)."""

    center: tuple
    radius: float

    def __post_init__(self):
        _check(self, ("center",), (), ("radius",))

    def pack(self):
        return SPHERE, np.r_[_vec3(self.center), 0, 0, 0, float(self.radius), 0, 0, 0][:N_PARAMS]

    def distance(self, x):
        return np.abs(np.linalg.norm(_pad(x) - _vec3(self.center), axis=1) - self.radius)


@dataclass(frozen=True)
class Cylinder:
    """The infinite cylinder of ``radius`` about the axis through ``point`` along ``axis`` (3D)."""

    point: tuple
    axis: tuple
    radius: float

    def __post_init__(self):
        _check(self, ("point",), ("axis",), ("radius",))

    def pack(self):
        return CYLINDER, np.r_[_vec3(self.point), _unit(_vec3(self.axis)), float(self.radius), 0, 0, 0][:N_PARAMS]

    def distance(self, x):
        p, a = _vec3(self.point), _unit(_vec3(self.axis))
        r = _pad(x) - p
        return np.abs(np.linalg.norm(r - np.outer(r @ a, a), axis=1) - self.radius)


SHAPES = (Line, Circle, Plane, Sphere, Cylinder)

#: the fields of each shape that are positions and lengths (the others are directions)
_POSITIONS = {Line: ("point",), Circle: ("center",), Plane: ("point",), Sphere: ("center",), Cylinder: ("point",)}
_LENGTHS = {Circle: ("radius",), Sphere: ("radius",), Cylinder: ("radius",)}


def framed(shape, shift, scale: float):
    """The same shape in the coordinates ``(x - shift) / scale``."""
    changes = {}
    for f in _POSITIONS[type(shape)]:
        v = np.asarray(getattr(shape, f), dtype=float)
        changes[f] = tuple((v - np.asarray(shift, dtype=float)[: v.size]) / scale)
    for f in _LENGTHS.get(type(shape), ()):
        changes[f] = float(getattr(shape, f)) / scale
    return dataclasses.replace(shape, **changes)


def _pad(x):
    x = np.atleast_2d(np.asarray(x, dtype=float))
    return np.column_stack([x, np.zeros(len(x))]) if x.shape[1] == 2 else x


def parse(text: str):
    """A shape from the CLI form ``circle:cx,cy,r``, ``line:px,py,dx,dy``,
    ``plane:px,py,pz,nx,ny,nz``, ``sphere:cx,cy,cz,r``, ``cylinder:px,py,pz,ax,ay,az,r``
    (3D circles: ``circle:cx,cy,cz,nx,ny,nz,r``)."""
    try:
        name, args = text.split(":", 1)
        v = [float(a) for a in args.split(",")]
    except ValueError:
        raise ValueError(f"cannot read geometry {text!r}; expected NAME:NUMBERS") from None
    name = name.strip().lower()
    t = lambda a: tuple(a)  # noqa: E731
    forms = {
        ("line", 4): lambda: Line(t(v[:2]), t(v[2:])),
        ("line", 6): lambda: Line(t(v[:3]), t(v[3:])),
        ("circle", 3): lambda: Circle(t(v[:2]), v[2]),
        ("circle", 7): lambda: Circle(t(v[:3]), v[6], t(v[3:6])),
        ("plane", 6): lambda: Plane(t(v[:3]), t(v[3:])),
        ("sphere", 4): lambda: Sphere(t(v[:3]), v[3]),
        ("cylinder", 7): lambda: Cylinder(t(v[:3]), t(v[3:6]), v[6]),
    }
    make = forms.get((name, len(v)))
    if make is None:
        raise ValueError(f"cannot read geometry {text!r}: see `localsmooth smooth --help` for the forms")
    try:
        return make()
    except ValueError as exc:
        raise ValueError(f"geometry {text!r}: {exc}") from None
