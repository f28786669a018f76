"""Inverse problem: optax recovers the viscosity from a synthetic trajectory, run as a user
runs it (``python experiments/inverse_viscosity.py --quick --out DIR``)."""

import csv
import os
import subprocess
import sys

import pytest

EXPERIMENTS = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "experiments"))


@pytest.mark.slow
def test_viscosity_recovered_within_one_percent(tmp_path):
    """Taylor–Green at nx = 16 (float64, dt = 2e-3): from ν = 0.03 the fit of a trajectory made
    with ν = 0.01 stops on its misfit tolerance with ν within 1 %."""
    subprocess.run([sys.executable, os.path.join(EXPERIMENTS, "inverse_viscosity.py"), "--quick", "--out",
                    str(tmp_path)], check=True)
    with open(tmp_path / "inverse_viscosity.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    last = rows[-1]
    nu, nu_true, misfit = float(last["nu"]), float(last["nu_true"]), float(last["relative_misfit"])
    print(f"nu = {nu:.6g} after {last['iteration']} L-BFGS iterations, misfit {misfit:.2e}")
    assert nu_true == 0.01 and float(rows[0]["nu"]) == pytest.approx(0.03)
    assert misfit < 1e-8  # stopped on the tolerance, not on max_iter
    assert abs(nu / nu_true - 1.0) < 0.01
