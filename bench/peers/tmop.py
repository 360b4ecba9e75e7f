"""MFEM's TMOP (Target-Matrix Optimization Paradigm) on localsmooth's meshes.

The functional. For a target ``W_T`` at each quadrature point and the physical
Jacobian ``A`` of the map from MFEM's reference element, TMOP minimises

    F(x) = sum_e sum_q w_q det(W_T) mu(A W_T^{-1}),

``w_q`` the weights of the quadrature rule on the reference element. With

* the metric ``mu = (1 - theta) mu_2 + theta mu_56`` in 2D and
  ``(1 - theta) mu_304 + theta mu_316`` in 3D (a combo metric), which is
  ``E_theta - 1`` (see the TMOP equivalence test of tests/test_metric.py);
* the target ``IDEAL_SHAPE_EQUAL_SIZE``, ``W_T = c W_ideal`` with ``W_ideal``
  MFEM's Jacobian from the reference element to the perfect element with unit
  edges (the same cells as localsmooth's reference cells, up to a rotation, which
  no metric sees) and ``det W_T = s * avg_volume``, ``avg_volume`` the mean
  physical element volume and ``s`` the target's volume scale;
* the volume scale ``s = 1 / |K_ref|`` (2 for triangles, 6 for tetrahedra, 1 for
  quadrilaterals and hexahedra): MFEM's ``det W_T = avg_volume`` sizes a simplex
  target at ``|K_ref| avg_volume``, half (a sixth) of the mean triangle (tet);
  with the scale the target cell has the mean volume, as localsmooth's ``v``;
* a rule whose points are the cell corners: the tensor Gauss-Lobatto rule with 2
  points per direction on quadrilaterals and hexahedra (weights ``1/4``, ``1/8``),
  the one-point rule on simplices (``S`` is constant there),

the TMOP Jacobian at a corner is localsmooth's ``J_q`` (the same two or three
edges), ``A W_T^{-1} = S_q / v^{1/n}`` with ``v = c^n = avg_volume / |K_ideal|``,
so ``mu(A W_T^{-1}) = E_theta(S_q) - 1`` under localsmooth's size target ``v``,
and ``w_q det W_T = v sigma_q``. Hence exactly

    F = v (I_h - sum_c sum_q sigma_q),

a constant factor ``v`` and offset ``v * (total reference measure)``, for every
mesh on which localsmooth uses the size target ``v``. That is ``target='mean'``
on simplices and quadrilaterals; on hexahedra MFEM's element volume (which the
target averages) is the one-point rule, ``det J`` at the centre, which is neither
the exact trilinear volume nor the corner rule's mean ``det S``, so pass
:attr:`TmopProblem.target_size` as localsmooth's ``target`` there.

The optimiser is TMOP's own damped Newton (``TMOPNewtonSolver``: Newton steps
from a MINRES solve with a Jacobi preconditioner, a backtracking line search that
rejects inverted points and energy increase) with every boundary node fixed.
"""

from __future__ import annotations

import os
import tempfile
import time
from typing import NamedTuple

import numpy as np

GEOMETRY = {"triangle": 2, "quad": 3, "tetra": 4, "hexahedron": 5}  # mfem::Geometry::Type
DIM = {"triangle": 2, "quad": 2, "tetra": 3, "hexahedron": 3}
REF_MEASURE = {"triangle": 0.5, "quad": 1.0, "tetra": 1.0 / 6.0, "hexahedron": 1.0}  # MFEM's reference
METRICS = ("same", "shape")


class _Namespace:
    """MFEM's serial module with its TMOP modules (which ``mfem.ser`` does not import)."""

    def __init__(self, *modules):
        self._modules = modules

    def __getattr__(self, name):
        for m in self._modules:
            if hasattr(m, name):
                return getattr(m, name)
        raise AttributeError(name)


_NS = None


def _mfem():
    global _NS
    if _NS is None:
        try:
            import mfem.ser as ser
            from mfem._ser import tmop, tmop_tools
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ImportError("the TMOP peer needs MFEM's Python package: pip install mfem") from exc
        _NS = _Namespace(ser, tmop, tmop_tools)
    return _NS


def cell_type(cells: np.ndarray, dim: int) -> str:
    """meshio name of a single-type cell array."""
    nv = np.asarray(cells).shape[1]
    name = {(2, 3): "triangle", (2, 4): "quad", (3, 4): "tetra", (3, 8): "hexahedron"}.get((dim, nv))
    if name is None:
        raise ValueError(f"TMOP peer: no supported cell type with {nv} vertices in {dim}D "
                         "(triangle, quad, tetra, hexahedron)")
    return name


def write_mfem_mesh(path, points: np.ndarray, cells: np.ndarray, ctype: str) -> None:
    """Write a single-type mesh in MFEM's ``mesh v1.0`` format (no boundary elements;
    vertex numbering and order as given, which for these types is meshio's = MFEM's)."""
    pts = np.ascontiguousarray(points, dtype=float)
    c = np.asarray(cells, dtype=np.int64)
    dim = DIM[ctype]
    with open(path, "w") as fh:
        fh.write(f"MFEM mesh v1.0\n\ndimension\n{dim}\n\nelements\n{len(c)}\n")
        lead = np.column_stack([np.ones(len(c), np.int64), np.full(len(c), GEOMETRY[ctype])])
        np.savetxt(fh, np.hstack([lead, c]), fmt="%d")
        fh.write(f"\nboundary\n0\n\nvertices\n{len(pts)}\n{dim}\n")
        np.savetxt(fh, pts[:, :dim], fmt="%.17g")


class TmopProblem:
    """A mesh, its TMOP nonlinear form and solver, for one ``theta``.

    Parameters
    ----------
    points, cells
        Coordinates ``(n, dim)`` and one cell array (triangle, quad, tetra or
        hexahedron, positively oriented, meshio vertex order).
    theta
        Weight of the size term, as in localsmooth.
    fixed
        Boolean mask or indices of the nodes held fixed (the boundary).
    metric
        ``'same'``: localsmooth's functional (module docstring). ``'shape'``:
        TMOP's plain shape optimisation as MFEM's examples run it, the shape
        metric ``mu_2`` (2D) or ``mu_303`` (3D), ideal-shape-unit-size target, MFEM's
        default quadrature of the integrator; its energy is not ``I_h``.
    """

    def __init__(self, points, cells, *, theta: float = 0.5, fixed=None, metric: str = "same"):
        mfem = _mfem()
        if metric not in METRICS:
            raise ValueError(f"metric must be one of {METRICS}, got {metric!r}")
        if not 0.0 <= theta < 1.0:
            raise ValueError("theta must lie in [0, 1)")
        pts = np.asarray(points, dtype=float)
        cells = np.asarray(cells, dtype=np.int64)
        self.dim = dim = pts.shape[1]
        self.ctype = ctype = cell_type(cells, dim)
        self.n_points = n = pts.shape[0]
        self.theta, self.metric_kind = float(theta), metric
        fd, path = tempfile.mkstemp(suffix=".mesh")
        os.close(fd)
        try:
            write_mfem_mesh(path, pts, cells, ctype)
            # no edge generation needed; no refinement marking (it reorders tet vertices);
            # no orientation fix (tangled input stays as given)
            self.mesh = mfem.Mesh(path, 0, 0, False)
        finally:
            os.unlink(path)
        self.fec = mfem.H1_FECollection(1, dim)
        self.fes = mfem.FiniteElementSpace(self.mesh, self.fec, dim, mfem.Ordering.byNODES)
        self.mesh.SetNodalFESpace(self.fes)
        self.x = self.mesh.GetNodes()
        # order-1 H1 dofs are the vertices, in vertex order (checked, not assumed)
        got = np.array(self.x.GetDataArray(), copy=True).reshape(dim, n).T
        if not np.allclose(got, pts[:, :dim], rtol=0, atol=1e-12 * (1 + np.abs(pts).max())):
            raise RuntimeError("MFEM's nodal dofs are not in vertex order")
        mask = np.zeros(n, bool)
        if fixed is not None:
            f = np.asarray(fixed)
            mask[f if f.dtype != bool else np.flatnonzero(f)] = True
        self.fixed = mask
        ids = np.flatnonzero(mask)
        self._ess = mfem.intArray([int(i) for i in (ids[None, :] + n * np.arange(dim)[:, None]).ravel()])

        # metric, target, quadrature
        self._keep = []
        if metric == "same":
            a, b = ((mfem.TMOP_Metric_002(), mfem.TMOP_Metric_056()) if dim == 2
                    else (mfem.TMOP_Metric_304(), mfem.TMOP_Metric_316()))
            combo = mfem.TMOP_Combo_QualityMetric()
            combo.AddQualityMetric(a, 1.0 - theta)
            combo.AddQualityMetric(b, theta)
            self._keep += [a, b]
            self.qmetric = combo
            tc = mfem.TargetConstructor(mfem.TargetConstructor.IDEAL_SHAPE_EQUAL_SIZE)
            tc.SetVolumeScale(1.0 / REF_MEASURE[ctype])
            if ctype in ("quad", "hexahedron"):
                self.irules = mfem.IntegrationRules(0, mfem.Quadrature1D.GaussLobatto)
                order = 1  # 2 Gauss-Lobatto points per direction: the corners
            else:
                self.irules = mfem.IntegrationRules(0, mfem.Quadrature1D.GaussLegendre)
                order = 0  # one point (S is constant)
        else:
            self.qmetric = mfem.TMOP_Metric_002() if dim == 2 else mfem.TMOP_Metric_303()
            tc = mfem.TargetConstructor(mfem.TargetConstructor.IDEAL_SHAPE_UNIT_SIZE)
            self.irules = mfem.IntegrationRules(0, mfem.Quadrature1D.GaussLegendre)
            order = 8  # the order of MFEM's mesh-optimizer example default (quad_order 8)
        self._x0 = mfem.GridFunction(self.fes)
        self._x0.Assign(self.x)
        tc.SetNodes(self._x0)
        self.target = tc
        self.integ = mfem.TMOP_Integrator(self.qmetric, tc)
        self.integ.SetIntegrationRules(self.irules, order)
        self.ir = self.irules.Get(GEOMETRY[ctype], order)
        self.nlf = mfem.NonlinearForm(self.fes)
        self.nlf.AddDomainIntegrator(self.integ)
        self.nlf.SetEssentialVDofs(self._ess)
        vol = sum(self.mesh.GetElementVolume(e) for e in range(self.mesh.GetNE())) if n <= 20000 else None
        self._volume = vol

    # ------------------------------------------------------------------
    @property
    def points(self) -> np.ndarray:
        """Current node coordinates ``(n, dim)`` (a copy)."""
        return np.array(self.x.GetDataArray(), copy=True).reshape(self.dim, self.n_points).T.copy()

    def set_points(self, points) -> None:
        """Move the nodes to ``points`` (the target sizes stay those of construction)."""
        arr = np.asarray(points, dtype=float)[:, : self.dim]
        self.x.GetDataArray()[:] = arr.T.ravel()

    @property
    def target_size(self) -> float:
        """localsmooth's ``v`` that TMOP's target corresponds to: MFEM's mean element
        volume of the construction mesh (one-point rule on hexahedra, exact on the
        other types) over the ideal unit-edge cell's volume."""
        mesh_volume = self._volume
        if mesh_volume is None:
            mesh_volume = sum(self.mesh.GetElementVolume(e) for e in range(self.mesh.GetNE()))
            self._volume = mesh_volume
        from localsmooth import cells as ct

        code = {"triangle": ct.TRIANGLE, "quad": ct.QUAD, "tetra": ct.TETRA, "hexahedron": ct.HEX}[self.ctype]
        return mesh_volume / self.mesh.GetNE() / ct.REFERENCE_MEASURE[code]

    def energy(self, points=None) -> float:
        """TMOP's energy ``F`` of ``points`` (default: the current nodes)."""
        mfem = _mfem()
        if points is None:
            return float(self.nlf.GetEnergy(self.x))
        v = mfem.Vector(np.ascontiguousarray(np.asarray(points, float)[:, : self.dim].T.ravel()))
        return float(self.nlf.GetEnergy(v))

    def optimize(self, *, max_iter: int = 200, rel_tol: float = 1e-10, lin_iter: int = 100,
                 lin_rel_tol: float = 1e-12, print_level: int = -1) -> "TmopResult":
        """Run TMOP's Newton solver from the current nodes; they are updated in place.

        ``rel_tol`` bounds the norm of the (essential-dof-free) gradient relative to
        its initial norm. The returned time is that of ``TMOPNewtonSolver.Mult``
        alone: Newton iterations, linear solves, line searches, and the setup of
        the solver's operator (assembly happens inside).
        """
        mfem = _mfem()
        lin = mfem.MINRESSolver()
        lin.SetMaxIter(int(lin_iter))
        lin.SetRelTol(float(lin_rel_tol))
        lin.SetAbsTol(0.0)
        lin.SetPrintLevel(-1)
        prec = mfem.DSmoother(1, 1.0, 1)  # l1-Jacobi, as MFEM's mesh-optimizer example
        lin.SetPreconditioner(prec)
        solver = mfem.TMOPNewtonSolver(self.ir, 0)
        solver.SetIntegrationRules(self.irules, self.ir.GetOrder())
        solver.SetOperator(self.nlf)
        solver.SetPreconditioner(lin)
        solver.SetMaxIter(int(max_iter))
        solver.SetRelTol(float(rel_tol))
        solver.SetAbsTol(0.0)
        solver.SetPrintLevel(int(print_level))
        b = mfem.Vector(0)
        e0 = self.energy()
        t0 = time.perf_counter()
        solver.Mult(b, self.x)
        seconds = time.perf_counter() - t0
        self._keep += [lin, prec, solver]
        return TmopResult(self.points, int(solver.GetNumIterations()), bool(solver.GetConverged()),
                          seconds, e0, self.energy())


class TmopResult(NamedTuple):
    points: np.ndarray
    iterations: int  # Newton iterations
    converged: bool
    seconds: float  # wall time of the Newton solve alone
    energy_before: float
    energy_after: float


def optimize(points, cells, *, theta: float = 0.5, fixed=None, metric: str = "same", **options) -> TmopResult:
    """One call: build the problem on ``points``/``cells`` and run TMOP's Newton."""
    return TmopProblem(points, cells, theta=theta, fixed=fixed, metric=metric).optimize(**options)
