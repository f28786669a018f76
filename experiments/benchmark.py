"""Throughput benchmark: particle-steps per second of the compiled time loop.

Taylor–Green 2D with the seed's physics (cubic spline, h = 2·dx, about 12 neighbours; summation
density, linear EOS, Morris viscosity, leapfrog), at nx = 50, 100, 200, 400 and 800, float32 and
float64 (nx = 800 in float32 only). For each case it reports particles, particle-steps/s of warm
runs (the median of three), the fixed cost of a call (from runs of half the steps), the
neighbour-list regrowths of a run, the compile time of the first run, and the share of the
step spent on the neighbour list (the skin check plus the rebuilds it triggers), found by updating
the list alone along the positions of a real trajectory. With ``--numba-python`` (an
interpreter that has numba) it runs the hand-written numba step of the same physics
(``--numba-script``, ``limit_numba.py``) right before and right after each float32 size
from nx = 100 and records the ratio to the geometric mean of the two: this machine drifts
within minutes, so only a ratio taken in the same run counts, and the two numba rates show
how far it drifted while jaxsph ran. The same interpreter runs the default 2D dam break in a
hand-written numba step of the same scheme (``numba_dam_break.py``) right after jaxsph's runs of
it (``--only dam_break`` at a/50 to T = 3, ``--only splishsplash`` at a/33 to t = 1 s).

    python experiments/benchmark.py            # all sizes (about 15 minutes on 2 cores)
    python experiments/benchmark.py --quick    # nx = 50, 100 only; sweeps of 1 and 4 members
    python experiments/benchmark.py --only taylor_green --numba-python ../venv-numba/bin/python

It also runs 3D Taylor–Green at nx = 20, 40, 60 and 100 (10⁶ particles), each in a fresh
process, for the throughput of its steps and its peak memory; times `js.sweep` over B = 1, 4, 16, 64 members of
Taylor–Green nx = 50 against solo runs of the same members (member-particle-steps/s, compile
time; and B = 16 vectorised as one vmapped loop); reports XLA's temporary memory for the
gradient of a 1,000-step rollout with and without per-block checkpointing; runs the 2D dam
break at dx = a/50 to T = 3 (wall time of `simulate`, median of three fresh processes per
setting, and a re-run with JAX's persistent compilation cache filled; particle-steps/s, steps
per simulated second) and times the 3D dam break at dx = a/45 (about 280,000 particles with
the walls, cubic spline) in a fresh process for its peak memory. ``--only startup`` times what a
fresh script pays before its first frame (``import jaxsph`` and a first `simulate`).

Writes experiments/results/benchmark.json (atomically) and prints a table.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import platform
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np

import jaxsph as js
from jaxsph.io import atomic_path
from jaxsph.neighbors import to_box
from _common import RESULTS
from benchmark_report import memory_words as _memory, speed_chart, summary, table

SEED_MODEL = js.Model(kernel="cubic_spline", density="summation", eos="linear", viscosity="morris")


def write_json_atomic(path, data):
    """Write ``data`` as JSON to ``path`` through a temporary file and a rename."""
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        json.dump(data, f, indent=2)


def _neighbor_update_time(scene, n_steps):
    """Seconds per step spent in the neighbour list along a real trajectory.

    The positions of ``n_steps`` consecutive steps come from `rollout`; the neighbour list is
    then updated along them alone (the skin check every step, a cell-list rebuild whenever a
    particle has moved half the skin), as the time loop does.
    """
    traj = js.rollout(scene, n_steps=n_steps, save_every=1)
    sim = js.make_simulation(scene)  # the configuration simulate uses
    space = sim.space
    nbrs = sim.allocate(jnp.asarray(scene.state.x))

    @js.compiler.jit
    def updates(nb, xs):
        def body(n, x):
            n = n.update(to_box(space, x))
            return n, n.idx[0, 0]

        return jax.lax.scan(body, nb, xs)

    jax.block_until_ready(updates(nbrs, traj.x))
    t0 = time.perf_counter()
    jax.block_until_ready(updates(nbrs, traj.x))
    return (time.perf_counter() - t0) / n_steps


def _seed_taylor_green(nx, dtype, dim=2):
    """Taylor–Green with the seed physics (cubic spline h = 2·dx) at the fixed step of its
    acoustic limit C h/(c0 + U), c0 = 10 U; returns the scene and dt."""
    scene = js.scenes.taylor_green(nx=nx, reynolds=100.0, model=SEED_MODEL.replace(dim=dim), h_over_dx=2.0,
                                   dtype=dtype, dim=dim)
    dt = float(scene.params.cfl) * float(scene.params.h) / (scene.meta["c0"] + scene.meta["u0"])
    return scene.replace(params=scene.params.replace(dt=dt)), dt


def _warm_runs(scene, dt, short_steps, long_steps, repeats):
    """A cold run of ``short_steps``, then ``repeats`` warm runs of ``short_steps`` and of
    ``long_steps`` steps taken in turn: (the cold run's compile time, the wall times of the
    short runs, those of the long runs, the steps a short run took, the last long run's
    `Result`). Every other `Result` is dropped as soon as its time is read, so that the
    process's peak memory is that of one run's frames, not of all of them."""
    compile_time = js.simulate(scene, t_end=dt * short_steps, n_frames=2).compile_time
    short, long, last = [], [], None
    for _ in range(repeats):
        run = js.simulate(scene, t_end=dt * short_steps, n_frames=2)
        short.append(run.wall_time)
        taken = run.steps
        run = last = None  # the previous results go before the next run allocates its own
        last = js.simulate(scene, t_end=dt * long_steps, n_frames=2)
        long.append(last.wall_time)
    return compile_time, short, long, taken, last


def bench_tgv(nx, dtype, n_steps, repeats=3):
    """2D Taylor–Green with the seed physics at nx² particles: particle-steps/s of warm runs of
    ``n_steps`` steps (the median of ``repeats``), the fixed cost of a call (twice the median
    run of ``n_steps``/2 steps less that of ``n_steps``, runs of both lengths taken in turn),
    the rate of the steps alone (the steps the long run takes beyond the short one, over the
    difference of their median times: the call's fixed cost cancels, as in the numba step's
    own rate), the neighbour-list regrowths of a run, the compile time of the first run and
    the neighbour list's share of the step."""
    scene, dt = _seed_taylor_green(nx, dtype)
    compile_time, short, long, short_taken, run = _warm_runs(scene, dt, n_steps // 2, n_steps, repeats)
    t_long = float(np.median(long))
    n = scene.state.n
    rate = run.steps * n / t_long
    steps_alone = (run.steps - short_taken) * n / (t_long - float(np.median(short)))
    share = _neighbor_update_time(scene, n_steps) / (t_long / run.steps)
    return dict(
        scene="taylor_green_2d", nx=nx, dtype=np.dtype(dtype).name, particles=n, steps=run.steps,
        particle_steps_per_s=rate, ns_per_particle_step=1e9 / rate, step_particle_steps_per_s=steps_alone,
        call_overhead_s=max(0.0, 2 * float(np.median(short)) - t_long), compile_time_s=compile_time,
        neighbor_share=share, neighbor_regrowths=run.neighbor_regrowths,
    )


def bench_tgv_3d(nx, n_steps=5, repeats=3):
    """3D Taylor–Green (the seed physics, cubic spline h = 2·dx, about 120 neighbour slots) at
    nx³ particles: particle-steps/s of the steps alone (the difference of the medians of
    ``repeats`` warm runs of ``n_steps`` and of 2·``n_steps`` steps, taken in turn, so that
    the host-side allocation of the neighbour list cancels) and the peak memory of the
    process (run it in a fresh process)."""
    scene, dt = _seed_taylor_green(nx, np.float32, dim=3)
    compile_time, short, long, short_taken, run = _warm_runs(scene, dt, n_steps, 2 * n_steps, repeats)
    n = scene.state.n
    steps = run.steps - short_taken
    return dict(scene="taylor_green_3d", nx=nx, particles=n, steps=steps,
                particle_steps_per_s=steps * n / (float(np.median(long)) - float(np.median(short))),
                compile_time_s=compile_time, peak_rss_bytes=_peak_rss(),
                neighbor_regrowths=run.neighbor_regrowths, skin=js.neighbors.SKIN[3])


NUMBA_SCRIPT = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "bench", "limit_numba.py")


def numba_reference(python, script, nx, target_s=3.0):
    """particle-steps/s of the hand-written numba step of the same physics (``script`` run by
    the interpreter ``python``, which has numba), float32, median of three repeats."""
    import subprocess

    proc = subprocess.run([python, script, "--nx", str(nx), "--dtype", "float32", "--repeats", "3",
                           "--target-s", str(target_s)], capture_output=True, text=True, check=True)
    fields = dict(f.split("=", 1) for f in proc.stdout.split() if "=" in f)
    return float(fields["particle_steps_per_s"])


def bench_sweep(members, n_steps=400, nx=50, repeats=3, vectorize=None):
    """`js.sweep` over ν for ``members`` members against solo `simulate` runs of the same
    members: member-particle-steps/s of each (warm, median of ``repeats`` alternating runs,
    so that both see the same machine load), the sweep's compile time and compilations."""
    scene, dt = _seed_taylor_green(nx, np.float32)
    nus = np.geomspace(1e-3, 1e-2, members)
    t_end = dt * n_steps
    cold = js.sweep(scene, t_end=t_end, n_frames=2, nu=nus, vectorize=vectorize)
    js.simulate(scene, t_end=t_end, n_frames=2)
    n = scene.state.n
    sweep_rates, solo_rates = [], []
    for _ in range(repeats):
        warm = js.sweep(scene, t_end=t_end, n_frames=2, nu=nus, vectorize=vectorize)
        sweep_rates.append(float(np.sum(warm.steps)) * n / warm.wall_time)
        start, steps = time.perf_counter(), 0
        for nu in nus:
            steps += js.simulate(scene.replace(params=scene.params.replace(nu=float(nu))), t_end=t_end,
                                 n_frames=2).steps
        solo_rates.append(steps * n / (time.perf_counter() - start))
    return dict(scene="taylor_green_2d_sweep", nx=nx, members=members, particles=n, steps=n_steps,
                vectorize=vectorize or "default", member_particle_steps_per_s=float(np.median(sweep_rates)),
                solo_particle_steps_per_s=float(np.median(solo_rates)), compile_time_s=cold.compile_time,
                compilations_first_call=cold.compile_count)


def _reverse_pass_bytes(loss, x0) -> dict:
    """XLA's temporary-buffer size of ``jax.grad(loss)`` at ``x0`` (``loss(x, checkpoint)``), with
    and without per-block checkpointing, from the compiled program's memory analysis."""
    out = {}
    for checkpoint in (True, False):
        compiled = js.compiler.jit(jax.grad(functools.partial(loss, checkpoint=checkpoint))).lower(x0).compile()
        out["checkpoint" if checkpoint else "no_checkpoint"] = int(compiled.memory_analysis().temp_size_in_bytes)
    return out


def checkpoint_memory(n_steps=1000, save_every=50, nx=16):
    """XLA's temporary-buffer size for jax.grad of an n-step rollout, with and without
    per-block jax.checkpoint (from the compiled program's memory analysis)."""
    scene = js.scenes.taylor_green(nx=nx, reynolds=100.0, h_over_dx=3.0, dtype=np.float32)
    scene = scene.replace(params=scene.params.replace(dt=2e-4))
    def loss(nu, checkpoint):
        traj = js.rollout(scene, scene.params.replace(nu=nu), n_steps=n_steps, save_every=save_every,
                          checkpoint=checkpoint)
        return jnp.sum(traj.v[-1] ** 2)

    out = _reverse_pass_bytes(loss, jnp.float32(0.01))
    return dict(scene="taylor_green_2d", nx=nx, particles=scene.state.n, steps=n_steps, save_every=save_every,
                temp_bytes=out)


def dfsph_gradient_memory(n_steps=1000, save_every=50, n_per_a=8, iterations=10):
    """XLA's temporary-buffer size for jax.grad (w.r.t. α) of an n-step DFSPH rollout of the dam
    break with ``iterations`` per solve (`Model.solver_iterations`; 0: the while-loop solves,
    differentiated implicitly), with and without per-block jax.checkpoint (from the compiled
    program's memory analysis)."""
    scene = js.scenes.dam_break(dx=1.0 / n_per_a, scheme="dfsph", dtype=np.float32)
    scene = scene.replace(model=scene.model.replace(solver_iterations=iterations),
                          params=scene.params.replace(dt=1e-3))
    def loss(alpha, checkpoint):
        traj = js.rollout(scene, scene.params.replace(alpha=alpha), n_steps=n_steps, save_every=save_every,
                          checkpoint=checkpoint)
        return jnp.sum(traj.x[-1] ** 2)

    out = _reverse_pass_bytes(loss, jnp.float32(scene.params.alpha))
    return dict(scene="dam_break_2d_dfsph", dx_over_a=1.0 / n_per_a, particles=scene.state.n, steps=n_steps,
                save_every=save_every, solver_iterations=iterations, temp_bytes=out)


def bench_dam_break_3d_dfsph(n_per_a=30, t_end_s=0.1):
    """The 3D dam break with DFSPH (`dam_break(dim=3, scheme="dfsph")`: cubic spline at h = 2·dx)
    to ``t_end_s``: particle-steps/s after compiling, the solver counts and the process's peak
    memory (run it in a fresh process)."""
    scene = js.scenes.dam_break(dx=1.0 / n_per_a, dim=3, dtype=np.float32, scheme="dfsph")
    res = js.simulate(scene, t_end=t_end_s, n_frames=2)
    n = scene.state.n
    return dict(
        scene="dam_break_3d_dfsph", dx_over_a=1.0 / n_per_a, particles=n, fluid=int(np.sum(res.kind == js.FLUID)),
        t_end_s=t_end_s, steps=res.steps, wall_time_s=res.wall_time, compile_time_s=res.compile_time,
        particle_steps_per_s=res.steps * n / (res.wall_time - res.compile_time), solver=res.solver,
        status=res.status.message, peak_rss_bytes=_peak_rss(),
    )


def _peak_rss() -> int:
    """This process's peak resident memory (bytes): VmHWM, the high-water mark of its own
    address space. (getrusage's ru_maxrss would also count what a parent held when it
    started this process: Linux keeps the larger of the two across fork and exec.)"""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def bench_dam_break_2d(n_per_a=50, T_end=3.0, cfl=None, skin=None, t_end_s=None, scheme="wcsph"):
    """The 2D dam break at dx = a/n to T = T_end (float32, the scene's model for ``scheme``; or
    to ``t_end_s`` seconds): wall time with and without compilation, particle-steps/s, steps
    per simulated second, peak memory, the fluid's mean |ρ/ρ0 − 1| and mean compression
    max(ρ/ρ0 − 1, 0) at the end, and a DFSPH run's solver counts.

    ``cfl`` and ``skin`` replace `Params.cfl` and the neighbour skin (None: the defaults)."""

    scene = js.scenes.dam_break(dx=1.0 / n_per_a, dtype=np.float32, scheme=scheme)
    if cfl is not None:
        scene = scene.replace(params=scene.params.replace(cfl=cfl))
    neighbors = js.NeighborConfig(skin=skin).for_dim(2)
    if t_end_s is not None:
        T_end = t_end_s / scene.meta["time_scale"]
    t_end = T_end * scene.meta["time_scale"]
    res = js.simulate(scene, t_end=t_end, n_frames=31, neighbors=neighbors)
    n = scene.state.n
    ratio = res.frames.rho[-1][res.frames.kind[-1] == js.FLUID] / float(scene.params.rho0) - 1.0
    return dict(
        scene="dam_break_2d", scheme=scheme, solver=res.solver, mean_density_error=float(np.mean(np.abs(ratio))),
        mean_compression=float(np.mean(np.maximum(ratio, 0.0))), cfl=float(scene.params.cfl), skin=neighbors.skin,
        dx_over_a=1.0 / n_per_a, particles=n, fluid=int(np.sum(res.kind == js.FLUID)),
        T_end=T_end, t_end_s=t_end, steps=res.steps, wall_time_s=res.wall_time, compile_time_s=res.compile_time,
        run_time_s=res.wall_time - res.compile_time, steps_per_simulated_s=res.steps / t_end,
        particle_steps_per_s=res.steps * n / (res.wall_time - res.compile_time), status=res.status.message,
        peak_rss_bytes=_peak_rss(), dt_min=res.dt_min, dt_max=res.dt_max,
        stiffness=float(scene.params.rho0) * scene.meta["c0"] ** 2 / 7.0,
        front=float(np.asarray(js.probes.front_position(res.frames.x[-1], res.kind))),
        inside=bool(np.all((res.frames.x[:, res.kind == js.FLUID] >= np.asarray(scene.domain.lower))
                           & (res.frames.x[:, res.kind == js.FLUID] <= np.asarray(scene.domain.upper)))),
    )


def bench_dam_break_3d(n_per_a=40, n_steps=40):
    """The 3D dam break (tank 4a × a/2 × 4a, walls included) with the cubic spline, h = 2·dx
    (about 90 neighbour slots; Wendland C2 with h = 3·dx needs about 390 and more than 19 GB
    at this size): particle-steps/s of ``n_steps`` warm steps and the peak memory of the
    process (run it in a fresh process)."""
    model = js.Model(dim=3, kernel="cubic_spline", density="continuity", eos="tait", viscosity="monaghan",
                     walls="no_slip", gravity=True, density_diffusion=True)
    scene = js.scenes.dam_break(dx=1.0 / n_per_a, dim=3, dtype=np.float32, model=model, h_over_dx=2.0)
    dt = float(scene.params.cfl) * float(scene.params.h) / scene.meta["c0"]
    scene = scene.replace(params=scene.params.replace(dt=dt))
    js.simulate(scene, t_end=dt * 2, n_frames=2)
    res = js.simulate(scene, t_end=dt * n_steps, n_frames=2)
    n = scene.state.n
    return dict(
        scene="dam_break_3d", dx_over_a=1.0 / n_per_a, particles=n, fluid=int(np.sum(res.kind == js.FLUID)),
        steps=res.steps, particle_steps_per_s=res.steps * n / res.wall_time, steps_per_simulated_s=1.0 / dt,
        peak_rss_bytes=_peak_rss(),
    )


STARTUP = """
import json, sys, time
t0 = time.perf_counter()
import jaxsph as js
t_import = time.perf_counter() - t0
t0 = time.perf_counter()
res = js.simulate(js.scenes.taylor_green(nx=50), t_end=0.01, n_frames=2)
t_first = time.perf_counter() - t0
t0 = time.perf_counter()
import jax_md
t_jax_md = time.perf_counter() - t0
print(json.dumps(dict(import_s=t_import, first_simulate_s=t_first, compile_s=res.compile_time,
                      compilations=res.compile_count, import_jax_md_after_s=t_jax_md)))
"""


def _program_bytes(compiled) -> dict:
    """XLA's buffer sizes of a compiled program, per device: its arguments (the carry), its
    outputs and its temporaries."""
    stats = compiled.memory_analysis()
    return dict(argument_bytes=int(stats.argument_size_in_bytes), output_bytes=int(stats.output_size_in_bytes),
                temp_bytes=int(stats.temp_size_in_bytes),
                total_bytes=int(stats.argument_size_in_bytes + stats.output_size_in_bytes + stats.temp_size_in_bytes))


def bench_split(nx, n_steps, dim=2, seed=False, repeats=3):
    """One run on every device of this process (`simulate(..., mesh=...)`, `jaxsph.run.slabs`)
    against one device, in the same process: warm chunks of ``n_steps`` fixed steps of the
    Taylor–Green at ``nx`` per axis (float32; the scene's model, or the seed physics with
    ``seed``), alternated ``repeats`` times (the best of each), and each program's buffers
    per device (XLA's memory analysis). Run it in a process with several CPU devices
    (``--xla_force_host_platform_device_count``)."""
    from jaxsph.run import slabs
    from jaxsph.run.program import make_simulation

    devices = len(jax.devices())
    scene = _seed_taylor_green(nx, np.float32, dim)[0] if seed else js.scenes.taylor_green(nx=nx, dim=dim)
    sim = make_simulation(scene)
    state, params = sim.prepare(scene.state, scene.params)
    split = slabs.SplitRun(scene, sim, devices)
    host = split.init(state, params)
    dt = np.asarray(0.5 * float(host.dt_stable), sim.dtype)
    params = params.replace(dt=dt)  # fixed steps: the chunk takes n_steps of dt
    n, t_far = np.int32(n_steps), np.asarray(1e9, sim.dtype)
    runs = {}
    if not seed or nx <= 60:  # the one-device run of a large 3D scene does not fit beside the split one
        carry = sim.init(state, params)
        runs["one"] = (sim.chunk, carry)
    bounds = split._size(np.asarray(host.state.x))
    carry = slabs.distribute(split.layout, split.mesh, bounds, host.state, host.scheme, host, params)
    runs["split"] = (split.program(carry), carry)
    times = {key: [] for key in runs}
    memory = {}
    for key, (program, carry) in runs.items():
        memory[key] = _program_bytes(program.lower(carry, params, dt, n, t_far).compile())
        jax.block_until_ready(program(carry, params, dt, n, t_far))  # compile and warm up
    for _ in range(repeats):
        for key, (program, carry) in runs.items():
            start = time.perf_counter()
            out = jax.block_until_ready(program(carry, params, dt, n, t_far))
            times[key].append(time.perf_counter() - start)
            assert int(out.status) == 0, int(out.status)
    lay = split.layout
    row = dict(scene=f"taylor_green_{dim}d" + ("_seed" if seed else ""), nx=nx, particles=int(state.n),
               devices=devices, steps=n_steps, repeats=repeats, owned_rows=lay.owned, halo_rows=lay.halo,
               halo_width_h=lay.width / sim.h, rows_per_device=lay.rows)
    for key in runs:
        best = min(times[key])
        row[key] = dict(step_s=best / n_steps, particle_steps_per_s=state.n * n_steps / best,
                        runs_s=times[key], **memory[key])
    if "one" in runs:
        row["rate_ratio"] = row["split"]["particle_steps_per_s"] / row["one"]["particle_steps_per_s"]
        row["memory_ratio"] = row["split"]["total_bytes"] / row["one"]["total_bytes"]
    return row


def bench_startup(repeats=3):
    """What a fresh script pays before its first frame, median of ``repeats`` fresh processes:
    ``import jaxsph``, the first `simulate` of the default 2D Taylor–Green (nx = 50, to
    t = 0.01) with its compile time and number of compilations, and a full ``import jax_md``
    afterwards (the jax-md modules jaxsph does not load)."""
    import subprocess
    import sys

    runs = [json.loads(subprocess.run([sys.executable, "-c", STARTUP], capture_output=True, text=True,
                                      check=True).stdout.strip().splitlines()[-1]) for _ in range(repeats)]
    row = {key: float(np.median([r[key] for r in runs])) for key in runs[0]}
    row["compilations"] = int(row["compilations"])
    row["import_s_runs"] = [r["import_s"] for r in runs]
    row["compile_s_runs"] = [r["compile_s"] for r in runs]
    return dict(scene="taylor_green_2d", nx=50, repeats=repeats, **row)


def fresh(*flag, env=None):
    """One run of this script with ``flag`` in a fresh process (``env`` added to the
    environment): what a user's script sees, every first-call cost included; its last
    line of output as JSON."""
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, __file__, *flag], capture_output=True, text=True, check=True,
                          env=None if env is None else {**os.environ, **env})
    return json.loads(proc.stdout.strip().splitlines()[-1])


SPLASH_SCRIPT = os.path.join(os.path.dirname(__file__), "splishsplash_dam_break.py")


def _median_run(runs):
    """The median of jaxsph runs by wall time, with every run's time and the simulated seconds per
    wall second (with and without compiling)."""
    row = sorted(runs, key=lambda r: r["wall_time_s"])[len(runs) // 2]
    row.update(wall_time_s_runs=sorted(r["wall_time_s"] for r in runs),
               simulated_s_per_wall_s=row["t_end_s"] / row["wall_time_s"],
               simulated_s_per_wall_s_after_compile=row["t_end_s"] / row["run_time_s"])
    return row


def splishsplash_run(python, n_per_a, t_end_s, stiffness, dt, dt_max=5e-4, threads=2, method="wcsph"):
    """One run of SPlisHSPlasH's WCSPH or DFSPH on the same dam break (``splishsplash_dam_break.py``
    in the interpreter ``python``, which has pysplishsplash) on ``threads`` OpenMP threads, with
    the wheel's own GL libraries preloaded (the system's libGLX crashes its import)."""
    import glob
    import subprocess

    platlib = subprocess.run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['platlib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    libs = os.path.join(platlib, "pysplishsplash.libs")
    preload = sorted(glob.glob(os.path.join(libs, "libGLdispatch-*.so*")) + glob.glob(os.path.join(libs, "libGLX-*.so*")))
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "LD_PRELOAD": " ".join(preload)}
    proc = subprocess.run([python, SPLASH_SCRIPT, "--method", method, "--n", str(n_per_a), "--t-end", str(t_end_s),
                           "--stiffness", str(stiffness), "--dt", str(dt), "--dt-max", str(dt_max)],
                          capture_output=True, text=True, check=True, env=env)
    return json.loads(proc.stdout.strip().splitlines()[-1])


NUMBA_DAM_BREAK = os.path.join(os.path.dirname(__file__), "numba_dam_break.py")


def numba_dam_break_run(python, n_per_a, t_end_s, threads=2):
    """One run of the hand-written numba step of the same scheme (``numba_dam_break.py`` in the
    interpreter ``python``, which has numba) on jaxsph's ``dam_break(dx=1/n_per_a)`` to
    ``t_end_s`` seconds: the scene's state and parameters are written here, the steps run
    there (numba's compilation excluded from its wall time)."""
    import subprocess
    import tempfile

    scene = js.scenes.dam_break(dx=1.0 / n_per_a, dtype=np.float32)
    p = scene.params
    arrays = dict(x=scene.state.x, v=scene.state.v, rho=scene.state.rho, m=scene.state.m, kind=scene.state.kind,
                  domain_lower=scene.domain.lower, domain_upper=scene.domain.upper)
    values = {k: float(np.asarray(getattr(p, k))) for k in ("h", "rho0", "stiffness", "exponent", "alpha", "beta",
                                                           "eps", "delta", "cfl", "cfl_force", "rho_min_ratio")}
    values.update(gravity_y=float(np.asarray(p.gravity)[-1]), a=float(scene.meta["a"]))
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "state.npz")
        np.savez(path, **{k: np.asarray(v) for k, v in arrays.items()}, **values)
        proc = subprocess.run([python, NUMBA_DAM_BREAK, "--state", path, "--t-end", str(t_end_s),
                               "--threads", str(threads)], capture_output=True, text=True, check=True)
    row = json.loads(proc.stdout.strip().splitlines()[-1])
    row.update(simulated_s_per_wall_s=t_end_s / row["wall_time_s"], t_end_s=t_end_s, dx_over_a=1.0 / n_per_a)
    return row


def numba_dam_break_median(python, n_per_a, t_end_s, repeats=3):
    """The median of ``repeats`` runs of `numba_dam_break_run` (by wall time), with every run's time."""
    runs = [numba_dam_break_run(python, n_per_a, t_end_s) for _ in range(repeats)]
    row = sorted(runs, key=lambda r: r["wall_time_s"])[1 if repeats >= 3 else 0]
    row["wall_time_s_runs"] = sorted(r["wall_time_s"] for r in runs)
    return row


PARTS = ("taylor_green", "taylor_green_3d", "sweep", "memory", "dam_break", "startup", "splishsplash", "dfsph",
         "split")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes only")
    parser.add_argument("--only", nargs="*", choices=PARTS, help="run these parts; keep the others' stored results")
    parser.add_argument("--out", default=os.path.join(RESULTS, "benchmark.json"))
    parser.add_argument("--table", action="store_true",
                        help="print the full speed tables (docs/benchmarks.md) from the stored results")
    parser.add_argument("--summary", action="store_true",
                        help="print the README's speed table from the stored results and draw speed.png beside them")
    parser.add_argument("--numba-python", metavar="PYTHON",
                        help="an interpreter with numba: run the hand-written numba step beside each float32 "
                             "Taylor–Green size (--numba-script) and record the ratio")
    parser.add_argument("--numba-script", default=NUMBA_SCRIPT, help="the numba step (limit_numba.py)")
    parser.add_argument("--dam-break-3d", type=int, metavar="N", help=argparse.SUPPRESS)
    parser.add_argument("--taylor-green-3d", type=int, metavar="N", help=argparse.SUPPRESS)
    parser.add_argument("--dam-break-2d", nargs=3, metavar=("N", "CFL", "SKIN"), help=argparse.SUPPRESS)
    parser.add_argument("--t-end-s", type=float, help=argparse.SUPPRESS)
    parser.add_argument("--scheme", default="wcsph", help=argparse.SUPPRESS)
    parser.add_argument("--dam-break-3d-dfsph", type=int, metavar="N", help=argparse.SUPPRESS)
    parser.add_argument("--split", nargs=3, metavar=("NX", "STEPS", "DIM"), help=argparse.SUPPRESS)
    parser.add_argument("--splash-python", metavar="PYTHON",
                        help="an interpreter with pysplishsplash: `--only splishsplash` runs SPlisHSPlasH's WCSPH "
                             "and DFSPH on the dam break to t = 1 s beside jaxsph's WCSPH and DFSPH")
    args = parser.parse_args(argv)
    if args.table or args.summary:
        with open(args.out) as f:
            data = json.load(f)
        print(table(data) if args.table else summary(data))
        if args.summary:
            speed_chart(data, os.path.join(os.path.dirname(args.out), "speed.png"))
        return
    if args.dam_break_3d:
        print(json.dumps(bench_dam_break_3d(args.dam_break_3d)))
        return
    if args.split:
        nx, steps, dim = (int(a) for a in args.split)
        print(json.dumps(bench_split(nx, steps, dim=dim, seed=dim == 3)))
        return
    if args.dam_break_3d_dfsph:
        print(json.dumps(bench_dam_break_3d_dfsph(args.dam_break_3d_dfsph)))
        return
    if args.taylor_green_3d:
        nx = args.taylor_green_3d
        print(json.dumps(bench_tgv_3d(nx, n_steps=max(4, int(8e6 / nx**3)))))
        return
    if args.dam_break_2d:
        n, cfl, skin = args.dam_break_2d
        print(json.dumps(bench_dam_break_2d(int(n), cfl=None if cfl == "default" else float(cfl),
                                            skin=None if skin == "default" else float(skin), t_end_s=args.t_end_s,
                                            scheme=args.scheme)))
        return
    parts = args.only or PARTS
    data = {}
    if args.only and os.path.exists(args.out):
        with open(args.out) as f:
            data = json.load(f)
    data["info"] = dict(machine=platform.machine(), processor=platform.processor(), cpus=os.cpu_count(),
                        jax=jax.__version__, backend=jax.default_backend(), device=str(jax.devices()[0]))

    def machine_reference(row):
        """The numba step at nx = 200 right after ``row``'s run: the machine's speed in this run."""
        if args.numba_python:
            row["numba_nx200_particle_steps_per_s"] = numba_reference(args.numba_python, args.numba_script, 200)

    def store(key, value):
        data[key] = value
        write_json_atomic(args.out, data)

    if "taylor_green" in parts:
        sizes = [(50, 400), (100, 200)] if args.quick else [(50, 400), (100, 200), (200, 100), (400, 50), (800, 25)]
        rows = []
        for dtype in (np.float32, np.float64):
            for nx, steps in sizes:
                if dtype == np.float64 and nx > 400:
                    continue
                bracket = args.numba_python and dtype == np.float32 and nx >= 100
                # The numba step right before and right after jaxsph's run of the same size, and
                # their geometric mean as the reference: this machine drifts within minutes.
                before = numba_reference(args.numba_python, args.numba_script, nx) if bracket else None
                row = bench_tgv(nx, dtype, steps)
                print(f"TGV nx={nx:4d} {row['dtype']}: {row['particles']:7d} particles, "
                      f"{row['particle_steps_per_s'] / 1e6:6.2f} M particle-steps/s, "
                      f"{row['ns_per_particle_step']:7.1f} ns/particle-step, steps alone "
                      f"{row['step_particle_steps_per_s'] / 1e6:.2f} M/s, compile {row['compile_time_s']:.1f} s, "
                      f"neighbour list {100 * row['neighbor_share']:.0f} % of the step", flush=True)
                if bracket:
                    after = numba_reference(args.numba_python, args.numba_script, nx)
                    row["numba_particle_steps_per_s_before_after"] = [before, after]
                    row["numba_particle_steps_per_s"] = math.sqrt(before * after)
                    row["ratio_to_numba"] = row["particle_steps_per_s"] / row["numba_particle_steps_per_s"]
                    row["step_ratio_to_numba"] = row["step_particle_steps_per_s"] / row["numba_particle_steps_per_s"]
                    print(f"  numba step nx={nx}: {row['numba_particle_steps_per_s'] / 1e6:.2f} M particle-steps/s "
                          f"({before / 1e6:.2f} before, {after / 1e6:.2f} after), "
                          f"jaxsph / numba = {row['ratio_to_numba']:.2f} (warm runs), "
                          f"{row['step_ratio_to_numba']:.2f} (steps alone)", flush=True)
                rows.append(row)
        store("taylor_green", rows)
    if "taylor_green_3d" in parts:
        rows = []
        for nx in ([20] if args.quick else [20, 40, 60, 100]):
            row = fresh("--taylor-green-3d", str(nx))
            machine_reference(row)
            rows.append(row)
            store("taylor_green_3d", rows)  # a run cut short keeps the sizes it finished
            print(f"TGV 3D nx={nx}: {row['particles']} particles, {row['particle_steps_per_s'] / 1e6:.2f} M "
                  f"particle-steps/s, peak memory {_memory(row)}", flush=True)
    if "sweep" in parts:
        sweeps = []
        cases = [(1, None), (4, None)] if args.quick else [(1, None), (4, None), (16, None), (64, None), (16, 16)]
        for members, vectorize in cases:
            row = bench_sweep(members, vectorize=vectorize, repeats=3 if members <= 16 else 1)
            sweeps.append(row)
            print(f"sweep B={members:3d} vectorize={row['vectorize']}: {row['member_particle_steps_per_s'] / 1e6:6.2f} "
                  f"M member-particle-steps/s (solo runs of the same members {row['solo_particle_steps_per_s'] / 1e6:.2f} M), "
                  f"compile {row['compile_time_s']:.1f} s ({row['compilations_first_call']} compilations)", flush=True)
        store("sweep", sweeps)
    if "startup" in parts:
        row = bench_startup()
        print(f"startup: import jaxsph {row['import_s']:.2f} s, first simulate {row['first_simulate_s']:.2f} s "
              f"(compiling {row['compile_s']:.2f} s, {row['compilations']} compilations), "
              f"a full import jax_md afterwards {row['import_jax_md_after_s']:.2f} s", flush=True)
        store("startup", row)
    if "memory" in parts:
        memory = checkpoint_memory()
        print(f"grad of a {memory['steps']}-step rollout ({memory['particles']} particles): temporary memory "
              f"{memory['temp_bytes']['checkpoint'] / 2**20:.1f} MiB with per-block checkpointing, "
              f"{memory['temp_bytes']['no_checkpoint'] / 2**20:.1f} MiB without", flush=True)
        store("rollout_gradient_memory", memory)
        # DFSPH's reverse pass: the while-loop solves differentiated implicitly, and a fixed count unrolled.
        dfsph = dict(implicit=dfsph_gradient_memory(iterations=0), unrolled=dfsph_gradient_memory(iterations=10))
        for name, r in dfsph.items():
            print(f"grad of a {r['steps']:,}-step DFSPH rollout, {name}: temporary memory "
                  f"{r['temp_bytes']['checkpoint'] / 2**20:.1f} MiB with per-block checkpointing, "
                  f"{r['temp_bytes']['no_checkpoint'] / 2**20:.1f} MiB without", flush=True)
        store("dfsph_gradient_memory", dfsph)
    if "dam_break" in parts:
        # The defaults, and twice the acoustic Courant number (stable through
        # the far-wall impact, same front at a/25 and a/50: see README). Each setting runs three
        # times, each in a fresh process: this 2-core machine's speed drifts by ±20 % or more.
        runs = []
        for cfl, skin in (("default", "default"), ("0.25", "default")):
            repeats = [fresh("--dam-break-2d", "25" if args.quick else "50", cfl, skin) for _ in range(3)]
            walls = sorted(r["wall_time_s"] for r in repeats)
            dam2 = sorted(repeats, key=lambda r: r["wall_time_s"])[1]  # the median run
            dam2.update(wall_time_s_runs=walls)
            if cfl == "default" and args.numba_python:
                # The hand-written numba step of the same scheme on the same scene, right after.
                dam2["numba_same_scheme"] = numba_dam_break_median(args.numba_python, 25 if args.quick else 50,
                                                                   dam2["t_end_s"])
                ref = dam2["numba_same_scheme"]
                print(f"  numba step of the same scheme: {ref['wall_time_s']:.1f} s for {ref['steps']} steps "
                      f"(runs {', '.join(f'{w:.1f}' for w in ref['wall_time_s_runs'])} s, compilation excluded), "
                      f"front {ref['front']:.2f} a", flush=True)
            machine_reference(dam2)
            runs.append(dam2)
            print(f"dam break 2D dx=a/{round(1 / dam2['dx_over_a'])} (cfl {dam2['cfl']}, skin {dam2['skin']}): "
                  f"{dam2['particles']} particles to T = {dam2['T_end']}: median {dam2['wall_time_s']:.1f} s "
                  f"(runs {', '.join(f'{w:.1f}' for w in walls)} s; {dam2['compile_time_s']:.1f} s compiling), "
                  f"{dam2['particle_steps_per_s'] / 1e6:.2f} M particle-steps/s, "
                  f"{dam2['steps_per_simulated_s']:.0f} steps per simulated second", flush=True)
            if cfl != "default":
                # A re-run of the same script with JAX's persistent compilation cache (README):
                # the first process fills a fresh cache, the second one reads it.
                import tempfile

                with tempfile.TemporaryDirectory() as cache:
                    env = {"JAX_COMPILATION_CACHE_DIR": cache, "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
                           "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}
                    fresh("--dam-break-2d", "25" if args.quick else "50", cfl, skin, env=env)
                    cached = fresh("--dam-break-2d", "25" if args.quick else "50", cfl, skin, env=env)
                dam2.update(wall_time_s_with_compile_cache=cached["wall_time_s"],
                            compile_time_s_with_compile_cache=cached["compile_time_s"])
                print(f"  the same run with a filled persistent compilation cache: {cached['wall_time_s']:.1f} s "
                      f"({cached['compile_time_s']:.1f} s compiling)", flush=True)
        dam3 = fresh("--dam-break-3d", "20" if args.quick else "45")
        machine_reference(dam3)
        print(f"dam break 3D dx=a/{round(1 / dam3['dx_over_a'])}: {dam3['particles']} particles, "
              f"{dam3['particle_steps_per_s'] / 1e6:.2f} M particle-steps/s, peak memory "
              f"{dam3['peak_rss_bytes'] / 2**30:.2f} GiB", flush=True)
        store("dam_break", [*runs, dam3])
    if "splishsplash" in parts:
        if not args.splash_python:
            parser.error("--only splishsplash needs --splash-python (an interpreter with pysplishsplash)")
        # The Koshizuka & Oka dam break at a/33 to t = 1 s, through the far-wall impact: jaxsph's
        # defaults in three fresh processes, then SPlisHSPlasH's WCSPH with jaxsph's Tait
        # stiffness (the same sound speed) three times at each time step.
        mine = _median_run([fresh("--dam-break-2d", "33", "default", "default", "--t-end-s", "1.0") for _ in range(3)])
        print(f"jaxsph dam break a/33 to t = 1 s: median {mine['wall_time_s']:.1f} s ({mine['compile_time_s']:.1f} s "
              f"compiling), {mine['steps']} steps, {mine['simulated_s_per_wall_s']:.3f} simulated s per wall s "
              f"({mine['simulated_s_per_wall_s_after_compile']:.3f} after compiling)", flush=True)
        theirs = []
        mean_dt = mine["t_end_s"] / mine["steps"]
        for dt in (mean_dt, 0.0):  # jaxsph's mean step; SPlisHSPlasH's own CFL rule
            runs = [splishsplash_run(args.splash_python, 33, 1.0, mine["stiffness"], dt) for _ in range(3)]
            row = sorted(runs, key=lambda r: r["steps_wall_s"])[1]
            row.update(steps_wall_s_runs=sorted(r["steps_wall_s"] for r in runs),
                       particle_steps_per_s=row["steps"] * (row["fluid"] + row["boundary"]) / row["steps_wall_s"])
            theirs.append(row)
            print(f"SPlisHSPlasH WCSPH ({'dt = %.3g s' % dt if dt else 'its CFL rule'}): {row['fluid']} + "
                  f"{row['boundary']} particles, {row['steps']} steps in {row['steps_wall_s']:.1f} s, "
                  f"{row['simulated_s_per_wall_s']:.3f} simulated s per wall s, every fluid particle in the tank: "
                  f"{row['inside']}", flush=True)
        row = dict(jaxsph=mine, splishsplash=theirs)
        if args.numba_python:
            row["numba_same_scheme"] = numba_dam_break_median(args.numba_python, 33, 1.0)
            ref = row["numba_same_scheme"]
            print(f"numba step of jaxsph's scheme: {ref['steps']} steps in {ref['wall_time_s']:.1f} s, "
                  f"{ref['simulated_s_per_wall_s']:.3f} simulated s per wall s", flush=True)
        # Both incompressible solvers at a/33 and a/100 (jaxsph's WCSPH beside them at a/100):
        # three runs of each at a/33, at a/100 one of jaxsph's WCSPH and three of each DFSPH.
        row["dfsph"] = []
        for n in (33, 100):
            entry = dict(n=n)
            runs = [fresh("--dam-break-2d", str(n), "default", "default", "--t-end-s", "1.0", "--scheme", "dfsph")
                    for _ in range(3)]
            entry["jaxsph"] = _median_run(runs)
            runs = [splishsplash_run(args.splash_python, n, 1.0, 0.0, 0.0, dt_max=0.005, method="dfsph")
                    for _ in range(3)]
            entry["splishsplash"] = sorted(runs, key=lambda r: r["steps_wall_s"])[1]
            entry["splishsplash"].update(steps_wall_s_runs=sorted(r["steps_wall_s"] for r in runs))
            if n != 33:
                entry["jaxsph_wcsph"] = _median_run([fresh("--dam-break-2d", str(n), "default", "default",
                                                           "--t-end-s", "1.0")])
            for name in ("jaxsph", "jaxsph_wcsph"):
                if name in entry:
                    r = entry[name]
                    print(f"jaxsph {r['scheme']} a/{n} to t = 1 s: {r['wall_time_s']:.1f} s ({r['compile_time_s']:.1f} s "
                          f"compiling), {r['steps']} steps, {r['simulated_s_per_wall_s']:.3f} simulated s per wall s "
                          f"({r['simulated_s_per_wall_s_after_compile']:.3f} after compiling), front {r['front']:.3f}",
                          flush=True)
            r = entry["splishsplash"]
            print(f"SPlisHSPlasH DFSPH a/{n}: {r['steps']} steps in {r['steps_wall_s']:.1f} s, "
                  f"{r['simulated_s_per_wall_s']:.3f} simulated s per wall s, front {r['front']:.3f}", flush=True)
            row["dfsph"].append(entry)
        machine_reference(row)
        store("splishsplash", row)
    if "dfsph" in parts:
        # The incompressible scheme's own targets: the 2D dam break at a/50 to T = 3 (three fresh
        # processes), the 3D dam break at a/30, and the memory of a 1,000-step reverse pass.
        row = dict(dam_break_2d=_median_run([fresh("--dam-break-2d", "25" if args.quick else "50", "default",
                                                    "default", "--scheme", "dfsph") for _ in range(3)]))
        r = row["dam_break_2d"]
        print(f"DFSPH dam break a/{round(1 / r['dx_over_a'])} to T = {r['T_end']:g}: {r['wall_time_s']:.1f} s (runs "
              f"{', '.join(f'{w:.1f}' for w in r['wall_time_s_runs'])}; {r['compile_time_s']:.1f} s compiling), "
              f"{r['steps']} steps", flush=True)
        row["dam_break_3d"] = fresh("--dam-break-3d-dfsph", "15" if args.quick else "30")
        r = row["dam_break_3d"]
        print(f"DFSPH dam break 3D a/{round(1 / r['dx_over_a'])}: {r['particles']} particles, "
              f"{r['particle_steps_per_s'] / 1e6:.3f} M particle-steps/s, peak memory {_memory(r)}", flush=True)
        store("dfsph", row)
    if "split" in parts:
        # One run on two devices against one (fresh processes with two CPU devices): the 2D
        # Taylor–Green at nx = 400, and a million-particle 3D one (the seed physics) on two.
        two = {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
        cases = [(100, 20, 2)] if args.quick else [(400, 20, 2), (100, 2, 3)]
        rows = []
        for nx, steps, dim in cases:
            r = fresh("--split", str(nx), str(steps), str(dim), env=two)
            one = r.get("one")
            print(f"split {dim}D nx={nx}: {r['particles']:,} particles on {r['devices']} devices, "
                  f"{r['split']['particle_steps_per_s'] / 1e6:.3f} M particle-steps/s"
                  + (f" against {one['particle_steps_per_s'] / 1e6:.3f} on one ({r['rate_ratio']:.2f}x), "
                     f"{r['memory_ratio']:.2f}x its buffers per device" if one else "")
                  + f", {r['split']['total_bytes'] / 2**20:.0f} MiB per device", flush=True)
            rows.append(r)
        store("split", rows)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
