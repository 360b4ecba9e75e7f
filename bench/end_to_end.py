"""The command line end to end on large meshes: where a user's wall time goes.

For each case the CLI runs in a fresh process (``python -m localsmooth smooth IN OUT
--history H.csv -q``, default options unless the case says otherwise) on a VTU input
written as meshio writes it (zlib), with the numba kernels already in the cache
(``localsmooth compile --cells TYPE``, then a small mesh of the same cell type smoothed). Measured: the process's wall time; the
per-phase times of the summary line (``time: read ..., set-up ..., ...``) where the
checkout prints it; and the sum of the records' times in the history (the sweeps and
cycles with their monitor), against which the wall time outside them is stated.

Each checkout's modules are compiled to bytecode first (``python -m compileall``), as
``pip install`` leaves them: a checkout run with ``PYTHONDONTWRITEBYTECODE`` set would
compile its modules from source at every start.

Cases: triangles and quads of about ``--nodes-2d`` nodes, tetrahedra and hexahedra of
about ``--nodes-3d``, each with a random (uniform +-0.2 h per coordinate) and a smooth
(bulge) distortion of the structured mesh, boundary fixed; and the one-sweep run
(``--max-sweeps 1``) on the random triangles. ``--root`` runs another checkout (its own
kernel cache) for an old/new comparison in one session: ``--root A --root B`` runs
every case with A, then with B, back to back.

``--relax`` adds the quick relaxation of a mesh generator against Gmsh's Relocate2D
(needs gmsh). ``--writers`` adds the trade-off of the output formats: seconds and megabytes of
writing the smoothed random triangles with each writer and compression.

Results: ``bench/results/end_to_end.{md,json}`` (``--out``).

Usage: ``python bench/end_to_end.py [--cases tri-random-1 ...] [--root PATH ...] [--nodes-2d 1e6] [--nodes-3d 3e5]``
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)

#: case name -> (mesh kind, distortion, extra CLI arguments)
CASES = {
    "tri-random-1": ("tri", "random", ["--max-sweeps", "1"]),
    "tri-random": ("tri", "random", []),
    "tri-smooth": ("tri", "smooth", []),
    "quad-random": ("quad", "random", []),
    "quad-smooth": ("quad", "smooth", []),
    "tet-random": ("tet", "random", []),
    "tet-smooth": ("tet", "smooth", []),
    "hex-random": ("hex", "random", []),
    "hex-smooth": ("hex", "smooth", []),
}
MESHIO_TYPE = {"tri": "triangle", "quad": "quad", "tet": "tetra", "hex": "hexahedron"}
PHASES = ("read", "set-up", "report before", "smoothing", "multilevel set-up", "report after", "write")


def _input(kind, distortion, nodes, work):
    """The case's input VTU (written once per size into ``work``)."""
    import meshio

    path = os.path.join(work, f"{kind}-{distortion}-{int(nodes)}.vtu")
    if not os.path.exists(path):
        from multilevel import mesh

        p, cells = mesh(kind, nodes, distortion)
        cells = cells if isinstance(cells, dict) else {MESHIO_TYPE[kind]: cells}
        if p.shape[1] == 2:
            p = np.column_stack([p, np.zeros(len(p))])
        meshio.write(path, meshio.Mesh(p, list(cells.items())))
    return path


def _cli(root, args, cwd):
    env = dict(os.environ, PYTHONPATH=root)
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "localsmooth", "smooth", *args], cwd=cwd, env=env,
                       capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"localsmooth exited {r.returncode}: {r.stderr[-2000:]}")
    return wall, r.stdout


def _commit(root):
    try:
        return subprocess.run(["git", "describe", "--always", "--dirty", "--abbrev=7"], cwd=root,
                              capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def run_case(name, root, nodes_2d, nodes_3d, work):
    kind, distortion, extra = CASES[name]
    nodes = nodes_2d if kind in ("tri", "quad") else nodes_3d
    src = _input(kind, distortion, nodes, work)
    small = _input(kind, distortion, 2000, work)
    out = os.path.join(work, "out.vtu")
    hist = os.path.join(work, "history.csv")
    # every kernel the run may load into the cache first, the multilevel ones included: else the
    # CLI compiles the missing multilevel kernels in a second process during the timed run
    env = dict(os.environ, PYTHONPATH=root)
    subprocess.run([sys.executable, "-m", "localsmooth", "compile", "--cells", MESHIO_TYPE[kind], "-q"], cwd=work,
                   env=env, check=True, capture_output=True)
    _cli(root, [small, out, "-q", "--overwrite"] + extra, work)
    wall, stdout = _cli(root, [src, out, "--history", hist, "-q", "--overwrite"] + extra, work)
    with open(hist, newline="") as fh:
        rows = list(csv.DictReader(fh))
    records = sum(float(r["seconds"]) for r in rows[1:])
    phases = {}
    m = re.search(r"^time: (.*); total ([0-9.]+) s$", stdout, re.M)
    if m:
        for part in m.group(1).split(", "):
            label, value = part.rsplit(" ", 2)[0], float(part.rsplit(" ", 2)[1])
            phases[label] = value
    n_points = int(re.search(r": (\d+) points", stdout).group(1))
    return dict(case=name, kind=kind, distortion=distortion, args=" ".join(extra) or "defaults", nodes=n_points,
                commit=_commit(root), root=root, wall_s=wall, records_s=records, iterations=len(rows) - 1,
                q_min=float(rows[-1]["q_min"]), phases=phases, outside_s=wall - records,
                outside_share=(wall - records) / wall)


#: the writers of the trade-off table: (file suffix, compression)
WRITERS = (("vtu", "none"), ("vtu", "zlib"), ("vtu", "lzma"), ("vtk", "auto"), ("xdmf", "none"), ("xdmf", "zlib"))


def writer_rows(nodes, work, writers=WRITERS):
    """Seconds and megabytes of writing the smoothed random triangle mesh (one sweep, this
    checkout, in this process) with each writer, and of reading it back with meshio and with
    ``localsmooth.read`` (which reads uncompressed raw appended VTU files itself)."""
    import meshio

    sys.path.insert(0, ROOT)
    import localsmooth as ls

    res = ls.smooth(ls.read(_input("tri", "random", nodes, work)), max_iterations=1)
    rows = []
    for suffix, compression in writers:
        path = os.path.join(work, f"writer.{suffix}")
        t0 = time.perf_counter()
        ls.write(path, res.mesh, compression=compression)
        t1 = time.perf_counter()
        meshio.read(path)
        t2 = time.perf_counter()
        ls.read(path)
        t3 = time.perf_counter()
        size = sum(os.path.getsize(os.path.join(work, f)) for f in os.listdir(work) if f.startswith("writer."))
        for f in os.listdir(work):
            if f.startswith("writer."):
                os.remove(os.path.join(work, f))
        rows.append(dict(format=suffix, compression=compression, cells=int(sum(len(b.data) for b in res.mesh.cells)),
                         write_s=t1 - t0, read_s=t2 - t1, ls_read_s=t3 - t2, megabytes=size / 1e6))
        print(json.dumps(rows[-1]), flush=True)
    return rows


def relax_row(nodes):
    """The quick relaxation, side by side in this process: Gmsh's Relocate2D with its
    default single pass on bench/compare.py's random triangles (its ``optimize()`` call
    alone), then this checkout from ``Smoother(...)`` until a record's min ``Q_0``
    reaches Relocate2D's (both measured by localsmooth's evaluator, boundary held)."""
    sys.path.insert(0, ROOT)
    import localsmooth as ls
    from bench.compare import make_case
    from bench.peers import gmsh_opt

    p, cells, fixed, _ = make_case({"kind": "triangle", "nodes": nodes, "distortion": "random"})
    r = gmsh_opt.optimize(p, cells["triangle"], "triangle", "Relocate2D", niter=1)
    target = ls.quality(r.points, cells).q0_min
    warm = ls.Smoother(p, cells, fixed=fixed)  # kernels loaded before the clock starts
    warm.smooth(max_iterations=1)
    t0 = time.perf_counter()
    sm = ls.Smoother(p, cells, fixed=fixed)
    reached = []

    def stop(rec):
        if rec.q0_min >= target:
            reached.append(time.perf_counter() - t0)
            return False
        return True

    res = sm.smooth(callback=stop)
    row = dict(nodes=int(len(p)), relocate2d_s=r.seconds, relocate2d_q0_min=float(target),
               localsmooth_s=reached[0] if reached else None, localsmooth_iterations=res.iterations,
               localsmooth_q0_min=float(res.history[-1].q0_min), setup_s=sm.setup_seconds)
    print(json.dumps(row), flush=True)
    return row


def write_report(rows, info, path_md, path_json, command, writers=(), relax=None):
    with open(path_json, "w") as fh:
        json.dump(dict(machine=info, command=command, rows=rows, writers=list(writers), relax=relax), fh, indent=1)
    lines = ["# The command line end to end (bench/end_to_end.py)", "",
             f"Machine: {info['cpu']}, {info['cores']} cores; numba {info['numba']}, meshio {info['meshio']}; "
             f"measured {info['date']}; `{command}`.", "",
             "Wall: the CLI process from start to exit (Python and numba start-up, kernels loaded from the "
             "cache). Sweeps: the sum of the history's record times (sweeps, cycles and their monitor). "
             "Outside: wall minus sweeps. The phase columns are the summary line's, where the checkout "
             "prints one (`-`: it does not).", "",
             "| case | commit | nodes | iterations | final Q_min | wall s | sweeps s | outside | "
             + " | ".join(PHASES) + " |",
             "|---|---|---:|---:|---:|---:|---:|---:|" + "---:|" * len(PHASES)]
    for r in rows:
        ph = [f"{r['phases'][p]:.2f}" if p in r["phases"] else "-" for p in PHASES]
        lines.append(f"| {r['case']} | {r['commit']} | {r['nodes']} | {r['iterations']} | {r['q_min']:.4f} | "
                     f"{r['wall_s']:.2f} | {r['records_s']:.2f} | {100 * r['outside_share']:.0f} % | "
                     + " | ".join(ph) + " |")
    if writers:
        lines += ["", f"Writing the smoothed random triangle mesh ({writers[0]['cells']} cells, this checkout, "
                  "`localsmooth.write`; read back with `meshio.read` and `localsmooth.read`):", "",
                  "| format | compression | write s | size MB | meshio.read s | localsmooth.read s |",
                  "|---|---|---:|---:|---:|---:|"]
        lines += [f"| {w['format']} | {w['compression']} | {w['write_s']:.2f} | {w['megabytes']:.0f} | "
                  f"{w['read_s']:.2f} | {w['ls_read_s']:.2f} |" for w in writers]
    if relax:
        t = relax["localsmooth_s"]
        lines += ["", f"The quick relaxation ({relax['nodes']} random triangles of bench/compare.py, this checkout, "
                  "one process, localsmooth with 2 threads): Gmsh's Relocate2D, one pass (its default), "
                  f"{relax['relocate2d_s']:.2f} s to min Q_0 {relax['relocate2d_q0_min']:.4f}; localsmooth from "
                  f"`Smoother(...)` to the first record at or above it: "
                  + (f"{t:.2f} s ({relax['localsmooth_iterations']} iteration(s), set-up {relax['setup_s']:.2f} s), "
                     f"{t / relax['relocate2d_s']:.2f} times Relocate2D's time." if t is not None else "not reached.")]
    with open(path_md, "w") as fh:
        fh.write("\n".join(lines) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", nargs="*", default=list(CASES), choices=list(CASES))
    ap.add_argument("--root", action="append", help="checkout to run (repeatable; default this one)")
    ap.add_argument("--nodes-2d", type=float, default=1e6)
    ap.add_argument("--nodes-3d", type=float, default=3e5)
    ap.add_argument("--work", default=None, help="folder for the input meshes (kept between runs)")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "end_to_end"))
    ap.add_argument("--writers", action="store_true", help="also time every writer and compression")
    ap.add_argument("--relax", action="store_true", help="also the quick relaxation against Gmsh's Relocate2D")
    args = ap.parse_args(argv)
    roots = [os.path.abspath(r) for r in (args.root or [ROOT])]
    work = args.work or os.path.join(tempfile.gettempdir(), "localsmooth-end-to-end")
    os.makedirs(work, exist_ok=True)
    from sweep_rate import machine

    import meshio

    info = dict(machine(), meshio=meshio.__version__)
    for root in roots:  # as pip installs a package: its modules' bytecode compiled, not compiled at each start
        env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
        subprocess.run([sys.executable, "-m", "compileall", "-q", os.path.join(root, "localsmooth")], env=env,
                       check=True)
    rows = []
    for name in args.cases:
        for root in roots:  # old and new back to back, case by case
            row = run_case(name, root, args.nodes_2d, args.nodes_3d, work)
            print(json.dumps(row), flush=True)
            rows.append(row)
    writers = writer_rows(args.nodes_2d, work) if args.writers else []
    relax = relax_row(args.nodes_2d) if args.relax else None
    command = "python bench/end_to_end.py " + " ".join(sys.argv[1:] if argv is None else argv)
    write_report(rows, info, args.out + ".md", args.out + ".json", command.strip(), writers, relax)


if __name__ == "__main__":
    main()
