"""Set-up costs of one smoothing run on a large mesh, beyond its sweeps.

For a perturbed structured triangle or quad mesh of about ``--nodes`` nodes, measures
(numba kernels compiled and cached on a small mesh first):

* ``Smoother(...)``: validation, ordering, adjacency, boundary, constraints, colouring;
* ``smooth(max_iterations=1)`` minus its one sweep: target sizes, the reports before and
  after, the monitor;
* ``Smoother.hierarchy()``: the multilevel hierarchy (built when a cycle first needs it).

Prints one JSON line per mesh. ``--root`` puts another checkout first on the import
path, to measure an earlier version with the same script.

Usage: ``python bench/setup_time.py [--kinds tri quad] [--nodes 1e6] [--root PATH]``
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
    for kind in args.kinds:
        q, cells, _ = build(kind, args.nodes)
        t0 = time.perf_counter()
        sm = ls.Smoother(q, cells)
        t1 = time.perf_counter()
        r = sm.smooth(max_iterations=1, tol=0)
        t2 = time.perf_counter()
        sm.hierarchy()
        t3 = time.perf_counter()
        print(json.dumps(dict(root=os.path.abspath(args.root), kind=kind, nodes=len(q),
                              smoother_s=round(t1 - t0, 3),
                              smooth_overhead_s=round(t2 - t1 - r.history[1].seconds, 3),
                              sweep_s=round(r.history[1].seconds, 3), hierarchy_s=round(t3 - t2, 3))), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
