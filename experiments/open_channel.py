"""The open Poiseuille channel: inflow, outflow, five flow-through times.

    python experiments/open_channel.py            # H/30, L = 2H, to t = 15 s (a few minutes on 2 CPU cores)
    python experiments/open_channel.py --ny 10 20 30

`js.scenes.open_channel(ny)` (Re = U_mean H/ν = 10, Mach 0.1, a parabolic inflow of
U_max = 1 m/s, p = 0 at the outflow) runs from its steady solution to t = 15 s, five
flow-through times L/U_mean. Per frame (every 0.25 s): the RMS and the largest error of the
fluid's u against 4 U y (H − y)/H² in units of U_max, the fluid particle count, and the mass
through each face; over the last flow-through time, the mass flux in and out against
ρ U_mean H (from the end points of the window, and as the least-squares slope of the mass
through each face against time over the window's frames: the end points count whole
particles, up to one per lane either way) and the mean profile's largest error (lanes of dx).
``--outflow`` picks the outflow conditions (`zones.Zone.condition`, both by default).

Writes experiments/results/open_channel.csv (one row per resolution) and prints it.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import jaxsph as js
from _common import add_out, save_rows

FLOW_THROUGHS = 5


def run(ny: int, outflow: str = "pressure"):
    scene = js.scenes.open_channel(ny, outflow=outflow)
    through = scene.meta["length"] / scene.meta["u_mean"]
    t_end = FLOW_THROUGHS * through
    start = time.perf_counter()
    res = js.simulate(scene, t_end, n_frames=int(round(t_end / 0.25)) + 1)
    wall = time.perf_counter() - start
    u_max, dx = scene.meta["u_max"], scene.meta["dx"]
    t = np.asarray(res.frames.t)
    rms, worst, counts, profiles = [], [], [], []
    for k in range(len(t)):
        fluid = res.frames.kind[k] == js.FLUID
        x, v = res.frames.x[k][fluid], res.frames.v[k][fluid]
        error = v[:, 0] - scene.meta["exact_velocity"](x[:, 1])
        rms.append(np.sqrt(np.mean(error**2)) / u_max)
        worst.append(np.abs(error).max() / u_max)
        counts.append(int(fluid.sum()))
        lanes = np.floor(x[:, 1] / dx).astype(int)
        profiles.append([error[lanes == j].mean() / u_max for j in range(ny)])
    last = t >= t_end - through
    k0 = np.flatnonzero(last)[0]
    flux = (res.zone_mass[-1] - res.zone_mass[k0]) / (t[-1] - t[k0])
    # The mean rate as the least-squares slope of the cumulative mass over the window: the
    # end-point difference counts whole particles (up to one per lane either way), the slope
    # averages over the frames.
    slope = np.polyfit(t[last], res.zone_mass[last], 1)[0]
    return dict(
        ny=ny, outflow=outflow, particles=scene.state.n, steps=res.steps, wall_s=round(wall, 1), status=res.status.message,
        retired=int(res.retired[-1]), rms_u_last=float(np.max(np.asarray(rms)[last])),
        max_u_last=float(np.max(np.asarray(worst)[last])),
        mean_profile_error_last=float(np.max(np.abs(np.mean(np.asarray(profiles)[last], axis=0)))),
        flux_in=float(flux[0]), flux_out=float(flux[1]), flux_exact=float(scene.meta["mass_flux"]),
        flux_in_out_difference=float(abs(flux[0] - flux[1]) / scene.meta["mass_flux"]),
        flux_in_fit=float(slope[0]), flux_out_fit=float(slope[1]),
        flux_fit_difference=float(abs(slope[0] - slope[1]) / scene.meta["mass_flux"]),
        fluid_count_min=int(np.min(np.asarray(counts)[last])), fluid_count_max=int(np.max(np.asarray(counts)[last])),
        fluid_count_start=counts[0],
    )


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ny", type=int, nargs="+", default=[30])
    parser.add_argument("--outflow", nargs="+", default=["pressure", "characteristic"],
                        choices=js.zones.OUTFLOW_CONDITIONS, help="the outflow zone's conditions to run")
    add_out(parser)
    args = parser.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    rows = []
    for ny in args.ny:
        for outflow in args.outflow:
            rows.append(run(ny, outflow))
            print(", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}" for k, v in rows[-1].items()),
                  flush=True)
    save_rows(os.path.join(args.out, "open_channel.csv"), rows)


if __name__ == "__main__":
    main()
