"""The incompressible scheme on water at rest: `hydrostatic_tank(scheme="dfsph")` to t = 10 s.

    python experiments/dfsph_tank.py                 # H/20 and H/40, a few minutes on 2 CPU cores
    python experiments/dfsph_tank.py --nx 40 --beta 1   # SPlisHSPlasH's wall term (β = 1)

Each tank runs with each ``--max-iterations`` bound (100, the default, and 1,000: from rest the
H/40 tank's solve needs more than 100 in its first steps and the run stops with
`StatusFlag.SOLVER`, which is printed). For each run that finishes, frame by frame (a frame
every 0.5 s): the largest speed, the fluid's frame
pressure against ρ g (H − y) at the particles' heights (L2, relative), the same for the
pressure averaged over each layer of the lattice (which reads through the layer-to-layer
alternation of the solved pressure), the mean compression max(ρ/ρ0 − 1, 0), and the solver's
counts over the run. ``--beta`` sets the wall term's β (`jaxsph.schemes.dfsph.BETA`: 2 mirrors
the fluid particle's pressure, 1 is SPlisHSPlasH's Akinci term) before anything is compiled.

Writes experiments/results/dfsph_tank.csv (one row per tank and frame).
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

import jaxsph as js
from jaxsph.schemes import dfsph
from _common import add_out, save_rows



def measure(nx: int, t_end: float, max_iterations: float | None = None) -> list[dict]:
    scene = js.scenes.hydrostatic_tank(nx=nx, scheme="dfsph")
    if max_iterations is not None:
        scene = scene.replace(params=scene.params.replace(max_iterations=max_iterations))
    res = js.simulate(scene, t_end=t_end, n_frames=int(round(2 * t_end)) + 1, throw=False)
    if not res.status.ok:
        print(f"H/{nx} (max_iterations {float(scene.params.max_iterations):g}): stopped at step {res.status.step} "
              f"(t = {res.status.time:.4g} s): {res.status.message}", flush=True)
        return []
    fluid = res.kind == js.FLUID
    dx = scene.meta["dx"]
    rows = []
    for k, t in enumerate(res.frames.t):
        x, v, p = res.frames.x[k][fluid], res.frames.v[k][fluid], res.frames.p[k][fluid]
        rho = res.frames.rho[k][fluid]
        exact = scene.meta["exact_pressure"](x[:, 1])
        layer = np.round(x[:, 1] / dx - 0.5).astype(int)
        layers = np.unique(layer)
        mean_p = np.array([p[layer == j].mean() for j in layers])
        mean_exact = np.array([exact[layer == j].mean() for j in layers])
        rows.append(dict(
            nx=nx, beta=dfsph.BETA, max_iterations=float(scene.params.max_iterations), t=float(t), max_speed=float(np.abs(v).max()),
            p_l2=float(np.sqrt(np.mean((p - exact) ** 2) / np.mean(exact ** 2))),
            layer_p_l2=float(np.sqrt(np.mean((mean_p - mean_exact) ** 2) / np.mean(mean_exact ** 2))),
            mean_compression=float(np.mean(np.maximum(rho / float(scene.params.rho0) - 1.0, 0.0))),
            steps=res.steps, wall_s=res.wall_time, **{f"solver_{key}": value for key, value in res.solver.items()},
        ))
    last = rows[-1]
    late = [r for r in rows if r["t"] >= 0.5 * t_end]
    print(f"H/{nx} (beta {dfsph.BETA:g}, max_iterations {float(scene.params.max_iterations):g}) to t = {t_end:g} s: {res.steps} steps in {res.wall_time:.1f} s, "
          f"{res.solver['density_iterations_mean']:.1f} density iterations a step (at most "
          f"{res.solver['density_iterations_max']}); over the second half: largest speed "
          f"{max(r['max_speed'] for r in late):.3f} m/s, p L2 {min(r['p_l2'] for r in late):.3f}-"
          f"{max(r['p_l2'] for r in late):.3f}, layer-mean p L2 {min(r['layer_p_l2'] for r in late):.3f}-"
          f"{max(r['layer_p_l2'] for r in late):.3f}; at the end compression {100 * last['mean_compression']:.4f} %",
          flush=True)
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--nx", type=int, nargs="*", default=[20, 40], help="tanks H/nx (20 and 40)")
    parser.add_argument("--t-end", type=float, default=10.0)
    parser.add_argument("--beta", type=float, default=dfsph.BETA, help="the wall term's β (default 2)")
    parser.add_argument("--max-iterations", type=float, nargs="*", default=[100.0, 1000.0],
                        help="Params.max_iterations of the runs (each tank runs with each; default 100 and 1000)")
    parser.add_argument("--no-write", action="store_true", help="print only")
    add_out(parser, what="folder for dfsph_tank.csv")
    args = parser.parse_args(argv)
    dfsph.BETA = args.beta
    rows = [row for nx in args.nx for bound in args.max_iterations for row in measure(nx, args.t_end, bound)]
    if not args.no_write and rows:
        save_rows(os.path.join(args.out, "dfsph_tank.csv"), rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
