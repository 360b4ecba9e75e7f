"""Regenerate every figure of the paper: ``python examples/paper_all.py [OUT_DIR]``.

Writes the PNGs to ``docs/paper/`` and the VTU files to ``OUT_DIR`` (default
``paper-output``). Each ``paper_*.py`` also runs on its own.
"""

from __future__ import annotations

import time

import paper_airfoils
import paper_ball
import paper_halfdisk
import paper_levels
import paper_unfold
import paper_valence
import paper_vshape
from paper_common import out_dir_from_argv

EXAMPLES = (paper_levels, paper_vshape, paper_valence, paper_halfdisk, paper_unfold, paper_airfoils, paper_ball)


def main(out_dir=None):
    out_dir = out_dir or out_dir_from_argv()
    for ex in EXAMPLES:
        t0 = time.perf_counter()
        ex.main(out_dir)
        print(f"{ex.__name__}: {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
