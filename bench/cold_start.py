"""First use: wall time from ``import localsmooth`` to the first written mesh.

Each case runs the CLI (``localsmooth smooth IN OUT`` with default options, or
``localsmooth demo``) in a fresh Python process, first with an empty ``NUMBA_CACHE_DIR``
(everything the case needs is compiled), then again with the cache that run left
(everything is loaded). Cases: the demo; triangle-only, quad-only, tetrahedral and
hexahedral meshes; a 2D mesh with ``--boundary slide``; a tangled 2D mesh; a
10^5-node 2D mesh with a smooth bulge, where the multilevel default runs cycles.

``--root DIR`` runs the cases with the package of another checkout (its
``localsmooth`` on ``PYTHONPATH``), to compare two versions back to back on one machine;
``--label`` names the run in the result. Results: ``bench/results/cold_start.{md,json}``.

Usage: ``python bench/cold_start.py [--cases demo tri ...] [--root DIR --label old]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

import meshio  # noqa: E402
import numpy as np  # noqa: E402

from multilevel import bulge  # noqa: E402
from sweep_rate import commit, machine  # noqa: E402

from localsmooth import generate as g  # noqa: E402
from localsmooth import io  # noqa: E402

CASES = ("demo", "tri", "quad", "tet", "hex", "slide", "tangled", "multilevel")

# the child: time from before ``import localsmooth`` to the end of the CLI command
CHILD = """
import sys, time
t0 = time.perf_counter()
import localsmooth.cli
code = localsmooth.cli.main(sys.argv[1:])
print("SECONDS", time.perf_counter() - t0, code)
"""


def inputs(case: str, folder: str):
    """The CLI arguments of ``case`` (writing its input mesh to ``folder``)."""
    out = os.path.join(folder, "out.vtu")
    if case == "demo":
        return ["demo", "--out-dir", os.path.join(folder, "demo"), "-q"]
    extra = []
    if case in ("tri", "slide", "tangled"):
        p, c = g.rectangle_triangles(40, 40)
        fixed = g.boundary_mask_rectangle(p)
        p = g.perturb(p, 0.2 / 40, fixed, seed=1)
        cells = {"triangle": c}
        if case == "slide":
            extra = ["--boundary", "slide"]
        if case == "tangled":
            p, _ = g.tangle(p, ~fixed, fraction=0.02, h=1.0 / 40, seed=3)
    elif case == "quad":
        p, c = g.rectangle_quads(40, 40)
        p = g.perturb(p, 0.2 / 40, g.boundary_mask_rectangle(p), seed=1)
        cells = {"quad": c}
    elif case in ("tet", "hex"):
        p, cells = g.box_mesh(10, case)
        on_box = np.any((p == 0.0) | (p == 1.0), axis=1)
        p = g.perturb_valid(p, cells, 0.2, fixed=on_box, seed=1, h=0.1)
    elif case == "multilevel":
        p, c = g.rectangle_triangles(315, 315)  # 10^5 nodes
        p, cells = bulge(p), {"triangle": c}
    else:
        raise ValueError(case)
    src = os.path.join(folder, "in.vtu")
    if p.shape[1] == 2:  # VTU holds 3D points
        p = np.column_stack([p, np.zeros(len(p))])
    io.write(src, meshio.Mesh(p, list(cells.items())))
    return ["smooth", src, out, "-q"] + extra


def run(args, cache: str, root: str) -> tuple[float, int]:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache, PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-c", CHILD] + args, env=env, capture_output=True, text=True, cwd=root)
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("SECONDS")]
    if r.returncode != 0 or not line:
        raise RuntimeError(f"{args}: exit {r.returncode}\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}")
    _, seconds, code = line[-1].split()
    return float(seconds), int(code)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    ap.add_argument("--root", default=ROOT, help="checkout whose localsmooth package runs the cases")
    ap.add_argument("--label", default="this checkout")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "cold_start"))
    ap.add_argument("--merge", action="store_true", help="keep the rows of an existing result that this run does not remeasure")
    a = ap.parse_args()
    root = os.path.abspath(a.root)
    rows = []
    for case in a.cases:
        with tempfile.TemporaryDirectory() as folder:
            args = inputs(case, folder)
            cache = os.path.join(folder, "numba-cache")
            cold, code = run(args, cache, root)
            warm, _ = run(args, cache, root)
        rows.append({"case": case, "cold_s": round(cold, 2), "warm_s": round(warm, 2), "exit": code,
                     "label": a.label, "commit": commit(root)})
        print(f"{a.label:14s} {case:10s} empty cache {cold:7.1f} s   warm cache {warm:6.2f} s   exit {code}", flush=True)
    old = []
    if a.merge and os.path.exists(a.out + ".json"):
        with open(a.out + ".json") as fh:
            old = [r for r in json.load(fh)["rows"] if (r["label"], r["case"]) not in {(a.label, c) for c in a.cases}]
    rows = old + rows
    result = {"machine": machine(), "rows": rows, "date": time.strftime("%Y-%m-%d %H:%M")}
    with open(a.out + ".json", "w") as fh:
        json.dump(result, fh, indent=1)
    m = result["machine"]
    lines = ["# First use: import to the first written mesh", "",
             f"Machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, numba {m['numba']}; "
             f"{result['date']}. Each case in a fresh process: first with an empty numba cache, then with "
             "the cache that run left. Made by `python bench/cold_start.py`.", "",
             "| run | commit | case | empty cache (s) | warm cache (s) | exit |", "|---|---|---|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['label']} | {r['commit']} | {r['case']} | {r['cold_s']:.1f} | {r['warm_s']:.2f} | {r['exit']} |")
    with open(a.out + ".md", "w") as fh:
        fh.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
