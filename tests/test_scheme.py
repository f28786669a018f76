"""The scheme's robustness: stabilisation apart from physical viscosity, δ⁺-SPH shifting,
walls that never pull, one mass per particle, and the low-noise Taylor–Green run."""


import jax.numpy as jnp
import numpy as np
import pytest

import jaxsph as js
from jaxsph import density as density_lib
from jaxsph.kernels import get_kernel
from jaxsph.scenes.taylor_green import taylor_green_velocity
from conftest import rhs_at_start


# ----------------------------------------------------------------------------- stabilisation


def test_artificial_viscosity_adds_to_the_physical_one():
    """viscosity="morris" with artificial_viscosity="monaghan" is the sum of the two terms."""
    scene = js.scenes.dam_break(dx=1 / 8, dtype=np.float64)
    rng = np.random.default_rng(0)
    fluid = np.asarray(scene.state.kind) == js.FLUID
    v = np.where(fluid[:, None], rng.normal(size=scene.state.v.shape), 0.0)
    scene = scene.replace(state=scene.state.replace(v=v))
    params = scene.params.replace(nu=1e-2, alpha=0.1)
    base = scene.model.replace(viscosity="none", artificial_viscosity="none")
    none = np.asarray(rhs_at_start(scene, base, params).acc)
    morris = np.asarray(rhs_at_start(scene, base.replace(viscosity="morris"), params).acc) - none
    monaghan = np.asarray(rhs_at_start(scene, base.replace(artificial_viscosity="monaghan"), params).acc) - none
    both = np.asarray(rhs_at_start(scene, base.replace(viscosity="morris", artificial_viscosity="monaghan"), params).acc)
    assert np.abs(morris).max() > 1e-3 and np.abs(monaghan).max() > 1e-3
    np.testing.assert_allclose(both, none + morris + monaghan, rtol=1e-10, atol=1e-10)


def test_free_surface_scenes_keep_their_stabilisation_under_a_physical_viscosity():
    model = js.scenes.dam_break(dx=1 / 8).model
    assert model.viscosity == "none" and model.artificial_viscosity == "monaghan"
    assert model.replace(viscosity="morris").artificial_viscosity == "monaghan"


def test_stabilisation_choices_are_checked():
    with pytest.raises(js.ConfigError, match=r"Model.artificial_viscosity: unknown option 'morris'; valid options "
                                             r"are \['none', 'monaghan', 'simplified'\]"):
        js.Model(artificial_viscosity="morris")
    with pytest.raises(js.ConfigError, match="Model.artificial_viscosity: 'monaghan' is added to a physical "
                                             "viscosity, but viscosity='simplified'"):
        js.Model(viscosity="simplified", artificial_viscosity="monaghan")
    with pytest.raises(js.ConfigError, match=r"Model.particle_shifting: unknown option 'lind'; valid options are "
                                             r"\['fickian', 'delta_plus'\]"):
        js.Model(particle_shifting="lind")
    assert js.Model(particle_shifting=True) == js.Model(particle_shifting="fickian")
    assert js.Model().time_step == "adaptive"


# ----------------------------------------------------------------------------- δ⁺ shifting


def test_smallest_eigenvalue_in_closed_form():
    rng = np.random.default_rng(1)
    for d in (1, 2, 3):
        a = rng.normal(size=(50, d, d))
        a = a + np.swapaxes(a, 1, 2)
        expected = np.linalg.eigvalsh(a)[:, 0]
        np.testing.assert_allclose(np.asarray(density_lib.smallest_eigenvalue(jnp.asarray(a))), expected,
                                   rtol=1e-9, atol=1e-9)
    eye = jnp.broadcast_to(jnp.eye(3), (2, 3, 3))
    np.testing.assert_allclose(np.asarray(density_lib.smallest_eigenvalue(eye)), 1.0)


def _block_gradient(x, dx=0.1, h_over_dx=3.0, surface=True):
    """δ⁺ concentration gradient and λ of a free block of particles (no walls, no periodicity)."""
    n = len(x)
    h = h_over_dx * dx
    kernel = get_kernel("wendland_c2", 2)
    x = jnp.asarray(x)
    dxv = x[:, None, :] - x[None, :, :]
    r = jnp.sqrt(jnp.sum(dxv * dxv, axis=-1))
    within = (r < h) & ~jnp.eye(n, dtype=bool)
    idx = jnp.where(within, jnp.arange(n)[None, :], n)
    pairs = js.neighbors.pair_geometry(lambda a, b: a - b, x, idx, h)
    f = jnp.where(pairs.mask, kernel.dw_dr_over_r(pairs.r, h), 0.0)
    w = jnp.where(pairs.mask, kernel.w(pairs.r, h), 0.0)
    m = jnp.full(n, 1000.0 * dx * dx)
    rho = jnp.full(n, 1000.0)
    grad = density_lib.delta_plus_gradient(pairs, pairs.dx * f, w, m, rho, kernel, h, surface)
    return np.asarray(grad)


def test_delta_plus_shift_vanishes_on_a_lattice_and_spares_the_free_surface():
    """Inside an even lattice the shift is zero; a particle pushed off its site is moved back
    towards it; particles on the block's free surface are not shifted across it."""
    dx = 0.1
    x = js.scenes.lattice(np.zeros(2), np.ones(2) * 2.0, dx)
    grad = _block_gradient(x)
    centre = np.all(np.abs(x - 1.0) < 0.5, axis=1)
    assert np.abs(grad[centre]).max() < 1e-8 * 1.0 / dx
    # The bottom row, away from the corners: without the surface treatment the shift −∇C̃
    # would carry it out of the block (down); with it, not at all.
    rows = (x[:, 1] < dx) & (np.abs(x[:, 0] - 1.0) < 0.5)
    bare = _block_gradient(x, surface=False)
    assert np.all(-bare[rows, 1] < -0.05 / dx)
    assert np.abs(grad[rows, 1]).max() <= 1e-9 * np.abs(bare[rows, 1]).max()

    i = int(np.flatnonzero(centre)[0])
    moved = x.copy()
    moved[i, 0] += 0.2 * dx
    g = _block_gradient(moved)[i]
    # −∇C̃ (the shift direction) points back towards the site the particle left.
    assert -g[0] < 0 and abs(g[1]) < 0.1 * abs(g[0])


# ----------------------------------------------------------------------------- walls


def test_walls_that_cannot_pull_floor_the_fluid_wall_pressure_pairs():
    """With ``wall_suction=False`` a fluid particle in tension next to a wall is not drawn
    into it: each fluid–wall pair of the pressure gradient pushes the fluid particle away
    from the wall particle or does nothing; with suction the same pairs pull."""
    scene = js.scenes.hydrostatic_tank(nx=8, dtype=np.float64)
    kind = np.asarray(scene.state.kind)
    pd = js.make_simulation(scene).pair_data(scene.state.x)
    pairs = pd.pairs
    m = jnp.asarray(scene.state.m)
    rho = jnp.full(len(kind), 0.98 * float(scene.params.rho0))
    p = js.eos.pressure(scene.model.eos, rho, scene.params)  # tension everywhere
    wall_pair = (np.asarray(js.neighbors.gather(jnp.asarray(kind == js.WALL), pairs.idx))
                 & (kind == js.FLUID)[:, None] & (np.asarray(pd.f_ab) != 0))
    assert wall_pair.sum() > 50
    for push_only, pulls in ((None, True), (jnp.asarray(wall_pair), False)):
        terms = js.forces.pressure_pairs(pairs, pd.grad_w, m, rho, p, push_only)
        outward = np.asarray(terms.dot(pairs.dx))[wall_pair]  # along x_a − x_wall
        if pulls:
            assert np.all(outward < 0)
        else:
            assert np.all(outward >= 0)


@pytest.mark.slow
def test_a_soft_sweep_member_stays_inside_its_tank():
    """The member of the README's sweep that lost its top-left particle through the left wall
    (ν = 1e-4 with Morris, stiffness 4.6e4 Pa, c0 = 2.9 sqrt(2gH)) runs to t = 2 s with every
    particle inside: the adaptive step and the walls that never pull hold it. (Its splash
    off the far wall rises above the default tank's 2 column heights: the tank is taller.)"""
    scene = js.scenes.dam_break(dx=1 / 15, tank_height=8.0)
    scene = scene.replace(model=scene.model.replace(viscosity="morris"),
                          params=scene.params.replace(nu=1e-4, stiffness=4.6e4))
    res = js.simulate(scene, t_end=2.0, n_frames=21)
    assert res.status.ok
    x = res.frames.x[:, res.kind == js.FLUID]
    assert np.all(x >= np.asarray(scene.domain.lower)) and np.all(x <= np.asarray(scene.domain.upper))


@pytest.mark.slow
def test_dam_break_sweep_over_viscosity_and_sound_speed_holds_in_every_member():
    """dx = a/15, Morris ν ∈ geomspace(1e-6, 1e-2, 4) × c0 ∈ {5, 10, 20, 40} sqrt(2gH), to
    T = 8 (through the far-wall impact and the returning wave): every member ok, every fluid
    particle inside the tank at every frame, and for c0 >= 10 sqrt(2gH) the fluid's mean
    |ρ/ρ0 − 1| at most 1 % at every frame."""
    dam = js.scenes.dam_break(dx=1 / 15)
    dam = dam.replace(model=dam.model.replace(viscosity="morris"))
    c_ref = np.sqrt(2 * 9.81 * dam.meta["column_height"])
    factors = [5.0, 10.0, 20.0, 40.0]
    stiffness = [float(dam.params.rho0) * (f * c_ref) ** 2 / 7.0 for f in factors]
    nus = list(np.geomspace(1e-6, 1e-2, 4))
    sw = js.sweep(dam, t_end=8 * dam.meta["time_scale"], n_frames=41, nu=nus, stiffness=stiffness)
    fluid = np.asarray(dam.state.kind) == js.FLUID
    lower, upper = np.asarray(dam.domain.lower), np.asarray(dam.domain.upper)
    assert [s.message for s in sw.status] == ["ok"] * 16
    for b in range(16):
        x = np.asarray(sw.frames.x[b])[:, fluid]
        assert np.all(x >= lower) and np.all(x <= upper)
        if factors[b % 4] >= 10.0:
            rho = np.asarray(sw.frames.rho[b])[:, fluid]
            assert np.abs(rho / float(dam.params.rho0) - 1.0).mean(axis=1).max() <= 0.01


# ----------------------------------------------------------------------------- scenes


@pytest.mark.parametrize("factory", ["taylor_green", "poiseuille", "couette", "hydrostatic_tank",
                                     "lid_driven_cavity", "dam_break", "droplet", "square_droplet"])
def test_every_scene_gives_every_particle_one_mass(factory):
    scene = getattr(js.scenes, factory)()
    m = np.asarray(scene.state.m)
    dim = scene.model.dim
    np.testing.assert_allclose(m, float(scene.params.rho0) * scene.meta["dx"] ** dim, rtol=1e-6)


def test_taylor_green_starts_with_its_exact_pressure():
    scene = js.scenes.taylor_green(nx=20, dtype=np.float64)
    assert scene.model.density == "continuity"
    p = np.asarray(js.eos.pressure(scene.model.eos, jnp.asarray(scene.state.rho), scene.params))
    exact = js.scenes.taylor_green_pressure(np.asarray(scene.state.x), 0.0, 100.0)
    np.testing.assert_allclose(p, exact, atol=1e-10)


def test_dam_break_tank_height_and_far_wall_probes():
    scene = js.scenes.dam_break(dx=1 / 8, column_width=2.0, column_height=1.0, tank_length=5.366, tank_height=3.0)
    assert scene.domain.upper == (5.366, 3.0)
    probes = scene.meta["pressure_probes"]
    np.testing.assert_allclose(probes[:, 0], 5.366)
    np.testing.assert_allclose(probes[:, 1], [0.1, 0.2, 0.3, 0.4, 0.5])
    with pytest.raises(js.ConfigError, match="dam_break: tank_height must be >= column_height, got 0.5"):
        js.scenes.dam_break(dx=1 / 8, column_height=1.0, tank_height=0.5)


# ----------------------------------------------------------------------------- Taylor–Green


def _decay_errors(res, reynolds=100.0):
    """PySPH's Taylor–Green measures per frame: L∞ of the max-speed decay and L1 of |v|."""
    linf, l1 = [], []
    for t, x, v in zip(res.frames.t, res.frames.x, res.frames.v):
        exact = np.linalg.norm(taylor_green_velocity(np.asarray(x), float(t), reynolds), axis=1)
        speed = np.linalg.norm(np.asarray(v), axis=1)
        u_max = np.exp(-8.0 * np.pi**2 * t / reynolds)
        linf.append(abs(speed.max() - u_max) / u_max)
        l1.append(np.mean(np.abs(speed - exact)) / exact.max())
    return max(linf), max(l1)


@pytest.fixture(scope="module")
def taylor_green_default_nx50():
    return js.simulate(js.scenes.taylor_green(nx=50), t_end=1.0, n_frames=21)


@pytest.mark.slow
def test_default_taylor_green_beats_edac_over_the_whole_run(taylor_green_default_nx50):
    """Re = 100, nx = 50, 21 frames to t = 1: the δ⁺-SPH default stays within PySPH's EDAC
    numbers on the same case (L∞ 0.049, L1 0.088 over the run), with no burst."""
    linf, l1 = _decay_errors(taylor_green_default_nx50)
    assert linf <= 0.049 and l1 <= 0.088


@pytest.mark.slow
def test_default_taylor_green_meets_the_low_noise_target(taylor_green_default_nx50):
    """nx = 50: L∞ of the max-speed decay ≤ 0.02 and L1 of |v| ≤ 0.03 over the whole run."""
    linf, l1 = _decay_errors(taylor_green_default_nx50)
    print(f"Taylor-Green nx = 50 over the run: L-inf {linf:.4f}, L1 {l1:.4f}")
    assert linf <= 0.02 and l1 <= 0.03


def test_the_normalised_morris_viscosity_converges_on_a_disordered_particle_set():
    """On the Taylor–Green field over a lattice jittered by ±0.2 dx, the mean of the viscous
    term against the exact ν∇²v = −8π²νv: Morris's form keeps a bias of the disorder, the
    normalised one's error falls at an order above 1 and stays below Morris's."""
    from jaxsph import forces

    errors = {"morris": [], "normalised": []}
    for nx in (50, 100):
        scene = js.scenes.taylor_green(nx=nx, jitter=0.2)
        sim = js.make_simulation(scene)
        state, params = sim.prepare(scene.state, scene.params)
        d = sim.pair_data(state.x)
        exact = -8 * np.pi**2 * float(params.nu) * np.asarray(state.v, float)
        norm = forces.morris_normaliser(d.pairs, d.f_ab, state.m, state.rho, params)
        forms = {"morris": forces.morris_pairs(d.pairs, d.f_ab, state.m, state.rho, state.v, params),
                 "normalised": forces.normalised_morris_pairs(d.pairs, d.f_ab, state.m, state.rho, state.v,
                                                              params, norm)}
        for name, pairs in forms.items():
            acc = np.asarray(forces.sum_pairs(pairs), float)
            errors[name].append(abs(1.0 - np.sum(acc * exact) / np.sum(exact * exact)))
    morris, normalised = errors["morris"], errors["normalised"]
    print(f"mean viscous error, nx = 50, 100: Morris {morris}, normalised {normalised}")
    assert normalised[0] < morris[0] and normalised[1] < morris[1]
    assert np.log2(normalised[0] / normalised[1]) > 1.0 and normalised[1] < 0.004


def test_shifting_adds_no_kinetic_energy_to_an_inviscid_vortex():
    """Without viscosity the Taylor–Green vortex keeps its kinetic energy; the scheme's δ-SPH
    diffusion may only take some away. Counting the δ⁺ shift's divergence as a compression
    of the density made the vortex gain 2 % by t = 0.15 at nx = 50."""
    scene = js.scenes.taylor_green(nx=50)
    scene = scene.replace(params=scene.params.replace(nu=0.0))
    res = js.simulate(scene, t_end=0.15, n_frames=2)
    ratio = float(np.mean(np.sum(np.asarray(res.frames.v[-1], float) ** 2, axis=1))) / 0.5
    print(f"inviscid Taylor-Green, E(0.15)/E(0) = {ratio:.5f}")
    assert 0.98 < ratio <= 1.0


def test_the_density_rate_takes_the_velocity_the_model_names():
    """``density_velocity="fluid"`` (the Taylor–Green default): the continuity rate is the
    fluid velocity's whatever the particles move with; ``"moving"``: the shift's divergence
    enters it. An unknown option is refused."""
    scene = js.scenes.taylor_green(nx=16)
    rates = {}
    for name in ("fluid", "moving"):
        sim = js.make_simulation(scene.replace(model=scene.model.replace(density_velocity=name)))
        state, params = sim.prepare(scene.state, scene.params)
        nbrs = sim.allocate(state.x)
        args = (state.x, state.v, state.rho, state.m, state.kind, nbrs.idx, params)
        spread = 0.3 * jnp.sin(2 * np.pi * state.x)  # a shift with a divergence
        rates[name] = [np.asarray(sim.rhs(*args, 0.0, v_move).drho) for v_move in (None, state.v + spread)]
    assert scene.model.density_velocity == "fluid"
    still, shifted = rates["fluid"]
    np.testing.assert_array_equal(shifted, still)
    assert float(np.max(np.abs(still))) > 0
    np.testing.assert_array_equal(rates["moving"][0], still)
    assert float(np.max(np.abs(rates["moving"][1] - still))) > 0.1 * float(np.max(np.abs(still)))
    with pytest.raises(js.ConfigError, match=r"Model.density_velocity: unknown option 'lagrangian'; valid options "
                                             r"are \['moving', 'fluid'\]"):
        js.Model(density_velocity="lagrangian")


@pytest.mark.slow
def test_a_jittered_taylor_green_start_runs_alike_in_float32_and_float64():
    """From a lattice jittered by ±0.01 dx both precisions meet the low-noise target at nx = 50
    and agree: the run no longer rests on float32's rounding to seed its disorder."""
    errors = {}
    for dtype in (np.float32, np.float64):
        res = js.simulate(js.scenes.taylor_green(nx=50, jitter=0.01, dtype=dtype), t_end=1.0, n_frames=21)
        errors[dtype] = _decay_errors(res)
    print(f"jittered Taylor-Green nx = 50 (L-inf, L1): float32 {errors[np.float32]}, float64 {errors[np.float64]}")
    for linf, l1 in errors.values():
        assert linf <= 0.02 and l1 <= 0.03
    (a, b), (c, d) = errors.values()
    assert abs(a - c) <= 0.1 * max(a, c) and abs(b - d) <= 0.1 * max(b, d)
    with pytest.raises(js.ConfigError, match=r"taylor_green: jitter must be in \[0, 1\) and finite, got 1.0"):
        js.scenes.taylor_green(jitter=1.0)


@pytest.fixture(scope="module")
def taylor_green_default_ladder(taylor_green_default_nx50):
    """The default model at nx = 25, 50 and 100, 21 frames to t = 1 (nx = 50 shared)."""
    runs = {50: taylor_green_default_nx50}
    for nx in (25, 100):
        runs[nx] = js.simulate(js.scenes.taylor_green(nx=nx), t_end=1.0, n_frames=21)
    return runs


@pytest.mark.slow
def test_taylor_green_velocity_error_converges(taylor_green_default_ladder):
    """The velocity L2 error at t = 0.5 falls with resolution over nx = 25, 50, 100, at an
    observed order above 0.5 (a guard at mid-run; the target, 1.5 at t = 1, is the test below)."""
    errors = []
    for nx, res in sorted(taylor_green_default_ladder.items()):
        k = int(np.flatnonzero(np.isclose(res.frames.t, 0.5))[0])
        errors.append(res.scene.meta["velocity_error"](res.frames.x[k], res.frames.v[k], 0.5))
    order = -np.polyfit(np.log([25, 50, 100]), np.log(errors), 1)[0]
    print(f"TGV velocity L2 errors at t = 0.5 {errors}, fitted order {order:.2f}")
    assert errors[0] > errors[1] > errors[2]
    assert order > 0.5


@pytest.mark.slow
def test_default_taylor_green_meets_the_low_noise_target_at_nx100(taylor_green_default_ladder):
    """nx = 100: L∞ ≤ 0.01 and L1 ≤ 0.02 over the whole run."""
    linf, l1 = _decay_errors(taylor_green_default_ladder[100])
    print(f"Taylor-Green nx = 100 over the run: L-inf {linf:.4f}, L1 {l1:.4f}")
    assert linf <= 0.01 and l1 <= 0.02


@pytest.mark.slow
def test_default_taylor_green_velocity_error_falls_at_order_one_and_a_half(taylor_green_default_ladder):
    errors = []
    for nx, res in sorted(taylor_green_default_ladder.items()):
        sc = res.scene
        errors.append(sc.meta["velocity_error"](res.frames.x[-1], res.frames.v[-1], float(res.frames.t[-1])))
    order = -np.polyfit(np.log([25, 50, 100]), np.log(errors), 1)[0]
    print(f"Taylor-Green velocity L2 at t = 1: {errors}, observed order {order:.2f}")
    assert errors[0] > errors[1] > errors[2] and order >= 1.5
