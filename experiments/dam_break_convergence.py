"""Dam-break convergence against the Richardson extrapolation of a resolution ladder.

    python experiments/dam_break_convergence.py                 # a/20, a/40, a/80 to T = 5
    python experiments/dam_break_convergence.py --ladder 10 20 40
    python experiments/dam_break_convergence.py --scheme dfsph  # the incompressible scheme's scene

The default `dam_break` scene (or ``dam_break(scheme="dfsph")``) at three resolutions n, 2n, 4n. Two histories are compared:
the surge front Z(T) = x_front/a for T <= 2.5, and the pressure on the far wall at 0.1
column heights (`meta["pressure_probes"][0]`, Shepard-interpolated from the fluid) for
3 <= T <= 5, smoothed over ΔT = 0.2 (a moving mean; the raw WCSPH signal carries acoustic
noise that does not converge pointwise). For each history the RMS changes between
successive resolutions give the observed order p = log2(‖f_n − f_2n‖ / ‖f_2n − f_4n‖) and the
Richardson extrapolation f_∞ = f_4n + (f_4n − f_2n)/(2^p − 1), drawn where p >= 0.5.

Writes dam_break_convergence.{csv,png} and dam_break_convergence_orders.csv (per history: the
two RMS changes and the observed order) to ``--out`` (experiments/results; ``_dfsph`` added to
the names for DFSPH); prints the orders. ``--finest CSV`` reads the finest rung's histories
from a stored dam_break_convergence.csv (its ``a/N`` column for the ladder's last N) instead of
running it.
"""

from __future__ import annotations

import argparse
import csv
import math
import os

import numpy as np

import jaxsph as js
from jaxsph.kernels import get_kernel
from _common import add_out, pyplot, save_figure, save_rows

T_FRONT = np.linspace(0.0, 2.5, 26)
T_WALL = np.linspace(3.0, 5.0, 41)


def histories(n, t_end=5.0, frames=101, scheme="wcsph"):
    """Front Z(T_FRONT) and smoothed far-wall pressure p/(ρ0 g a)(T_WALL) at dx = a/n."""
    scene = js.scenes.dam_break(dx=1.0 / n, scheme=scheme)
    res = js.simulate(scene, t_end=t_end * scene.meta["time_scale"], n_frames=frames, progress=False)
    return (*front_and_wall(scene, res), res)


def front_and_wall(scene, res):
    """A dam-break run's front Z(T_FRONT) and smoothed far-wall pressure p/(ρ0 g a)(T_WALL)
    (its frames every 0.05 T to T = 5)."""
    T = np.asarray(res.frames.t) / scene.meta["time_scale"]
    a = scene.meta["a"]
    front = np.interp(T_FRONT, T, np.asarray(js.probes.front_position(res.frames.x, res.kind)) / a)
    kernel = get_kernel(scene.model.kernel, scene.model.dim)
    probe = scene.meta["pressure_probes"][:1]
    p = np.array([float(js.probes.wall_pressure(probe, res.frames.x[k], scene.state.m, res.frames.rho[k],
                                                 res.frames.p[k], res.kind, kernel, scene.params.h)[0])
                  for k in range(len(T))])
    p = p / (float(scene.params.rho0) * 9.81 * a)
    dT = T[1] - T[0]
    width = max(1, int(round(0.2 / dT)))
    smooth = np.convolve(p, np.ones(width) / width, mode="same")
    return front, np.interp(T_WALL, T, smooth)


MIN_ORDER = 0.5  # below it the changes do not shrink enough to extrapolate


def order_and_limit(f):
    """Observed order from the RMS changes of three histories (coarse to fine) and the
    Richardson-extrapolated history (None where the order is below MIN_ORDER)."""
    c1 = float(np.sqrt(np.mean((f[1] - f[0]) ** 2)))
    c2 = float(np.sqrt(np.mean((f[2] - f[1]) ** 2)))
    p = math.log2(c1 / c2) if c2 > 0 else math.inf
    limit = f[2] + (f[2] - f[1]) / (2.0**p - 1.0) if p >= MIN_ORDER else None
    return p, c1, c2, limit


def main(argv=None):
    parser = argparse.ArgumentParser(description="dam-break convergence against Richardson extrapolation")
    parser.add_argument("--ladder", type=int, nargs=3, default=[20, 40, 80])
    parser.add_argument("--scheme", choices=("wcsph", "dfsph"), default="wcsph")
    parser.add_argument("--no-plot", action="store_true")
    parser.add_argument("--finest", help="a stored dam_break_convergence.csv holding the finest rung's histories")
    add_out(parser)
    args = parser.parse_args(argv)
    suffix = "" if args.scheme == "wcsph" else f"_{args.scheme}"
    fronts, walls = [], []
    for n in args.ladder:
        if args.finest and n == args.ladder[-1]:
            with open(args.finest, newline="") as f:
                stored = list(csv.DictReader(f))
            fronts.append(np.array([float(r[f"a/{n}"]) for r in stored if r["history"] == "front"]))
            walls.append(np.array([float(r[f"a/{n}"]) for r in stored if r["history"] == "far-wall pressure"]))
            print(f"a/{n}: read from {args.finest}", flush=True)
            continue
        front, wall, res = histories(n, scheme=args.scheme)
        fronts.append(front)
        walls.append(wall)
        print(f"a/{n}: {res.state.n} particles, {res.steps} steps, {res.wall_time:.0f} s, {res.status.message}",
              flush=True)
    out, orders = {}, []
    for name, f in (("front", fronts), ("far-wall pressure", walls)):
        p, c1, c2, limit = order_and_limit(np.asarray(f))
        out[name] = limit
        orders.append(dict(history=name, change_coarse=c1, change_fine=c2, order=p))
        print(f"{name}: RMS changes {c1:.4f} (a/{args.ladder[0]} → a/{args.ladder[1]}), {c2:.4f} "
              f"(a/{args.ladder[1]} → a/{args.ladder[2]}), observed order {p:.2f}")
    save_rows(os.path.join(args.out, f"dam_break_convergence{suffix}_orders.csv"), orders)
    save_rows(os.path.join(args.out, f"dam_break_convergence{suffix}.csv"), [
        dict(history=name, T=float(t), **{f"a/{n}": float(g[k]) for n, g in zip(args.ladder, f)},
             richardson="" if out[name] is None else float(out[name][k]))
        for name, T, f in (("front", T_FRONT, fronts), ("far-wall pressure", T_WALL, walls))
        for k, t in enumerate(T)])
    if not args.no_plot:
        plt = pyplot()

        fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
        fig.suptitle(f"dam break, {args.scheme.upper()}: convergence with resolution", fontsize=10)
        T_mm, Z_mm = js.scenes.martin_moyce_front()
        for n, f, g in zip(args.ladder, fronts, walls):
            a.plot(T_FRONT, f, "-", label=f"a/{n}")
            b.plot(T_WALL, g, "-", label=f"a/{n}")
        for ax, T, limit in ((a, T_FRONT, out["front"]), (b, T_WALL, out["far-wall pressure"])):
            if limit is not None:
                ax.plot(T, limit, "k--", label="Richardson")
        a.plot(T_mm, Z_mm, "ks", ms=3, mfc="none", label="Martin & Moyce")
        a.set_xlabel("T"), a.set_ylabel("Z = x_front / a"), a.legend(fontsize=8), a.set_xlim(0, 2.5)
        b.set_xlabel("T"), b.set_ylabel("p / (ρ0 g a) at 0.1 column heights, ΔT = 0.2 mean"), b.legend(fontsize=8)
        fig.tight_layout()
        save_figure(fig, os.path.join(args.out, f"dam_break_convergence{suffix}.png"))


if __name__ == "__main__":
    main()
