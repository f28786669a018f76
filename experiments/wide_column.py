"""The wide dam break: a column twice as wide as high in a tank 5.366 H long, to τ = 8.

    python experiments/wide_column.py              # H/40 and H/80, about 10 minutes on 2 CPU cores
    python experiments/wide_column.py --ladder 20 40

The column of height H and width 2H in a tank 5.366 H long and 3 H high (the geometry of
Lobovský et al. 2014; the runup of the far wall needs the height) falls with the default
`dam_break` model, to τ = t·sqrt(g/H) = 8: through the impact on the far wall, the runup and
the plunging wave that falls back, with a frame every 0.0025 τ. For each resolution the run's status, whether every fluid
particle stayed in the tank at every frame, the closest approach of a fluid particle to the
far wall's face, and the far-wall pressure at 0.1 H … 0.5 H (Shepard-interpolated from the
fluid at the wall face, `meta["pressure_probes"]`), with the time and height of the first
impact peak at 0.1 H: the largest reading within ``PEAK_WINDOW`` of the first frame that
reads more than ½ ρgH.

Writes wide_column.{csv,png} (the pressure histories) and wide_column_summary.csv (per
resolution: status, whether every fluid particle stayed inside, the closest approach to the
far face in dx, the first impact peak at 0.1 H) to ``--out`` (experiments/results) and
prints the summary. ``--compare CSV`` adds the first impact peak of a stored run's
wide_column.csv (its first resolution; or a table of ``tau`` and ``p_0.1H`` alone) to the
summary, as the row ``stored``.
"""

from __future__ import annotations

import argparse
import csv
import os

import jax
import numpy as np

import jaxsph as js
from jaxsph.kernels import get_kernel
from _common import add_out, pyplot, save_figure, save_rows

TAU_END = 8.0
FRAMES = 3201  # every 0.0025 τ: an impact pulse lasts about 0.03 τ
PEAK_WINDOW = 0.5
HEIGHTS = (0.1, 0.2, 0.3, 0.4, 0.5)


def scene(n):
    """The wide column at dx = H/n (H = 1 m)."""
    return js.scenes.dam_break(dx=1.0 / n, column_width=2.0, column_height=1.0, tank_length=5.366, tank_height=3.0)


def run(n, frames=FRAMES):
    """Run the wide column at dx = H/n to τ = 8: ``(result, tau [F], pressure [F, 5])`` with
    the far-wall pressures in units of ρ0 g H (frames up to the last good one)."""
    sc = scene(n)
    g = sc.meta["g"]
    ts = 1.0 / np.sqrt(g / sc.meta["column_height"])
    res = js.simulate(sc, t_end=TAU_END * ts, n_frames=frames, throw=False)
    kernel = get_kernel(sc.model.kernel, sc.model.dim)
    probes = sc.meta["pressure_probes"]
    m, h = np.asarray(sc.state.m), float(sc.params.h)
    at_probes = jax.jit(lambda x, rho, pk: js.probes.wall_pressure(probes, x, m, rho, pk, res.kind, kernel, h))
    p = np.stack([np.asarray(at_probes(x, rho, pk)) for x, rho, pk in zip(res.frames.x, res.frames.rho, res.frames.p)])
    return res, np.asarray(res.frames.t) / ts, p / (float(sc.params.rho0) * g * sc.meta["column_height"])


def inside(res):
    """Whether every fluid particle lies in the tank (``res.scene``'s domain) at every frame."""
    sc = res.scene
    x = res.frames.x[:, res.kind == js.FLUID]
    return bool(np.all((x >= np.asarray(sc.domain.lower)) & (x <= np.asarray(sc.domain.upper))))


def closest_to_far_wall(res):
    """The smallest distance of a fluid particle to the far wall's face over the run, in dx."""
    sc = res.scene
    x = res.frames.x[:, res.kind == js.FLUID, 0]
    return float((sc.meta["tank_length"] - x.max()) / sc.meta["dx"])


def first_peak(tau, p):
    """``(τ, p)`` of the first impact peak of one probe's history: the largest reading within
    ``PEAK_WINDOW`` of the first frame above ½ ρgH (None where no frame reads that much)."""
    above = np.flatnonzero(p > 0.5)
    if not len(above):
        return None
    window = (tau >= tau[above[0]]) & (tau <= tau[above[0]] + PEAK_WINDOW)
    k = int(np.flatnonzero(window)[np.argmax(p[window])])
    return float(tau[k]), float(p[k])


def main(argv=None):
    parser = argparse.ArgumentParser(description="the wide dam-break column to tau = 8")
    parser.add_argument("--ladder", type=int, nargs="+", default=[40, 80])
    parser.add_argument("--no-plot", action="store_true")
    parser.add_argument("--compare", help="a stored run's wide_column.csv whose first impact peak to add")
    add_out(parser)
    args = parser.parse_args(argv)
    histories, summary = {}, []
    for n in args.ladder:
        res, tau, p = run(n)
        histories[n] = (tau, p)
        peak = first_peak(tau, p[:, 0])
        summary.append(dict(resolution=f"H/{n}", particles=res.scene.state.n, steps=res.steps, status=res.status.message,
                            inside=inside(res), closest_to_far_wall_dx=closest_to_far_wall(res),
                            first_peak_tau=float("nan") if peak is None else peak[0],
                            first_peak_p=float("nan") if peak is None else peak[1]))
        print(f"H/{n}: {res.scene.state.n} particles, {res.steps} steps, {res.wall_time:.0f} s, {res.status.message}; "
              f"every fluid particle inside: {inside(res)}; closest to the far face "
              f"{closest_to_far_wall(res):.2f} dx; first impact peak at 0.1 H: "
              + ("none" if peak is None else f"{peak[1]:.2f} ρgH at τ = {peak[0]:.3f}"), flush=True)
    if args.compare:
        with open(args.compare, newline="") as f:
            stored = list(csv.DictReader(f))
        first = stored[0].get("resolution", "")
        stored = [r for r in stored if r.get("resolution", "") == first]
        peak = first_peak(np.array([float(r["tau"]) for r in stored]), np.array([float(r["p_0.1H"]) for r in stored]))
        row = dict.fromkeys(summary[0], "") if summary else {}
        row.update(resolution=f"stored {first}".strip(), first_peak_tau=float("nan") if peak is None else peak[0],
                   first_peak_p=float("nan") if peak is None else peak[1])
        summary.append(row)
    save_rows(os.path.join(args.out, "wide_column_summary.csv"), summary)
    save_rows(os.path.join(args.out, "wide_column.csv"), [
        dict(resolution=f"H/{n}", tau=float(t), **{f"p_{y:.1f}H": float(v) for y, v in zip(HEIGHTS, p[k])})
        for n, (tau, p) in histories.items() for k, t in enumerate(tau)])
    if not args.no_plot:
        plt = pyplot()

        fig, axes = plt.subplots(len(HEIGHTS), 1, figsize=(8, 9), sharex=True)
        for ax, k in zip(axes, range(len(HEIGHTS))):
            for n, (tau, p) in histories.items():
                ax.plot(tau, p[:, k], lw=0.8, label=f"H/{n}")
            ax.set_ylabel(f"p/ρgH, {HEIGHTS[k]:.1f} H")
        axes[0].legend(fontsize=8)
        axes[-1].set_xlabel("τ = t sqrt(g/H)")
        fig.suptitle("wide column (2H × H, tank 5.366 H): far-wall pressure")
        fig.tight_layout()
        save_figure(fig, os.path.join(args.out, "wide_column.png"))


if __name__ == "__main__":
    main()
