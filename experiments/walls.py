"""Wall-bounded scenes against their references: Poiseuille and Couette start-up (series of
Morris et al. 1997), the hydrostatic tank, the lid-driven cavity at Re = 100 (Ghia et al.
1982) and the dam break (Martin & Moyce 1952) at three resolutions.

    python experiments/walls.py                 # all, about 10 minutes on 2 CPU cores
    python experiments/walls.py --only dam_break

Writes {channels,hydrostatic_tank,cavity,dam_break_front,dam_break_snapshots}.{csv,png} to ``--out``
(experiments/results).
"""

from __future__ import annotations

import argparse
import os

import jax

jax.config.update("jax_enable_x64", True)  # the channel flows run in float64

import numpy as np

import jaxsph as js
from _common import add_out, pyplot, save_figure, save_rows


def _write_csv(out, name, header, rows):
    save_rows(os.path.join(out, name), [dict(zip(header, row, strict=True)) for row in rows])


def channels(out):
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    rows = []
    times = (0.0225, 0.045, 0.1125, 0.225, 1.0)
    for ax, name in zip(axes, ("poiseuille", "couette")):
        scene = getattr(js.scenes, name)(dtype=np.float64)
        res = js.simulate(scene, t_end=1.0, n_frames=401)
        fluid = res.kind == js.FLUID
        length, u_max = scene.meta["length"], scene.meta["u_max"]
        y_fine = np.linspace(0, length, 200)
        for t in times:
            k = int(np.argmin(np.abs(res.frames.t - t)))
            y, u = res.frames.x[k][fluid, 1], res.frames.v[k][fluid, 0]
            exact = scene.meta["exact_velocity"](y, res.frames.t[k])
            err = float(np.max(np.abs(u - exact)) / u_max)
            rows.append([name, scene.meta["length"] / scene.meta["dx"], float(res.frames.t[k]), err])
            ax.plot(scene.meta["exact_velocity"](y_fine, res.frames.t[k]) / u_max, y_fine / length, "k-", lw=0.8)
            ax.plot(u / u_max, y / length, "o", ms=3, label=f"t = {res.frames.t[k]:.3g} s (max err {err:.3f})")
        ax.set_xlabel("u / u_max"), ax.set_ylabel("y / L"), ax.set_title(f"{name}, ny = {length / scene.meta['dx']:.0f}")
        ax.legend(fontsize=7)
        print(f"{name}: {res.steps} steps in {res.wall_time:.1f} s")
    fig.tight_layout()
    save_figure(fig, os.path.join(out, "channels.png"))
    _write_csv(out, "channels.csv", ["scene", "ny", "t", "max_error_over_u_max"], rows)


def hydrostatic_tank(out):
    plt = pyplot()
    scene = js.scenes.hydrostatic_tank()
    res = js.simulate(scene, t_end=3.0, n_frames=31)
    fluid = res.kind == js.FLUID
    height, h = scene.meta["height"], float(scene.params.h)
    rows = []
    for k, t in enumerate(res.frames.t):
        x, p, v = res.frames.x[k][fluid], res.frames.p[k][fluid], res.frames.v[k][fluid]
        deep = x[:, 1] < height - h
        exact = scene.meta["exact_pressure"](x[deep, 1])
        err = np.sqrt(np.sum((p[deep] - exact) ** 2) / np.sum(exact**2))
        speed = np.max(np.linalg.norm(v, axis=1)) / np.sqrt(9.81 * height)
        rows.append([float(t), float(err), float(speed)])
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    x, p = res.frames.x[-1][fluid], res.frames.p[-1][fluid]
    a.plot(p / (1000 * 9.81 * height), x[:, 1] / height, ".", ms=3, label="SPH, t = 3 s")
    a.plot(1 - np.linspace(0, 1, 50), np.linspace(0, 1, 50), "k-", label="ρ g (H − y)")
    a.set_xlabel("p / ρgH"), a.set_ylabel("y / H"), a.legend()
    r = np.array(rows, float)
    b.semilogy(r[:, 0], r[:, 1], label="pressure L2 error (below H − h)")
    b.semilogy(r[:, 0], r[:, 2], label="max speed / sqrt(gH)")
    b.axhline(0.03, color="C0", ls=":"), b.axhline(0.01, color="C1", ls=":")
    b.set_xlabel("t (s)"), b.legend()
    fig.suptitle(f"hydrostatic tank, nx = {height / scene.meta['dx']:.0f}")
    fig.tight_layout()
    save_figure(fig, os.path.join(out, "hydrostatic_tank.png"))
    _write_csv(out, "hydrostatic_tank.csv", ["t", "pressure_L2_error", "max_speed_over_sqrt_gH"], rows)


def cavity(out):
    plt = pyplot()
    scene = js.scenes.lid_driven_cavity(nx=40)
    res = js.simulate(scene, t_end=15.0, n_frames=151)  # the mean of t = 10–15 over 51 frames
    kernel = js.kernels.get_kernel(scene.model.kernel, 2)
    h = float(scene.params.h)
    m = np.where(res.kind == js.FLUID, np.asarray(scene.state.m), 0.0)
    (yu, u_ref), (xv, v_ref) = scene.meta["ghia"]
    line = np.linspace(0, 1, 101)
    u_line = np.mean([np.asarray(js.interpolate.interpolate(np.stack([np.full_like(line, 0.5), line], 1),
                      res.frames.x[k], m, res.frames.rho[k], res.frames.v[k][:, 0], kernel, h, shepard=True))
                      for k in range(100, 151)], axis=0)
    v_line = np.mean([np.asarray(js.interpolate.interpolate(np.stack([line, np.full_like(line, 0.5)], 1),
                      res.frames.x[k], m, res.frames.rho[k], res.frames.v[k][:, 1], kernel, h, shepard=True))
                      for k in range(100, 151)], axis=0)
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4.5))
    a.plot(u_line, line, "-", label="jaxsph nx = 40 (mean over t = 10–15)")
    a.plot(u_ref, yu, "ks", ms=4, mfc="none", label="Ghia et al. 1982")
    a.set_xlabel("u / U at x = ½"), a.set_ylabel("y"), a.legend(fontsize=8)
    b.plot(line, v_line, "-", label="jaxsph")
    b.plot(xv, v_ref, "ks", ms=4, mfc="none", label="Ghia et al. 1982")
    b.set_xlabel("x"), b.set_ylabel("v / U at y = ½"), b.legend(fontsize=8)
    fig.suptitle(f"lid-driven cavity, Re = 100 ({res.steps} steps, {res.wall_time:.0f} s)")
    fig.tight_layout()
    save_figure(fig, os.path.join(out, "cavity.png"))
    _write_csv(out, "cavity.csv", ["s", "u_at_x_half", "v_at_y_half"],
               [[float(s), float(u), float(v)] for s, u, v in zip(line, u_line, v_line)])


def dam_break(out):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4.5))
    T_ref, Z_ref = js.scenes.martin_moyce_front()
    rows = []
    snapshots = None
    for n in (20, 25, 40):
        scene = js.scenes.dam_break(dx=1.0 / n)
        ts = scene.meta["time_scale"]
        res = js.simulate(scene, t_end=5.0 * ts, n_frames=101)
        T = res.frames.t / ts
        Z = np.asarray(js.probes.front_position(res.frames.x, res.kind)) / scene.meta["a"]
        sel = T_ref <= 2.5
        err = float(np.max(np.abs(np.interp(T_ref[sel], T, Z) - Z_ref[sel])))
        label = f"dx = a/{n}{' (default)' if n == 25 else ''}: max |ΔZ| = {err:.3f}, {res.wall_time:.0f} s"
        ax.plot(T, Z, "-", label=label)
        rows += [[n, float(t), float(z)] for t, z in zip(T, Z)]
        print(f"dam break a/{n}: {scene.state.n} particles, {res.steps} steps, {res.wall_time:.1f} s, error {err:.3f}")
        if n == 40:
            snapshots = (scene, res)
    ax.plot(T_ref, Z_ref, "ks", mfc="none", label="Martin & Moyce 1952")
    ax.set_xlabel("T = t sqrt(2g/a)"), ax.set_ylabel("Z = x_front / a"), ax.set_xlim(0, 5)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, os.path.join(out, "dam_break_front.png"))
    _write_csv(out, "dam_break_front.csv", ["resolution_a_over_dx", "T", "Z"], rows)

    scene, res = snapshots
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True, sharey=True)
    T = res.frames.t / scene.meta["time_scale"]
    fluid = res.kind == js.FLUID
    for ax, t in zip(axes.ravel(), (1.0, 2.0, 3.5, 5.0)):
        k = int(np.argmin(np.abs(T - t)))
        x, p = res.frames.x[k], res.frames.p[k]
        ax.scatter(x[~fluid, 0], x[~fluid, 1], s=1, c="0.6")
        sc = ax.scatter(x[fluid, 0], x[fluid, 1], s=1.5, c=p[fluid] / (1000 * 9.81 * 2.0), cmap="viridis", vmin=0, vmax=1.2)
        ax.set_title(f"T = {T[k]:.1f}"), ax.set_aspect("equal")
    fig.colorbar(sc, ax=axes, label="p / ρ g 2a", shrink=0.8)
    save_figure(fig, os.path.join(out, "dam_break_snapshots.png"))


def main(argv=None):
    parser = argparse.ArgumentParser(description="wall-bounded scenes against their references")
    parser.add_argument("--only", choices=("channels", "hydrostatic_tank", "cavity", "dam_break"), nargs="*")
    add_out(parser)
    args = parser.parse_args(argv)
    for name in args.only or ("channels", "hydrostatic_tank", "cavity", "dam_break"):
        globals()[name](args.out)


if __name__ == "__main__":
    main()
