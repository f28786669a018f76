"""Density: summation and the continuity equation in the seed's two forms.

- summation:             ρ_a = Σ_b m_b W_ab, self term included (Monaghan 2005, eq. 2.5)
- continuity:            dρ_a/dt = Σ_b m_b v_ab·∇_a W_ab (symmetric, Galilean invariant)
- continuity_divergence: dρ_a/dt = −ρ_a Σ_b (m_b/ρ_b) v_b·∇_a W_ab (−ρ ∇·v, first gradient form)
- density diffusion (δ-SPH, Molteni & Colagrossi 2009), added to either continuity form:
  D_a = δ h_s c0 · 2 Σ_b (m_b/ρ_b) ψ_ab (x_ab·∇_a W_ab)/(r² + εh²), ψ_ab = ρ_a − ρ_b

All functions take the neighbour `Pairs` (scalars ``[n, k]``, vectors a `neighbors.PairVec`) and
per-particle arrays (``[n]`` or ``[n, d]``) and return ``[n]`` (``[n, d]`` for gradients). Pairs outside the support or in empty slots are masked.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxsph.kinds import FLUID
from jaxsph.pairs import gather, gather_vector, own, pair_difference, pair_sum, slot_sums

__all__ = [
    "concentration_gradient",
    "continuity_divergence_rate",
    "continuity_pairs",
    "continuity_rate",
    "density_diffusion_pairs",
    "density_diffusion_rate",
    "density_summation",
]


def density_summation(pairs, m, kernel, h, w=None):
    """ρ_a = m_a W(0, h) + Σ_{b≠a} m_b W(r_ab, h); ``w`` = W_ab ``[n, k]`` if already known."""
    if w is None:
        w = jnp.where(pairs.mask, kernel.w(pairs.r, h), 0.0)
    m_a = own(m, pairs)
    return m_a * kernel.w(jnp.zeros_like(m_a), h) + jnp.sum(w * gather(m, pairs.idx), axis=1)


def continuity_pairs(pairs, grad_w, m, v):
    """Pair terms ``[rows, k]`` of the continuity rate: m_b (v_a − v_b)·∇_a W_ab."""
    return gather(m, pairs.idx) * pair_difference(v, pairs).dot(grad_w)


def continuity_rate(pairs, grad_w, m, v):
    """dρ_a/dt = Σ_b m_b (v_a − v_b)·∇_a W_ab; ``grad_w`` is a `PairVec`, zero where masked."""
    return jnp.sum(continuity_pairs(pairs, grad_w, m, v), axis=1)


def continuity_divergence_rate(pairs, grad_w, m, rho, v):
    """dρ_a/dt = −ρ_a Σ_b (m_b/ρ_b) v_b·∇_a W_ab (the seed's first form)."""
    vol_b = gather(m / rho, pairs.idx)
    return -own(rho, pairs) * jnp.sum(vol_b * gather_vector(v, pairs.idx).dot(grad_w), axis=1)


def concentration_gradient(pairs, grad_w, m, rho):
    """∇C_a = Σ_b (m_b/ρ_b) ∇_a W_ab, the gradient of the particle concentration, ``[n, d]``.

    Zero on an even particle distribution; it points towards crowded regions.
    """
    return pair_sum(gather(m / rho, pairs.idx), grad_w)


# Constants of the δ⁺-SPH shifting (Sun et al. 2017, after Monaghan's 2000 anti-clumping term):
# R and n of the pair weight 1 + R (W_ab/W(Δx))^n, and the bounds of λ, the smallest
# eigenvalue of the renormalisation matrix, that mark free-surface (λ < 0.4) and near-surface
# (λ <= 0.75) particles (Marrone et al. 2010).
DELTA_PLUS_R = 0.2
DELTA_PLUS_N = 4
SURFACE_LAMBDA = 0.4
NEAR_SURFACE_LAMBDA = 0.75


def smallest_eigenvalue(a):
    """Smallest eigenvalue of symmetric matrices ``a`` ``[n, d, d]`` (d <= 3), in closed form."""
    d = a.shape[-1]
    if d == 1:
        return a[:, 0, 0]
    if d == 2:
        half_tr = 0.5 * (a[:, 0, 0] + a[:, 1, 1])
        half_diff = 0.5 * (a[:, 0, 0] - a[:, 1, 1])
        return half_tr - jnp.sqrt(half_diff * half_diff + a[:, 0, 1] * a[:, 1, 0])
    # Symmetric 3×3: the trigonometric solution of the characteristic cubic.
    q = jnp.trace(a, axis1=1, axis2=2) / 3.0
    off = a[:, 0, 1] ** 2 + a[:, 0, 2] ** 2 + a[:, 1, 2] ** 2
    diag = jnp.diagonal(a, axis1=1, axis2=2) - q[:, None]
    p = jnp.sqrt((jnp.sum(diag * diag, axis=1) + 2.0 * off) / 6.0)
    safe_p = jnp.where(p > 0, p, 1.0)
    b = (a - q[:, None, None] * jnp.eye(3, dtype=a.dtype)) / safe_p[:, None, None]
    r = jnp.clip(0.5 * jnp.linalg.det(b), -1.0, 1.0)
    phi = jnp.arccos(r) / 3.0
    return jnp.where(p > 0, q + 2.0 * p * jnp.cos(phi + 2.0 * jnp.pi / 3.0), q)


def delta_plus_gradient(pairs, grad_w, w, m, rho, kernel, h, surface: bool = True):
    """The concentration gradient of δ⁺-SPH shifting (Sun et al. 2017), ``[n, d]``.

    ∇C̃_a = Σ_b [1 + R (W_ab/W(Δx_a))^n] (m_b/ρ_b) ∇_a W_ab with R = 0.2, n = 4 and
    Δx_a = (m_a/ρ_a)^(1/d) the particle's own spacing: the weight also pushes apart pairs
    closer than Δx (the anti-clumping term). Near a free surface the shift must not carry
    particles out of the fluid: with λ_a the smallest eigenvalue of the renormalisation matrix
    Σ_b (m_b/ρ_b)(x_b − x_a) ⊗ ∇_a W_ab (1 inside the fluid, about ½ on a free surface), a
    particle with λ < 0.4 is not shifted and one with λ <= 0.75 only along the surface
    (the component along n = ∇C/|∇C| is removed). ``surface=False`` leaves that treatment out.
    """
    vol = m / rho
    vol_b = gather(vol, pairs.idx)
    spacing = own(vol, pairs) ** (1.0 / pairs.dx.dim)
    w_ref = kernel.w(spacing, h)
    weight = 1.0 + DELTA_PLUS_R * (w / w_ref[:, None]) ** DELTA_PLUS_N
    if not surface:
        return pair_sum(vol_b * weight, grad_w)
    d = pairs.dx.dim
    # The shift's sum, ∇C (`concentration_gradient`) and the renormalisation matrix
    # Σ_b V_b (x_b − x_a) ⊗ ∇_a W_ab (x_b − x_a = −x_ab) in one pass over the slots.
    weighted = grad_w * vol_b
    sums = slot_sums(*(grad_w * (vol_b * weight)).parts, *weighted.parts,
                     *(a * b for a in pairs.dx.parts for b in weighted.parts))
    shift, grad_c = jnp.stack(sums[:d], axis=-1), jnp.stack(sums[d:2 * d], axis=-1)
    renorm = -jnp.stack(sums[2 * d:], axis=-1).reshape(-1, d, d)
    # λ only selects a branch, so no derivative flows through it.
    lam = jax.lax.stop_gradient(smallest_eigenvalue(0.5 * (renorm + jnp.swapaxes(renorm, 1, 2))))
    sq = jnp.sum(grad_c * grad_c, axis=1, keepdims=True)
    normal = jnp.where(sq > 0, grad_c / jnp.sqrt(jnp.where(sq > 0, sq, 1.0)), 0.0)
    tangential = shift - jnp.sum(shift * normal, axis=1, keepdims=True) * normal
    near = (lam <= NEAR_SURFACE_LAMBDA)[:, None]
    shift = jnp.where(near, tangential, shift)
    return jnp.where((lam < SURFACE_LAMBDA)[:, None], 0.0, shift)


def density_diffusion_pairs(pairs, f_ab, m, rho, kind, params, c0, gravity=None):
    """Pair terms ``[rows, k]`` of the δ-SPH density diffusion (`density_diffusion_rate`):
    δ h_s c0 · 2 (m_b/ρ_b) ψ_ab f_ab r²/(r² + εh²) over fluid neighbours b. The rows of
    non-fluid particles are not masked here; `density_diffusion_rate` masks their sums."""
    psi = own(rho, pairs)[:, None] - gather(rho, pairs.idx)
    if gravity is not None:
        g = jnp.asarray(gravity, rho.dtype)
        psi = psi - params.rho0 / (c0 * c0) * pairs.dx.dot(g)
    h = params.h
    r2 = pairs.r**2
    weight = gather(m / rho, pairs.idx) * f_ab * r2 / (r2 + params.eps * h * h)
    weight = jnp.where(gather(kind == FLUID, pairs.idx), weight, 0.0)
    return (params.delta * h * c0) * (weight * psi)  # δ · h_s c0 · 2, h_s = h/2


def density_diffusion_rate(pairs, f_ab, m, rho, kind, params, c0, gravity=None):
    """δ-SPH density diffusion D_a = δ h_s c0 ∇²ρ (Molteni & Colagrossi 2009), ``[n]``.

    ∇²ρ_a ≈ 2 Σ_b (m_b/ρ_b) ψ_ab f_ab r²/(r² + εh²) with f_ab = (∂W/∂r)/r (so that
    x_ab·∇_a W_ab = f_ab r²) and ψ_ab = ρ_a − ρ_b over fluid neighbours. h_s = h/2 is the
    smoothing length of the literature (h is the support radius here), so δ = 0.1 means what
    it means in the δ-SPH papers. With ``gravity`` (a ``[d]`` vector), the hydrostatic part
    of the density difference, ρ^H_a − ρ^H_b = (ρ0/c0²) g·x_ab, is subtracted from ψ_ab
    (Fourtakas et al. 2019): a fluid at rest then has no diffusive flux.

    Args:
      pairs: neighbour `Pairs`; f_ab: (∂W/∂r)/r ``[n, k]``, zero where masked.
      m, rho: masses and densities ``[n]``; kind: particle kinds ``[n]``.
      params: `Params` (h, eps, delta, rho0); c0: reference sound speed (scalar).
      gravity: body-force vector ``[d]`` or None.
    """
    rate = jnp.sum(density_diffusion_pairs(pairs, f_ab, m, rho, kind, params, c0, gravity), axis=1)
    return jnp.where(own(kind == FLUID, pairs), rate, 0.0)
