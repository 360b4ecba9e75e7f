"""Command-line interface: ``localsmooth smooth|quality|demo``.

Exit codes: 0 success (also when ``--max-iterations`` is reached: that is reported), 1
unexpected internal error, 2 usage error, 3 unreadable input file, 4 invalid input
mesh (empty, bad indices, non-finite coordinates, unsupported cell types, inverted
cells with ``--untangle never``), 5 output cannot be written, 6 the mesh could not
be untangled (the best iterate is written; ``--allow-invalid`` makes this 0), 130
stopped by Ctrl-C.
Every output path is checked before the input is read: an output that is the input
(OUT only with ``--overwrite``) or two outputs naming one file are usage errors, a
missing or unwritable folder exit 5. Files are written whole or not at all
(:func:`localsmooth.io.replacing`). The first Ctrl-C stops the run after the iteration
in progress and the outputs are written for that state; while reading or setting up,
it stops once that is done, writing nothing. A second Ctrl-C stops at once: files not
yet complete are not written.
An internal error prints one line naming the exception; with ``LOCALSMOOTH_DEBUG=1``
in the environment its traceback too.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import math
import os
import signal
import sys
import threading
import time
import warnings

from .options import BOUNDARY, CRITERIA, CYCLES, FIELDS, HEX_RULES, UNTANGLE, Options
from .options import DEFAULTS as D

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_USAGE = 2
EXIT_READ = 3
EXIT_INVALID = 4
EXIT_WRITE = 5
EXIT_TANGLED = 6
EXIT_INTERRUPTED = 130

#: environment variable that makes an internal error print its traceback
DEBUG_ENV = "LOCALSMOOTH_DEBUG"


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # usage errors exit with EXIT_USAGE and a short message
        self.print_usage(sys.stderr)
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def _theta(text):
    v = float(text)
    if not 0.0 <= v < 1.0:
        raise argparse.ArgumentTypeError("theta must lie in [0, 1)")
    return v


def _int_at_least(text, low):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got {text!r}") from None
    if v < low:
        raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got {v}")
    return v


def _positive_int(text):
    return _int_at_least(text, 1)


def _non_negative_int(text):
    return _int_at_least(text, 0)


def _levels(text):
    if text == "auto":
        return text
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError("must be 'auto' or an integer >= 1") from None
    if v < 1:
        raise argparse.ArgumentTypeError("must be 'auto' or an integer >= 1")
    return v


def _target(text):
    if text in ("mean", "initial"):
        return text
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError("target must be 'mean', 'initial' or a positive number") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError("a target size must be positive and finite")
    return v


def _tolerance(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (v >= 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError("a tolerance must be a finite number >= 0")
    return v


def _geometry(text):
    from .geometry import parse

    try:
        return parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _angle(text):
    v = float(text)
    if not 0.0 < v < 180.0:
        raise argparse.ArgumentTypeError("the feature angle must lie in (0, 180) degrees")
    return v


def _add_boundary_options(p):
    p.add_argument("--boundary", choices=BOUNDARY, default=D.boundary,
                   help=f"boundary nodes stay (fixed) or slide along the original boundary (default {D.boundary})")
    p.add_argument("--feature-angle", type=_angle, default=D.feature_angle,
                   help=f"degrees above which the boundary has a corner (2D) or a ridge (3D); default {D.feature_angle:g}")
    p.add_argument("--geometry", type=_geometry, action="append", default=[], metavar="SHAPE",
                   help="analytic shape that the boundary nodes lying on it slide on exactly, e.g. "
                        "circle:0,0,1 | line:px,py,dx,dy | plane:px,py,pz,nx,ny,nz | sphere:cx,cy,cz,r | "
                        "cylinder:px,py,pz,ax,ay,az,r (repeatable)")


def _add_metric_options(p):
    p.add_argument("--theta", type=_theta, default=D.theta,
                   help=f"weight of the dilation (size) term, in [0, 1) (default {D.theta})")
    p.add_argument("--target", type=_target, default=D.target,
                   help="target cell size: 'mean' (global mean), 'initial' (each cell's own, keeps grading) or a "
                        f"number (default {D.target})")
    p.add_argument("--hex-rule", choices=HEX_RULES, default=D.hex_rule,
                   help=f"hexahedron quadrature: 8 corners or the 64-matrix bound rule (default {D.hex_rule})")


_LOSSY_HELP = ("write even if the output format cannot hold all of the mesh (cell types, point or cell data), "
               "leaving that out; without it such a write is refused with exit code 5")


def _add_compression_option(p):
    from .io import AUTO_COMPRESS_MAX_CELLS, COMPRESSIONS

    p.add_argument("--compression", choices=COMPRESSIONS, default="auto",
                   help="compression of VTU (none, zlib, lzma) and XDMF (none, zlib) output; auto: zlib up to "
                        f"{AUTO_COMPRESS_MAX_CELLS} cells, none above, where zlib takes longer than the smoothing "
                        "(default auto)")


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = _Parser(prog="localsmooth", description="Node-local variational mesh smoothing (Branets-Carey metric).")
    parser.add_argument("--version", action="version", version=f"localsmooth {__version__}")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)
    sub.required = True

    p = sub.add_parser("smooth", help="smooth a mesh file and write the result")
    p.add_argument("input", help="input mesh (any format meshio reads)")
    p.add_argument("output", help="output mesh (format from the extension)")
    _add_metric_options(p)
    p.add_argument("--max-iterations", "--max-sweeps", dest="max_iterations", type=_non_negative_int,
                   default=D.max_iterations,
                   help="maximum number of iterations, each one fine sweep or one multilevel cycle "
                        f"(default {D.max_iterations}; 0 only reports the quality; --max-sweeps is its old name)")
    p.add_argument("--tol", type=_tolerance, default=D.tol,
                   help="stop when Q_min changes less than this between iterations "
                        f"(default {D.tol:g}; 0 runs --max-iterations iterations)")
    p.add_argument("--energy-tol", type=_tolerance, default=D.energy_tol,
                   help=f"relative I_h decrease below which the energy rule holds (default {D.energy_tol:g})")
    p.add_argument("--criterion", choices=CRITERIA, default=D.criterion,
                   help=f"stopping rule: Q_min change (paper), relative I_h change, or both (default {D.criterion})")
    p.add_argument("--threads", type=_positive_int, default=D.threads,
                   help="number of threads (default: all cores; under mpiexec, each process its share)")
    p.add_argument("--partition", choices=("blocks", "metis"), default="blocks",
                   help="under mpiexec: share the sweep's blocks out as runs of the space-filling order (blocks, "
                        "default) or by METIS (needs pymetis); the result is the same")
    p.add_argument("--history", metavar="FILE.csv", help="write the monitor's history as CSV, one row per iteration")
    p.add_argument("--plot", metavar="FILE.png", help="write a before/after figure")
    p.add_argument("--steps", metavar="PATTERN",
                   help="write the mesh after every iteration, e.g. out_{:03d}.vtu (any meshio format)")
    _add_boundary_options(p)
    p.add_argument("--untangle", choices=UNTANGLE, default=D.untangle,
                   help="untangle folded input first (auto), always start with the penalised "
                        f"functional, or refuse folded input (never); default {D.untangle}")
    p.add_argument("--max-untangle-iterations", "--max-untangle-sweeps", dest="max_untangle_iterations",
                   type=_non_negative_int, default=D.max_untangle_iterations,
                   help=f"maximum iterations of the untangle phase (default {D.max_untangle_iterations}; "
                        "--max-untangle-sweeps is its old name)")
    p.add_argument("--allow-invalid", action="store_true",
                   help="exit 0 even if inverted cells remain (the best iterate is written either way)")
    p.add_argument("--levels", type=_levels, default=D.levels,
                   help="levels of the multilevel cycle: 'auto' (coarse levels join when the fine "
                        "sweeps stall or the mesh is folded), 1 (single-level sweeps) or at most N levels "
                        f"(default {D.levels})")
    p.add_argument("--cycle", choices=CYCLES, default=D.cycle,
                   help=f"visit the coarse levels that pay (adaptive) or every level in every cycle (default {D.cycle})")
    p.add_argument("--overwrite", action="store_true",
                   help="allow OUTPUT to be the input file (never --history, --plot or --steps)")
    p.add_argument("--allow-lossy", action="store_true", help=_LOSSY_HELP)
    _add_compression_option(p)
    p.add_argument("-q", "--quiet", action="store_true", help="no per-iteration progress lines")

    q = sub.add_parser("quality", help="print the quality report of a mesh file")
    q.add_argument("input")
    _add_metric_options(q)
    _add_boundary_options(q)
    q.add_argument("--plot", metavar="FILE.png", help="write a histogram of the cell quality")
    q.add_argument("--write", metavar="OUT", help="write the mesh with quality cell data")
    q.add_argument("--allow-lossy", action="store_true", help=_LOSSY_HELP)
    _add_compression_option(q)

    c = sub.add_parser("compile", help="compile the kernels ahead of time (for images and CI)",
                       description="Compile the numba kernels now, so that later runs load them from the cache. "
                                   "Each kernel is compiled once per machine and Python environment.")
    which = c.add_mutually_exclusive_group()
    which.add_argument("--all", action="store_true", help="every cell family (the default)")
    which.add_argument("--cells", nargs="+", metavar="TYPE",
                       help="only what meshes of these cell types need: triangle, quad, tetra, hexahedron, wedge, "
                            "pyramid (two types of one dimension add the mixed kernels)")
    c.add_argument("--no-multilevel", action="store_true", help="leave out the multilevel kernels")
    c.add_argument("-j", "--jobs", type=_positive_int, default=1,
                   help="processes that compile at once, each a share of the steps (default 1; "
                        "the cores of the machine pay, e.g. 2 on two cores)")
    c.add_argument("-q", "--quiet", action="store_true", help="only the total")
    c.add_argument("--units", help=argparse.SUPPRESS)  # a process of --jobs: its share (warmup.work_units)

    d = sub.add_parser("demo", help="smooth the bundled demo mesh")
    d.add_argument("--out-dir", default="localsmooth-demo", help="where to write the results (default ./localsmooth-demo)")
    d.add_argument("-q", "--quiet", action="store_true")
    return parser


#: seconds without a finished iteration after which ``smooth`` and ``demo`` say why they wait
SLOW_START_S = 5.0
SLOW_START_TEXT = ("no iteration has finished yet: numba is compiling the kernels this mesh needs, once per machine "
                   "(later runs load them from the cache; 'localsmooth compile' compiles them ahead of time)")


class _SlowStart:
    """Prints :data:`SLOW_START_TEXT` to ``out`` once, from a timer thread, unless
    :meth:`first_iteration` is called within :data:`SLOW_START_S` seconds of
    :meth:`start`; after the notice or the first iteration, until :meth:`cancel`, a line
    for each kernel that numba starts to compile (``(compiling NAME)``; the one in
    progress when the notice came is named with it), so that an iteration that waits
    for the multilevel kernels says so too."""

    def __init__(self, out, ahead=None):
        import threading

        self._out = out
        self._ahead = ahead  # the second process compiling the multilevel kernels, or None
        self._timer = threading.Timer(SLOW_START_S, self._say)
        self._timer.daemon = True
        self._lock = threading.Lock()
        self._said = False
        self._depth = 0
        self._current = None
        self._listener = None

    def _say(self):
        with self._lock:
            if self._said is not False:  # cancelled, or the first iteration came, meanwhile
                return
            self._said = True
            print(f"({SLOW_START_TEXT})", file=self._out, flush=True)
            if self._ahead is not None and self._ahead.running:
                print("(a second process compiles the multilevel kernels meanwhile)", file=self._out, flush=True)
            if self._current is not None:
                print(f"(compiling {self._current})", file=self._out, flush=True)

    def _compiling(self, name):
        with self._lock:
            self._current = name
            if self._said:
                print(f"(compiling {name})", file=self._out, flush=True)

    def start(self):
        from numba.core import event

        watch = self

        class Listener(event.Listener):  # kernels compile in this thread, one at a time
            def on_start(self, ev):
                watch._depth += 1
                if watch._depth == 1:
                    fn = getattr(ev.data.get("dispatcher"), "py_func", None)
                    watch._compiling(getattr(fn, "__name__", "a kernel"))

            def on_end(self, ev):
                watch._depth -= 1

        self._listener = Listener()
        event.register("numba:compile", self._listener)
        self._timer.start()
        return self

    def waiting(self):
        """Say that the run now waits for the second process (if it still runs)."""
        with self._lock:
            if self._said and self._ahead is not None and self._ahead.running:
                print("(waiting for the multilevel kernels from the second process)", file=self._out, flush=True)

    def first_iteration(self):
        self._timer.cancel()
        with self._lock:
            self._said = True  # from now on, name what compiles

    def cancel(self):
        self._timer.cancel()
        with self._lock:
            self._said = None
        if self._listener is not None:
            from numba.core import event

            event.unregister("numba:compile", self._listener)
            self._listener = None


def _progress(out, started=None):
    def cb(rec):
        if started is not None:
            started.first_iteration()
        extra = f"  eps {rec.eps:.3g}" if rec.phase == "untangle" else ""
        if rec.levels > 1:
            extra += f"  levels {rec.levels}"
        if rec.extrapolation:
            extra += f"  extrapolated x{rec.extrapolation:.3g}"
        print(
            f"iteration {rec.iteration:4d} {rec.phase:8s}  Q_min {rec.q_min:.6f}  Q0_min {rec.q0_min:.6f}  "
            f"det_min {rec.det_min:.4g}  inverted {rec.n_inverted}  I_h {rec.energy:.10g}  "
            f"moved {rec.moved}{extra}  {rec.seconds:.3f} s",
            file=out, flush=True,
        )
    return cb


def _report_result(res, out):
    status = "converged" if res.converged else "not converged"
    untangled = ""
    if res.untangle_iterations:
        untangled = f", {res.untangle_iterations} of them untangling"
    print(f"{status} after {res.iterations} iteration(s){untangled}, {res.sweeps} fine sweep(s) "
          f"(stop: {res.reason})", file=out)
    print(res.before.table(res.after), file=out)
    if res.inverted:
        print(f"{res.after.n_inverted_cells} cell(s) are still inverted, first:", file=out)
        for d in res.inverted:
            print(f"  {d}", file=out)


def _step_names(pattern, n):
    """The file names ``pattern.format(k)`` of iterations ``0 .. n``, without repeats."""
    try:
        names = {pattern.format(k): None for k in range(n + 1)}
    except (IndexError, KeyError, ValueError, TypeError):
        raise ValueError(f"--steps {pattern!r}: expected a pattern with one {{}} field, e.g. out_{{:03d}}.vtu") from None
    return list(names)


def _steps_writer(mesh, pattern, allow_lossy=False, compression="auto"):
    """Snapshot callback writing the mesh after each sweep to ``pattern.format(sweep)``."""
    import meshio

    from . import io

    _step_names(pattern, 0)

    def write(k, points):
        io.write(pattern.format(k), meshio.Mesh(points, mesh.cells, point_data=mesh.point_data),
                 allow_lossy=allow_lossy, compression=compression)

    write(0, mesh.points)
    return write


class _Interrupts:
    """SIGINT while a command runs (main thread only): the first Ctrl-C only sets
    :attr:`count`, which the command checks between its steps and the run's callback
    between iterations; the second restores the default handler and raises
    :class:`KeyboardInterrupt`. Raising nothing at the first one keeps the interrupt out
    of the compiled kernels, where it surfaces as a ``SystemError`` of the dispatcher."""

    def __init__(self, err):
        self.err = err
        self.count = 0
        self._old = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handle)
        return self

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)

    def _handle(self, signum, frame):
        self.count += 1
        if self.count == 1:
            print("localsmooth: interrupted: stopping after the step in progress (Ctrl-C again stops at once)",
                  file=self.err, flush=True)
            return
        signal.signal(signal.SIGINT, signal.default_int_handler)
        raise KeyboardInterrupt


def _interrupted(exc) -> bool:
    """Whether ``exc`` is Ctrl-C, or the dispatcher's ``SystemError`` that it caused
    inside a compiled function."""
    return isinstance(exc, KeyboardInterrupt) or (isinstance(exc, SystemError)
                                                  and isinstance(exc.__cause__, KeyboardInterrupt))


def _stopped_in_setup(err) -> int:
    print("localsmooth: interrupted before the first iteration: nothing was written", file=err)
    return EXIT_INTERRUPTED


def _file_key(path, dirs):
    """A name for the file ``path`` that two paths of one file share (symbolic links
    resolved); ``dirs`` caches the folders' real paths."""
    path = os.path.abspath(path)
    folder, name = os.path.split(path)
    if folder not in dirs:
        dirs[folder] = os.path.normcase(os.path.realpath(folder))
    full = os.path.join(dirs[folder], os.path.normcase(name))
    return os.path.realpath(full) if os.path.islink(full) else full


def _check_outputs(source, outputs, err, overwrite=()) -> int | None:
    """Exit code and message if an output of ``outputs`` (``(option, path)`` pairs)
    cannot be written: it is the input ``source`` (except the options in
    ``overwrite``) or another output (usage errors), or its folder is missing or not
    writable (:data:`EXIT_WRITE`); None if they all can."""
    from . import io

    dirs = {}
    src_key = _file_key(source, dirs)
    src_exists = os.path.exists(source)
    seen = {}
    for option, path in outputs:
        key = _file_key(path, dirs)
        same = key == src_key or (src_exists and os.path.exists(path) and os.path.samefile(path, source))
        if same and option not in overwrite:
            hint = "; pass --overwrite to replace it" if option == "OUT" else ""
            print(f"localsmooth: error: {path}: {option} is the input file{hint}", file=err)
            return EXIT_USAGE
        if key in seen and seen[key][0] != option:
            print(f"localsmooth: error: {path}: named by both {seen[key][0]} and {option}", file=err)
            return EXIT_USAGE
        seen.setdefault(key, (option, path))
    for option, path in seen.values():
        why = io.unwritable(path)
        if why:
            print(f"localsmooth: error: {path}: cannot be written ({option}): {why}", file=err)
            return EXIT_WRITE
    return None


def _check_compression(paths, compression, err) -> int | None:
    """:data:`EXIT_USAGE` and a message if a mesh output cannot take ``compression``."""
    from . import io

    for path in paths:
        try:
            io.check_compression(path, compression)
        except io.MeshWriteError as exc:
            print(f"localsmooth: error: {exc}", file=err)
            return EXIT_USAGE
    return None


def _smooth_outputs(args):
    outputs = [("OUT", args.output)]
    if args.history:
        outputs.append(("--history", args.history))
    if args.plot:
        outputs.append(("--plot", args.plot))
    if getattr(args, "steps", None):
        n = args.max_iterations + args.max_untangle_iterations
        outputs += [("--steps", name) for name in _step_names(args.steps, n)]
    return outputs


def _smooth_file(args, out, err, stop=None) -> int:
    from . import io

    stop = stop or _Interrupts(err)
    code = _check_outputs(args.input, _smooth_outputs(args), err, overwrite=("OUT",) if args.overwrite else ())
    if code is None:
        code = _check_compression([args.output] + ([args.steps] if getattr(args, "steps", None) else []),
                                  args.compression, err)
    if code is not None:
        return code
    t_read = time.perf_counter()
    mesh = io.read(args.input)
    if stop.count:
        return _stopped_in_setup(err)
    t0 = time.perf_counter()
    ahead = _compile_ahead(args, mesh)
    started = None if args.quiet else _SlowStart(err, ahead).start()
    try:
        return _smooth_mesh(args, mesh, t0, started, out, err, stop, read_s=t0 - t_read, ahead=ahead)
    finally:
        if started is not None:
            started.cancel()
        if ahead is not None:
            ahead.close()


def _compile_ahead(args, mesh):
    """The second process compiling the multilevel kernels of this run, if it may need
    them and the cache does not hold them (:mod:`localsmooth.ahead`), or ``None``."""
    from . import ahead

    types = [b.type for b in mesh.cells]
    n = sum(len(b.data) for b in mesh.cells if b.type in ahead.CELL_TYPES)
    return ahead.start(types, n, getattr(args, "levels", "auto"), getattr(args, "target", "mean"),
                       distributed=_WORLD.comm is not None)


def _phase_line(timings) -> str:
    """The per-phase wall times of a run, as the summary prints them."""
    names = (("read", "read"), ("setup", "set-up"), ("before", "report before"), ("iterations", "smoothing"),
             ("hierarchy", "multilevel set-up"), ("after", "report after"), ("write", "write"))
    parts = [f"{label} {timings[k]:.2f} s" for k, label in names if k in timings and (k != "hierarchy" or timings[k])]
    return "time: " + ", ".join(parts) + f"; total {sum(timings.values()):.2f} s"


def _smooth_mesh(args, mesh, t0, started, out, err, stop, read_s=0.0, ahead=None) -> int:
    from .driver import Smoother

    opts = Options(**{f: getattr(args, f) for f in FIELDS if hasattr(args, f)})
    world = _WORLD.comm
    if world is not None:
        _WORLD.start()
    dist = {} if world is None else {"comm": world, "partition": getattr(args, "partition", "blocks")}
    try:
        sm = Smoother(mesh, name=args.input, geometry=args.geometry, options=opts, **dist)
    except BaseException as exc:
        _WORLD.told(exc)
        raise
    if stop.count:
        _WORLD.cancel("interrupted")
        return _stopped_in_setup(err)
    sm._result_shares_input = True  # the input mesh is only read from here on
    if ahead is not None:
        def before_hierarchy():
            if started is not None:
                started.waiting()
            ahead.wait(stop=lambda: stop.count > 0)  # a Ctrl-C: stop waiting, finish the cycle

        sm._before_hierarchy = before_hierarchy
    try:
        return _run_and_write(args, mesh, sm, opts, t0, started, out, err, stop, read_s)
    except BaseException as exc:
        _WORLD.told(exc)
        raise


def _run_and_write(args, mesh, sm, opts, t0, started, out, err, stop, read_s) -> int:
    from . import io
    from .plot import before_after

    world = _WORLD.comm
    procs = f", {world.Get_size()} processes" if world is not None else ""
    print(f"{args.input}: {sm.model.n_points} points, {sm.model.n_cells} cells "
          f"({', '.join(sorted({b.cell_type for b in sm.model.blocks}))}), {int(sm.free.sum())} free nodes, "
          f"{sm.n_colours} colours{procs}; theta={opts.theta} target={opts.target} "
          f"max_iterations={opts.max_iterations} tol={opts.tol} criterion={opts.criterion} "
          f"boundary={opts.boundary}", file=out)
    try:
        snapshot = (_steps_writer(mesh, args.steps, args.allow_lossy, args.compression)
                    if getattr(args, "steps", None) else None)
    except BaseException:
        _WORLD.cancel("the --steps writer failed")
        raise
    progress = None if args.quiet else _progress(err, started)

    def callback(rec):
        if progress is not None:
            progress(rec)
        return not stop.count  # False: a Ctrl-C came, stop after this iteration

    res = sm.smooth(callback=callback, snapshot=snapshot)
    _WORLD.done = True
    if stop.count > 1:  # the second Ctrl-C came in the run: stop at once
        raise KeyboardInterrupt
    if stop.count and res.reason == "callback":
        res = dataclasses.replace(res, reason="interrupted")
    _report_result(res, out)
    _note_kept_cell_data(args.input, mesh, err)
    t_write = time.perf_counter()
    io.write(args.output, res.mesh, overwrite_input=None if args.overwrite else args.input,
             allow_lossy=args.allow_lossy, compression=args.compression)
    now = time.perf_counter()
    print(f"wrote {args.output} ({now - t0:.2f} s)", file=out)
    print(_phase_line({"read": read_s, **res.timings, "write": now - t_write}), file=out)
    if args.history:
        res.write_history(args.history)
        print(f"wrote {args.history}", file=out)
    if args.plot:
        before_after(res, args.plot, title=os.path.basename(args.input))
        print(f"wrote {args.plot}", file=out)
    if stop.count or res.reason == "interrupted":
        last = res.history[-1]
        state = ("the best iterate of the untangle phase" if last.phase == "untangle"
                 else f"the state after iteration {last.iteration}")
        print(f"localsmooth: interrupted: the files written hold {state}", file=err)
        return EXIT_INTERRUPTED
    if not res.valid:
        print(f"localsmooth: {args.input}: could not untangle the mesh: {res.after.n_inverted_cells} cell(s) "
              f"remain inverted (input: {res.before.n_inverted_cells}); the best iterate was written",
              file=err)
        return EXIT_OK if args.allow_invalid else EXIT_TANGLED
    return EXIT_OK


def _note_kept_cell_data(name, mesh, err):
    from . import io

    taken = [k for k in io.QUALITY_DATA if k in mesh.cell_data]
    if taken:
        print(f"localsmooth: note: {name} has cell data of its own named {', '.join(taken)}: kept as it is; "
              f"localsmooth's is written as {', '.join(io.OWN_PREFIX + k for k in taken)}", file=err)


def _quality_file(args, out, err, stop=None) -> int:
    from . import io
    from .driver import Smoother
    from .mesh import result_mesh

    stop = stop or _Interrupts(err)
    outputs = [(option, path) for option, path in (("--write", args.write), ("--plot", args.plot)) if path]
    code = _check_outputs(args.input, outputs, err)
    if code is None and args.write:
        code = _check_compression([args.write], args.compression, err)
    if code is not None:
        return code
    mesh = io.read(args.input)
    sm = Smoother(mesh, hex_rule=args.hex_rule, name=args.input, boundary=args.boundary,
                  feature_angle=args.feature_angle, geometry=args.geometry)
    rep = sm.quality(theta=args.theta, target=args.target)
    if stop.count:
        return _stopped_in_setup(err)
    print(f"{args.input}: {sm.model.n_points} points", file=out)
    print(rep.table(), file=out)
    if args.plot:
        from .plot import file_figure, plot_histogram

        fig = file_figure()
        plot_histogram(rep, [os.path.basename(args.input)], ax=fig.subplots())
        with io.replacing(args.plot) as tmp:
            fig.savefig(tmp, dpi=110)
        print(f"wrote {args.plot}", file=out)
    if args.write:  # the mesh as smooth writes it, with the input's points
        out_mesh = result_mesh(sm.model, mesh.points, rep)
        io.keep_input_cell_data(out_mesh, mesh)
        _note_kept_cell_data(args.input, mesh, err)
        io.write(args.write, out_mesh, overwrite_input=args.input, allow_lossy=args.allow_lossy,
                 compression=args.compression)
        print(f"wrote {args.write}", file=out)
    if stop.count:
        print("localsmooth: interrupted: the files were written all the same", file=err)
        return EXIT_INTERRUPTED
    return EXIT_OK


def demo_path() -> str:
    """Path of the bundled demo mesh."""
    return os.path.join(os.path.dirname(__file__), "data", "demo.vtu")


def _demo(args, out, err, stop=None) -> int:
    os.makedirs(args.out_dir, exist_ok=True)
    ns = build_parser().parse_args(["smooth", demo_path(), os.path.join(args.out_dir, "demo_smoothed.vtu"),
                                    "--history", os.path.join(args.out_dir, "demo_history.csv"),
                                    "--plot", os.path.join(args.out_dir, "demo.png")] + (["-q"] if args.quiet else []))
    return _smooth_file(ns, out, err, stop)


def _compile(args, out, err, stop=None) -> int:
    import time

    from . import warmup

    if args.units is not None:  # one process of --jobs: a line per step for the parent
        def line(step):
            print(f"STEP\t{step.name}\t{step.seconds!r}\t{step.compiled}", file=out, flush=True)

        warmup.run_units(args.units.split(","), report=line)
        return EXIT_OK
    fams = None if args.cells is None else warmup.families_for(args.cells)

    def report(step):
        if not args.quiet:
            how = f"compiled ({step.compiled} function(s))" if step.compiled else "loaded from the cache"
            print(f"  {step.name:44s} {step.seconds:7.1f} s  {how}", file=out, flush=True)

    t0 = time.perf_counter()
    units = warmup.work_units(fams, multilevel=not args.no_multilevel)
    groups = warmup.share_units(units, args.jobs) if units else []
    how = f" ({len(groups)} processes)" if len(groups) > 1 else ""
    print(f"compiling the kernels into {warmup.cache_location()}{how}", file=out, flush=True)
    if len(groups) > 1:
        steps = _compile_in_processes(groups, report, err)
        if steps is None:
            return EXIT_INTERNAL
    else:
        steps = warmup.run_units(units, report=report)
    n = sum(1 for s in steps if s.compiled)
    print(f"done in {time.perf_counter() - t0:.1f} s: {n} of {len(steps)} step(s) compiled, "
          f"the others loaded from the cache", file=out)
    return EXIT_OK


def _compile_in_processes(groups, report, err):
    """``localsmooth compile --jobs``: one process per group of units, their steps
    reported as they finish; the steps, or ``None`` if a process failed (its error
    printed)."""
    import queue
    import subprocess
    import threading

    from .warmup import Step

    import tempfile

    lines: queue.Queue = queue.Queue()
    logs = [tempfile.TemporaryFile(mode="w+") for _ in groups]  # their errors (a pipe could fill up)
    procs = [subprocess.Popen([sys.executable, "-m", "localsmooth", "compile", "--units", ",".join(g)],
                              stdout=subprocess.PIPE, stderr=log, text=True) for g, log in zip(groups, logs)]

    def pump(k, proc):
        for ln in proc.stdout:
            lines.put((k, ln))
        lines.put((k, None))

    threads = [threading.Thread(target=pump, args=(k, p), daemon=True) for k, p in enumerate(procs)]
    for t in threads:
        t.start()
    steps, open_ = [], len(procs)
    try:
        while open_:
            k, ln = lines.get()
            if ln is None:
                open_ -= 1
            elif ln.startswith("STEP\t"):
                _, name, seconds, compiled = ln.rstrip("\n").split("\t")
                step = Step(name, float(seconds), int(compiled))
                steps.append(step)
                report(step)
        failed = [(p, p.wait()) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    bad = False
    for (p, code), log in zip(failed, logs):
        if code != 0:
            bad = True
            log.seek(0)
            print(f"localsmooth: error: a compiling process exited {code}: {log.read()[-2000:]}", file=err)
        log.close()
    return None if bad else steps


#: the environment variables by which MPI launchers (MPICH's and Intel's Hydra, Open MPI,
#: MVAPICH) tell a process how many processes run
MPI_SIZE_VARIABLES = ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "MV2_COMM_WORLD_SIZE")


class _World:
    """The processes of a command launched by ``mpiexec -n N`` (N > 1): ``smooth`` and
    ``demo`` run distributed (process 0 reads, reports and writes; the others smooth
    their pieces), every other command runs on process 0 alone. Process 0 tells the
    others whether the run starts (``start``) or the command ended before it
    (``finish``), so that no process waits for a run that never comes."""

    def __init__(self):
        self.comm = None
        self.started = self.done = False

    def join(self, command: str) -> None:
        self.comm, self.started, self.done = None, False, False
        self.together = command in ("smooth", "demo")  # the commands the processes run together
        size = next((os.environ[v] for v in MPI_SIZE_VARIABLES if v in os.environ), "1")
        if not size.isdigit() or int(size) <= 1:
            return
        try:
            from mpi4py import MPI
        except ImportError:
            raise ValueError(f"launched as one of {size} MPI processes, but mpi4py is not installed: "
                             "pip install 'localsmooth[mpi]'") from None
        self.comm = MPI.COMM_WORLD

    def start(self) -> None:
        self.started = True
        self.comm.bcast(("go", None), root=0)

    def cancel(self, why: str) -> None:
        """Process 0 stops between the set-up and the run."""
        if self.comm is not None:
            from .distributed import cancel_run

            cancel_run(self.comm, why)
            self.done = True

    def finish(self, code: int) -> None:
        if self.comm is None or self.comm.Get_rank() != 0 or not self.together:
            return
        if not self.started:
            self.comm.bcast(("stop", code), root=0)
        elif not self.done:  # process 0 stopped in the midst of the run: the others wait in it
            self.comm.Abort(code or EXIT_INTERNAL)

    def told(self, exc) -> None:
        """Process 0's error ``exc`` ends the command: if the other processes already know
        (``told_processes``, set by the distributed smoother), they stop on their own."""
        if getattr(exc, "told_processes", False):
            self.done = True

    def work(self, args) -> int:
        """A process other than 0: its share of the run process 0 starts, if it does."""
        from .distributed import DistributedSetupError
        from .driver import Smoother

        if args.command not in ("smooth", "demo"):
            return EXIT_OK
        status, code = self.comm.bcast(None, root=0)
        if status != "go":
            return code
        try:
            Smoother(None, comm=self.comm).smooth()
        except DistributedSetupError:
            return EXIT_OK  # process 0 says why, and its exit code is the command's
        except KeyboardInterrupt:
            raise
        except BaseException as exc:  # this process failed in the run: the others would wait for it
            print(f"localsmooth: process {self.comm.Get_rank()}: internal error: {type(exc).__name__}: {exc}",
                  file=sys.stderr, flush=True)
            self.comm.Abort(EXIT_INTERNAL)
        return EXIT_OK


_WORLD = _World()


def main(argv=None, *, out=None, err=None) -> int:
    """Run the CLI; returns the exit code (tests call this in-process)."""
    code = EXIT_INTERNAL
    try:
        code = _main(argv, out=out, err=err)
    finally:
        _WORLD.finish(code)
    return code


def _main(argv=None, *, out=None, err=None) -> int:
    from .errors import InvalidMeshError, MeshReadError, MeshWriteError

    out = out or sys.stdout
    err = err or sys.stderr
    import contextlib

    parser = build_parser()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            args = parser.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code) if exc.code is not None else EXIT_OK
    handlers = {"smooth": _smooth_file, "quality": _quality_file, "demo": _demo, "compile": _compile}
    # most specific first: InvalidMeshError is also a ValueError
    codes = ((MeshReadError, EXIT_READ), (InvalidMeshError, EXIT_INVALID), (MeshWriteError, EXIT_WRITE),
             (ValueError, EXIT_USAGE))
    stop = _Interrupts(err)
    try:
        with stop, warnings.catch_warnings():
            warnings.showwarning = _warning_printer(err)
            _WORLD.join(args.command)
            if _WORLD.comm is not None and _WORLD.comm.Get_rank() != 0:
                return _WORLD.work(args)
            return handlers[args.command](args, out, err, stop)
    except (MeshReadError, MeshWriteError, ValueError) as exc:
        print(f"localsmooth: error: {exc}", file=err)
        return next(code for kind, code in codes if isinstance(exc, kind))
    except BrokenPipeError:  # for main_entry
        raise
    except KeyboardInterrupt:
        return _stopped_at_once(err)
    except Exception as exc:  # a bug: one line, or the traceback too with LOCALSMOOTH_DEBUG set
        if _interrupted(exc):
            return _stopped_at_once(err)
        debug = os.environ.get(DEBUG_ENV, "") not in ("", "0")
        if debug:
            import traceback

            traceback.print_exc(file=err)
        hint = "" if debug else f" (set {DEBUG_ENV}=1 for the traceback)"
        text = str(exc).replace("\n", " ")
        print(f"localsmooth: internal error: {type(exc).__name__}: {text}{hint}", file=err)
        return EXIT_INTERNAL


def _warning_printer(err):
    """``warnings.showwarning`` for a command: the package's own warnings as one line,
    ``localsmooth: warning: ...``, without the source line Python would add (the others
    as Python prints them)."""
    from .errors import LocalsmoothWarning

    default = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, LocalsmoothWarning):
            print(f"localsmooth: warning: {message}", file=err)
        else:
            default(message, category, filename, lineno, file, line)

    return show


def _stopped_at_once(err) -> int:
    print("localsmooth: interrupted: stopped at once; files not yet complete were not written", file=err)
    return EXIT_INTERRUPTED


#: ``mallopt`` parameters of glibc (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4


def keep_freed_memory(environ=None) -> bool:
    """Let the command's process keep the memory its arrays free, for its next arrays
    (glibc only; true if set). By default glibc gives every block over 32 MiB its own
    mapping and returns it to the system when freed, so each new large array is faulted
    in and zeroed page by page again (on 10^6 triangles, one sweep, zeroing fresh pages
    took 15 to 23 % of the command's CPU time). With no blocks mapped apart and no
    trimming of the heap below 2 GiB, freed arrays are reused: that run's page faults
    fell from 96-99 k to 78-79 k; the peak memory can grow by fragmentation (1470 -> 1501
    MB in an 8-record multilevel run). Left as it is where the caller set glibc's malloc
    options (``GLIBC_TUNABLES``, ``MALLOC_*``) or the C library is not glibc."""
    environ = os.environ if environ is None else environ
    if not sys.platform.startswith("linux") or "malloc" in environ.get("GLIBC_TUNABLES", "") \
            or any(k.startswith("MALLOC_") for k in environ):
        return False
    import ctypes

    try:
        libc = ctypes.CDLL(None)
        if not hasattr(libc, "gnu_get_libc_version"):  # musl & co.: mallopt differs or is absent
            return False
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # pragma: no cover - no C library to ask
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return mallopt(_M_MMAP_MAX, 0) == 1 and mallopt(_M_TRIM_THRESHOLD, 2**31 - 1) == 1


def main_entry() -> None:  # pragma: no cover - console script wrapper
    """Console-script entry point."""
    keep_freed_memory()
    try:
        code = main()
        sys.stdout.flush()
    except BrokenPipeError:  # output piped into a command that stopped reading (head)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        code = EXIT_OK
    # the interpreter's collections at exit would walk every object numba made while it
    # loaded the kernels (about 0.2 s); the command has nothing of its own left to free
    gc.freeze()
    sys.exit(code)
