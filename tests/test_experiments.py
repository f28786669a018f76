"""The quick modes of the experiment scripts, run as a user runs them (``python
experiments/<name>.py --quick --out DIR``): the rows they write and the facts they show."""

import csv
import os
import subprocess
import sys

import numpy as np
import pytest

EXPERIMENTS = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "experiments"))


def _read(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _run_quick(name, out):
    """``python experiments/<name>.py --quick --out out --no-plot`` in a process of its own."""
    subprocess.run([sys.executable, os.path.join(EXPERIMENTS, f"{name}.py"), "--quick", "--out", str(out), "--no-plot"],
                   check=True)


# What the quick modes promise: the resolutions of each scene (its first, reference variant
# only), and which of them must converge; the stability maps' (scene, density, EOS).
QUICK_RESOLUTIONS = {"taylor_green": [12, 24], "poiseuille": [6, 10], "dam_break": [8], "dam_break_wall": [8],
                     "couette": [6, 10], "hydrostatic_tank": [10], "droplet": [10], "droplet_period": [10]}
CONVERGENT = ("taylor_green", "poiseuille", "couette")
# The others' one coarse run, each error within a bound of its own: the dam-break front within
# 0.3 a of its converged limit, the far-wall pressure within 1.5 ρ0 g a (RMS) of its own, the
# tank's pressure within 5 % of ρ g (H − y), the drop's Laplace pressure within 20 % and its
# period within 5 % of Rayleigh's.
QUICK_BOUND = {"dam_break": 0.3, "dam_break_wall": 1.5, "hydrostatic_tank": 0.05, "droplet": 0.2,
               "droplet_period": 0.05}
QUICK_MAPS = {("taylor_green", "summation", "linear"), ("taylor_green", "continuity", "linear"),
              ("dam_break", "continuity", "ideal_gas"), ("dam_break", "continuity", "tait")}
OUTCOMES = {"stable", "density error > 1%", "blew up", "escape"}


@pytest.mark.slow
def test_speed_vs_accuracy_quick(tmp_path):
    _run_quick("speed_vs_accuracy", tmp_path)
    for name, resolutions in QUICK_RESOLUTIONS.items():
        rows = _read(tmp_path / f"speed_vs_accuracy_{name}.csv")
        variants = {r["variant"] for r in rows}
        assert len(variants) == 1 and variants.pop().startswith("reference (")  # the reference variant alone
        assert [int(r["resolution"]) for r in rows] == resolutions
        assert all(r["status"] == "ok" and float(r["wall_s"]) > 0 for r in rows)
        assert any(r["pareto"] == "True" for r in rows)
        errors = [float(r["error"]) for r in rows]
        print(name, errors)
        if name in CONVERGENT:
            # Taylor–Green (nx = 12 → 24), Poiseuille and Couette (ny = 6 → 10) converge.
            assert errors[1] < 0.7 * errors[0]
        else:
            assert np.isfinite(errors[0]) and errors[0] < QUICK_BOUND[name]


@pytest.mark.slow
def test_stability_quick(tmp_path):
    _run_quick("stability", tmp_path)
    rows = _read(tmp_path / "stability_maps.csv")
    maps = {(r["scene"], r["density"], r["eos"]) for r in rows}
    assert maps == QUICK_MAPS
    assert len(rows) == 4 * len(maps)  # 2 time steps × 2 sound speeds each
    assert {r["outcome"] for r in rows} <= OUTCOMES
    by = {(r["scene"], r["eos"], r["density"], float(r["dt_over_acoustic"]), float(r["c0_over_U"])): r for r in rows}
    # p = kρ cannot hold a free surface: every ideal-gas dam break throws fluid out of the tank.
    gas = [r for k, r in by.items() if k[0] == "dam_break" and k[1] == "ideal_gas"]
    assert all(r["outcome"] == "escape" and int(r["fail_step"]) >= 0 for r in gas)
    # Tait with continuity density at half the acoustic limit holds the column.
    for c0 in (5.0, 20.0):
        assert by[("dam_break", "tait", "continuity", 0.5, c0)]["outcome"] in ("stable", "density error > 1%")
    # Taylor–Green at half the acoustic limit runs to the end with either density method.
    for density in ("summation", "continuity"):
        for c0 in (5.0, 20.0):
            assert int(by[("taylor_green", "linear", density, 0.5, c0)]["fail_step"]) == -1
    pairs = {r["kernel"]: r for r in _read(tmp_path / "stability_pairing.csv")}
    # At h = 4 dx the cubic spline pairs particles; Wendland C2 keeps them apart.
    assert float(pairs["cubic_spline"]["paired_fraction"]) > 0.5
    assert float(pairs["wendland_c2"]["paired_fraction"]) == 0.0
    assert float(pairs["wendland_c2"]["min_distance"]) > 0.8
