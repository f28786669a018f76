"""The generalized wall boundary condition of Adami, Hu & Adams (2012).

Walls are layers of fixed particles (enough to fill the kernel support behind the wall). Before
the forces are evaluated, each wall particle w takes from its fluid neighbours f

    p_w = [Σ_f p_f W_wf + (g − a_w)·Σ_f ρ_f (x_w − x_f) W_wf] / Σ_f W_wf     (Adami eq. 27)
    ρ_w = EOS⁻¹(p_w)            (the scheme's EOS, handed in as an `eos.Equation`)
    ṽ_w = 2 v_w − Σ_f v_f W_wf / Σ_f W_wf   (no-slip; free-slip: ṽ_w = Σ_f v_f W_wf / Σ_f W_wf)

v_w is the prescribed wall velocity (``State.v`` of the wall particle; walls move at constant
velocity, so a_w = 0 and a moving lid keeps its place). The fluid then sees p_w and ρ_w in the
pressure gradient and the continuity equation (with v_w) and ṽ_w in the viscous terms, so the
pressure holds the fluid off the wall and the ghost velocity imposes the slip condition.
A wall particle without fluid neighbours gets p_w = 0 and ṽ_w = v_w (it acts on nobody).
With ``Model(wall_suction=False)`` p_w is floored at 0 (ρ_w then at the density of zero
pressure), and the right-hand side floors each fluid–wall pair of the pressure gradient at
zero too (`forces.pressure_pairs`): walls only push.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxsph.kinds import FLUID, WALL
from jaxsph.pairs import gather, gather_vector, own, row_block

__all__ = ["WallValues", "free_slip_velocity", "no_slip_velocity", "wall_rows", "wall_values"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class WallValues:
    """Per-particle values the fluid sees: ρ, p ``[n]`` and the viscous velocity ``[n, d]``.

    Fluid particles keep their own values; only wall particles are replaced.
    """

    rho: jax.Array
    p: jax.Array
    v_viscous: jax.Array


def no_slip_velocity(v_wall, v_fluid):
    """Ghost velocity of a no-slip wall: 2 v_w − ṽ_f (the fluid's velocity mirrored)."""
    return 2.0 * v_wall - v_fluid


def free_slip_velocity(v_wall, v_fluid):
    """Ghost velocity of a free-slip wall: the fluid's own ṽ_f (no shear at the wall)."""
    return v_fluid


def wall_values(model, pairs, w, kind, rho, p, v, params, block=None, *, ghost_velocity, equation) -> WallValues:
    """Adami's wall pressure, density and ghost velocity (see the module docstring).

    Args:
      model: the `Model` (``eos``, ``gravity``, ``wall_suction``).
      pairs: neighbour `Pairs`; w: kernel values W_ab ``[n, k]``, zero where masked.
      kind: particle kinds ``[n]``; rho, p: fluid densities and pressures ``[n]``;
      v: velocities ``[n, d]`` (prescribed for walls); params: `Params`.
      block: optional static ``(start, stop)`` holding every wall particle (the wall block of
        `rhs.row_blocks`): only those rows are evaluated, the others keep their values.
      ghost_velocity: ``(v_wall, v_fluid) -> ṽ_w`` of the wall condition (`no_slip_velocity`,
        `free_slip_velocity`; `jaxsph.terms.WALLS` maps ``Model.walls`` to one).
      equation: the scheme's `eos.Equation` (its inverse gives ρ_w from p_w); None for a
        scheme that solves for the pressure itself: the walls then keep their ρ and p and
        give only the ghost velocity.
    """
    if block is None:
        return wall_rows(model, pairs, w, kind, rho, p, v, params, ghost_velocity, equation)
    start, stop = block
    part = wall_rows(model, row_block(pairs, start, stop), w[start:stop], kind, rho, p, v, params, ghost_velocity,
                     equation)
    return WallValues(
        rho=jax.lax.dynamic_update_slice(rho, part.rho, (start,)),
        p=jax.lax.dynamic_update_slice(p, part.p, (start,)),
        v_viscous=jax.lax.dynamic_update_slice(v, part.v_viscous, (start, 0)),
    )


def wall_rows(model, pairs, w, kind, rho, p, v, params, ghost_velocity, equation) -> WallValues:
    """`wall_values` of the rows of ``pairs`` only (all rows, a block cut by `row_block` or a
    tile), as ``[rows]`` arrays; fluid rows keep their own values."""
    kind_rows, rho_rows, p_rows, v_rows = (own(a, pairs) for a in (kind, rho, p, v))
    wall = kind_rows == WALL
    w_f = w * gather(kind == FLUID, pairs.idx)
    sum_w = jnp.sum(w_f, axis=1)
    has_fluid = wall & (sum_w > 0)
    inv = jnp.where(has_fluid, 1.0 / jnp.where(has_fluid, sum_w, 1.0), 0.0)
    v_f = (gather_vector(v, pairs.idx) * w_f).sum() * inv[:, None]
    v_ghost = jnp.where(has_fluid[:, None], ghost_velocity(v_rows, v_f), v_rows)
    v_viscous = jnp.where(wall[:, None], v_ghost, v_rows)
    if equation is None:
        return WallValues(rho=rho_rows, p=p_rows, v_viscous=v_viscous)
    p_sum = jnp.sum(w_f * gather(p, pairs.idx), axis=1)
    if model.gravity:
        g = jnp.asarray(params.gravity, rho.dtype)
        rho_r = (pairs.dx * (w_f * gather(rho, pairs.idx))).sum()
        p_sum = p_sum + rho_r @ g
    p_w = p_sum * inv
    if not model.wall_suction:
        p_w = jnp.maximum(p_w, 0.0)
    # The density of a strongly negative wall pressure is floored at rho_min_ratio·ρ0
    # (below it the inverse Tait law has no real value).
    p_floor = equation.pressure(params.rho_min_ratio * params.rho0, params)
    rho_w = equation.density(jnp.maximum(p_w, p_floor), params)
    return WallValues(
        rho=jnp.where(wall, jnp.where(has_fluid, rho_w, params.rho0), rho_rows),
        p=jnp.where(wall, p_w, p_rows),
        v_viscous=v_viscous,
    )
