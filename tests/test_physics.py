"""Density, forces and interpolation on known fields: consistency and conservation."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsph as js
from jaxsph.neighbors import make_list_builder, make_space, pair_geometry, to_box
from jaxsph.scenes import lattice
from conftest import NEIGHBORS, term_acceleration

# The neighbour settings of the tests that evaluate a scene's right-hand side.


def _periodic_lattice(nx, h_over_dx, kernel, jitter=0.0, seed=0):
    dx = 1.0 / nx
    x = lattice([0, 0], [1, 1], dx)
    if jitter:
        x = (x + np.random.default_rng(seed).uniform(-jitter, jitter, x.shape) * dx) % 1.0
    h = h_over_dx * dx
    domain = js.Domain((0.0, 0.0), (1.0, 1.0), (True, True))
    space = make_space(domain, 1.25 * h, np.float64)
    list_builder = make_list_builder(space, h, 0.25 * h, 1.5)
    xj = jnp.asarray(x)
    nbrs = list_builder.allocate(to_box(space, xj))
    return xj, nbrs.idx, h, space, dx


@pytest.mark.parametrize("name,h_over_dx,tol", [("cubic_spline", 2.0, 0.01), ("wendland_c2", 4.0, 0.002),
                                                 ("quintic_spline", 3.0, 0.001)])
def test_summation_density_on_a_lattice(name, h_over_dx, tol):
    k = js.kernels.get_kernel(name, 2)
    x, idx, h, space, dx = _periodic_lattice(20, h_over_dx, k)
    m = jnp.full(x.shape[0], 1000.0 * dx * dx)
    pairs = pair_geometry(space.displacement, x, idx, h)
    rho = js.density.density_summation(pairs, m, k, h)
    assert float(jnp.max(jnp.abs(rho / 1000.0 - 1.0))) < tol


def test_continuity_forms_vanish_for_uniform_motion_and_match_divergence():
    # h = 4·dx = 1/12: the kernel's smoothing error on sin(2πx) is about (2πh)²/20 ≈ 1 %.
    k = js.kernels.wendland_c2(2)
    x, idx, h, space, dx = _periodic_lattice(48, 4.0, k)
    n = x.shape[0]
    m = jnp.full(n, dx * dx)
    rho = jnp.ones(n)
    pairs = pair_geometry(space.displacement, x, idx, h)
    grad_w = pairs.dx * jnp.where(pairs.mask, k.dw_dr_over_r(pairs.r, h), 0.0)
    uniform = jnp.tile(jnp.asarray([[0.3, -0.7]]), (n, 1))
    assert float(jnp.max(jnp.abs(js.density.continuity_rate(pairs, grad_w, m, uniform)))) < 1e-12
    # v = (sin 2πx, 0): dρ/dt = −ρ ∇·v = −2π cos 2πx.
    v = jnp.stack([jnp.sin(2 * math.pi * x[:, 0]), jnp.zeros(n)], axis=1)
    exact = -2 * math.pi * np.cos(2 * math.pi * np.asarray(x[:, 0]))
    for rate in (js.density.continuity_rate(pairs, grad_w, m, v),
                 js.density.continuity_divergence_rate(pairs, grad_w, m, rho, v)):
        assert np.max(np.abs(np.asarray(rate) - exact)) < 0.02 * 2 * math.pi


def test_gradient_forms_of_a_linear_and_a_periodic_field():
    k = js.kernels.wendland_c2(2)
    x, idx, h, space, dx = _periodic_lattice(48, 4.0, k)
    n = x.shape[0]
    m = jnp.full(n, dx * dx)
    rho = jnp.ones(n)
    f = jnp.sin(2 * math.pi * x[:, 0]) * jnp.cos(2 * math.pi * x[:, 1])
    exact = np.stack([2 * math.pi * np.cos(2 * math.pi * x[:, 0]) * np.cos(2 * math.pi * x[:, 1]),
                      -2 * math.pi * np.sin(2 * math.pi * x[:, 0]) * np.sin(2 * math.pi * x[:, 1])], 1)
    for grad in (js.interpolate.gradient, js.interpolate.gradient_difference):
        g = np.asarray(grad(space.displacement, x, idx, m, rho, f, k, h))
        assert np.max(np.abs(g - exact)) < 0.02 * 2 * math.pi
    # The difference form is exact for a constant field even on a disordered set.
    xd, idxd, h, space, dx = _periodic_lattice(48, 4.0, k, jitter=0.3)
    const = jnp.full(n, 5.0)
    g0 = js.interpolate.gradient_difference(space.displacement, xd, idxd, m, rho, const, k, h)
    assert float(jnp.max(jnp.abs(g0))) == 0.0


def test_interpolation_reproduces_fields():
    # h = 4/60: the smoothing error on cos(2πx) is about (2πh)²·0.035 ≈ 0.6 %.
    k = js.kernels.wendland_c2(2)
    x, idx, h, space, dx = _periodic_lattice(60, 4.0, k)
    n = x.shape[0]
    m = jnp.full(n, dx * dx)
    rho = jnp.ones(n)
    pts = jnp.asarray(np.random.default_rng(1).uniform(0.0, 1.0, (50, 2)))
    f = jnp.cos(2 * math.pi * x[:, 0])
    got = js.interpolate.interpolate(pts, x, m, rho, f, k, h, displacement=space.displacement, block=16)
    assert np.max(np.abs(np.asarray(got) - np.cos(2 * math.pi * np.asarray(pts[:, 0])))) < 0.01
    two = jnp.stack([f, 2 * f], 1)
    got2 = js.interpolate.interpolate(pts, x, m, rho, two, k, h, displacement=space.displacement, shepard=True)
    np.testing.assert_allclose(np.asarray(got2[:, 1]), 2 * np.asarray(got2[:, 0]), rtol=1e-12)
    # Shepard normalisation makes a constant exact, even at a cut-off support (free space).
    far = js.interpolate.interpolate(jnp.asarray([[1.0 + 0.2 * h, 0.5]]), x, m, rho, jnp.full(n, 3.0), k, h,
                                     shepard=True)
    assert float(far[0]) == pytest.approx(3.0, rel=1e-12)


@pytest.mark.parametrize("viscosity", ["morris", "morris_normalised", "laplacian"])
def test_laminar_viscosity_approximates_nu_laplacian(viscosity):
    # On the Taylor–Green field ∇²v = −8π² v.
    sc = js.scenes.taylor_green(nx=50, reynolds=100.0, dtype=np.float64,
                                model=js.Model(kernel="wendland_c2", viscosity=viscosity))
    exact = -8 * math.pi**2 * sc.params.nu * np.asarray(sc.state.v)
    err = np.linalg.norm(term_acceleration(sc, NEIGHBORS, viscosity="none") - exact) / np.linalg.norm(exact)
    assert err < 0.08


@pytest.mark.parametrize("viscosity", ["none", "monaghan", "simplified", "morris", "morris_normalised"])
@pytest.mark.parametrize("density", ["summation", "continuity", "continuity_divergence"])
def test_pairwise_forces_conserve_momentum(viscosity, density):
    """Σ_a m_a dv_a/dt = 0 for every symmetric force form (disordered particles, float64).

    The seed's Laplacian viscosity weighs pair (a, b) by m_b/ρ_b and so conserves momentum
    only where m/ρ is uniform; it is left out here.
    """
    model = js.Model(kernel="cubic_spline", density=density, viscosity=viscosity, eos="tait")
    sc = js.scenes.taylor_green(nx=12, reynolds=100.0, model=model, h_over_dx=2.5, dtype=np.float64)
    rng = np.random.default_rng(2)
    x = (np.asarray(sc.state.x) + rng.uniform(-0.2, 0.2, sc.state.x.shape) / 12) % 1.0
    params = sc.params.replace(alpha=0.5, beta=0.5, nu=0.05)
    d = js.make_simulation(sc, NEIGHBORS).derivatives(sc.state.replace(x=x), params)
    m = np.asarray(sc.state.m)
    total = np.sum(m[:, None] * np.asarray(d.acc), axis=0)
    scale = np.sum(m[:, None] * np.abs(np.asarray(d.acc)), axis=0)
    assert np.all(np.abs(total) <= 1e-12 * scale)


def test_artificial_viscosity_acts_only_on_approaching_pairs():
    k = js.kernels.cubic_spline(1)
    x = jnp.asarray([[0.0], [0.3]])
    idx = jnp.asarray([[1], [0]])
    pairs = pair_geometry(lambda a, b: a - b, x, idx, 1.0)
    grad_w = pairs.dx * jnp.where(pairs.mask, k.dw_dr_over_r(pairs.r, 1.0), 0.0)
    m = jnp.ones(2)
    rho = jnp.ones(2)
    c = jnp.full(2, 10.0)
    p = js.Params(alpha=1.0, beta=1.0)
    receding = jnp.asarray([[-1.0], [1.0]])
    approaching = -receding
    for visc in (js.forces.monaghan_viscosity, js.forces.simplified_viscosity):
        assert float(jnp.max(jnp.abs(visc(pairs, grad_w, m, rho, c, receding, p)))) == 0.0
        a = visc(pairs, grad_w, m, rho, c, approaching, p)
        # Approaching particles are pushed apart: particle 0 (moving +x) decelerates.
        assert float(a[0, 0]) < 0.0 and float(a[1, 0]) > 0.0


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_strict_promotion(dtype):
    """The right-hand side mixes no ranks, and float32 stays float32 under strict dtype promotion.

    (float64 runs with standard promotion: jax-md's periodic displacement multiplies by a
    float32 constant.)
    """
    model = js.Model(kernel="wendland_c2", viscosity="monaghan", particle_shifting=True)
    sc = js.scenes.taylor_green(nx=10, reynolds=100.0, model=model, h_over_dx=3.0, dtype=dtype)
    sim = js.make_simulation(sc, NEIGHBORS)
    state, params = sim.prepare(sc.state, sc.params.replace(alpha=0.1, beta=0.1))
    nbrs = sim.allocate(state.x)
    promotion = "strict" if dtype == np.float32 else "standard"
    with jax.numpy_rank_promotion("raise"), jax.numpy_dtype_promotion(promotion):
        d = sim.rhs(state.x, state.v, state.rho, state.m, state.kind, nbrs.idx, params)
        assert d.acc.dtype == dtype and d.rho.dtype == dtype and d.p.dtype == dtype
    carry = sim.init(state, params, nbrs, differentiable=True)
    out = jax.jit(sim.step)(carry, params, jnp.asarray(1e-4, dtype))
    assert out.state.x.dtype == dtype and out.state.v.dtype == dtype
