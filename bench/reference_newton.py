"""The reference global Newton method (:func:`localsmooth.global_newton.newton`), the
paper's own algorithm, as a baseline: time per Newton iteration and iterations to
converge on perturbed triangle and quadrilateral meshes of about 10^4 and 10^5
nodes, with the direct (SuperLU) and the CG solver, next to the node-local smoother.

Each run goes on until the line search finds no decrease (``tol=0``); the history
then gives the iterations the default stopping rule of ``Smoother.smooth``
(``tol=1e-4``, ``energy_tol=1e-6``, ``'both'``) would have taken, and those to a
gradient norm ``1e-8`` of the initial one. ``OPENBLAS_NUM_THREADS`` is set to 1
(unless set already): on the 2 shared cores OpenBLAS threads measured up to 50
times slower vector products. Results go to ``bench/results/reference_newton.md`` and a
JSON of the same rows next to it (``--out``).

    python bench/reference_newton.py [--sizes 99 315] [--kinds tri quad]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import inspect  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numba  # noqa: E402
import numpy as np  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

import localsmooth as ls  # noqa: E402
from bench.sweep_rate import machine  # noqa: E402
from localsmooth import generate as g  # noqa: E402
from localsmooth import global_newton as R  # noqa: E402

OUT = os.path.join(HERE, "results", "reference_newton.md")
# plain node-local sweeps (no coarse levels, where the driver offers them)
LOCAL = {"levels": 1} if "levels" in inspect.signature(ls.Smoother.smooth).parameters else {}


def mesh(kind, n, seed=0):
    p, c = (g.rectangle_triangles if kind == "tri" else g.rectangle_quads)(n, n)
    fixed = g.boundary_mask_rectangle(p)
    return g.perturb(p, 0.2 / n, fixed, seed=seed), c


def first_stop(history, rule=("both", 1e-4, 1e-6)):
    """Iteration at which the default stopping rule of Smoother.smooth holds first."""
    for k in range(1, len(history)):
        if ls.Smoother._converged(history[: k + 1], *rule):
            return k
    return None


def run_newton(sm, p, solver):
    t0 = time.perf_counter()
    res = R.newton(sm, p, tol=0, max_iter=60, solver=solver)
    wall = time.perf_counter() - t0
    h = res.history
    g0 = h[0].grad_norm
    steps = [r for r in h[1:] if r.step > 0]
    k_rule = first_stop(h)
    k_grad = next((r.iteration for r in h if r.grad_norm <= 1e-8 * g0), None)
    cum = np.cumsum([r.seconds for r in h])
    return {
        "iters": res.iterations, "reason": res.reason, "k_rule": k_rule, "k_grad": k_grad,
        "t_rule": cum[k_rule] if k_rule is not None else None,
        "t_grad": cum[k_grad] if k_grad is not None else None,
        "t_iter": float(np.mean([r.seconds for r in steps])),
        "t_iter_max": float(np.max([r.seconds for r in steps])),
        "lin": float(np.mean([r.linear_iterations for r in steps])),
        "lin_max": int(np.max([r.linear_iterations for r in steps])),
        "shifted": sum(r.shift > 0 for r in steps),
        "energy": h[-1].energy, "grad_final": h[-1].grad_norm / g0, "wall": wall,
        "q_min": h[-1].q_min,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[99, 315], help="cells per side")
    ap.add_argument("--kinds", nargs="+", default=["tri", "quad"])
    ap.add_argument("--out", default=OUT)
    args = ap.parse_args(argv)
    # compile
    for kind in args.kinds:
        p, c = mesh(kind, 6)
        sm = ls.Smoother(p, c)
        for solver in R.SOLVERS:
            R.newton(sm, p, max_iter=2, solver=solver)
        sm.smooth(p, max_iterations=2)
    rows = []
    for n in args.sizes:
        for kind in args.kinds:
            p, c = mesh(kind, n)
            sm = ls.Smoother(p, c)
            t0 = time.perf_counter()
            R._System(sm)
            t_pattern = time.perf_counter() - t0
            loc_t0 = time.perf_counter()
            loc = sm.smooth(p, max_iterations=2000, **LOCAL)
            t_loc = time.perf_counter() - loc_t0
            out = {}
            for solver in R.SOLVERS:
                out[solver] = run_newton(sm, p, solver)
                print(kind, len(p), solver, out[solver], flush=True)
            e_min = min(o["energy"] for o in out.values())
            rows.append(dict(kind=kind, nodes=len(p), dof=2 * int(sm.free.sum()), t_pattern=t_pattern, newton=out,
                             loc_sweeps=loc.sweeps, loc_time=t_loc, loc_reason=loc.reason,
                             loc_gap=(loc.history[-1].energy - e_min) / e_min,
                             gaps={s: (o["energy"] - e_min) / e_min for s, o in out.items()}))
            print(kind, len(p), "local", loc.sweeps, t_loc, rows[-1]["loc_gap"], flush=True)
    write(rows, args)


def _f(x, fmt="{:.2f}"):
    return "-" if x is None else fmt.format(x)


def write(rows, args):
    import json

    info = machine()
    with open(os.path.splitext(args.out)[0] + ".json", "w") as fh:
        json.dump({"machine": info, "command": f"python bench/reference_newton.py {' '.join(sys.argv[1:])}".strip(),
                   "numba_threads": numba.get_num_threads(),
                   "openblas_threads": os.environ.get("OPENBLAS_NUM_THREADS"), "rows": rows},
                  fh, indent=1, default=lambda x: x.item() if hasattr(x, "item") else str(x))
    lines = [
        "# Reference global Newton: time per iteration and iterations to converge",
        "",
        f"Script: `bench/reference_newton.py {' '.join(sys.argv[1:])}`".rstrip() + f", {datetime.date.today()}"
        f", commit {info['commit']}.",
        f"Machine: a virtual machine with {info['cores']} cores of an {info['cpu']} processor, Python {info['python']}, "
        f"numba {numba.__version__}, numpy {np.__version__}, {numba.get_num_threads()} numba threads, "
        f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}. Other jobs shared the machine during "
        f"the run (load average {os.getloadavg()[0]:.1f} at the end), so times vary by tens of per cent.",
        "",
        "Meshes: the unit square, `rectangle_triangles` (alternating diagonals) or `rectangle_quads` with n x n "
        "cells, interior nodes moved at random by up to 0.2 of the spacing (seed 0); boundary fixed; theta = 0.5, "
        "target 'mean'. Newton runs with `tol=0` until a line search finds no decrease. Columns:",
        "",
        "* *rule*: iterations (and seconds) at which the default stopping rule of `Smoother.smooth` "
        "(`tol=1e-4`, `energy_tol=1e-6`, `'both'`) holds first; *|g| 1e-8*: iterations (seconds) to a gradient "
        "norm 1e-8 of the initial one; *total*: iterations until no decrease was found;",
        "* *s / iter*: mean (max) wall time of an iteration that moved the nodes: assembly, solve, line search "
        "and monitor; *lin / iter*: mean (max) factorisations (direct: 1 unless the Levenberg shift was needed) "
        "or CG iterations per Newton iteration; *shifted*: iterations that needed a shift;",
        "* *gap*: final I_h relative to the lowest of the two solvers; *local*: `Smoother.smooth` with its "
        f"default stopping rule{', plain sweeps (levels=1)' if LOCAL else ''} (sweeps, seconds, and its I_h gap "
        "to the Newton minimum when its rule stopped it).",
        "",
        "| mesh | nodes | dof | solver | rule | \\|g\\| 1e-8 | total | s / iter | lin / iter | shifted | gap | "
        "final \\|g\\| / \\|g0\\| |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        for s, o in r["newton"].items():
            lines.append(
                f"| {r['kind']} | {r['nodes']} | {r['dof']} | {s} | {_f(o['k_rule'], '{}')} ({_f(o['t_rule'])}) | "
                f"{_f(o['k_grad'], '{}')} ({_f(o['t_grad'])}) | {o['iters']} | {o['t_iter']:.3f} ({o['t_iter_max']:.3f}) | "
                f"{o['lin']:.1f} ({o['lin_max']}) | {o['shifted']} | {r['gaps'][s]:.1e} | {o['grad_final']:.1e} |")
    lines += [
        "",
        "| mesh | nodes | pattern setup (s) | local sweeps | local time (s) | local stop | local I_h gap |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['kind']} | {r['nodes']} | {r['t_pattern']:.2f} | {r['loc_sweeps']} | {r['loc_time']:.2f} | "
                     f"{r['loc_reason']} | {r['loc_gap']:.1e} |")
    lines.append("")
    with open(args.out, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
