"""Paper Fig. 5: triangular grids with nodes of changing valence, theta = 0.2 vs 0.8.

Two disks made of rings of nodes (:func:`localsmooth.generate.ring_triangles`) whose
node counts do not grow by 6 per ring, so the rings are stitched with interior nodes
of valence 4, 5, 7 and 8 besides 6; all boundary nodes fixed. The paper's grids are
not given; these have the same feature. Measured: the spread of the cell areas around
the irregular nodes (max/min area and the standard deviation of log area over the cells
that touch a node of valence other than 6) is markedly larger with theta = 0.2 than
with theta = 0.8.
"""

from __future__ import annotations

import numpy as np

from paper_common import figure, log_spread, out_dir_from_argv, save, signed_areas, write_vtu

import localsmooth as ls
from localsmooth import generate as g
from localsmooth.plot import plot_mesh

GRIDS = {"A": (1, 5, 9, 14, 20, 26, 32), "B": (1, 7, 11, 17, 21, 27, 33)}


def irregular_cells(p, t, boundary):
    valence = np.bincount(t.ravel(), minlength=len(p))
    irregular = np.flatnonzero((valence != 6) & ~boundary)
    return irregular, np.isin(t, irregular).any(axis=1)


def compute(grids=None, thetas=(0.2, 0.8)):
    out = {}
    for name, counts in (grids or GRIDS).items():
        p, t, boundary = g.ring_triangles(counts)
        nodes, near = irregular_cells(p, t, boundary)
        sm = ls.Smoother(p, t)
        runs = {}
        for th in thetas:
            res = sm.smooth(theta=th, max_iterations=1000)
            a = signed_areas(res.points, t)
            runs[th] = {"result": res, "valid": res.valid, "q_min": res.after.q_theta_min,
                        "spread": float(a[near].max() / a[near].min()), "log_spread": log_spread(a[near])}
        a0 = signed_areas(p, t)
        out[name] = {"points": p, "cells": t, "model": sm.model, "irregular": nodes, "runs": runs,
                     "spread_input": float(a0[near].max() / a0[near].min())}
    return out


def main(out_dir=None):
    out_dir = out_dir or out_dir_from_argv()
    r = compute()
    fig, axes = figure(2, 3, figsize=(11, 7))
    for row, (name, case) in zip(axes, r.items()):
        plot_mesh(case["model"], case["points"], None, ax=row[0])
        row[0].plot(*case["points"][case["irregular"]].T, "r.", ms=5)
        row[0].set_title(f"grid {name}: input, valence != 6 in red")
        for ax, (th, run) in zip(row[1:], case["runs"].items()):
            res = run["result"]
            area = signed_areas(res.points, case["cells"])
            plot_mesh(case["model"], res.points, area / area.mean(), ax=ax, vmin=0.4, vmax=1.6,
                      cmap="coolwarm", label="area / mean", colorbar=ax is row[-1])
            ax.set_title(f"theta = {th}: area max/min near irregular nodes {run['spread']:.2f}")
            write_vtu(out_dir, f"fig05_{name}_theta{th}", res.points, "triangle", case["cells"],
                      quality=res.after.cell_q_theta, area=area)
    fig.suptitle("Fig. 5: triangles with changing valence, boundary fixed; colour: cell area / mean")
    fig.tight_layout()
    save(fig, "fig05_valence", dpi=45)
    return r


if __name__ == "__main__":
    r = main()
    for name, case in r.items():
        print(name, {th: {k: v for k, v in run.items() if k != "result"} for th, run in case["runs"].items()})
