"""Time of each coarse level's sweep in full multilevel cycles.

Runs three (``--cycles``) full cycles (``levels=30, cycle='full'``) on the smooth-bulge case of
bench/multilevel.py and prints, per level, its dofs, weight entries, largest support
(quadrature points) and colours, and the seconds of each of its coarse sweeps (the first
cycle of a fresh process includes compilation if the cache is cold), then the seconds of
each cycle (the first includes the hierarchy's set-up). ``--buffer`` overrides
``multilevel.COARSE_BUFFER`` (supports with more points take the trial-step line search).

Usage: ``python bench/level_time.py [--kind tri] [--nodes 1e6] [--buffer N] [--cycles 3]``
"""

from __future__ import annotations

import argparse
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)

from multilevel import mesh  # noqa: E402

import localsmooth as ls  # noqa: E402
from localsmooth.solve import iteration
from localsmooth.solve.multilevel import coarse


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--kind", default="tri")
    ap.add_argument("--nodes", type=float, default=1e6)
    ap.add_argument("--buffer", type=int, default=None)
    ap.add_argument("--cycles", type=int, default=3)
    args = ap.parse_args(argv)
    if args.buffer:
        coarse.COARSE_BUFFER = args.buffer
    pts, cells = mesh(args.kind, args.nodes, "smooth")
    sm = ls.Smoother(pts, cells)
    times = {}
    orig = iteration.coarse_sweep

    def timed(x, topo, tab, dim, lev, *rest):
        t0 = time.perf_counter()
        out = orig(x, topo, tab, dim, lev, *rest)
        times.setdefault(id(lev), []).append(time.perf_counter() - t0)
        return out

    iteration.coarse_sweep = timed
    r = sm.smooth(levels=30, cycle="full", max_iterations=args.cycles, tol=0)
    h = sm.hierarchy()
    print(f"{args.kind}, {len(pts)} nodes, buffer {coarse.COARSE_BUFFER}; hierarchy set-up {h.setup_time:.2f} s")
    for lev in h.levels:
        print(f"dofs {lev.dof_ptr.size - 1:8d}  entries {lev.dof_w.size:9d}  largest support "
              f"{int(lev.dof_points.max()):8d}  colours {lev.colour_ptr.size - 1:3d}  seconds "
              + " ".join(f"{t:.3f}" for t in times.get(id(lev), [])))
    print("cycle seconds " + " ".join(f"{rec.seconds:.3f}" for rec in r.history[1:]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
