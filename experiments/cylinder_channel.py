"""Schäfer & Turek's cylinder in a channel, case 2D-1 (Re = 20): c_D, c_L and Δp against the reference.

    python experiments/cylinder_channel.py                  # ny = 41, 62, 82 to t = 8 s (about 13 minutes)
    python experiments/cylinder_channel.py --ny 41 --t-end 4
    python experiments/cylinder_channel.py --re-sweep       # c_D(Re), Re = 10, 20, 40 in one sweep (about 8 minutes)
    python experiments/cylinder_channel.py --case 2D-2 --ny 41 --t-end 8 --t-ramp 1   # the vortex street, Re = 100

`js.scenes.cylinder_channel` (D = 0.1 at (0.2, 0.2) in a channel 2.2 × 0.41, parabolic inflow
of U_max = 0.3, ν = 1e-3, ρ = 1; WCSPH with continuity density and δ-SPH, δ⁺ shifting, Morris
viscosity, no-slip walls, an inflow zone and an outflow zone) runs from the channel's
parabolic profile, with a frame every 0.05 s. c_D and c_L per frame come from the force of
the fluid on the cylinder's wall particles (``meta["drag_lift"]``, `js.probes.body_force`),
Δp from the Shepard-interpolated pressure at the cylinder's front and back points
(``meta["pressure_difference"]``). The mean and standard deviation over the second half of
the run are compared with Schäfer & Turek (1996): c_D = 5.5795, c_L = 0.010619,
Δp = 0.11752.

Writes experiments/results/cylinder_channel.{csv,png} (the summary per resolution; c_D(t),
c_L(t) and Δp(t)) and cylinder_channel_wake.png (the finest run's last frame), and prints
the summary (``wall_s_to_window``: the wall time to the averaging window's start, which is
where the run has reached its steady state; ``_2d2`` in the names for case 2D-2, with its
Strouhal number from c_L's strongest frequency, the share of c_L's power within ±20 % of
the reference shedding frequency, and the largest 5-frame means of c_D and c_L). Case 2D-2
runs with its scene's background pressure (2 ρ U_max²; ``--background 0`` to run without:
the wake's negative pressure opens voids and the run stops on the time-step guard). ``--re-sweep`` runs ν = 2e-3, 1e-3, 5e-4 (Re = 10,
20, 40) at ny = 41 to t = 4 s as one `js.sweep` (one compiled program, each member its own
dt) and writes experiments/results/cylinder_channel_re.{csv,png}: the mean c_D over
2–4 s of each member (``meta["drag_lift"](sweep, member=b)``, with the member's own ν).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import jaxsph as js
from _common import add_out, pyplot, save_figure, save_rows



def run(ny: int, t_end: float, case: str = "2D-1", every: float = 0.05, background: float | None = None,
        t_ramp: float = 0.0):
    """One resolution: ``(row, t, c_D, c_L, Δp)`` with the summary row over t >= t_end/2."""
    scene = js.scenes.cylinder_channel(ny, case=case, background=background, t_ramp=t_ramp)
    clock = []  # (t, wall clock) of each frame, from an observer
    start = time.perf_counter()
    res = js.simulate(scene, t_end, n_frames=int(round(t_end / every)) + 1, throw=False,
                      observers=[lambda t, state: clock.append((t, time.perf_counter()))])
    wall = time.perf_counter() - start
    to_window = next((c - start for t, c in clock if t >= 0.5 * t_end - 1e-9), float("nan"))
    c_d, c_l = scene.meta["drag_lift"](res)
    dp = scene.meta["pressure_difference"](res)
    t = np.asarray(res.frames.t)
    late = t >= 0.5 * t_end
    ref = scene.meta["reference"]
    window = t[late][-1] - t[late][0]
    flux = (res.zone_mass[late][-1] - res.zone_mass[late][0]) / window
    row = dict(
        ny=ny, d_over_dx=scene.meta["diameter"] / scene.meta["dx"], particles=scene.state.n, steps=res.steps,
        wall_s=round(wall, 1), wall_s_to_window=round(to_window, 1), status=res.status.message,
        retired=int(res.retired[-1]),
        c_d_mean=float(c_d[late].mean()), c_d_std=float(c_d[late].std()),
        c_d_error=float(c_d[late].mean() / ref["c_d"] - 1.0) if "c_d" in ref else float("nan"),
        c_l_mean=float(c_l[late].mean()), c_l_std=float(c_l[late].std()), dp_mean=float(dp[late].mean()), dp_std=float(dp[late].std()),
        dp_error=float(dp[late].mean() / ref["delta_p"] - 1.0) if "delta_p" in ref else float("nan"),
        mass_flux_in=float(flux[0]), mass_flux_out=float(flux[1]),
    )
    if case == "2D-2":  # the vortex street: St from c_L's strongest frequency, maxima of 5-frame means
        u_mean, diameter = scene.meta["u_mean"], scene.meta["diameter"]
        lift = c_l[late] - c_l[late].mean()
        freq = np.fft.rfftfreq(len(lift), every)
        power = np.abs(np.fft.rfft(lift)) ** 2
        row["strouhal"] = float(freq[1:][np.argmax(power[1:])] * diameter / u_mean)
        # Whether a vortex street is there at all: the share of c_L's power within ±20 % of
        # the reference shedding frequency (St = 0.3).
        f_ref = 0.3 * u_mean / diameter
        row["lift_power_near_st_0.3"] = float(power[np.abs(freq / f_ref - 1.0) <= 0.2].sum() / power[1:].sum())
        smooth = np.ones(5) / 5
        row["c_d_max"] = float(np.convolve(c_d[late], smooth, "valid").max())
        row["c_l_max"] = float(np.convolve(c_l[late], smooth, "valid").max())
    return row, t, c_d, c_l, dp, res


def write_wake(path, res, title):
    """The last frame: the fluid coloured by speed, the walls, the cylinder and the buffers."""
    plt = pyplot()

    kind, x, v = res.frames.kind[-1], res.frames.x[-1], res.frames.v[-1]
    fluid = kind == js.FLUID
    fig, ax = plt.subplots(figsize=(11, 2.6))
    dots = ax.scatter(x[fluid, 0], x[fluid, 1], c=np.linalg.norm(v[fluid], axis=1), s=0.6, cmap="viridis")
    for kind_of, colour in ((js.WALL, "0.3"), (js.INFLOW, "tab:red"), (js.OUTFLOW, "tab:blue")):
        ax.scatter(x[kind == kind_of, 0], x[kind == kind_of, 1], c=colour, s=0.3)
    ax.set_aspect("equal")
    ax.set_xlim(-0.1, 2.3)
    fig.colorbar(dots, ax=ax, label="|v| (m/s)", fraction=0.02)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    save_figure(fig, path)


def write_figure(path, series, reference, case="2D-1"):
    plt = pyplot()

    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for ny, (t, c_d, c_l, dp) in series.items():
        for ax, values in zip(axes, (c_d, c_l, dp)):
            ax.plot(t, values, lw=0.8, label=f"ny = {ny} (D/dx = {0.1 * ny / 0.41:.0f})")
    for ax, key, name in zip(axes, ("c_d", "c_l", "delta_p"), ("$c_D$", "$c_L$", r"$\Delta p$ (Pa)")):
        if key in reference:
            ax.axhline(reference[key], color="k", ls="--", lw=1, label="Schäfer & Turek")
        ax.set_ylabel(name)
    if case == "2D-1":
        axes[0].set_ylim(0, 12)
        axes[1].set_ylim(-3, 3)
        axes[2].set_ylim(-0.2, 0.5)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title(f"Cylinder in a channel, Schäfer & Turek {case} (Re = {reference['reynolds']:g})")
    fig.tight_layout()
    save_figure(fig, path)


def re_sweep(out, ny=41, t_end=4.0, nus=(2e-3, 1e-3, 5e-4)):
    """c_D(Re) from one sweep over ν; writes cylinder_channel_re.{csv,png}."""
    plt = pyplot()

    scene = js.scenes.cylinder_channel(ny)
    start = time.perf_counter()
    sw = js.sweep(scene, t_end=t_end, n_frames=int(round(t_end / 0.05)) + 1, nu=list(nus))
    wall = time.perf_counter() - start
    late = np.asarray(sw.frames.t) >= 0.5 * t_end
    rows = []
    for b, nu in enumerate(nus):
        c_d, c_l = scene.meta["drag_lift"](sw, member=b)
        rows.append(dict(nu=nu, reynolds=scene.meta["u_mean"] * scene.meta["diameter"] / nu, status=sw.status[b].message,
                         steps=int(sw.steps[b]), c_d_mean=float(c_d[late].mean()), c_d_std=float(c_d[late].std()),
                         c_l_mean=float(c_l[late].mean()), sweep_wall_s=round(wall, 1)))
        print(", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}" for k, v in rows[-1].items()),
              flush=True)
    save_rows(os.path.join(out, "cylinder_channel_re.csv"), rows)
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.errorbar([r["reynolds"] for r in rows], [r["c_d_mean"] for r in rows], [r["c_d_std"] for r in rows],
                marker="o", capsize=3, label=f"jaxsph, one sweep, D/dx = {0.1 * ny / 0.41:.0f} (bars: frame scatter)")
    ref = js.scenes.SCHAEFER_TUREK["2D-1"]
    ax.plot([ref["reynolds"]], [ref["c_d"]], "k*", ms=10, label="Schäfer & Turek 2D-1")
    ax.set_xscale("log")
    ax.set_xlabel("Re = U_mean D / ν")
    ax.set_ylabel("$c_D$")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, os.path.join(out, "cylinder_channel_re.png"))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ny", type=int, nargs="+", default=[41, 62, 82])
    parser.add_argument("--t-end", type=float, default=8.0)
    add_out(parser)
    parser.add_argument("--re-sweep", action="store_true", help="c_D(Re) from one sweep over ν instead")
    parser.add_argument("--case", default="2D-1", choices=sorted(js.scenes.SCHAEFER_TUREK))
    parser.add_argument("--background", type=float, default=None,
                        help="background pressure in units of ρ U_max² (cylinder_channel's background; "
                             "default the case's)")
    parser.add_argument("--t-ramp", type=float, default=0.0, help="start from rest, the inflow rising over this time")
    args = parser.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    if args.re_sweep:
        re_sweep(args.out)
        return
    rows, series = [], {}
    every = 0.05 if args.case == "2D-1" else 0.01
    for ny in args.ny:
        row, t, c_d, c_l, dp, res = run(ny, args.t_end, args.case, every, args.background, args.t_ramp)
        rows.append(row)
        series[ny] = (t, c_d, c_l, dp)
        print(", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}" for k, v in row.items()),
              flush=True)
    name = "cylinder_channel" if args.case == "2D-1" else "cylinder_channel_2d2"
    write_wake(os.path.join(args.out, f"{name}_wake.png"), res,
               f"Schäfer & Turek {args.case}, ny = {args.ny[-1]}: the wake at t = {res.frames.t[-1]:.3g} s")
    save_rows(os.path.join(args.out, f"{name}.csv"), rows)
    write_figure(os.path.join(args.out, f"{name}.png"), series, js.scenes.SCHAEFER_TUREK[args.case], args.case)


if __name__ == "__main__":
    main()
