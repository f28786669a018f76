"""Test configuration: float64 available, shared compiled scenes.

Rank and dtype promotion are not made strict globally, because jax-md's neighbour-list
allocation relies on implicit rank promotion; `test_physics.test_strict_promotion` runs the
library's own right-hand side and step under strict promotion instead.
"""

import dataclasses
import os
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

jax.config.update("jax_enable_x64", True)

import jaxsph as js

PASSED: set[str] = set()
"""The node ids of the tests that passed so far in this process (`pytest_runtest_logreport`)."""


def pytest_runtest_logreport(report):
    if report.when == "call" and report.passed:
        PASSED.add(report.nodeid)


@pytest.fixture(scope="session")
def tgv_small():
    """A coarse Taylor–Green scene (nx = 16, float64) shared by the runner tests."""
    return js.scenes.taylor_green(nx=16, reynolds=100.0, h_over_dx=3.0, dtype=np.float64)


@pytest.fixture(scope="session")
def tg_tiny():
    """The smallest Taylor–Green scene (nx = 8, h = 2·dx, float32) for checks of the input."""
    return js.scenes.taylor_green(nx=8, reynolds=100.0, h_over_dx=2.0)


NEIGHBORS = js.NeighborConfig(skin=0.25, capacity_multiplier=1.5)
"""A list with a wider skin and more head-room than the default, for tests whose particles
move far between rebuilds."""


def rhs_at_start(scene, model=None, params=None):
    """The right-hand side of ``model`` (default the scene's) at the scene's initial state,
    every row evaluated."""
    sim = js.make_simulation(scene if model is None else scene.replace(model=model))
    return dataclasses.replace(sim, blocks=None).derivatives(scene.state, params or scene.params)


def term_acceleration(scene, neighbors=None, **off):
    """The acceleration of a term alone at the scene's initial state: that of the scene's
    Model less that of the Model with the options ``off`` (``viscosity="none"``, ...),
    on one list."""
    sim = js.make_simulation(scene, neighbors)
    bare = js.make_simulation(scene.replace(model=scene.model.replace(**off)), neighbors)
    nbrs = sim.allocate(scene.state.x)
    state, params = scene.state, scene.params
    return np.asarray(sim.derivatives(state, params, nbrs).acc - bare.derivatives(state, params, nbrs).acc)


def dtype_tol(dtype):
    """Relative tolerance for comparing computations in ``dtype``."""
    return 1e-4 if np.dtype(dtype) == np.float32 else 1e-10


def kill_when(args, ready, timeout: float = 240.0):
    """Start ``python args...`` (on the CPU), SIGKILL it as soon as ``ready()`` holds, and
    assert that it was still running then (so that the kill interrupted it)."""
    proc = subprocess.Popen([sys.executable, *map(str, args)], env=dict(os.environ, JAX_PLATFORMS="cpu"))
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None and not ready():
        time.sleep(0.1)
    assert proc.poll() is None, "the run ended before it could be interrupted"
    proc.send_signal(signal.SIGKILL)
    proc.wait()


def run_python(args) -> int:
    """Run ``python args...`` to its end on the CPU; its exit status."""
    return subprocess.run([sys.executable, *map(str, args)], env=dict(os.environ, JAX_PLATFORMS="cpu")).returncode
