"""Where methods fail: stability maps from `js.sweep`, the pairing instability of the cubic
spline, and the ideal-gas law on a free surface.

    python experiments/stability.py            # full maps (about 10 minutes on 2 cores)
    python experiments/stability.py --quick    # 4 small maps, short runs (the test's mode)

1. Stability maps. For Taylor–Green (periodic, Re = 100) and the 2D dam break (walls, free
   surface), for each state equation (ideal gas, linear, Tait) and density method (summation,
   continuity), one `js.sweep` runs the grid time step dt / dt_acoustic × sound speed c0/U,
   where dt_acoustic = C h/(c0 + U) (C = 0.125, U = 1 for Taylor–Green and sqrt(2gH) for the
   dam break). The time-step guard is switched off (``Params.dt_tolerance = inf``), so that
   every member runs until it finishes or fails. Each cell is coloured by its outcome:
   stable; density error above 1 % (max |ρ/ρ0 − 1| of the fluid over the frames); blew up
   (non-finite values or the density outside [0.1, 10] ρ0) at step n; escape (a fluid
   particle left the domain: through a wall, or thrown off the surface; ``Params.max_retired
   = 0`` makes the first one end the run). Cells of failed
   runs give the step n of the failure, cells of finished runs their density error. The viscous
   (C_ν h²/ν) and body-force (C_f sqrt(h/g)) limits are drawn as lines in the same units.
2. Pairing: a periodic box at rest (positions jittered by 5 % of dx, background pressure
   ρ0 c0²) with the cubic spline and Wendland C2 at h/dx = 2 to 4: the smallest
   nearest-neighbour distance and the fraction of paired particles (nearest neighbour closer
   than dx/2) after 20 acoustic crossing times of h.
3. The ideal gas on a free surface: the dam-break members of the map with p = kρ next to
   Tait at the same c0 and dt, at the ideal-gas run's last good frame.

Writes experiments/results/stability_maps.{csv,png}, stability_pairing.{csv,png} and
stability_ideal_gas.png.
"""

from __future__ import annotations

import argparse
import math
import os

import numpy as np

import jaxsph as js
from jaxsph import eos as eos_lib
from jaxsph.model import FLUID
from _common import add_out, pyplot, save_figure, save_rows

EOSES = ("ideal_gas", "linear", "tait")
DENSITIES = ("summation", "continuity")
OUTCOMES = ("stable", "density error > 1%", "blew up", "escape")
G = 9.81
# The maps of the quick mode (the full mode runs every density method and state equation).
QUICK_MAPS = {"taylor_green": [("summation", "linear"), ("continuity", "linear")],
              "dam_break": [("continuity", "ideal_gas"), ("continuity", "tait")]}


def _map_scene(name, density, eos, n):
    """The scene of one map, its reference speed U, and the viscosity ν (0 if none)."""
    if name == "taylor_green":
        model = js.Model(kernel="wendland_c2", density=density, eos=eos, viscosity="morris",
                         density_diffusion=density == "continuity", particle_shifting="delta_plus")
        scene = js.scenes.taylor_green(nx=n, reynolds=100.0, model=model, h_over_dx=3.0, dtype=np.float32)
        return scene, 1.0, float(scene.params.nu)
    model = js.Model(kernel="wendland_c2", density=density, eos=eos, viscosity="none",
                     artificial_viscosity="monaghan", walls="no_slip", wall_suction=False, gravity=True,
                     density_diffusion=density == "continuity")
    # The scene's hydrostatic start comes from the linear EOS (ρ = ρ0 + ρ0 g (H − y)/c0²),
    # which is also the start of p = kρ: the ideal gas keeps the pressure k ρ0 at the surface.
    linear = js.Model(kernel="wendland_c2", density="continuity", eos="linear", viscosity="none",
                      artificial_viscosity="monaghan", walls="no_slip", wall_suction=False, gravity=True,
                      density_diffusion=True)
    base = js.scenes.dam_break(dx=1.0 / n, model=linear)
    # A fluid particle that leaves the tank (through a wall, or off the surface) ends the run
    # here (max_retired = 0): a leak is one of the ways a method fails.
    scene = base.replace(model=model, params=base.params.replace(
        stiffness=eos_lib.stiffness_for_sound_speed(eos, base.meta["c0"], float(base.params.rho0)), max_retired=0.0))
    return scene, math.sqrt(2 * G * base.meta["column_height"]), 0.0


def run_map(name, density, eos, n, t_end, fractions, c0_factors):
    """One stability map: a zipped sweep over (dt, stiffness); rows of outcomes."""
    scene, U, nu = _map_scene(name, density, eos, n)
    rho0, h, cfl = float(scene.params.rho0), float(scene.params.h), float(scene.params.cfl)
    exponent = float(scene.params.exponent)
    if name == "dam_break":
        t_end = t_end * scene.meta["time_scale"]
    f_grid, c_grid = np.meshgrid(fractions, c0_factors, indexing="ij")
    c0 = c_grid.ravel() * U
    dt = f_grid.ravel() * cfl * h / (c0 + U)
    stiffness = np.array([eos_lib.stiffness_for_sound_speed(eos, c, rho0, exponent) for c in c0])
    axes = dict(dt=dt, stiffness=stiffness, dt_tolerance=np.full(dt.size, np.inf))
    if name == "taylor_green" and eos == "ideal_gas":
        axes["p_background"] = -stiffness * rho0  # as the scene sets it: ρ0 carries the mean pressure
    sw = js.sweep(scene, t_end=t_end, n_frames=11, zip=True, **axes)
    fluid = sw.kind == FLUID
    rows = []
    for b, status in enumerate(sw.status):
        valid = sw.valid[b]
        rho = sw.frames.rho[b][valid][:, fluid]
        density_error = float(np.max(np.abs(rho / rho0 - 1.0))) if rho.size else float("nan")
        if status.ok:
            outcome = "stable" if density_error <= 0.01 else "density error > 1%"
        elif status.code & js.StatusFlag.ESCAPE:
            outcome = "escape"
        else:
            outcome = "blew up"
        rows.append(dict(scene=name, density=density, eos=eos, dt_over_acoustic=float(f_grid.ravel()[b]),
                         c0_over_U=float(c_grid.ravel()[b]), dt=float(dt[b]), outcome=outcome,
                         fail_step=int(status.step) if not status.ok else -1,
                         fail_time=float(status.time) if not status.ok else float("nan"),
                         density_error=density_error, reason=status.message))
    limits = dict(h=h, cfl=cfl, nu=nu, U=U, cfl_viscous=float(scene.params.cfl_viscous),
                  cfl_force=float(scene.params.cfl_force), gravity=name == "dam_break")
    return rows, limits, sw, scene


def pairing(kernel, h_over_dx, nx, crossings=20.0):
    """Smallest nearest-neighbour distance / dx and paired fraction after ``crossings`` h/c0."""
    dx = 1.0 / nx
    rng = np.random.default_rng(0)
    x = js.scenes._lattice.lattice(np.zeros(2), np.ones(2), dx)
    x = np.mod(x + rng.uniform(-0.05, 0.05, x.shape) * dx, 1.0)
    c0, rho0 = 10.0, 1.0
    model = js.Model(kernel=kernel, density="summation", eos="linear", viscosity="morris")
    params = js.Params(h=h_over_dx * dx, rho0=rho0, stiffness=c0**2, p_background=rho0 * c0**2, nu=1e-3,
                       gravity=np.zeros(2))
    state = js.State(x=x.astype(np.float32), v=np.zeros_like(x, np.float32),
                     rho=np.full(len(x), rho0, np.float32), m=np.full(len(x), rho0 * dx * dx, np.float32),
                     kind=np.full(len(x), FLUID, np.int32))
    scene = js.Scene(state=state, model=model, params=params,
                     domain=js.Domain(lower=(0.0, 0.0), upper=(1.0, 1.0), periodic=(True, True)))
    res = js.simulate(scene, t_end=crossings * params.h / c0, n_frames=2, throw=False)
    xe = res.frames.x[-1]
    d = xe[:, None, :] - xe[None, :, :]
    d -= np.round(d)
    r = np.sqrt(np.sum(d * d, axis=-1))
    np.fill_diagonal(r, np.inf)
    nearest = r.min(axis=1) / dx
    return dict(kernel=kernel, h_over_dx=h_over_dx, status=res.status.message, min_distance=float(nearest.min()),
                paired_fraction=float(np.mean(nearest < 0.5))), xe


def _write_csv(path, rows):
    save_rows(path, rows)


def _plot_maps(rows, limits, path):
    plt = pyplot()
    from matplotlib.colors import ListedColormap

    colours = ["#4daf4a", "#ffbf00", "#e41a1c", "#377eb8"]
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    fig, axes = plt.subplots(len(scenes) * len(DENSITIES), len(EOSES), figsize=(12, 3.3 * len(scenes) * len(DENSITIES)),
                             squeeze=False)
    for i, (name, density) in enumerate((s, d) for s in scenes for d in DENSITIES):
        for j, eos in enumerate(EOSES):
            ax = axes[i, j]
            sel = [r for r in rows if r["scene"] == name and r["density"] == density and r["eos"] == eos]
            if not sel:
                ax.set_visible(False)
                continue
            fs = sorted({r["dt_over_acoustic"] for r in sel})
            cs = sorted({r["c0_over_U"] for r in sel})
            grid = np.zeros((len(cs), len(fs)))
            for r in sel:
                grid[cs.index(r["c0_over_U"]), fs.index(r["dt_over_acoustic"])] = OUTCOMES.index(r["outcome"])
                # Failed runs show the step they failed at, finished ones their density error.
                text = f"n={r['fail_step']}" if r["fail_step"] >= 0 else f"{100 * r['density_error']:.2g}%"
                ax.text(fs.index(r["dt_over_acoustic"]), cs.index(r["c0_over_U"]), text,
                        ha="center", va="center", fontsize=7)
            ax.imshow(grid, origin="lower", cmap=ListedColormap(colours), vmin=-0.5, vmax=3.5, aspect="auto")
            ax.set_xticks(range(len(fs)), [f"{f:g}" for f in fs])
            ax.set_yticks(range(len(cs)), [f"{c:g}" for c in cs])
            lim = limits[(name, density, eos)]
            c_fine = np.linspace(cs[0], cs[-1], 50)
            c_abs = c_fine * lim["U"]
            dt_ac = lim["cfl"] * lim["h"] / (c_abs + lim["U"])
            lines = {"acoustic": np.ones_like(c_fine)}
            if lim["nu"] > 0:
                lines["viscous"] = lim["cfl_viscous"] * lim["h"] ** 2 / lim["nu"] / dt_ac
            if lim["gravity"]:
                lines["body force"] = lim["cfl_force"] * math.sqrt(lim["h"] / G) / dt_ac
            for (label, f_line), style in zip(lines.items(), ("k-", "k--", "k:")):
                xi = np.interp(np.log(f_line), np.log(fs), np.arange(len(fs)), left=np.nan, right=np.nan)
                yi = np.interp(c_fine, cs, np.arange(len(cs)))
                ax.plot(xi, yi, style, lw=1.2, label=f"{label} limit")
            ax.set_title(f"{name}, {density}, {eos}", fontsize=9)
            if i == len(axes) - 1:
                ax.set_xlabel("dt / acoustic limit C h/(c0 + U)")
            if j == 0:
                ax.set_ylabel("c0 / U")
            if i == 0 and j == 0:
                ax.legend(fontsize=7, loc="upper right")
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for c in colours]
    fig.legend(handles, OUTCOMES, loc="upper center", ncol=4, fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    save_figure(fig, path)


def _plot_pairing(rows, positions, path):
    plt = pyplot()

    fig, (a, b, c) = plt.subplots(1, 3, figsize=(14, 4.3))
    for kernel, style in (("cubic_spline", "o-"), ("wendland_c2", "s-")):
        sel = [r for r in rows if r["kernel"] == kernel]
        a.plot([r["h_over_dx"] for r in sel], [r["min_distance"] for r in sel], style, label=kernel)
    a.set_xlabel("h / dx (h the support radius)")
    a.set_ylabel("smallest nearest-neighbour distance / dx")
    a.axhline(0.5, color="grey", lw=0.8)
    a.legend()
    worst = max(r["h_over_dx"] for r in rows)
    for ax, kernel in ((b, "cubic_spline"), (c, "wendland_c2")):
        x = positions[(kernel, worst)]
        ax.scatter(x[:, 0], x[:, 1], s=4)
        ax.set_aspect("equal")
        ax.set_xlim(0, 0.5)
        ax.set_ylim(0, 0.5)
        ax.set_title(f"{kernel}, h = {worst:g} dx, after 20 h/c0")
    fig.tight_layout()
    save_figure(fig, path)


def _plot_ideal_gas(sweeps, rows, path):
    """Ideal gas against Tait in the dam break at the same c0 and dt."""
    plt = pyplot()

    key = {eos: sweeps.get(("dam_break", "continuity", eos)) for eos in ("ideal_gas", "tait")}
    if any(v is None for v in key.values()):
        return
    sw_gas, scene = key["ideal_gas"]
    sw_tait, _ = key["tait"]
    b = 0  # the smallest dt and c0 of the map
    last = int(np.nonzero(sw_gas.valid[b])[0][-1])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    ts = scene.meta["time_scale"]
    for ax, sw, label in ((axes[0], sw_gas, "ideal gas p = kρ"), (axes[1], sw_tait, "Tait")):
        x, kind = sw.frames.x[b, last], sw.kind
        ax.scatter(x[kind != FLUID, 0], x[kind != FLUID, 1], s=2, c="0.6")
        ax.scatter(x[kind == FLUID, 0], x[kind == FLUID, 1], s=3, c=sw.frames.p[b, last][kind == FLUID], cmap="viridis")
        ax.set_aspect("equal")
        ax.set_title(f"{label}: T = {sw.frames.t[last] / ts:.2f}, {sw.status[b].message}", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path)


def main(argv=None):
    parser = argparse.ArgumentParser(description="stability maps and failure cases")
    parser.add_argument("--quick", action="store_true", help="small grids and short runs")
    parser.add_argument("--no-plot", action="store_true")
    add_out(parser)
    args = parser.parse_args(argv)
    if args.quick:
        cases = [("taylor_green", 12, 0.05, [0.5, 4.0], [5.0, 20.0]), ("dam_break", 6, 0.3, [0.5, 4.0], [5.0, 20.0])]
        kernels, ratios, nx_pair = ("cubic_spline", "wendland_c2"), (4.0,), 12
    else:
        cases = [("taylor_green", 20, 0.5, [0.5, 1.0, 2.0, 4.0, 8.0], [2.5, 5.0, 10.0, 20.0, 40.0]),
                 ("dam_break", 10, 2.0, [0.5, 1.0, 2.0, 4.0, 8.0], [2.5, 5.0, 10.0, 20.0])]
        kernels, ratios, nx_pair = ("cubic_spline", "wendland_c2"), (2.0, 2.5, 3.0, 3.5, 4.0), 20
    rows, limits, sweeps = [], {}, {}
    for name, n, t_end, fractions, factors in cases:
        for density in DENSITIES:
            for eos in EOSES:
                if args.quick and (density, eos) not in QUICK_MAPS[name]:
                    continue
                r, lim, sw, scene = run_map(name, density, eos, n, t_end, fractions, factors)
                rows += r
                limits[(name, density, eos)] = lim
                if name == "dam_break":
                    sweeps[(name, density, eos)] = (sw, scene)
                counts = {o: sum(x["outcome"] == o for x in r) for o in OUTCOMES}
                print(f"{name:12s} {density:10s} {eos:9s}: {counts} ({sw.wall_time:.1f} s)", flush=True)
    _write_csv(os.path.join(args.out, "stability_maps.csv"), rows)
    pair_rows, positions = [], {}
    for kernel in kernels:
        for ratio in ratios:
            row, xe = pairing(kernel, ratio, nx_pair)
            pair_rows.append(row)
            positions[(kernel, ratio)] = xe
            print(f"pairing {kernel:12s} h = {ratio:g} dx: min distance {row['min_distance']:.3f} dx, "
                  f"paired {100 * row['paired_fraction']:.1f} % ({row['status']})", flush=True)
    _write_csv(os.path.join(args.out, "stability_pairing.csv"), pair_rows)
    if not args.no_plot:
        _plot_maps(rows, limits, os.path.join(args.out, "stability_maps.png"))
        _plot_pairing(pair_rows, positions, os.path.join(args.out, "stability_pairing.png"))
        _plot_ideal_gas(sweeps, rows, os.path.join(args.out, "stability_ideal_gas.png"))
    return rows, pair_rows


if __name__ == "__main__":
    main()
