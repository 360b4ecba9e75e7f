"""The version is written once, in ``localsmooth/__init__.py``; the package metadata
takes it from there (``pyproject.toml``: ``dynamic = ["version"]``)."""

import ast
import json
from importlib import metadata
from pathlib import Path
from urllib.parse import unquote, urlparse

import pytest

import localsmooth

ROOT = Path(__file__).resolve().parent.parent


def _pyproject():
    path = ROOT / "pyproject.toml"
    if not path.exists():
        pytest.skip("no pyproject.toml next to the tests")
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        tomllib = pytest.importorskip("tomli")
    with path.open("rb") as f:
        return tomllib.load(f)


def test_pyproject_takes_the_version_from_the_package():
    conf = _pyproject()
    project = conf["project"]
    assert "version" not in project
    assert "version" in project.get("dynamic", [])
    assert conf["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "localsmooth.__version__"}


def test_version_is_a_literal_setuptools_reads_without_importing():
    """setuptools reads ``__version__`` from the source when it is a plain string
    assignment; anything else would import the package (numba, ...) to build it."""
    tree = ast.parse(Path(localsmooth.__file__).read_text())
    values = [node.value for node in tree.body if isinstance(node, ast.Assign)
              and any(isinstance(t, ast.Name) and t.id == "__version__" for t in node.targets)]
    assert len(values) == 1
    assert isinstance(values[0], ast.Constant) and values[0].value == localsmooth.__version__


def test_installed_metadata_has_the_package_version():
    try:
        dist = metadata.distribution("localsmooth")
    except metadata.PackageNotFoundError:
        pytest.skip("localsmooth is not installed: no metadata to compare")
    origin = json.loads(dist.read_text("direct_url.json") or "{}")
    if origin.get("dir_info", {}).get("editable"):
        source = Path(unquote(urlparse(origin["url"]).path)).resolve()
        here = Path(localsmooth.__file__).resolve().parent.parent
        if source != here:
            pytest.skip(f"the installed metadata is that of another checkout ({source})")
    assert dist.version == localsmooth.__version__
