import os
import site

# Before numba starts its OpenMP threads: idle threads sleep instead of spinning. The
# suite runs in two pytest-xdist workers on two cores, each with two threads in its
# parallel kernels; spinning threads of one worker took the cores from the other's
# (two concurrent 10^4-node tetrahedral runs: 31 s each, against 8.4 s with sleeping
# threads and 8.0 s with one thread each). The results do not depend on it.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
# The command line's second process compiling the multilevel kernels ahead
# (localsmooth.ahead) would take a core from the other worker: off, except in the tests
# of it (tests/test_compile.py), which clear this.
os.environ.setdefault("LOCALSMOOTH_COMPILE_AHEAD", "0")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

import localsmooth  # noqa: E402

# The tests' own subprocesses (the command line, other thread counts, MPI) import the copy
# of the package that the tests import: after `pip install .` in a checkout, the tests
# run the checkout's and a child started elsewhere would find the installed copy, whose
# kernels, files of another path, numba compiles and caches a second time (the suite
# from an empty cache: 334 s with the two copies, 281 s with one).
_tested = os.path.dirname(os.path.dirname(os.path.abspath(localsmooth.__file__)))
if _tested not in {os.path.abspath(p) for p in site.getsitepackages() + [site.getusersitepackages()]}:
    # a checkout (an installed copy is what children find anyway, and its folder on
    # PYTHONPATH would come before the standard library)
    os.environ["PYTHONPATH"] = os.pathsep.join(
        [_tested] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])

settings.register_profile(
    "default",
    deadline=None,
    max_examples=int(os.environ.get("LOCALSMOOTH_HYPOTHESIS_EXAMPLES", "25")),
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,
)
settings.load_profile("default")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
