"""The test suite's wall time from an empty numba cache, as CI runs it.

Each configuration runs ``python -m pytest ARGS`` in the checkout (``--root``) with a
fresh, empty ``NUMBA_CACHE_DIR`` (as ``.ci/run`` does), one after another: by default
one process (plain ``pytest``) and two pytest-xdist workers given whole test files
(``-n 2 --dist loadfile``, the README's command). Measured: the wall time of the
pytest process and its summary line (passed, failed, skipped).

Results: ``bench/results/test_suite.{md,json}`` (``--out``).

Usage: ``python bench/test_suite.py [--root PATH] [--config "" "-n 2 --dist loadfile"]``
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)

CONFIGS = ("", "-n 2 --dist loadfile")


def run(root: str, config: str) -> dict:
    cache = tempfile.mkdtemp(prefix="localsmooth-suite-numba-")
    env = dict(os.environ, NUMBA_CACHE_DIR=cache, PYTHONPATH=root)
    t0 = time.perf_counter()
    try:
        r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *config.split()],
                           cwd=root, env=env, capture_output=True, text=True, check=False)
    finally:
        wall = time.perf_counter() - t0
        shutil.rmtree(cache, ignore_errors=True)
    summary = [ln for ln in r.stdout.splitlines() if re.search(r"\d+ (passed|failed)", ln)]
    return dict(config=config or "(one process)", wall_s=wall, exit=r.returncode,
                summary=summary[-1].strip("= ") if summary else r.stdout[-300:])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", default=ROOT)
    ap.add_argument("--config", nargs="+", default=list(CONFIGS), help="pytest arguments of each run")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "test_suite"))
    args = ap.parse_args(argv)
    from end_to_end import _commit
    from sweep_rate import machine

    info = machine()
    root = os.path.abspath(args.root)
    rows = []
    for config in args.config:
        row = dict(run(root, config), commit=_commit(root))
        print(json.dumps(row), flush=True)
        rows.append(row)
    command = "python bench/test_suite.py " + " ".join(sys.argv[1:] if argv is None else argv)
    with open(args.out + ".json", "w") as fh:
        json.dump(dict(machine=info, command=command.strip(), rows=rows), fh, indent=1)
    lines = ["# The test suite from an empty numba cache (bench/test_suite.py)", "",
             f"Machine: {info['cpu']}, {info['cores']} cores; numba {info['numba']}; measured {info['date']}; "
             f"`{command.strip()}`.", "",
             "Each run: `python -m pytest -q ARGS` in the checkout with a fresh, empty `NUMBA_CACHE_DIR`, "
             "the runs one after another.", "",
             "| pytest arguments | commit | wall s | exit | summary |", "|---|---|---:|---:|---|"]
    lines += [f"| `{r['config']}` | {r['commit']} | {r['wall_s']:.0f} | {r['exit']} | {r['summary']} |" for r in rows]
    with open(args.out + ".md", "w") as fh:
        fh.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
