"""Paper Fig. 4: triangles of a nonconvex V-shaped domain, fixed boundary, theta = 0.8.

The mesh (:func:`localsmooth.generate.v_domain_triangles`) is a sheared structured grid
of the two arms, each cell split in two; its interior nodes are moved at random (seeded,
every cell kept valid) so that there is something to improve. The paper's grid is not
given; this one has the same features: a convex tip and a reentrant corner on the
symmetry line, all boundary nodes fixed. Measured: no cell folds, ``Q_min`` and ``I_h``
improve, and the cells at the tip end up larger than the mean cell (dilated), those
at the reentrant corner smaller (compressed), as the paper observes.
"""

from __future__ import annotations

import numpy as np

from paper_common import figure, out_dir_from_argv, save, signed_areas, write_vtu

import localsmooth as ls
from localsmooth import generate as g
from localsmooth.plot import plot_mesh


def compute(n: int = 8, m: int = 4, theta: float = 0.8, jitter: float = 0.3):
    p, t, boundary, tip, reentrant = g.v_domain_triangles(n, m)
    p0 = g.perturb_valid(p, {"triangle": t}, jitter, fixed=boundary, seed=3, h=1.0 / n)
    res = ls.smooth(p0, t, theta=theta, max_iterations=500)
    a0, a1 = signed_areas(p0, t), signed_areas(res.points, t)
    at_tip = np.isin(t, [tip]).any(axis=1)
    at_re = np.isin(t, [reentrant]).any(axis=1)
    return {
        "result": res, "cells": t, "input": p0,
        "valid": res.valid, "min_area": float(a1.min()),
        "q_before": res.before.q_theta_min, "q_after": res.after.q_theta_min,
        "energy_ratio": res.after.energy / res.before.energy,
        "tip_dilation": float(a1[at_tip].mean() / a1.mean()),
        "reentrant_dilation": float(a1[at_re].mean() / a1.mean()),
        "tip_before": float(a0[at_tip].mean() / a0.mean()),
        "reentrant_before": float(a0[at_re].mean() / a0.mean()),
    }


def main(out_dir=None):
    out_dir = out_dir or out_dir_from_argv()
    r = compute(16, 8)
    res = r["result"]
    write_vtu(out_dir, "fig04_input", r["input"], "triangle", r["cells"], quality=res.before.cell_q_theta)
    write_vtu(out_dir, "fig04_smoothed", res.points, "triangle", r["cells"], quality=res.after.cell_q_theta)
    fig, axes = figure(1, 2, figsize=(12, 4.5))
    plot_mesh(res.model, r["input"], res.before.cell_q_theta, ax=axes[0], colorbar=False)
    axes[0].set_title(f"input: Q_min {r['q_before']:.3f}")
    plot_mesh(res.model, res.points, res.after.cell_q_theta, ax=axes[1])
    axes[1].set_title(f"theta = 0.8, {res.sweeps} sweeps: Q_min {r['q_after']:.3f}; "
                      f"tip cells x{r['tip_dilation']:.2f}, reentrant x{r['reentrant_dilation']:.2f} mean area")
    fig.suptitle("Fig. 4: V-shaped domain, fixed boundary")
    fig.tight_layout()
    save(fig, "fig04_vshape")
    return r


if __name__ == "__main__":
    r = main()
    print({k: v for k, v in r.items() if isinstance(v, (float, bool))})
