"""The command line, run in-process through ``localsmooth.cli.main``."""

import argparse
import csv
import io
import os
import sys

import meshio
import numpy as np
import pytest
from meshes import perturbed

import localsmooth as ls
from localsmooth.cli import (
    EXIT_INVALID,
    EXIT_OK,
    EXIT_READ,
    EXIT_USAGE,
    EXIT_WRITE,
    keep_freed_memory,
    main,
)


def run(*argv):
    out, err = io.StringIO(), io.StringIO()
    code = main(list(map(str, argv)), out=out, err=err)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture
def mesh_file(tmp_path):
    pts, cells, _ = perturbed("mixed", 8, 0.24, 5)
    path = tmp_path / "in.vtu"
    ls.write(path, meshio.Mesh(np.column_stack([pts, np.zeros(len(pts))]), list(cells.items())))
    return path


def test_smooth_writes_output_history_and_plot(tmp_path, mesh_file):
    before = mesh_file.read_bytes()
    out_path, hist, png = tmp_path / "out.vtu", tmp_path / "h.csv", tmp_path / "p.png"
    code, out, err = run("smooth", mesh_file, out_path, "--theta", "0.3", "--max-iterations", "40",
                         "--history", hist, "--plot", png, "--threads", "1")
    assert code == EXIT_OK, err
    assert mesh_file.read_bytes() == before
    res = ls.read(out_path)
    rep = ls.quality(res, theta=0.3)
    assert rep.n_inverted_points == 0
    assert "before" in out and "after" in out and "Q_theta min (theta=0.3)" in out
    assert "theta=0.3" in out and "max_iterations=40" in out
    lines = [ln for ln in err.splitlines() if ln.startswith("iteration")]
    rows = list(csv.DictReader(hist.open()))
    assert len(rows) == len(lines) + 1  # iteration 0 is the input mesh
    assert int(rows[-1]["iteration"]) == len(lines)
    assert float(rows[-1]["q_min"]) == pytest.approx(rep.q_theta_min, rel=1e-12)
    energies = [float(r["energy"]) for r in rows]
    assert all(b <= a * (1 + 1e-13) for a, b in zip(energies, energies[1:]))
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"


def test_max_iterations_is_reported_not_an_error(tmp_path, mesh_file):
    code, out, err = run("smooth", mesh_file, tmp_path / "o.vtu", "--max-iterations", "2", "-q")
    assert code == EXIT_OK
    assert "not converged after 2 iteration(s), 2 fine sweep(s) (stop: max_iterations)" in out
    assert "iteration " not in err


def test_input_is_not_overwritten_unless_asked(mesh_file):
    before = mesh_file.read_bytes()
    code, out, err = run("smooth", mesh_file, mesh_file, "-q")
    assert code == EXIT_USAGE and "--overwrite" in err
    assert mesh_file.read_bytes() == before
    code, out, err = run("smooth", mesh_file, mesh_file, "-q", "--overwrite", "--max-iterations", "3")
    assert code == EXIT_OK
    assert mesh_file.read_bytes() != before


def test_exit_codes_on_bad_input(tmp_path):
    code, _, err = run("smooth", tmp_path / "missing.vtu", tmp_path / "o.vtu")
    assert code == EXIT_READ and "missing.vtu: no such file" in err
    junk = tmp_path / "junk.vtk"
    junk.write_text("not a mesh at all")
    code, _, err = run("quality", junk)
    assert code == EXIT_READ and "junk.vtk" in err
    # folded input: refused with the cells named (a cell merely written in reverse vertex
    # order is not folded: it is reoriented, see test_orientation)
    p, c, bnd = perturbed("tri", 4, 0.1, 0)
    folded = p.copy()
    i = int(np.flatnonzero(~bnd)[0])
    folded[i, 0] += 0.6  # across its neighbours: the cells around it fold
    inverted = np.flatnonzero(ls.quality(folded, c).cell_inverted)
    assert inverted.size > 0
    bad = tmp_path / "inverted.vtu"
    ls.write(bad, meshio.Mesh(folded, [("triangle", c["triangle"])]))
    code, _, err = run("smooth", bad, tmp_path / "o.vtu", "--untangle", "never")
    assert code == EXIT_INVALID
    assert f"inverted.vtu: {inverted.size} cell(s) are inverted" in err
    assert f"triangle {inverted[0]} (cell block 0)" in err
    # no smoothable cells
    lines = tmp_path / "lines.vtu"
    ls.write(lines, meshio.Mesh(p, [("line", np.array([[0, 1], [1, 2]]))]))
    code, _, err = run("quality", lines)
    assert code == EXIT_INVALID and "lines.vtu: no cell type that can be smoothed" in err
    # unwritable output
    ok = tmp_path / "ok.vtu"
    ls.write(ok, meshio.Mesh(p, [("triangle", c["triangle"])]))
    code, _, err = run("smooth", ok, tmp_path / "nodir" / "o.vtu", "-q", "--max-iterations", "1")
    assert code == EXIT_WRITE and "cannot be written" in err


def test_usage_errors():
    assert run()[0] == EXIT_USAGE
    assert run("smooth", "a.vtu")[0] == EXIT_USAGE
    code, _, err = run("smooth", "a.vtu", "b.vtu", "--theta", "1.5")
    assert code == EXIT_USAGE and "theta" in err
    code, _, err = run("smooth", "a.vtu", "b.vtu", "--target", "huge")
    assert code == EXIT_USAGE
    assert run("frobnicate")[0] == EXIT_USAGE
    assert run("--version")[0] == EXIT_OK


def test_quality_command(tmp_path, mesh_file):
    png, out_mesh = tmp_path / "hist.png", tmp_path / "q.vtu"
    code, out, err = run("quality", mesh_file, "--plot", png, "--write", out_mesh, "--theta", "0.8")
    assert code == EXIT_OK, err
    rep = ls.quality(ls.read(mesh_file), theta=0.8)
    assert f"{rep.q_theta_min:.6f}" in out and "inverted cells" in out
    assert png.read_bytes()[:4] == b"\x89PNG"
    m = ls.read(out_mesh)
    q = np.concatenate(m.cell_data["quality"])
    assert q.min() == pytest.approx(rep.q_theta_min)


@pytest.mark.parametrize("delay", (0.0, 600.0))
def test_a_slow_start_is_explained(tmp_path, mesh_file, monkeypatch, delay):
    """Without a finished sweep after ``SLOW_START_S`` seconds (compilation on a cold
    cache), ``smooth`` says why it waits, once, before the first progress line; with a
    first sweep in time it says nothing, and ``-q`` silences it."""
    monkeypatch.setattr(ls.cli, "SLOW_START_S", delay)
    code, _, err = run("smooth", mesh_file, tmp_path / "o.vtu", "--max-iterations", "3")
    assert code == EXIT_OK, err
    lines = err.splitlines()
    if delay == 0.0:
        assert lines.count(f"({ls.cli.SLOW_START_TEXT})") == 1
        assert lines.index(f"({ls.cli.SLOW_START_TEXT})") < [ln.startswith("iteration") for ln in lines].index(True)
        code, _, err = run("smooth", mesh_file, tmp_path / "o2.vtu", "--max-iterations", "3", "-q")
        assert code == EXIT_OK and err == ""
    else:
        assert ls.cli.SLOW_START_TEXT not in err and any(ln.startswith("iteration") for ln in lines)


def test_demo(tmp_path):
    code, out, err = run("demo", "--out-dir", tmp_path / "demo", "-q")
    assert code == EXIT_OK, err
    for f in ("demo_smoothed.vtu", "demo.png", "demo_history.csv"):
        assert (tmp_path / "demo" / f).exists()
    after = ls.quality(ls.read(tmp_path / "demo" / "demo_smoothed.vtu"))
    before = ls.quality(ls.read(ls.cli.demo_path()))
    assert after.q0_min > before.q0_min + 0.5
    assert after.energy < before.energy


def test_levels_option(tmp_path, mesh_file):
    # a mesh with more than one coarse level (the hierarchy stops at 32 coarse unknowns)
    pts, cells, _ = perturbed("mixed", 24, 0.24, 5)
    big = tmp_path / "big.vtu"
    ls.write(big, meshio.Mesh(np.column_stack([pts, np.zeros(len(pts))]), list(cells.items())))
    code, out, err = run("smooth", big, tmp_path / "a.vtu", "--levels", "3", "--cycle", "full",
                         "--max-iterations", "3", "--tol", "0")
    assert code == EXIT_OK, err
    lines = [ln for ln in err.splitlines() if ln.startswith("iteration")]
    assert len(lines) == 3 and all("levels 3" in ln for ln in lines)
    code, out, err = run("smooth", mesh_file, tmp_path / "b.vtu", "--levels", "1", "--max-iterations", "3")
    assert code == EXIT_OK and "levels" not in err
    for bad in ("0", "x"):
        code, out, err = run("smooth", mesh_file, tmp_path / "c.vtu", "--levels", bad)
        assert code == EXIT_USAGE and "--levels" in err


def test_plots_keep_the_matplotlib_backend(tmp_path, mesh_file):
    """``--plot`` writes its figure without pyplot: a backend chosen in the same process
    (here matplotlib's template backend, neither Agg nor a file backend) stays."""
    import matplotlib
    import matplotlib.pyplot as plt

    old = matplotlib.get_backend()
    plt.close("all")
    matplotlib.use("template")
    try:
        code, _, err = run("quality", mesh_file, "--plot", tmp_path / "q.png")
        assert code == EXIT_OK, err
        assert matplotlib.get_backend() == "template"
        code, _, err = run("smooth", mesh_file, tmp_path / "o.vtu", "-q", "--max-iterations", "2",
                           "--plot", tmp_path / "s.png")
        assert code == EXIT_OK, err
        assert matplotlib.get_backend() == "template"
        assert plt.get_fignums() == []
        for name in ("q.png", "s.png"):
            assert (tmp_path / name).read_bytes()[:4] == b"\x89PNG"
    finally:
        plt.close("all")
        matplotlib.use(old)


def _mesh_with_data():
    """The mixed test mesh with a pass-through line block, point and cell data, field
    data, point sets and cell sets."""
    pts, cells, _ = perturbed("mixed", 6, 0.24, 5)
    n = len(pts)
    edge = np.flatnonzero(np.isclose(pts[:, 1], 0.0))
    blocks = list(cells.items()) + [("line", np.column_stack([edge[:-1], edge[1:]]))]
    return meshio.Mesh(
        np.column_stack([pts, np.zeros(n)]), blocks,
        point_data={"temperature": np.linspace(0.0, 1.0, n)},
        cell_data={"material": [np.arange(len(c), dtype=np.int32) + 100 * i for i, (_, c) in enumerate(blocks)]},
        field_data={"inlet": np.array([7, 1])},
        point_sets={"bottom": edge, "corner": np.array([0])},
        cell_sets={"first": [np.array([0, 1, 2])] + [np.array([], dtype=np.int64)] * (len(blocks) - 1)},
    )


@pytest.mark.parametrize("fmt", ("inp", "vtu"))
def test_quality_write_keeps_the_mesh_data(tmp_path, fmt):
    """``quality --write`` keeps what the format stores: point and cell sets (Abaqus),
    point and cell data (VTU), and every cell block, next to the quality cell data."""
    full = _mesh_with_data()
    if fmt == "inp":
        m = meshio.Mesh(full.points, full.cells, point_sets=full.point_sets, cell_sets=full.cell_sets)
    else:
        m = meshio.Mesh(full.points, full.cells, point_data=full.point_data, cell_data=full.cell_data)
    src, dst = tmp_path / f"in.{fmt}", tmp_path / f"out.{fmt}"
    ls.write(src, m)
    code, _, err = run("quality", src, "--write", dst)
    assert code == EXIT_OK, err
    back = ls.read(dst)
    assert [b.type for b in back.cells] == ["triangle", "quad", "line"]
    for a, b in zip(back.cells, full.cells):
        assert np.array_equal(a.data, b.data)
    if fmt == "inp":
        assert sorted(back.point_sets) == ["bottom", "corner"]
        for k in ("bottom", "corner"):
            assert np.array_equal(np.sort(back.point_sets[k]), full.point_sets[k])
        assert list(back.cell_sets) == ["first"]
        for a, b in zip(back.cell_sets["first"], full.cell_sets["first"]):
            assert np.array_equal(a, b)
    else:
        assert np.allclose(back.point_data["temperature"], full.point_data["temperature"])
        for a, b in zip(back.cell_data["material"], full.cell_data["material"]):
            assert np.array_equal(a, b)
        q = back.cell_data["quality"]
        assert np.all(np.isnan(q[2])) and all(np.all((q[i] > 0) & (q[i] <= 1)) for i in (0, 1))


def test_quality_write_passes_everything_to_the_writer(tmp_path, monkeypatch):
    """No format keeps every kind of data through meshio, so the mesh handed to the
    writer is checked: all that was read, plus the three quality fields."""
    full = _mesh_with_data()
    written = {}
    monkeypatch.setattr(ls.io, "read", lambda path, file_format=None: _mesh_with_data())
    monkeypatch.setattr(ls.io, "write", lambda path, mesh, **kw: written.update(mesh=mesh))
    code, _, err = run("quality", tmp_path / "in.vtu", "--write", tmp_path / "out.vtu")
    assert code == EXIT_OK, err
    m = written["mesh"]
    assert np.array_equal(m.points, full.points)
    assert [b.type for b in m.cells] == ["triangle", "quad", "line"]
    assert sorted(m.cell_data) == ["det_min", "material", "quality", "quality_shape"]
    for a, b in zip(m.cell_data["material"], full.cell_data["material"]):
        assert np.array_equal(a, b)
    assert np.array_equal(m.point_data["temperature"], full.point_data["temperature"])
    assert np.array_equal(m.field_data["inlet"], [7, 1])
    assert sorted(m.point_sets) == ["bottom", "corner"]
    assert np.array_equal(m.point_sets["bottom"], full.point_sets["bottom"])
    assert np.array_equal(m.cell_sets["first"][0], [0, 1, 2])


def test_integer_options(tmp_path, mesh_file):
    """``--threads`` takes integers >= 1; the sweep limits take 0 (``--max-iterations 0``
    evaluates the input and writes it with its quality), but nothing negative."""
    # rejected while parsing, before the (missing) input is read
    code, _, err = run("smooth", tmp_path / "missing.vtu", tmp_path / "o.vtu", "--threads", "0")
    assert code == EXIT_USAGE
    assert "argument --threads: must be an integer >= 1, got 0" in err
    with pytest.raises(argparse.ArgumentTypeError, match="must be an integer >= 1, got 0"):
        ls.cli._positive_int("0")
    assert ls.cli._positive_int("1") == 1 and ls.cli._non_negative_int("0") == 0
    for fn, bad in ((ls.cli._positive_int, "-2"), (ls.cli._non_negative_int, "-1"), (ls.cli._non_negative_int, "x")):
        with pytest.raises(argparse.ArgumentTypeError, match=">= "):
            fn(bad)
    for opt in ("--max-iterations", "--max-untangle-iterations"):
        code, _, err = run("smooth", tmp_path / "missing.vtu", tmp_path / "o.vtu", opt, "-1")
        assert code == EXIT_USAGE and f"argument {opt}" in err and "must be an integer >= 0, got -1" in err
    out_path = tmp_path / "o.vtu"
    code, out, err = run("smooth", mesh_file, out_path, "--max-iterations", "0", "--max-untangle-iterations", "0",
                         "--threads", "1", "-q")
    assert code == EXIT_OK, err
    assert "after 0 iteration(s), 0 fine sweep(s)" in out
    res = ls.read(out_path)
    assert np.array_equal(res.points, ls.read(mesh_file).points)
    q_min = ls.quality(ls.read(mesh_file)).q_theta_min
    assert np.nanmin(np.concatenate(res.cell_data["quality"])) == pytest.approx(q_min)


def _failing_read(exc):
    def read(path, file_format=None):
        raise exc
    return read


def test_an_unexpected_exception_is_an_internal_error(tmp_path, monkeypatch):
    """A bug gives exit code 1 and one line on stderr naming the exception, unless
    LOCALSMOOTH_DEBUG is set: then the traceback comes first."""
    from localsmooth.cli import EXIT_INTERNAL

    monkeypatch.delenv("LOCALSMOOTH_DEBUG", raising=False)
    monkeypatch.setattr(ls.io, "read", _failing_read(TypeError("unsupported operand\nfor +")))
    code, out, err = run("quality", tmp_path / "in.vtu")
    assert code == EXIT_INTERNAL == 1
    assert err == ("localsmooth: internal error: TypeError: unsupported operand for + "
                   "(set LOCALSMOOTH_DEBUG=1 for the traceback)\n")
    monkeypatch.setenv("LOCALSMOOTH_DEBUG", "1")
    code, out, err = run("quality", tmp_path / "in.vtu")
    assert code == EXIT_INTERNAL
    assert err.startswith("Traceback (most recent call last):")
    assert 'raise exc' in err
    assert err.splitlines()[-1] == "localsmooth: internal error: TypeError: unsupported operand for +"
    # expected errors keep their own codes; interruptions and broken pipes are not internal errors
    monkeypatch.setattr(ls.io, "read", _failing_read(ValueError("bad")))
    assert run("quality", tmp_path / "in.vtu")[0] == EXIT_USAGE
    monkeypatch.setattr(ls.io, "read", _failing_read(KeyboardInterrupt()))
    assert run("quality", tmp_path / "in.vtu") == (
        130, "", "localsmooth: interrupted: stopped at once; files not yet complete were not written\n")
    monkeypatch.setattr(ls.io, "read", _failing_read(BrokenPipeError()))
    with pytest.raises(BrokenPipeError):
        run("quality", tmp_path / "in.vtu")


def test_console_entry_exit_code_on_an_internal_error(tmp_path):
    import os
    import subprocess
    import sys

    code = ("import localsmooth.cli as cli, localsmooth.io as io\n"
            "def read(path, file_format=None):\n    raise RuntimeError('no luck')\n"
            "io.read = read\nimport sys\nsys.argv = ['localsmooth', 'quality', 'in.vtu']\ncli.main_entry()\n")
    env = {k: v for k, v in os.environ.items() if k != "LOCALSMOOTH_DEBUG"}
    p = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 1
    assert p.stderr.splitlines() == ["localsmooth: internal error: RuntimeError: no luck "
                                     "(set LOCALSMOOTH_DEBUG=1 for the traceback)"]


def test_compression_option_and_the_phase_times(tmp_path, mesh_file):
    out_path = tmp_path / "out.vtu"
    code, out, err = run("smooth", mesh_file, out_path, "--compression", "none", "-q")
    assert code == EXIT_OK
    with open(out_path, "rb") as fh:
        head = fh.read(400)
    assert b"<VTKFile" in head and b"compressor" not in head
    line = [ln for ln in out.splitlines() if ln.startswith("time: ")]
    assert len(line) == 1
    for phase in ("read", "set-up", "report before", "smoothing", "report after", "write"):
        assert f" {phase} " in line[0]
    parts = dict((p.rsplit(" ", 2)[0], float(p.rsplit(" ", 2)[1])) for p in line[0][6:].split("; ")[0].split(", "))
    total = float(line[0].rsplit("total ", 1)[1].split()[0])
    assert all(v >= 0 for v in parts.values()) and abs(sum(parts.values()) - total) < 0.02
    meshio.read(out_path)


@pytest.mark.parametrize("name,compression", [("out.xdmf", "lzma"), ("out.msh", "zlib")])
def test_compression_a_format_cannot_give_stops_before_the_run(tmp_path, mesh_file, name, compression):
    code, out, err = run("smooth", mesh_file, tmp_path / name, "--compression", compression)
    assert code == EXIT_USAGE
    assert f"{name}: " in err and f"cannot be written with {compression} compression" in err
    assert "iteration" not in err and not (tmp_path / name).exists()


def test_warnings_are_one_line(tmp_path):
    """The package's warnings reach the command's error stream as one line each,
    ``localsmooth: warning: ...``, naming the file, without Python's source line."""
    p, c, _ = perturbed("tri", n=6)
    p = np.vstack([p, [[5.0, 5.0]]])  # a point no cell uses
    src = tmp_path / "in.vtu"
    meshio.Mesh(p, c).write(src)
    err = io.StringIO()
    assert main(["smooth", str(src), str(tmp_path / "out.vtu"), "-q"], out=io.StringIO(), err=err) == EXIT_OK
    lines = [ln for ln in err.getvalue().splitlines() if "used by no cell" in ln]
    assert len(lines) == 1 and lines[0].startswith("localsmooth: warning: ") and "in.vtu" in lines[0]
    assert "LocalsmoothWarning" not in err.getvalue() and "from_meshio(" not in err.getvalue()


_FAULTS = """
import resource, sys
import numpy as np
from localsmooth.cli import keep_freed_memory
(getattr(np, "_core", None) or np.core).multiarray._set_madvise_hugepage(False)  # faults per 4 KiB page
kept = keep_freed_memory()
np.ones(2 ** 23)  # 64 MiB, freed at once
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
a = np.ones(2 ** 23)
print(kept, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's allocator")
def test_the_command_keeps_freed_memory_for_its_next_arrays():
    """The console entry's allocator setting: a second 64 MiB array reuses the first's
    freed memory instead of faulting in 16384 fresh pages; the caller's own malloc
    settings are left alone."""
    import subprocess

    def faults(**env):
        p = subprocess.run([sys.executable, "-c", _FAULTS], env={**os.environ, **env}, capture_output=True,
                           text=True, timeout=120, check=True)
        kept, n = p.stdout.split()
        return kept == "True", int(n)

    import ctypes

    if not hasattr(ctypes.CDLL(None), "gnu_get_libc_version"):
        pytest.skip("not glibc")
    kept, n_kept = faults()
    left, n_left = faults(MALLOC_ARENA_MAX="2")  # a caller's setting: nothing changed
    assert kept and not left
    assert n_left >= 2 ** 14 - 64  # every page of the new array faulted in
    assert n_kept < 2 ** 14 // 8
    assert not keep_freed_memory({"GLIBC_TUNABLES": "glibc.malloc.mmap_threshold=1048576"})
