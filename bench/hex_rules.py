"""Hexahedron quadrature: the 8-corner rule against the 64-matrix bound rule.

For perturbed hexahedral blocks (a straight unit cube and a cube twisted about z, so
that the optimum is not the ideal grid), smooths with each rule to convergence and
records the wall time, the sweeps, and the worst quality of the result measured
both ways: over the 8 corner matrices, and over all 64 combinational matrices,
whose minimum bounds ``Q_theta`` from below everywhere inside every trilinear cell
(the maximum principle), i.e. the worst interior quality that is guaranteed.
Results go to ``bench/results/hex_rules.{md,json}`` (``--out``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

import localsmooth as ls  # noqa: E402
from bench.sweep_rate import machine  # noqa: E402
from localsmooth import generate as g  # noqa: E402

OUT = os.path.join(HERE, "results", "hex_rules")


def block(n, twist):
    pts, cells = g.box_mesh(n, "hex")
    x, y, z = (pts - 0.5).T
    a = twist * (z + 0.5)
    pts = np.column_stack([x * np.cos(a) - y * np.sin(a), x * np.sin(a) + y * np.cos(a), z])
    sm = ls.Smoother(pts, cells)
    return g.perturb_valid(pts, cells, 0.25, fixed=sm.boundary, seed=3, h=1.0 / n), cells


def main():
    import json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=OUT, help="output path without the .md / .json suffix")
    out = ap.parse_args().out
    rows = []
    # compile every kernel the timed runs may use. The multilevel cycle's kernels (hierarchy,
    # coarse sweeps, extrapolation) compile on the first cycle that visits coarse levels,
    # which the default schedule may never start on a small block (a 12-cube twisted block
    # did not, and the 40-cube corner row then took 90 s instead of about 3 on a cold
    # cache): cycle='full' visits every level at once (the kernels are the same for both
    # rules)
    for rule in ("corner", "bound"):
        ls.smooth(*block(3, 0.0), max_iterations=2, hex_rule=rule)
    ls.smooth(*block(12, 0.8), max_iterations=3, theta=0.5, cycle="full")
    for n, twist in ((20, 0.0), (20, 0.8), (40, 0.8)):
        pts, cells = block(n, twist)
        q0c = ls.quality(pts, cells, hex_rule="corner").q_theta_min
        q0b = ls.quality(pts, cells, hex_rule="bound").q_theta_min
        for rule in ("corner", "bound"):
            t0 = time.perf_counter()
            res = ls.smooth(pts, cells, hex_rule=rule, theta=0.5, max_iterations=200)
            dt = time.perf_counter() - t0
            qc = ls.quality(res.points, cells, hex_rule="corner").q_theta_min
            qb = ls.quality(res.points, cells, hex_rule="bound").q_theta_min
            rows.append((n, twist, len(pts), rule, res.sweeps, res.reason, dt, q0c, q0b, qc, qb))
            print(rows[-1], flush=True)
    mi = machine()
    keys = ("cubes", "twist", "nodes", "rule", "sweeps", "stop", "wall_s", "q_corner_before", "q_bound_before",
            "q_corner_after", "q_bound_after")
    with open(out + ".json", "w") as fh:
        json.dump({"machine": mi, "rows": [dict(zip(keys, r)) for r in rows]}, fh, indent=1)
    lines = [
        "# Hexahedra: corner rule against the 64-matrix bound rule (bench/hex_rules.py)", "",
        (f"Machine: {mi['cpu']}, {mi['cores']} cores, numba {mi['numba']}; measured {mi['date']} at commit "
         f"{mi['commit']}; all threads."), "",
        "Perturbed hexahedral blocks (free nodes moved by up to 0.25 h), theta = 0.5, target = mean, "
        "default stopping rule. 'Q corner' is the minimum of Q_theta over the 8 corner matrices of every "
        "cell, 'Q bound' the minimum over the 64 combinational matrices: the guaranteed worst quality "
        "anywhere inside the cells.", "",
        "| cubes per edge | twist (rad) | nodes | rule | sweeps | stop | wall s | Q corner before | Q bound before | Q corner after | Q bound after |",
        "|---:|---:|---:|---|---:|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append("| " + " | ".join([str(r[0]), f"{r[1]:g}", str(r[2]), r[3], str(r[4]), r[5], f"{r[6]:.2f}"]
                                      + [f"{v:.4f}" for v in r[7:]]) + " |")
    with open(out + ".md", "w") as fh:
        fh.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
