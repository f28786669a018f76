"""The incompressible scheme (`jaxsph.schemes.dfsph`): bad input, the rest lattice, the dam break
against Martin & Moyce through the far-wall impact, the solver's counts in results and files,
a failing solve as a status, and sweeps member by member."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsph as js
from jaxsph.scenes._lattice import lattice_mass


@pytest.fixture(scope="module")
def dam():
    """The DFSPH dam break at the default a/25 to T = 5, through the far-wall impact (T ≈ 3.3)."""
    scene = js.scenes.dam_break(scheme="dfsph")
    return scene, js.simulate(scene, t_end=5.0 * scene.meta["time_scale"], n_frames=51)


def _front_error(scene, res, t_max=2.5):
    T_ref, Z_ref = scene.meta["reference_front"]
    T = res.frames.t / scene.meta["time_scale"]
    Z = np.asarray(js.probes.front_position(res.frames.x, res.kind)) / scene.meta["a"]
    sel = T_ref <= t_max
    return float(np.max(np.abs(np.interp(T_ref[sel], T, Z) - Z_ref[sel])))


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("name, value, words", [
    ("solver_tolerance", 0.0, "must be > 0 and <= 1"),
    ("solver_tolerance", float("nan"), "must be a finite scalar"),
    ("divergence_tolerance", -1e-3, "must be > 0 and <= 1"),
    ("relaxation", 0.0, "must be > 0 and <= 1"),
    ("relaxation", 1.5, "must be > 0 and <= 1"),
    ("warm_start", 1.5, "must be >= 0 and <= 1"),
    ("cfl_velocity", 0.0, "must be > 0 and <= 1"),
    ("max_iterations", 0.0, "must be >= 1"),
    ("min_iterations", 2.5, "must be a whole number of iterations"),
])
def test_bad_solver_params_are_config_errors(name, value, words):
    scene = js.scenes.hydrostatic_tank(nx=4, scheme="dfsph")
    bad = scene.replace(params=scene.params.replace(**{name: value}))
    with pytest.raises(js.ConfigError, match=f"Params.{name}: {words}, got"):
        js.validate(bad)


def test_max_iterations_below_min_is_a_config_error():
    scene = js.scenes.hydrostatic_tank(nx=4, scheme="dfsph")
    bad = scene.replace(params=scene.params.replace(min_iterations=5.0, max_iterations=3.0))
    with pytest.raises(js.ConfigError, match=r"Params.max_iterations: must be >= min_iterations = 5, got 3"):
        js.validate(bad)


def test_models_dfsph_does_not_run_are_config_errors():
    with pytest.raises(js.ConfigError, match="Model.density: scheme 'dfsph' takes the density by summation, got 'continuity'"):
        js.Model(density="continuity", scheme="dfsph")
    with pytest.raises(js.ConfigError, match="Model.scheme: 'dfsph' has no drift correction, got 'delta_plus' on"):
        js.Model(density="summation", particle_shifting="delta_plus", scheme="dfsph")
    with pytest.raises(js.ConfigError, match="dam_break: scheme must be 'wcsph' or 'dfsph', got 'isph'"):
        js.scenes.dam_break(scheme="isph")
    with pytest.raises(js.ConfigError, match="hydrostatic_tank: scheme = 'dfsph' but model.scheme = 'wcsph'"):
        js.scenes.hydrostatic_tank(nx=4, scheme="dfsph", model=js.scenes.hydrostatic_tank(nx=4).model)


def test_the_command_line_runs_the_dfsph_dam_break(tmp_path, capsys):
    from jaxsph.cli import main

    folder = tmp_path / "dam"
    code = main(["run", "dam_break", "--set", "model.scheme=dfsph", "--set", "dx=0.125", "--t-end", "0.05",
                 "--frames", "2", "--out", str(folder), "--quiet"])
    assert code == 0
    summary = capsys.readouterr().out
    assert "dam_break: ok" in summary and "density-solve iterations a step (at most" in summary
    back = js.io.load_result(folder / "trajectory.h5")
    assert back.solver["steps"] == back.steps and back.solver["density_iterations_max"] >= 2


def test_the_command_line_makes_the_scenes_dfsph_model():
    from jaxsph.cli import _build_scene

    scene = _build_scene("dam_break", ["model.scheme=dfsph", "dx=0.125"])
    assert scene.model.scheme == "dfsph" and scene.model.kernel == "cubic_spline"
    assert scene.model.density == "summation"
    np.testing.assert_allclose(float(scene.params.h), 0.25)


# ----------------------------------------------------------------------------- the rest lattice


def test_lattice_mass_gives_rest_density_on_a_full_lattice():
    """m = ρ0 / Σ W over the lattice: a tank's interior particles sum to ρ0 at the start, where
    m = ρ0 dx² would give 1.00086 ρ0 (more than the solve's 0.01 % tolerance)."""
    scene = js.scenes.hydrostatic_tank(nx=8, scheme="dfsph", dtype=np.float64)
    dx = scene.meta["dx"]
    assert lattice_mass("cubic_spline", 2, dx, 2 * dx, 1000.0) == pytest.approx(1000.0 * dx * dx / 1.00086, rel=1e-5)
    sim = js.make_simulation(scene)
    state, params = sim.prepare(scene.state, scene.params)
    carry = sim.init(state, params, differentiable=True)
    x, rho = np.asarray(carry.state.x), np.asarray(carry.state.rho)
    fluid = np.asarray(scene.state.kind) == js.FLUID
    inner = fluid & (x[:, 1] < 1.0 - 2.5 * dx)  # full support: off the free surface
    np.testing.assert_allclose(rho[inner], 1000.0, rtol=1e-10)
    # The first carry reports the scene's initial (hydrostatic) pressure.
    np.testing.assert_allclose(np.asarray(carry.scheme.p)[fluid], scene.meta["exact_pressure"](x[fluid, 1]),
                               rtol=1e-6, atol=1e-6)


# ----------------------------------------------------------------------------- the dam break


def test_dfsph_dam_break_front_follows_martin_moyce(dam):
    """The same target as WCSPH's default dam break: max |Z − Z_MM| < 0.15 for T <= 2.5."""
    scene, res = dam
    error = _front_error(scene, res)
    print(f"DFSPH dam break a/25: max |Z - Z_MM| for T <= 2.5 = {error:.3f}; {res.steps} steps, {res.solver}")
    assert error < 0.15


def test_dfsph_dam_break_meets_its_tolerance_through_the_impact(dam):
    """Every step's density solve met 0.01 %, and no fluid particle left the tank or passed a wall."""
    scene, res = dam
    assert res.status.ok
    assert res.solver["density_error_mean"] <= float(scene.params.solver_tolerance)
    assert res.solver["steps"] == res.steps
    assert 2 <= res.solver["density_iterations_mean"] <= res.solver["density_iterations_max"] <= 100
    assert res.solver["divergence_iterations_max"] >= 2
    fluid = res.kind == js.FLUID
    x = res.frames.x[:, fluid]
    assert int(res.retired[-1]) == 0
    assert x[..., 0].min() > 0.0 and x[..., 0].max() < scene.meta["tank_length"] and x[..., 1].min() > 0.0
    # The front reached the far wall and the water runs up it.
    assert np.asarray(js.probes.front_position(res.frames.x, res.kind))[-1] > 0.98 * scene.meta["tank_length"]


def test_dfsph_steps_are_set_by_the_flow_not_the_sound_speed(dam):
    """dt from cfl_velocity·h/max(|v|, u_ref): several times WCSPH's acoustic step, 0.125 h/(c0 + |v|)."""
    scene, res = dam
    acoustic = 0.125 * float(scene.params.h) / scene.meta["c0"]
    assert res.dt_max <= 0.1 * float(scene.params.h) / float(scene.params.u_ref) * (1 + 1e-6)
    assert res.dt > 4 * acoustic


def test_solver_counts_go_to_the_file(dam, tmp_path):
    scene, res = dam
    path = tmp_path / "dam.h5"
    js.io.save_result(path, res)
    back = js.io.load_result(path)
    assert set(back.solver) == set(res.solver)
    for key, value in res.solver.items():
        assert back.solver[key] == pytest.approx(value)


# ----------------------------------------------------------------------------- failure as data


def test_a_solve_that_reaches_its_bound_stops_the_run_with_its_error():
    scene = js.scenes.dam_break(dx=1 / 8, scheme="dfsph")
    scene = scene.replace(params=scene.params.replace(min_iterations=1.0, max_iterations=1.0, solver_tolerance=1e-9))
    with pytest.raises(js.SimulationError) as caught:
        js.simulate(scene, t_end=0.05, n_frames=2)
    err = caught.value
    assert err.status.flags == [js.StatusFlag.SOLVER]
    assert err.step == 0 and err.particle >= 0
    assert np.asarray(scene.state.kind)[err.particle] == js.FLUID
    assert err.status.value > 1e-9
    message = str(err)
    assert "simulation failed at step 0" in message
    assert "the pressure solve reached Params.max_iterations without meeting Params.solver_tolerance" in message
    assert f"(the mean density error reached {err.status.value:.3g})" in message
    assert "the stability limits allow" in message


def test_the_step_is_checked_against_the_velocity_limit_not_its_own_acceleration(small_dam64):
    """DFSPH's status check holds the step just taken to its velocity (and viscous) limit at the
    new state, without the body-force limit of the step's own acceleration, which sizes the
    next step: with a step's largest acceleration at 1e6 m/s² the next dt is the force limit
    0.25 sqrt(h/a), far below, and the check's bound is cfl_velocity·h/max(|v|, u_ref,
    sqrt(g h))."""
    from jaxsph.run.program import make_simulation

    scene = small_dam64
    sim = make_simulation(scene)
    state, params = sim.prepare(scene.state, scene.params)
    carry = sim.init(state, params)
    own = dataclasses.replace(carry.scheme, accel=jnp.asarray(1e6, state.x.dtype))
    scheme = sim.scheme
    h, g = float(params.h), 9.81
    speed = max(float(np.max(np.linalg.norm(np.asarray(carry.state.v)[np.asarray(state.kind) == js.FLUID], axis=1))),
                float(params.u_ref), np.sqrt(g * h))
    stable = float(scheme.stable_limit(scene.model, params, carry.state, own))
    assert stable == pytest.approx(float(params.cfl_velocity) * h / speed, rel=1e-12)
    nxt = float(scheme.next_dt(scene.model, params, carry.state, own))
    assert nxt == pytest.approx(float(params.cfl_force) * np.sqrt(h / 1e6), rel=1e-12) and nxt < 0.1 * stable


def test_a_fixed_step_past_the_velocity_limit_stops_the_run():
    """A fixed dt of three times the velocity limit of the start (past ``dt_tolerance`` = 1.5)
    stops the DFSPH dam break with `StatusFlag.TIMESTEP` at its first step."""
    scene = js.scenes.dam_break(dx=1 / 8, scheme="dfsph")
    params = scene.params
    h = float(params.h)
    speed = max(float(params.u_ref), np.sqrt(9.81 * h))
    dt = 3.0 * float(params.cfl_velocity) * h / speed
    with pytest.raises(js.SimulationError) as caught:
        js.simulate(scene.replace(params=params.replace(dt=dt)), t_end=20 * dt, n_frames=2)
    assert js.StatusFlag.TIMESTEP in caught.value.status.flags and caught.value.step == 0


# ----------------------------------------------------------------------------- sweeps


@pytest.fixture(scope="module")
def small_dam64():
    return js.scenes.dam_break(dx=1 / 8, scheme="dfsph", dtype=np.float64)


def test_a_sweep_over_the_viscosity_equals_solo_runs(small_dam64):
    """Four α members in one vmapped loop (the solves' while loops run until the slowest member
    converges), each with its own dt and iteration counts, against solo runs (float64, 1e-10)."""
    scene = small_dam64
    alphas = np.array([0.02, 0.05, 0.1, 0.2])
    swept = js.sweep(scene, t_end=0.1, n_frames=3, alpha=alphas, vectorize=4)
    for b, alpha in enumerate(alphas):
        solo = js.simulate(scene.replace(params=scene.params.replace(alpha=alpha)), t_end=0.1, n_frames=3)
        assert swept.status[b].ok and solo.status.ok
        np.testing.assert_allclose(swept.frames.x[b], solo.frames.x, rtol=0, atol=1e-10)
        np.testing.assert_allclose(swept.frames.p[b], solo.frames.p, rtol=1e-10, atol=1e-6)
        assert swept.steps[b] == solo.steps
        for key, value in solo.solver.items():
            assert swept.solver[key][b] == pytest.approx(value, rel=1e-12)


def test_a_failing_member_keeps_its_own_status(small_dam64):
    scene = small_dam64
    swept = js.sweep(scene, t_end=0.05, n_frames=2, zip=True, max_iterations=[100.0, 2.0],
                     solver_tolerance=[1e-4, 1e-12], vectorize=2)
    assert swept.status[0].ok
    assert swept.status[1].flags == [js.StatusFlag.SOLVER] and swept.status[1].value > 1e-12
    assert swept.solver["density_iterations_max"][0] > 2


# ----------------------------------------------------------------------------- gradients


@pytest.fixture(scope="module")
def unrolled_dam():
    """The dam break at a/8 in float64 from its state at t = 0.1 s, with a fixed number of
    iterations per solve (a loop that reverse-mode differentiation can go through) and a fixed
    step. The solves' masks (a particle compressed or not, under pressure or free) make the
    step a piecewise smooth function of the state; on the start's lattice every interior
    particle sits on the switch (ρ = ρ0 exactly), a moving state sits off them."""
    scene = js.scenes.dam_break(dx=1 / 8, scheme="dfsph", dtype=np.float64)
    moved = js.simulate(scene, t_end=0.1, n_frames=2).state
    scene = scene.replace(state=moved, model=scene.model.replace(solver_iterations=30),
                          params=scene.params.replace(dt=2e-3))
    return scene


def _mean_fluid_x(scene, params=None, state=None, n_steps=20):
    traj = js.rollout(scene, params, n_steps=n_steps, save_every=5, state=state)
    fluid = jnp.asarray(scene.state.kind) == js.FLUID
    return jnp.sum(jnp.where(fluid[:, None], traj.x[-1], 0.0) * jnp.array([1.0, 0.3])) / jnp.sum(fluid), traj


@pytest.mark.slow
def test_unrolled_solves_differentiate_like_central_differences_in_alpha(unrolled_dam):
    scene = unrolled_dam

    def loss(alpha):
        return _mean_fluid_x(scene, scene.params.replace(alpha=alpha))[0]

    alpha = jnp.float64(float(scene.params.alpha))
    value, grad = jax.value_and_grad(loss)(alpha)
    _, traj = _mean_fluid_x(scene)
    assert int(traj.status) == 0
    # Central differences closer than the nearest switch of a solve's mask (about 1e-4·α here).
    eps = 1e-5 * float(alpha)
    fd = (loss(alpha + eps) - loss(alpha - eps)) / (2 * eps)
    print(f"d(loss)/d(alpha): {float(grad):.6e}, central differences {float(fd):.6e}")
    assert abs(float(grad)) > 1e-6
    assert float(grad) == pytest.approx(float(fd), rel=1e-4)


@pytest.mark.slow
def test_unrolled_solves_differentiate_like_central_differences_in_the_start(unrolled_dam):
    scene = unrolled_dam
    fluid = np.asarray(scene.state.kind) == js.FLUID
    direction = np.where(fluid[:, None], np.random.default_rng(1).normal(size=scene.state.x.shape), 0.0) * 1e-3

    def loss(shift):
        return _mean_fluid_x(scene, state=scene.state.replace(x=jnp.asarray(scene.state.x) + shift * direction))[0]

    grad = jax.grad(loss)(jnp.float64(0.0))
    # Shifts of 1e-9 m: a mask of the solves switches within 1e-7 m of this state.
    fd = (loss(1e-6) - loss(-1e-6)) / 2e-6
    print(f"d(loss)/d(shift): {float(grad):.6e}, central differences {float(fd):.6e}")
    assert abs(float(grad)) > 1e-8
    assert float(grad) == pytest.approx(float(fd), rel=1e-4)


def test_solver_iterations_is_checked():
    with pytest.raises(js.ConfigError, match="Model.solver_iterations: must be an integer >= 0, got -1"):
        js.Model(density="summation", scheme="dfsph", solver_iterations=-1)
    with pytest.raises(js.ConfigError, match="Model.solver_iterations: a fixed iteration count is for scheme 'dfsph'"):
        js.Model(solver_iterations=5)


# ----------------------------------------------------------------------------- implicit gradients


@pytest.fixture(scope="module")
def tight_tank():
    """The DFSPH tank at H/8 in float64 with its solves iterated to the rounding level: one step
    from the lattice leaves every particle the density solve puts under pressure on ρ0 (the
    divergence solve takes none), so the forward is the solution the implicit derivative
    differentiates."""
    scene = js.scenes.hydrostatic_tank(nx=8, scheme="dfsph", dtype=np.float64)
    params = scene.params.replace(dt=2e-3, solver_tolerance=1e-13, divergence_tolerance=1e-12, max_iterations=5000)
    return scene.replace(params=params)


def _shifted_mean(scene, n_steps):
    fluid = np.asarray(scene.state.kind) == js.FLUID
    direction = np.where(fluid[:, None], np.random.default_rng(1).normal(size=scene.state.x.shape), 0.0) * 1e-3

    def loss(shift):
        state = scene.state.replace(x=jnp.asarray(scene.state.x) + shift * direction)
        x = js.rollout(scene, n_steps=n_steps, save_every=n_steps, state=state, validate=False).x[-1]
        return jnp.sum(jnp.where(fluid[:, None], x, 0.0) * jnp.array([1.0, 0.3])) / np.sum(fluid)

    return loss


@pytest.mark.slow
def test_implicit_gradient_equals_central_differences_and_the_unrolled_one(tight_tank):
    """`jax.grad` through the while-loop solves (implicit differentiation on the particles under
    pressure, `lax.custom_linear_solve`) against central differences of the same forward and
    against the unrolled gradient of 300 fixed iterations."""
    loss = _shifted_mean(tight_tank, 1)
    implicit = float(jax.grad(loss)(jnp.float64(0.0)))
    fd = float((loss(1e-5) - loss(-1e-5)) / 2e-5)
    unrolled_scene = tight_tank.replace(model=tight_tank.model.replace(solver_iterations=300))
    unrolled = float(jax.grad(_shifted_mean(unrolled_scene, 1))(jnp.float64(0.0)))
    print(f"implicit {implicit:.10e}, unrolled {unrolled:.10e}, central differences {fd:.10e}")
    assert abs(fd) > 1e-6
    assert implicit == pytest.approx(fd, rel=1e-6)
    assert implicit == pytest.approx(unrolled, rel=1e-6)


@pytest.mark.slow
def test_implicit_reverse_mode_is_the_transpose_of_its_tangents(small_dam64):
    """Over 10 steps of the moving dam break, where the solves leave particles under pressure
    below ρ0: the reverse pass (the adjoint solves of `custom_linear_solve`'s transpose) gives
    the same directional derivative as the forward-mode tangent."""
    moved = js.simulate(small_dam64, t_end=0.1, n_frames=2).state
    scene = small_dam64.replace(state=moved, params=small_dam64.params.replace(dt=2e-3))
    loss = _shifted_mean(scene, 10)
    reverse = float(jax.grad(loss)(jnp.float64(0.0)))
    forward = float(jax.jvp(loss, (jnp.float64(0.0),), (jnp.float64(1.0),))[1])
    print(f"reverse {reverse:.12e}, forward {forward:.12e}")
    assert abs(forward) > 1e-8
    assert reverse == pytest.approx(forward, rel=1e-9)
