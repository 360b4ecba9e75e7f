"""Untangling: sweeps and wall time to repair folded meshes, and the sweep rate of the
penalised (untangle) phase relative to the barrier (smooth) phase.

Meshes: the perturbed structured meshes of ``sweep_rate.py`` with 5 % of the free
nodes thrown 2 to 3 edge lengths in a random direction (seeded). Each is smoothed
with the defaults (``untangle='auto'``) and 5 smooth-phase sweeps after the switch.
The phase rates are the kernel alone (``sweep.sweep``) on the untangled mesh, with
``eps = 1e-3 v`` against ``eps = 0``, compilation excluded. Results go to
``bench/results/untangle.{md,json}`` (``--out``).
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
from bench.sweep_rate import build, machine  # noqa: E402
from localsmooth import generate as g  # noqa: E402
from localsmooth.cells import TABLES  # noqa: E402
from localsmooth.metric import evaluate as evaluate_mod
from localsmooth.solve import newton, terms
from localsmooth.solve.sweep import sweep  # noqa: E402


def tangled(kind, n_nodes):
    pts, cells, rule = build(kind, n_nodes)
    sm = ls.Smoother(pts, cells, hex_rule=rule)
    h = 1.0 / (np.sqrt(n_nodes) if kind in ("tri", "quad") else np.cbrt(n_nodes))
    bad, _ = g.tangle(pts, sm.free, 0.05, (2.0, 3.0), h=h, seed=11)
    return sm, bad


def phase_rates(sm, x, repeats=3):
    m = sm.model
    tp = sm.topology
    xi = np.ascontiguousarray(x[sm.node_order, : m.dim])
    v = sm._target(xi, "mean")
    cp = evaluate_mod.cell_params(np.full(m.n_cells, 0.5), v, TABLES.sigma[tp.ctype], ctype=tp.ctype)
    n_chunks = max(8, 4 * numba.get_num_threads())
    scratch = terms.term_buffers(sm._max_pts, n_chunks)
    moved = np.zeros(n_chunks, np.int64)
    out = {}
    for name, eps in (("barrier", 0.0), ("penalty", 1e-3 * float(v.mean()))):
        prm = newton.sweep_params(0.9, eps)
        y = xi.copy()
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            sweep(y, tp, TABLES, m.dim, sm.colour_ptr, sm.block_ptr, sm.colour_nodes, cp, prm, sm.constraints, scratch, moved,
                  fam=sm.family, slide=sm.plan.slide)
            ts.append(time.perf_counter() - t0)
        out[name] = min(ts)
    return out


def main(argv=None):
    import argparse
    import json

    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--out", default=os.path.join(HERE, "results", "untangle"),
                    help="output path without the .md / .json suffix")
    args = ap.parse_args(argv)
    cases = [("tri", 1e5), ("quad", 1e5), ("tri", 1e6), ("quad", 1e6), ("tet", 1e5), ("hex", 1e5)]
    sm, bad = tangled("tri", 400)
    sm.smooth(bad, max_iterations=2)
    phase_rates(sm, sm.smooth(bad, max_iterations=1).points)
    sm, bad = tangled("tet", 400)
    phase_rates(sm, sm.smooth(bad, max_iterations=1).points)
    rows = []
    for kind, n in cases:
        sm, bad = tangled(kind, int(n))
        t0 = time.perf_counter()
        res = sm.smooth(bad, max_iterations=5, tol=0)
        wall = time.perf_counter() - t0
        unt = [r for r in res.history if r.phase == "untangle"]
        first_valid = next((r.iteration for r in res.history if r.n_inverted == 0), None)
        rates = phase_rates(sm, res.points)
        row = dict(kind=kind, nodes=sm.model.n_points, inverted_before=res.before.n_inverted_cells,
                   untangle_iterations=res.untangle_iterations, first_valid=first_valid,
                   untangle_s=sum(r.seconds for r in unt), total_s=wall, valid=res.valid,
                   barrier_sweep_s=rates["barrier"], penalty_sweep_s=rates["penalty"])
        rows.append(row)
        print(row, flush=True)
    mi = machine()
    with open(args.out + ".json", "w") as fh:
        json.dump({"machine": mi, "threads": numba.get_num_threads(), "rows": rows}, fh, indent=1,
                  default=lambda x: x.item() if hasattr(x, "item") else str(x))
    lines = [
        "# Untangling (bench/untangle.py)", "",
        f"Machine: {mi['cpu']}, {mi['cores']} cores, numba {mi['numba']}; measured {mi['date']} at commit "
        f"{mi['commit']}; {numba.get_num_threads()} threads.", "",
        "Perturbed structured meshes with 5 % of the free nodes thrown 2-3 edge lengths (seed 11); "
        "theta = 0.5, target = mean, untangle = auto, then 5 barrier sweeps. 'untangle s' sums the "
        "untangle-phase sweeps with their monitor; 'total s' is the whole call (set-up of the "
        "Smoother excluded). Phase rates: one kernel sweep on the untangled mesh.", "",
        "| cells | nodes | inverted cells before | untangle sweeps | first valid after sweep | "
        "untangle s | total s | valid | barrier sweep ms | penalty sweep ms | penalty / barrier |",
        "|---|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['kind']} | {r['nodes']} | {r['inverted_before']} | {r['untangle_iterations']} | {r['first_valid']} | "
            f"{r['untangle_s']:.2f} | {r['total_s']:.2f} | {r['valid']} | {r['barrier_sweep_s']*1e3:.1f} | "
            f"{r['penalty_sweep_s']*1e3:.1f} | {r['penalty_sweep_s'] / r['barrier_sweep_s']:.2f} |")
    with open(args.out + ".md", "w") as fh:
        fh.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
