"""First use: a run compiles only the kernels its mesh needs, the numba cache works
when the package directory cannot be written, and ``localsmooth compile`` compiles
ahead of time what it is asked for."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import localsmooth as ls
from localsmooth import warmup
from localsmooth.cells import F_HEX, F_MIXED_2D, F_MIXED_3D, F_QUAD, F_TETRA, F_TRIANGLE
from localsmooth.cli import EXIT_OK, EXIT_USAGE, main

PKG = Path(ls.__file__).resolve().parent

# the child: smooth a small mesh of one family, print how many functions numba compiled
CHILD = """
import sys
from numba.core import event
n = [0]
class L(event.Listener):
    def on_start(self, ev): n[0] += 1
    def on_end(self, ev): pass
event.register("numba:compile", L())
import numpy as np
import localsmooth as ls
from localsmooth import generate as g
if sys.argv[1] == "tri":
    p, c = g.rectangle_triangles(6, 6)
    cells = {"triangle": c}
else:
    p, cells = g.box_mesh(3, "tet")
fixed = np.any((p == 0.0) | (p == 1.0), axis=1)
p = g.perturb(p, 0.02, fixed, seed=1)
r = ls.smooth(p, cells, max_iterations=3)
assert r.after.n_inverted_points == 0 and r.iterations > 0
import hashlib
print(hashlib.sha256(r.points.tobytes()).hexdigest())
print(ls.__file__)
print("COMPILED", n[0])
"""


def _entries(cache: Path) -> list:
    """The names of the kernels in a numba cache (``module.function`` of each index)."""
    return sorted(p.name.split("-")[0] for p in cache.rglob("*.nbi"))


def test_runs_compile_only_their_family_and_the_cache_works_without_a_writable_package(tmp_path):
    """A copy of the package whose ``__pycache__`` folders cannot be made (files stand in
    their place), run with no ``NUMBA_CACHE_DIR``: numba falls back to the user cache
    directory (``$XDG_CACHE_HOME/numba``), so a second run compiles nothing. Smoothing
    a triangle mesh leaves no kernel of 3D, quadrilaterals, hexahedra, sliding or the
    multilevel cycle there; a tetrahedral mesh then adds 3D kernels
    but none of hexahedra. Runs with kernels compiled in the process and with the
    same kernels from the cache give the same points."""
    site = tmp_path / "site"
    shutil.copytree(PKG, site / "localsmooth", ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    for folder in [site / "localsmooth", *(p for p in (site / "localsmooth").rglob("*") if p.is_dir())]:
        (folder / "__pycache__").write_text("not a folder: nothing can be cached here\n")
    home = tmp_path / "home"
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(PYTHONPATH=str(site), XDG_CACHE_HOME=str(home), HOME=str(home))

    def run(case):
        r = subprocess.run([sys.executable, "-c", CHILD, case], env=env, capture_output=True, text=True, check=False,
                           cwd=tmp_path)  # not the checkout: its package would come first
        assert r.returncode == 0, r.stderr[-3000:]
        lines = r.stdout.splitlines()
        assert lines[-2] == str(site / "localsmooth" / "__init__.py")  # the copy ran
        return int(lines[-1].split()[1]), lines[-3]

    compiled, tri_points = run("tri")
    assert compiled > 0
    cache = home / "numba"
    names = _entries(cache)
    # the fallback cache holds the kernels, the small mesh's serial variants
    assert any(n.endswith("sweep.sweep_triangle_serial") for n in names), names
    assert any(n.endswith("scan_cells_triangle_serial") for n in names), names
    assert not [n for n in names if n.endswith("sweep.sweep_triangle")], names  # not the parallel one
    for word in ("3d", "tetra", "hex", "quad", "mixed", "slide", "coarse", "hierarchy", "multilevel"):
        assert not [n for n in names if word in n.lower()], (word, names)
    assert run("tri") == (0, tri_points)  # everything loaded from the cache, and the same bits
    compiled, tet_points = run("tet")
    assert compiled > 0
    names = _entries(cache)
    assert any(n.endswith("sweep.sweep_tetra_serial") for n in names)
    assert any(n.endswith("scan_cells_tetra_serial") for n in names)
    assert not [n for n in names if "hex" in n.lower()], names
    # kernels compiled in the process and the same kernels loaded from the cache give the
    # same bits (a sum compiled with reassociation and called, not inlined, did not)
    assert run("tet") == (0, tet_points)


def test_families_for_cell_names():
    assert warmup.families_for(["triangle"]) == [F_TRIANGLE]
    assert warmup.families_for(["triangle", "quad"]) == [F_TRIANGLE, F_QUAD, F_MIXED_2D]
    assert warmup.families_for(["hexahedron"]) == [F_HEX]
    assert warmup.families_for(["tetra", "hexahedron"]) == [F_TETRA, F_HEX, F_MIXED_3D]
    assert warmup.families_for(["wedge"]) == [F_MIXED_3D]
    with pytest.raises(ValueError, match="unknown cell type 'hexagon'"):
        warmup.families_for(["hexagon"])


def test_compile_command(capsys):
    """``localsmooth compile --cells triangle``: a line per kernel (the set-up of large
    meshes, the set-up and both scans, then the four sweep variants of triangles: sliding
    or not, serial or parallel) and the total; nothing of other families. A second call
    finds everything in the cache."""
    import io

    out = io.StringIO()
    assert main(["compile", "--cells", "triangle", "--no-multilevel"], out=out) == EXIT_OK
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("compiling the kernels into ")
    steps = [ln.split()[0] for ln in lines[1:-1]]
    assert steps == ["set-up", "set-up", "sweep_triangle_serial", "sweep_triangle", "sweep_triangle_slide_serial",
                     "sweep_triangle_slide"], lines
    assert "large meshes" in lines[1]
    assert lines[-1].startswith("done in ") and "of 6 step(s) compiled" in lines[-1]
    out = io.StringIO()
    assert main(["compile", "--cells", "triangle", "--no-multilevel", "-q"], out=out) == EXIT_OK
    lines = out.getvalue().splitlines()
    assert len(lines) == 2 and "0 of 6 step(s) compiled" in lines[-1], lines
    err = io.StringIO()
    assert main(["compile", "--cells", "hexagon"], out=io.StringIO(), err=err) == EXIT_USAGE
    assert "unknown cell type 'hexagon'" in err.getvalue()
    assert main(["compile", "--all", "--cells", "quad"], out=io.StringIO(), err=err) == EXIT_USAGE


def test_work_units_and_their_shares():
    """The units ``localsmooth compile`` runs, in its order, and their shares between
    processes: balanced by the units' rough costs, each in the order of the units, every
    unit once."""
    assert warmup.work_units([F_TRIANGLE], multilevel=False) == ["large", "f0"]
    assert warmup.work_units([F_TETRA, F_HEX]) == ["large", "f3", "f4", "m3"]  # one 3D coarse family
    units = warmup.work_units()
    assert units == ["large", "f0", "f1", "f2", "f3", "f4", "f5", "m0", "m1", "m2", "m3"]
    for jobs in (1, 2, 3, 20):
        groups = warmup.share_units(units, jobs)
        assert len(groups) == min(jobs, len(units))
        assert sorted(u for g in groups for u in g) == sorted(units)
        assert all(g == sorted(g, key=units.index) for g in groups)
    loads = [sum(warmup.UNIT_SECONDS[u] for u in g) for g in warmup.share_units(units, 2)]
    assert abs(loads[0] - loads[1]) <= max(warmup.UNIT_SECONDS.values())
    with pytest.raises(ValueError, match="unknown unit"):
        warmup.run_units(["x1"])


def test_compile_command_in_two_processes(monkeypatch):
    """``localsmooth compile --jobs 2``: the same steps as in one process (here loaded
    from the cache that test_compile_command left), reported as the two processes finish
    them, and the total; a failing process makes the command fail, with its error."""
    import io

    out = io.StringIO()
    assert main(["compile", "--cells", "triangle", "--no-multilevel", "--jobs", "2"], out=out) == EXIT_OK
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("compiling the kernels into ") and lines[0].endswith("(2 processes)")
    steps = sorted(ln.split()[0] for ln in lines[1:-1])
    assert steps == sorted(["set-up", "set-up", "sweep_triangle_serial", "sweep_triangle", "sweep_triangle_slide_serial",
                            "sweep_triangle_slide"]), lines
    assert lines[-1].startswith("done in ") and "of 6 step(s) compiled" in lines[-1]
    from localsmooth.cli import EXIT_INTERNAL

    monkeypatch.setattr(warmup, "share_units", lambda units, jobs: [["x1"], ["large"]])
    err = io.StringIO()
    assert main(["compile", "--cells", "triangle", "--jobs", "2"], out=io.StringIO(), err=err) == EXIT_INTERNAL
    assert "a compiling process exited 2" in err.getvalue() and "unknown unit 'x1'" in err.getvalue(), err.getvalue()


def test_compile_warms_each_coarse_family_once(monkeypatch):
    """``compile_kernels`` runs the multilevel step once per coarse family of the
    families asked for (triangles, quadrilaterals, other 2D meshes, 3D meshes)."""
    asked = []
    monkeypatch.setattr(warmup, "_run_large_setup", lambda report: None)
    monkeypatch.setattr(warmup, "_run_variants", lambda fam, report: [])
    monkeypatch.setattr(warmup, "_run_multilevel", lambda fam, report: asked.append(warmup.COARSE_FAMILY[fam]))
    warmup.compile_kernels([F_TRIANGLE, F_QUAD, F_MIXED_2D])
    assert asked == ["triangle", "quad", "2d"]
    asked.clear()
    warmup.compile_kernels([F_TETRA, F_HEX, F_MIXED_3D])
    assert asked == ["3d"]
    asked.clear()
    warmup.compile_kernels([F_TETRA], multilevel=False)
    assert asked == []


def test_multilevel_step_takes_the_wide_updates(monkeypatch):
    """The multilevel step moves dofs through the buffered supports and through the wide
    updates (large meshes' coarsest supports do not fit the buffer), in both forms."""
    from localsmooth.solve.multilevel import coarse

    calls = []

    def counting(kernel):
        def run(*args):
            calls.append(args[6].eps)  # the sweep parameters
            return kernel(*args)
        return run

    monkeypatch.setattr(coarse, "WIDE_UPDATE", tuple(counting(k) for k in coarse.WIDE_UPDATE))
    step = warmup._run_multilevel(F_TRIANGLE, None)
    assert "triangle coarse moves" in step.name
    assert 0.0 in calls and any(e > 0 for e in calls)


# the child: smooth a small hybrid mesh, optionally after loading the 3D patch sums'
# own compiled code first; print a digest of the points
SUMS_FIRST = """
import hashlib, sys
import numpy as np
from numba import float64, int64
from localsmooth.solve import newton
if sys.argv[1] == "1":  # the sum's own code in the process before the sweep's
    newton.full_step_value_3d.compile((float64[:, ::1], int64, float64, float64, float64, float64))
import localsmooth as ls
from localsmooth import generate as g
p, cells = g.box_mesh(20, "hybrid")
r = ls.smooth(p, cells, max_iterations=2, tol=0, levels=1)
print(hashlib.sha256(r.points.tobytes()).hexdigest())
"""


def test_bits_do_not_depend_on_what_the_process_loaded_first():
    """The sweep of mixed 3D meshes gives the same points whether or not the 3D patch
    sum's own compiled code was loaded into the process before it. (The sums, compiled
    with reassociation, were once called rather than inlined: each cached sweep then
    carried its own copy of a sum, rounded differently from the sum's own code, and a
    call reached whichever copy the process had loaded first.)"""
    out = [subprocess.run([sys.executable, "-c", SUMS_FIRST, flag], capture_output=True, text=True, check=False)
           for flag in ("0", "1", "0")]
    for r in out:
        assert r.returncode == 0, r.stderr[-3000:]
    digests = [r.stdout.split()[-1] for r in out]
    assert digests[0] == digests[1] == digests[2]


# ----------------------------------------------------------------------------
# the multilevel kernels compiled ahead, in a second process (localsmooth.ahead)


def test_coarse_family_of_a_meshes_cell_types():
    from localsmooth import ahead

    assert ahead.coarse_family(["triangle", "line", "vertex"]) == "triangle"
    assert ahead.coarse_family(["quad"], 0.25) == "quad"
    assert ahead.coarse_family(["quad"], "initial") == "2d"  # a target size per cell: the general path
    assert ahead.coarse_family(["triangle", "quad"]) == "2d"
    assert ahead.coarse_family(["tetra", "triangle"]) == "3d"
    assert ahead.coarse_family(["hexahedron"]) == "3d"
    assert ahead.coarse_family(["line"]) is None


def test_compiling_ahead_only_where_cycles_may_come_and_kernels_are_missing(monkeypatch):
    from localsmooth import ahead
    from localsmooth._jit import PARALLEL_MIN_CELLS

    started = []
    monkeypatch.setattr(ahead, "Ahead", lambda family: started.append(family) or family)
    monkeypatch.setattr(ahead, "cached", lambda family: family == "quad")
    monkeypatch.delenv(ahead.ENV, raising=False)
    big = PARALLEL_MIN_CELLS
    assert ahead.start(["triangle"], big, "auto") == "triangle"
    assert ahead.start(["tetra"], big, 3) == "3d"
    assert ahead.start(["quad"], big, "auto") is None  # in the cache
    assert ahead.start(["triangle"], big - 1, "auto") is None  # small: serial kernels
    assert ahead.start(["triangle"], big, 1) is None  # no cycles asked for
    assert ahead.start(["triangle"], big, "auto", distributed=True) is None
    assert ahead.start(["line"], big, "auto") is None
    monkeypatch.setenv(ahead.ENV, "0")
    assert ahead.start(["triangle"], big, "auto") is None
    assert started == ["triangle", "3d"]


def test_cli_waits_for_the_second_process_before_the_hierarchy(tmp_path, monkeypatch):
    """``localsmooth smooth`` asks for the second process after reading the mesh (with its
    cell types and size, the levels and target options, one process), waits for it just
    before the hierarchy is built (every cycle full here: at the first iteration), and
    stops it when the run ends, here by an error raised in place of the hierarchy's
    set-up (so that no coarse kernel is needed)."""
    import io as _io

    import meshio
    import numpy as np

    from localsmooth import ahead, driver
    from localsmooth import generate as g

    p, c = g.rectangle_triangles(12, 12)
    p = g.perturb(p, 0.2 / 12, g.boundary_mask_rectangle(p), seed=2)
    src = tmp_path / "in.vtu"
    meshio.write(src, meshio.Mesh(np.column_stack([p, np.zeros(len(p))]), [("triangle", c)]))
    events = []

    class Fake:
        family = "triangle"
        running = False

        def wait(self, stop=None):
            assert stop is not None and not stop()  # a Ctrl-C would end the wait
            events.append(("wait",))
            return True

        def close(self):
            events.append(("close",))

    class Built(Exception):
        pass

    def start(types, n, levels, target="mean", distributed=False):
        events.append(("start", sorted(types), n, levels, target, distributed))
        return Fake()

    def build(*a, **k):
        events.append(("build",))
        raise Built

    monkeypatch.setattr(ahead, "start", start)
    monkeypatch.setattr(driver, "build_hierarchy", build)
    args = ["smooth", str(src), str(tmp_path / "out.vtu"), "-q", "--cycle", "full", "--target", "0.01"]
    from localsmooth.cli import EXIT_INTERNAL

    err = _io.StringIO()
    assert main(args, out=_io.StringIO(), err=err) == EXIT_INTERNAL, err.getvalue()  # reported as a bug
    assert events == [("start", ["triangle"], len(c), "auto", 0.01, False), ("wait",), ("build",), ("close",)]
    assert not (tmp_path / "out.vtu").exists()


def test_waiting_for_the_second_process_ends_on_its_exit_a_limit_or_a_stop(tmp_path, monkeypatch):
    """The process itself: a wrong family exits 2 (``main`` says so too); a wait ends when
    it exits, at the limit or when ``stop()`` is true, stopping it in the last two cases.
    Its compiling into the cache is tested at the end of tests/test_multilevel.py, where
    the kernels are cached already."""
    from localsmooth import ahead

    assert ahead.main(["hexagon"]) == 2
    a = ahead.Ahead("hexagon")  # exits 2 at once
    assert not a.wait(limit=60.0) and not a.running
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))  # an empty cache: it compiles for many seconds
    a = ahead.Ahead("triangle")
    assert not a.wait(limit=0.3) and not a.running  # stopped at the limit
    b = ahead.Ahead("triangle")
    assert not b.wait(stop=lambda: True) and not b.running  # stopped at once (a Ctrl-C)
    assert b.waited_s < 5.0
    b.close()  # again: nothing to do
