"""Batched sweeps: members equal solo runs, failures stay with their member, sharding."""

import dataclasses
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsph as js
from jaxsph._jax_md import partition
from jaxsph.run import member_params
from jaxsph.run.driver import Group, drive
from jaxsph.run import overflow
from jaxsph.run.members import MemberGroups
from jaxsph.run.program import make_simulation
from jaxsph.status import StatusFlag

NU = [0.005, 0.02]
STIFFNESS = [80.0, 150.0]


@pytest.fixture(scope="module")
def grid(tgv_small):
    return js.sweep(tgv_small, t_end=0.03, n_frames=4, nu=NU, stiffness=STIFFNESS)


def _solo(scene, params):
    return js.simulate(scene.replace(params=params), t_end=0.03, n_frames=4)


def test_grid_members_equal_solo_runs(tgv_small, grid):
    assert grid.frames.x.shape[:2] == (4, 4)
    np.testing.assert_allclose(grid.frames.t, [0.0, 0.01, 0.02, 0.03])
    members = [(nu, k) for nu in NU for k in STIFFNESS]
    for i, (nu, k) in enumerate(members):
        assert grid.params.nu[i] == nu and grid.params.stiffness[i] == k
        solo = _solo(tgv_small, tgv_small.params.replace(nu=nu, stiffness=k))
        assert grid.status[i].ok and grid.steps[i] == solo.steps and grid.dt[i] == pytest.approx(solo.dt, rel=1e-12)
        np.testing.assert_allclose(grid.frames.x[i], solo.frames.x, rtol=0, atol=1e-10)
        np.testing.assert_allclose(grid.frames.v[i], solo.frames.v, rtol=0, atol=1e-10)
        np.testing.assert_allclose(grid.frames.p[i], solo.frames.p, rtol=1e-10, atol=1e-10)
    # Stiffer members take smaller steps: each member uses its own acoustic limit.
    assert grid.dt[1] < grid.dt[0]


@pytest.mark.parametrize("vectorize", [1, 4])
def test_failing_member_keeps_its_status_and_the_others_are_unaffected(tgv_small, grid, vectorize):
    # vectorize=4 runs the four members as one vmapped loop (the accelerator default): the
    # loop goes on while any member has steps left and holds the others.
    base = member_params(tgv_small.params, nu=NU, stiffness=STIFFNESS)
    dt = np.zeros(4)
    dt[2] = 3.0 * grid.dt[2]  # beyond the acoustic limit
    batch = base.replace(dt=dt)
    sw = js.sweep(tgv_small, t_end=0.03, n_frames=4, params=batch, vectorize=vectorize)
    assert sw.status[2].flags == [js.StatusFlag.TIMESTEP] and sw.status[2].step == 0
    assert not sw.valid[2, 1:].any() and sw.valid[2, 0]
    for i in (0, 1, 3):
        assert sw.status[i].ok and sw.valid[i].all()
        np.testing.assert_allclose(sw.frames.x[i], grid.frames.x[i], rtol=0, atol=1e-10)


def test_zip_and_batches(tgv_small, grid):
    sw = js.sweep(tgv_small, t_end=0.03, n_frames=4, zip=True, nu=[NU[0], NU[1]], stiffness=[STIFFNESS[1], STIFFNESS[0]],
                  batch_size=1)
    np.testing.assert_allclose(sw.frames.x[0], grid.frames.x[1], rtol=0, atol=1e-10)
    np.testing.assert_allclose(sw.frames.x[1], grid.frames.x[2], rtol=0, atol=1e-10)


def test_sweep_errors(tgv_small):
    with pytest.raises(js.ConfigError, match="unknown Params leaf 'viscosity'; valid names are"):
        js.sweep(tgv_small, 0.01, viscosity=[1.0])
    with pytest.raises(js.ConfigError, match="zip=True needs axes of equal length"):
        js.sweep(tgv_small, 0.01, zip=True, nu=[0.1, 0.2], stiffness=[1.0])
    with pytest.raises(js.ConfigError, match="all members must share h"):
        js.sweep(tgv_small, 0.01, h=[0.1, 0.2])
    with pytest.raises(js.ConfigError, match="name at least one Params leaf"):
        js.sweep(tgv_small, 0.01)
    with pytest.raises(js.ConfigError, match="Params.nu: must be >= 0, got -0.1"):
        js.sweep(tgv_small, 0.01, nu=[0.01, -0.1])
    with pytest.raises(js.ConfigError, match="vectorize must be an integer >= 1, got 0"):
        js.sweep(tgv_small, 0.01, nu=[0.01], vectorize=0)


@pytest.mark.slow
def test_sharded_sweep_equals_unsharded(tmp_path):
    """Four members, one per fake device, and eight in vmapped groups of two per device:
    each member as it runs alone (float64)."""
    script = textwrap.dedent("""
        import jax
        jax.config.update("jax_enable_x64", True)
        import numpy as np, jaxsph as js
        assert len(jax.devices()) == 4
        sc = js.scenes.taylor_green(nx=16, reynolds=100.0, h_over_dx=3.0, dtype=np.float64)
        sw = js.sweep(sc, t_end=0.02, n_frames=3, nu=[0.005, 0.01, 0.02, 0.04])
        assert len(sw.frames.x) == 4 and all(s.ok for s in sw.status)
        # Eight members in vmapped groups of two, one group per device (the accelerator's way).
        nus = np.geomspace(0.005, 0.04, 8)
        grouped = js.sweep(sc, t_end=0.02, n_frames=3, nu=nus, vectorize=2)
        assert all(s.ok for s in grouped.status)
        worst = 0.0
        for result, values in ((sw, [0.005, 0.01, 0.02, 0.04]), (grouped, nus)):
            for i, nu in enumerate(values):
                solo = js.simulate(sc.replace(params=sc.params.replace(nu=nu)), t_end=0.02, n_frames=3)
                worst = max(worst, float(np.max(np.abs(result.frames.v[i] - solo.frames.v))))
        print("MAXDIFF", worst)
    """)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    diff = float(out.stdout.split("MAXDIFF")[1])
    assert diff < 1e-10


def test_a_sweeps_regrowth_grows_only_what_overflowed(tgv_small):
    """A sweep's lists after one member's cell overflow (`run.overflow.resume_groups`): the
    cells get a quarter more room, the rows keep theirs (where the stopped states need no
    more), and every member's list is rebuilt where it goes on from without overflowing,
    the overflow cleared and the group still to run."""
    members = MemberGroups(2)
    params = member_params(tgv_small.params, nu=NU)
    sim = make_simulation(tgv_small.replace(params=jax.tree_util.tree_map(lambda a: a[0], params)), members=members)
    state, _ = sim.prepare(tgv_small.state, tgv_small.params)
    nbrs = sim.allocate(state.x)
    carry = sim.init(state, members.shard(jax.tree_util.tree_map(np.asarray, params)), nbrs)
    cell_overflow = int(partition.PartitionErrorCode.CELL_LIST_OVERFLOW)
    error = partition.PartitionError(jnp.asarray([0, cell_overflow], jnp.uint8))
    stopped = dataclasses.replace(carry, status=jnp.asarray([0, int(StatusFlag.NEIGHBOR_OVERFLOW)], jnp.int32),
                                  nbrs=dataclasses.replace(carry.nbrs, error=error))
    (grown,), _, pending = overflow.resume_groups(sim, [carry], [stopped], [carry.step])
    assert pending == [True] and np.all(np.asarray(grown.status) == 0)
    rows, cells = nbrs.idx.shape[1], nbrs.cell_list_capacity
    assert grown.nbrs.idx.shape[-1] == rows and grown.nbrs.cell_list_capacity == cells + max(2, cells // 4)
    assert not bool(jnp.any(grown.nbrs.did_buffer_overflow))
    for m in range(2):
        np.testing.assert_array_equal(np.sort(np.asarray(grown.nbrs.idx[m]), axis=1), np.sort(np.asarray(nbrs.idx), axis=1))


@pytest.mark.slow
def test_a_sweep_whose_list_overflows_runs_again_only_the_group_that_overflowed():
    """Two members of the a/10 dam break (float64) in groups of one (the CPU default), the
    second with a list of two thirds of the capacities whose reference lies half a tank away,
    so that it overflows at its first step: through the run loop only that group's chunk is
    called again, going on from where it stopped, and both members end as with ample lists
    (the same steps to the same time, the same state)."""
    scene = js.scenes.dam_break(dx=1 / 10, dtype=np.float64)
    params = member_params(scene.params, alpha=[0.05, 0.1])
    members = MemberGroups(1)
    sim = make_simulation(scene.replace(params=jax.tree_util.tree_map(lambda a: a[0], params)), members=members)
    state, _ = sim.prepare(scene.state, scene.params)
    nbrs = sim.allocate(state.x)
    per_group = [members.shard(jax.tree_util.tree_map(lambda a, k=k: np.asarray(a)[k:k + 1], params)) for k in (0, 1)]
    carries = [sim.init(state, p, nbrs) for p in per_group]
    nb = carries[1].nbrs
    rows, cells = 2 * nb.idx.shape[-1] // 3, 2 * nb.cell_list_capacity // 3
    tight = dataclasses.replace(nb, idx=nb.idx[..., :rows], max_occupancy=rows, cell_list_capacity=cells,
                                reference_position=js.neighbors.far_reference(nb.reference_position, 2.0))
    t_end = 0.3 * scene.meta["time_scale"]

    class Counting:
        """The simulation, counting its chunk calls."""

        def __init__(self):
            self.calls = 0

        def __getattr__(self, name):
            return getattr(sim, name)

        def chunk(self, *args):
            self.calls += 1
            return sim.chunk(*args)

    def run(second):
        groups = []
        for carry, p in ((carries[0], per_group[0]), (second, per_group[1])):
            dt, n = members.shard((np.asarray(carries[0].dt_stable, np.float64), np.full(1, 400, np.int32)))
            groups.append(Group(carry, p, dt, n))
        counting = Counting()
        ends, regrowths = drive(counting, groups, [t_end])
        return ends, regrowths, counting.calls

    tight_ends, tight_regrowths, tight_calls = run(dataclasses.replace(carries[1], nbrs=tight))
    ample_ends, ample_regrowths, ample_calls = run(carries[1])
    assert (tight_regrowths, tight_calls) == (1, 3) and (ample_regrowths, ample_calls) == (0, 2)
    for tight_end, ample_end in zip(tight_ends, ample_ends):
        assert int(tight_end.status[0]) == 0 and int(tight_end.step[0]) == int(ample_end.step[0]) > 0
        assert float(tight_end.t[0]) == pytest.approx(t_end, rel=1e-12)
        np.testing.assert_allclose(tight_end.state.x, ample_end.state.x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(tight_end.state.v, ample_end.state.v, rtol=0, atol=1e-11)
    assert tight_ends[1].nbrs.idx.shape == tight_ends[0].nbrs.idx.shape  # one capacity again


@pytest.mark.slow
def test_a_vectorised_group_goes_on_where_one_member_overflowed_and_the_other_had_finished():
    """Two members of the a/10 dam break (float64) as one vmapped group (``MemberGroups(2)``), a
    stiff one and a soft one that takes a quarter of its steps, with rows cut to six slots
    above the fullest row of the start: the stiff member's list overflows after the soft one
    has reached the frame. The group goes on from there: the soft member takes no step more,
    and both end as with an ample list (the same steps to the same time, the same state).
    The skin is fixed at 0.3 h, where that is the order of events."""
    scene = js.scenes.dam_break(dx=1 / 10, dtype=np.float64)
    stiffness = float(scene.params.stiffness)
    params = member_params(scene.params, stiffness=[16.0 * stiffness, stiffness])
    members = MemberGroups(2)
    sim = make_simulation(scene.replace(params=jax.tree_util.tree_map(lambda a: a[0], params)),
                          js.NeighborConfig(skin=0.3), members=members)
    state, _ = sim.prepare(scene.state, scene.params)
    group_params = members.shard(jax.tree_util.tree_map(np.asarray, params))
    carry = sim.init(state, group_params, sim.allocate(state.x))
    nb = carry.nbrs
    rows = int(np.max(np.sum(np.asarray(nb.idx) < state.n, axis=-1))) + 6
    tight = dataclasses.replace(nb, idx=nb.idx[..., :rows], max_occupancy=rows)
    t_end = scene.meta["time_scale"]
    dt, n = members.shard((np.asarray(carry.dt_stable, np.float64), np.full(2, 4000, np.int32)))
    returned = []

    class Recording:
        """The simulation, keeping each chunk's status and step count."""

        def __getattr__(self, name):
            return getattr(sim, name)

        def chunk(self, carry, *args):
            out = sim.chunk(carry, *args)
            returned.append((np.asarray(carry.step), np.asarray(out.status), np.asarray(out.step)))
            return out

    (tight_end,), tight_regrowths = drive(Recording(), [Group(dataclasses.replace(carry, nbrs=tight), group_params,
                                                              dt, n)], [t_end])
    _, first_status, first_steps = returned[0]
    assert first_status.tolist() == [int(StatusFlag.NEIGHBOR_OVERFLOW), 0]  # the case this test is about
    (ample_end,), ample_regrowths = drive(sim, [Group(carry, group_params, dt, n)], [t_end])
    assert tight_regrowths == 1 and ample_regrowths == 0 and len(returned) == 2
    np.testing.assert_array_equal(returned[1][0], first_steps)  # went on from where it stopped
    assert np.all(np.asarray(tight_end.status) == 0)
    np.testing.assert_array_equal(tight_end.step, ample_end.step)
    assert int(tight_end.step[1]) == int(first_steps[1])  # the finished member took no step more
    np.testing.assert_allclose(tight_end.t, t_end, rtol=1e-12)
    np.testing.assert_allclose(tight_end.state.x, ample_end.state.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tight_end.state.v, ample_end.state.v, rtol=0, atol=1e-11)
