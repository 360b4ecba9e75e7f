"""Nothing is overwritten or corrupted: outputs are checked before the run, written
whole or not at all, Ctrl-C stops cleanly, and the files written agree."""

import csv
import dataclasses
import io
import os
import queue
import signal
import stat
import subprocess
import sys
import threading
import time

import meshio
import numpy as np
import pytest
from meshes import perturbed

import localsmooth as ls
from localsmooth import generate as g
from localsmooth.cli import EXIT_OK, EXIT_USAGE, EXIT_WRITE, main

EXIT_INTERRUPTED = 130  # the shells' code for SIGINT


def run(*argv):
    out, err = io.StringIO(), io.StringIO()
    code = main(list(map(str, argv)), out=out, err=err)
    return code, out.getvalue(), err.getvalue()


def tri_mesh(n=6, seed=5, cell_data=None):
    pts, cells, _ = perturbed("tri", n, 0.24, seed)
    return meshio.Mesh(np.column_stack([pts, np.zeros(len(pts))]), list(cells.items()), cell_data=cell_data or {})


@pytest.fixture
def mesh_file(tmp_path):
    path = tmp_path / "in.vtu"
    ls.write(path, tri_mesh())
    return path


def listing(folder):
    return sorted(os.listdir(folder))


# --- outputs that would replace the input, or each other --------------------------------------------


@pytest.mark.parametrize("option", ["--history", "--plot"])
@pytest.mark.parametrize("overwrite", [[], ["--overwrite"]])
def test_an_output_that_is_the_input_is_refused(tmp_path, mesh_file, option, overwrite):
    before = mesh_file.read_bytes()
    code, _, err = run("smooth", mesh_file, tmp_path / "out.vtu", option, mesh_file, "-q", *overwrite)
    assert code == EXIT_USAGE
    assert f"{mesh_file}: {option} is the input file" in err
    assert mesh_file.read_bytes() == before
    assert listing(tmp_path) == ["in.vtu"]


@pytest.mark.parametrize("first", [0, 4])
def test_a_steps_pattern_naming_the_input_is_refused(tmp_path, first):
    src = tmp_path / f"s_{first:03d}.vtu"
    ls.write(src, tri_mesh())
    before = src.read_bytes()
    code, _, err = run("smooth", src, tmp_path / "out.vtu", "--steps", tmp_path / "s_{:03d}.vtu", "-q",
                       "--max-iterations", "6", "--overwrite")
    assert code == EXIT_USAGE
    assert f"{src}: --steps is the input file" in err
    assert src.read_bytes() == before
    assert listing(tmp_path) == [src.name]


def test_quality_outputs_that_are_the_input_are_refused(mesh_file):
    before = mesh_file.read_bytes()
    for option in ("--write", "--plot"):
        code, _, err = run("quality", mesh_file, option, mesh_file)
        assert code == EXIT_USAGE, err
        assert f"{mesh_file}: {option} is the input file" in err
        assert mesh_file.read_bytes() == before


def test_an_input_reached_through_a_link_is_recognised(tmp_path, mesh_file):
    os.symlink(tmp_path, tmp_path / "again")
    before = mesh_file.read_bytes()
    code, _, err = run("smooth", mesh_file, tmp_path / "out.vtu", "--history", tmp_path / "again" / "in.vtu", "-q")
    assert code == EXIT_USAGE and "--history is the input file" in err
    assert mesh_file.read_bytes() == before


@pytest.mark.parametrize("a, b", [("OUT", "--history"), ("--history", "--plot"), ("OUT", "--steps")])
def test_two_outputs_naming_one_file_are_refused(tmp_path, mesh_file, a, b):
    target = tmp_path / "o_001.vtu"
    paths = {"OUT": tmp_path / "out.vtu", "--history": tmp_path / "h.csv", "--plot": tmp_path / "p.png"}
    paths[a] = target
    argv = ["smooth", mesh_file, paths["OUT"], "-q", "--max-iterations", "3"]
    for option in ("--history", "--plot"):
        argv += [option, paths[option]]
    if b == "--steps":
        argv += ["--steps", tmp_path / "o_{:03d}.vtu"]
    else:
        argv[argv.index(paths[b])] = target
    code, _, err = run(*argv)
    assert code == EXIT_USAGE
    assert f"{target}: named by both {a} and {b}" in err
    assert listing(tmp_path) == ["in.vtu"]


# --- output folders checked before the run ------------------------------------------------------------


@pytest.mark.parametrize("option", ["OUT", "--history", "--plot", "--steps"])
def test_a_missing_folder_is_found_before_the_first_iteration(tmp_path, mesh_file, option):
    paths = {"OUT": tmp_path / "out.vtu", "--history": tmp_path / "h.csv", "--plot": tmp_path / "p.png",
             "--steps": tmp_path / "s_{:02d}.vtu"}
    bad = tmp_path / "nodir" / os.path.basename(paths[option])
    paths[option] = bad
    argv = ["smooth", mesh_file, paths["OUT"], "--max-iterations", "3"]
    for opt in ("--history", "--plot", "--steps"):
        argv += [opt, paths[opt]]
    code, _, err = run(*argv)
    named = str(bad).format(0) if option == "--steps" else str(bad)
    assert code == EXIT_WRITE
    assert f"{named}: cannot be written ({option}): the folder {tmp_path / 'nodir'} does not exist" in err
    assert "iteration" not in err  # nothing ran
    assert listing(tmp_path) == ["in.vtu"]


def test_an_output_that_is_a_folder_or_under_a_file_is_found_first(tmp_path, mesh_file):
    (tmp_path / "d.vtu").mkdir()
    code, _, err = run("smooth", mesh_file, tmp_path / "d.vtu", "-q")
    assert code == EXIT_WRITE and f"{tmp_path / 'd.vtu'}: cannot be written (OUT): it is a folder" in err
    code, _, err = run("smooth", mesh_file, tmp_path / "o.vtu", "--history", mesh_file / "h.csv", "-q")
    assert code == EXIT_WRITE and f"{mesh_file} is not a folder" in err
    code, _, err = run("quality", mesh_file, "--plot", tmp_path / "no" / "q.png")
    assert code == EXIT_WRITE and "q.png: cannot be written (--plot)" in err
    assert listing(tmp_path) == ["d.vtu", "in.vtu"]


# --- whole or not at all --------------------------------------------------------------------------------


def _partial_then(exc):
    def write(path, *args, **kwargs):
        with open(path, "wb") as fh:
            fh.write(b"<?xml ver")  # a truncated file
        raise exc
    return write


@pytest.mark.parametrize("exc", [KeyboardInterrupt(), OSError("disk full")])
def test_a_failed_mesh_write_leaves_the_old_file(tmp_path, monkeypatch, exc):
    target = tmp_path / "out.vtu"
    ls.write(target, tri_mesh(seed=1))
    before = target.read_bytes()
    monkeypatch.setattr(meshio, "write", _partial_then(exc))
    with pytest.raises(KeyboardInterrupt if isinstance(exc, KeyboardInterrupt) else ls.MeshWriteError):
        ls.write(target, tri_mesh(seed=2))
    assert target.read_bytes() == before
    assert listing(tmp_path) == ["out.vtu"]  # no temporary left


class _Boom:
    def __getattr__(self, name):
        raise KeyboardInterrupt


def test_an_interrupted_history_write_leaves_the_old_file(tmp_path):
    res = ls.smooth(tri_mesh(), max_iterations=3)
    target = tmp_path / "h.csv"
    res.write_history(target)
    before = target.read_bytes()
    assert before.count(b"\n") == len(res.history) + 1
    broken = dataclasses.replace(res, history=res.history[:1] + (_Boom(),))  # fails at its second row
    with pytest.raises(KeyboardInterrupt):
        broken.write_history(target)
    assert target.read_bytes() == before
    assert listing(tmp_path) == ["h.csv"]


@pytest.mark.parametrize("command", ["before_after", "quality"])
def test_an_interrupted_plot_leaves_the_old_file(tmp_path, monkeypatch, mesh_file, command):
    from matplotlib.figure import Figure

    from localsmooth.plot import before_after

    target = tmp_path / "p.png"
    target.write_bytes(b"\x89PNG old figure")
    res = ls.smooth(ls.read(mesh_file), max_iterations=2)
    partial = _partial_then(KeyboardInterrupt())
    monkeypatch.setattr(Figure, "savefig", lambda self, path, *args, **kwargs: partial(path))
    if command == "before_after":
        with pytest.raises(KeyboardInterrupt):
            before_after(res, target)
    else:
        code = run("quality", mesh_file, "--plot", target)[0]
        assert code == EXIT_INTERRUPTED
    assert target.read_bytes() == b"\x89PNG old figure"
    assert listing(tmp_path) == ["in.vtu", "p.png"]


def test_a_replaced_file_keeps_its_mode_and_its_link(tmp_path):
    real = tmp_path / "real.vtu"
    ls.write(real, tri_mesh(seed=1))
    os.chmod(real, 0o640)
    os.symlink(real, tmp_path / "link.vtu")
    ls.write(tmp_path / "link.vtu", tri_mesh(seed=2))
    assert os.path.islink(tmp_path / "link.vtu")
    assert stat.S_IMODE(os.stat(real).st_mode) == 0o640
    np.testing.assert_array_equal(ls.read(real).points, tri_mesh(seed=2).points)
    assert listing(tmp_path) == ["link.vtu", "real.vtu"]


def test_side_files_are_renamed_with_the_file(tmp_path):
    p, cells = g.box_mesh(2, "tet")
    m = meshio.Mesh(p, list(cells.items()))
    ls.write(tmp_path / "box.node", m)
    assert listing(tmp_path) == ["box.ele", "box.node"]
    back = meshio.read(tmp_path / "box.node")
    np.testing.assert_allclose(back.points, m.points)
    np.testing.assert_array_equal(back.cells_dict["tetra"], m.cells_dict["tetra"])


# --- the user's own cell data ---------------------------------------------------------------------------


@pytest.mark.parametrize("ext", ["vtu", "msh"])
def test_cell_data_of_the_input_named_like_ours_is_kept(tmp_path, ext):
    m = tri_mesh()
    n = len(m.cells[0])
    mine = [np.arange(n, dtype=float) + 0.5]
    m = tri_mesh(cell_data={"quality": mine, "det_min": [np.full(n, -7.0)]})
    src = tmp_path / f"in.{ext}"
    ls.write(src, m)
    out = tmp_path / f"out.{ext}"
    code, _, err = run("smooth", src, out, "-q", "--max-iterations", "3")
    assert code == EXIT_OK, err
    assert "has cell data of its own named quality, det_min" in err
    back = meshio.read(out)
    np.testing.assert_array_equal(np.concatenate(back.cell_data["quality"]), mine[0])
    np.testing.assert_array_equal(np.concatenate(back.cell_data["det_min"]), -7.0)
    rep = ls.quality(back)
    assert np.concatenate(back.cell_data["localsmooth:quality"]).min() == pytest.approx(rep.q_theta_min, rel=1e-12)
    assert np.concatenate(back.cell_data["localsmooth:det_min"]).min() == pytest.approx(rep.det_min, rel=1e-12)
    assert "quality_shape" in back.cell_data and "localsmooth:quality_shape" not in back.cell_data
    # the quality command, and the library's result mesh, do the same
    code, _, err = run("quality", src, "--write", tmp_path / f"q.{ext}")
    assert code == EXIT_OK, err
    np.testing.assert_array_equal(np.concatenate(meshio.read(tmp_path / f"q.{ext}").cell_data["quality"]), mine[0])
    res = ls.smooth(m, max_iterations=2)
    np.testing.assert_array_equal(np.concatenate(res.mesh.cell_data["quality"]), mine[0])
    np.testing.assert_allclose(np.concatenate(res.mesh.cell_data["localsmooth:quality"]), res.after.cell_q_theta)


# --- Ctrl-C -----------------------------------------------------------------------------------------------


def _dispatcher_error():
    """What numba's dispatcher raises when Ctrl-C comes inside a compiled function."""
    try:
        raise KeyboardInterrupt
    except KeyboardInterrupt as cause:
        try:
            raise SystemError("CPUDispatcher(<function f>) returned a result with an exception set") from cause
        except SystemError as exc:
            return exc


@pytest.mark.parametrize("kind", ["KeyboardInterrupt", "SystemError"])
def test_an_interrupted_iteration_is_dropped(monkeypatch, kind):
    """Ctrl-C in iteration 2, after its sweeps: the result is the state of record 1."""
    from localsmooth.solve import iteration

    m = tri_mesh(n=8)
    ref = ls.smooth(m, max_iterations=1, tol=0, levels=1)
    real, calls = iteration.monitor_cells, []

    def monitor(*args):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt if kind == "KeyboardInterrupt" else _dispatcher_error()
        return real(*args)

    monkeypatch.setattr(iteration, "monitor_cells", monitor)
    res = ls.smooth(m, max_iterations=5, tol=0, levels=1)
    assert res.reason == "interrupted" and len(res.history) == 2
    np.testing.assert_array_equal(res.points, ref.points)
    assert res.after.q_theta_min == res.history[-1].q_min
    assert res.after.energy == pytest.approx(res.history[-1].energy, rel=1e-12)


def test_the_dispatchers_error_in_the_set_up_is_an_interrupt(tmp_path, mesh_file, monkeypatch):
    from localsmooth import driver

    def colouring(*args, **kwargs):
        raise _dispatcher_error()

    monkeypatch.setattr(driver, "block_colouring", colouring)
    code, _, err = run("smooth", mesh_file, tmp_path / "out.vtu", "-q")
    assert code == EXIT_INTERRUPTED
    assert err == "localsmooth: interrupted: stopped at once; files not yet complete were not written\n"
    assert listing(tmp_path) == ["in.vtu"]

#: the child: the command line with a pause at one moment (LOCALSMOOTH_TEST_PAUSE), which
#: ends when the parent creates the file GO after sending its signal(s)
CHILD = r"""
import os, sys, time

import meshio

import localsmooth.driver as driver
import localsmooth.io as lio
import localsmooth.solve.iteration as iteration
from localsmooth import cli

where = os.environ["LOCALSMOOTH_TEST_PAUSE"]
go = os.environ["GO"]


def pause():
    print("PAUSED", file=sys.stderr, flush=True)
    t = time.monotonic()
    while not os.path.exists(go) and time.monotonic() - t < 120:
        time.sleep(0.01)


def before(fn, when=lambda *a, **k: True):
    def wrapper(*args, **kwargs):
        if when(*args, **kwargs):
            pause()
        return fn(*args, **kwargs)
    return wrapper


calls = []
if where == "read":
    lio.read = before(lio.read)
elif where == "setup":
    driver.block_colouring = before(driver.block_colouring)
elif where == "hierarchy":
    driver.build_hierarchy = before(driver.build_hierarchy)
elif where == "iteration":  # iteration 2, after its sweeps, before its monitor record
    iteration.monitor_cells = before(iteration.monitor_cells, lambda *a: calls.append(1) or len(calls) == 2)
elif where == "write":  # the output mesh, half written
    real = meshio.write

    def write(path, *args, **kwargs):
        if os.path.basename(str(path)) == "out.vtu":
            with open(path, "w") as fh:
                fh.write("<?xml ver")
            pause()
        return real(path, *args, **kwargs)

    meshio.write = write
sys.exit(cli.main(sys.argv[1:]))
"""


def run_interrupted(tmp_path, where, argv, signals=1):
    """Run the command line in a child, send ``signals`` SIGINTs while it pauses at
    ``where``; returns (exit code, stdout, stderr)."""
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    go = tmp_path / "GO"
    root = os.path.dirname(os.path.dirname(ls.__file__))
    env = dict(os.environ, LOCALSMOOTH_TEST_PAUSE=where, GO=str(go),
               PYTHONPATH=os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, str(script), *map(str, argv)], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines, seen = [], queue.Queue()

    def read_err():
        for line in proc.stderr:
            lines.append(line)
            seen.put(line)

    reader = threading.Thread(target=read_err, daemon=True)
    reader.start()

    def wait_for(text, timeout=900):
        end = time.monotonic() + timeout
        while True:
            try:
                if text in seen.get(timeout=max(0.0, end - time.monotonic())):
                    return
            except queue.Empty:
                proc.kill()
                pytest.fail(f"the child did not print {text!r}: {''.join(lines)}")

    try:
        wait_for("PAUSED")
        proc.send_signal(signal.SIGINT)
        if signals == 2:
            wait_for("Ctrl-C again", timeout=30)
            proc.send_signal(signal.SIGINT)
        time.sleep(0.2)
        go.touch()
        out = proc.stdout.read()
        code = proc.wait(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(timeout=10)
    script.unlink()
    go.unlink()
    return code, out, "".join(lines)


@pytest.mark.parametrize("where", ["read", "setup"])
def test_ctrl_c_in_the_set_up_stops_writing_nothing(tmp_path, mesh_file, where):
    code, _, err = run_interrupted(tmp_path, where, ["smooth", "in.vtu", "out.vtu", "--history", "h.csv"])
    assert "Traceback" not in err
    assert code == EXIT_INTERRUPTED, err
    assert err.splitlines()[-1] == "localsmooth: interrupted before the first iteration: nothing was written"
    assert listing(tmp_path) == ["in.vtu"]


def _agree(tmp_path, theta, target):
    """The last history record, the written mesh and the printed report describe one state."""
    rows = list(csv.DictReader((tmp_path / "h.csv").open()))
    rep = ls.quality(ls.read(tmp_path / "out.vtu"), theta=theta, target=target)
    assert float(rows[-1]["q_min"]) == pytest.approx(rep.q_theta_min, rel=1e-12)
    assert float(rows[-1]["energy"]) == pytest.approx(rep.energy, rel=1e-12)
    assert int(rows[-1]["n_inverted"]) == rep.n_inverted_points == 0
    return rows, rep


def test_ctrl_c_in_an_iteration_writes_the_state_of_the_last_record(tmp_path, mesh_file):
    code, out, err = run_interrupted(tmp_path, "iteration", ["smooth", "in.vtu", "out.vtu", "--history", "h.csv",
                                                             "--levels", "1", "--target", "0.02", "--tol", "0"])
    assert "Traceback" not in err
    assert code == EXIT_INTERRUPTED, err
    rows, rep = _agree(tmp_path, 0.5, 0.02)
    assert [int(r["iteration"]) for r in rows] == [0, 1, 2]  # iteration 2 was finished, then the run stopped
    assert f"{rep.q_theta_min:.6f}" in out  # the report printed
    assert err.splitlines()[-1] == "localsmooth: interrupted: the files written hold the state after iteration 2"


def test_ctrl_c_in_the_hierarchy_set_up_finishes_the_cycle(tmp_path):
    ls.write(tmp_path / "in.vtu", tri_mesh(n=12))
    code, _, err = run_interrupted(tmp_path, "hierarchy", ["smooth", "in.vtu", "out.vtu", "--history", "h.csv",
                                                           "--cycle", "full", "--target", "0.005"])
    assert "Traceback" not in err
    assert code == EXIT_INTERRUPTED, err
    rows, _ = _agree(tmp_path, 0.5, 0.005)
    assert [int(r["iteration"]) for r in rows] == [0, 1] and int(rows[1]["levels"]) > 1
    assert listing(tmp_path) == ["h.csv", "in.vtu", "out.vtu"]


def test_a_second_ctrl_c_while_writing_leaves_the_old_file(tmp_path, mesh_file):
    old = tri_mesh(seed=9)
    ls.write(tmp_path / "out.vtu", old)
    before = (tmp_path / "out.vtu").read_bytes()
    code, _, err = run_interrupted(tmp_path, "write", ["smooth", "in.vtu", "out.vtu", "-q", "--history", "h.csv"],
                                   signals=2)
    assert "Traceback" not in err
    assert code == EXIT_INTERRUPTED, err
    assert err.splitlines()[-1] == ("localsmooth: interrupted: stopped at once; files not yet complete "
                                    "were not written")
    assert (tmp_path / "out.vtu").read_bytes() == before
    assert listing(tmp_path) == ["in.vtu", "out.vtu"]  # no temporary, and the history was not reached
