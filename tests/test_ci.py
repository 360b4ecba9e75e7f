"""``.ci/run``, with stand-ins for ``pip`` and ``python`` first on PATH: it installs,
runs pytest with a fresh numba cache directory that it removes afterwards, and maps
pytest's exit code 5 to a failure."""

import os
import shutil
import subprocess
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parent.parent / ".ci" / "run"

FAKE_PIP = """#!/bin/sh
echo "pip $*" >> "$CI_RECORD"
exit "${FAKE_PIP_RC:-0}"
"""

# records the cache directory it is given, whether it exists and is empty, then
# leaves a file in it (as numba would) and exits with FAKE_PYTEST_RC
FAKE_PYTHON = """#!/bin/sh
echo "python $*" >> "$CI_RECORD"
echo "cache=$NUMBA_CACHE_DIR" >> "$CI_RECORD"
if [ -d "$NUMBA_CACHE_DIR" ] && [ -z "$(ls -A "$NUMBA_CACHE_DIR")" ]; then echo "fresh" >> "$CI_RECORD"; fi
touch "$NUMBA_CACHE_DIR/kernel.nbi"
exit "$FAKE_PYTEST_RC"
"""


def run_ci(tmp_path, pytest_rc, pip_rc=0):
    if shutil.which("bash") is None:
        pytest.skip("no bash")
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir(exist_ok=True)
    for name, text in (("pip", FAKE_PIP), ("python", FAKE_PYTHON)):
        (bin_dir / name).write_text(text)
        (bin_dir / name).chmod(0o755)
    record = tmp_path / f"record-{pytest_rc}-{pip_rc}.txt"
    old_cache = tmp_path / "old-cache"
    old_cache.mkdir(exist_ok=True)
    env = dict(os.environ, PATH=f"{bin_dir}{os.pathsep}{os.environ['PATH']}", CI_RECORD=str(record),
               FAKE_PYTEST_RC=str(pytest_rc), FAKE_PIP_RC=str(pip_rc), NUMBA_CACHE_DIR=str(old_cache),
               TMPDIR=str(tmp_path))
    p = subprocess.run(["bash", str(SCRIPT)], env=env, capture_output=True, text=True, timeout=60)
    lines = record.read_text().splitlines() if record.exists() else []
    return p, lines, old_cache


@pytest.mark.parametrize("pytest_rc, expected", ((0, 0), (1, 1), (2, 2), (5, 1)))
def test_ci_runs_pytest_with_a_fresh_numba_cache(tmp_path, pytest_rc, expected):
    p, lines, old_cache = run_ci(tmp_path, pytest_rc)
    assert p.returncode == expected
    assert ("pytest collected no tests" in p.stderr) == (pytest_rc == 5)
    assert lines[0] == "pip install .[test]"
    assert lines[1] == "python -m pytest -n 2 --dist loadfile"
    cache = Path(lines[2].removeprefix("cache="))
    assert lines[3] == "fresh"
    # a new directory (not the caller's NUMBA_CACHE_DIR), gone after the run
    assert cache != old_cache and cache.parent == tmp_path
    assert not cache.exists()
    assert old_cache.is_dir()


def test_ci_stops_when_the_install_fails(tmp_path):
    p, lines, _ = run_ci(tmp_path, 0, pip_rc=3)
    assert p.returncode == 3
    assert lines == ["pip install .[test]"]
    assert not [d for d in tmp_path.iterdir() if d.name.startswith("localsmooth-numba")]
