"""Paper Figs. 6-7: the half-disk quad grid, theta = 0.8 and 0.2, snapshots after 1, 2
and 3 sweeps, and ``Q_min`` / ``J_min`` against sweeps.

The grid (:func:`localsmooth.generate.half_disk`) is a trapezoid block on the diameter
(base half-width 0.45, top half-width 0.4, height 0.45) joined to an annular block up to
the unit semicircle; the trapezoid's top corners are interior nodes of valence 3. The
outer arc is fixed and the diameter nodes slide along it. ``J_min`` is the minimum
``det S`` over all quadrature points divided by the target size ``v`` (the input's mean).

Measured: with theta = 0.8 both ``Q_min`` and ``J_min`` end above their input values.
With theta = 0.2 ``J_min`` ends below its input value and the worst cells are those
at the valence-3 nodes (the paper's observation); ``Q_min`` (with theta = 0.2 in the
metric) still rises in this implementation, where the paper reports no improvement.
"""

from __future__ import annotations

import numpy as np

from paper_common import figure, out_dir_from_argv, save, write_vtu

import localsmooth as ls
from localsmooth import generate as g
from localsmooth.plot import plot_mesh, plot_minima

SHAPE = dict(n=8, m=4, n_radial=6, a=0.45, b=0.4, h=0.45)


def compute(thetas=(0.8, 0.2), max_iterations: int = 300, snapshots=(1, 2, 3)):
    p, q, arc, _ = g.half_disk(**SHAPE)
    valence = np.bincount(q.ravel(), minlength=len(p))
    v3 = np.flatnonzero(valence == 3)
    near = np.isin(q, v3).any(axis=1)
    sm = ls.Smoother(p, q, fixed=arc, boundary="slide")
    v = float(sm.target_sizes(p, "mean")[0])
    runs = {}
    for th in thetas:
        snaps = {}
        def keep(k, x, snaps=snaps):
            if k in snapshots:
                snaps[k] = x.copy()

        res = sm.smooth(theta=th, max_iterations=max_iterations, snapshot=keep)
        h = res.history
        worst_q = int(np.argmin(res.after.cell_q_theta))
        worst_j = int(np.argmin(res.after.cell_det_min))
        runs[th] = {"result": res, "snapshots": snaps, "valid": res.valid,
                    "q_first": h[0].q_min, "q_last": h[-1].q_min,
                    "j_first": h[0].det_min / v, "j_last": h[-1].det_min / v,
                    "worst_q_at_valence3": bool(near[worst_q]), "worst_j_at_valence3": bool(near[worst_j])}
    return {"points": p, "cells": q, "model": sm.model, "v": v, "valence3": v3, "runs": runs}


def main(out_dir=None):
    out_dir = out_dir or out_dir_from_argv()
    r = compute()
    fig, axes = figure(2, 4, figsize=(16, 6.5))
    for row, (th, run) in zip(axes, r["runs"].items()):
        plot_mesh(r["model"], r["points"], run["result"].before.cell_q_theta, ax=row[0], colorbar=False)
        row[0].plot(*r["points"][r["valence3"]].T, "r.", ms=7)
        row[0].set_title(f"theta = {th}: input (valence 3 in red)")
        rep = ls.Smoother(r["points"], r["cells"])
        for ax, k in zip(row[1:], (1, 2, 3)):
            x = run["snapshots"][k]
            qk = rep.quality(x, theta=th).cell_q_theta
            plot_mesh(r["model"], x, qk, ax=ax, colorbar=ax is row[-1])
            ax.set_title(f"after {k} sweep{'s' if k > 1 else ''}: Q_min {qk.min():.3f}")
            write_vtu(out_dir, f"fig06_theta{th}_sweep{k}", x, "quad", r["cells"], quality=qk)
        write_vtu(out_dir, f"fig06_theta{th}_final", run["result"].points, "quad", r["cells"],
                  quality=run["result"].after.cell_q_theta)
    fig.suptitle("Fig. 6: half-disk, outer arc fixed, diameter sliding; colour: Q_theta")
    fig.tight_layout()
    save(fig, "fig06_halfdisk", dpi=48)
    fig, axes = figure(1, 2, figsize=(10, 3.8))
    plot_minima([run["result"].history for run in r["runs"].values()],
                [f"theta = {th}" for th in r["runs"]], targets=r["v"], axes=axes)
    fig.suptitle("Fig. 7: Q_min and J_min against sweeps (sweep 0 = input)")
    fig.tight_layout()
    save(fig, "fig07_halfdisk_minima")
    return r


if __name__ == "__main__":
    r = main()
    for th, run in r["runs"].items():
        print(th, {k: v for k, v in run.items() if k not in ("result", "snapshots")})
