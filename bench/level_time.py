"""Time of each coarse level's sweep in full multilevel cycles.

Runs three (``--cycles``) full cycles (``levels=30, cycle='full'``) on the smooth-bulge case of
bench/multilevel.py and prints, per level, its dofs, weight entries, largest support
(quadrature points) and colours, and the seconds of each of its coarse sweeps (the first
cycle of a fresh process includes compilation if the cache is cold), then the seconds of
each cycle (the first includes the hierarchy's set-up). ``--buffer`` overrides
``multilevel.COARSE_BUFFER`` (supports with more points take the trial-step line search).
The same goes to ``bench/results/level_time.{md,json}`` (``--out``).

Usage: ``python bench/level_time.py [--kind tri] [--nodes 1e6] [--buffer N] [--cycles 3] [--out STEM]``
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
    ap.add_argument("--out", default=os.path.join(HERE, "results", "level_time"),
                    help="output path without the .md / .json suffix")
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
    head = f"{args.kind}, {len(pts)} nodes, buffer {coarse.COARSE_BUFFER}; hierarchy set-up {h.setup_time:.2f} s"
    print(head)
    levels = []
    for lev in h.levels:
        levels.append({"dofs": int(lev.dof_ptr.size - 1), "entries": int(lev.dof_w.size),
                       "largest_support": int(lev.dof_points.max()), "colours": int(lev.colour_ptr.size - 1),
                       "seconds": [round(t, 4) for t in times.get(id(lev), [])]})
        print(f"dofs {levels[-1]['dofs']:8d}  entries {levels[-1]['entries']:9d}  largest support "
              f"{levels[-1]['largest_support']:8d}  colours {levels[-1]['colours']:3d}  seconds "
              + " ".join(f"{t:.3f}" for t in levels[-1]["seconds"]))
    cycles = [round(rec.seconds, 4) for rec in r.history[1:]]
    print("cycle seconds " + " ".join(f"{t:.3f}" for t in cycles))
    write(args, len(pts), h.setup_time, levels, cycles)
    return 0


def write(args, nodes, setup_s, levels, cycles):
    """``--out``.json and .md: the hierarchy's levels with their coarse sweeps' seconds, and the cycles'."""
    import json

    from sweep_rate import machine

    mi = machine()
    command = "python bench/level_time.py " + " ".join(sys.argv[1:])
    with open(args.out + ".json", "w") as fh:
        json.dump({"machine": mi, "command": command.strip(), "kind": args.kind, "nodes": nodes,
                   "coarse_buffer": coarse.COARSE_BUFFER, "setup_s": round(setup_s, 3), "levels": levels,
                   "cycle_seconds": cycles}, fh, indent=1)
    lines = ["# Coarse levels' sweep times in full multilevel cycles (bench/level_time.py)", "",
             f"Made by `{command.strip()}`.", "",
             (f"Machine: {mi['cpu']}, {mi['cores']} cores, numba {mi['numba']}; measured {mi['date']} at commit "
              f"{mi['commit']}."), "",
             (f"{args.kind}, {nodes} nodes, smooth bulge, {len(cycles)} full cycles (`levels=30, cycle='full'`); "
              f"coarse buffer {coarse.COARSE_BUFFER} points; hierarchy set-up {setup_s:.2f} s. Seconds of each visit "
              "of a level (the first cycle includes compilation on a cold cache); levels from the finest "
              "coarse level down."), "",
             "| dofs | weight entries | largest support | colours | seconds per visit |",
             "|---:|---:|---:|---:|---|"]
    for lev in levels:
        lines.append(f"| {lev['dofs']} | {lev['entries']} | {lev['largest_support']} | {lev['colours']} | "
                     + " ".join(f"{t:.3f}" for t in lev["seconds"]) + " |")
    lines += ["", "Cycle seconds (the first includes the hierarchy's set-up): "
              + " ".join(f"{t:.3f}" for t in cycles), ""]
    with open(args.out + ".md", "w") as fh:
        fh.write("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
