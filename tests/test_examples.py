"""The examples compute at import/function level; their claims are checked here."""

import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "examples"))

import gallery  # noqa: E402
import generator_loop  # noqa: E402


@pytest.fixture(scope="module")
def results():
    return gallery.compute()


def test_theta_trades_shape_for_size(results):
    q02, spread02 = results["theta"][0.2]
    q08, spread08 = results["theta"][0.8]
    # more weight on size control: less dilation around the valence-3 nodes
    assert spread08 < spread02
    assert q02 > 0.5 and q08 > 0.5


def test_target_initial_keeps_the_grading(results):
    _, spread_mean = results["target"]["mean"]
    _, spread_init = results["target"]["initial"]
    assert spread_init > 1.3 * spread_mean


def test_generator_loop_relaxation_helps():
    raw, smooth = generator_loop.run(n=16, steps=4)
    assert all(s >= r for r, s in zip(raw, smooth))
    assert smooth[-1] > raw[-1] + 0.1
