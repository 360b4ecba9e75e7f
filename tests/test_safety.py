"""Nothing is overwritten or corrupted: outputs are checked before the run, written
whole or not at all, Ctrl-C stops cleanly, and the files written agree."""

import dataclasses
import io
import os
import stat

import meshio
import numpy as np
import pytest
from meshes import perturbed

import localsmooth as ls
from localsmooth import generate as g
from localsmooth.cli import EXIT_USAGE, EXIT_WRITE, main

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


@pytest.mark.parametrize("command", ["before_after"])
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
