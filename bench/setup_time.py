"""Set-up costs of one smoothing run on a large mesh, beyond its sweeps.

For a perturbed structured mesh of each kind (``--nodes`` nodes in 2D, ``--nodes-3d``
in 3D), measures (numba kernels compiled and cached on a small mesh first):

* ``Smoother(...)``: validation, orientation, ordering, adjacency, boundary, constraints,
  colouring; with its phases (``Smoother.setup_timings``) where the checkout has them;
* ``smooth(max_iterations=1)`` minus its one sweep: target sizes, the reports before and
  after, the monitor;
* with ``--hierarchy``, ``Smoother.hierarchy()``: the multilevel hierarchy (built when a
  cycle first needs it).

Every (mesh, checkout) runs in a fresh process, ``--repeats`` times, the checkouts
interleaved (``--root A --root B``: A, B, A, B, ...), so that old and new code meet the
same state of the machine; each row keeps the fastest repeat of each figure, and the
nodes are also given in the caller's random numbering (``--shuffle``, the form meshes
from generators and files often have).

Prints one JSON line per run and writes the rows to ``bench/results/setup_time.{md,json}``
(``--out``).

Usage: ``python bench/setup_time.py [--kinds tri quad tet hex] [--nodes 1e6] [--nodes-3d 3e5]
[--root PATH ...] [--repeats 3] [--shuffle] [--hierarchy] [--out STEM]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
KINDS_3D = ("tet", "hex", "hybrid")


def measure(root, kind, nodes, shuffle, hierarchy):
    """One run in this process: the figures of one mesh for the checkout ``root``."""
    sys.path.insert(0, os.path.abspath(root))
    import numpy as np

    import localsmooth as ls  # from root
    from localsmooth import generate as g

    sys.path.insert(1, HERE)
    from sweep_rate import build  # the perturbed structured meshes of the sweep-rate bench

    w = ls.Smoother(*g.rectangle_quads(5, 5))
    w.smooth(max_iterations=1)
    q, cells, rule = build(kind, nodes)
    ls.Smoother(q, cells, hex_rule=rule).smooth(max_iterations=1, tol=0)  # the large-mesh kernels too
    if hierarchy:
        w.hierarchy()
    if shuffle:  # the caller's numbering random: nodes and cells
        rng = np.random.default_rng(7)
        perm = rng.permutation(len(q))
        rank = np.argsort(perm)
        q = q[perm]
        cells = {t: rank[c][rng.permutation(len(c))] for t, c in cells.items()}
    t0 = time.perf_counter()
    sm = ls.Smoother(q, cells, hex_rule=rule)
    t1 = time.perf_counter()
    r = sm.smooth(max_iterations=1, tol=0)
    t2 = time.perf_counter()
    row = dict(kind=kind, nodes=len(q), cells=int(sum(len(c) for c in cells.values())), shuffled=bool(shuffle),
               smoother_s=t1 - t0, smooth_overhead_s=t2 - t1 - r.history[1].seconds, sweep_s=r.history[1].seconds,
               phases=dict(getattr(sm, "setup_timings", {})))
    if hierarchy:
        t3 = time.perf_counter()
        sm.hierarchy()
        row["hierarchy_s"] = time.perf_counter() - t3
    return row


def _commit(root):
    try:
        return subprocess.run(["git", "describe", "--always", "--dirty", "--abbrev=7"], cwd=root,
                              capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--kinds", nargs="+", default=["tri", "quad", "tet", "hex"])
    ap.add_argument("--nodes", type=float, default=1e6)
    ap.add_argument("--nodes-3d", type=float, default=3e5)
    ap.add_argument("--root", action="append", help="checkout to run (repeatable; default this one)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--shuffle", action="store_true", help="also measure each mesh randomly renumbered")
    ap.add_argument("--hierarchy", action="store_true", help="also build the multilevel hierarchy")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "setup_time"),
                    help="output path without the .md / .json suffix")
    ap.add_argument("--one", nargs=4, metavar=("ROOT", "KIND", "NODES", "SHUFFLE"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one:  # a child process: one run
        root, kind, nodes, shuffle = args.one
        print(json.dumps(measure(root, kind, float(nodes), shuffle == "1", args.hierarchy)))
        return 0
    roots = [os.path.abspath(r) for r in (args.root or [os.path.dirname(HERE)])]
    best = {}
    for rep in range(args.repeats):
        for kind in args.kinds:
            nodes = args.nodes_3d if kind in KINDS_3D else args.nodes
            for shuffle in ([False, True] if args.shuffle else [False]):
                for root in roots:
                    cmd = [sys.executable, os.path.abspath(__file__), "--one", root, kind, str(nodes),
                           "1" if shuffle else "0"] + (["--hierarchy"] if args.hierarchy else [])
                    out = subprocess.run(cmd, capture_output=True, text=True)
                    if out.returncode:
                        sys.stderr.write(out.stderr)
                        return out.returncode
                    row = json.loads(out.stdout.strip().splitlines()[-1])
                    row["commit"] = _commit(root)
                    print(json.dumps(dict(row, repeat=rep)), flush=True)
                    key = (kind, shuffle, root)
                    if key not in best:
                        best[key] = row
                    else:  # the fastest of the repeats, figure by figure
                        b = best[key]
                        for k in ("smoother_s", "smooth_overhead_s", "sweep_s", "hierarchy_s"):
                            if k in row:
                                b[k] = min(b[k], row[k])
                        if row["smoother_s"] <= b["smoother_s"]:
                            b["phases"] = row["phases"]
    write(list(best.values()), args)
    return 0


PHASES = ("model", "ordering", "renumbering", "boundary", "constraints", "colouring", "plan")


def write(rows, args):
    """``--out``.json and .md: one row per mesh and checkout, the fastest of the repeats."""
    from sweep_rate import machine

    mi = machine()
    command = "python bench/setup_time.py " + " ".join(sys.argv[1:])
    with open(args.out + ".json", "w") as fh:
        json.dump({"machine": mi, "command": command.strip(), "rows": rows}, fh, indent=1)
    hier = any("hierarchy_s" in r for r in rows)
    lines = ["# Set-up costs beyond the sweeps (bench/setup_time.py)", "",
             f"Made by `{command.strip()}`.", "",
             (f"Machine: {mi['cpu']}, {mi['cores']} cores, numba {mi['numba']}; measured {mi['date']}. "
              f"Each figure the fastest of {args.repeats} runs, each in a fresh process, the checkouts "
              "interleaved. Phases: `Smoother.setup_timings` of the fastest run (absent in older checkouts)."), "",
             "| mesh | nodes | cells | numbering | commit | Smoother(...) s | "
             + " | ".join(PHASES) + " | smooth() beyond its sweep s | sweep s |" + (" hierarchy s |" if hier else ""),
             "|---|---:|---:|---|---|---:|" + "---:|" * len(PHASES) + "---:|---:|" + ("---:|" if hier else "")]
    for r in rows:
        ph = r.get("phases") or {}
        lines.append(f"| {r['kind']} | {r['nodes']} | {r['cells']} | {'random' if r['shuffled'] else 'structured'} "
                     f"| {r['commit']} | {r['smoother_s']:.3f} | "
                     + " | ".join(f"{ph[p]:.3f}" if p in ph else "-" for p in PHASES)
                     + f" | {r['smooth_overhead_s']:.3f} | {r['sweep_s']:.3f} |"
                     + (f" {r['hierarchy_s']:.3f} |" if hier else ""))
    with open(args.out + ".md", "w") as fh:
        fh.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
