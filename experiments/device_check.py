"""The accelerator check: throughput at scale, a vectorised sweep against solo runs, and a short
run compared with the CPU, in one process of at most a few minutes.

    python experiments/device_check.py --out DIR             # on the accelerator
    python experiments/device_check.py --quick --out DIR     # tiny sizes (a smoke test on a CPU)

1. Throughput: Taylor–Green with the seed's physics (cubic spline, h = 2·dx, summation density,
   linear EOS, Morris viscosity, leapfrog, float32, a fixed acoustic dt), warm `simulate`, in 2D
   at 10⁵, 10⁶ and 10⁷ particles and in 3D at 10⁵ and 10⁶ (the 2D field extruded): particle-
   steps/s, the first call's compile time and the device's peak memory. A size that does not
   fit is recorded as such and the larger ones of that dimension are skipped; so is every
   size once the time budget is spent.
2. Sweep: 64 Taylor–Green members (nx = 50) over ν as one `js.sweep` with ``vectorize=64``
   (one vmapped loop on the device) against four of the members run alone: member-particle-
   steps/s of both and the largest difference of the members' final velocities.
3. Against the CPU: the default Taylor–Green scene (nx = 32, 50 steps of a fixed dt) on the
   accelerator and on the host's CPU device of the same process; the largest velocity
   difference relative to the largest speed.
4. Scaling over the devices (where there are several): the seed-physics Taylor–Green of
   part 1 split over 1, 2, 4, ... devices (`simulate(..., mesh=d)`), weak (10⁶ particles per
   device; the total grows with d) and strong (4·10⁶ in all): particle-steps/s, the
   efficiency rate(d) / (d · rate(1)), the peak memory of the fullest device, and the
   largest velocity difference from the run on one device.

Writes DIR/device_check.json (atomically) with the device's name; prints one line per case.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import numpy as np

import jaxsph as js
from jaxsph.io import atomic_path
from _common import add_out

SEED_MODEL2 = js.Model(dim=2, kernel="cubic_spline", density="summation", eos="linear", viscosity="morris")
SEED_MODEL3 = SEED_MODEL2.replace(dim=3)


def _fixed_dt(scene):
    """The scene's acoustic limit C h/(c0 + U) as a fixed step."""
    dt = float(scene.params.cfl) * float(scene.params.h) / (scene.meta["c0"] + scene.meta["u0"])
    return scene.replace(params=scene.params.replace(dt=dt)), dt


def _peak_bytes(devices=1):
    peaks = [(d.memory_stats() or {}).get("peak_bytes_in_use") for d in jax.devices()[:devices]]
    return None if None in peaks else max(peaks)


def throughput(dim, nx, n_steps):
    model = SEED_MODEL2 if dim == 2 else SEED_MODEL3
    scene, dt = _fixed_dt(js.scenes.taylor_green(nx=nx, dim=dim, model=model, h_over_dx=2.0, dtype=np.float32))
    cold = js.simulate(scene, t_end=dt * n_steps, n_frames=2)
    warm = js.simulate(scene, t_end=dt * n_steps, n_frames=2)
    n = scene.state.n
    return dict(case=f"taylor_green_{dim}d", nx=nx, particles=n, steps=warm.steps,
                particle_steps_per_s=warm.steps * n / warm.wall_time, wall_time_s=warm.wall_time,
                compile_time_s=cold.compile_time, peak_device_bytes=_peak_bytes(), status=warm.status.message)


def sweep_against_solo(members, nx, n_steps, solo=4):
    scene, dt = _fixed_dt(js.scenes.taylor_green(nx=nx, model=SEED_MODEL2, h_over_dx=2.0, dtype=np.float32))
    nus = np.geomspace(1e-3, 1e-2, members)
    t_end = dt * n_steps
    js.sweep(scene, t_end=t_end, n_frames=2, nu=nus, vectorize=members)
    sw = js.sweep(scene, t_end=t_end, n_frames=2, nu=nus, vectorize=members)
    rate = float(np.sum(sw.steps)) * scene.state.n / sw.wall_time
    picks = np.linspace(0, members - 1, solo).astype(int)
    js.simulate(scene.replace(params=scene.params.replace(nu=float(nus[0]))), t_end=t_end, n_frames=2)
    start, steps, diff = time.perf_counter(), 0, 0.0
    for b in picks:
        res = js.simulate(scene.replace(params=scene.params.replace(nu=float(nus[b]))), t_end=t_end, n_frames=2)
        steps += res.steps
        diff = max(diff, float(np.max(np.abs(np.asarray(sw.frames.v[b, -1]) - np.asarray(res.frames.v[-1])))))
    solo_rate = steps * scene.state.n / (time.perf_counter() - start)
    return dict(case="sweep_vectorized", members=members, nx=nx, steps=n_steps,
                member_particle_steps_per_s=rate, solo_particle_steps_per_s=solo_rate,
                max_velocity_difference=diff, ok=[s.ok for s in sw.status].count(True))


def scaling(mode, size, counts, n_steps):
    """Rows of the split Taylor–Green over ``counts`` devices: ``size`` particles per device
    (``mode`` "weak") or in all ("strong")."""
    rows, rate_one, v_one = [], None, None
    for d in counts:
        nx = int(round(np.sqrt(size * d if mode == "weak" else size)))
        scene, dt = _fixed_dt(js.scenes.taylor_green(nx=nx, model=SEED_MODEL2, h_over_dx=2.0, dtype=np.float32))
        t_end = dt * n_steps
        cold = js.simulate(scene, t_end=t_end, n_frames=2, mesh=d, keep_frames=False)
        warm = js.simulate(scene, t_end=t_end, n_frames=2, mesh=d, keep_frames=False)
        n = scene.state.n
        rate = warm.steps * n / warm.wall_time
        v = np.asarray(warm.state.v)
        if rate_one is None:
            rate_one, v_one = rate, v
        diff = float(np.max(np.abs(v - v_one))) if mode == "strong" else None
        rows.append(dict(case=f"scaling_{mode}", devices=d, nx=nx, particles=n, steps=warm.steps,
                         particle_steps_per_s=rate, efficiency=rate / (d * rate_one),
                         wall_time_s=warm.wall_time, compile_time_s=cold.compile_time,
                         peak_device_bytes=_peak_bytes(d), max_velocity_difference_from_one=diff,
                         status=warm.status.message))
    return rows


def against_cpu(nx, n_steps):
    scene = js.scenes.taylor_green(nx=nx, dtype=np.float32)
    scene = scene.replace(params=scene.params.replace(dt=2e-4))
    here = js.simulate(scene, t_end=2e-4 * n_steps, n_frames=2)
    with jax.default_device(jax.devices("cpu")[0]):
        cpu = js.simulate(scene, t_end=2e-4 * n_steps, n_frames=2)
    v_here, v_cpu = np.asarray(here.frames.v[-1]), np.asarray(cpu.frames.v[-1])
    return dict(case="against_cpu", nx=nx, steps=n_steps,
                max_velocity_difference_over_max_speed=float(np.max(np.abs(v_here - v_cpu)) / np.max(np.abs(v_cpu))))


def main(argv=None):
    parser = argparse.ArgumentParser(description="accelerator check")
    add_out(parser, what="folder for the JSON file")
    parser.add_argument("--quick", action="store_true", help="tiny sizes, a smoke test")
    parser.add_argument("--budget", type=float, default=240.0, help="seconds for the throughput part")
    args = parser.parse_args(argv)

    device = jax.devices()[0]
    report = dict(device=str(device.device_kind), platform=device.platform, jax=jax.__version__, cases=[])
    print(f"device: {device.device_kind} ({device.platform}), JAX {jax.__version__}", flush=True)
    sizes = {2: [20, 40], 3: [8]} if args.quick else {2: [316, 1000, 3162], 3: [46, 100]}
    n_steps = 20 if args.quick else 100
    start = time.perf_counter()
    for dim, nxs in sizes.items():
        for nx in nxs:
            if time.perf_counter() - start > args.budget:
                report["cases"].append(dict(case=f"taylor_green_{dim}d", nx=nx, status="skipped: time budget"))
                continue
            try:
                row = throughput(dim, nx, n_steps)
            except Exception as err:  # out of device memory: record it, skip the larger sizes
                report["cases"].append(dict(case=f"taylor_green_{dim}d", nx=nx, status=f"failed: {type(err).__name__}: "
                                            f"{str(err).splitlines()[0][:200]}"))
                print(f"{dim}D nx = {nx}: failed ({type(err).__name__})", flush=True)
                break
            report["cases"].append(row)
            print(f"{dim}D nx = {nx}: {row['particles']:,} particles, {row['particle_steps_per_s'] / 1e6:.1f} M "
                  f"particle-steps/s, compile {row['compile_time_s']:.1f} s, peak {row['peak_device_bytes']}",
                  flush=True)
    members, nx = (4, 16) if args.quick else (64, 50)
    row = sweep_against_solo(members, nx, 20 if args.quick else 200)
    report["cases"].append(row)
    print(f"sweep of {members}: {row['member_particle_steps_per_s'] / 1e6:.1f} M member-particle-steps/s against "
          f"{row['solo_particle_steps_per_s'] / 1e6:.1f} M solo; max |Δv| {row['max_velocity_difference']:.2e}",
          flush=True)
    n_dev = len(jax.devices())
    counts = [2 ** i for i in range(int(np.log2(n_dev)) + 1)]
    if n_dev == 1:
        report["cases"].append(dict(case="scaling", status="skipped: one device"))
    for mode, size in (("weak", 2_500 if args.quick else 1_000_000), ("strong", 10_000 if args.quick else 4_000_000)):
        if n_dev == 1:
            break
        try:
            rows = scaling(mode, size, counts, 10 if args.quick else 50)
        except Exception as err:  # out of device memory: record it
            report["cases"].append(dict(case=f"scaling_{mode}", status=f"failed: {type(err).__name__}: "
                                        f"{str(err).splitlines()[0][:200]}"))
            continue
        report["cases"].extend(rows)
        for row in rows:
            print(f"{mode} scaling, {row['devices']} devices: {row['particles']:,} particles, "
                  f"{row['particle_steps_per_s'] / 1e6:.2f} M particle-steps/s, efficiency {row['efficiency']:.2f}, "
                  f"peak {row['peak_device_bytes']}", flush=True)
    row = against_cpu(16 if args.quick else 32, 10 if args.quick else 50)
    report["cases"].append(row)
    print(f"against the CPU: max |Δv|/max|v| {row['max_velocity_difference_over_max_speed']:.2e}", flush=True)
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "device_check.json")
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        json.dump(report, f, indent=2)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
