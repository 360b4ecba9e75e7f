"""Per-call overhead of the reusable smoother on a small mesh (a mesh generator's
relaxation step): the time of ``Smoother.smooth`` beyond its sweeps.

On a perturbed 1,000-node triangle mesh, a ``Smoother`` is built once; then
``smooth(points, max_iterations=k, tol=0)`` is timed for k = 0 and k = 5 (median of
many calls), and the sweep kernel alone for 5 sweeps. Overhead = call time minus
the kernel time of its sweeps (the per-sweep monitor is counted as overhead).
Results go to ``bench/results/overhead.{md,json}`` (``--out``).
"""

from __future__ import annotations

import os
import sys
import time

import numba
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

import localsmooth as ls  # noqa: E402
from bench.sweep_rate import machine  # noqa: E402
from localsmooth import generate as g  # noqa: E402
from localsmooth.cells import TABLES  # noqa: E402
from localsmooth.metric import evaluate as evaluate_mod
from localsmooth.solve import newton, terms
from localsmooth.solve.sweep import sweep  # noqa: E402


def median_time(fn, repeats=50):
    fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def main(argv=None):
    import argparse
    import json

    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--out", default=os.path.join(HERE, "results", "overhead"),
                    help="output path without the .md / .json suffix")
    args = ap.parse_args(argv)
    p, c = g.rectangle_triangles(31, 31)
    fixed = g.boundary_mask_rectangle(p)
    pts = g.perturb(p, 0.2 / 31, fixed, seed=3)
    t0 = time.perf_counter()
    sm = ls.Smoother(pts, c)
    setup = time.perf_counter() - t0
    t0 = time.perf_counter()
    sm = ls.Smoother(pts, c)
    setup = time.perf_counter() - t0
    call0 = median_time(lambda: sm.smooth(pts, max_iterations=0))
    call5 = median_time(lambda: sm.smooth(pts, max_iterations=5, tol=0))
    x = sm._points(pts)
    m = sm.model
    cp = evaluate_mod.cell_params(np.full(m.n_cells, 0.5), sm._target(x, "mean"), TABLES.sigma[sm.topology.ctype], ctype=sm.topology.ctype)
    prm = newton.sweep_params(0.9, 0.0)
    n_chunks = max(8, 4 * numba.get_num_threads())
    scratch = terms.term_buffers(sm._max_pts, n_chunks)
    moved = np.zeros(n_chunks, np.int64)

    def five():
        y = x.copy()
        for _ in range(5):
            sweep(y, sm.topology, TABLES, m.dim, sm.colour_ptr, sm.block_ptr, sm.colour_nodes, cp, prm, sm.constraints, scratch, moved,
                  fam=sm.family, slide=sm.plan.slide)

    kern5 = median_time(five)
    mi = machine()
    ms = {"smoother_ms": setup * 1e3, "smooth_0_sweeps_ms": call0 * 1e3, "smooth_5_sweeps_ms": call5 * 1e3,
          "kernel_5_sweeps_ms": kern5 * 1e3, "overhead_ms": (call5 - kern5) * 1e3}
    with open(args.out + ".json", "w") as fh:
        json.dump({"machine": mi, "threads": numba.get_num_threads(), "nodes": int(m.n_points), "cells": int(m.n_cells),
                   "calls": 50, **ms}, fh, indent=1)
    lines = [
        "# Per-call overhead of Smoother.smooth (bench/overhead.py)", "",
        f"Machine: {mi['cpu']}, {mi['cores']} cores, numba {mi['numba']}; measured {mi['date']} at commit "
        f"{mi['commit']}; {numba.get_num_threads()} threads.", "",
        f"Mesh: {m.n_points} nodes, {m.n_cells} triangles, perturbed; medians of 50 calls.", "",
        "| what | ms |", "|---|---:|",
        f"| building the Smoother (adjacency, boundary, colouring), warm kernels | {setup * 1e3:.2f} |",
        f"| smooth(points, max_iterations=0): validation, targets, quality before and after | {call0 * 1e3:.3f} |",
        f"| smooth(points, max_iterations=5, tol=0) | {call5 * 1e3:.3f} |",
        f"| the sweep kernel alone, 5 sweeps | {kern5 * 1e3:.3f} |",
        f"| overhead beyond the sweeps (call with 5 sweeps minus 5 kernel sweeps) | {(call5 - kern5) * 1e3:.3f} |",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    with open(args.out + ".md", "w") as fh:
        fh.write(text)


if __name__ == "__main__":
    main()
