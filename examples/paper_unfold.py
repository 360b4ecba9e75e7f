"""Paper Figs. 8-9: unfolding the semicircular annulus whose interior nodes all sit at
the origin, theta = 0.2 and 0.8, with ``Q_min`` / ``J_min`` against sweeps.

The polar grid (:func:`localsmooth.generate.annulus`, radii 1 and 2) keeps its boundary
nodes; every interior node is put at the origin, outside the domain, so every cell
with an interior node is folded. The smoother's untangle phase (penalised functional,
paper section 5) runs until no quadrature point is inverted, then the barrier form
smooths. ``J_min`` is min ``det S`` over the target size ``v``.

Measured: both runs unfold completely. In this implementation the size-weighted run
(theta = 0.8) needs no more untangle sweeps than the shape-weighted one (theta = 0.2;
25 against 37 on the 8 x 24 grid), the opposite of the ordering the paper reports for
its global Newton iterations.
"""

from __future__ import annotations


from paper_common import figure, out_dir_from_argv, save, write_vtu

import localsmooth as ls
from localsmooth import generate as g
from localsmooth.plot import plot_mesh, plot_minima


def compute(n_radial: int = 8, n_around: int = 24, thetas=(0.2, 0.8), max_iterations: int = 300):
    p, q, boundary = g.annulus(n_radial, n_around)
    p0 = p.copy()
    p0[~boundary] = 0.0
    sm = ls.Smoother(p, q)
    v = float(sm.target_sizes(p, "mean")[0])
    runs = {}
    for th in thetas:
        res = sm.smooth(p0, theta=th, target=v, max_iterations=max_iterations)
        runs[th] = {"result": res, "valid": res.valid, "untangle_iterations": res.untangle_iterations,
                    "sweeps": res.sweeps, "inverted_before": res.before.n_inverted_points,
                    "q_min": res.after.q_theta_min, "j_min": res.after.det_min / v}
    return {"points": p0, "cells": q, "model": sm.model, "v": v, "runs": runs}


def main(out_dir=None):
    out_dir = out_dir or out_dir_from_argv()
    r = compute()
    fig, axes = figure(1, 3, figsize=(15, 4.2))
    plot_mesh(r["model"], r["points"], None, ax=axes[0])
    axes[0].set_title("input: interior nodes at the origin")
    for ax, (th, run) in zip(axes[1:], r["runs"].items()):
        res = run["result"]
        plot_mesh(r["model"], res.points, res.after.cell_q_theta, ax=ax, colorbar=ax is axes[-1])
        ax.set_title(f"theta = {th}: unfolded in {run['untangle_iterations']} sweeps, {res.sweeps} in all")
        write_vtu(out_dir, f"fig08_theta{th}", res.points, "quad", r["cells"], quality=res.after.cell_q_theta)
    write_vtu(out_dir, "fig08_input", r["points"], "quad", r["cells"])
    fig.suptitle("Fig. 8: unfolding")
    fig.tight_layout()
    save(fig, "fig08_unfold")
    fig, axes = figure(1, 2, figsize=(10, 3.8))
    plot_minima([run["result"].history for run in r["runs"].values()],
                [f"theta = {th}" for th in r["runs"]], targets=r["v"], axes=axes)
    axes[1].set_yscale("symlog", linthresh=0.1)
    fig.suptitle("Fig. 9: Q_min and J_min against sweeps (untangle phase first)")
    fig.tight_layout()
    save(fig, "fig09_unfold_minima")
    return r


if __name__ == "__main__":
    r = main()
    for th, run in r["runs"].items():
        print(th, {k: v for k, v in run.items() if k != "result"})
