"""Speed against accuracy: error against wall time for each method variant and resolution.

    python experiments/speed_vs_accuracy.py            # every variant at 4 resolutions
    python experiments/speed_vs_accuracy.py --quick    # reference method only, small (the test)

Six scenes with a known answer (eight charts):

- Taylor–Green (Re = 100): L2 velocity error against the exact decay at t = 0.5, relative to U;
- Poiseuille and Couette start-up: max |u − series| / u_max at ν t/L² = 0.225 and 0.02;
- the hydrostatic tank: the L2 error of the pressure against ρ g (H − y) below one support
  radius from the surface, its RMS over the frames of t = 1–2 s;
- the resting drop (R = 1, σ = 1, ν = 0.05): the relative error of the mean pressure inside
  R/2 over t = 2.5–5 against the Laplace pressure σ/R; and (``droplet_period``) the scene's
  inviscid drop set oscillating (amplitude 0.1): its period over two Rayleigh periods against
  Rayleigh's;
- 2D dam break: max |Z − Z_∞| for T <= 2.5, Z_∞ the Richardson extrapolation of the default
  scene's front at a/20, a/40 and a/80 (`dam_break_convergence.py`; see `converged`); and
  (``dam_break_wall``) the RMS of the far-wall pressure at 0.1 column heights against its
  extrapolation over 3 <= T <= 5, through the impact and the run-up;

Each variant changes one choice of the scene's reference method (kernel with its usual
support, density method, δ-SPH, shifting, viscosity form, time-step rule, integrator,
float64; for the dam break and the tank also the incompressible DFSPH scheme). Each case runs twice:
the wall time is the second, warm run's; the first call's extra time (tracing, lowering and
compiling the program) is reported apart. For each scene the plot shows error
against wall time, one line per variant through its resolutions, the scene factory's default
drawn with stars, and the Pareto front (no other run is both faster and more accurate)
circled.

Writes speed_vs_accuracy_<scene>.{csv,png} to ``--out`` (experiments/results); a ``default``
column marks the scene's default.
"""

from __future__ import annotations

import argparse
import csv
import os

import jax

jax.config.update("jax_enable_x64", True)  # for the float64 variant; the others stay float32

import numpy as np

import jaxsph as js
from _common import RESULTS, add_out, pyplot, save_figure, save_rows
from dam_break_convergence import front_and_wall



def _tgv(n, kernel="wendland_c2", h_over_dx=3.0, density="continuity", diffusion=True, shifting="delta_plus",
         viscosity="morris", integrator="leapfrog", time_step="adaptive", dtype=np.float32,
         density_velocity="moving", scene_default=False):
    if scene_default:  # the scene as `taylor_green` makes it (its own model and h = 4dx)
        return js.scenes.taylor_green(nx=n, reynolds=100.0, dtype=dtype)
    # Particle shifting needs the leapfrog's half-step velocity; symplectic Euler runs without it.
    model = js.Model(kernel=kernel, density=density, eos="linear", viscosity=viscosity, integrator=integrator,
                     density_diffusion=diffusion and density != "summation",
                     particle_shifting=shifting if integrator == "leapfrog" else False, time_step=time_step,
                     density_velocity=density_velocity)
    return js.scenes.taylor_green(nx=n, reynolds=100.0, model=model, h_over_dx=h_over_dx, dtype=dtype)


def _channel(factory, gravity, n, kernel="cubic_spline", h_over_dx=2.0, density="summation", viscosity="morris",
             integrator="leapfrog", time_step="adaptive", dtype=np.float32):
    """A wall-bounded start-up flow (`factory`: Poiseuille, driven by a body force, or Couette)."""
    model = js.Model(kernel=kernel, density=density, eos="linear", viscosity=viscosity, integrator=integrator,
                     walls="no_slip", gravity=gravity, time_step=time_step)
    return factory(ny=n, model=model, h_over_dx=h_over_dx, dtype=dtype)


def _poiseuille(n, **choices):
    return _channel(js.scenes.poiseuille, True, n, **choices)


def _couette(n, **choices):
    return _channel(js.scenes.couette, False, n, **choices)


def _dam(n, kernel="wendland_c2", h_over_dx=3.0, density="continuity", diffusion=True, shifting=False,
         integrator="leapfrog", time_step="adaptive", dtype=np.float32, scheme="wcsph"):
    if scheme == "dfsph":  # the scene's own DFSPH model (cubic spline at h = 2dx, summation density)
        return js.scenes.dam_break(dx=1.0 / n, scheme="dfsph", dtype=dtype)
    model = js.Model(kernel=kernel, density=density, eos="tait", viscosity="none", artificial_viscosity="monaghan",
                     integrator=integrator, walls="no_slip", wall_suction=False, gravity=True,
                     density_diffusion=diffusion, particle_shifting=shifting, time_step=time_step)
    return js.scenes.dam_break(dx=1.0 / n, model=model, h_over_dx=h_over_dx, dtype=dtype)


def _tank(n, h_over_dx=2.0, dtype=np.float32, scheme=None, **changes):
    """The tank with the scene's own model, ``changes`` applied (a kernel with its support)."""
    base = js.scenes.hydrostatic_tank(nx=n, h_over_dx=h_over_dx, dtype=dtype, scheme=scheme)
    return base if not changes else js.scenes.hydrostatic_tank(nx=n, h_over_dx=h_over_dx, dtype=dtype,
                                                                model=base.model.replace(**changes))


def _droplet(amplitude, nu, n, h_over_dx=3.0, dtype=np.float32, **changes):
    """The drop with the scene's own model, ``changes`` applied."""
    base = js.scenes.droplet(nx=n, amplitude=amplitude, nu=nu, h_over_dx=h_over_dx, dtype=dtype)
    return base if not changes else js.scenes.droplet(nx=n, amplitude=amplitude, nu=nu, h_over_dx=h_over_dx,
                                                      dtype=dtype, model=base.model.replace(**changes))


def _drop(n, **choices):
    """The resting drop, ν = `DROP_NU`."""
    return _droplet(0.0, DROP_NU, n, **choices)


def _drop_wave(n, **choices):
    """The scene's inviscid drop (ν = 0), set oscillating (amplitude 0.1)."""
    return _droplet(0.1, 0.0, n, **choices)


VARIANTS = {
    "taylor_green": {
        "reference (delta+-SPH: Wendland C2 h=3dx, continuity + delta-SPH, delta+ shifting, Morris, adaptive dt, f32)": {},
        "density rate of the fluid velocity": dict(density_velocity="fluid"),
        "fluid-velocity density rate, normalised Morris": dict(density_velocity="fluid",
                                                               viscosity="morris_normalised"),
        "the scene's default (the above at h=4dx)": dict(scene_default=True),
        "Fickian shifting (A = 2)": dict(shifting="fickian"),
        "summation density": dict(density="summation", diffusion=False),
        "no shifting": dict(shifting=False),
        "cubic spline h=2dx": dict(kernel="cubic_spline", h_over_dx=2.0),
        "quintic spline h=3dx": dict(kernel="quintic_spline", h_over_dx=3.0),
        "one dt from the initial state": dict(time_step="initial"),
        "symplectic Euler (no shifting)": dict(integrator="symplectic_euler"),
        "float64": dict(dtype=np.float64),
    },
    "poiseuille": {
        "reference (cubic spline h=2dx, summation, Morris, leapfrog, adaptive dt, f32)": {},
        "Wendland C2 h=3dx": dict(kernel="wendland_c2", h_over_dx=3.0),
        "quintic spline h=3dx": dict(kernel="quintic_spline", h_over_dx=3.0),
        "continuity density": dict(density="continuity"),
        "Laplacian viscosity": dict(viscosity="laplacian"),
        "one dt from the initial state": dict(time_step="initial"),
        "symplectic Euler": dict(integrator="symplectic_euler"),
        "float64": dict(dtype=np.float64),
    },
    "dam_break": {
        "reference (Wendland C2 h=3dx, continuity + delta-SPH, alpha, walls that push, adaptive dt, f32)": {},
        "delta+ shifting": dict(shifting="delta_plus"),
        "cubic spline h=2dx": dict(kernel="cubic_spline", h_over_dx=2.0),
        "continuity without delta-SPH": dict(diffusion=False),
        "summation density": dict(density="summation", diffusion=False),
        "one dt from the initial state": dict(time_step="initial"),
        "symplectic Euler": dict(integrator="symplectic_euler"),
        "float64": dict(dtype=np.float64),
        "DFSPH (incompressible: cubic spline h=2dx, summation, alpha 0.075, f32)": dict(scheme="dfsph"),
    },
    "hydrostatic_tank": {
        "reference (cubic spline h=2dx, continuity + delta-SPH, alpha, walls that push, adaptive dt, f32)": {},
        "Wendland C2 h=3dx": dict(kernel="wendland_c2", h_over_dx=3.0),
        "continuity without delta-SPH": dict(density_diffusion=False),
        "walls that pull": dict(wall_suction=True),
        "one dt from the initial state": dict(time_step="initial"),
        "symplectic Euler": dict(integrator="symplectic_euler"),
        "float64": dict(dtype=np.float64),
        "DFSPH (incompressible: cubic spline h=2dx, summation)": dict(scheme="dfsph"),
    },
    "droplet": {
        "reference (Wendland C2 h=3dx, continuity, delta+ shifting, CSF, alpha, adaptive dt, f32)": {},
        "CSF with the Laplacian curvature": dict(surface_tension="csf_laplacian"),
        "no shifting": dict(particle_shifting=False),
        "with delta-SPH density diffusion": dict(density_diffusion=True),
        "quintic spline h=3dx": dict(kernel="quintic_spline"),
        "cubic spline h=2dx": dict(kernel="cubic_spline", h_over_dx=2.0),
        "one dt from the initial state": dict(time_step="initial"),
        "float64": dict(dtype=np.float64),
    },
}
VARIANTS["couette"] = {label: v for label, v in VARIANTS["poiseuille"].items() if "quintic" not in label}
VARIANTS["dam_break_wall"] = dict(VARIANTS["dam_break"])
VARIANTS["droplet_period"] = dict(VARIANTS["droplet"])
BUILD = {"taylor_green": _tgv, "poiseuille": _poiseuille, "dam_break": _dam, "dam_break_wall": _dam,
         "couette": _couette, "hydrostatic_tank": _tank, "droplet": _drop, "droplet_period": _drop_wave}
DEFAULTS = {"taylor_green": "the scene's default (the above at h=4dx)",
            **{name: next(iter(VARIANTS[name])) for name in VARIANTS if name != "taylor_green"}}
"""The variant of each scene that is the scene factory's default (its model and h)."""
FULL = {"taylor_green": [16, 24, 32, 48], "poiseuille": [6, 8, 10, 14], "dam_break": [10, 15, 20],
        "dam_break_wall": [10, 15, 20], "couette": [8, 14, 20, 28], "hydrostatic_tank": [10, 20, 30],
        "droplet": [10, 15, 20], "droplet_period": [10, 15, 20]}
QUICK = {"taylor_green": [12, 24], "poiseuille": [6, 10], "dam_break": [8], "dam_break_wall": [8],
         "couette": [6, 10], "hydrostatic_tank": [10], "droplet": [10], "droplet_period": [10]}  # dam break to T = 1
# Variants whose error must fall with resolution (the quick test checks them).
CONVERGENT = ("taylor_green", "poiseuille", "couette")
COUETTE_T = 0.02
"""Couette's ν t / L² (L = 1 mm, ν = 1e-6): in the start-up, where the profile is far from the
steady line that any resolution holds to rounding."""
TANK_T = (1.0, 2.0)
"""The tank's window (s): its pressure error is the RMS over the window's frames (every 0.2 s)
of each frame's L2 error, so that the start-up's sloshing and acoustic waves count."""
DROP_NU = 0.05
"""The resting drop's viscosity: without one (the scene's ν = 0) its pressure rings by more
than half the Laplace jump from frame to frame, and no window's mean measures the jump."""
DROP_T = (2.5, 5.0)
"""The resting drop's window: its Laplace-pressure error is that of the mean inner pressure
over the window's frames (every 0.1), as `experiments/droplets.py` reads σ_eff."""


def _run(scene, t_end, n_frames):
    """Simulate twice: the first call traces and compiles, the second is the warm run timed.
    A fluid particle that leaves the domain fails the run (``max_retired = 0``): an accuracy
    measured on a fluid that lost particles is no result."""
    scene = scene.replace(params=scene.params.replace(max_retired=0.0))
    cold = js.simulate(scene, t_end=t_end, n_frames=n_frames, throw=False)
    warm = js.simulate(scene, t_end=t_end, n_frames=n_frames, throw=False)
    return warm, cold.wall_time - warm.wall_time


def measure(name, n, options, dam_T=2.5):
    """Run one variant at one resolution; returns (error, warm wall time, first-call overhead
    (tracing and compilation), status, particles)."""
    scene = BUILD[name](n, **options)
    if name == "taylor_green":
        t = 0.5  # past the stretching of the lattice at the stagnation points near t = 0.2
        res, overhead = _run(scene, t, 2)
        error = float(scene.meta["velocity_error"](res.frames.x[-1], res.frames.v[-1], t)) if res.status.ok else np.nan
    elif name in ("poiseuille", "couette"):
        t = 0.225 if name == "poiseuille" else COUETTE_T  # ν t / L² with L = 1 mm, ν = 1e-6
        res, overhead = _run(scene, t, 2)
        fluid = res.kind == js.FLUID
        y, u = res.frames.x[-1][fluid, 1], res.frames.v[-1][fluid, 0]
        error = float(np.max(np.abs(u - scene.meta["exact_velocity"](y, t))) / scene.meta["u_max"])
        error = error if res.status.ok else np.nan
    elif name == "hydrostatic_tank":
        t0, t1 = TANK_T
        res, overhead = _run(scene, t1, 11)
        fluid = res.kind == js.FLUID
        errors = []
        for t, x, p in zip(res.frames.t, res.frames.x, res.frames.p):
            if t >= t0 - 1e-9:
                y, p = x[fluid, 1], p[fluid]
                deep = y < scene.meta["height"] - float(scene.params.h)  # below the surface's kernel deficit
                exact = scene.meta["exact_pressure"](y[deep])
                errors.append(np.sum((p[deep] - exact) ** 2) / np.sum(exact**2))
        error = float(np.sqrt(np.mean(errors))) if res.status.ok else np.nan
    elif name == "droplet":
        t0, t1 = DROP_T
        res, overhead = _run(scene, t1, 51)
        jump = scene.meta["laplace_pressure"]
        inner = []
        for t, x, p in zip(res.frames.t, res.frames.x, res.frames.p):
            if t >= t0 - 1e-9:
                r = np.hypot(*(x - x.mean(axis=0)).T)
                inner.append(p[r < 0.5 * scene.meta["radius"]].mean())
        error = float(abs(np.mean(inner) - jump) / jump) if res.status.ok else np.nan
    elif name == "droplet_period":
        rayleigh = 2 * np.pi / scene.meta["rayleigh_omega"]
        res, overhead = _run(scene, 2 * rayleigh, 81)
        period = js.scenes.oscillation_period(res.frames.t, js.scenes.deformation(res.frames.x))
        error = float(abs(period / rayleigh - 1.0)) if res.status.ok else np.nan
    elif name == "dam_break_wall":
        res, overhead = _run(scene, 5.0 * scene.meta["time_scale"], 101)
        error = np.nan
        if res.status.ok:
            wall = front_and_wall(scene, res)[1]
            error = float(np.sqrt(np.mean((wall - converged("far-wall pressure")[1]) ** 2)))
    else:
        ts = scene.meta["time_scale"]
        res, overhead = _run(scene, dam_T * ts, int(round(dam_T * 10)) + 1)
        T = res.frames.t / ts
        Z = np.asarray(js.probes.front_position(res.frames.x, res.kind)) / scene.meta["a"]
        T_ref, Z_ref = converged("front")
        sel = T_ref <= dam_T
        error = float(np.max(np.abs(np.interp(T_ref[sel], T[: len(Z)], Z) - Z_ref[sel]))) if res.status.ok else np.nan
    return error, res.wall_time, overhead, res.status.message, scene.state.n


CONVERGED_FRONT = os.path.join(RESULTS, "dam_break_convergence.csv")
"""The dam break's converged front: the Richardson extrapolation of the default scene's a/20,
a/40 and a/80 fronts (``python experiments/dam_break_convergence.py``)."""


def converged(history):
    """(T, f_∞) of ``history`` ("front", T <= 2.5; "far-wall pressure", 3 <= T <= 5, p/(ρ0 g a)
    smoothed over ΔT = 0.2) from `CONVERGED_FRONT`. The dam break's accuracy is measured
    against it rather than against Martin & Moyce's front, from which every resolution's
    front departs by a systematic lag of the experiment (its gate's opening): against the
    experiment a coarse run can come out closer than a fine one by chance."""
    with open(CONVERGED_FRONT, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["history"] == history]
    return np.array([float(r["T"]) for r in rows]), np.array([float(r["richardson"]) for r in rows])


def pareto(rows):
    """Mark the rows no other row beats in both wall time and error, and the scene's default."""
    for r in rows:
        r["default"] = r["variant"] == DEFAULTS[r["scene"]]
        r["pareto"] = bool(np.isfinite(r["error"])) and not any(
            o is not r and np.isfinite(o["error"]) and o["wall_s"] <= r["wall_s"] and o["error"] <= r["error"]
            and (o["wall_s"] < r["wall_s"] or o["error"] < r["error"]) for o in rows)
    return rows


def run_scene(name, resolutions, variants):
    rows = []
    for label in variants:
        for n in resolutions:
            error, wall, compile_s, status, particles = measure(name, n, VARIANTS[name][label],
                                                                dam_T=2.5 if len(resolutions) > 1 else 1.0)
            rows.append(dict(scene=name, variant=label, resolution=n, particles=particles, error=error,
                             wall_s=wall, first_call_overhead_s=compile_s, status=status))
            print(f"{name:12s} {label[:40]:40s} n={n:3d}: error {error:.4g}, {wall:.2f} s "
                  f"(+{compile_s:.1f} s tracing and compiling on the first call)"
                  f" {status}", flush=True)
    return pareto(rows)


def write_csv(path, rows):
    save_rows(path, rows)


def plot(name, rows, path):
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(13.5, 5.5))
    for label in dict.fromkeys(r["variant"] for r in rows):
        sel = [r for r in rows if r["variant"] == label]
        default = label == DEFAULTS[name]
        ax.plot([r["wall_s"] for r in sel], [r["error"] for r in sel], "*-" if default else "o-", ms=10 if default else 4,
                lw=2.5 if default else 1.5, label=label + (" [default]" if default and "default" not in label else ""),
                zorder=3 if default else 2)
    front = sorted((r for r in rows if r["pareto"]), key=lambda r: r["wall_s"])
    ax.plot([r["wall_s"] for r in front], [r["error"] for r in front], "o", ms=11, mfc="none", mec="k",
            label="Pareto front")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time of a warm run (s)")
    ax.set_ylabel({"taylor_green": "L2 velocity error / U at t = 0.5",
                   "poiseuille": "max |u - series| / u_max at νt/L² = 0.225",
                   "couette": f"max |u - series| / u_max at νt/L² = {COUETTE_T:g}",
                   "hydrostatic_tank": f"RMS over t = {TANK_T[0]:g}–{TANK_T[1]:g} s of the L2 error of p against ρg(H − y)",
                   "droplet_period": "|T / T_Rayleigh - 1| of the inviscid drop (amplitude 0.1), two periods",
                   "droplet": f"|mean inner p over t = {DROP_T[0]:g}–{DROP_T[1]:g} − σ/R| / (σ/R), ν = {DROP_NU:g}",
                   "dam_break": "max |Z - Z_inf| for T <= 2.5 (Z_inf: Richardson limit of a/20-a/80)",
                   "dam_break_wall": "RMS of p - p_inf on the far wall at 0.1 column heights, 3 <= T <= 5, "
                                     "in ρ0 g a"}[name])
    ax.set_title(f"{name}: error against wall time (resolutions {sorted({r['resolution'] for r in rows})})")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    save_figure(fig, path)


def main(argv=None):
    parser = argparse.ArgumentParser(description="error against wall time per method variant")
    parser.add_argument("--quick", action="store_true", help="the reference method at small resolutions")
    parser.add_argument("--scenes", nargs="*", choices=list(VARIANTS), default=list(VARIANTS))
    add_out(parser)
    parser.add_argument("--no-plot", action="store_true")
    parser.add_argument("--variants", nargs="*", help="run only the variants whose label contains one of these")
    parser.add_argument("--merge", action="store_true",
                        help="replace those variants' rows in the existing CSV instead of writing a new one")
    args = parser.parse_args(argv)
    table = {}
    for name in args.scenes:
        variants = list(VARIANTS[name])[:1] if args.quick else list(VARIANTS[name])
        if args.variants:
            variants = [v for v in variants if any(key in v for key in args.variants)]
        rows = run_scene(name, (QUICK if args.quick else FULL)[name], variants)
        path = os.path.join(args.out, f"speed_vs_accuracy_{name}.csv")
        if args.merge and os.path.exists(path):
            with open(path, newline="") as f:
                # Rows of variants that are rerun now, or no longer defined, are dropped.
                kept = [r for r in csv.DictReader(f) if r["variant"] not in variants and r["variant"] in VARIANTS[name]]
            for r in kept:
                r.update(resolution=int(r["resolution"]), particles=int(r["particles"]), error=float(r["error"]),
                         wall_s=float(r["wall_s"]), first_call_overhead_s=float(r["first_call_overhead_s"]))
            order = list(VARIANTS[name])
            rows = pareto(sorted(kept + rows, key=lambda r: (order.index(r["variant"]), r["resolution"])))
        table[name] = rows
        write_csv(os.path.join(args.out, f"speed_vs_accuracy_{name}.csv"), rows)
        if not args.no_plot:
            plot(name, rows, os.path.join(args.out, f"speed_vs_accuracy_{name}.png"))
    return table


if __name__ == "__main__":
    main()
