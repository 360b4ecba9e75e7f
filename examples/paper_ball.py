"""Paper Fig. 12: hexahedral mesh of a ball, an interior cube block joined to a
spherical-shell block, theta = 0.2 vs 0.8, shown as a cutaway octant.

The mesh (:func:`localsmooth.generate.hex_ball`) has the cube ``[-0.5, 0.5]^3`` inside
the unit sphere; its 8 corners are interior nodes of valence 4 (8 is regular). The
sphere's nodes are fixed. The figure removes the cells whose centroid lies in the
octant x, y, z > 0, so the layers of cells next to the planes x = 0, y = 0 and z = 0
face the viewer; the colour is each cell's volume over the mean.

Measured: the spread of the hexahedra's volumes (max/min and the standard deviation of
log volume) is several times larger with theta = 0.2 than with theta = 0.8, where the
cells are nearly uniform in size.
"""

from __future__ import annotations

import numpy as np

from paper_common import log_spread, out_dir_from_argv, save, write_vtu

import localsmooth as ls
from localsmooth import generate as g
from localsmooth.plot import plot_cutaway
from localsmooth.metric.evaluate import cell_measures


def compute(n: int = 4, n_shell: int = 4, thetas=(0.2, 0.8), max_iterations: int = 500):
    p, h, sphere = g.hex_ball(n, n_shell)
    sm = ls.Smoother(p, h)
    m = sm.model

    def volumes(x):
        return cell_measures(np.ascontiguousarray(x, dtype=float), m.conn, m.ctype, 3)

    v0 = volumes(p)
    runs = {}
    for th in thetas:
        res = sm.smooth(theta=th, max_iterations=max_iterations)
        vol = volumes(res.points)
        runs[th] = {"result": res, "valid": res.valid, "q_min": res.after.q_theta_min,
                    "spread": float(vol.max() / vol.min()), "log_spread": log_spread(vol), "volumes": vol}
    return {"points": p, "cells": h, "model": m, "sphere_fixed": bool(np.all(sm.fixed[sphere])),
            "spread_input": float(v0.max() / v0.min()), "log_spread_input": log_spread(v0),
            "volumes_input": v0, "runs": runs}


def main(out_dir=None):
    out_dir = out_dir or out_dir_from_argv()
    r = compute(6, 6)
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(15, 5))
    states = [("input", r["points"], r["volumes_input"], r["spread_input"])]
    states += [(f"theta = {th}", run["result"].points, run["volumes"], run["spread"]) for th, run in r["runs"].items()]
    for i, (name, x, vol, spread) in enumerate(states):
        ax = fig.add_subplot(1, 3, i + 1, projection="3d")
        plot_cutaway(r["model"], x, vol / vol.mean(), ax=ax, vmin=0.0, vmax=2.0, cmap="coolwarm",
                     label="volume / mean", colorbar=i == 2)
        ax.set_title(f"{name}: volume max/min {spread:.1f}")
    fig.suptitle("Fig. 12: ball = cube block + spherical shell, sphere fixed; cutaway octant")
    fig.tight_layout()
    save(fig, "fig12_ball", dpi=50)
    write_vtu(out_dir, "fig12_input", r["points"], "hexahedron", r["cells"], volume=r["volumes_input"])
    for th, run in r["runs"].items():
        res = run["result"]
        write_vtu(out_dir, f"fig12_theta{th}", res.points, "hexahedron", r["cells"],
                  quality=res.after.cell_q_theta, volume=run["volumes"])
    return r


if __name__ == "__main__":
    r = main()
    print("input spread", r["spread_input"], r["log_spread_input"])
    for th, run in r["runs"].items():
        print(th, {k: v for k, v in run.items() if k not in ("result", "volumes")})
