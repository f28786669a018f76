"""The built-in term forms: the functions behind the entries of `jaxsph.terms`' registries.

Each reads a `terms.Context` (``ctx``) and returns what its family's contract asks for
(`terms.DensityMethod`, `terms.Viscosity`, `terms.SurfaceTension`, `terms.Shifting`); the
physics is in `jaxsph.density`, `jaxsph.forces` and `jaxsph.surface_tension`.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxsph import density as density_lib
from jaxsph import eos as eos_lib
from jaxsph import forces, surface_tension

__all__ = ["cohesion", "colour_normal", "concentration_gradient", "continuity", "continuity_divergence", "continuity_pairs", "csf", "csf_laplacian", "delta_plus_drift", "delta_plus_shift", "density_velocity", "fickian_drift", "laplacian", "monaghan", "morris", "morris_normalised", "morris_normaliser", "simplified", "summation", "transport_drift", "transport_shift", "transport_stress"]

def summation(ctx):
    return density_lib.density_summation(ctx.all.pairs, ctx.m, ctx.kernel, ctx.params.h, ctx.all.w)


def density_velocity(ctx):
    """The velocity of the continuity rate (``Model.density_velocity``)."""
    return ctx.v if ctx.model.density_velocity == "fluid" else ctx.v_move


def continuity(ctx):
    b = ctx.block
    return density_lib.continuity_rate(b.pairs, b.grad_w, ctx.m, density_velocity(ctx))


def continuity_pairs(ctx):
    b = ctx.block
    return density_lib.continuity_pairs(b.pairs, b.grad_w, ctx.m, density_velocity(ctx))


def continuity_divergence(ctx):
    b = ctx.block
    return density_lib.continuity_divergence_rate(b.pairs, b.grad_w, ctx.m, ctx.rho, density_velocity(ctx))


def monaghan(ctx):
    b = ctx.block
    c = eos_lib.sound_speed(ctx.model.eos, ctx.rho, ctx.params)
    return forces.monaghan_pairs(b.pairs, b.grad_w, ctx.m, ctx.rho, c, ctx.v_viscous, ctx.params)


def simplified(ctx):
    b = ctx.block
    c = eos_lib.sound_speed(ctx.model.eos, ctx.rho, ctx.params)
    return forces.simplified_pairs(b.pairs, b.grad_w, ctx.m, ctx.rho, c, ctx.v_viscous, ctx.params)


def morris(ctx):
    b = ctx.block
    return forces.morris_pairs(b.pairs, b.f_ab, ctx.m, ctx.rho, ctx.v_viscous, ctx.params)


def morris_normaliser(ctx):
    b = ctx.block
    return forces.morris_normaliser(b.pairs, b.f_ab, ctx.m, ctx.rho, ctx.params)


def morris_normalised(ctx):
    b = ctx.block
    return forces.normalised_morris_pairs(b.pairs, b.f_ab, ctx.m, ctx.rho, ctx.v_viscous, ctx.params, ctx.prepared)


def laplacian(ctx):
    return forces.laplacian_pairs(ctx.block.pairs, ctx.kernel, ctx.m, ctx.rho, ctx.v_viscous, ctx.params)


def colour_normal(ctx):
    a = ctx.all
    return forces.sum_pairs(surface_tension.colour_normal_pairs(a.pairs, a.grad_w, ctx.m, ctx.rho, ctx.kind))


def csf_laplacian(ctx):
    a = ctx.all
    lap_w = jnp.where(a.pairs.mask, ctx.kernel.laplacian(a.pairs.r, ctx.params.h), 0.0)
    lap_c = jnp.sum(surface_tension.colour_laplacian_pairs(a.pairs, lap_w, ctx.m, ctx.rho, ctx.kind), axis=1)
    return surface_tension.csf_acceleration(colour_normal(ctx), lap_c, ctx.rho, ctx.kind, ctx.params)


def csf(ctx):
    a = ctx.all
    normal = colour_normal(ctx)
    kappa = surface_tension.curvature(a.pairs, a.grad_w, normal, ctx.m, ctx.rho, ctx.kind, ctx.params)
    return surface_tension.csf_curvature_acceleration(kappa, normal, ctx.rho, ctx.kind, ctx.params)


def cohesion(ctx):
    return surface_tension.cohesion_pairs(ctx.all.pairs, ctx.all.w, ctx.m, ctx.kind, ctx.params)


def transport_shift(ctx):
    a = ctx.all
    return forces.transport_shift(a.pairs, a.grad_w, ctx.m, ctx.rho, ctx.params)


def transport_drift(v_half, shift, params, dt):
    return v_half + 0.5 * dt * shift


def transport_stress(ctx):
    a = ctx.all
    return forces.transport_stress_pairs(a.pairs, a.grad_w, ctx.m, ctx.rho, ctx.v, ctx.v_move)


def concentration_gradient(ctx):
    a = ctx.all
    return density_lib.concentration_gradient(a.pairs, a.grad_w, ctx.m, ctx.rho)


def fickian_drift(v_half, shift, params, dt):
    speed = jnp.sqrt(jnp.sum(v_half * v_half, axis=-1, keepdims=True))
    return v_half - params.shift_coefficient * 0.5 * params.h * speed * shift


def delta_plus_shift(ctx):
    a = ctx.all
    return density_lib.delta_plus_gradient(a.pairs, a.grad_w, a.w, ctx.m, ctx.rho, ctx.kernel, ctx.params.h)


def delta_plus_drift(v_half, shift, params, dt):
    # δr = −CFL·Ma·(2h_s)² ∇C̃ with CFL·Ma = U dt/h_s and h_s = h/2: δr/dt = −2 U h ∇C̃,
    # U = Params.u_ref, or the largest particle speed of the step where u_ref = 0.
    speed_sq = jnp.max(jnp.sum(v_half * v_half, axis=-1))
    largest = jnp.sqrt(jnp.maximum(speed_sq, jnp.finfo(v_half.dtype).tiny))  # finite gradient at rest
    speed = jnp.where(params.u_ref > 0, params.u_ref, largest)
    return v_half - 2.0 * params.h * speed * shift
