"""One run split over devices (`jaxsph.run.slabs`): 1, 2 and 4 fake CPU devices give the run
of one device, through migrations, periodic wraps and slabs of barely two halo widths; a
failure is reported as on one device; bad meshes are refused.

The device count of a process is fixed when JAX starts, so the split runs go in one child
process with four CPU devices (`--xla_force_host_platform_device_count`), whose findings
the tests read."""

import json
import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

from jaxsph.cell_grid import CellGrid
from jaxsph.cell_list import build
from jaxsph.run import slabs

_CHILD = textwrap.dedent('''
    import json, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    from jax.sharding import Mesh
    import jaxsph as js
    from jaxsph.run import slabs

    assert len(jax.devices()) == 4
    made = []

    class Recording(slabs.SplitRun):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            made.append(self)

    slabs.SplitRun = Recording
    found = {}

    def compare(name, scene, t_end, n_frames, meshes):
        solo = js.simulate(scene, t_end, n_frames)
        runs = {}
        for mesh in meshes:
            made.clear()
            r = runs[mesh] = js.simulate(scene, t_end, n_frames, mesh=mesh)
            key = mesh if isinstance(mesh, int) else "Mesh"
            found[f"{name}/{key}"] = dict(
                x=float(np.max(np.abs(r.frames.x - solo.frames.x))),
                v=float(np.max(np.abs(r.frames.v - solo.frames.v))),
                rho=float(np.max(np.abs(r.frames.rho - solo.frames.rho))),
                kind=bool(np.array_equal(r.frames.kind, solo.frames.kind)), steps=r.steps, solo_steps=solo.steps,
                t=r.frames.t.tolist() == solo.frames.t.tolist(), migrations=made[0].migrations,
                rebuilds=made[0].rebuilds, devices=made[0].layout.devices, ok=r.status.ok,
                slab=float(1.0 / made[0].layout.devices), halo=made[0].layout.width)
        return runs

    tank = js.scenes.dam_break(dx=1 / 25, dtype=np.float64)
    tank_runs = compare("dam_break", tank, 0.12, 4, [1, 2, 4, Mesh(np.asarray(jax.devices()[:2]), ("space",))])

    # A checkpoint: the run on 2 devices stopped by an error after its frame at t = 0.08 (the
    # checkpoint is written before the user's observers see a frame) and run again.
    class Stop(Exception):
        pass

    def stop(t, state):
        if t > 0.07:
            raise Stop

    try:
        js.simulate(tank, 0.12, 4, mesh=2, checkpoint=sys.argv[1], observers=[stop])
    except Stop:
        pass
    resumed = js.simulate(tank, 0.12, 4, mesh=2, checkpoint=sys.argv[1])
    whole = tank_runs[2]
    found["checkpoint"] = dict(
        equal=all(np.array_equal(getattr(resumed.frames, k), getattr(whole.frames, k)) for k in ("t", "x", "v", "rho")),
        steps=[resumed.steps, whole.steps], frames=len(resumed.frames.t))
    # A sweep over α on a members × space mesh: two rows of two devices, three members (row 0
    # runs two of them), each member split over its row's two slabs, the rows at once.
    grid = Mesh(np.asarray(jax.devices()).reshape(2, 2), ("members", "space"))
    alphas = [0.05, 0.1, 0.2]
    swept = js.sweep(tank, 0.12, n_frames=4, alpha=alphas, mesh=grid)
    alone = [js.simulate(tank.replace(params=tank.params.replace(alpha=a)), 0.12, 4) for a in alphas]
    found["members_space"] = dict(
        x=max(float(np.max(np.abs(swept.frames.x[i] - r.frames.x))) for i, r in enumerate(alone)),
        v=max(float(np.max(np.abs(swept.frames.v[i] - r.frames.v))) for i, r in enumerate(alone)),
        rho=max(float(np.max(np.abs(swept.frames.rho[i] - r.frames.rho))) for i, r in enumerate(alone)),
        steps=swept.steps.tolist(), solo_steps=[r.steps for r in alone], ok=[s.ok for s in swept.status],
        valid=bool(swept.valid.all()), t=swept.frames.t.tolist() == alone[0].frames.t.tolist(),
        alpha=np.asarray(swept.params.alpha).tolist(), shape=list(swept.frames.x.shape))
    compare("tgv3d", js.scenes.taylor_green(nx=28, dim=3, h_over_dx=2.0, dtype=np.float64), 0.04, 3, [2])
    compare("tgv2d_thin", js.scenes.taylor_green(nx=80, h_over_dx=3.0, dtype=np.float64), 0.04, 3, [4])

    # DFSPH: the a/25 dam break with the fluid set moving at 1 m/s along the split axis (and
    # 5 cm/s of noise), to t = 0.05 on 2 and 4 devices, against one device and against one
    # device on the other neighbour build (the same run summed in another order).
    from jaxsph.neighbors import NeighborConfig
    incompressible = js.scenes.dam_break(dx=1 / 25, scheme="dfsph", dtype=np.float64)
    fluid = np.asarray(incompressible.state.kind) == 0
    noise = np.random.default_rng(1).normal(0.0, 0.05, incompressible.state.v.shape)
    incompressible = incompressible.replace(state=incompressible.state.replace(
        v=np.where(fluid[:, None], noise + [1.0, 0.0], 0.0)))
    solo = js.simulate(incompressible, 0.05, 3)
    other = js.simulate(incompressible, 0.05, 3, neighbors=NeighborConfig(build="jax_md"))
    gap = lambda a, b, k: float(np.max(np.abs(getattr(a.frames, k) - getattr(b.frames, k))))
    for mesh in (2, 4):
        made.clear()
        r = js.simulate(incompressible, 0.05, 3, mesh=mesh)
        found[f"dfsph/{mesh}"] = dict(
            x=gap(r, solo, "x"), v=gap(r, solo, "v"), p=gap(r, solo, "p"), build_x=gap(other, solo, "x"),
            build_v=gap(other, solo, "v"), steps=[r.steps, solo.steps], ok=r.status.ok,
            iterations=[r.solver["density_iterations_mean"], solo.solver["density_iterations_mean"]],
            divergence=[r.solver["divergence_iterations_mean"], solo.solver["divergence_iterations_mean"]],
            migrations=made[0].migrations, rebuilds=made[0].rebuilds)

    # A failure: the same step, time, particle and message as on one device.
    dense = js.scenes.dam_break(dx=1 / 25, dtype=np.float64)
    dense = dense.replace(params=dense.params.replace(rho_min_ratio=0.998))
    failures = []
    for mesh in (None, 4):
        try:
            js.simulate(dense, 0.2, 3, mesh=mesh)
            failures.append(None)
        except js.SimulationError as e:
            failures.append(dict(step=e.step, time=e.time, particle=e.particle, message=e.status.message,
                                 stable=e.stable_dt))
    found["failure"] = failures

    errors = {}
    for name, call in {
        "thin": lambda: js.simulate(js.scenes.taylor_green(nx=40, h_over_dx=3.0), 0.01, 2, mesh=4),
        "count": lambda: js.simulate(js.scenes.taylor_green(nx=16), 0.01, 2, mesh=5),
        "axis": lambda: js.simulate(js.scenes.taylor_green(nx=16), 0.01, 2,
                                    mesh=Mesh(np.asarray(jax.devices()), ("x",))),
        "axes": lambda: js.simulate(js.scenes.taylor_green(nx=16), 0.01, 2,
                                    mesh=Mesh(np.asarray(jax.devices()).reshape(2, 2), ("members", "space"))),
        "kind": lambda: js.simulate(js.scenes.taylor_green(nx=16), 0.01, 2, mesh="two"),
        "dfsph_grad": lambda: js.rollout(js.scenes.dam_break(dx=1 / 10, scheme="dfsph"), n_steps=2, mesh=2),
        "sweep_axes": lambda: js.sweep(tank, 0.12, n_frames=2, alpha=[0.05], mesh=Mesh(
            np.asarray(jax.devices()).reshape(2, 2), ("space", "members"))),
        "sweep_kind": lambda: js.sweep(tank, 0.12, n_frames=2, alpha=[0.05], mesh=2),
        "sweep_output": lambda: js.sweep(tank, 0.12, n_frames=2, alpha=[0.05], mesh=grid,
                                         output=sys.argv[1] + ".sweep.h5"),
        "other_count": lambda: js.simulate(tank, 0.12, 4, mesh=4, checkpoint=sys.argv[1]),
        "one_device": lambda: js.simulate(tank, 0.12, 4, checkpoint=sys.argv[1]),
    }.items():
        try:
            call()
            errors[name] = None
        except js.ConfigError as e:
            errors[name] = str(e)
    found["errors"] = errors
    print("FOUND" + json.dumps(found))
''')


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    checkpoint = str(tmp_path_factory.mktemp("split") / "run.h5")
    out = subprocess.run([sys.executable, "-c", _CHILD, checkpoint], capture_output=True, text=True, env=env,
                         timeout=1200)
    assert out.returncode == 0, out.stderr[-4000:]
    return json.loads(out.stdout.split("FOUND", 1)[1])


@pytest.mark.slow
@pytest.mark.parametrize("mesh", ["1", "2", "4", "Mesh"])
def test_a_dam_break_on_devices_is_the_run_of_one_device(split, mesh):
    """The a/25 dam break (float64, walls, δ-SPH, 517 adaptive steps) on 1, 2 and 4 slabs and
    on a two-device `Mesh`: the frames of one device within 1e-10, the same steps and
    kinds, particles moved between slabs at several rebuilds, nothing left overflowing."""
    run = split[f"dam_break/{mesh}"]
    assert run["ok"] and run["steps"] == run["solo_steps"] >= 500 and run["t"] and run["kind"]
    assert run["x"] < 1e-10 and run["v"] < 1e-10 and run["rho"] < 1e-8  # ρ ~ 1000 kg/m³
    if run["devices"] > 1:
        assert run["migrations"] >= 3 and run["rebuilds"] >= 3


@pytest.mark.slow
def test_a_sweep_on_a_members_by_space_mesh_gives_each_member_its_solo_run(split):
    """Three members over α on two rows of two devices (`sweep(..., mesh=Mesh(..., ("members",
    "space")))`): each member the run of one device alone, within 1e-10, with its own steps,
    in the members' order."""
    run = split["members_space"]
    assert run["ok"] == [True] * 3 and run["valid"] and run["t"] and run["alpha"] == [0.05, 0.1, 0.2]
    assert run["shape"][:2] == [3, 4] and run["steps"] == run["solo_steps"]
    assert run["x"] < 1e-10 and run["v"] < 1e-10 and run["rho"] < 1e-8


@pytest.mark.slow
@pytest.mark.parametrize("name", ["tgv3d/2", "tgv2d_thin/4"])
def test_taylor_green_wraps_and_thin_slabs_are_the_run_of_one_device(split, name):
    """A 3D Taylor–Green on 2 slabs of the periodic box (each slab's halos wrap), and a 2D one
    on 4 slabs of barely more than two halo widths (0.25 against 0.24): one device's frames
    within 1e-10, with particles moved across the periodic bound. (The 2D run is kept to
    t = 0.04: past t = 0.05 its stagnation points amplify a perturbation of 1e-15 of the
    initial positions beyond 1e-10 on one device alone.)"""
    run = split[name]
    assert run["ok"] and run["steps"] == run["solo_steps"] and run["t"]
    assert run["x"] < 1e-10 and run["v"] < 1e-10 and run["rho"] < 1e-10
    assert run["slab"] > 2 * run["halo"]
    assert run["migrations"] >= 3


@pytest.mark.slow
@pytest.mark.parametrize("mesh", ["2", "4"])
def test_dfsph_on_devices_is_the_run_of_one_device(split, mesh):
    """DFSPH's moving dam break on 2 and 4 slabs (42 steps, particles moved between slabs at
    many rebuilds; each solve's increments refilled on the halos, its error the mesh's):
    the steps and iterations of one device, and frames that differ from one device's by no
    more than ten times what one device's own frames differ by when its sums are taken in
    another order (the other neighbour build), and by under 1e-9 in v."""
    run = split[f"dfsph/{mesh}"]
    assert run["ok"] and run["steps"][0] == run["steps"][1] >= 40
    assert run["iterations"][0] == run["iterations"][1] and run["divergence"][0] == run["divergence"][1]
    assert run["migrations"] >= 3 and run["rebuilds"] >= 3
    assert 0 < run["build_v"] and run["v"] <= 10 * run["build_v"] and run["x"] <= 10 * max(run["build_x"], 1e-15)
    assert run["v"] < 1e-9


@pytest.mark.slow
def test_a_failure_on_devices_is_reported_as_on_one_device(split):
    """A density bound the dam break crosses within its first steps: on 4 devices the same step, time, first particle
    (a global index in the user's order), message and stable dt as on one."""
    solo, split_run = split["failure"]
    assert solo is not None and split_run is not None and solo["particle"] >= 0 and solo["step"] > 10
    assert split_run["step"] == solo["step"] and split_run["particle"] == solo["particle"]
    assert split_run["message"] == solo["message"]
    assert split_run["time"] == pytest.approx(solo["time"], rel=1e-12)
    assert split_run["stable"] == pytest.approx(solo["stable"], rel=1e-10)


@pytest.mark.slow
def test_bad_meshes_are_refused_naming_the_argument(split):
    errors = split["errors"]
    assert "thinner than two halo widths" in errors["thin"] and "use at most 2 devices" in errors["thin"]
    assert errors["count"].startswith("mesh: must be a device count in [1, 4], got 5")
    assert errors["axis"].startswith("mesh: must have a 'space' axis")
    assert errors["axes"].startswith("mesh: one run splits over one 'space' axis, got axes ('members', 'space')")
    assert errors["kind"].startswith("mesh: must be a jax.sharding.Mesh or a device count, got 'two'")
    assert "DFSPH's implicit derivative (Model.solver_iterations = 0) runs on one device" in errors["dfsph_grad"]
    assert errors["sweep_axes"].startswith("sweep: mesh must have the axes ('members', 'space')")
    assert errors["sweep_kind"].startswith("sweep: mesh must be a jax.sharding.Mesh with the axes")
    assert errors["sweep_output"] == "sweep: output is not available with a members × space mesh"
    assert "was written by a run on 2 devices, not 4; resume it on the same devices" in errors["other_count"]
    assert "was written by a run on 2 devices; resume it with mesh=2" in errors["one_device"]


@pytest.mark.slow
def test_a_split_run_resumes_from_its_checkpoint_as_if_uninterrupted(split):
    """The dam break on 2 devices, stopped by an error after the checkpoint of its frame at
    t = 0.08 and run again from it: its frames bitwise those of the uninterrupted run."""
    run = split["checkpoint"]
    assert run["frames"] == 4 and run["equal"] and run["steps"][0] == run["steps"][1]


def test_a_list_of_live_rows_is_the_list_of_those_rows_alone():
    """`cell_list.build` with ``live``: rows not live have empty rows and are in no row; the
    live rows' neighbours are those of a list built from the live particles alone."""
    rng = np.random.default_rng(3)
    x = rng.uniform(0.0, 1.0, (300, 2))
    live = rng.uniform(size=300) < 0.7
    grid = CellGrid.make((1.0, 1.0), (True, False), 0.12)
    idx, code = build(grid, jax.numpy.asarray(x), 40, 60, live=jax.numpy.asarray(live))
    idx, n = np.asarray(idx), x.shape[0]
    assert int(code) == 0
    assert np.all(idx[~live] == n)
    assert not np.isin(np.flatnonzero(~live), idx).any()
    keep = np.flatnonzero(live)
    alone, _ = build(grid, jax.numpy.asarray(x[keep]), 40, 60)
    alone = np.asarray(alone)
    for row, i in enumerate(keep):
        mine = sorted(int(j) for j in idx[i] if j < n)
        theirs = sorted(int(keep[j]) for j in alone[row] if j < keep.size)
        assert mine == theirs


def test_slab_bounds_balance_counts_and_keep_two_halo_widths():
    """Bounds at the quantiles of the particles, moved apart to at least the smallest width."""
    coord = np.concatenate([np.linspace(0.0, 1.0, 300), np.linspace(3.0, 4.0, 100)])
    bounds = slabs.slab_bounds(coord, 0.0, 4.0, 4, 0.4)
    assert bounds[0] == 0.0 and bounds[-1] == 4.0 and np.all(np.diff(bounds) >= 0.4 - 1e-12)
    counts = np.bincount(slabs.owners(coord, bounds), minlength=4)
    assert counts.sum() == 400 and counts.max() <= 120
    np.testing.assert_array_equal(slabs.owners(np.array([-1.0, 5.0]), bounds), [0, 3])
