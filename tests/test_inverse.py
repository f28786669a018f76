"""Inverse problem: optax recovers the viscosity from a synthetic trajectory."""

import numpy as np
import pytest
from _experiments import load_experiment

import jaxsph as js

inverse = load_experiment("inverse_viscosity")


@pytest.mark.slow
def test_viscosity_recovered_within_one_percent():
    scene = js.scenes.taylor_green(nx=16, reynolds=100.0, h_over_dx=3.0, dtype=np.float64)
    scene = scene.replace(params=scene.params.replace(dt=2e-3))
    history = inverse.fit_viscosity(scene, 0.01, 0.03, max_iter=50)
    it, misfit, nu = history[-1]
    print(f"nu = {nu:.6g} after {it} L-BFGS iterations, misfit {misfit:.2e}")
    assert misfit < 1e-8  # stopped on the tolerance, not on max_iter
    assert abs(nu / 0.01 - 1.0) < 0.01
