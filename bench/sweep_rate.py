"""Sweep throughput of the node-local smoother against a plain Laplacian sweep.

For perturbed structured triangle and quadrilateral meshes of several sizes, and 1
and 2 threads, measures

* node updates per second of one Gauss-Seidel sweep (the mesh's compiled variant of
  the sweep, ``sweep.sweep_kernel``, alone; compilation excluded: every kernel is
  compiled on a tiny mesh first);
* the same for a Laplacian (neighbour-average) sweep over the same adjacency and
  colouring, the floor no node-local method can beat, and the ratio of the two;
* the global monitor (``evaluate_mod.monitor_cells``, run after every sweep by the driver;
  results recorded before it existed timed the per-cell ``evaluate`` instead);
* peak resident memory per node of a whole smoothing run (separate process);
* the time from ``import localsmooth`` to the first smoothed mesh with a warm
  numba cache (separate process).

Each timing is the minimum and the median over ``--repeats`` consecutive sweeps
from the perturbed mesh. Results go to ``bench/results/sweep_rate.{md,json}``.

Usage: ``python bench/sweep_rate.py [--sizes 1e4 1e5 1e6 4e6] [--threads 1 2]``
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import platform
import subprocess
import sys
import time

import numba
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from laplacian import laplacian_sweep  # noqa: E402

import localsmooth as ls  # noqa: E402
from localsmooth import generate as g  # noqa: E402
from localsmooth.cells import TABLES  # noqa: E402
from localsmooth.metric import evaluate as evaluate_mod
from localsmooth.solve import newton, terms
from localsmooth.solve.sweep import slides, sweep_kernel  # noqa: E402


def commit(root=None) -> str:
    """The commit of the checkout at ``root`` (default: this one) by ``git describe --always --dirty``,
    or ``'unknown'``."""
    try:
        r = subprocess.run(["git", "describe", "--always", "--dirty", "--abbrev=7"], cwd=root or os.path.dirname(HERE),
                           capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return r.stdout.strip()


def machine() -> dict:
    model = "unknown"
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu": model,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numba": numba.__version__,
        "numpy": np.__version__,
        "threading_layer": None,
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "commit": commit(),
    }


KINDS_3D = ("tet", "hex", "hex_bound", "hybrid")


def build(kind: str, n_nodes: int, seed: int = 1):
    """Perturbed structured mesh of about ``n_nodes`` nodes: ``(points, cells, hex_rule)``."""
    if kind in KINDS_3D:
        n = max(2, int(round(np.cbrt(n_nodes))) - 1)
        p, cells = g.box_mesh(n, "hex" if kind == "hex_bound" else kind)
        on_box = np.any((p == 0.0) | (p == 1.0), axis=1)
        pts = g.perturb_valid(p, cells, 0.2, fixed=on_box, seed=seed, h=1.0 / n)
        return pts, cells, "bound" if kind == "hex_bound" else "corner"
    n = int(round(np.sqrt(n_nodes))) - 1
    if kind == "tri":
        p, c = g.rectangle_triangles(n, n, pattern="right")
        cells = {"triangle": c}
    else:
        p, c = g.rectangle_quads(n, n)
        cells = {"quad": c}
    fixed = g.boundary_mask_rectangle(p)
    # every cell stays valid for displacements below 0.25 h per coordinate
    return g.perturb(p, 0.2 / n, fixed, seed=seed), cells, "corner"


def time_kernels(kind, n_nodes, threads, repeats):
    pts, cells, rule = build(kind, n_nodes)
    t0 = time.perf_counter()
    sm = ls.Smoother(pts, cells, hex_rule=rule)
    setup = time.perf_counter() - t0
    m = sm.model
    tp = sm.topology  # internal numbering
    x0 = sm._points(None)
    th = np.full(m.n_cells, 0.5)
    v = sm._target(x0, "mean")
    cp = evaluate_mod.cell_params(th, v, TABLES.sigma[tp.ctype], ctype=tp.ctype)
    prm = newton.sweep_params(0.9, 0.0)
    out = {"kind": kind, "nodes": m.n_points, "cells": m.n_cells, "free": int(sm.free.sum()),
           "colours": sm.n_colours, "setup_s": setup, "threads": {}}
    for nt in threads:
        numba.set_num_threads(nt)
        n_chunks = max(8, 4 * nt)
        scratch = terms.term_buffers(sm._max_pts, n_chunks)
        moved = np.zeros(n_chunks, np.int64)
        x = x0.copy()
        ts = []
        sweep = sweep_kernel(sm.family, slides(sm.constraints, sm.colour_nodes))  # the variant of the mesh
        for _ in range(repeats):
            t0 = time.perf_counter()
            sweep(x, sm.topology, TABLES, sm.colour_ptr, sm.block_ptr, sm.colour_nodes, cp, prm, sm.constraints, scratch, moved)
            ts.append(time.perf_counter() - t0)
        y = x0.copy()
        tl = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            laplacian_sweep(y, sm.topology, TABLES, m.dim, sm.colour_ptr, sm.block_ptr, sm.colour_nodes, n_chunks)
            tl.append(time.perf_counter() - t0)
        te = []
        mon = np.empty((64, 5))
        # the monitor's kernel for the mesh's family, as the driver gives it (older checkouts
        # take no family: their monitor has one kernel per dimension)
        monitor_family = (sm.family,) if "fam" in inspect.signature(evaluate_mod.monitor_cells).parameters else ()
        for _ in range(repeats):
            t0 = time.perf_counter()
            evaluate_mod.monitor_cells(x, tp.conn, tp.ctype, TABLES, m.dim, cp, 0.0, mon, *monitor_family)
            te.append(time.perf_counter() - t0)
        # the same mesh with sliding boundary nodes (curves in 2D, surfaces and ridges in 3D)
        sms = ls.Smoother(pts, cells, hex_rule=rule, boundary="slide")
        xs = sms._points(None)
        cps = evaluate_mod.cell_params(th, sms._target(xs, "mean"), TABLES.sigma[sms.topology.ctype], ctype=sms.topology.ctype)
        tsl = []
        sweep = sweep_kernel(sms.family, slides(sms.constraints, sms.colour_nodes))
        for _ in range(repeats):
            t0 = time.perf_counter()
            sweep(xs, sms.topology, TABLES, sms.colour_ptr, sms.block_ptr, sms.colour_nodes, cps, prm, sms.constraints,
                  scratch, moved)
            tsl.append(time.perf_counter() - t0)
        nf = out["free"]
        nfs = int(sms.free.sum())
        out["threads"][nt] = {
            "slide_updates_per_s": nfs / min(tsl), "slide_moving_nodes": nfs,
            "slide_rate_ratio": (nfs / min(tsl)) / (nf / min(ts)),
            "sweep_min_s": min(ts), "sweep_median_s": float(np.median(ts)),
            "updates_per_s": nf / min(ts), "updates_per_s_median": nf / float(np.median(ts)),
            "laplacian_min_s": min(tl), "laplacian_median_s": float(np.median(tl)),
            "ratio_to_laplacian": min(ts) / min(tl),
            "ratio_to_laplacian_median": float(np.median(ts) / np.median(tl)),
            "monitor_min_s": min(te),
        }
        print(f"{kind:9s} {m.n_points:>9d} nodes  {nt} thr  sweep {min(ts)*1e3:9.2f} ms "
              f"({nf / min(ts) / 1e6:6.2f} M updates/s)  laplacian {min(tl)*1e3:8.2f} ms  "
              f"ratio {min(ts)/min(tl):5.2f}  monitor {min(te)*1e3:8.2f} ms  "
              f"sliding {nfs / min(tsl) / 1e6:6.2f} M updates/s", flush=True)
    return out


_MEM_SCRIPT = r"""
import sys
sys.path.insert(0, {root!r})
from bench.sweep_rate import build
import localsmooth as ls

def status(key):
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(key):
                return int(line.split()[1]) * 1024

kind, n = {kind!r}, {n}
pts, cells, rule = build(kind, n)
ls.Smoother(*build(kind, 200)[:2]).smooth(max_iterations=1)  # kernels loaded
base = status("VmRSS:")
with open("/proc/self/clear_refs", "w") as fh:  # reset the peak (VmHWM) to the current RSS
    fh.write("5")
sm = ls.Smoother(pts, cells, hex_rule=rule)
res = sm.smooth(max_iterations=3, tol=0)
print(base, status("VmHWM:"), sm.model.n_points)
"""

_FIRST_SCRIPT = r"""
import time
t0 = time.perf_counter()
import sys
sys.path.insert(0, {root!r})
import localsmooth as ls
from localsmooth import generate as g
p, c = g.rectangle_triangles(30, 30)
p = g.perturb(p, 0.01, g.boundary_mask_rectangle(p), seed=0)
t1 = time.perf_counter()
res = ls.smooth(p, c, max_iterations=20)
t2 = time.perf_counter()
print(t1 - t0, t2 - t0, res.sweeps)
"""


def memory(kind, n_nodes):
    root = os.path.dirname(HERE)
    r = subprocess.run([sys.executable, "-c", _MEM_SCRIPT.format(root=root, kind=kind, n=n_nodes)],
                       capture_output=True, text=True, check=True)
    base, peak, nodes = map(float, r.stdout.split())
    return {"kind": kind, "nodes": int(nodes), "rss_before_smoother_mb": base / 2**20,
            "peak_rss_mb": peak / 2**20, "bytes_per_node": (peak - base) / nodes}



def first_mesh(runs=3):
    root = os.path.dirname(HERE)
    subprocess.run([sys.executable, "-c", _FIRST_SCRIPT.format(root=root)], check=True, capture_output=True)
    out = []
    for _ in range(runs):
        r = subprocess.run([sys.executable, "-c", _FIRST_SCRIPT.format(root=root)],
                           capture_output=True, text=True, check=True)
        imp, total, sweeps = r.stdout.split()
        out.append({"import_s": float(imp), "first_smoothed_s": float(total), "sweeps": int(sweeps)})
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=float, nargs="+", default=[1e4, 1e5, 1e6, 4e6])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--kinds", nargs="+", default=["tri", "quad"])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--sizes-3d", type=float, nargs="+", default=[1e5, 1e6])
    ap.add_argument("--kinds-3d", nargs="*", default=list(KINDS_3D))
    ap.add_argument("--memory-size", type=float, default=1e6)
    ap.add_argument("--out", default=os.path.join(HERE, "results", "sweep_rate"))
    ap.add_argument("--parts", nargs="+", default=["sweeps", "memory", "first"],
                    help="what to measure; parts not run keep their values from the previous --out .json")
    args = ap.parse_args(argv)
    previous = {}
    if os.path.exists(args.out + ".json"):
        with open(args.out + ".json") as fh:
            previous = json.load(fh)

    info = machine()
    # compile every kernel on a tiny mesh first
    for kind in args.kinds + args.kinds_3d:
        time_kernels(kind, 100, args.threads, 1)
    info["threading_layer"] = numba.threading_layer()
    print("machine:", info, flush=True)
    result = dict(previous)
    if "sweeps" in args.parts:
        rows = [time_kernels(kind, int(n), args.threads, args.repeats) for kind in args.kinds for n in args.sizes]
        rows += [time_kernels(kind, int(n), args.threads, args.repeats)
                 for kind in args.kinds_3d for n in args.sizes_3d]
        result["sweeps"] = rows
        result["machine"] = info
    if "memory" in args.parts:
        mem = [memory(kind, int(args.memory_size)) for kind in args.kinds + args.kinds_3d]
        for r in mem:
            print(f"memory {r['kind']}: {r['bytes_per_node']:.0f} bytes/node (peak {r['peak_rss_mb']:.0f} MB)",
                  flush=True)
        result["memory"] = mem
        result["memory_date"] = info["date"]
    if "first" in args.parts:
        first = first_mesh()
        for r in first:
            print(f"import -> first smoothed mesh: {r['first_smoothed_s']:.2f} s (import {r['import_s']:.2f} s)",
                  flush=True)
        result["first_mesh"] = first
    result.setdefault("machine", info)
    with open(args.out + ".json", "w") as fh:
        json.dump(result, fh, indent=1)
    with open(args.out + ".md", "w") as fh:
        fh.write(report(result))
    print("wrote", args.out + ".md")


def report(res) -> str:
    mi = res["machine"]
    lines = [
        "# Sweep throughput (bench/sweep_rate.py)",
        "",
        f"Machine: {mi['cpu']}, {mi['cores']} cores; Python {mi['python']}, numba {mi['numba']} "
        f"({mi['threading_layer']} threading layer), numpy {mi['numpy']}; measured {mi['date']}"
        + (f" at commit {mi['commit']}." if mi.get("commit") else "."),
        "",
        "Perturbed structured meshes (free nodes moved by up to 0.2 h per coordinate), theta = 0.5, target = mean.",
        "Times are the minimum (median in brackets) over consecutive sweeps from the perturbed mesh;",
        "compilation excluded. 'updates/s' counts free nodes visited per second of one sweep.",
        "",
        "'sliding' is the same sweep with boundary='slide' (every non-corner boundary node slides on the "
        "original boundary), as updates per second and relative to the fixed-boundary rate.",
        "",
        "| cells | nodes | threads | sweep ms | M updates/s | Laplacian ms | ratio | monitor ms | sliding M updates/s | sliding / fixed |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in res.get("sweeps", []):
        for nt, t in r["threads"].items():
            lines.append(
                f"| {r['kind']} | {r['nodes']} | {nt} | {t['sweep_min_s']*1e3:.2f} ({t['sweep_median_s']*1e3:.2f}) | "
                f"{t['updates_per_s']/1e6:.2f} ({t['updates_per_s_median']/1e6:.2f}) | "
                f"{t['laplacian_min_s']*1e3:.2f} ({t['laplacian_median_s']*1e3:.2f}) | "
                f"{t['ratio_to_laplacian']:.2f} ({t['ratio_to_laplacian_median']:.2f}) | {t['monitor_min_s']*1e3:.2f} | "
                f"{t.get('slide_updates_per_s', float('nan'))/1e6:.2f} | {t.get('slide_rate_ratio', float('nan')):.2f} |"
            )
    lines += ["", "Peak memory of a whole run (Smoother set-up and 3 sweeps with monitor) beyond the input "
              "arrays, in a separate process (VmHWM after resetting it once the mesh is built):", "",
              "| cells | nodes | bytes/node | peak RSS MB |", "|---|---:|---:|---:|"]
    for r in res.get("memory", []):
        lines.append(f"| {r['kind']} | {r['nodes']} | {r['bytes_per_node']:.0f} | {r['peak_rss_mb']:.0f} |")
    lines += ["", "Time from `import localsmooth` to the first smoothed mesh (30 x 30 triangle grid, warm numba cache):", ""]
    for r in res.get("first_mesh", []):
        lines.append(f"- {r['first_smoothed_s']:.2f} s (of which import {r['import_s']:.2f} s), {r['sweeps']} sweeps")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
