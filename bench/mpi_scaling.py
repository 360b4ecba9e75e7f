"""Distributed runs: strong and weak scaling on this machine, the ghost exchanges per
sweep, and a model of a 10^8-cell mesh on 64 processes.

Each run is ``mpiexec -n P python bench/mpi_scaling.py --worker ...`` with
``NUMBA_NUM_THREADS=1`` (the processes are the only parallelism; on a machine with fewer
cores than P they share the cores, which the table says). A run times a fixed number of
single-level sweeps with their monitor (``tol=0``), takes the set-up time of process 0
(the single process's set-up, the partition and the hand-out), counts the bytes and
messages every process sends per sweep in its ghost exchanges, and checks that its
points have the bits of the one-process run.

* strong scaling: one mesh (``--strong`` nodes), P = 1, 2, 4 (``--parts``), each row
  the fastest of ``--repeats`` runs interleaved with the others';
* weak scaling: ``--weak`` nodes per process, P = 1, 2, 4;
* the model: partitions of a tetrahedral mesh (``--model-nodes``) are built in one
  process for ``--model-parts`` parts, and the ghosts sent per sweep per part are
  scaled to parts of ``10^8 / 64`` cells by the surface-to-volume law (ghosts grow as
  cells per part to the power 2/3 in 3D); the exchange time per sweep follows from an
  assumed network (``--bandwidth`` bytes/s per process, ``--latency`` s per message)
  and is set against the sweep time of that many cells at the measured rate.

Results: ``bench/results/mpi_scaling.{md,json}`` (``--out``).

Usage: ``python bench/mpi_scaling.py [--strong 250000] [--weak 100000] [--sweeps 10] [--parts 1 2 4]``
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
sys.path.insert(0, ROOT)


def mesh(kind: str, n_nodes: int, seed: int = 1):
    from localsmooth import generate as g

    if kind == "tri":
        n = max(2, int(round(np.sqrt(n_nodes))) - 1)
        p, t = g.rectangle_triangles(n, n)
        return g.perturb(p, 0.3 / n, g.boundary_mask_rectangle(p), seed=seed), {"triangle": t}
    n = max(2, int(round(np.cbrt(n_nodes))) - 1)
    p, c = g.box_mesh(n, kind)
    return g.perturb_valid(p, c, 0.25, seed=seed), c


def worker(args) -> None:
    from mpi4py import MPI

    import localsmooth as ls
    from localsmooth.distributed import exchange_volume

    comm = MPI.COMM_WORLD
    rank = comm.Get_rank()
    points, cells = mesh(args.kind, args.nodes) if rank == 0 else (None, None)
    comm.Barrier()
    t0 = time.perf_counter()
    sm = ls.Smoother(points, cells, comm=comm, levels=1)
    comm.Barrier()
    setup = time.perf_counter() - t0
    sm.smooth(max_iterations=1, tol=0)  # kernels loaded, buffers made
    comm.Barrier()
    res = sm.smooth(max_iterations=args.sweeps, tol=0)
    comm.Barrier()
    sent, messages = exchange_volume(sm)
    piece = sm._piece
    stats = comm.gather(dict(bytes=sent, messages=messages, owned=int(piece.owned.size), nodes=int(piece.nodes.size),
                             cells=int(piece.cells.size)), root=0)
    if rank == 0:
        per_sweep = [r.seconds for r in res.history[1:]]
        out = dict(kind=args.kind, parts=comm.Get_size(), nodes=int(points.shape[0]),
                   cells=int(sum(len(c) for c in cells.values())), setup_s=setup, sweep_s=float(np.median(per_sweep)),
                   bytes_per_sweep=int(sum(s["bytes"] for s in stats)),
                   messages_per_sweep=int(sum(s["messages"] for s in stats)),
                   ghost_share=float(sum(s["nodes"] for s in stats) / points.shape[0] - 1.0),
                   cell_copies=float(sum(s["cells"] for s in stats) / sum(len(c) for c in cells.values()) - 1.0),
                   points_hash=hashlib.sha256(np.ascontiguousarray(res.points).tobytes()).hexdigest()[:16],
                   q_min=res.history[-1].q_min)
        with open(args.worker_out, "w") as fh:
            json.dump(out, fh)


def launch(kind, nodes, parts, sweeps) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "out.json")
        env = dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1")
        cmd = ["mpiexec", "-n", str(parts), sys.executable, os.path.abspath(__file__), "--worker", "--kind", kind,
               "--nodes", str(nodes), "--sweeps", str(sweeps), "--worker-out", path]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, env=env, cwd=ROOT)
        wall = time.perf_counter() - t0
        with open(path) as fh:
            out = json.load(fh)
    out["wall_s"] = wall
    return out


def model(args) -> dict:
    """Ghosts per part measured on a partition, scaled to 10^8 cells on 64 parts."""
    import localsmooth as ls
    from localsmooth.metric.evaluate import chunk_bounds, monitor_chunks
    from localsmooth.topology.partition import partition

    points, cells = mesh("tet", args.model_nodes)
    sm = ls.Smoother(points, cells, levels=1)
    t = sm.topology
    n_cells = t.conn.shape[0]
    _, pieces = partition(t, sm.colour_ptr, sm.block_ptr, sm.colour_nodes, sm.model.n_points, args.model_parts,
                          chunk_bounds(n_cells, monitor_chunks(n_cells)))
    sent = np.array([sum(ids.size for per in p.send for _, ids in per) for p in pieces])
    msgs = np.array([sum(len(per) for per in p.send) for p in pieces])
    cells_per_part = n_cells / args.model_parts
    target_cells = args.model_cells / args.target_parts
    scale = (target_cells / cells_per_part) ** (2.0 / 3.0)
    ghosts = float(np.median(sent)) * scale
    bytes_per_sweep = ghosts * 3 * 8
    messages = float(np.median(msgs))
    # the sweep rate of this machine on the same mesh, one thread
    x = sm._points(None)
    res = sm.smooth(max_iterations=3, tol=0, threads=1)
    per_cell = float(np.median([r.seconds for r in res.history[1:]])) / n_cells
    sweep_s = per_cell * target_cells
    comm_s = bytes_per_sweep / args.bandwidth + messages * args.latency
    del x
    return dict(model_nodes=int(points.shape[0]), model_cells=int(n_cells), model_parts=args.model_parts,
                sent_nodes_median=float(np.median(sent)), sent_nodes_max=int(sent.max()), messages_median=messages,
                target_cells=args.model_cells, target_parts=args.target_parts, ghosts_scaled=ghosts,
                bytes_per_sweep=bytes_per_sweep, seconds_per_cell=per_cell, sweep_s=sweep_s, exchange_s=comm_s,
                bandwidth=args.bandwidth, latency=args.latency)


def write(results, path_md, path_json, info) -> None:
    with open(path_json, "w") as fh:
        json.dump(dict(machine=info, **results), fh, indent=1)
    lines = ["# Distributed runs: scaling and exchanges", "",
             f"Machine: {info['cpu']}, {info['cores']} cores, Python {info['python']}, numba {info['numba']}; "
             f"{info['date']}, commit {info['commit']}. Made by `python bench/mpi_scaling.py`. Every process runs "
             f"one numba thread; with more processes than the machine's {info['cores']} cores they share the cores "
             "(oversubscribed), so the times of those rows are not scaling but its cost on this machine. Each row is the "
             f"fastest of {results['strong'][0]['runs']} runs, interleaved with the other rows' (the sweep time is the "
             "median of the run's sweeps; the set-up time the fastest of the runs').", ""]
    for name in ("strong", "weak"):
        rows = results[name]
        lines += [f"## {name.capitalize()} scaling ({rows[0]['kind']})", "",
                  "| processes | nodes | cells | set-up s | sweep + monitor s | speed-up | ghost nodes | cell copies "
                  "| bytes/sweep | messages/sweep | wall s | points as 1 process |",
                  "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
        base = rows[0]
        for r in rows:
            same = "same bits" if r["points_hash"] == base["points_hash"] else ("-" if name == "weak" else "DIFFER")
            lines.append(f"| {r['parts']}{' (oversubscribed)' if r['parts'] > info['cores'] else ''} | {r['nodes']} "
                         f"| {r['cells']} | {r['setup_s']:.2f} | {r['sweep_s']:.3f} | {base['sweep_s'] / r['sweep_s']:.2f} "
                         f"| {100 * r['ghost_share']:.1f} % | {100 * r['cell_copies']:.1f} % | {r['bytes_per_sweep']} "
                         f"| {r['messages_per_sweep']} | {r['wall_s']:.1f} | {same} |")
        lines.append("")
    m = results["model"]
    lines += ["## A model: 10^8 cells on 64 processes", "",
              f"Partitions of a {m['model_cells']}-cell tetrahedral mesh into {m['model_parts']} parts send, per part and "
              f"sweep, {m['sent_nodes_median']:.0f} nodes (median; max {m['sent_nodes_max']}) in "
              f"{m['messages_median']:.0f} messages. Scaled to {m['target_cells'] / m['target_parts']:.3g} cells per part "
              f"({m['target_cells']:.0e} cells on {m['target_parts']}) by the surface law (power 2/3): "
              f"{m['ghosts_scaled']:.3g} nodes, {m['bytes_per_sweep'] / 1e6:.2f} MB per sweep and part. With "
              f"{m['bandwidth'] / 1e9:.0f} GB/s per process and {m['latency'] * 1e6:.0f} us per message (assumed, a "
              f"common cluster network), the exchanges take {m['exchange_s'] * 1e3:.2f} ms per sweep against "
              f"{m['sweep_s']:.2f} s of sweeping at this machine's one-thread rate ({m['seconds_per_cell'] * 1e9:.0f} ns "
              f"per cell and sweep): {100 * m['exchange_s'] / m['sweep_s']:.2f} % of it, before the overlap with the "
              "inner blocks. The monitor adds three small collectives per sweep.", ""]
    with open(path_md, "w") as fh:
        fh.write("\n".join(lines))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--worker-out", help=argparse.SUPPRESS)
    ap.add_argument("--kind", default="tri")
    ap.add_argument("--nodes", type=int, default=0)
    ap.add_argument("--strong", type=int, default=250_000)
    ap.add_argument("--weak", type=int, default=100_000)
    ap.add_argument("--sweeps", type=int, default=10)
    ap.add_argument("--parts", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--repeats", type=int, default=3, help="runs of each row, interleaved; the fastest is kept")
    ap.add_argument("--model-nodes", type=int, default=300_000)
    ap.add_argument("--model-parts", type=int, default=64)
    ap.add_argument("--model-cells", type=float, default=1e8)
    ap.add_argument("--target-parts", type=int, default=64)
    ap.add_argument("--bandwidth", type=float, default=10e9)
    ap.add_argument("--latency", type=float, default=2e-6)
    ap.add_argument("--out", default=os.path.join(HERE, "results", "mpi_scaling"))
    args = ap.parse_args()
    if args.worker:
        worker(args)
        return
    from sweep_rate import machine

    info = machine()
    results = {"strong": [], "weak": []}
    runs = {}
    for rep in range(args.repeats):  # interleaved: a drift of the machine's speed reaches every row alike
        for name, size in (("strong", lambda p: args.strong), ("weak", lambda p: args.weak * p)):
            for p in args.parts:
                r = launch(args.kind, size(p), p, args.sweeps)
                print(name, rep, r, flush=True)
                runs.setdefault((name, p), []).append(r)
    for (name, p), rs in runs.items():  # the fastest run of each row (its sweep time and set-up)
        best = min(rs, key=lambda r: r["sweep_s"])
        best = dict(best, setup_s=min(r["setup_s"] for r in rs), runs=len(rs),
                    sweep_s_all=[round(r["sweep_s"], 4) for r in rs])
        assert len({r["points_hash"] for r in rs}) == 1
        results[name].append(best)
    results["model"] = model(args)
    print("model", results["model"], flush=True)
    write(results, args.out + ".md", args.out + ".json", info)


if __name__ == "__main__":
    main()
