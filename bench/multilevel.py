"""Multilevel against single-level sweeps: time to a converged mesh, and cycle counts.

Cases, boundary fixed, theta = 0.5, mean target size:

* ``smooth``: the mesh-wide bulge ``x += 0.12 sin(pi x) sin(pi y)``,
  ``y += 0.12 sin(pi x) sin(2 pi y)`` of the unit square (in 3D the same with a
  ``sin(pi z)`` factor and ``z += 0.08 sin(pi x) sin(pi y) sin(2 pi z)``, amplitude 0.08);
* ``random``: every interior node moved by up to 0.2 of the spacing per coordinate.

Meshes: structured triangles and quads of 10^4, 10^5, 10^6 nodes; tetrahedra (6 per
cube) and hexahedra of about 10^4, 10^5 and 3*10^5 nodes.

For each case:

* the converged value: ``levels=30, cycle='full'`` with ``tol=0`` for ``--cycles``
  cycles; its final ``I_h`` and ``Q_min`` (all rows compare to these);
* ``cycles to 1e-6``: full cycles until ``I_h`` is within 1e-6 relative of it;
* rows ``single`` (``levels=1``), ``auto`` (the default: adaptive multilevel) and
  ``full`` (every level every cycle), each with the default stopping rule and a
  wall-clock cap: time to ``Q_min`` within 1 % of the converged ``Q_min``, time to
  ``I_h`` within 1e-6, total time, sweeps/cycles, final ``Q_min``;
* the cost of one full cycle in fine-sweep equivalents (median full-cycle time over
  median single-level sweep time, same run) and the hierarchy's setup time and memory;
* where a full cycle's time goes (``SmoothResult.iteration_timings``): each coarse level,
  the fine sweeps, the monitor, the extrapolation, and the first cycle's schedule with
  the hierarchy's set-up; with ``--traces`` the same for each record of every row.

Times are the driver's per-sweep records (sweep or cycle plus the monitor); the
setup of the Smoother is excluded, the hierarchy's setup is included in ``auto`` and
``full`` (built inside the run). Results: ``bench/results/multilevel.{md,json}``; the
seconds of each of a row's first 60 records go into the JSON only with ``--traces``.

Usage: ``python bench/multilevel.py [--sizes-2d 1e4 1e5 1e6] [--sizes-3d 1e4 1e5 3e5]``
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numba
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from sweep_rate import machine  # noqa: E402

import localsmooth as ls  # noqa: E402
from localsmooth import generate as g  # noqa: E402


def bulge(p):
    p = np.array(p, dtype=float, copy=True)
    x, y = p[:, 0].copy(), p[:, 1].copy()
    if p.shape[1] == 2:
        s = np.sin(np.pi * x)
        p[:, 0] = x + 0.12 * s * np.sin(np.pi * y)
        p[:, 1] = y + 0.12 * s * np.sin(2 * np.pi * y)
        return p
    z = p[:, 2].copy()
    s = np.sin(np.pi * x) * np.sin(np.pi * z)
    p[:, 0] = x + 0.08 * s * np.sin(np.pi * y)
    p[:, 1] = y + 0.08 * s * np.sin(2 * np.pi * y)
    p[:, 2] = z + 0.08 * np.sin(np.pi * x) * np.sin(np.pi * y) * np.sin(2 * np.pi * z)
    return p


def mesh(kind, nodes, case):
    if kind in ("tri", "quad"):
        n = max(2, int(round(np.sqrt(nodes))) - 1)
        p, c = (g.rectangle_triangles if kind == "tri" else g.rectangle_quads)(n, n)
        h = 1.0 / n
        fixed = g.boundary_mask_rectangle(p)
    else:
        n = max(2, int(round(nodes ** (1 / 3))) - 1)
        p, c = g.box_mesh(n, kind)
        p = np.asarray(p, float)
        h = 1.0 / n
        fixed = np.any((p < 1e-12) | (p > 1 - 1e-12), axis=1)
    if case == "smooth":
        return bulge(p), c
    rng = np.random.default_rng(7)
    q = p + rng.uniform(-0.2 * h, 0.2 * h, p.shape)
    q[fixed] = p[fixed]
    return q, c


class Cap:
    def __init__(self, seconds):
        self.seconds, self.t0 = seconds, time.perf_counter()

    def __call__(self, rec):
        return time.perf_counter() - self.t0 < self.seconds


def first_time(hist, cond):
    t = 0.0
    for r in hist:
        t += r.seconds
        if cond(r):
            return round(t, 3), r.iteration
    return None, None


def run_case(kind, nodes, case, cycles, cap, traces=False):
    pts, cells = mesh(kind, nodes, case)
    sm = ls.Smoother(pts, cells)
    out = {"kind": kind, "case": case, "nodes": int(len(pts)), "moving": int(sm.colour_nodes.size)}
    t = time.perf_counter()
    ref = sm.smooth(levels=30, cycle="full", max_iterations=cycles, tol=0, callback=Cap(4 * cap))
    out["reference_seconds"] = round(time.perf_counter() - t, 2)
    h = sm.hierarchy()
    out["levels"] = h.n_levels
    out["dofs"] = h.dof_counts()
    out["setup_s"] = round(h.setup_time, 3)
    out["hierarchy_bytes_per_node"] = round(h.nbytes() / len(pts), 1)
    e_ref, q_ref = ref.history[-1].energy, ref.history[-1].q_min
    out["I_ref"], out["q_ref"], out["reference_cycles"] = e_ref, q_ref, ref.sweeps
    out["cycles_to_1e-6"] = next((r.iteration for r in ref.history if r.energy <= e_ref * (1 + 1e-6)), None)
    full_cycle = float(np.median([r.seconds for r in ref.history[1:]]))
    # where a full cycle's time goes: medians over the reference's cycles after the first
    # (which builds the hierarchy)
    parts = ref.iteration_timings[1:] or ref.iteration_timings
    out["cycle_parts"] = {k: float(np.median([p_[k] for p_ in parts]))
                          for k in ("schedule", "fine", "monitor", "extrapolation")}
    out["cycle_parts"]["levels"] = {str(lv): float(np.median([dict(p_["levels"]).get(lv, 0.0) for p_ in parts]))
                                    for lv in range(1, h.n_levels)}
    out["first_cycle_schedule_s"] = round(ref.iteration_timings[0]["schedule"], 3)
    rows = {}
    for name, opts in (("single", dict(levels=1)), ("auto", dict(levels="auto")),
                       ("full", dict(levels=30, cycle="full"))):
        sm._hierarchy = None  # every row pays for its own hierarchy
        t = time.perf_counter()
        r = sm.smooth(max_iterations=100000, callback=Cap(cap), **opts)
        total = time.perf_counter() - t
        tq, kq = first_time(r.history, lambda rec: rec.q_min >= 0.99 * q_ref)
        te, ke = first_time(r.history, lambda rec: rec.energy <= e_ref * (1 + 1e-6))
        rows[name] = {"total_s": round(total, 3), "sweeps": r.sweeps, "reason": r.reason,
                      "q_min": r.history[-1].q_min, "I_rel": r.history[-1].energy / e_ref - 1,
                      "t_q1pct": tq, "sweeps_q1pct": kq, "t_I1e-6": te, "sweeps_I1e-6": ke,
                      "levels_used": "".join(str(min(9, rec.levels)) for rec in r.history[1:61]),
                      "extrapolated": int(sum(rec.extrapolation > 0 for rec in r.history)),
                      "median_factor": float(np.median([rec.extrapolation for rec in r.history
                                                        if rec.extrapolation > 0] or [0.0]))}
        if traces:
            rows[name]["record_seconds"] = [round(rec.seconds, 3) for rec in r.history[1:61]]
            rows[name]["record_parts"] = [{"levels": [[lv, round(t_, 4)] for lv, t_ in p_["levels"]],
                                           **{k: round(p_[k], 4) for k in ("schedule", "fine", "monitor",
                                                                          "extrapolation")}}
                                          for p_ in r.iteration_timings[:60]]
        if name == "single":
            out["fine_sweep_s"] = float(np.median([rec.seconds for rec in r.history[1:]]))
    out["cycle_in_fine_sweeps"] = round(full_cycle / out["fine_sweep_s"], 1)
    out["rows"] = rows
    return out


def fmt(v, nd=3):
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{nd}g}" if abs(v) < 1e-3 and v != 0 else f"{v:.{nd}f}"
    return str(v)


def write_md(results, info, path):
    lines = ["# Multilevel against single-level sweeps", "",
             "Made by `python bench/multilevel.py " + info["args"] + "`.", "",
             f"Machine: {info['machine']['cpu']}, {info['machine']['cores']} cores; numba "
             f"{info['machine']['numba']}, {info['threads']} threads; measured {info['machine']['date']}"
             + (f" at commit {info['machine']['commit']}" if info["machine"].get("commit") else "")
             + ". See the script's docstring for the cases.", "",
             "## Cycle counts and costs", "",
             "| mesh | case | nodes | levels | dofs per level | setup s | hierarchy B/node | full cycle = fine sweeps "
             "| full cycles to I_h 1e-6 | converged Q_min |",
             "|---|---|---:|---:|---|---:|---:|---:|---:|---:|"]
    for r in results:
        lines.append(f"| {r['kind']} | {r['case']} | {r['nodes']} | {r['levels']} | {r['dofs']} | {r['setup_s']} "
                     f"| {r['hierarchy_bytes_per_node']} | {r['cycle_in_fine_sweeps']} | {fmt(r['cycles_to_1e-6'])} "
                     f"| {r['q_ref']:.4f} |")
    lines += ["", "## Where a full cycle's time goes", "",
              "Medians over the reference run's full cycles after the first, in seconds and, in brackets, in "
              "fine sweeps (the single-level run's median record): each coarse level (1 = the finest coarse "
              "level), the cycle's fine sweeps, its monitor and its extrapolation. `first` is the first "
              "cycle's schedule, which builds the hierarchy.", "",
              "| mesh | case | nodes | first s | levels 1, 2, ... | fine sweeps | monitor | extrapolation "
              "| whole cycle |",
              "|---|---|---:|---:|---|---:|---:|---:|---:|"]
    for r in results:
        cp_, fs = r["cycle_parts"], r["fine_sweep_s"]

        def both(t_):
            return f"{t_:.3f} ({t_ / fs:.1f})"
        lv = ", ".join(both(t_) for _, t_ in sorted(cp_["levels"].items(), key=lambda e: int(e[0])))
        lines.append(f"| {r['kind']} | {r['case']} | {r['nodes']} | {r['first_cycle_schedule_s']} | {lv} "
                     f"| {both(cp_['fine'])} | {both(cp_['monitor'])} | {both(cp_['extrapolation'])} "
                     f"| {r['cycle_in_fine_sweeps']} |")
    lines += ["", "## Time to a converged mesh", "",
              "`t(Q 1%)`: seconds until Q_min is within 1 % of the converged Q_min (sweeps or cycles in "
              "brackets); `t(I 1e-6)`: until I_h is within 1e-6; `total`: the whole run with the default "
              "stopping rule (or the time cap); `levels used`: levels of each of the first 60 records "
              "(1 = a plain fine sweep); `extrapolated`: cycles ended by an extrapolation (median factor "
              "in brackets).", "",
              "| mesh | case | nodes | run | t(Q 1%) | t(I 1e-6) | total s | sweeps | final Q_min | I_h - I_ref (rel) "
              "| stop | extrapolated | levels used |",
              "|---|---|---:|---|---:|---:|---:|---:|---:|---:|---|---:|---|"]
    for r in results:
        for name, row in r["rows"].items():
            tq = "-" if row["t_q1pct"] is None else f"{row['t_q1pct']} ({row['sweeps_q1pct']})"
            te = "-" if row["t_I1e-6"] is None else f"{row['t_I1e-6']} ({row['sweeps_I1e-6']})"
            lines.append(f"| {r['kind']} | {r['case']} | {r['nodes']} | {name} | {tq} | {te} | {row['total_s']} "
                         f"| {row['sweeps']} | {row['q_min']:.4f} | {row['I_rel']:.1e} | {row['reason']} "
                         f"| {row['extrapolated']} ({row['median_factor']:.2f}) "
                         f"| `{row['levels_used']}` |")
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes-2d", nargs="*", type=float, default=[1e4, 1e5, 1e6])
    ap.add_argument("--sizes-3d", nargs="*", type=float, default=[1e4, 1e5, 3e5])
    ap.add_argument("--kinds-2d", nargs="*", default=["tri", "quad"])
    ap.add_argument("--kinds-3d", nargs="*", default=["tet", "hex"])
    ap.add_argument("--cases", nargs="*", default=["smooth", "random"])
    ap.add_argument("--cycles", type=int, default=30, help="full cycles of the reference run")
    ap.add_argument("--cap", type=float, default=120.0, help="seconds per run (the reference gets 4x)")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "multilevel"))
    ap.add_argument("--traces", action="store_true", help="also write each row's per-record seconds to the JSON")
    args = ap.parse_args(argv)
    # compile on a small mesh first
    for kind in ("tri", "quad", "tet", "hex"):
        p, c = mesh(kind, 300 if kind in ("tri", "quad") else 200, "smooth")
        ls.Smoother(p, c).smooth(levels=30, cycle="full", max_iterations=2, tol=0)
    results = []
    plan = [(k, s) for s in args.sizes_2d for k in args.kinds_2d] + [(k, s) for s in args.sizes_3d for k in args.kinds_3d]
    info = {"machine": machine(), "threads": numba.get_num_threads(),
            "args": " ".join(sys.argv[1:] if argv is None else argv)}
    for kind, size in plan:
        for case in args.cases:
            r = run_case(kind, int(size), case, args.cycles, args.cap, traces=args.traces)
            results.append(r)
            print(json.dumps({k: v for k, v in r.items() if k != "rows"}), flush=True)
            for name, row in r["rows"].items():
                print("   ", name, json.dumps(row), flush=True)
            with open(args.out + ".json", "w") as fh:
                json.dump({"info": info, "results": results}, fh, indent=1)
            write_md(results, info, args.out + ".md")


if __name__ == "__main__":
    main()
