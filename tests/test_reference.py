"""The reference global Newton method (localsmooth.global_newton): cell derivatives, the
assembled system, the barrier step, and agreement with the node-local smoother."""

import math

import naive
import numpy as np
import pytest
from meshes import perturbed

import localsmooth as ls
from localsmooth import cells as ct
from localsmooth import generate as g
from localsmooth import global_newton as R
from localsmooth.errors import InvertedCellsError
from localsmooth.metric.evaluate import evaluate

CODES = {
    "tri": ct.TRIANGLE, "quad": ct.QUAD, "tet": ct.TETRA, "hex corner": ct.HEX, "hex bound": ct.HEX_BOUND,
    "wedge": ct.WEDGE, "pyramid": ct.PYRAMID,
}
SAME_MINIMUM = 1e-8  # relative agreement of I_h required between the two methods


def random_cell(code, rng, jitter=0.12):
    """A valid cell: the ideal one under a random positive affine map, vertices jittered."""
    ref = ct.REFERENCE_VERTICES[code]
    n = ref.shape[1]
    while True:
        A = np.eye(n) + rng.uniform(-0.3, 0.3, (n, n))
        if np.linalg.det(A) <= 0.2:
            continue
        x = ref @ A.T * rng.uniform(0.5, 2.0) + rng.uniform(-5, 5, n)
        x = x + rng.uniform(-jitter, jitter, x.shape) * np.ptp(x, axis=0).max()
        if math.isfinite(naive.cell_energy(x, np.arange(len(x)), code, 0.3, 1.0)):
            return x


def fd_derivatives(x, code, theta, v, h):
    """Central differences: gradient of the value and Jacobian of the analytic gradient."""
    flat = x.ravel()
    n = flat.size
    gf = np.empty(n)
    Hf = np.empty((n, n))
    for k in range(n):
        xp, xm = flat.copy(), flat.copy()
        xp[k] += h
        xm[k] -= h
        ep, gp, _ = R.cell_derivatives(xp.reshape(x.shape), code, theta, v)
        em, gm, _ = R.cell_derivatives(xm.reshape(x.shape), code, theta, v)
        gf[k] = (ep - em) / (2 * h)
        Hf[:, k] = (gp - gm) / (2 * h)
    return gf, Hf


# ----------------------------------------------------------------------------
# one cell


@pytest.mark.parametrize("name", list(CODES))
def test_cell_derivatives_against_oracle_and_finite_differences(name, rng):
    code = CODES[name]
    for theta, v in [(0.0, 1.0), (0.3, 0.5), (0.9, 2.5)]:
        for _ in range(2):
            x = random_cell(code, rng)
            e, grad, H = R.cell_derivatives(x, code, theta, v)
            cell = np.arange(len(x))
            # value: the NumPy oracle
            assert e == pytest.approx(naive.cell_energy(x, cell, code, theta, v), rel=1e-12)
            # gradient: complex-step derivative of the oracle (exact to round-off)
            cs = np.empty(x.size)
            for k in range(x.size):
                xc = x.astype(complex).ravel()
                xc[k] += 1e-30j
                cs[k] = naive.cell_energy(xc.reshape(x.shape), cell, code, theta, v).imag / 1e-30
            scale = np.abs(cs).max()
            assert np.abs(grad - cs).max() <= 1e-11 * scale
            # Hessian: central differences of the analytic gradient
            h = 1e-5 * np.ptp(x, axis=0).max()
            gf, Hf = fd_derivatives(x, code, theta, v, h)
            assert np.abs(grad - gf).max() <= 1e-7 * scale
            assert np.abs(H - Hf).max() <= 1e-6 * np.abs(H).max()
            assert np.array_equal(H, H.T)


@pytest.mark.parametrize("name", list(CODES))
def test_cell_taylor_remainder_is_third_order(name, rng):
    """|E(x + s d) - E - s g.d - s^2/2 d.H.d| shrinks by 8 when s halves."""
    code = CODES[name]
    x = random_cell(code, rng)
    e, grad, H = R.cell_derivatives(x, code, 0.4, 1.3)
    d = rng.standard_normal(x.size) * np.ptp(x, axis=0).max()
    rem = []
    for s in 2e-3 * 0.5 ** np.arange(4):
        es, _, _ = R.cell_derivatives(x + s * d.reshape(x.shape), code, 0.4, 1.3)
        rem.append(abs(es - e - s * grad @ d - 0.5 * s * s * d @ H @ d))
    ratios = np.array(rem[:-1]) / np.array(rem[1:])
    assert np.all((ratios > 7.0) & (ratios < 9.0)), ratios


@pytest.mark.parametrize("name", list(CODES))
def test_cell_invariants(name, rng):
    """The ideal cell with v = 1 is a critical point with a positive semi-definite
    Hessian; translations are in the kernel of the Hessian and orthogonal to the
    gradient at any cell."""
    code = CODES[name]
    ref = ct.REFERENCE_VERTICES[code]
    n = ref.shape[1]
    e, grad, H = R.cell_derivatives(ref, code, 0.5, 1.0)
    assert e == pytest.approx(ct.REFERENCE_MEASURE[code], rel=1e-14)  # E = 1 at every point
    assert np.abs(grad).max() < 1e-13
    assert np.linalg.eigvalsh(H).min() > -1e-12 * np.abs(H).max()
    x = random_cell(code, rng)
    _, grad, H = R.cell_derivatives(x, code, 0.5, 1.0)
    for i in range(n):
        shift = np.zeros((len(x), n))
        shift[:, i] = 1.0
        assert abs(grad @ shift.ravel()) < 1e-12 * np.abs(grad).max()
        assert np.abs(H @ shift.ravel()).max() < 1e-11 * np.abs(H).max()


def test_cell_derivatives_report_inverted_cells_and_bad_input():
    tri = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0]])  # clockwise
    assert R.cell_derivatives(tri, ct.TRIANGLE)[0] == math.inf
    with pytest.raises(ValueError):
        R.cell_derivatives(tri, ct.QUAD)
    with pytest.raises(ValueError):
        R.cell_derivatives(tri, 17)


# ----------------------------------------------------------------------------
# the barrier step


def test_first_positive_root_against_numpy_roots(rng):
    for _ in range(400):
        c = rng.standard_normal(4)
        c[0] = abs(c[0]) + 1e-3
        if rng.uniform() < 0.3:
            c[3] = 0.0
        tcap = rng.uniform(0.5, 3.0)
        roots = np.roots(c[::-1]) if c[3] != 0 else np.roots(c[2::-1])
        real = roots[np.abs(roots.imag) < 1e-12].real
        real = real[(real > 0) & (real <= tcap)]
        expect = real.min() if real.size else tcap
        got = R.first_positive_root(*c, tcap)
        assert got == pytest.approx(expect, rel=1e-9, abs=1e-12)
        # positive on [0, got) (the root itself is only known to round-off)
        ts = np.linspace(0.0, got * (1 - 1e-9), 200)
        assert np.all(np.polyval(c[::-1], ts) > 0.0)


@pytest.mark.parametrize("kind", ["quad", "hybrid"])
def test_max_step_is_the_first_vanishing_determinant(kind, rng):
    if kind == "quad":
        p, cells, _ = perturbed("quad", 5, 0.2, seed=2)
    else:
        p, cells = g.box_mesh(3, "hybrid")
    sm = ls.Smoother(p, cells)
    t = sm.topology
    x = sm._points(p)
    m = sm.model.n_cells
    for _ in range(5):
        d = rng.standard_normal(x.shape) * 0.3
        tmax = R.max_step(x, d, t.conn, t.ctype, tcap=10.0)
        assert 0.0 < tmax < 10.0
        dmin = [evaluate(np.ascontiguousarray(x + s * d), t.conn, t.ctype, x.shape[1],
                                    np.zeros(m), np.ones(m)).det_min.min()
                for s in np.linspace(0.0, tmax * (1 - 1e-9), 400)]
        assert min(dmin) > 0.0  # positive on the whole segment (the root itself to round-off)
        beyond = evaluate(np.ascontiguousarray(x + tmax * (1 + 1e-6) * d), t.conn, t.ctype,
                                     x.shape[1], np.zeros(m), np.ones(m)).det_min.min()
        assert beyond <= 0.0  # and not a bit further


# ----------------------------------------------------------------------------
# the assembled system


def small_meshes():
    out = {}
    for kind in ("tri", "quad", "mixed"):
        p, cells, _ = perturbed(kind, 8, 0.2, seed=1)
        out[kind] = (p, cells, "corner")
    for kind, n, rule in (("tet", 3, "corner"), ("hex", 4, "corner"), ("hex", 3, "bound"), ("hybrid", 3, "corner")):
        pts, cells = g.box_mesh(n, kind)
        sm = ls.Smoother(pts, cells, hex_rule=rule)
        p = g.perturb_valid(pts, cells, 0.3, fixed=sm.boundary, seed=0, h=1.0 / n)
        out[f"{kind} {rule}" if kind == "hex" else kind] = (p, cells, rule)
    return out


MESHES = small_meshes()


@pytest.mark.parametrize("name", ["tri", "mixed", "tet", "hex bound", "hybrid"])
def test_assembled_gradient_and_hessian_against_quality_energy(name, rng):
    p, cells, rule = MESHES[name]
    sm = ls.Smoother(p, cells, hex_rule=rule)
    theta = rng.uniform(0.0, 0.8, sm.model.n_cells)
    v = sm.target_sizes(p, "mean")  # fixed sizes, so that I_h depends on the points only
    a = R.energy_derivatives(sm, p, theta=theta, target=v)
    dim = sm.model.dim
    assert a.energy == pytest.approx(sm.quality(p, theta=theta, target=v).energy, rel=1e-13)
    assert np.array_equal(np.sort(a.nodes), np.flatnonzero(sm.free))
    assert a.gradient.shape == (a.nodes.size * dim,) and a.hessian.shape == (a.gradient.size,) * 2
    H = a.hessian
    assert abs(H - H.T).max() == 0.0
    for _ in range(3):
        dk = rng.standard_normal(a.gradient.size)
        d = np.zeros_like(p)
        d[a.nodes, :dim] = dk.reshape(-1, dim)
        h = 2e-7 / np.abs(dk).max()
        ep = sm.quality(p + h * d, theta=theta, target=v).energy
        em = sm.quality(p - h * d, theta=theta, target=v).energy
        assert (ep - em) / (2 * h) == pytest.approx(a.gradient @ dk, rel=1e-6)
        gp = R.energy_derivatives(sm, p + h * d, theta=theta, target=v).gradient
        gm = R.energy_derivatives(sm, p - h * d, theta=theta, target=v).gradient
        hd = H @ dk
        assert np.abs((gp - gm) / (2 * h) - hd).max() <= 1e-6 * np.abs(hd).max()


# ----------------------------------------------------------------------------
# Newton against the node-local smoother


def check_run(res, p, fixed):
    e = np.array([r.energy for r in res.history])
    assert np.all(e[1:] <= e[:-1])  # I_h never increases
    assert np.all(e[1:][[r.step > 0 for r in res.history[1:]]] < e[:-1][[r.step > 0 for r in res.history[1:]]])
    assert all(r.det_min > 0 for r in res.history) and res.valid
    assert np.array_equal(res.points[fixed], p[fixed])


@pytest.mark.parametrize("name", list(MESHES))
def test_newton_and_local_smoother_reach_the_same_minimum(name):
    p, cells, rule = MESHES[name]
    sm = ls.Smoother(p, cells, hex_rule=rule)
    res = R.newton(sm, p, theta=0.3, tol=0, max_iter=60)
    loc = sm.smooth(p, theta=0.3, max_iterations=400, tol=1e-15, energy_tol=1e-15, criterion="energy")
    check_run(res, p, sm.fixed)
    assert res.reason == "stationary" and res.converged
    e_newton, e_local = res.history[-1].energy, loc.history[-1].energy
    assert abs(e_newton - e_local) <= SAME_MINIMUM * e_newton
    assert res.history[-1].grad_norm <= 1e-6 * res.history[0].grad_norm
    # the same minimiser, too (the functional is strictly convex near it)
    assert np.abs(res.points - loc.points).max() <= 1e-5
    assert res.after.energy == pytest.approx(e_newton, rel=1e-14)
    assert res.before.energy == pytest.approx(sm.quality(p, theta=0.3).energy, rel=1e-14)


@pytest.mark.parametrize("name", ["tri", "hex corner"])
def test_newton_converges_quadratically(name):
    p, cells, rule = MESHES[name]
    sm = ls.Smoother(p, cells, hex_rule=rule)
    res = R.newton(sm, p, theta=0.3, tol=0, max_iter=60)
    hist = res.history
    eps = np.array([r.grad_norm for r in hist]) / hist[0].grad_norm
    # the full Newton steps before round-off (relative gradient above 1e-13)
    tail = [k for k in range(1, len(hist)) if hist[k].step == 1.0 and eps[k] > 1e-13]
    tail = [k for k in tail if eps[k - 1] < 1e-2][-3:]
    ks = [tail[0] - 1] + tail
    e = eps[ks]
    orders = np.log(e[2:] / e[1:-1]) / np.log(e[1:-1] / e[:-2])
    assert len(ks) >= 3 and orders.min() > 1.8, (e, orders)  # measured 1.94 to 1.99
    assert np.all(e[1:] <= 5.0 * e[:-1] ** 2), e  # measured constants 1.5 to 2.1


def test_cg_solver_reaches_the_same_minimum():
    for name in ("mixed", "hybrid"):
        p, cells, rule = MESHES[name]
        sm = ls.Smoother(p, cells, hex_rule=rule)
        d = R.newton(sm, p, theta=0.3, tol=0, max_iter=60)
        c = R.newton(sm, p, theta=0.3, tol=0, max_iter=80, solver="cg")
        check_run(c, p, sm.fixed)
        assert c.reason == "stationary"
        assert abs(c.history[-1].energy - d.history[-1].energy) <= SAME_MINIMUM * d.history[-1].energy
        assert sum(r.linear_iterations for r in c.history) > c.iterations  # CG did iterate
        assert all(r.shift == 0.0 for r in c.history)


def test_indefinite_hessian_is_shifted_and_still_converges():
    """On the perturbed hybrid mesh the first Hessians are indefinite (measured): the
    Levenberg shift is used, I_h decreases monotonically, and the iteration ends with
    unshifted full steps."""
    p, cells, _ = MESHES["hybrid"]
    sm = ls.Smoother(p, cells)
    res = R.newton(sm, p, theta=0.3, tol=0, max_iter=60)
    shifts = np.array([r.shift for r in res.history[1:]])
    assert np.any(shifts > 0) and np.all(np.isfinite(shifts))
    a = R.energy_derivatives(sm, p, theta=0.3)
    assert np.linalg.eigvalsh(a.hessian.toarray()).min() < 0  # the input's Hessian is indefinite
    moved = [r for r in res.history[1:] if r.step > 0]
    assert moved[-1].shift == 0.0 and moved[-1].step == 1.0
    check_run(res, p, sm.fixed)


@pytest.mark.parametrize("target", ["initial", "array"])
def test_theta_per_cell_and_targets_as_in_smooth(target, rng):
    p, cells, _ = MESHES["mixed"]
    sm = ls.Smoother(p, cells)
    theta = rng.uniform(0.0, 0.9, sm.model.n_cells)
    tgt = rng.uniform(0.5, 2.0, sm.model.n_cells) / 64 if target == "array" else "initial"
    res = R.newton(sm, p, theta=theta, target=tgt, tol=0, max_iter=60)
    loc = sm.smooth(p, theta=theta, target=tgt, max_iterations=600, tol=1e-15, energy_tol=1e-15, criterion="energy")
    assert res.before.energy == pytest.approx(loc.before.energy, rel=1e-14)
    assert abs(res.history[-1].energy - loc.history[-1].energy) <= SAME_MINIMUM * res.history[-1].energy
    # the targets are taken at the input points: at the result the gradient of that functional vanishes
    v = sm.target_sizes(p, tgt)
    a = R.energy_derivatives(sm, res.points, theta=theta, target=v)
    assert np.linalg.norm(a.gradient) <= 1e-6 * res.history[0].grad_norm


def test_default_stopping_rule_is_that_of_smooth():
    p, cells, _ = MESHES["tri"]
    sm = ls.Smoother(p, cells)
    for criterion in ("both", "qmin", "energy"):
        res = R.newton(sm, p, theta=0.5, criterion=criterion, tol=1e-4, energy_tol=1e-6)
        assert res.converged and res.reason == criterion
        cur, prev = res.history[-1], res.history[-2]
        q_ok = abs(cur.q_min - prev.q_min) < 1e-4
        e_ok = prev.energy - cur.energy < 1e-6 * cur.energy
        assert {"both": q_ok and e_ok, "qmin": q_ok, "energy": e_ok}[criterion]
        # and not one iteration earlier
        if len(res.history) > 2:
            pp = res.history[-3]
            q_ok = abs(prev.q_min - pp.q_min) < 1e-4
            e_ok = pp.energy - prev.energy < 1e-6 * prev.energy
            assert not {"both": q_ok and e_ok, "qmin": q_ok, "energy": e_ok}[criterion]
    seen = []
    res = R.newton(sm, p, callback=lambda r: seen.append(r.iteration) or False)
    assert res.reason == "callback" and seen == [1] and not res.converged
    res = R.newton(sm, p, max_iter=2, tol=0)
    assert res.reason == "max_iter" and res.iterations == 2


def test_layout_numbering_and_no_free_nodes():
    p, cells, _ = perturbed("quad", 6, 0.2, seed=4)
    p3 = np.column_stack([p, np.full(len(p), 0.25)])
    sm = ls.Smoother(p3, cells, reorder=True)
    res = R.newton(sm, p3, tol=0)
    assert res.points.shape == p3.shape and np.all(res.points[:, 2] == 0.25)
    # the perturbed square grid relaxes back to the uniform grid
    grid = g.rectangle_quads(6, 6)[0]
    assert np.abs(res.points[:, :2] - grid).max() < 1e-8
    res0 = R.newton(ls.Smoother(p, cells, fixed=np.arange(len(p))), p)
    assert res0.reason == "no_free_nodes" and res0.iterations == 0 and np.array_equal(res0.points, p)


def test_refusals():
    p, cells, _ = MESHES["tri"]
    with pytest.raises(ValueError, match="fixed boundaries"):
        R.newton(ls.Smoother(p, cells, boundary="slide"), p)
    bad = p.copy()
    inner = np.flatnonzero(~ls.Smoother(p, cells).boundary)[0]
    bad[inner] += [0.5, 0.5]
    sm = ls.Smoother(p, cells)
    with pytest.raises(InvertedCellsError):
        R.newton(sm, bad)
    for kw in ({"solver": "lu"}, {"criterion": "grad"}, {"max_iter": -1}, {"tol": -1.0}, {"safety": 1.0}):
        with pytest.raises(ValueError):
            R.newton(sm, p, **kw)
    with pytest.raises(TypeError):
        R.newton(p)


def test_results_do_not_depend_on_the_number_of_threads():
    import numba

    p, cells, _ = MESHES["hybrid"]
    sm = ls.Smoother(p, cells)
    old = numba.get_num_threads()
    runs = []
    try:
        for n in sorted({1, old}):
            numba.set_num_threads(n)
            runs.append([R.newton(sm, p, theta=0.3, tol=0, max_iter=60, solver=s) for s in R.SOLVERS])
    finally:
        numba.set_num_threads(old)
    for a, b in zip(runs[0], runs[-1]):
        assert np.array_equal(a.points, b.points)
        assert [r.energy for r in a.history] == [r.energy for r in b.history]
