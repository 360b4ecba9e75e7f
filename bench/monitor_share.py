"""The monitor's cost next to the sweep's: what each iteration pays to know where it stands.

For perturbed structured meshes (bench/sweep_rate.py's), one fine sweep (the mesh's
compiled variant) and one monitor pass as the driver runs it after a sweep of the
smooth phase are timed in turn, ``--repeats`` times; each pair gives a ratio (monitor /
sweep), and the median ratio is reported with the median times. Timing them in turn,
on the same mesh and state, keeps a busy machine's drift out of the ratio. ``--root``
runs another checkout (for old and new back to back: one process per root).

Results: ``bench/results/monitor_share.{md,json}`` (``--out``).

Usage: ``python bench/monitor_share.py [--kinds tri quad tet hex] [--root PATH ...] [--threads 2]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
SIZES = {"tri": 1e6, "quad": 1e6, "tet": 3e5, "hex": 3e5}


def measure(kind, repeats, threads):
    """Runs in the checkout first on ``sys.path``: median sweep and monitor times, and the
    median of their ratios."""
    import inspect
    import time

    import numba
    import numpy as np

    import localsmooth as ls
    from localsmooth.cells import TABLES
    from localsmooth.metric import evaluate as ev
    from localsmooth.solve.newton import sweep_params
    from localsmooth.solve.sweep import sweep_kernel
    from localsmooth.solve.terms import term_buffers

    sys.path.insert(1, HERE)
    from sweep_rate import build

    numba.set_num_threads(threads)
    pts, cells, rule = build(kind, int(SIZES[kind]))
    sm = ls.Smoother(pts, cells, hex_rule=rule)
    t = sm.topology
    x = sm._points(None)
    cp = ev.cell_params(np.full(t.conn.shape[0], 0.5), sm._target(x, "mean"), TABLES.sigma[t.ctype], ctype=t.ctype)
    new = "fam" in inspect.signature(ev.monitor_cells).parameters
    # the monitor as the smooth phase runs it: the family's kernel, five columns (older
    # checkouts: one kernel per dimension, six columns)
    mon = np.empty((ev.MONITOR_CHUNKS, 5 if new else 6))
    extra = (sm.family,) if new else ()
    n_chunks = max(8, 4 * threads)
    scratch = term_buffers(sm._max_pts, n_chunks)
    moved = np.zeros(n_chunks, np.int64)
    sweep = sweep_kernel(sm.family, False)
    prm = sweep_params(sm.options.safety, 0.0)

    def one_sweep():
        sweep(x, t, TABLES, sm.colour_ptr, sm.block_ptr, sm.colour_nodes, cp, prm, sm.constraints, scratch, moved)

    def one_monitor():
        ev.monitor_cells(x, t.conn, t.ctype, TABLES, sm.model.dim, cp, 0.0, mon, *extra)

    one_sweep()
    one_monitor()
    ts, tm = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        one_sweep()
        t1 = time.perf_counter()
        one_monitor()
        t2 = time.perf_counter()
        ts.append(t1 - t0)
        tm.append(t2 - t1)
    ratios = np.array(tm) / np.array(ts)
    return dict(kind=kind, nodes=int(sm.model.n_points), cells=int(t.conn.shape[0]), threads=threads,
                sweep_ms=1e3 * float(np.median(ts)), monitor_ms=1e3 * float(np.median(tm)),
                ratio=float(np.median(ratios)), ratio_min=float(ratios.min()), ratio_max=float(ratios.max()))


def _commit(root):
    try:
        return subprocess.run(["git", "describe", "--always", "--dirty", "--abbrev=7"], cwd=root,
                              capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--kinds", nargs="+", default=list(SIZES), choices=list(SIZES))
    ap.add_argument("--root", action="append", help="checkout to measure (repeatable; default this one)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--out", default=os.path.join(HERE, "results", "monitor_share"))
    ap.add_argument("--child", nargs=3, metavar=("ROOT", "KIND", "REPEATS"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        root, kind, repeats = args.child
        sys.path.insert(0, root)
        print(json.dumps(measure(kind, int(repeats), args.threads)))
        return
    roots = [os.path.abspath(r) for r in (args.root or [ROOT])]
    sys.path.insert(0, HERE)
    from sweep_rate import machine

    info = machine()
    rows = []
    for kind in args.kinds:
        for root in roots:  # old and new back to back, kind by kind
            r = subprocess.run([sys.executable, os.path.abspath(__file__), "--threads", str(args.threads),
                                "--child", root, kind, str(args.repeats)], capture_output=True, text=True,
                               cwd=os.path.dirname(root), env=dict(os.environ, PYTHONPATH=root))
            if r.returncode:
                raise RuntimeError(r.stderr[-2000:])
            row = dict(json.loads(r.stdout.strip().splitlines()[-1]), commit=_commit(root))
            print(json.dumps(row), flush=True)
            rows.append(row)
    with open(args.out + ".json", "w") as fh:
        json.dump(dict(machine=info, rows=rows), fh, indent=1)
    lines = ["# The monitor next to the sweep (bench/monitor_share.py)", "",
             f"Machine: {info['cpu']}, {info['cores']} cores, numba {info['numba']}; measured {info['date']}; "
             f"{args.threads} threads; `python bench/monitor_share.py "
             + " ".join(sys.argv[1:] if argv is None else argv) + "`.", "",
             "A sweep and the monitor pass after it, timed in turn; the ratio is the median of the "
             f"{args.repeats} pairs' monitor / sweep (smallest and largest in brackets).", "",
             "| cells | nodes | commit | sweep ms | monitor ms | monitor / sweep |", "|---|---:|---|---:|---:|---:|"]
    lines += [f"| {r['kind']} | {r['nodes']} | {r['commit']} | {r['sweep_ms']:.1f} | {r['monitor_ms']:.1f} | "
              f"{r['ratio']:.3f} ({r['ratio_min']:.3f}-{r['ratio_max']:.3f}) |" for r in rows]
    with open(args.out + ".md", "w") as fh:
        fh.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
