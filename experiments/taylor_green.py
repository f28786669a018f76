"""Taylor–Green vortex, Re = 100: kinetic-energy decay and velocity error against the exact
solution, for the scene's default model (δ⁺-SPH), the earlier default (summation density with
Fickian shifting, A = 20) and the plain seed scheme; with PySPH's two measures over the run
(L∞ of the max-speed decay, L1 of |v|).

    python experiments/taylor_green.py            # nx = 50 to t = 1
    python experiments/taylor_green.py --nx 100 --t-end 2

Prints a table and writes taylor_green_decay.{csv,png} to ``--out`` (experiments/results).
"""

from __future__ import annotations

import argparse
import math
import os

import numpy as np

import jaxsph as js
from _common import add_out, pyplot, save_figure, save_rows


def run(nx, t_end, n_frames, model=None, h_over_dx=4.0, **scene_args):
    scene = js.scenes.taylor_green(nx=nx, reynolds=100.0, model=model, h_over_dx=h_over_dx, **scene_args)
    res = js.simulate(scene, t_end=t_end, n_frames=n_frames, throw=False)
    rows = []
    for t, x, v in zip(res.frames.t, res.frames.x, res.frames.v):
        ke = 0.5 * float(np.mean(np.sum(np.asarray(v, float) ** 2, axis=1))) / 0.25
        rows.append((float(t), ke, scene.meta["kinetic_energy_ratio"](t), scene.meta["velocity_error"](x, v, t),
                     *_pysph_errors(x, v, float(t))))
    return res, rows


def _pysph_errors(x, v, t, reynolds=100.0):
    """PySPH's Taylor–Green measures: L∞ of the max-speed decay and L1 of |v| (relative to U(t))."""
    exact = np.linalg.norm(js.scenes.taylor_green_velocity(np.asarray(x), t, reynolds), axis=1)
    speed = np.linalg.norm(np.asarray(v, float), axis=1)
    u_max = math.exp(-8.0 * math.pi**2 * t / reynolds)
    return abs(speed.max() - u_max) / u_max, float(np.mean(np.abs(speed - exact))) / exact.max()


def main(argv=None):
    parser = argparse.ArgumentParser(description="Taylor–Green vortex against its exact solution")
    parser.add_argument("--nx", type=int, default=50)
    parser.add_argument("--t-end", type=float, default=1.0)
    parser.add_argument("--frames", type=int, default=21)
    parser.add_argument("--no-plot", action="store_true")
    add_out(parser)
    args = parser.parse_args(argv)

    plain = js.Model(kernel="cubic_spline", density="summation", eos="linear", viscosity="morris")
    fickian = js.Model(kernel="wendland_c2", density="summation", eos="linear", viscosity="morris",
                       particle_shifting="fickian")
    variants = {"default: delta+-SPH (Wendland C2, h = 4dx)": (None, 4.0, {}),
                "summation + Fickian shifting A = 20 (h = 4dx)": (fickian, 4.0, {"shift_coefficient": 20.0}),
                "plain seed scheme (cubic spline, h = 2dx)": (plain, 2.0, {})}
    table = {}
    for name, (model, h_over_dx, extra) in variants.items():
        res, rows = run(args.nx, args.t_end, args.frames, model, h_over_dx, **extra)
        table[name] = rows
        print(f"{name}: {res.steps} steps in {res.wall_time:.1f} s ({res.compile_time:.1f} s compiling), "
              f"status {res.status.message}; over the run L∞ {max(r[4] for r in rows):.4f}, "
              f"L1 {max(r[5] for r in rows):.4f}")
        for t, ke, ke_exact, err, linf, l1 in rows[:: max(1, len(rows) // 5)] + [rows[-1]]:
            print(f"  t = {t:5.2f}  E/E0 = {ke:.4f}  exact {ke_exact:.4f}  ratio {ke / ke_exact:.4f}  "
                  f"velocity L2 error {err:.4f}  L∞ {linf:.4f}  L1 {l1:.4f}")

    save_rows(os.path.join(args.out, "taylor_green_decay.csv"), [
        dict(variant=name, nx=args.nx, t=t, E_over_E0=ke, E_over_E0_exact=ke_exact, velocity_L2_error=err,
             Linf_max_speed=linf, L1_speed=l1)
        for name, rows in table.items() for t, ke, ke_exact, err, linf, l1 in rows])

    if not args.no_plot:
        plt = pyplot()

        fig, (a, b, c) = plt.subplots(1, 3, figsize=(15, 4))
        t_fine = np.linspace(0, args.t_end, 200)
        a.semilogy(t_fine, np.exp(-16 * math.pi**2 * t_fine / 100.0), "k-", label="exact exp(-16π²t/Re)")
        for name, rows in table.items():
            r = np.asarray(rows)
            a.semilogy(r[:, 0], r[:, 1], "o-", ms=3, label=name)
            b.plot(r[:, 0], r[:, 3], "o-", ms=3, label=name)
            c.plot(r[:, 0], r[:, 4], "o-", ms=3, label=name)
        a.set_xlabel("t"), a.set_ylabel("E / E0"), a.legend(fontsize=8)
        a.set_title(f"Taylor–Green Re = 100, nx = {args.nx}")
        b.set_xlabel("t"), b.set_ylabel("relative L2 velocity error"), b.set_yscale("log")
        b.legend(fontsize=8)
        c.set_xlabel("t"), c.set_ylabel("L∞ of the max-speed decay"), c.set_yscale("log")
        c.axhline(0.049, color="grey", ls=":", lw=1, label="PySPH EDAC, max over the run")
        c.legend(fontsize=8)
        fig.tight_layout()
        save_figure(fig, os.path.join(args.out, "taylor_green_decay.png"))


if __name__ == "__main__":
    main()
