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
from localsmooth.cli import main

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
