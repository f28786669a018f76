"""Surface tension: the colour-field CSF and cohesion forces, the capillary time step, and the
droplet scenes (Laplace pressure, Rayleigh oscillation, square-to-circle relaxation)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsph as js
from jaxsph.timestep import stable_dt
from conftest import term_acceleration


def _start(scene):
    sim = js.make_simulation(scene)
    s, params = sim.prepare(scene.state, scene.params)
    return s, params, sim.allocate(s.x)


def _surface_acc(model, scene):
    """Acceleration of the surface-tension term alone (the state is at rest and at ρ0)."""
    return term_acceleration(scene.replace(model=model), surface_tension="none"), np.asarray(scene.state.x)


@pytest.mark.parametrize("name", ["csf", "cohesion"])
def test_surface_force_pulls_the_surface_in_and_spares_the_interior(name):
    scene = js.scenes.droplet(nx=12, dtype=np.float64, sigma=1.0)
    acc, x = _surface_acc(scene.model.replace(surface_tension=name), scene)
    r = np.hypot(x[:, 0], x[:, 1])
    radial = np.sum(acc * x, axis=1) / np.maximum(r, 1e-12)
    h = float(scene.params.h)
    interior = r < scene.meta["radius"] - h - scene.meta["dx"]
    assert np.max(np.abs(acc[interior])) < 1e-9 * np.max(np.abs(acc))
    outer = r > scene.meta["radius"] - scene.meta["dx"]
    # The lattice outline has small notches where the curvature, and so the CSF force,
    # turns outward; the net force and most particles point in.
    assert np.sum(radial[outer]) < 0
    assert np.mean(radial[outer] < 0) > 0.85


@pytest.fixture(scope="module")
def resting_drop():
    scene = js.scenes.droplet(nx=15, nu=0.05)
    # Frames every 0.02 s sample the drop's acoustic breathing (period about 0.1 s) densely
    # enough for the time average not to alias it.
    return scene, js.simulate(scene, t_end=5.0, n_frames=251)


def test_csf_force_integrates_to_sigma_over_r(resting_drop):
    """Σ_a m_a a_a·(−r̂) over the relaxed drop = σκ × perimeter = 2πσ for a 2D drop (within 10 %).

    On the lattice-cut start the staircase outline's corners carry curvatures of either sign
    (κ spread 1.5/R), so the force is taken on the drop once it has rounded off.
    """
    scene, res = resting_drop
    x = np.asarray(res.frames.x[-1], np.float64)
    x = x - x.mean(axis=0)
    state = scene.state.replace(x=x, v=np.zeros_like(x), rho=np.asarray(res.frames.rho[-1], np.float64),
                                m=np.asarray(scene.state.m, np.float64))
    acc, x = _surface_acc(scene.model, scene.replace(state=state, params=scene.params.astype(np.float64)))
    r = np.hypot(x[:, 0], x[:, 1])
    inward = -np.sum(acc * x, axis=1) / np.maximum(r, 1e-12)
    total = np.sum(np.asarray(scene.state.m, np.float64) * inward)
    print(f"inward CSF force / (2πσ) = {total / (2 * math.pi):.3f}")
    assert total / (2 * math.pi) == pytest.approx(1.0, rel=0.1)


def _inner_pressure(scene, res, start=0.5):
    values = []
    for x, p in zip(res.frames.x, res.frames.p):
        r = np.hypot(*(x - x.mean(axis=0)).T)
        values.append(p[r < 0.5 * scene.meta["radius"]].mean())
    values = np.asarray(values)
    return values[int(start * len(values)):].mean()


def test_resting_drop_stays_round_and_whole(resting_drop):
    scene, res = resting_drop
    assert res.status.ok
    x = res.frames.x[-1]
    r = np.hypot(*(x - x.mean(axis=0)).T)
    assert r.max() < 1.05 * scene.meta["radius"]
    assert js.scenes.circularity(x) > 0.9
    assert _inner_pressure(scene, res) > 0


def test_resting_drop_laplace_pressure(resting_drop):
    scene, res = resting_drop
    ratio = _inner_pressure(scene, res) / scene.meta["laplace_pressure"]
    print(f"resting drop: inner pressure / (σ/R) = {ratio:.3f}")
    assert ratio == pytest.approx(1.0, rel=0.1)


@pytest.fixture(scope="module")
def oscillating_drop():
    scene = js.scenes.droplet(nx=15, nu=0.05, amplitude=0.1)
    res = js.simulate(scene, t_end=6.0, n_frames=241)
    return scene, res, js.scenes.deformation(res.frames.x)


def test_oscillating_drop_amplitude_decays_with_viscosity(oscillating_drop):
    scene, res, d = oscillating_drop
    assert res.status.ok
    t = res.frames.t
    period = 2 * math.pi / scene.meta["rayleigh_omega"]
    first = np.max(np.abs(d[t < period]))
    last = np.max(np.abs(d[t > t[-1] - period]))
    print(f"deformation amplitude: first period {first:.4f}, last {last:.4f}")
    assert last < 0.9 * first


def test_oscillating_drop_period_matches_rayleigh(oscillating_drop):
    scene, res, d = oscillating_drop
    ratio = js.scenes.oscillation_period(res.frames.t, d) / (2 * math.pi / scene.meta["rayleigh_omega"])
    print(f"mode-2 period / Rayleigh = {ratio:.3f}")
    assert ratio == pytest.approx(1.0, rel=0.1)


@pytest.mark.slow
def test_inviscid_drop_oscillates_for_three_periods_at_rayleigh_period():
    """ν = 0: only the scheme's stabilisation (δ⁺ shifting, α = 0.05) damps the drop."""
    scene = js.scenes.droplet(nx=15, nu=0.0, amplitude=0.1)
    assert float(scene.params.nu) == 0.0 and scene.model.time_step == "adaptive"
    period = 2 * math.pi / scene.meta["rayleigh_omega"]
    res = js.simulate(scene, t_end=3 * period, n_frames=121)
    assert res.status.ok and res.frames.t[-1] == pytest.approx(3 * period)
    d = js.scenes.deformation(res.frames.x)
    ratio = js.scenes.oscillation_period(res.frames.t, d) / period
    print(f"inviscid mode-2 period / Rayleigh = {ratio:.3f}, dt {res.dt_min:.2e}-{res.dt_max:.2e}")
    assert ratio == pytest.approx(1.0, rel=0.03)
    assert np.max(np.abs(d[res.frames.t > 2 * period])) > 0.5 * np.max(np.abs(d[res.frames.t < period]))


def test_rayleigh_frequency_formula():
    assert js.scenes.rayleigh_frequency(1.0, 1.0, 1.0) == pytest.approx(math.sqrt(6.0))
    assert js.scenes.rayleigh_frequency(2.0, 1.0, 1.0, mode=3) == pytest.approx(math.sqrt(48.0))
    assert js.scenes.rayleigh_frequency(1.0, 1.0, 1.0, dim=3) == pytest.approx(math.sqrt(8.0))


def test_shape_measures():
    theta = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    disc = np.concatenate([r * np.stack([np.cos(theta), np.sin(theta)], 1) for r in np.linspace(0.1, 1, 10)])
    assert js.scenes.circularity(disc) == pytest.approx(1.0, abs=0.01)
    square = js.scenes.square_droplet(nx=20).state.x
    assert js.scenes.circularity(square) == pytest.approx(math.pi / 4, abs=0.02)
    assert js.scenes.deformation(disc * [1.1, 1.0]) == pytest.approx((1.21 - 1) / 2.21, rel=1e-6)
    t = np.linspace(0.0, 10.0, 501)
    assert js.scenes.oscillation_period(t, 0.1 * np.sin(2 * np.pi * t / 2.5)) == pytest.approx(2.5, rel=1e-3)


@pytest.fixture(scope="module")
def square():
    scene = js.scenes.square_droplet(nx=15)
    res = js.simulate(scene, t_end=2.0, n_frames=21, throw=False)
    return scene, res, np.array([js.scenes.circularity(x) for x in res.frames.x])


def test_square_droplet_rounds_off(square):
    _, res, circ = square
    print("square droplet circularity:", np.round(circ, 3))
    assert circ[0] == pytest.approx(math.pi / 4, abs=0.02)
    assert np.max(circ) > 0.97


def test_square_droplet_stays_round(square):
    _, res, circ = square
    assert res.status.ok
    assert np.all(circ[5:] > 0.97)


def test_capillary_limit_joins_the_time_step():
    scene = js.scenes.droplet(nx=10, dtype=np.float64, sigma=5000.0)
    s, params, _ = _start(scene)
    zero = jnp.zeros_like(s.v)
    with_st = float(stable_dt(scene.model, params, s.rho, s.v, zero, s.kind))
    without = float(stable_dt(scene.model.replace(surface_tension="cohesion"), params, s.rho, s.v, zero, s.kind))
    h = float(params.h)
    capillary = 0.25 * math.sqrt(1.0 * h**3 / (2 * math.pi * 5000.0))
    assert with_st == pytest.approx(min(without, capillary))
    assert with_st < without


def test_model_without_surface_tension_compiles_fewer_ops():
    scene = js.scenes.droplet(nx=8, dtype=np.float64)
    s, params, nbrs = _start(scene)

    def flops(model):
        rhs = js.make_simulation(scene.replace(model=model)).rhs
        f = jax.jit(lambda x: rhs(x, s.v, s.rho, s.m, s.kind, nbrs.idx, params).acc)
        return f.lower(s.x).compile().cost_analysis()["flops"]

    none = flops(scene.model.replace(surface_tension="none"))
    assert none < flops(scene.model)
    assert none < flops(scene.model.replace(surface_tension="cohesion"))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["csf", "cohesion"])
def test_gradient_of_deformation_wrt_sigma_matches_finite_difference(name):
    scene = js.scenes.droplet(nx=8, dtype=np.float64, nu=0.05, amplitude=0.2, sigma=1.0)
    scene = scene.replace(model=scene.model.replace(surface_tension=name))
    params = scene.params.replace(dt=2e-3)

    def loss(sigma):
        traj = js.rollout(scene, params.replace(sigma=sigma), n_steps=100, save_every=50)
        x = traj.x[-1]
        d = x - jnp.mean(x, axis=0)
        ixx, iyy = jnp.mean(d[:, 0] ** 2), jnp.mean(d[:, 1] ** 2)
        return (ixx - iyy) / (ixx + iyy)

    sigma = jnp.asarray(1.0)
    grad = float(jax.grad(loss)(sigma))
    # The stabilisation's switches (Monaghan's viscosity acts on approaching pairs only, the
    # δ⁺ shift on the largest speed) put kinks in the loss; with the cohesion force one lies
    # within 1e-4 of σ = 1, so the difference is taken over a step that does not straddle it.
    eps = 1e-5
    fd = (float(loss(sigma + eps)) - float(loss(sigma - eps))) / (2 * eps)
    print(f"{name}: d deformation / d sigma = {grad:.6g}, central difference {fd:.6g}")
    assert np.isfinite(grad) and grad != 0
    assert grad == pytest.approx(fd, rel=1e-3)


def test_droplet_scene_errors():
    with pytest.raises(js.ConfigError, match="droplet: needs a 2D model with surface tension"):
        js.scenes.droplet(model=js.Model(dim=2))
    with pytest.raises(js.ConfigError, match="square_droplet: nx must be an integer >= 4"):
        js.scenes.square_droplet(nx=2)
    scene = js.scenes.droplet(nx=6)
    with pytest.raises(js.ConfigError, match="Params.sigma: must be >= 0"):
        js.simulate(scene.replace(params=scene.params.replace(sigma=-1.0)), 0.1)
