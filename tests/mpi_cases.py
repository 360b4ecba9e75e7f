"""The cases of tests/test_mpi.py, run under ``mpiexec -n N python tests/mpi_cases.py
OUT.json [case ...]``: each case smoothed by a distributed smoother on every process
and, on process 0, by a single-process one; process 0 writes, per case, whether the
two agree to the bit (points and every record but its wall time)."""

import json
import sys
from pathlib import Path

import numpy as np
from mpi4py import MPI

sys.path.insert(0, str(Path(__file__).resolve().parent))

import localsmooth as ls  # noqa: E402
from localsmooth import generate as g  # noqa: E402
from localsmooth.geometry import Circle  # noqa: E402
from meshes import perturbed  # noqa: E402

FIELDS = ("iteration", "q_min", "q0_min", "det_min", "n_inverted", "energy", "moved", "phase", "eps", "levels",
          "sweeps", "extrapolation")


def cases():
    out = {}
    p, c, _ = perturbed("tri", n=20, amplitude=0.2)
    out["tri"] = (p, c, {})
    out["quad"] = (*perturbed("quad", n=20, amplitude=0.2)[:2], {})
    out["mixed"] = (*perturbed("mixed", n=20, amplitude=0.2)[:2], dict(theta=0.3))
    out["slide"] = (p, c, dict(boundary="slide"))
    p2, q2, fixed2 = g.annulus(8, 40)
    out["circle"] = (g.perturb(p2, 0.02, fixed2, seed=2), {"quad": q2},
                     dict(boundary="slide", geometry=[Circle((0.0, 0.0), 2.0)]))
    for kind in ("tet", "hex", "hybrid"):
        q, cc = g.box_mesh(5, kind)
        out[kind] = (g.perturb_valid(q, cc, 0.25, seed=1), cc, {})
    q, cc = g.box_mesh(5, "hex")
    out["hex_slide"] = (g.perturb_valid(q, cc, 0.25, seed=3), cc, dict(boundary="slide"))
    pt, cells, fixed = perturbed("tri", n=20, amplitude=0.2)
    pt, _ = g.tangle(pt, ~fixed, 0.05, h=1 / 20, seed=3)
    out["tangled"] = (pt, cells, dict(max_untangle_iterations=30))
    v = np.linspace(0.5, 2.0, 2 * 20 * 20) / (2 * 20 * 20)
    out["target"] = (p, c, dict(target=v, theta=np.linspace(0.1, 0.9, 2 * 20 * 20)))
    # cells in the caller's order (not sorted along the curve) and METIS's parts: the monitor
    # chunks' owners come in no order of the processes
    pm, cm, _ = perturbed("mixed", n=20, amplitude=0.2, seed=4)
    out["unsorted"] = (pm, cm, dict(reorder=False, partition="metis" if _has_pymetis() else "blocks"))
    centre = np.concatenate([p[t].mean(axis=1) for t in c.values()])
    out["regions"] = (p, c, dict(regions=(centre[:, 0] > 0.5).astype(int), boundary="slide"))
    pt3, ct3, _ = perturbed("tri", n=3, amplitude=0.2)
    out["tiny"] = (pt3, ct3, {})  # fewer blocks than processes
    out["all_fixed"] = (p, c, dict(fixed=np.arange(len(p))))
    return out


def _has_pymetis():
    try:
        import pymetis  # noqa: F401
    except ImportError:
        return False
    return True


def api_checks(comm, report):
    """The Python API over a communicator: a callback on process 0 that stops the run,
    snapshots, a second run of the same smoother on new points, and an error on process
    0 that reaches every process."""
    rank = comm.Get_rank()
    p, c, fixed = perturbed("quad", n=16, amplitude=0.2)
    kw = dict(block_size=8, levels=1)
    dist = ls.Smoother(p if rank == 0 else None, c if rank == 0 else None, comm=comm, **kw)
    one = ls.Smoother(p, c, **kw) if rank == 0 else None
    # a callback that stops after the third iteration, and snapshots
    seen_d, seen_s = [], []
    def stop(rec):
        return rec.iteration < 3
    rd = dist.smooth(callback=stop if rank == 0 else None,
                     snapshot=(lambda k, x: seen_d.append(x.copy())) if rank == 0 else None)
    # a second run on other points
    p2 = g.perturb(p, 0.15 / 16, fixed, seed=9)
    rd2 = dist.smooth(p2 if rank == 0 else None, max_iterations=5)
    # an error on process 0 (folded input, untangle='never'): every process hears of it
    pt, _ = g.tangle(p, ~fixed, 0.05, h=1 / 16, seed=1)
    try:
        dist.smooth(pt if rank == 0 else None, untangle="never")
        error = None
    except Exception as exc:  # noqa: BLE001 - the test reports which
        error = type(exc).__name__
    errors = comm.gather(error, root=0)
    # process 0's callback raises: every process hears of it, none waits
    def broken(rec):
        raise RuntimeError("the callback failed")
    try:
        dist.smooth(callback=broken if rank == 0 else None)
        error = None
    except Exception as exc:  # noqa: BLE001
        error = type(exc).__name__
    callback_errors = comm.gather(error, root=0)
    if rank != 0:
        assert rd.points is None and rd.reason == "callback" and len(rd.history) == 4
        return
    rs = one.smooth(callback=stop, snapshot=lambda k, x: seen_s.append(x.copy()))
    rs2 = one.smooth(p2, max_iterations=5)
    report["api"] = {
        "callback": rd.reason == rs.reason == "callback" and len(rd.history) == len(rs.history) == 4,
        "same_points": bool(np.array_equal(rd.points, rs.points) and np.array_equal(rd2.points, rs2.points)),
        "same_history": [[getattr(r, f) for f in FIELDS] for r in rd2.history]
        == [[getattr(r, f) for f in FIELDS] for r in rs2.history],
        "snapshots": len(seen_d) == len(seen_s) == 3 and all(np.array_equal(a, b) for a, b in zip(seen_d, seen_s)),
        "errors": errors,
        "callback_errors": callback_errors,
    }


def main():
    comm = MPI.COMM_WORLD
    rank = comm.Get_rank()
    path, names = sys.argv[1], sys.argv[2:]
    report = {}
    for name, (points, cells, opts) in cases().items():
        if names and name not in names:
            continue
        kw = dict(max_iterations=12, block_size=8, levels=1, **opts)
        data = {k: kw.pop(k) for k in ("geometry", "regions", "fixed") if k in kw}
        partition = kw.pop("partition", "blocks")
        target = kw.pop("target", "mean")
        sm = ls.Smoother(points if rank == 0 else None, cells if rank == 0 else None, comm=comm, partition=partition,
                         **data, **kw)
        dist = sm.smooth(target=target)
        if rank == 0:
            ref = ls.Smoother(points, cells, **data, **kw).smooth(target=target)
            rows = [[getattr(r, f) for f in FIELDS] for r in ref.history]
            report[name] = {
                "same_points": bool(np.array_equal(ref.points, dist.points)),
                "same_history": rows == [[getattr(r, f) for f in FIELDS] for r in dist.history],
                "records": len(rows), "reason": ref.reason, "dist_reason": dist.reason,
                "q_gain": ref.history[-1].q_min - ref.history[0].q_min,
                "untangle": ref.untangle_iterations,
            }
        else:
            assert dist.points is None and len(dist.history) >= 1
    if not names or "api" in names:
        api_checks(comm, report)
    if rank == 0:
        Path(path).write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    try:
        main()
    except BaseException:  # one process failing must end them all (the test then fails at once, not by timeout)
        import traceback

        traceback.print_exc()
        MPI.COMM_WORLD.Abort(1)
