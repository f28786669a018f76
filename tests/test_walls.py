"""Walls (Adami, Hu & Adams 2012), δ-SPH density diffusion, and the wall-bounded scenes against
their series solutions, hydrostatics, Ghia et al. (1982) and Martin & Moyce (1952)."""

import csv
import dataclasses
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsph as js
from jaxsph import density as density_lib
from jaxsph.kernels import get_kernel
from jaxsph.model import kind_block
from jaxsph.scenes import read_table

from conftest import rhs_at_start


def _fluid_inside(res, scene):
    """No fluid particle ever left the domain (walls are outside it on closed axes)."""
    x = res.frames.x[:, res.kind == js.FLUID]
    lower, upper = np.asarray(scene.domain.lower), np.asarray(scene.domain.upper)
    closed = ~np.asarray(scene.domain.periodic)
    return bool(np.all(((x >= lower) & (x <= upper)) | ~closed))


# ----------------------------------------------------------------------------- series solutions


@pytest.mark.parametrize("column", ["tau_0.0225", "tau_0.045", "tau_0.1125", "tau_0.225", "tau_1.0"])
def test_poiseuille_series_matches_packaged_table(column):
    table = read_table("poiseuille_morris1997_transient.csv")
    t = float(column.split("_")[1])
    u = js.scenes.poiseuille_velocity(1e-3 * table["y_over_L"], t, force=2e-4, nu=1e-6, length=1e-3)
    np.testing.assert_allclose(u / 2.5e-5, table[column], atol=2e-6)


def test_couette_series_limits():
    y = np.linspace(0.0, 1.0, 11)
    np.testing.assert_allclose(js.scenes.couette_velocity(y[1:-1], 0.0, 1.0, 1.0, 1.0, terms=4000), 0.0, atol=2e-3)
    np.testing.assert_allclose(js.scenes.couette_velocity(y, 10.0, 1.0, 1.0, 1.0), y, atol=1e-12)


# ----------------------------------------------------------------------------- channel flows


@pytest.fixture(scope="module", params=["poiseuille", "couette"])
def channel(request):
    scene = getattr(js.scenes, request.param)(dtype=np.float64)
    return request.param, scene, js.simulate(scene, t_end=1.0, n_frames=41)


@pytest.mark.parametrize("t", [0.05, 0.1, 0.225, 1.0])
def test_channel_profile_within_two_percent_of_series(channel, t):
    name, scene, res = channel
    k = int(np.argmin(np.abs(res.frames.t - t)))
    assert res.frames.t[k] == pytest.approx(t)
    fluid = res.kind == js.FLUID
    y, u = res.frames.x[k][fluid, 1], res.frames.v[k][fluid, 0]
    error = np.max(np.abs(u - scene.meta["exact_velocity"](y, t))) / scene.meta["u_max"]
    print(f"{name} t={t}: max |u - series|/u_max = {error:.4f}")
    assert error < 0.02


def test_channel_stays_between_walls(channel):
    _, scene, res = channel
    assert res.status.ok
    assert _fluid_inside(res, scene)
    fluid = res.kind == js.FLUID
    assert np.max(np.abs(res.frames.v[-1][fluid, 1])) < 1e-3 * scene.meta["u_max"]


# ----------------------------------------------------------------------------- wall condition


def test_wall_pressure_extrapolates_hydrostatics():
    """Adami's wall pressure below the floor of water at rest is ρ0 g (H − y) (y < 0)."""
    scene = js.scenes.hydrostatic_tank(nx=20, dtype=np.float64)
    der = rhs_at_start(scene)
    x, kind = np.asarray(scene.state.x), np.asarray(scene.state.kind)
    floor = (kind == js.WALL) & (x[:, 0] > 0.2) & (x[:, 0] < 0.8)
    # Only wall particles within the support of some fluid particle take part.
    floor &= x[:, 1] > -float(scene.params.h) + 0.5 * scene.meta["dx"]
    assert floor.sum() >= 10
    exact = scene.meta["exact_pressure"](x[floor, 1])
    np.testing.assert_allclose(np.asarray(der.p)[floor], exact, rtol=0.02)


def test_wall_pressure_probe_reads_hydrostatic_pressure_on_the_floor():
    """SPH interpolation (Shepard) of the fluid pressure at floor points of water at rest."""
    scene = js.scenes.hydrostatic_tank(nx=20, dtype=np.float64)
    s = scene.state
    p = scene.meta["exact_pressure"](np.asarray(s.x)[:, 1]) * (np.asarray(s.kind) == js.FLUID)
    points = np.array([[0.3, 0.0], [0.5, 0.0], [0.7, 0.0]])
    kernel = get_kernel(scene.model.kernel, 2)
    probe = np.asarray(js.probes.wall_pressure(points, jnp.asarray(s.x), jnp.asarray(s.m), jnp.asarray(s.rho),
                                               jnp.asarray(p), jnp.asarray(s.kind), kernel, float(scene.params.h)))
    # The Shepard average over the fluid half of the support sits about h/3 above the floor.
    exact = scene.meta["exact_pressure"](0.0)
    np.testing.assert_allclose(probe, exact, rtol=0.05)
    assert np.all(probe < exact)


def test_no_slip_ghost_velocity_mirrors_the_fluid():
    """In a uniform stream along a wall at rest, the ghost velocity is −u (no-slip) or +u (free-slip)."""
    for walls, sign in (("no_slip", -1.0), ("free_slip", 1.0)):
        model = js.Model(dim=2, kernel="cubic_spline", walls=walls, viscosity="morris")
        scene = js.scenes.couette(model=model, dtype=np.float64)
        fluid = np.asarray(scene.state.kind) == js.FLUID
        v = np.asarray(scene.state.v).copy()
        v[fluid, 0] = 0.3
        v[~fluid, 0] = 0.0
        state = scene.state.replace(v=v)
        pd = js.make_simulation(scene).pair_data(state.x)
        w = pd.w
        p = jnp.zeros(state.n)
        wv = js.walls.wall_values(model, pd.pairs, w, jnp.asarray(state.kind), jnp.asarray(state.rho), p,
                                  jnp.asarray(v), scene.params, ghost_velocity=js.terms.WALLS[model.walls].ghost_velocity,
                                  equation=js.eos.equation(model.eos))
        # Wall particles with a fluid neighbour of positive weight (the lattice puts some fluid
        # at exactly r = h, where W vanishes: those pairs give a wall particle no ghost value).
        fluid_neighbour = fluid[np.minimum(np.asarray(pd.pairs.idx), state.n - 1)]
        near = ~fluid & (np.asarray(jnp.sum(jnp.where(fluid_neighbour, w, 0.0), axis=1)) > 0)
        np.testing.assert_allclose(np.asarray(wv.v_viscous)[near & (np.asarray(state.x)[:, 1] < 0), 0],
                                   sign * 0.3, rtol=1e-10)
        np.testing.assert_allclose(np.asarray(wv.v_viscous)[fluid], v[fluid])


def test_wall_suction_off_floors_the_wall_pressure_at_zero():
    """A tensile fluid gives Adami walls a negative pressure; wall_suction=False floors it at 0
    (with the density of zero pressure) and leaves every other value as it was."""
    scene = js.scenes.hydrostatic_tank(nx=12, dtype=np.float64)
    s = scene.state
    fluid = np.asarray(s.kind) == js.FLUID
    y = np.asarray(s.x)[:, 1]
    # Fluid under tension near the right half of the floor, compressed elsewhere.
    p = np.where(fluid, np.where(np.asarray(s.x)[:, 0] > 0.5, -500.0, 2000.0 * (1.0 - y)), 0.0)
    pd = js.make_simulation(scene).pair_data(s.x)
    args = (pd.pairs, pd.w, jnp.asarray(s.kind), jnp.asarray(s.rho), jnp.asarray(p), jnp.asarray(s.v), scene.params)
    model = scene.model.replace(gravity=False, wall_suction=True)
    suction = js.walls.wall_values(model, *args, ghost_velocity=js.terms.WALLS[model.walls].ghost_velocity,
                                      equation=js.eos.equation(model.eos))
    floored = js.walls.wall_values(model.replace(wall_suction=False), *args, ghost_velocity=js.terms.WALLS[model.walls].ghost_velocity,
                                      equation=js.eos.equation(model.eos))
    p_s, p_f = np.asarray(suction.p), np.asarray(floored.p)
    assert np.any(p_s[~fluid] < -100.0) and np.any(p_s[~fluid] > 100.0)
    np.testing.assert_array_equal(p_f, np.where(fluid, p_s, np.maximum(p_s, 0.0)))
    clamped = ~fluid & (p_s < 0)
    np.testing.assert_allclose(np.asarray(floored.rho)[clamped], float(scene.params.rho0), rtol=1e-12)
    np.testing.assert_array_equal(np.asarray(floored.rho)[~clamped], np.asarray(suction.rho)[~clamped])
    np.testing.assert_array_equal(np.asarray(floored.v_viscous), np.asarray(suction.v_viscous))


def test_wall_pass_over_the_wall_block_equals_the_pass_over_every_row():
    """`model.kind_block` finds the scenes' wall block; the pass over it alone gives the same
    values, and it declines walls in several blocks, traced kinds and scenes without walls."""
    scene = js.scenes.dam_break(dx=1 / 10, dtype=np.float64)
    s = scene.state
    kind = np.asarray(s.kind)
    rows = kind_block(kind, js.WALL)
    walls = np.flatnonzero(kind == js.WALL)
    assert rows == (walls[0], walls[-1] + 1) and np.all(kind[rows[0]:rows[1]] == js.WALL)
    pd = js.make_simulation(scene).pair_data(s.x)
    pairs, w = pd.pairs, pd.w
    ghost = js.terms.WALLS[scene.model.walls].ghost_velocity
    rng = np.random.default_rng(3)
    v = jnp.asarray(np.where((kind == js.FLUID)[:, None], rng.normal(size=s.v.shape), 0.0))
    p = jnp.asarray(np.where(kind == js.FLUID, 1e3 * rng.random(len(kind)), 0.0))
    args = (pairs, w, jnp.asarray(kind), jnp.asarray(s.rho), p, v, scene.params)
    every = js.walls.wall_values(scene.model, *args, ghost_velocity=ghost, equation=js.eos.equation(scene.model.eos))
    block = js.walls.wall_values(scene.model, *args, block=rows, ghost_velocity=ghost,
                                 equation=js.eos.equation(scene.model.eos))
    assert np.any(np.asarray(every.p)[kind == js.WALL] > 10.0)
    for a, b in zip(jax.tree_util.tree_leaves(every), jax.tree_util.tree_leaves(block)):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-12, atol=1e-12)

    split = kind.copy()
    split[walls[len(walls) // 2]] = js.FLUID
    assert kind_block(split, js.WALL) is None
    assert kind_block(np.zeros(5, np.int32), js.WALL) is None
    seen = []
    jax.jit(lambda k: seen.append(kind_block(k, js.WALL)) or k)(jnp.asarray(kind))
    assert seen == [None]


@pytest.mark.parametrize("viscosity, density", [
    ("monaghan", "continuity"), ("morris", "continuity"), ("laplacian", "continuity_divergence"),
    ("simplified", "continuity"),
])
def test_right_hand_side_on_row_blocks_equals_the_full_evaluation(viscosity, density):
    """With the scene's fluid and wall blocks the right-hand side evaluates the density rate and
    forces on the fluid rows and the wall pass on the wall rows only; every output is that of
    the evaluation over all rows."""
    scene = js.scenes.dam_break(dx=1 / 10, dtype=np.float64)
    model = scene.model.replace(viscosity=viscosity, artificial_viscosity="none", density=density)
    params = scene.params.replace(nu=1e-3)
    s = jax.tree_util.tree_map(jnp.asarray, scene.state)
    blocks = js.rhs.row_blocks(model, scene.state.kind)
    n_fluid = int(np.sum(np.asarray(scene.state.kind) == js.FLUID))
    assert blocks == js.rhs.RowBlocks(fluid=(0, n_fluid), wall=(n_fluid, scene.state.n))
    sim = js.make_simulation(scene.replace(model=model))
    nbrs = sim.allocate(s.x)
    rng = np.random.default_rng(5)
    v = jnp.where((s.kind == js.FLUID)[:, None], jnp.asarray(rng.normal(size=s.v.shape)), 0.0)
    rho = s.rho * (1.0 + 0.01 * jnp.asarray(rng.random(scene.state.n)))
    outputs = []
    for rows in (None, blocks):
        rhs = dataclasses.replace(sim, blocks=rows).rhs
        outputs.append(jax.jit(lambda x, rhs=rhs: rhs(x, v, rho, s.m, s.kind, nbrs.idx, params, 1e-4))(s.x))
    full, blocked = outputs
    assert float(jnp.max(jnp.abs(full.acc))) > 1.0 and float(jnp.max(jnp.abs(full.drho))) > 1.0
    for name in ("acc", "drho", "rho", "p"):
        a, b = np.asarray(getattr(full, name)), np.asarray(getattr(blocked, name))
        np.testing.assert_allclose(b, a, rtol=1e-10, atol=1e-10 * np.max(np.abs(a)), err_msg=name)


def _tile_cases():
    dam = js.scenes.dam_break(dx=1 / 10, dtype=np.float64)
    tgv = js.scenes.taylor_green(nx=15, dtype=np.float64)
    return {
        "dam_break": dam,
        "dam_break_summation_morris": dam.replace(model=dam.model.replace(
            density="summation", density_diffusion=False, viscosity="morris")),
        "taylor_green_delta_plus": tgv,
        "taylor_green_summation_fickian": tgv.replace(model=tgv.model.replace(
            density="summation", density_diffusion=False, particle_shifting="fickian")),
    }


@pytest.mark.slow
@pytest.mark.parametrize("name", list(_tile_cases()))
def test_right_hand_side_in_tiles_equals_the_whole_evaluation(name, monkeypatch):
    """A row-local model evaluates a long list tile by tile (`rhs.tile_rows`); with tiles of
    64 rows (the last one overlapping the one before) every output, and the gradient of the
    forces with respect to the positions, equals the evaluation of the whole list."""
    scene = _tile_cases()[name]
    sim = js.make_simulation(scene)
    state, params = sim.prepare(scene.state, scene.params.replace(nu=1e-2))
    nbrs = sim.allocate(state.x)
    rng = np.random.default_rng(3)
    fluid = (state.kind == js.FLUID)[:, None]
    v = jnp.where(fluid, state.v + 0.1 * jnp.asarray(rng.normal(size=state.v.shape)), state.v)
    rho = state.rho * (1.0 + 0.01 * jnp.asarray(rng.random(state.n)))
    n, k = nbrs.idx.shape

    def evaluate():
        rhs = js.rhs.make_rhs(sim.model, sim.space, sim.blocks, equation=js.eos.equation(sim.model.eos))

        def f(x):
            return rhs(x, v, rho, state.m, state.kind, nbrs.idx, params, 1e-4)

        def loss(x):
            return jnp.sum(f(x).acc ** 2)

        return jax.jit(f)(state.x), jax.jit(jax.grad(loss))(state.x)

    terms = js.terms.model_terms(sim.model)
    dim, itemsize = state.x.shape[1], state.x.dtype.itemsize
    assert js.rhs.tile_rows(n, k, dim, itemsize, terms) is None
    whole, whole_grad = evaluate()
    monkeypatch.setattr(js.rhs, "TILE_SLOTS", 1)
    monkeypatch.setattr(js.rhs, "MIN_TILES", 2)
    monkeypatch.setitem(js.rhs.TILE_ABOVE_BYTES, dim, 0)
    assert js.rhs.tile_rows(n, k, dim, itemsize, terms) == 64 and n % 64 != 0
    tiled, tiled_grad = evaluate()
    assert float(jnp.max(jnp.abs(whole.acc))) > 1.0
    for field in ("acc", "drho", "rho", "p", "shift"):
        a, b = getattr(whole, field), getattr(tiled, field)
        if a is None:
            assert b is None
            continue
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-10, atol=1e-10 * float(jnp.max(jnp.abs(a))),
                                   err_msg=field)
    np.testing.assert_allclose(np.asarray(tiled_grad), np.asarray(whole_grad), rtol=1e-9,
                               atol=1e-9 * float(jnp.max(jnp.abs(whole_grad))))


def test_tiles_only_for_long_lists_of_row_local_models():
    """Tiles need a list of at least `MIN_TILES` tiles whose whole pair data would take
    `TILE_ABOVE_BYTES` of its dimension, and every term row-local: surface tension from a colour field and the
    transport velocity's background pressure read other rows, so those models stay whole."""
    terms = js.terms.model_terms
    base = js.Model(dim=3)
    k = 100
    rows = js.rhs.TILE_SLOTS // k
    big = -(-js.rhs.TILE_ABOVE_BYTES[3] // js.rhs.pair_bytes(1, k, 3, 4))  # the fewest rows of a tiled float32 list
    assert big > js.rhs.MIN_TILES * rows
    assert js.rhs.tile_rows(big, k, 3, 4, terms(base)) == rows
    assert js.rhs.tile_rows(big - 1, k, 3, 4, terms(base)) is None
    big64 = -(-js.rhs.TILE_ABOVE_BYTES[3] // js.rhs.pair_bytes(1, k, 3, 8))  # float64 pairs take more room
    assert js.rhs.MIN_TILES * rows < big64 < big
    assert js.rhs.tile_rows(big64, k, 3, 8, terms(base)) == rows
    assert js.rhs.tile_rows(big64 - 1, k, 3, 8, terms(base)) is None
    # 2D lists run whole to a larger size: Taylor–Green nx = 800 (k = 30) is whole, twice its slots are not.
    flat = terms(js.Model(dim=2))
    assert js.rhs.tile_rows(640_000, 30, 2, 4, flat) is None
    big2 = -(-js.rhs.TILE_ABOVE_BYTES[2] // js.rhs.pair_bytes(1, 30, 2, 4))
    assert 640_000 < big2 < 1_280_000
    assert js.rhs.tile_rows(big2, 30, 2, 4, flat) == js.rhs.TILE_SLOTS // 30
    for whole in (base.replace(surface_tension="csf"), base.replace(transport_velocity=True, particle_shifting=False)):
        assert js.rhs.tile_rows(10**7, k, 3, 4, terms(whole)) is None


def test_row_blocks_only_where_the_model_can_use_them():
    kind = np.asarray(js.scenes.dam_break(dx=1 / 10).state.kind)
    fluid = (0, int(np.sum(kind == js.FLUID)))
    model = js.scenes.dam_break(dx=1 / 10).model
    assert js.rhs.row_blocks(model, kind).fluid == fluid
    for changed in (model.replace(density="summation", density_diffusion=False),
                    model.replace(surface_tension="cohesion"),
                    model.replace(particle_shifting=True)):
        assert js.rhs.row_blocks(changed, kind).fluid is None
    assert js.rhs.row_blocks(model.replace(walls="none", wall_suction=True), kind).wall is None
    periodic = js.scenes.taylor_green(nx=8)
    assert js.rhs.row_blocks(periodic.model, periodic.state.kind) is None  # every row is fluid


@pytest.mark.slow
def test_walls_stop_a_falling_column_and_none_lets_it_through():
    """With walls the dam-break fluid stays inside; with walls='none' it falls out of the box
    and the status reports an escape (not NaN, not silence)."""
    scene = js.scenes.dam_break(dx=0.125, dtype=np.float64)
    t_end = 0.4
    res = js.simulate(scene, t_end=t_end, n_frames=3)
    assert res.status.ok and _fluid_inside(res, scene)
    fluid = np.asarray(scene.state.kind) == js.FLUID
    no_walls = jax.tree_util.tree_map(lambda a: np.asarray(a)[fluid], scene.state)
    leaky = scene.replace(state=no_walls, model=scene.model.replace(walls="none", wall_suction=True))
    bad = js.simulate(leaky, t_end=t_end, n_frames=3, throw=False)
    assert js.StatusFlag.ESCAPE in bad.status.flags
    with pytest.raises(js.SimulationError, match="more than Params.max_retired of the fluid particles left the domain; "
                                                 "first failing: particle"):
        js.simulate(leaky, t_end=t_end, n_frames=3)


# ----------------------------------------------------------------------------- density diffusion


def test_density_diffusion_conserves_volume_and_smooths():
    """Σ_a V_a D_a = 0 (antisymmetric fluxes), and D is negative at a density peak."""
    scene = js.scenes.hydrostatic_tank(nx=12, dtype=np.float64)
    state = scene.state
    x = np.asarray(state.x)
    rho = np.asarray(state.rho).copy()
    fluid = np.asarray(state.kind) == js.FLUID
    bump = np.exp(-np.sum((x - [0.5, 0.5]) ** 2, axis=1) / 0.02)
    rho[fluid] = 1000.0 * (1.0 + 0.01 * bump[fluid])
    params = scene.params
    pd = js.make_simulation(scene).pair_data(x)
    d = np.asarray(density_lib.density_diffusion_rate(pd.pairs, pd.f_ab, jnp.asarray(state.m), jnp.asarray(rho),
                                                       jnp.asarray(state.kind), params, 44.3))
    vol = np.asarray(state.m) / rho
    assert abs(np.sum(vol * d)) < 1e-10 * np.sum(vol * np.abs(d))
    peak = int(np.argmax(np.where(fluid, bump, -1)))
    assert d[peak] < 0


def test_density_diffusion_leaves_hydrostatics_alone():
    """With the hydrostatic part removed, D ≈ 0 in water at rest; without, it is not."""
    scene = js.scenes.hydrostatic_tank(nx=20, dtype=np.float64)
    state, params = scene.state, scene.params
    pd = js.make_simulation(scene).pair_data(state.x)
    c0 = scene.meta["c0"]
    args = (pd.pairs, pd.f_ab, jnp.asarray(state.m), jnp.asarray(state.rho), jnp.asarray(state.kind), params, c0)
    corrected = np.asarray(density_lib.density_diffusion_rate(*args, gravity=params.gravity))
    plain = np.asarray(density_lib.density_diffusion_rate(*args))
    fluid = np.asarray(state.kind) == js.FLUID
    # In the interior both vanish up to the curvature of the Tait profile; near the free
    # surface and the walls the truncated support makes the plain form diffuse the
    # hydrostatic gradient, which the corrected form does not.
    ratio = np.max(np.abs(corrected[fluid])) / np.max(np.abs(plain[fluid]))
    print(f"max |D| corrected / plain = {ratio:.3g}")
    assert ratio < 0.05


def test_model_without_walls_or_diffusion_compiles_fewer_ops():
    scene = js.scenes.hydrostatic_tank(nx=8, dtype=np.float64)
    nbrs = js.make_simulation(scene).allocate(scene.state.x)

    def flops(model):
        sim = js.make_simulation(scene.replace(model=model))
        s, params = sim.prepare(scene.state, scene.params)
        rhs = dataclasses.replace(sim, blocks=None).rhs
        f = jax.jit(lambda x: rhs(x, s.v, s.rho, s.m, s.kind, nbrs.idx, params).acc)
        return f.lower(jnp.asarray(s.x)).compile().cost_analysis()["flops"]

    full = flops(scene.model)
    assert flops(scene.model.replace(density_diffusion=False)) < full
    assert flops(scene.model.replace(walls="none", wall_suction=True)) < full


# ----------------------------------------------------------------------------- hydrostatic tank


@pytest.mark.slow
def test_hydrostatic_tank_settles_to_hydrostatic_pressure():
    scene = js.scenes.hydrostatic_tank()
    res = js.simulate(scene, t_end=3.0, n_frames=4)
    assert res.status.ok and _fluid_inside(res, scene)
    fluid = res.kind == js.FLUID
    x, p, v = res.frames.x[-1][fluid], res.frames.p[-1][fluid], res.frames.v[-1][fluid]
    height, h = scene.meta["height"], float(scene.params.h)
    deep = x[:, 1] < height - h
    exact = scene.meta["exact_pressure"](x[deep, 1])
    error = np.sqrt(np.sum((p[deep] - exact) ** 2) / np.sum(exact**2))
    speed = np.max(np.linalg.norm(v, axis=1)) / np.sqrt(9.81 * height)
    print(f"hydrostatic tank t=3: pressure L2 error {error:.4f}, max speed/sqrt(gH) {speed:.4f}")
    assert error < 0.03
    assert speed < 0.01


# ----------------------------------------------------------------------------- lid-driven cavity


def _centerline_rms(scene, res, frames):
    """RMS differences of u(½, y) and v(x, ½) from Ghia et al. over their 17 points.

    The field is the SPH interpolation of the fluid velocity (Shepard-normalised), averaged
    over ``frames``; at the two wall points of each line (y = 0, 1; x = 0, 1) the velocity is
    that of the wall, which the no-slip condition imposes there.
    """
    (yu, u_ref), (xv, v_ref) = scene.meta["ghia"]
    kernel = get_kernel(scene.model.kernel, 2)
    h = float(scene.params.h)
    m = np.where(res.kind == js.FLUID, np.asarray(scene.state.m), 0.0)
    u_pts = np.stack([np.full_like(yu, 0.5), yu], 1)
    v_pts = np.stack([xv, np.full_like(xv, 0.5)], 1)
    u_sph, v_sph = [], []
    for k in frames:
        x, v, rho = (jnp.asarray(a) for a in (res.frames.x[k], res.frames.v[k], res.frames.rho[k]))
        u_sph.append(np.asarray(js.interpolate.interpolate(u_pts, x, m, rho, v[:, 0], kernel, h, shepard=True)))
        v_sph.append(np.asarray(js.interpolate.interpolate(v_pts, x, m, rho, v[:, 1], kernel, h, shepard=True)))
    u_sph, v_sph = np.mean(u_sph, axis=0), np.mean(v_sph, axis=0)
    u_sph = np.where(yu >= 1.0, scene.meta["lid_speed"], np.where(yu <= 0.0, 0.0, u_sph))
    v_sph = np.where((xv <= 0.0) | (xv >= 1.0), 0.0, v_sph)
    inner_u, inner_v = (yu > 0) & (yu < 1), (xv > 0) & (xv < 1)
    return (np.sqrt(np.mean((u_sph - u_ref) ** 2)), np.sqrt(np.mean((v_sph - v_ref) ** 2)),
            np.sqrt(np.mean((u_sph - u_ref)[inner_u] ** 2)), np.sqrt(np.mean((v_sph - v_ref)[inner_v] ** 2)))


@pytest.mark.slow
def test_lid_driven_cavity_matches_ghia_at_re100():
    scene = js.scenes.lid_driven_cavity(nx=40, reynolds=100.0)
    assert len(scene.meta["ghia"][0][0]) == 17 and len(scene.meta["ghia"][1][0]) == 17
    # The mean of 51 frames, every 0.1 s over t = 10–15: the particle flow stays unsteady,
    # and a mean of the six whole-second frames moved from 0.007 to 0.017 in u with the
    # rounding of one sum (docs/benchmarks.md), where the mean of 51 stayed at 0.0090–0.0096.
    res = js.simulate(scene, t_end=15.0, n_frames=151)
    assert res.status.ok and _fluid_inside(res, scene)
    rms_u, rms_v, inner_u, inner_v = _centerline_rms(scene, res, range(100, 151))
    print(f"cavity Re=100 nx=40, t=10-15: RMS u {rms_u:.4f} v {rms_v:.4f} (interior points: {inner_u:.4f} {inner_v:.4f})")
    assert rms_u <= 0.012 and rms_v <= 0.012
    assert inner_u < 0.03 and inner_v < 0.03


# ----------------------------------------------------------------------------- dam break


def _front_curve(scene, res, t_max=2.5):
    """The run's front Z = x/a and the measured one at the reference times T <= t_max."""
    T_ref, Z_ref = scene.meta["reference_front"]
    T = res.frames.t / scene.meta["time_scale"]
    Z = np.asarray(js.probes.front_position(res.frames.x, res.kind)) / scene.meta["a"]
    sel = T_ref <= t_max
    return np.interp(T_ref[sel], T, Z), Z_ref[sel]


def _front_error(scene, res, t_max=2.5):
    z, z_ref = _front_curve(scene, res, t_max)
    return float(np.max(np.abs(z - z_ref)))


@pytest.fixture(scope="module")
def dam_break_default():
    scene = js.scenes.dam_break()
    return scene, js.simulate(scene, t_end=5.0 * scene.meta["time_scale"], n_frames=51)


@pytest.mark.slow
def test_dam_break_front_follows_martin_moyce(dam_break_default):
    scene, res = dam_break_default
    error = _front_error(scene, res)
    print(f"dam break dx=a/{scene.meta['a'] / scene.meta['dx']:.0f}: max |Z - Z_MM| for T <= 2.5 = {error:.3f}")
    assert error < 0.15


@pytest.mark.slow
def test_dam_break_list_allocated_at_rest_holds_the_whole_flow(dam_break_default):
    """The list allocated on the column at rest has room for the collapse, the impact and the
    run-up to T = 5: its runs of half-size cells, whose fullest count in this flow is about 1.7
    times a uniform fluid's, never overflow, so the loop compiles once."""
    scene, res = dam_break_default
    assert res.status.ok
    assert res.neighbor_regrowths == 0


@pytest.mark.slow
def test_dam_break_survives_the_far_wall_impact(dam_break_default):
    """Through the impact on the far wall (T ≈ 3.3) to T = 5: no failure, no particle through a
    wall, the front held at the wall, and a sheet running up it."""
    scene, res = dam_break_default
    assert res.status.ok and _fluid_inside(res, scene)
    T = res.frames.t / scene.meta["time_scale"]
    assert T[-1] == pytest.approx(5.0)
    front = np.asarray(js.probes.front_position(res.frames.x, res.kind))
    assert np.all(front[T >= 4.0] <= scene.meta["tank_length"])
    assert front[-1] > scene.meta["tank_length"] - 2 * scene.meta["dx"]
    fluid = res.kind == js.FLUID
    runup = np.asarray(js.probes.column_height(res.frames.x, res.kind, 3 * scene.meta["dx"],
                                               wall=scene.meta["tank_length"]))
    assert np.nanmax(runup[(T > 3.5)]) > 0.5 * scene.meta["a"]
    assert np.all(np.isfinite(res.frames.rho[:, fluid]))


def test_wall_layers_sit_behind_every_face_of_a_tank_of_any_length():
    """The wide column's tank is 5.366 H long, no multiple of dx: each wall layer still lies
    (j + ½)·dx behind its face, so the fluid meets the far wall at the face the domain and
    the pressure probes name, and the wall points along the floor are evenly spaced up to
    both faces."""
    dx = 1.0 / 8
    scene = js.scenes.dam_break(dx=dx, column_width=2.0, column_height=1.0, tank_length=5.366, tank_height=3.0)
    x = np.asarray(scene.state.x, float)
    wall = np.asarray(scene.state.kind) == js.WALL
    layers = scene.meta["layers"]
    behind = (np.arange(layers) + 0.5) * dx
    beyond_far = np.unique(np.round(x[wall & (x[:, 0] > 5.366), 0], 5))
    np.testing.assert_allclose(beyond_far, 5.366 + behind, atol=1e-5)
    below_floor = np.unique(np.round(x[wall & (x[:, 1] < 0), 1], 5))
    np.testing.assert_allclose(below_floor, -behind[::-1], atol=1e-5)
    floor = np.sort(x[wall & (x[:, 1] < 0) & (x[:, 0] > 0) & (x[:, 0] < 5.366) & (np.abs(x[:, 1] + 0.5 * dx) < 1e-6), 0])
    gaps = np.diff(floor)
    np.testing.assert_allclose(gaps, gaps[0], rtol=1e-5)
    np.testing.assert_allclose([floor[0], 5.366 - floor[-1]], 0.5 * gaps[0], rtol=1e-4)
    assert abs(gaps[0] - dx) < 0.01 * dx


EXPERIMENTS = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "experiments"))
DATA = os.path.join(os.path.dirname(__file__), "data")
"""The reference runs the convergence tests compare with (tests/data/README.md)."""


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _experiment(name, out, *args):
    """``python experiments/<name>.py --no-plot --out out ARGS`` as a user runs it."""
    subprocess.run([sys.executable, os.path.join(EXPERIMENTS, f"{name}.py"), "--no-plot", "--out", str(out), *args],
                   check=True)


@pytest.fixture(scope="module")
def wide_column_h40(tmp_path_factory):
    """`experiments/wide_column.py` at H/40, compared with the stored H/80 run: its summary
    rows and its H/40 pressure histories."""
    out = tmp_path_factory.mktemp("wide_column")
    _experiment("wide_column", out, "--ladder", "40", "--compare", os.path.join(DATA, "wide_column_h80.csv"))
    summary = {r["resolution"]: r for r in _rows(out / "wide_column_summary.csv")}
    rows = _rows(out / "wide_column.csv")
    tau = np.array([float(r["tau"]) for r in rows])
    p = np.array([[float(r[f"p_{y:.1f}H"]) for y in (0.1, 0.2, 0.3, 0.4, 0.5)] for r in rows])
    return summary, tau, p


@pytest.mark.slow
def test_wide_column_stays_in_its_tank_to_tau_8(wide_column_h40):
    """The column 2H × H in the tank 5.366 H × 3 H at H/40 to τ = 8 (impact, runup and the
    wave that falls back): ok, every fluid particle inside at every frame, and each far-wall
    probe at 0.1 H … 0.5 H reads the fluid's pressure once it arrives."""
    summary, tau, p = wide_column_h40
    assert summary["H/40"]["status"] == "ok" and summary["H/40"]["inside"] == "True"
    assert tau[-1] == pytest.approx(8.0)
    assert np.all(p[tau > 6.0].mean(axis=0) > 0.1)


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="the first impact peaks at 0.1 H come 0.060 apart (τ = 2.920 at H/40, "
                                       "2.860 in the H/80 reference run of 2026-12-24), not within 0.05: at H/80 "
                                       "a thin toe's pressure rises from τ ≈ 2.75 through maxima of 0.9-1.15 ρgH")
def test_wide_column_first_impact_peak_at_the_same_time_at_h40_and_h80(wide_column_h40):
    """The first impact peak at 0.1 H (`experiments/wide_column.py`'s summary, frames every
    0.0025 τ) at H/40 within 0.05 of its τ in the H/80 reference run (tests/data)."""
    summary, _, _ = wide_column_h40
    coarse, fine = summary["H/40"], summary["stored"]
    print(f"wide column first impact peak at 0.1 H: H/40 τ = {coarse['first_peak_tau']}, "
          f"H/80 τ = {fine['first_peak_tau']}")
    assert abs(float(coarse["first_peak_tau"]) - float(fine["first_peak_tau"])) <= 0.05


@pytest.mark.slow
def test_dam_break_converges_to_the_richardson_extrapolation(tmp_path):
    """The front Z(T <= 2.5) and the smoothed far-wall pressure (3 <= T <= 5) at a/20 and a/40,
    with a/80 from the reference run (tests/data), by `experiments/dam_break_convergence.py`:
    the RMS changes between successive resolutions shrink at an observed order above 0.5."""
    _experiment("dam_break_convergence", tmp_path, "--ladder", "20", "40", "80", "--finest",
                os.path.join(DATA, "dam_break_a80.csv"))
    orders = {r["history"]: r for r in _rows(tmp_path / "dam_break_convergence_orders.csv")}
    assert set(orders) == {"front", "far-wall pressure"}
    for name, r in orders.items():
        print(f"dam break {name}: RMS changes {float(r['change_coarse']):.4f}, {float(r['change_fine']):.4f}, "
              f"observed order {float(r['order']):.2f}")
        assert float(r["order"]) > 0.5


@pytest.mark.slow
def test_dam_break_3d_runs_and_matches_2d_early():
    """The 3D column (side walls, free-slip not needed) falls like the 2D one at early times."""
    scene3 = js.scenes.dam_break(dx=0.125, dim=3, dtype=np.float32)
    scene2 = js.scenes.dam_break(dx=0.125, dim=2, dtype=np.float32)
    t_end = 1.0 * scene3.meta["time_scale"]
    r3 = js.simulate(scene3, t_end=t_end, n_frames=3)
    r2 = js.simulate(scene2, t_end=t_end, n_frames=3)
    assert r3.status.ok and _fluid_inside(r3, scene3)
    f3 = np.asarray(js.probes.front_position(r3.frames.x, r3.kind))
    f2 = np.asarray(js.probes.front_position(r2.frames.x, r2.kind))
    assert f3[-1] > 1.15 * scene3.meta["a"]
    assert abs(f3[-1] - f2[-1]) < 0.1 * scene3.meta["a"]


def test_wall_layers_beyond_the_neighbour_pad_are_refused():
    scene = js.scenes.couette(dtype=np.float64)
    x = np.asarray(scene.state.x).copy()
    wall = np.flatnonzero(np.asarray(scene.state.kind) == js.WALL)[0]
    x[wall, 1] = -5.0 * float(scene.params.h)
    with pytest.raises(js.ConfigError, match=r"state.x: particle \d+ at .* lies more than the neighbour cut-off"):
        js.simulate(scene.replace(state=scene.state.replace(x=x)), 0.01)


@pytest.mark.parametrize("factory,args,message", [
    ("poiseuille", {"ny": 2}, "poiseuille: ny must be an integer >= 4"),
    ("couette", {"nu": -1.0}, "couette: nu must be > 0"),
    ("hydrostatic_tank", {"dim": 4}, "hydrostatic_tank: dim must be 2 or 3"),
    ("lid_driven_cavity", {"nx": 4}, "lid_driven_cavity: nx must be an integer >= 8"),
    ("dam_break", {"dx": 0.5}, r"dam_break: dx must be in \(0, column_width/4\]"),
    ("dam_break", {"tank_length": 0.5}, "dam_break: tank_length must be >= column_width"),
])
def test_scene_argument_errors(factory, args, message):
    with pytest.raises(js.ConfigError, match=message):
        getattr(js.scenes, factory)(**args)


def test_scene_model_errors():
    with pytest.raises(js.ConfigError, match="poiseuille: the body force needs model.gravity = True"):
        js.scenes.poiseuille(model=js.Model(walls="no_slip"))
    with pytest.raises(js.ConfigError, match="dam_break: the scene needs walls"):
        js.scenes.dam_break(model=js.Model(gravity=True, density="continuity"))
    with pytest.raises(js.ConfigError, match="Model.density_diffusion: needs a continuity density"):
        js.Model(density_diffusion=True)
    with pytest.raises(js.ConfigError, match="ghia_centerlines: no table for Re = 50"):
        js.scenes.ghia_centerlines(50)


def test_the_right_hand_side_without_pressure_is_gravity_on_a_resting_tank():
    """``make_rhs(..., equation=None)``, the right-hand side of a scheme that solves for the
    pressure itself: no pressure, no pressure gradient, the walls keep their own ρ and give
    only their ghost velocity; on water at rest the fluid's acceleration is gravity alone,
    and the density rate is the full right-hand side's. δ-SPH, which needs the EOS's sound
    speed, is refused."""
    scene = js.scenes.hydrostatic_tank(nx=8, dtype=np.float64)
    with pytest.raises(js.ConfigError, match=r"Model.density_diffusion: δ-SPH takes its sound speed from the "
                                             r"equation of state, and this right-hand side has none"):
        js.rhs.make_rhs(scene.model, js.make_simulation(scene).space, equation=None)
    scene = scene.replace(model=scene.model.replace(density_diffusion=False))
    sim = js.make_simulation(scene)
    state, params = sim.prepare(scene.state, scene.params)
    idx = sim.allocate(state.x).idx
    args = (state.x, state.v, state.rho, state.m, state.kind, idx, params)
    bare = js.rhs.make_rhs(sim.model, sim.space, sim.blocks, equation=None)(*args)
    full = sim.rhs(*args)
    fluid = np.asarray(state.kind) == js.FLUID
    np.testing.assert_array_equal(np.asarray(bare.p), 0.0)
    np.testing.assert_allclose(np.asarray(bare.acc)[fluid], np.broadcast_to(params.gravity, (fluid.sum(), 2)),
                               rtol=0, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(bare.rho)[~fluid], np.asarray(state.rho)[~fluid])
    np.testing.assert_allclose(bare.drho, full.drho, rtol=1e-12, atol=1e-9)
    assert np.abs(np.asarray(full.acc)[fluid] - np.asarray(params.gravity)).max() > 1.0  # the pressure is in the full one
