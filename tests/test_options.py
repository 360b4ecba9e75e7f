"""Options: one frozen dataclass holds every default; the CLI, the demo, the reference
solver and the README's options table agree with it; bad values are refused before any
work starts."""

import ast
import inspect
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

import localsmooth as ls
from localsmooth import cli, global_newton
from localsmooth.options import DEFAULTS, FIELDS, RENAMED, SETUP, Options

README = Path(__file__).resolve().parents[1] / "README.md"


def _readme_rows():
    text = README.read_text()
    block = text.split("<!-- options:start -->", 1)[1].split("<!-- options:end -->", 1)[0]
    rows = []
    for line in block.strip().splitlines()[2:]:  # after the header and the rule
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        assert len(cells) == 4, line
        flag = cells[0].strip("`").split()[0]
        name = cells[1].strip("`")
        default = ast.literal_eval(cells[2].strip("`"))
        rows.append((flag, name, default))
    return rows


def _parser_defaults():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command").choices["smooth"]
    return {opt: act for act in sub._actions for opt in act.option_strings}


def test_readme_table_matches_options_and_parser():
    rows = _readme_rows()
    assert len(rows) >= 14
    actions = _parser_defaults()
    for flag, name, default in rows:
        assert name in FIELDS, name
        assert getattr(DEFAULTS, name) == default, (name, default)
        assert type(getattr(DEFAULTS, name)) is type(default), name
        assert actions[flag].dest == name, flag
        assert actions[flag].default == default, flag
    # every option that the CLI takes is in the table
    cli_options = {a.dest for a in actions.values() if a.dest in FIELDS}
    assert cli_options == {name for _, name, _ in rows}


def test_parser_and_demo_take_the_defaults():
    args = cli.build_parser().parse_args(["smooth", "in.vtu", "out.vtu"])
    for f in FIELDS:
        if hasattr(args, f):
            assert getattr(args, f) == getattr(DEFAULTS, f), f
    # the demo parses its own command line with the same parser (no defaults of its own)
    assert "theta=0.5" not in inspect.getsource(cli._demo)


def test_reference_solver_takes_the_defaults():
    sig = inspect.signature(global_newton.newton).parameters
    for name, field in (("theta", "theta"), ("target", "target"), ("tol", "tol"), ("energy_tol", "energy_tol"),
                        ("criterion", "criterion"), ("safety", "safety"), ("max_iter", "max_iterations")):
        assert sig[name].default == getattr(DEFAULTS, field), name


def test_no_default_is_spelled_out_in_the_driver_signatures():
    src = (Path(ls.__file__).parent / "driver.py").read_text()
    for pattern in (r"theta\s*=\s*0\.5", r"tol\s*:\s*float\s*=\s*1e-4", r"max_iterations\s*:\s*int\s*=\s*100"):
        assert not re.search(pattern, src), pattern


@pytest.mark.parametrize("bad", [
    dict(tol=float("nan")), dict(tol=-1.0), dict(energy_tol=float("nan")), dict(energy_tol=float("inf")),
    dict(untangle_margin=-1e-3), dict(safety=1.0), dict(safety=0.0), dict(max_iterations=-1),
    dict(max_iterations=2.5), dict(max_untangle_iterations=True), dict(criterion="fast"), dict(cycle="v"),
    dict(untangle="sometimes"), dict(boundary="free"), dict(hex_rule="middle"), dict(levels=0),
    dict(levels="many"), dict(levels=True), dict(feature_angle=180.0), dict(feature_angle=0.0),
    dict(threads=0), dict(block_size=0), dict(target="median"),
])
def test_bad_values_are_refused(bad):
    name = next(iter(bad))
    with pytest.raises(ValueError, match=name):
        Options(**bad)


def test_unknown_and_renamed_names():
    with pytest.raises(TypeError, match="unknown option"):
        Options.from_kwargs(max_sweep=3)
    for old, new in RENAMED.items():
        with pytest.warns(DeprecationWarning, match=new):
            o = Options.from_kwargs(**{old: 7})
        assert getattr(o, new) == 7
        with pytest.raises(TypeError, match="together"):
            Options.from_kwargs(**{old: 7, new: 7})
    assert Options().replace(tol=0.0).tol == 0.0
    assert Options() == DEFAULTS


def test_smoother_keeps_its_options_and_refuses_to_change_set_up():
    from localsmooth import generate

    pts, cells = generate.rectangle_triangles(5, 5)
    sm = ls.Smoother(pts, cells, max_iterations=3, tol=0.0)
    assert sm.options.max_iterations == 3
    res = sm.smooth(levels=1)
    assert res.iterations == 3 and res.sweeps == 3  # the smoother's own options are the call's defaults
    assert sm.smooth(levels=1, max_iterations=1).iterations == 1
    for name in SETUP:
        other = {"hex_rule": "bound", "boundary": "slide", "feature_angle": 45.0, "fix_lower_dim": False,
                 "detect_boundary": False, "reorder": False, "block_size": 7}[name]
        with pytest.raises(ValueError, match=name):
            sm.smooth(**{name: other})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sm.smooth(hex_rule="corner", levels=1, max_iterations=1)  # the same value is no change


def test_cli_refuses_bad_numbers_with_a_usage_error(capsys):
    for argv in (["--tol", "nan"], ["--energy-tol", "nan"], ["--tol", "-1"], ["--target", "inf"],
                 ["--threads", "0"]):
        with pytest.raises(SystemExit) as exc:
            cli.build_parser().parse_args(["smooth", "in.vtu", "out.vtu"] + argv)
        assert exc.value.code == cli.EXIT_USAGE, argv


def test_old_cli_names_still_work():
    args = cli.build_parser().parse_args(["smooth", "a", "b", "--max-sweeps", "7", "--max-untangle-sweeps", "9"])
    assert args.max_iterations == 7 and args.max_untangle_iterations == 9


def test_options_are_frozen():
    with pytest.raises(AttributeError):
        DEFAULTS.tol = 1.0
    assert np.isclose(DEFAULTS.tol, 1e-4)
