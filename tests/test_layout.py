"""The package's layers import one way, and no module takes another's private names.

Layers, bottom first: definitions (cells, options, errors, geometry, numba settings);
the mesh model, the cell incidences and numbering, the metric and the run's records; topology; the solver; the driver; the
edges (io, plot, cli, Gmsh, generators, the reference solver, the public surface).
A module may import from its own layer and the ones below it, never from above.
"""

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "localsmooth"

LAYERS = [
    {"_jit", "_files", "cells", "options", "errors", "geometry"},
    {"mesh", "metric", "result", "orientation", "incidence", "numbering"},
    {"topology"},
    {"solve"},
    {"driver", "distributed"},
    {"global_newton", "io", "plot", "cli", "gmsh_model", "generate", "warmup", "ahead", "vtu", "__init__", "__main__"},
]


def _layer(parts):
    head = parts[0]
    for k, names in enumerate(LAYERS):
        if head in names:
            return k
    raise AssertionError(f"module {'.'.join(parts)} has no layer")


def _modules():
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG).with_suffix("").parts
        yield path, rel


def _imports(path, rel):
    """(imported module parts within the package, imported names) of every import."""
    tree = ast.parse(path.read_text())
    pkg = list(rel[:-1]) if rel[-1] != "__init__" else list(rel[:-1])
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[: len(pkg) - (node.level - 1)] if node.level > 1 else pkg
                mod = base + (node.module.split(".") if node.module else [])
            elif node.module and node.module.split(".")[0] == "localsmooth":
                mod = node.module.split(".")[1:]
            else:
                continue
            names = [a.name for a in node.names]
            if not mod:  # from . import x: x is a module of the package (or __version__)
                for n in names:
                    yield ([n], []) if not n.startswith("__") else (["__init__"], [])
            else:
                yield mod, names
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "localsmooth":
                    yield a.name.split(".")[1:] or ["__init__"], []


@pytest.mark.parametrize("path,rel", list(_modules()), ids=lambda v: "/".join(v) if isinstance(v, tuple) else "")
def test_imports_point_down(path, rel):
    own = _layer(rel)
    for mod, names in _imports(path, rel):
        if not mod:
            continue
        assert _layer(mod) <= own, f"{'.'.join(rel)} imports {'.'.join(mod)} from a higher layer"


@pytest.mark.parametrize("path,rel", list(_modules()), ids=lambda v: "/".join(v) if isinstance(v, tuple) else "")
def test_no_private_names_taken_from_other_modules(path, rel):
    for mod, names in _imports(path, rel):
        private = [n for n in names if n.startswith("_") and n != "__version__"]
        assert not private, f"{'.'.join(rel)} takes {private} from {'.'.join(mod)}"


def test_the_old_layers_are_gone():
    for old in ("solve/kernels.py", "solve/driver.py", "solve/multilevel.py", "quality.py", "metric/cells.py",
                "reference.py"):
        assert not (PKG / old).exists(), old


def test_code_cites_only_documents_in_the_repository():
    root = PKG.parent
    for path in PKG.rglob("*.py"):
        text = path.read_text()
        assert "DESIGN.md" not in text, path
        if "docs/design.md" in text:
            assert (root / "docs" / "design.md").exists()
