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
    out["target"] = (p, c, dict(target=v, theta=0.5))
    return out


def main():
    comm = MPI.COMM_WORLD
    rank = comm.Get_rank()
    path, names = sys.argv[1], sys.argv[2:]
    report = {}
    for name, (points, cells, opts) in cases().items():
        if names and name not in names:
            continue
        kw = dict(max_iterations=12, block_size=8, levels=1, **opts)
        geometry = kw.pop("geometry", ())
        target = kw.pop("target", "mean")
        sm = ls.Smoother(points if rank == 0 else None, cells if rank == 0 else None, comm=comm, geometry=geometry,
                         **kw)
        dist = sm.smooth(target=target)
        if rank == 0:
            ref = ls.Smoother(points, cells, geometry=geometry, **kw).smooth(target=target)
            rows = [[getattr(r, f) for f in FIELDS] for r in ref.history]
            report[name] = {
                "same_points": bool(np.array_equal(ref.points, dist.points)),
                "same_history": rows == [[getattr(r, f) for f in FIELDS] for r in dist.history],
                "records": len(rows), "reason": ref.reason, "dist_reason": dist.reason,
                "q_gain": ref.history[-1].q_min - ref.history[0].q_min,
                "untangle": ref.untangle_iterations,
            }
        else:
            assert dist.points is None and len(dist.history) > 1
    if rank == 0:
        Path(path).write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
