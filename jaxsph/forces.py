"""Accelerations: symmetric pressure gradient, artificial and laminar viscosity, gravity.

Each function takes the neighbour `Pairs` (``[n, k]``), the kernel gradient
``grad_w`` = ∇_a W_ab (a `neighbors.PairVec`, zero where masked), per-particle arrays and `Params`, and
returns an acceleration ``[n, d]``. The ``*_pairs`` forms also take a block of rows
(`neighbors.row_block`): per-particle arrays stay whole, a particle's own values are read
through `neighbors.own` and the result has the block's rows. h is the kernel's support
radius throughout, also inside μ_ab (as in the seed).

- pressure (seed; Monaghan 2005 eq. 3.3):  −Σ_b m_b (p_a/ρ_a² + p_b/ρ_b²) ∇_a W_ab
- ``monaghan``:   −Σ_b m_b Π_ab ∇_a W_ab, Π_ab = (−2α c̄_ab μ_ab + β μ_ab²)/(ρ_a + ρ_b) for
  v_ab·x_ab < 0 (else 0), μ_ab = h v_ab·x_ab/(r² + εh²), c̄_ab the mean sound speed; the seed's
  form, which is Monaghan (1992) with β_M92 = β/2.
- ``simplified``: Π_ab = −4α h c̄_ab/(ρ_a + ρ_b) · v_ab·x_ab/(r² + εh²) for v_ab·x_ab < 0.
- ``laplacian``:  ν Σ_b (m_b/ρ_b) v_ba ∇²W_ab — the seed's −(μ/m_a) Σ m_b v_ab/ρ_b ∇²W_ab
  with μ/m_a = ν; simple but noisy, because ∇²W changes sign inside the support.
- ``morris``:     Σ_b m_b ν (ρ_a + ρ_b)/(ρ_a ρ_b) · (x_ab·∇_a W_ab)/(r² + εh²) · v_ab
  (Morris, Fox & Zhu 1997, eq. 8, with μ = ρν): a physical kinematic viscosity ν built on
  ∇W/r, which has one sign, instead of ∇²W.
- ``morris_normalised``: Morris's form with each pair divided by ½(N_a + N_b), N_a its own
  value at particle a on |x − x_a|²/(2d) (`morris_normaliser`); momentum-conserving.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxsph.pairs import PairVec, gather, own, pair_difference

__all__ = [
    "gravity_acceleration",
    "laplacian_pairs",
    "laplacian_viscosity",
    "monaghan_pairs",
    "monaghan_viscosity",
    "morris_pairs",
    "morris_normaliser",
    "morris_viscosity",
    "normalised_morris_pairs",
    "pressure_acceleration",
    "pressure_pairs",
    "simplified_pairs",
    "simplified_viscosity",
    "sum_pairs",
    "transport_shift",
    "transport_stress",
    "transport_stress_pairs",
]


def sum_pairs(contribution: PairVec):
    """Acceleration ``[n, d]`` from per-pair contributions (a `PairVec`).

    The right-hand side adds the pair contributions of all its terms and sums once: XLA
    fuses the pair geometry into each reduction, so one sum per term would recompute it.
    """
    return contribution.sum()


def pressure_pairs(pairs, grad_w, m, rho, p, push_only=None):
    """Pair terms (a `PairVec`) of the symmetric pressure gradient.

    ``push_only`` (``[n, k]`` bool, optional) marks pairs whose coefficient
    p_a/ρ_a² + p_b/ρ_b² is floored at zero: such a pair repels or does nothing, it never pulls
    (the fluid–wall pairs of a wall that cannot hold the fluid in tension).
    """
    pr = p / (rho * rho)
    coef = own(pr, pairs)[:, None] + gather(pr, pairs.idx)
    if push_only is not None:
        coef = jnp.where(push_only, jnp.maximum(coef, 0.0), coef)
    return grad_w * -(gather(m, pairs.idx) * coef)


def pressure_acceleration(pairs, grad_w, m, rho, p):
    """−Σ_b m_b (p_a/ρ_a² + p_b/ρ_b²) ∇_a W_ab, ``[n, d]``."""
    return sum_pairs(pressure_pairs(pairs, grad_w, m, rho, p))


def transport_shift(pairs, grad_w, m, rho, params):
    """Background-pressure correction of the transport velocity (Adami, Hu & Adams 2013).

    δa_a = −p_t Σ_b m_b (1/ρ_a² + 1/ρ_b²) ∇_a W_ab, the symmetric pressure gradient of a
    constant pressure p_t = ``Params.p_transport``: zero on an even particle distribution and
    pointing from crowded to sparse regions otherwise. ṽ = v + ½dt δa moves the particles.
    """
    inv = 1.0 / (rho * rho)
    coef = gather(m, pairs.idx) * (inv[:, None] + gather(inv, pairs.idx))
    return -params.p_transport * sum_pairs(grad_w * coef)


def transport_stress_pairs(pairs, grad_w, m, rho, v, v_transport):
    """Pair terms (a `PairVec`) of the transport-velocity extra stress."""
    a = v[:, :, None] * (v_transport - v)[:, None, :] / rho[:, None, None]  # A/ρ², [n, d, d]
    m_b = gather(m, pairs.idx)
    d = a.shape[1]
    # Row i of A_a/ρ_a² + A_b/ρ_b² as a vector per slot, dotted with ∇_a W_ab.
    rows = [PairVec(own(a[:, i, j], pairs)[:, None] + gather(a[:, i, j], pairs.idx) for j in range(d))
            for i in range(d)]
    return PairVec(m_b * row.dot(grad_w) for row in rows)


def transport_stress(pairs, grad_w, m, rho, v, v_transport):
    """(1/ρ_a) ∇·A_a with A = ρ v ⊗ (ṽ − v): Σ_b m_b (A_a/ρ_a² + A_b/ρ_b²)·∇_a W_ab, ``[n, d]``."""
    return sum_pairs(transport_stress_pairs(pairs, grad_w, m, rho, v, v_transport))


def _approach(pairs, v, h, eps):
    """v_ab·x_ab/(r² + εh²) where the pair approaches (v_ab·x_ab < 0), else 0; ``[n, k]``."""
    vx = pair_difference(v, pairs).dot(pairs.dx)
    return jnp.where(pairs.mask & (vx < 0), vx / (pairs.r**2 + eps * h * h), 0.0)


def monaghan_pairs(pairs, grad_w, m, rho, c, v, params):
    """Pair terms (a `PairVec`) of the seed's Monaghan α–β viscosity."""
    h = params.h
    mu = h * _approach(pairs, v, h, params.eps)
    c_ab = 0.5 * (own(c, pairs)[:, None] + gather(c, pairs.idx))
    pi_ab = (-2.0 * params.alpha * c_ab * mu + params.beta * mu * mu) / (own(rho, pairs)[:, None] + gather(rho, pairs.idx))
    return grad_w * -(gather(m, pairs.idx) * pi_ab)


def monaghan_viscosity(pairs, grad_w, m, rho, c, v, params):
    """Seed form of Monaghan's α–β artificial viscosity, ``[n, d]``."""
    return sum_pairs(monaghan_pairs(pairs, grad_w, m, rho, c, v, params))


def simplified_pairs(pairs, grad_w, m, rho, c, v, params):
    """Pair terms (a `PairVec`) of the seed's simplified artificial viscosity."""
    h = params.h
    c_ab = 0.5 * (own(c, pairs)[:, None] + gather(c, pairs.idx))
    pi_ab = -4.0 * params.alpha * h * c_ab / (own(rho, pairs)[:, None] + gather(rho, pairs.idx)) * _approach(
        pairs, v, h, params.eps
    )
    return grad_w * -(gather(m, pairs.idx) * pi_ab)


def simplified_viscosity(pairs, grad_w, m, rho, c, v, params):
    """Seed's simplified artificial viscosity (α and c_s only), ``[n, d]``."""
    return sum_pairs(simplified_pairs(pairs, grad_w, m, rho, c, v, params))


def laplacian_pairs(pairs, kernel, m, rho, v, params):
    """Pair terms (a `PairVec`) of the seed's Laplacian viscosity."""
    lap = jnp.where(pairs.mask, kernel.laplacian(pairs.r, params.h), 0.0)
    return pair_difference(v, pairs) * (-params.nu * (gather(m / rho, pairs.idx) * lap))


def laplacian_viscosity(pairs, kernel, m, rho, v, params):
    """ν Σ_b (m_b/ρ_b) (v_b − v_a) ∇²W_ab, ``[n, d]``."""
    return sum_pairs(laplacian_pairs(pairs, kernel, m, rho, v, params))


def _morris_coefficients(pairs, f_ab, m, rho, params):
    """m_b (1/ρ_a + 1/ρ_b) f_ab r²/(r² + εh²) ``[n, k]``, the weight of v_ab in Morris's form."""
    h = params.h
    inv = 1.0 / rho
    r2 = pairs.r**2
    return gather(m, pairs.idx) * (own(inv, pairs)[:, None] + gather(inv, pairs.idx)) * f_ab * r2 / (r2 + params.eps * h * h)


def morris_pairs(pairs, f_ab, m, rho, v, params):
    """Pair terms (a `PairVec`) of the Morris, Fox & Zhu (1997) viscosity."""
    return pair_difference(v, pairs) * (params.nu * _morris_coefficients(pairs, f_ab, m, rho, params))


def morris_normaliser(pairs, f_ab, m, rho, params):
    """N_a ``[rows]``, Morris's form applied to the quadratic field |x − x_a|²/(2d), whose
    Laplacian is 1: N_a = −(1/d) Σ_b m_b ½(1/ρ_a + 1/ρ_b) f_ab r²·r²/(r² + εh²). It is 1 on a
    full support in the continuum limit but not on a disordered particle set, where Morris's
    form then dissipates too little or too much. Rows without neighbours get 1."""
    coef = _morris_coefficients(pairs, f_ab, m, rho, params)
    norm = -0.5 * jnp.sum(coef * pairs.r**2, axis=1) / pairs.dx.dim
    return jnp.where(norm > jnp.finfo(norm.dtype).tiny, norm, 1.0)


def normalised_morris_pairs(pairs, f_ab, m, rho, v, params, norm):
    """Pair terms (a `PairVec`) of the Morris viscosity with each pair's weight divided by
    ½(N_a + N_b), ``norm`` = `morris_normaliser` ``[n]`` of every particle. The divisor is
    symmetric in a and b, so m_a times a's pair force is minus m_b times b's and linear
    momentum is conserved to rounding, as with Morris's form; on a disordered set the
    operator's error on a smooth field falls with resolution where Morris's keeps a bias of
    the disorder."""
    coef = _morris_coefficients(pairs, f_ab, m, rho, params)
    n_ab = 0.5 * (own(norm, pairs)[:, None] + gather(norm, pairs.idx))
    return pair_difference(v, pairs) * (params.nu * coef / n_ab)


def morris_viscosity(pairs, f_ab, m, rho, v, params):
    """Morris, Fox & Zhu (1997) laminar viscosity, ``[n, d]``.

    ``f_ab`` = (∂W/∂r)/r ``[n, k]`` (zero where masked), so x_ab·∇_a W_ab = f_ab r²;
    (ρ_a + ρ_b)/(ρ_a ρ_b) is evaluated as 1/ρ_a + 1/ρ_b.
    """
    return sum_pairs(morris_pairs(pairs, f_ab, m, rho, v, params))


def gravity_acceleration(n, params, dtype):
    """The body force ``Params.gravity`` broadcast to ``[n, d]``."""
    g = jnp.asarray(params.gravity, dtype)
    return jnp.broadcast_to(g[None, :], (n, g.shape[-1]))
