"""The dam-break front over a viscosity × stiffness grid, as one `js.sweep` (one compiled,
vmapped program; each member with its own stable time step).

    python experiments/sweep_dam_break.py            # 3 × 3 members at dx = a/15 to T = 3
    python experiments/sweep_dam_break.py --quick    # 2 × 2 members at dx = a/10 to T = 1.5

Writes sweep_dam_break.{csv,png} to ``--out`` (experiments/results): the front Z(T) of every member against
Martin & Moyce, and the largest front error for T <= min(2.5, T_end) per (α, c0).
"""

from __future__ import annotations

import argparse
import math
import os

import numpy as np

import jaxsph as js
from _common import add_out, pyplot, save_figure, save_rows



def run(n_per_a, T_end, alphas, c0_factors):
    scene = js.scenes.dam_break(dx=1.0 / n_per_a)
    rho0, exponent = float(scene.params.rho0), float(scene.params.exponent)
    c_ref = math.sqrt(2 * 9.81 * scene.meta["column_height"])
    stiffness = [rho0 * (f * c_ref) ** 2 / exponent for f in c0_factors]
    ts = scene.meta["time_scale"]
    sw = js.sweep(scene, t_end=T_end * ts, n_frames=int(round(T_end * 10)) + 1, alpha=alphas, stiffness=stiffness)
    T = sw.frames.t / ts
    front = np.asarray(js.probes.front_position(sw.frames.x, sw.kind)) / scene.meta["a"]
    T_ref, Z_ref = js.scenes.martin_moyce_front()
    sel = T_ref <= min(2.5, T_end)
    rows = []
    for b in range(len(sw.status)):
        alpha, k = float(sw.params.alpha[b]), float(sw.params.stiffness[b])
        c0 = math.sqrt(k * exponent / rho0)
        ok = sw.status[b].ok
        err = float(np.max(np.abs(np.interp(T_ref[sel], T, front[b]) - Z_ref[sel]))) if ok else float("nan")
        rows.append(dict(alpha=alpha, c0=c0, c0_factor=c0 / c_ref, status=sw.status[b].message, steps=int(sw.steps[b]),
                         dt=float(sw.dt[b]), front_error=err, front=front[b]))
    return scene, sw, T, rows


def main(argv=None):
    parser = argparse.ArgumentParser(description="dam-break front over a viscosity × stiffness sweep")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--no-plot", action="store_true")
    add_out(parser)
    args = parser.parse_args(argv)
    if args.quick:
        n, T_end, alphas, factors = 10, 1.5, [0.02, 0.2], [5.0, 10.0]
    else:
        n, T_end, alphas, factors = 15, 3.0, [0.02, 0.05, 0.2], [5.0, 10.0, 20.0]
    scene, sw, T, rows = run(n, T_end, alphas, factors)
    print(f"sweep of {len(rows)} members, {scene.state.n} particles each: {sw.wall_time:.1f} s "
          f"({sw.compile_time:.1f} s compiling, {sw.compile_count} compilations)")
    for r in rows:
        print(f"  α = {r['alpha']:.3g}, c0 = {r['c0_factor']:.0f} sqrt(2gH): {r['status']}, {r['steps']} steps, "
              f"max |ΔZ| = {r['front_error']:.3f}")
    save_rows(os.path.join(args.out, "sweep_dam_break.csv"), [
        dict(alpha=r["alpha"], c0_over_sqrt_2gH=r["c0_factor"], status=r["status"], steps=r["steps"], dt=r["dt"],
             max_front_error=r["front_error"], T=float(t), Z=float(z))
        for r in rows for t, z in zip(T, r["front"])])
    if args.no_plot:
        return rows
    plt = pyplot()

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.5))
    T_ref, Z_ref = js.scenes.martin_moyce_front()
    for b_, r in enumerate(rows):
        valid = sw.valid[b_]
        label = f"α={r['alpha']:.2g}, c0={r['c0_factor']:.0f}√(2gH)" + ("" if r["status"] == "ok" else " (failed)")
        a.plot(T[valid], r["front"][valid], label=label)
    a.plot(T_ref, Z_ref, "ks", mfc="none", label="Martin & Moyce")
    a.set_xlabel("T = t sqrt(2g/a)"), a.set_ylabel("Z = x_front / a"), a.set_xlim(0, T_end), a.legend(fontsize=7)
    # js.sweep orders a grid as itertools.product(alpha, stiffness).
    grid = np.array([r["front_error"] for r in rows]).reshape(len(alphas), len(factors))
    im = b.imshow(grid, origin="lower", cmap="magma_r")
    b.set_xticks(range(len(factors)), [f"{f:.0f}" for f in factors]), b.set_yticks(range(len(alphas)), alphas)
    b.set_xlabel("c0 / sqrt(2gH)"), b.set_ylabel("Monaghan α")
    for i in range(len(alphas)):
        for j in range(len(factors)):
            text = "failed" if np.isnan(grid[i, j]) else f"{grid[i, j]:.3f}"
            b.text(j, i, text, ha="center", va="center", color="k", fontsize=9,
                   bbox=dict(facecolor="w", alpha=0.6, edgecolor="none"))
    fig.colorbar(im, ax=b, label="max |ΔZ|, T ≤ 2.5")
    fig.suptitle(f"dam break dx = a/{n}: one js.sweep of {len(rows)} members, {sw.wall_time:.0f} s")
    fig.tight_layout()
    save_figure(fig, os.path.join(args.out, "sweep_dam_break.png"))
    return rows


if __name__ == "__main__":
    main()
