"""The runner: Taylor–Green accuracy and convergence, conservation, vmap, recompilation,
neighbour-list regrowth, status and failure reporting, both dtypes."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsph as js
from jaxsph._jax_md import partition
from jaxsph.run.driver import Group, drive
from conftest import NEIGHBORS

# The neighbour settings of the runner tests that build a simulation by hand.


def _ke(v):
    return 0.5 * float(np.mean(np.sum(np.asarray(v, float) ** 2, axis=1)))


@pytest.fixture(scope="module")
def tgv50():
    sc = js.scenes.taylor_green(nx=50, reynolds=100.0)
    return sc, js.simulate(sc, t_end=0.5, n_frames=3)


def test_taylor_green_kinetic_energy_at_half_time(tgv50):
    sc, res = tgv50
    assert res.status.ok
    np.testing.assert_allclose(res.frames.t, [0.0, 0.25, 0.5])
    ratio = _ke(res.frames.v[-1]) / (0.25 * math.exp(-16 * math.pi**2 * 0.5 / 100.0))
    print(f"TGV nx=50 KE(t=0.5)/exact = {ratio:.4f}")
    assert abs(ratio - 1.0) < 0.05


def test_taylor_green_reference_table(tgv50):
    """The scene's exact solution reproduces the published decay table."""
    sc, _ = tgv50
    table = np.loadtxt(js.scenes.taylor_green_reference_path(), delimiter=",", comments="#", skiprows=4)
    for t, umax, e_ratio, _ in table:
        assert sc.meta["kinetic_energy_ratio"](t) == pytest.approx(e_ratio, abs=2e-6)
        v = sc.meta["exact_velocity"](np.array([[0.0, 0.25]]), t)
        assert abs(v[0, 0]) == pytest.approx(umax, abs=2e-6)


def test_frames_land_on_exact_times(tgv_small):
    res = js.simulate(tgv_small, t_end=0.07, n_frames=8)
    np.testing.assert_allclose(res.frames.t, np.linspace(0.0, 0.07, 8), rtol=0, atol=0)
    assert res.steps % 7 == 0
    assert res.dt * res.steps == pytest.approx(0.07, rel=1e-12)


def test_momentum_conserved_and_mass_exact(tgv_small):
    rng = np.random.default_rng(0)
    v = np.asarray(tgv_small.state.v) + rng.normal(0, 0.1, tgv_small.state.v.shape)
    sc = tgv_small.replace(state=tgv_small.state.replace(v=v))
    p0 = np.sum(np.asarray(sc.state.m)[:, None] * v, axis=0)
    traj = js.rollout(sc, n_steps=200, save_every=50)
    assert int(traj.status) == 0
    m = np.asarray(traj.final.m)
    p1 = np.sum(m[:, None] * np.asarray(traj.final.v), axis=0)
    scale = np.sum(m[:, None] * np.abs(v), axis=0)
    assert np.all(np.abs(p1 - p0) <= 1e-10 * scale)
    assert np.array_equal(m, np.asarray(sc.state.m))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_both_dtypes_follow_the_exact_decay(dtype):
    sc = js.scenes.taylor_green(nx=16, reynolds=10.0, h_over_dx=3.0, dtype=dtype)
    res = js.simulate(sc, t_end=0.02, n_frames=2)
    assert res.frames.x.dtype == dtype and res.frames.rho.dtype == dtype
    ratio = _ke(res.frames.v[-1]) / (0.25 * math.exp(-16 * math.pi**2 * 0.02 / 10.0))
    assert abs(ratio - 1.0) < 0.05


def test_float32_and_float64_agree():
    a = js.simulate(js.scenes.taylor_green(nx=16, reynolds=10.0, h_over_dx=3.0, dtype=np.float32), 0.02, 2)
    b = js.simulate(js.scenes.taylor_green(nx=16, reynolds=10.0, h_over_dx=3.0, dtype=np.float64), 0.02, 2)
    assert a.steps == b.steps
    np.testing.assert_allclose(a.frames.v[-1], b.frames.v[-1], atol=2e-4)


def test_vmap_of_the_step_equals_separate_runs(tgv_small):
    sc = tgv_small
    sim = js.make_simulation(sc, NEIGHBORS)
    state, params = sim.prepare(sc.state, sc.params)
    nbrs = sim.allocate(state.x)
    step = sim.step
    dt = jnp.asarray(1e-3)

    def run(p):
        carry = sim.init(state, p, nbrs, differentiable=True)
        carry, _ = jax.lax.scan(lambda c, _: (step(c, p, dt), None), carry, None, length=20)
        return carry.state.v

    batch = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), params, params.replace(nu=0.05))
    batched = jax.jit(jax.vmap(run))(batch)
    np.testing.assert_allclose(batched[0], jax.jit(run)(params), rtol=0, atol=1e-13)
    np.testing.assert_allclose(batched[1], jax.jit(run)(params.replace(nu=0.05)), rtol=0, atol=1e-13)
    assert float(jnp.max(jnp.abs(batched[0] - batched[1]))) > 1e-6


def _starting_scenes(tgv_small):
    tg = tgv_small
    return {
        "taylor_green_shifting": tg,
        "taylor_green_transport": tg.replace(model=tg.model.replace(particle_shifting=False, transport_velocity=True)),
        "taylor_green_symplectic": tg.replace(model=tg.model.replace(particle_shifting=False,
                                                                     integrator="symplectic_euler")),
        "dam_break_row_blocks": js.scenes.dam_break(dx=0.25, dtype=np.float64),
    }


@pytest.mark.parametrize("name", ["taylor_green_shifting", "taylor_green_transport",
                                  "taylor_green_symplectic", "dam_break_row_blocks"])
def test_first_carry_holds_the_right_hand_side_at_the_initial_state(tgv_small, name):
    """`Simulation.init` takes a dt = 0 step of the compiled loop from a blank carry: its
    carry holds the right-hand side evaluated directly at the initial state (accelerations,
    density, shift), the initial positions and velocities, step 0 and an ok status; the
    differentiable start (the step itself) gives the same carry."""
    sc = _starting_scenes(tgv_small)[name]
    sim = js.make_simulation(sc)
    state, params = sim.prepare(sc.state, sc.params)
    nbrs = sim.allocate(state.x)
    started = sim.init(state, params, nbrs)
    traced = jax.jit(lambda s, nb, p: sim.init(s, p, nb, differentiable=True))(state, nbrs, params)
    listed = nbrs.update(state.x - jnp.asarray(sim.space.origin, state.x.dtype))
    der = jax.jit(sim.rhs)(state.x, state.v, state.rho, state.m, state.kind, listed.idx, params)
    assert int(started.step) == 0 and int(started.status) == 0 and float(started.t) == 0.0
    assert int(started.fail_step) == -1 and int(started.fail_particle) == -1
    assert float(jnp.max(jnp.abs(der.acc))) > 0.0
    for carry in (started, traced):
        for a, b in ((carry.scheme.acc, der.acc), (carry.state.rho, der.rho), (carry.state.x, state.x),
                     (carry.state.v, state.v), (carry.scheme.shift, der.shift)):
            if b is None:
                assert a is None
                continue
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(np.asarray(carry.nbrs.idx), np.asarray(listed.idx))


def test_second_simulate_with_new_params_does_not_recompile(tgv_small):
    js.simulate(tgv_small, t_end=0.02, n_frames=3)
    new = tgv_small.replace(params=tgv_small.params.replace(nu=0.02, stiffness=150.0))
    res = js.simulate(new, t_end=0.02, n_frames=3)
    assert res.compile_time == 0.0
    assert res.compile_count == 0


def test_model_without_viscosity_compiles_to_fewer_operations(tgv_small):
    """The traced right-hand side of a model without viscosity has fewer operations and
    flops (XLA's count of the program before its optimisation: after it, fusion may compute
    a shared value once or once per consumer, which moves the count either way)."""
    def flops(model):
        sc = tgv_small.replace(model=model)
        sim = js.make_simulation(sc, NEIGHBORS)
        state, params = sim.prepare(sc.state, sc.params)
        nbrs = sim.allocate(state.x)
        rhs = jax.jit(lambda x: sim.rhs(x, state.v, state.rho, state.m, state.kind, nbrs.idx, params).acc)
        lowered = rhs.lower(jnp.asarray(state.x))
        cost = lowered.cost_analysis()
        cost = cost[0] if isinstance(cost, (list, tuple)) else cost
        return cost["flops"], len(lowered.as_text().splitlines())

    base = tgv_small.model
    f_none, lines_none = flops(base.replace(viscosity="none"))
    f_visc, lines_visc = flops(base.replace(viscosity="morris"))
    print(f"step flops: no viscosity {f_none:.0f}, Morris viscosity {f_visc:.0f}")
    assert f_none < f_visc and lines_none < lines_visc


def test_neighbour_overflow_regrows_and_matches_an_ample_list():
    # jax-md's build sizes the list by the lattice's count alone, so a list with no head-room
    # overflows once the lattice is disturbed (the cells build leaves room for that: see
    # tests/test_neighbors.py); both lists come from the same build, so the pairs are summed
    # in the same order.
    sc = js.scenes.taylor_green(nx=24, reynolds=100.0, h_over_dx=2.0, dtype=np.float64,
                                model=js.Model(viscosity="morris"))
    tight = js.simulate(sc, t_end=0.1, n_frames=3,
                        neighbors=js.NeighborConfig(skin=0.25, capacity_multiplier=1.0, build="jax_md"))
    ample = js.simulate(sc, t_end=0.1, n_frames=3,
                        neighbors=js.NeighborConfig(skin=0.25, capacity_multiplier=3.0, build="jax_md"))
    assert tight.neighbor_regrowths >= 1 and ample.neighbor_regrowths == 0
    assert tight.steps == ample.steps
    np.testing.assert_allclose(tight.frames.x, ample.frames.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tight.frames.v, ample.frames.v, rtol=0, atol=1e-12)


def _dam_break_with_a_tight_list():
    """The a/10 dam break (float64), its first carry, and that carry with a list of two
    thirds of its row and cell capacities whose reference lies half a tank away: the first
    step's skin check rebuilds at the real positions (before any force reads the list) and
    overflows."""
    scene = js.scenes.dam_break(dx=1 / 10, dtype=np.float64)
    sim = js.make_simulation(scene)
    state, params = sim.prepare(scene.state, scene.params)
    carry = sim.init(state, params)
    nb = carry.nbrs
    rows, cells = 2 * nb.idx.shape[1] // 3, 2 * nb.cell_list_capacity // 3
    tight = dataclasses.replace(nb, idx=nb.idx[:, :rows], max_occupancy=rows, cell_list_capacity=cells,
                                reference_position=js.neighbors.far_reference(nb.reference_position, 2.0))
    return scene, sim, params, carry, dataclasses.replace(carry, nbrs=tight)


def test_an_overflowed_run_resumes_with_a_list_sized_where_it_stopped():
    """After an overflow one run on the cell build goes on from the stopped state with a list
    built there, of the capacities a list allocated there gets (not half again on every row
    and cell), the overflow cleared; where that state asks for no more than the list had,
    what overflowed gets a quarter more room."""
    scene, sim, params, carry, tight = _dam_break_with_a_tight_list()
    need = sim.allocate(carry.state.x)
    assert need.idx.shape[1] > tight.nbrs.idx.shape[1] and need.cell_list_capacity > tight.nbrs.cell_list_capacity

    def stopped(nbrs, code):
        """The start's state with ``nbrs`` carrying the error ``code`` and the overflow set."""
        error = partition.PartitionError(np.asarray(int(code), np.uint8))
        return dataclasses.replace(carry, nbrs=dataclasses.replace(nbrs, error=error),
                                   status=jnp.asarray(int(js.StatusFlag.NEIGHBOR_OVERFLOW), jnp.int32))

    def resume(stop):
        """What one run goes on with (`Simulation.recover`): the stopped state itself, not the
        interval's start, with the steps it has left (none taken here)."""
        (resumed,), left, pending = sim.recover([carry], [stop], [7], [True])
        assert left == [7] and pending == [True]
        return resumed

    codes = partition.PartitionErrorCode
    resumed = resume(stopped(tight.nbrs, codes.CELL_LIST_OVERFLOW))
    assert int(resumed.status) == 0 and int(resumed.step) == int(carry.step)
    assert resumed.nbrs.idx.shape[1] == need.idx.shape[1] and resumed.nbrs.cell_list_capacity == need.cell_list_capacity
    assert not bool(resumed.nbrs.did_buffer_overflow)
    np.testing.assert_array_equal(resumed.nbrs.idx, need.idx)  # built at the stopped state
    rows, cells = carry.nbrs.idx.shape[1], carry.nbrs.cell_list_capacity
    more_rows = resume(stopped(carry.nbrs, codes.NEIGHBOR_LIST_OVERFLOW))
    assert (more_rows.nbrs.idx.shape[1], more_rows.nbrs.cell_list_capacity) == (rows + max(4, rows // 4), cells)
    more_cells = resume(stopped(carry.nbrs, codes.CELL_LIST_OVERFLOW))
    assert (more_cells.nbrs.idx.shape[1], more_cells.nbrs.cell_list_capacity) == (rows, cells + max(2, cells // 4))


@pytest.mark.parametrize("fixed", [False, True], ids=["adaptive", "fixed dt"])
def test_a_run_whose_list_overflows_goes_on_and_matches_an_ample_list(fixed):
    """Through the run loop: the tight list overflows at the first rebuild, the run goes on
    from there with a list sized there, and it equals one that started with a list allocated
    at its own positions (float64): the same steps to the same time, the same state."""
    scene, sim, params, carry, tight = _dam_break_with_a_tight_list()
    t_end = 0.3 * scene.meta["time_scale"]
    dt, n = float(carry.dt_stable), 400
    if fixed:
        n = int(np.ceil(t_end / dt))
        dt = t_end / n
        params = params.replace(dt=jnp.asarray(dt, sim.dtype))
    results = []
    for start in (tight, carry):
        group = Group(start, params, jnp.asarray(dt, sim.dtype), jnp.int32(n))
        (end,), regrowths = drive(sim, [group], [t_end])
        results.append((end, regrowths))
    (tight_end, tight_regrowths), (ample_end, ample_regrowths) = results
    assert tight_regrowths == 1 and ample_regrowths == 0
    assert int(tight_end.status) == 0 and int(tight_end.step) == int(ample_end.step) > 0
    if fixed:
        assert int(tight_end.step) == n
    assert float(tight_end.t) == pytest.approx(t_end, rel=1e-12)
    np.testing.assert_allclose(tight_end.state.x, ample_end.state.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tight_end.state.v, ample_end.state.v, rtol=0, atol=1e-11)


def test_time_step_failure_is_reported_with_a_stable_dt(tgv_small):
    limit_dt = js.simulate(tgv_small, t_end=0.01, n_frames=2).dt
    bad = tgv_small.replace(params=tgv_small.params.replace(dt=3.0 * limit_dt))
    with pytest.raises(js.SimulationError) as info:
        js.simulate(bad, t_end=0.05, n_frames=2)
    err = info.value
    assert err.status.flags == [js.StatusFlag.TIMESTEP]
    assert err.step == 0 and err.time == 0.0
    # The auto dt is the stability limit lowered to divide the frame interval, and 3× it
    # exceeds the limit by more than the tolerated 1.5×.
    assert limit_dt <= err.stable_dt < 2.0 * limit_dt
    assert "step 0" in str(err) and "stability limits allow" in str(err)
    res = js.simulate(bad, t_end=0.05, n_frames=2, throw=False)
    assert not res.status.ok and res.frames.t.tolist() == [0.0]


def test_a_carry_holds_the_stability_limit_of_its_state(tgv_small):
    """The first carry's limit and a later carry's are `timestep.stable_dt` of the state and
    accelerations each holds; a state that fails its first check keeps the limit of its
    positions, which the failure reports (a blank carry's inf is not kept)."""
    from jaxsph.timestep import stable_dt

    sim = js.make_simulation(tgv_small)
    state, params = sim.prepare(tgv_small.state, tgv_small.params)

    def direct(carry):
        s = carry.state
        return float(stable_dt(sim.model, params, s.rho, s.v, carry.scheme.acc, s.kind))

    first = sim.init(state, params)
    dt = 0.5 * float(first.dt_stable)  # a given step: seven of them, whatever the frame time
    fixed = params.replace(dt=jnp.asarray(dt))
    later = sim.chunk(first, fixed, jnp.asarray(dt), jnp.int32(7), jnp.asarray(1.0))
    assert int(later.status) == 0 and int(later.step) == 7
    for carry in (first, later):
        assert float(carry.dt_stable) == pytest.approx(direct(carry), rel=1e-12)
    assert float(later.dt_stable) != float(first.dt_stable)
    # One initial density above the bound: the first check fails and the state stays the
    # initial one, whose limit (with its accelerations) the failure reports.
    model = tgv_small.model.replace(density="continuity")
    rho = np.asarray(tgv_small.state.rho).copy()
    rho[0] *= 1.02
    bad = tgv_small.replace(model=model, state=dataclasses.replace(tgv_small.state, rho=rho),
                            params=tgv_small.params.replace(rho_max_ratio=1.01))
    with pytest.raises(js.SimulationError, match="density") as info:
        js.simulate(bad, t_end=0.01, n_frames=2)
    assert info.value.step == 0 and info.value.particle == 0
    bad_sim = js.make_simulation(bad)
    bad_state, bad_params = bad_sim.prepare(bad.state, bad.params)
    acc = bad_sim.derivatives(bad_state, bad_params).acc
    expected = float(stable_dt(model, bad_params, bad_state.rho, bad_state.v, acc, bad_state.kind))
    assert np.isfinite(expected) and info.value.stable_dt == pytest.approx(expected, rel=1e-12)


def test_density_out_of_range_freezes_the_state(tgv_small):
    # Summation density without shifting: the stretched lattice crowds the stagnation points.
    plain = tgv_small.model.replace(density="summation", density_diffusion=False, particle_shifting=False)
    sc = tgv_small.replace(model=plain, params=tgv_small.params.replace(rho_max_ratio=1.012))
    res = js.simulate(sc, t_end=0.05, n_frames=6, throw=False)
    assert res.status.flags == [js.StatusFlag.DENSITY]
    assert res.status.particle >= 0 and res.status.step >= 0
    # The frozen state is the last good one: its densities are inside the range.
    assert float(np.max(np.asarray(res.state.rho))) <= 1.012 * float(sc.params.rho0)
    assert res.status.step > 0 and 0 < res.status.time < 0.05


def test_escape_from_a_closed_domain_is_flagged():
    dx = 0.05
    x = js.scenes.lattice([0.4, 0.4], [0.6, 0.6], dx)
    n = len(x)
    v = np.tile([[5.0, 0.0]], (n, 1))
    state = js.State(x=x, v=v, rho=np.full(n, 1000.0), m=np.full(n, 1000.0 * dx * dx), kind=np.zeros(n, np.int32))
    model = js.Model(viscosity="none", eos="tait", density="continuity")  # rigid translation
    params = js.Params(h=2 * dx, rho0=1000.0, stiffness=1000.0 * 50.0**2 / 7.0)
    sc = js.Scene(state=state, model=model, params=params, domain=js.Domain((0.0, 0.0), (1.0, 1.0), (False, False)))
    with pytest.raises(js.SimulationError, match="left the domain") as info:
        js.simulate(sc, t_end=0.2, n_frames=3)
    assert js.StatusFlag.ESCAPE in info.value.status.flags
    assert info.value.particle >= 0


@pytest.mark.slow
def test_rollout_gradient_matches_finite_differences(tgv_small):
    sc = tgv_small.replace(params=tgv_small.params.replace(dt=1e-3))

    def loss(nu):
        traj = js.rollout(sc, sc.params.replace(nu=nu), n_steps=40, save_every=20)
        return jnp.sum(traj.v[-1] ** 2)

    g = float(jax.grad(loss)(0.01))
    eps = 1e-5
    fd = (float(loss(0.01 + eps)) - float(loss(0.01 - eps))) / (2 * eps)
    assert g == pytest.approx(fd, rel=1e-5)
    assert g < 0  # more viscosity, less kinetic energy


@pytest.mark.parametrize("integrator", ["leapfrog", "symplectic_euler"])
def test_acoustic_wave_conserves_energy(integrator):
    """A standing sound wave (continuity density, no viscosity): kinetic plus elastic energy
    E = ½ Σ m v² + ½ Σ m c² (ρ − ρ0)²/ρ0² stays constant over two periods."""
    model = js.Model(kernel="wendland_c2", density="continuity", eos="linear", viscosity="none",
                     integrator=integrator)
    sc = js.scenes.taylor_green(nx=30, reynolds=100.0, model=model, h_over_dx=3.0, dtype=np.float64)
    x = np.asarray(sc.state.x)
    n = len(x)
    v = np.zeros_like(x)
    v[:, 0] = 0.01 * np.sin(2 * math.pi * x[:, 0])
    sc = sc.replace(state=sc.state.replace(v=v, rho=np.ones(n), m=np.full(n, 1.0 / n)))
    res = js.simulate(sc, t_end=0.2, n_frames=9)
    c2 = float(sc.params.stiffness)

    def energy(k):
        return 0.5 * np.sum(res.frames.v[k] ** 2) / n + 0.5 * c2 * np.sum((res.frames.rho[k] - 1.0) ** 2) / n

    e = np.array([energy(k) for k in range(9)])
    # The energy sloshes between kinetic and elastic: both change by O(1) while the sum holds.
    assert np.ptp([0.5 * np.sum(res.frames.v[k] ** 2) / n for k in range(9)]) > 0.5 * e[0]
    # Symplectic integrators conserve a modified energy; the plain E oscillates about it by
    # O((ω dt)²) for leapfrog and O(ω dt) for symplectic Euler (ω = 2πc/λ, λ = 1).
    omega_dt = 2 * math.pi * math.sqrt(c2) * res.dt
    tol = 0.5 * omega_dt**2 if integrator == "leapfrog" else 0.5 * omega_dt
    print(f"{integrator}: max |E/E0 - 1| = {np.max(np.abs(e / e[0] - 1.0)):.2e}, bound {tol:.2e}")
    assert np.max(np.abs(e / e[0] - 1.0)) < tol


@pytest.mark.slow
def test_rollout_gradients_wrt_nu_and_stiffness_match_finite_differences(tgv_small):
    """100-step rollout, float64: jax.grad against central differences to relative 1e-4."""
    sc = tgv_small.replace(params=tgv_small.params.replace(dt=1e-3))

    def loss(nu, stiffness):
        traj = js.rollout(sc, sc.params.replace(nu=nu, stiffness=stiffness), n_steps=100, save_every=50)
        return jnp.sum(traj.v[-1] ** 2) + jnp.sum((traj.rho[-1] - 1.0) ** 2)

    nu0, k0 = 0.01, float(sc.params.stiffness)
    g_nu, g_k = jax.grad(loss, argnums=(0, 1))(nu0, k0)
    for g, f, x0 in ((g_nu, lambda e: loss(nu0 + e, k0), nu0), (g_k, lambda e: loss(nu0, k0 + e), k0)):
        eps = 1e-4 * x0
        fd = (float(f(eps)) - float(f(-eps))) / (2 * eps)
        assert float(g) == pytest.approx(fd, rel=1e-4)


@pytest.mark.slow
def test_rollout_gradient_wrt_initial_positions(tgv_small):
    from jax.test_util import check_grads

    # A fixed reference speed for the δ⁺ shifting: the largest particle speed (u_ref = 0) is
    # tied between the lattice's symmetric particles, where its derivative is one-sided.
    sc = tgv_small.replace(params=tgv_small.params.replace(dt=1e-3, u_ref=1.0))
    weights = jnp.asarray(np.random.default_rng(3).normal(size=sc.state.x.shape))
    x0 = jnp.asarray(sc.state.x)

    def loss(x):
        traj = js.rollout(sc, state=sc.state.replace(x=x), n_steps=10, save_every=5)
        return jnp.sum(weights * traj.v[-1])

    check_grads(loss, (x0,), order=1, modes=["rev"], eps=1e-6, atol=1e-6, rtol=1e-5)


def test_taylor_green_in_3d_follows_the_extruded_exact_solution():
    """The 2D field extruded along z is an exact 3D solution: w stays zero and E decays."""
    sc = js.scenes.taylor_green(nx=10, reynolds=10.0, dim=3, h_over_dx=3.0)
    res = js.simulate(sc, t_end=0.02, n_frames=2)
    v = np.asarray(res.frames.v[-1], float)
    ratio = _ke(v) / (0.25 * math.exp(-16 * math.pi**2 * 0.02 / 10.0))
    assert res.frames.x.shape[-1] == 3
    assert abs(ratio - 1.0) < 0.05
    assert np.max(np.abs(v[:, 2])) < 1e-5


@pytest.fixture(scope="module")
def accelerating_dam_break():
    """A dam break with a soft equation of state (c0 = 14.5 m/s against a free-fall speed of
    6.3 m/s): a dt fixed from the initial state, where the water is at rest, exceeds the
    stability limit once the column runs."""
    scene = js.scenes.dam_break(dx=1 / 10, dtype=np.float64)
    scene = scene.replace(params=scene.params.replace(stiffness=3.0e4))
    return scene, 2.0 * scene.meta["time_scale"]


def test_a_time_step_fixed_at_the_start_fails_where_the_adaptive_one_holds(accelerating_dam_break):
    scene, t_end = accelerating_dam_break
    fixed = js.simulate(scene.replace(model=scene.model.replace(time_step="initial")), t_end=t_end, n_frames=5,
                        throw=False)
    assert fixed.status.flags == [js.StatusFlag.TIMESTEP]
    adaptive = scene.replace(model=scene.model.replace(time_step="adaptive"))
    res = js.simulate(adaptive, t_end=t_end, n_frames=5)
    assert res.status.ok
    np.testing.assert_allclose(res.frames.t, np.linspace(0.0, t_end, 5), rtol=0, atol=0)
    # dt follows the state: it shrinks as the column accelerates, and the mean lies between.
    assert res.dt_min < res.dt <= res.dt_max and res.dt_max / res.dt_min > 1.3
    assert res.dt_max <= fixed.dt * 1.01
    assert res.dt * res.steps == pytest.approx(t_end, rel=1e-12)


def test_adaptive_steps_keep_within_the_limit_and_land_on_the_frames(tgv_small):
    """Each adaptive step is at most the limit of the state it starts from, so a run at rest
    takes the initial rule's step count; a positive Params.dt keeps a fixed step."""
    adaptive = tgv_small.replace(model=tgv_small.model.replace(time_step="adaptive"))
    res = js.simulate(adaptive, t_end=0.07, n_frames=8)
    initial = js.simulate(tgv_small, t_end=0.07, n_frames=8)
    np.testing.assert_allclose(res.frames.t, initial.frames.t, rtol=0, atol=0)
    assert res.steps >= initial.steps and res.status.ok
    np.testing.assert_allclose(res.frames.v, initial.frames.v, rtol=0, atol=2e-3)
    given = js.simulate(adaptive.replace(params=adaptive.params.replace(dt=1e-3)), t_end=0.07, n_frames=8)
    assert given.steps == 70 and given.dt_min == pytest.approx(1e-3) and given.dt_max == pytest.approx(1e-3)


def test_adaptive_sweep_members_each_take_their_own_steps(tgv_small):
    adaptive = tgv_small.replace(model=tgv_small.model.replace(time_step="adaptive"))
    nus = [0.01, 2.0]  # the viscous limit binds for the second member
    sw = js.sweep(adaptive, t_end=0.02, n_frames=3, nu=nus)
    assert all(s.ok for s in sw.status) and sw.steps[1] > sw.steps[0]
    for i, nu in enumerate(nus):
        solo = js.simulate(adaptive.replace(params=adaptive.params.replace(nu=nu)), t_end=0.02, n_frames=3)
        assert sw.steps[i] == solo.steps
        np.testing.assert_allclose(sw.frames.v[i], solo.frames.v, rtol=0, atol=1e-12)
        assert sw.dt_min[i] == pytest.approx(solo.dt_min) and sw.dt_max[i] == pytest.approx(solo.dt_max)


def test_adaptive_interval_that_does_not_end_within_its_bound_stops_with_the_step_limit(tgv_small):
    adaptive = tgv_small.replace(model=tgv_small.model.replace(time_step="adaptive"))
    sim = js.make_simulation(adaptive)
    state, params = sim.prepare(adaptive.state, adaptive.params)
    carry = sim.init(state, params)
    limit = float(carry.dt_stable)
    out = sim.chunk(carry, params, jnp.asarray(0.0), jnp.int32(3), jnp.asarray(10.0 * limit))
    assert int(out.status) == int(js.StatusFlag.STEP_LIMIT) and int(out.step) == 3
    assert not js.Status(int(out.status)).ok and "did not reach the frame time" in js.Status(int(out.status)).message
    assert float(out.t) == pytest.approx(3 * float(out.dt_max), rel=0.2)


class _Speeds:
    """A user's observer object: the largest speed of each frame, and whether it was closed."""

    def __init__(self):
        self.t, self.speed, self.closed = [], [], False

    def frame(self, t, state):
        self.t.append(t)
        self.speed.append(float(np.max(np.linalg.norm(np.asarray(state.v), axis=1))))

    def close(self):
        self.closed = True


def test_user_observers_see_every_frame_in_order(tmp_path):
    scene = js.scenes.taylor_green(nx=12, h_over_dx=3.0)
    seen = []
    speeds = _Speeds()
    res = js.simulate(scene, t_end=0.02, n_frames=3, observers=[lambda t, s: seen.append((t, np.asarray(s.x))),
                                                                speeds])
    np.testing.assert_array_equal([t for t, _ in seen], res.frames.t)
    for (_, x), x_frame in zip(seen, res.frames.x):
        np.testing.assert_array_equal(x, x_frame)
    np.testing.assert_allclose(speeds.speed, np.max(np.linalg.norm(res.frames.v, axis=-1), axis=1))
    assert speeds.closed
    # A run resumed from its checkpoint shows its observers the frames the checkpoint held too.
    path = tmp_path / "c.h5"
    js.simulate(scene, t_end=0.02, n_frames=3, checkpoint=path)
    again = _Speeds()
    js.simulate(scene, t_end=0.02, n_frames=3, checkpoint=path, observers=[again])
    np.testing.assert_array_equal(again.t, res.frames.t)


@pytest.mark.parametrize("observers, pattern", [
    (print, r"observers: must be a list of observers, got <built-in function print>"),
    ([3], r"observers\[0\]: must be a callable f\(t, state\) or have a frame\(t, state\) method, got 3"),
    ([print, "x"], r"observers\[1\]: must be a callable .* got 'x'"),
])
def test_bad_observers_are_config_errors(observers, pattern):
    scene = js.scenes.taylor_green(nx=12, h_over_dx=3.0)
    with pytest.raises(js.ConfigError, match=pattern):
        js.simulate(scene, t_end=0.02, n_frames=3, observers=observers)
