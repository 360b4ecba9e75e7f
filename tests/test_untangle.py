"""Untangling folded meshes: penalised phase, switch to the barrier, failure report."""

import io

import meshio
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from meshes import perturbed

import localsmooth as ls
from localsmooth import generate as g
from localsmooth.cli import EXIT_OK, EXIT_TANGLED, main

# the folded inputs put many nodes on one point, which the reader rightly warns about
pytestmark = pytest.mark.filterwarnings("ignore:.*are shared by several points:UserWarning")


def folded_annulus(n_radial=6, n_around=18):
    """The paper's case 6.3: every interior node of a semicircular annulus at the origin."""
    pts, quads, boundary = g.annulus(n_radial, n_around)
    folded = pts.copy()
    folded[~boundary] = 0.0
    return pts, folded, quads, boundary


@pytest.mark.parametrize("theta", [0.2, 0.8])
def test_paper_case_6_3_unfolds(theta):
    pts, folded, quads, boundary = folded_annulus()
    res = ls.smooth(folded, quads, theta=theta, max_iterations=200)
    assert res.before.n_inverted_points > 0
    assert res.valid and res.after.det_min > 0
    assert np.array_equal(res.points[boundary], folded[boundary])
    phases = [r.phase for r in res.history[1:]]
    assert phases[0] == "untangle" and phases[-1] == "smooth"
    assert res.untangle_iterations == phases.count("untangle")
    # Q_min comparable to smoothing the untangled polar grid itself
    ref = ls.smooth(pts, quads, theta=theta, max_iterations=200)
    assert res.after.q_theta_min > 0.95 * ref.after.q_theta_min
    assert res.after.energy == pytest.approx(ref.after.energy, rel=1e-3)


# Sweeps until no point is inverted, measured on the 6 x 18 folded annulus. The paper's
# global Newton needed about 5 iterations; node-local sweeps carry the unfolding in from
# the fixed boundary a few layers per sweep, and size-weighted smoothing (theta = 0.8)
# unfolds in fewer sweeps here, the opposite of the paper's global-Newton observation.
MEASURED_6_3 = {0.2: 21, 0.8: 14}


@pytest.mark.parametrize("theta", sorted(MEASURED_6_3))
def test_paper_case_6_3_sweep_counts(theta):
    _, folded, quads, _ = folded_annulus()
    res = ls.smooth(folded, quads, theta=theta, max_iterations=0)
    first_valid = next(r.iteration for r in res.history if r.n_inverted == 0)
    assert first_valid <= 1.2 * MEASURED_6_3[theta] + 1
    assert res.untangle_iterations == first_valid  # the margin is met on the first valid sweep


@pytest.mark.parametrize("kind", ["tri", "quad"])
def test_randomly_tangled_2d(kind):
    pts, cells, fixed = perturbed(kind, 20, 0.2, 4)
    tangled, moved = g.tangle(pts, ~fixed, 0.05, (2.0, 3.0), h=1 / 20, seed=5)
    tangled[fixed] = pts[fixed]
    res = ls.smooth(tangled, cells, max_iterations=50)
    assert res.before.n_inverted_points > 0
    assert res.valid, res.inverted
    assert np.array_equal(res.points[fixed], pts[fixed])


@pytest.mark.parametrize("kind", ["tet", "hex", "hybrid"])
def test_randomly_tangled_3d(kind):
    pts, cells = g.box_mesh(6, kind)
    sm = ls.Smoother(pts, cells)
    tangled, _ = g.tangle(pts, sm.free, 0.05, (2.0, 3.0), h=1 / 6, seed=6)
    res = ls.smooth(tangled, cells, max_iterations=30)
    assert res.before.n_inverted_points > 0
    assert res.valid, res.inverted


def test_barrier_phase_never_increases_inversions():
    pts, cells, fixed = perturbed("mixed", 14, 0.2, 2)
    tangled, _ = g.tangle(pts, ~fixed, 0.05, (2.0, 3.0), h=1 / 14, seed=3)
    res = ls.smooth(tangled, cells, max_iterations=20, tol=0)
    smooth_phase = [r for r in res.history if r.phase == "smooth"]
    assert smooth_phase and all(r.n_inverted == 0 for r in smooth_phase)
    e = [r.energy for r in smooth_phase]
    assert all(b <= a * (1 + 1e-13) for a, b in zip(e, e[1:]))
    assert all(r.eps > 0 for r in res.history if r.phase == "untangle")


@settings(max_examples=10)
@given(kind=st.sampled_from(["tri", "quad", "mixed"]), seed=st.integers(0, 2**16))
def test_untangling_never_returns_more_inverted_cells(kind, seed):
    pts, cells, fixed = perturbed(kind, 10, 0.2, seed)
    tangled, _ = g.tangle(pts, ~fixed, 0.1, (1.0, 3.0), h=0.1, seed=seed)
    res = ls.smooth(tangled, cells, max_iterations=5, max_untangle_iterations=40)
    assert res.after.n_inverted_points <= res.before.n_inverted_points
    after_switch = False
    for r in res.history[1:]:
        after_switch |= r.phase == "smooth"
        if after_switch:
            assert r.n_inverted == 0


def impossible_patch():
    """A 3x3-node quad patch whose fixed boundary is itself folded (two corners
    swapped), so no position of the free centre node makes every cell valid."""
    p, q = g.rectangle_quads(2, 2, 2.0, 2.0)
    p = p.copy()
    p[[0, 2]] = p[[2, 0]]
    return p, q


def test_untangleable_mesh_keeps_best_iterate_and_reports():
    p, q = impossible_patch()
    res = ls.smooth(p, q, max_untangle_iterations=60)
    assert res.reason == "tangled" and not res.valid and not res.converged
    assert res.after.n_inverted_points <= res.before.n_inverted_points
    assert res.inverted and "quad" in res.inverted[0] and " at (" in res.inverted[0]
    assert res.untangle_iterations <= 60
    # the returned iterate is the best seen
    best = min((r.n_inverted, -r.det_min) for r in res.history)
    assert (res.after.n_inverted_points, -res.after.det_min) == best


def test_untangle_options():
    pts, cells, fixed = perturbed("tri", 8, 0.2, 1)
    tangled, _ = g.tangle(pts, ~fixed, 0.1, (2.0, 3.0), h=1 / 8, seed=1)
    with pytest.raises(ls.InvertedCellsError):
        ls.smooth(tangled, cells, untangle="never")
    res = ls.smooth(pts, cells, untangle="always", max_iterations=30)
    assert res.history[1].phase == "untangle" and res.valid
    with pytest.raises(ValueError, match="untangle"):
        ls.smooth(pts, cells, untangle="sometimes")


def test_cli_untangle_exit_codes(tmp_path):
    p, q = impossible_patch()
    src = tmp_path / "bad.vtu"
    ls.write(src, meshio.Mesh(p, [("quad", q)]))
    out, err = io.StringIO(), io.StringIO()
    code = main(["smooth", str(src), str(tmp_path / "o.vtu"), "-q", "--max-untangle-iterations", "30"], out=out, err=err)
    assert code == EXIT_TANGLED
    assert "could not untangle" in err.getvalue() and "still inverted" in out.getvalue()
    assert (tmp_path / "o.vtu").exists()
    code = main(["smooth", str(src), str(tmp_path / "o2.vtu"), "-q", "--allow-invalid",
                 "--max-untangle-iterations", "30"], out=io.StringIO(), err=io.StringIO())
    assert code == EXIT_OK
    # a foldable-but-fixable mesh untangles through the CLI
    _, folded, quads, _ = folded_annulus()
    src2 = tmp_path / "folded.vtu"
    ls.write(src2, meshio.Mesh(folded, [("quad", quads)]))
    out = io.StringIO()
    code = main(["smooth", str(src2), str(tmp_path / "o3.vtu")], out=out, err=io.StringIO())
    assert code == EXIT_OK and "untangling" in out.getvalue()
    assert ls.quality(ls.read(tmp_path / "o3.vtu")).n_inverted_points == 0


@pytest.mark.parametrize("theta", [0.2, 0.8])
def test_folds_next_to_a_thin_boundary_layer_untangle_with_per_cell_targets(theta):
    """Target sizes spanning three orders of magnitude (the airfoil mesh of the paper's
    Figs. 10-11, boundary layer kept by per-cell targets): with one global penalty
    parameter, far larger than the wall cells' size, the penalised size term rewarded
    folding them (11 inverted points became over 2000 and the run ended 'tangled');
    scaled by each cell's own target size, the folds unfold."""
    mesh = g.airfoil_blocks(m=8, n_layers=10, first=2e-3)
    sm = ls.Smoother(mesh.points, mesh.quads)
    per_cell = sm.target_sizes(mesh.unfolded_points, "initial")
    assert per_cell.max() / per_cell.min() > 1000
    res = sm.smooth(mesh.points, theta=theta, target=per_cell, max_iterations=300)
    assert res.before.n_inverted_points > 0
    assert res.valid and res.after.det_min > 0 and res.reason != "tangled"
    inv = [r.n_inverted for r in res.history if r.phase == "untangle"]
    assert max(inv) <= 2 * res.before.n_inverted_points  # the folds do not spread (measured: 11 -> 16 at most)
    # as good as smoothing the unfolded mesh with the same targets
    ref = sm.smooth(mesh.unfolded_points, theta=theta, target=per_cell, max_iterations=300)
    assert res.after.energy == pytest.approx(ref.after.energy, rel=1e-2)
