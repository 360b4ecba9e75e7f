"""Set-up costs of one smoothing run on a large mesh, beyond its sweeps.

For a perturbed structured triangle or quad mesh of about ``--nodes`` nodes, measures
(numba kernels compiled and cached on a small mesh first):

* ``Smoother(...)``: validation, ordering, adjacency, boundary, constraints, colouring;
* ``smooth(max_iterations=1)`` minus its one sweep: target sizes, the reports before and
  after, the monitor;
* ``Smoother.hierarchy()``: the multilevel hierarchy (built when a cycle first needs it).

Prints one JSON line per mesh and writes the rows to ``bench/results/setup_time.{md,json}``
(``--out``). ``--root`` puts another checkout first on the import path, to measure an
earlier version with the same script (each row names the commit of the checkout it ran).

Usage: ``python bench/setup_time.py [--kinds tri quad] [--nodes 1e6] [--root PATH] [--out STEM]``
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--kinds", nargs="+", default=["tri", "quad"])
    ap.add_argument("--nodes", type=float, default=1e6)
    ap.add_argument("--root", default=os.path.dirname(HERE))
    ap.add_argument("--out", default=os.path.join(HERE, "results", "setup_time"),
                    help="output path without the .md / .json suffix")
    args = ap.parse_args(argv)
    sys.path.insert(0, os.path.abspath(args.root))
    import localsmooth as ls  # from --root; sweep_rate below reuses this import
    from localsmooth import generate as g

    sys.path.insert(1, HERE)
    from sweep_rate import (
        build,  # the perturbed structured meshes of the sweep-rate bench
    )

    w = ls.Smoother(*g.rectangle_quads(5, 5))
    w.smooth(max_iterations=1)
    w.hierarchy()
    rows = []
    for kind in args.kinds:
        q, cells, _ = build(kind, args.nodes)
        t0 = time.perf_counter()
        sm = ls.Smoother(q, cells)
        t1 = time.perf_counter()
        r = sm.smooth(max_iterations=1, tol=0)
        t2 = time.perf_counter()
        sm.hierarchy()
        t3 = time.perf_counter()
        rows.append(dict(root=os.path.abspath(args.root), kind=kind, nodes=len(q),
                         smoother_s=round(t1 - t0, 3),
                         smooth_overhead_s=round(t2 - t1 - r.history[1].seconds, 3),
                         sweep_s=round(r.history[1].seconds, 3), hierarchy_s=round(t3 - t2, 3)))
        print(json.dumps(rows[-1]), flush=True)
    write(rows, args)
    return 0


def write(rows, args):
    """``--out``.json and .md: one row per mesh, with the commit of the checkout measured."""
    from sweep_rate import commit, machine

    mi = machine()
    version = commit(os.path.abspath(args.root))
    for row in rows:
        row["commit"] = version
    command = "python bench/setup_time.py " + " ".join(sys.argv[1:])
    with open(args.out + ".json", "w") as fh:
        json.dump({"machine": mi, "command": command.strip(), "rows": rows}, fh, indent=1)
    lines = ["# Set-up costs beyond the sweeps (bench/setup_time.py)", "",
             f"Made by `{command.strip()}`.", "",
             (f"Machine: {mi['cpu']}, {mi['cores']} cores, numba {mi['numba']}; measured {mi['date']}; "
              f"the checkout measured at commit {version}."), "",
             "| mesh | nodes | commit | Smoother(...) s | smooth() beyond its sweep s | sweep s | hierarchy s |",
             "|---|---:|---|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['kind']} | {r['nodes']} | {r['commit']} | {r['smoother_s']:.3f} | "
                     f"{r['smooth_overhead_s']:.3f} | {r['sweep_s']:.3f} | {r['hierarchy_s']:.3f} |")
    with open(args.out + ".md", "w") as fh:
        fh.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
