"""The Koshizuka & Oka dam break in SPlisHSPlasH's WCSPH or DFSPH, for `benchmark.py --only splishsplash`.

Run by an interpreter that has ``pysplishsplash`` (SPlisHSPlasH's Python wheel); it needs no
jaxsph. The scene is jaxsph's `dam_break` geometry in 2D: a column a × 2a (a = 1 m) against
the left wall of a tank 4a long and 4a high, water of 1000 kg/m³ at rest, g = 9.81 m/s²,
particle spacing a/n (SPlisHSPlasH's particle radius is half of it; its cubic spline reaches
twice the spacing), walls sampled with one layer of boundary particles (Akinci et al. 2012).
``--method wcsph``: p = B((ρ/ρ0)^γ − 1) (B = ``--stiffness``, γ = 7; SPlisHSPlasH clamps ρ at
ρ0, so the fluid is never in tension), no viscosity, and symplectic Euler steps, either of a
fixed ``--dt`` or of its own CFL rule on the largest particle speed (``--dt 0``: cflMethod 1,
cflFactor 0.5, capped at ``--dt-max``). ``--method dfsph``: its divergence-free SPH
(simulationMethod 4) with its defaults (0.01 % density error, 0.1 % divergence error,
at most 100 iterations each, the divergence solve on), no viscosity, its CFL rule.

    python experiments/splishsplash_dam_break.py --n 33 --t-end 1.0 --stiffness 5.6e5 --dt 1e-4
    python experiments/splishsplash_dam_break.py --method dfsph --n 33 --t-end 1.0 --dt 0 --dt-max 0.005

Prints one JSON line: the wall time of the steps (after the first), the time to set up, the
step count, the particle counts, the front position, the smallest and largest coordinates of
the fluid, whether every fluid particle is in the tank, and the mean |ρ/ρ0 − 1| and mean
compression max(ρ/ρ0 − 1, 0) at t_end.
The wheel ships its own libGLdispatch; where the system's libGLX loads first, importing it
crashes, so `benchmark.py` preloads the wheel's copies (``LD_PRELOAD``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np


BOUNDARIES = {"akinci": 0, "density_maps": 1, "volume_maps": 2}
"""SPlisHSPlasH's boundaryHandlingMethod: Akinci et al. 2012's boundary particles, Koschier &
Bender 2017's density maps, Bender et al. 2019's volume maps."""


def scene_json(n, stiffness, dt, dt_max, t_end, models, method="wcsph", boundary="akinci"):
    """The SPlisHSPlasH scene: the tank as an inverted unit box scaled to 4a × 4a."""
    a, radius = 1.0, 0.5 / n
    config = {
        "pause": False, "stopAt": t_end, "sim2D": True, "particleRadius": radius,
        "simulationMethod": 0, "gravitation": [0, -9.81, 0], "boundaryHandlingMethod": BOUNDARIES[boundary],
        "enablePartioExport": False, "enableVTKExport": False, "dataExportFPS": 0,
        "WCSPH": {"stiffness": stiffness, "exponent": 7},
    }
    if method == "dfsph":
        config.update(simulationMethod=4, maxIterations=100, maxError=0.01, maxIterationsV=100, maxErrorV=0.1,
                      enableDivergenceSolver=True)
    if dt > 0:
        config.update(cflMethod=0, timeStepSize=dt)
    else:
        config.update(cflMethod=1, cflFactor=0.5, cflMaxTimeStepSize=dt_max, timeStepSize=dt_max / 10)
    return {
        "Configuration": config,
        "Materials": [{"id": "Fluid", "density0": 1000, "viscosityMethod": 0}],
        "RigidBodies": [{
            "geometryFile": os.path.join(models, "UnitBox.obj"), "translation": [2 * a, 2 * a, 0],
            "rotationAxis": [1, 0, 0], "rotationAngle": 0, "scale": [4 * a, 4 * a, 1], "isDynamic": False,
            "isWall": True, "mapInvert": True, "mapThickness": 0.0, "mapResolution": [30, 30, 20], "samplingMode": 1,
        }],
        "FluidBlocks": [{"denseMode": 0, "start": [0.0, 0.0, -1], "end": [a, 2 * a, 1],
                         "translation": [0, 0, 0], "scale": [1, 1, 1]}],
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=33, help="particles per a")
    parser.add_argument("--t-end", type=float, default=1.0, help="simulated time (s)")
    parser.add_argument("--method", choices=("wcsph", "dfsph"), default="wcsph")
    parser.add_argument("--boundary", choices=tuple(BOUNDARIES), default="akinci",
                        help="SPlisHSPlasH's wall handling (default akinci: one layer of boundary particles)")
    parser.add_argument("--stiffness", type=float, default=0.0, help="B of the Tait equation (Pa; WCSPH)")
    parser.add_argument("--dt", type=float, default=0.0, help="fixed time step (s); 0: SPlisHSPlasH's CFL rule")
    parser.add_argument("--dt-max", type=float, default=5e-4, help="the CFL rule's largest step (s)")
    args = parser.parse_args(argv)
    if args.method == "wcsph" and not args.stiffness > 0:
        parser.error("--method wcsph needs --stiffness > 0")

    import pysplishsplash as sph

    models = os.path.join(os.path.dirname(sys.executable), "data", "models")  # where the wheel puts them
    if not os.path.exists(os.path.join(models, "UnitBox.obj")):
        raise SystemExit(f"no UnitBox.obj in {models}: is pysplishsplash installed for {sys.executable}?")
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "dam_break.json")
        with open(path, "w") as f:
            json.dump(scene_json(args.n, args.stiffness, args.dt, args.dt_max, args.t_end, models, args.method, args.boundary), f)
        base = sph.Exec.SimulatorBase()
        base.init(["splishsplash", "--no-gui", "--no-initial-pause", "--no-cache", "--output-dir", tmp, path],
                  "dam break")
        rec = {"steps": 0}

        def after_step():
            # The first step's end starts the clock: what comes before it is set-up.
            now = time.perf_counter()
            rec.setdefault("first", now)
            rec["steps"] += 1
            t = sph.TimeManager.getCurrent().getTime()
            if t >= args.t_end - 1e-9 and "wall" not in rec:
                rec["wall"], rec["t"] = now - rec["first"], t
                model = sph.Simulation.getCurrent().getFluidModel(0)
                count = model.numActiveParticles()
                rec["x"] = np.array([model.getPosition(i) for i in range(count)])
                rec["rho"] = np.array([model.getDensity(i) for i in range(count)])
                boundary = sph.Simulation.getCurrent().getBoundaryModel(0)
                rec["boundary"] = boundary.numberOfParticles() if args.boundary == "akinci" else 0
                if args.boundary == "akinci" and not rec["boundary"]:
                    raise SystemExit("the tank has no boundary particles")

        base.setTimeStepCB(after_step)
        start = time.perf_counter()
        base.run()
    x, rho = rec["x"], rec["rho"]
    inside = bool(np.all((x[:, :2] >= 0.0) & (x[:, :2] <= 4.0)))
    print(json.dumps(dict(
        code="SPlisHSPlasH", method=args.method.upper(), boundary_handling=args.boundary, dt=args.dt, dt_max=args.dt_max if args.dt <= 0 else args.dt,
        stiffness=args.stiffness, fluid=int(len(x)), boundary=int(rec["boundary"]), steps=rec["steps"],
        t_end_s=rec["t"], steps_wall_s=rec["wall"], setup_s=rec["first"] - start,
        simulated_s_per_wall_s=rec["t"] / rec["wall"], front=float(x[:, 0].max()),
        fluid_min=[float(v) for v in x[:, :2].min(axis=0)], fluid_max=[float(v) for v in x[:, :2].max(axis=0)],
        inside=inside, mean_density_error=float(np.mean(np.abs(rho / 1000.0 - 1.0))),
        mean_compression=float(np.mean(np.maximum(rho / 1000.0 - 1.0, 0.0))),
    )), flush=True)
    os._exit(0)  # the wheel's teardown after run() may crash; the result is out


if __name__ == "__main__":
    main()
