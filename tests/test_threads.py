"""Results do not depend on the number of threads: 1, 2, 3 and 4 threads give the same
bits, for single-level sweeps, multilevel cycles (whose partial sums and wide updates
are chunked), sliding boundaries and untangling, and so do the serial variants of the
sweep and the scan that small meshes take. Runs in a fresh process with
``NUMBA_NUM_THREADS=4``, whatever the machine's core count."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np
    import localsmooth as ls
    from localsmooth import _jit
    from localsmooth import generate as g
    from localsmooth.solve import iteration

    _jit.PARALLEL_MIN_CELLS = 0  # these small meshes too take the parallel kernels

    gains = []  # every coarse sweep's decrease of I_h, a sum over chunks, and its chunk count
    _coarse_sweep = iteration.coarse_sweep

    def recording(*args):
        g_, n_ = _coarse_sweep(*args)
        gains.append((g_, args[7].shape[0]))  # args[7]: the per-chunk work rows
        return g_, n_

    iteration.coarse_sweep = recording

    def bulge(n):
        p, t = g.rectangle_triangles(n, n)
        s = np.sin(np.pi * p[:, 0]) * np.sin(np.pi * p[:, 1])
        p = p.copy()
        p[:, 0] += 0.15 * s * (0.5 - p[:, 0])
        p[:, 1] += 0.15 * s * (0.5 - p[:, 1])
        return p, t

    cases = {}
    p, t = bulge(48)
    cases["tri_cycles"] = (p, {"triangle": t}, dict(levels=30, cycle="full", max_iterations=3, tol=0))
    cases["tri_sweeps"] = (p, {"triangle": t}, dict(levels=1, max_iterations=4, tol=0, block_size=4))
    q, c = g.box_mesh(8, "hex")
    q = g.perturb_valid(q, c, 0.2, seed=4)
    cases["hex_cycles"] = (q, c, dict(levels=30, cycle="full", max_iterations=2, tol=0))
    cases["tri_slide"] = (g.perturb(p, 0.2 / 48, seed=5), {"triangle": t}, dict(boundary="slide", max_iterations=4, tol=0))
    free = ~g.boundary_mask_rectangle(p)
    pt, _ = g.tangle(p, free, fraction=0.03, h=1 / 48, seed=6)
    cases["tri_tangled"] = (pt, {"triangle": t}, dict(max_untangle_iterations=6, max_iterations=2, tol=0))
    out = {}
    for name, (pts, cells, opts) in cases.items():
        sm = ls.Smoother(pts, cells, **{k: v for k, v in opts.items() if k in ("boundary", "block_size")})
        run = {k: v for k, v in opts.items() if k not in ("boundary", "block_size")}
        res, seen = [], []
        for k in (1, 2, 3, 4):
            gains.clear()
            res.append(sm.smooth(threads=k, **run))
            seen.append(list(gains))
        _jit.PARALLEL_MIN_CELLS = 2**62  # and the serial variants of the sweep and the scan
        serial = sm.smooth(**run)
        _jit.PARALLEL_MIN_CELLS = 0
        out[name] = {
            "same_serial": np.array_equal(serial.points, res[0].points)
            and [h.energy for h in serial.history] == [h.energy for h in res[0].history],
            "same_points": all(np.array_equal(r.points, res[0].points) for r in res),
            "same_history": all([(h.energy, h.q_min, h.moved, h.levels) for h in r.history]
                                == [(h.energy, h.q_min, h.moved, h.levels) for h in res[0].history] for r in res),
            "same_gains": all(s == seen[0] for s in seen),
            "levels": max(h.levels for h in res[0].history),
            "moved": int(np.abs(res[0].points - pts).max() > 0),
        }
    print(json.dumps(out))
""")


def test_results_do_not_depend_on_the_thread_count():
    env = dict(os.environ, NUMBA_NUM_THREADS="4")
    root = Path(__file__).resolve().parents[1]
    proc = subprocess.run([sys.executable, "-c", SCRIPT], env=env, cwd=root, capture_output=True, text=True,
                          timeout=1800)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    for name, r in out.items():
        assert r["moved"], name
        assert r["same_points"], name
        assert r["same_history"], name
        assert r["same_gains"], name
        assert r["same_serial"], name
    assert out["tri_cycles"]["levels"] > 1 and out["hex_cycles"]["levels"] > 1
    assert out["tri_sweeps"]["levels"] == 1
