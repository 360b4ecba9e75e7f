"""Smoothed points of a fixed set of cases through the public API, to compare two versions
of the code (a restructuring must not change results).

    python bench/equivalence.py dump OUT.npz          # with the code to check
    python bench/equivalence.py compare A.npz B.npz   # per case: bitwise equal, largest difference

The cases: triangles, quads (theta 0 with initial targets too), multilevel cycles on a
smooth bulge (full and adaptive), tetrahedra, hexahedra (both rules, and multilevel),
wedges, pyramids, a hybrid mesh, sliding boundaries in 2D and 3D, and a tangled mesh;
one thread. Options use the names of the code being run (``max_sweeps`` became
``max_iterations``).
"""

from __future__ import annotations

import sys
import warnings

import numpy as np


def _cases():
    import localsmooth as ls
    from localsmooth import generate as g

    new = hasattr(ls, "Options")
    def kw(d):
        d = dict(d)
        if new:
            for a, b in (("max_sweeps", "max_iterations"), ("max_untangle_sweeps", "max_untangle_iterations")):
                if a in d:
                    d[b] = d.pop(a)
        return d

    def tri(n, seed=0, amp=0.3):
        p, t = g.rectangle_triangles(n, n)
        b = g.boundary_mask_rectangle(p)
        return g.perturb(p, amp / n, fixed=b, seed=seed), {"triangle": t}

    def quad(n, seed=1, amp=0.3):
        p, q = g.rectangle_quads(n, n)
        b = g.boundary_mask_rectangle(p)
        return g.perturb(p, amp / n, fixed=b, seed=seed), {"quad": q}

    def box(n, kind, amp=0.15, seed=2):
        p, c = g.box_mesh(n, kind)
        return g.perturb_valid(p, c, amp, seed=seed), c

    def bulge(n):
        p, t = g.rectangle_triangles(n, n)
        x, y = p[:, 0], p[:, 1]
        s = np.sin(np.pi * x) * np.sin(np.pi * y)
        p = p.copy()
        p[:, 0] += 0.15 * s * (0.5 - x)
        p[:, 1] += 0.15 * s * (0.5 - y)
        return p, {"triangle": t}

    cases = {}
    cases["tri"] = (tri(40), {})
    cases["quad"] = (quad(40), {})
    cases["tri_ml_full"] = (bulge(80), dict(cycle="full", max_sweeps=6, tol=0))
    cases["tri_ml_auto"] = (bulge(80), dict(max_sweeps=60))
    cases["quad_theta0_init"] = (quad(30), dict(theta=0.0, target="initial"))
    cases["tet"] = (box(7, "tet"), {})
    cases["hex"] = (box(7, "hex"), {})
    cases["hex_bound"] = (box(5, "hex"), dict(hex_rule="bound", max_sweeps=10))
    cases["wedge"] = (box(6, "wedge"), {})
    cases["pyramid"] = (box(5, "pyramid"), {})
    cases["hybrid"] = (box(6, "hybrid"), {})
    cases["hex_ml"] = (box(12, "hex"), dict(cycle="full", max_sweeps=4, tol=0))
    cases["tri_slide"] = (tri(30, amp=0.3), dict(boundary="slide"))
    cases["tet_slide"] = (box(6, "tet"), dict(boundary="slide", max_sweeps=15))
    p, c = tri(30)
    free = ~g.boundary_mask_rectangle(p)
    pt, _ = g.tangle(p, free, fraction=0.05, h=1 / 30, seed=3)
    cases["tri_tangled"] = ((pt, c), {})
    return ls, cases, kw


def dump(path: str) -> None:
    ls, cases, kw = _cases()
    out = {}
    for name, ((p, c), opts) in cases.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = ls.smooth(p, c, threads=1, **kw(opts))
        out[name] = res.points
        out[name + "_e"] = np.array([r.energy for r in res.history])
        print(f"{name:16s} {res.reason:14s} records {len(res.history) - 1:3d}  Q_min {res.after.q_theta_min:.12f}",
              flush=True)
    np.savez(path, **out)


def compare(a: str, b: str) -> None:
    x, y = np.load(a), np.load(b)
    print("| case | points bitwise equal | largest difference | records |")
    print("|---|---|---|---|")
    for k in x.files:
        if k.endswith("_e"):
            continue
        same = x[k].shape == y[k].shape and np.array_equal(x[k], y[k])
        diff = float(np.abs(x[k] - y[k]).max()) if x[k].shape == y[k].shape else float("nan")
        print(f"| {k} | {same} | {diff:.2e} | {len(x[k + '_e']) - 1} / {len(y[k + '_e']) - 1} |")


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "dump":
        dump(sys.argv[2])
    elif len(sys.argv) == 4 and sys.argv[1] == "compare":
        compare(sys.argv[2], sys.argv[3])
    else:
        sys.exit(__doc__)
