"""Surface tension: the colour-field (CSF) model and the cohesion force of the seed.

With c = 1 on fluid particles (a single fluid in void) and V_b = m_b/ρ_b:

- colour field   c_a = Σ_b V_b W_ab;  normal n_a = ∇c_a = Σ_b V_b ∇_a W_ab (it points into
  the fluid and vanishes in the interior);  ∇²c_a = Σ_b V_b ∇²W_ab
- ``csf`` (Brackbill, Kothe & Zemach 1992):  dv_a/dt = σ κ_a n̂_a δ_a/ρ_a with the curvature
  κ = −∇·n̂ of `curvature` and the single-phase surface delta δ = 2|∇c| (see
  `csf_curvature_acceleration`), i.e. 2σκ_a n_a/ρ_a on particles with |n_a| >
  ``NORMAL_THRESHOLD``/h (interior particles feel nothing, and nothing divides by a
  vanishing |n|). Integrated across the interface the force is σκ along the inward normal,
  so a drop of radius R holds a pressure jump Δp = σ/R (2D) or 2σ/R (3D); σ =
  ``Params.sigma`` in N/m (N/m^(d−2) per unit depth in 2D).
- ``csf_laplacian`` (Müller et al. 2003, the seed's form):  dv_a/dt = −(σ/ρ_a) ∇²c_a n_a/|n_a|
  under the same threshold. On a single fluid in void ∇²c > 0 at the outermost particles,
  so it pushes them out; kept for fluids surrounded by particles.
- ``cohesion`` (the seed's):  dv_a/dt = −(κ/m_a) Σ_b m_b W_ab x_ab,  κ = ``Params.sigma``.
  A pairwise attraction with no physical σ: its effective σ follows from the Laplace
  pressure of a resting drop and is calibrated in ``experiments/droplets.py``.

All act between fluid particles only.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxsph.kinds import FLUID
from jaxsph.pairs import PairVec, gather, gather_vector

__all__ = [
    "NORMAL_THRESHOLD",
    "capillary_dt",
    "cohesion_pairs",
    "colour_normal_pairs",
    "csf_acceleration",
    "csf_curvature_acceleration",
    "curvature",
]

NORMAL_THRESHOLD = 0.1


def _fluid_volumes(pairs, m, rho, kind):
    """V_b = m_b/ρ_b at the neighbour slots, zero for non-fluid neighbours, ``[n, k]``."""
    return jnp.where(gather(kind == FLUID, pairs.idx), gather(m / rho, pairs.idx), 0.0)


def colour_normal_pairs(pairs, grad_w, m, rho, kind):
    """Pair terms (a `PairVec`) of the normal n = ∇c over fluid neighbours."""
    return grad_w * _fluid_volumes(pairs, m, rho, kind)


def colour_laplacian_pairs(pairs, lap_w, m, rho, kind):
    """Pair terms ``[n, k]`` of ∇²c = Σ_b V_b ∇²W_ab over fluid neighbours."""
    return _fluid_volumes(pairs, m, rho, kind) * lap_w


def csf_acceleration(normal, laplacian_c, rho, kind, params):
    """−(σ/ρ) ∇²c n/|n| where |n| > NORMAL_THRESHOLD/h (else 0), fluid particles only, ``[n, d]``."""
    norm2 = jnp.sum(normal * normal, axis=-1)
    threshold = (NORMAL_THRESHOLD / params.h) ** 2
    surface = (kind == FLUID) & (norm2 > threshold)
    inv = jnp.where(surface, 1.0 / jnp.sqrt(jnp.where(surface, norm2, 1.0)), 0.0)
    return -(params.sigma / rho * laplacian_c * inv)[:, None] * normal


def cohesion_pairs(pairs, w, m, kind, params):
    """Pair terms (a `PairVec`) of −(κ/m_a) Σ_b m_b W_ab x_ab over fluid neighbours."""
    m_b = jnp.where(gather(kind == FLUID, pairs.idx), gather(m, pairs.idx), 0.0)
    coef = -params.sigma * m_b * w / jnp.where(m > 0, m, 1.0)[:, None]
    return pairs.dx * coef


def capillary_dt(rho, params):
    """The capillary limit 0.25·sqrt(ρ h³/(2πσ)) (Brackbill et al. 1992), with ρ = ρ0."""
    tiny = jnp.finfo(jnp.asarray(rho).dtype).tiny
    return 0.25 * jnp.sqrt(params.rho0 * params.h**3 / (2.0 * jnp.pi * jnp.maximum(params.sigma, tiny)))


def curvature(pairs, grad_w, normal, m, rho, kind, params):
    """κ_a = −∇·n̂ from the unit normals n̂ = n/|n| of surface particles, ``[n]``.

    Only the tangential part of the divergence is taken, with a tangential normalisation
    (P = I − n̂_a n̂_aᵀ the projection onto the tangent plane of particle a):

        κ_a = −Σ_b V_b (n̂_b − n̂_a)·P∇_a W_ab / N_a,   N_a = −1/(d−1) Σ_b V_b (P x_ab)·(P∇_a W_ab)

    over neighbours b with a valid normal (|n_b| > NORMAL_THRESHOLD/h). Those neighbours
    lie in a layer about two particles thick, spread along the surface but not across it;
    the isotropic normalisation −(1/d) Σ V x·∇W would count the missing normal extent and
    return about twice the curvature on a well-resolved outline, and a packing-dependent
    multiple of it otherwise (2.0/R on a lattice-cut drop, 1.4/R once it relaxes). The
    tangential form gives 1.04/R (spread 0.08/R) on relaxed drops at 15 and 30 particles per
    radius. κ is 0 where the particle has no valid normal, and everywhere in 1D (a line has
    no tangent plane).
    """
    norm2 = jnp.sum(normal * normal, axis=-1)
    dim = normal.shape[-1]
    if dim == 1:
        return jnp.zeros_like(norm2)
    valid = (kind == FLUID) & (norm2 > (NORMAL_THRESHOLD / params.h) ** 2)
    n_hat = jnp.where(valid[:, None], normal / jnp.sqrt(jnp.where(valid, norm2, 1.0))[:, None], 0.0)
    vol_b = jnp.where(gather(valid, pairs.idx), _fluid_volumes(pairs, m, rho, kind), 0.0)
    n_b = gather_vector(n_hat, pairs.idx)
    n_a = PairVec.of_rows(n_hat)
    tangential_grad = grad_w - n_a * n_a.dot(grad_w)
    div = jnp.sum(vol_b * (n_b - n_a).dot(tangential_grad), axis=1)
    # (P x)·(P ∇W) = x·P∇W since P is a symmetric projection.
    weight = -jnp.sum(vol_b * pairs.dx.dot(tangential_grad), axis=1) / (dim - 1)
    ok = valid & (weight > 0)
    return jnp.where(ok, -div / jnp.where(ok, weight, 1.0), 0.0)


def csf_curvature_acceleration(kappa, normal, rho, kind, params):
    """2σ κ n/ρ (Brackbill et al. 1992 with the single-phase delta; n = ∇c points into the
    fluid), fluid only, ``[n, d]``.

    The surface delta of a free surface is 2|∇c|, not |∇c|: c keeps falling to 0 over the
    void beyond the outermost particles, where no particle samples its gradient, so
    Σ_a V_a |∇c_a| is half the interface area (measured: 0.49-0.50 of the perimeter on
    lattice-cut and relaxed drops at 15 and 30 particles per radius).
    """
    return jnp.where((kind == FLUID)[:, None], (2.0 * params.sigma * kappa / rho)[:, None] * normal, 0.0)
