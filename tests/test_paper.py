"""The paper's figures (examples/paper_*.py): each example's claim, measured.

Small meshes here; the scripts' ``main`` uses larger ones for the pictures.
"""

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "examples"))

import paper_airfoils  # noqa: E402
import paper_ball  # noqa: E402
import paper_halfdisk  # noqa: E402
import paper_levels  # noqa: E402
import paper_unfold  # noqa: E402
import paper_valence  # noqa: E402
import paper_vshape  # noqa: E402


@pytest.fixture(scope="module")
def levels():
    return paper_levels.compute(n=81)


def test_fig1_triangle_levels_grow_with_theta_and_stay_fair(levels):
    # the library's kernel reproduces the paper's closed form of E_theta for triangles
    assert levels["closed_form_error"] < 1e-12
    areas = levels["triangle_area"]
    thetas = sorted(areas)
    for c in paper_levels.LEVELS:
        a = [areas[th][c] for th in thetas]
        assert all(x < y for x, y in zip(a, a[1:])), (c, a)  # {Q > c} grows with theta
    assert areas[0.8][0.9] > 2 * areas[0.0][0.9]
    # fair: 0 on the degenerate line x = 0, -> 0 near it and far away; 1 at the ideal vertex
    assert levels["fair_line"] == 0.0
    assert levels["fair_small"] < 5e-3 and levels["fair_far"] < 5e-3
    assert all(abs(q - 1.0) < 1e-12 for q in levels["triangle_best"].values())


def test_fig3_quad_lower_bound(levels):
    assert all(abs(q - 1.0) < 1e-12 for q in levels["quad_unit"].values())  # unit square
    assert levels["quad_zero_nonconvex"] == 0.0  # x + y <= 1: the corner at (x, y) folds
    assert levels["quad_symmetry"] < 1e-12  # mirror symmetric about x = y
    assert levels["bound_margin"] >= -1e-12  # Q inside the cell never below the corner bound
    areas = levels["quad_area"]
    for c in paper_levels.LEVELS:
        assert areas[0.0][c] < areas[0.5][c] < areas[0.8][c]


def test_fig4_vshape():
    r = paper_vshape.compute(8, 4)
    assert r["valid"] and r["min_area"] > 0  # no overlap
    assert r["q_after"] > r["q_before"] + 0.3 and r["energy_ratio"] < 0.95
    # measured: tip cells 1.5 x the mean area, reentrant-corner cells 0.7 x
    assert r["tip_dilation"] > 1.2
    assert r["reentrant_dilation"] < 0.85


def test_fig5_valence_dilation_ordering():
    r = paper_valence.compute()
    for name, case in r.items():
        assert case["irregular"].size >= 10
        lo, hi = case["runs"][0.2], case["runs"][0.8]
        assert lo["valid"] and hi["valid"]
        # measured: area max/min 2.83 vs 1.48 (A) and 1.99 vs 1.34 (B) near irregular nodes
        assert lo["spread"] > 1.3 * hi["spread"], name
        assert lo["log_spread"] > 2.0 * hi["log_spread"], name


def test_fig6_7_half_disk_minima():
    r = paper_halfdisk.compute()
    hi, lo = r["runs"][0.8], r["runs"][0.2]
    assert sorted(hi["snapshots"]) == [1, 2, 3] and hi["valid"] and lo["valid"]
    # theta = 0.8: both minima improve on the input (measured 0.62 -> 0.88, 0.35 -> 0.61)
    assert hi["q_last"] > hi["q_first"] + 0.2
    assert hi["j_last"] > 1.5 * hi["j_first"]
    # theta = 0.2: J_min ends below the input's (0.35 -> 0.28), worst cells at the valence-3 nodes
    assert lo["j_last"] < 0.9 * lo["j_first"]
    assert lo["worst_j_at_valence3"] and lo["worst_q_at_valence3"]
    assert hi["j_last"] > 2 * lo["j_last"]


def test_fig8_9_unfolding():
    r = paper_unfold.compute(6, 18)
    lo, hi = r["runs"][0.2], r["runs"][0.8]
    for run in (lo, hi):
        assert run["inverted_before"] > 300 and run["valid"] and run["q_min"] > 0.7
    # measured here: theta = 0.8 unfolds in 14 sweeps, theta = 0.2 in 21 (the paper: 0.2 faster);
    # the ordering is that of this smoother's untangle phase, so ties are allowed
    assert hi["untangle_iterations"] <= lo["untangle_iterations"] <= 40


def test_fig10_11_boundary_layer():
    r = paper_airfoils.compute()
    assert r["inverted_input"] > 0
    runs = r["runs"]
    for run in runs.values():
        assert run["repaired"] and run["valid"]
    # global target: the first layer becomes tens of times thicker (measured 61 and 157)
    assert runs[0.2, "mean"]["ratio"] > 25 and runs[0.8, "mean"]["ratio"] > 50
    # per-cell targets keep it far better (measured 12.7 and 3.5) ...
    assert runs[0.8, "per-cell"]["ratio"] < runs[0.8, "mean"]["ratio"] / 20
    assert runs[0.8, "per-cell"]["ratio"] < 5 and runs[0.8, "per-cell"]["ratio"] < runs[0.2, "per-cell"]["ratio"]
    # ... and the thickening is that of one wall cell alone: sqrt(1 + a (1 - theta) / theta)
    a = r["aspect"]
    for th in (0.2, 0.8):
        model = np.sqrt(1 + a * (1 - th) / th)
        assert abs(runs[th, "per-cell"]["ratio"] / model - 1) < 0.15, (th, runs[th, "per-cell"]["ratio"], model)


def test_fig12_ball_dilation():
    r = paper_ball.compute(4, 4)
    assert r["sphere_fixed"]
    lo, hi = r["runs"][0.2], r["runs"][0.8]
    assert lo["valid"] and hi["valid"]
    # measured: volume max/min 13.1 vs 2.4, log-volume std 0.75 vs 0.23
    assert lo["spread"] > 3 * hi["spread"]
    assert lo["log_spread"] > 2 * hi["log_spread"]
    assert hi["log_spread"] < r["log_spread_input"]
