"""A run's multilevel kernels compiled ahead, in a second process, while the run sets up.

On a machine whose numba cache does not hold them yet, a run compiles each kernel the
first time it calls it, one after another on one core: the set-up's, the quality
scan's and the fine sweep's first, then, when the fine sweeps stall and the first
multilevel cycle starts, the hierarchy's and the coarse moves' (about half of the
compile time of such a run). ``localsmooth smooth`` therefore starts a second Python
process (``python -m localsmooth.ahead FAMILY``) right after reading a mesh that may
run cycles: one of at least :data:`localsmooth._jit.PARALLEL_MIN_CELLS` cells (smaller
meshes compile the quicker serial kernels and seldom need cycles), with ``levels``
other than 1, in one process (distributed runs sweep the fine level only), and only if
the cache does not hold the coarse moves of the mesh's coarse family. That process
compiles the hierarchy's kernels and the coarse moves into the cache on the other core
(:func:`localsmooth.warmup.compile_cycle_kernels`, the code ``localsmooth compile``
runs) and exits. The run waits for it before it builds the hierarchy, if a cycle
comes, and then loads those kernels from the cache: the same compiled code, so the
same results. The process is stopped when the run ends first. Set
``LOCALSMOOTH_COMPILE_AHEAD=0`` to turn it off.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

#: the environment variable that turns compiling ahead off (``0``)
ENV = "LOCALSMOOTH_COMPILE_AHEAD"
#: the longest wait for the second process, s (then it is stopped and the run compiles)
WAIT_LIMIT_S = 600.0

_TYPES_2D = ("triangle", "quad")
_TYPES_3D = ("tetra", "hexahedron", "wedge", "pyramid")
#: the meshio cell types that are smoothed
CELL_TYPES = _TYPES_2D + _TYPES_3D


def coarse_family(cell_types, target="mean") -> str | None:
    """The coarse family (``solve.multilevel.coarse.CF_NAMES``) of a mesh with cell
    blocks of the meshio types ``cell_types`` that are smoothed with ``target``: ``'3d'``
    if it has 3D cells, else ``'triangle'`` or ``'quad'`` for one type with one target
    size (the compact paths), ``'2d'`` otherwise; ``None`` if it has none of these types."""
    types = set(cell_types)
    if types & set(_TYPES_3D):
        return "3d"
    two = sorted(types & set(_TYPES_2D))
    if not two:
        return None
    uniform = isinstance(target, (int, float)) or (isinstance(target, str) and target == "mean")
    return two[0] if len(two) == 1 and uniform else "2d"


def cached(family: str) -> bool:
    """Whether the numba cache holds the coarse moves of ``family`` (any compiled
    signature of its colour kernel); true when that cannot be told."""
    from .solve.multilevel.coarse import CF_NAMES, COLOUR_UPDATE

    try:
        return bool(COLOUR_UPDATE[CF_NAMES.index(family)]._cache._cache_file._load_index())
    except Exception:  # numba's cache internals: when in doubt, do not start a process
        return True


def wanted(n_cells: int, levels, distributed: bool) -> bool:
    """Whether a run of ``n_cells`` cells with the ``levels`` option may start cycles
    early enough for compiling ahead to pay (module docstring)."""
    from ._jit import PARALLEL_MIN_CELLS

    if os.environ.get(ENV, "1").strip() == "0" or distributed:
        return False
    if not isinstance(levels, str) and int(levels) == 1:
        return False
    return n_cells >= PARALLEL_MIN_CELLS


class Ahead:
    """The second process compiling the kernels of ``family``'s cycles."""

    def __init__(self, family: str):
        self.family = family
        self.waited_s = 0.0
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "localsmooth.ahead", family],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            start_new_session=True,  # a Ctrl-C at the terminal goes to the run, which stops this process
        )

    @property
    def running(self) -> bool:
        return self._proc.poll() is None

    def wait(self, limit: float = WAIT_LIMIT_S, stop=None) -> bool:
        """Wait until the process has exited: at most ``limit`` seconds, or until
        ``stop()`` is true (a Ctrl-C), and then stop it (the run compiles what it still
        needs itself). Whether it exited on its own, with success."""
        t0 = time.perf_counter()
        stopped = False
        while self._proc.poll() is None:
            if (stop is not None and stop()) or time.perf_counter() - t0 > limit:
                self.close()
                stopped = True
                break
            try:
                self._proc.wait(timeout=0.1)
            except subprocess.TimeoutExpired:
                pass
        self.waited_s += time.perf_counter() - t0
        return not stopped and self._proc.returncode == 0

    def close(self) -> None:
        """Stop the process if it still runs (what it has compiled so far stays cached)."""
        if self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:  # pragma: no cover - a process that ignores SIGTERM
                self._proc.kill()
                self._proc.wait()


def start(cell_types, n_cells: int, levels, target="mean", distributed: bool = False) -> Ahead | None:
    """Start compiling ahead for a mesh of the meshio ``cell_types`` with ``n_cells``
    cells, if :func:`wanted` and the kernels are not cached; the process, or ``None``."""
    if not wanted(n_cells, levels, distributed):
        return None
    family = coarse_family(cell_types, target)
    if family is None or cached(family):
        return None
    try:
        return Ahead(family)
    except OSError:  # no process can be started: the run compiles as before
        return None


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    from .warmup import COARSE_SAMPLE, compile_cycle_kernels

    if len(argv) != 1 or argv[0] not in COARSE_SAMPLE:
        print(f"usage: python -m localsmooth.ahead {{{','.join(COARSE_SAMPLE)}}}", file=sys.stderr)
        return 2
    compile_cycle_kernels(argv[0])
    return 0


if __name__ == "__main__":  # pragma: no cover - run as the second process
    sys.exit(main())
