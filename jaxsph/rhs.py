"""The right-hand side of weakly compressible SPH, composed from the terms a `Model` names.

``make_rhs(model, space, equation=...)`` returns a pure function

    rhs(x, v, rho, m, kind, idx, params, rho_dt=0) -> Derivatives(acc, drho, rho, p)

evaluated on a dense neighbour list ``idx`` ``[n, k]``. Its terms are the registry entries
the model names (`jaxsph.terms`); terms the model leaves out are not traced at all
(Python-level composition), so they cost nothing in the compiled step:

    dv_a/dt = pressure gradient + [viscosity] + [artificial viscosity] + [gravity]
              + [surface tension]                                         (fluid only)
    ρ_a     = Σ m_b W_ab                                        (summation), or
    ρ_a    ← ρ_a + rho_dt · (dρ_a/dt(x, v) + [δ-SPH diffusion])    (continuity forms)
    p_a     = EOS(ρ_a) (the scheme's, `make_rhs`'s ``equation``);  [walls: ρ_w, p_w, ghost velocity from the fluid (`jaxsph.walls`)]
              [the viscosity's per-particle values, `terms.Viscosity.prepare`]

Each term is traced under a `jax.named_scope` of its family and option (``viscosity_morris``,
``density_continuity``, ``pressure``, ...), so that a profile or the compiled program's
metadata reads by term.

Under the continuity forms the density rate and the forces share one pass over the pairs:
with ``rho_dt`` > 0 the density is first advanced by rho_dt with the rate at (x, v) and the
pressure is taken from the advanced density (the drift of the leapfrog step); with
``rho_dt`` = 0 the pressure uses ``rho`` as given (the symplectic Euler step).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import density as density_lib
from jaxsph import forces
from jaxsph.errors import ConfigError
from jaxsph.kernels import get_kernel
from jaxsph.kinds import FLUID, PAD, WALL, kind_block
from jaxsph.pairs import gather, pair_geometry
from jaxsph.terms import Context, PairData, model_terms
from jaxsph.walls import wall_rows as wall_rows_values
from jaxsph.zones import buffer_mask

__all__ = ["TILE_ABOVE_BYTES", "TILE_SLOTS", "Derivatives", "RowBlocks", "make_rhs", "pair_bytes", "row_blocks",
           "tile_rows"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Derivatives:
    """Output of the right-hand side.

    Attributes:
      acc: dv/dt ``[n, d]`` (zero for non-fluid particles).
      drho: dρ/dt ``[n]`` (zeros under summation density).
      rho: density used for this evaluation ``[n]`` (the summed one under summation).
      p: pressure ``[n]``.
      shift: drift correction ``[n, d]`` of the model's shifting term (`terms.SHIFTING`): the
        transport-velocity acceleration δa, or the concentration gradient ∇C for particle
        shifting (None without either).
    """

    acc: jax.Array
    drho: jax.Array
    rho: jax.Array
    p: jax.Array
    shift: jax.Array | None = None


class RowBlocks(NamedTuple):
    """Static row blocks of a scene: ``(start, stop)`` of its fluid and of its wall particles
    (None where they do not form one block), found on the host by `row_blocks`; and the rows
    whose accelerations and shifts are wanted (None: all), the owned rows of a device of a
    split run (`jaxsph.run.slabs`), whose halo rows need only their density and wall values."""

    fluid: tuple[int, int] | None
    wall: tuple[int, int] | None
    moving: tuple[int, int] | None = None


def row_blocks(model, kind) -> RowBlocks | None:
    """The `RowBlocks` of a concrete ``kind`` for ``model`` (None if neither block helps).

    The wall block is used only with walls; the fluid block only where every term of the
    model takes a block of rows (`terms.ModelTerms.row_block`: continuity density, no surface
    tension, no transport velocity or shifting), because the other terms need every
    particle's own row.
    """
    wall = kind_block(kind, WALL) if model.walls != "none" else None
    fluid = kind_block(kind, FLUID) if model_terms(model).row_block else None
    if fluid is not None and fluid == (0, len(np.asarray(kind))):
        fluid = None  # every row is fluid: nothing to skip
    return None if wall is None and fluid is None else RowBlocks(fluid, wall)


TILE_SLOTS = 1 << 17
"""Neighbour slots per tile of a tiled right-hand side (`tile_rows`)."""
MIN_TILES = 8
"""A list of fewer tiles than this is evaluated whole."""
TILE_ABOVE_BYTES = {1: 1 << 30, 2: 1 << 30, 3: 1 << 29}
"""Per dimension, a list whose pair data (`pair_bytes`) is smaller than this is evaluated
whole. In 2D the short rows leave a tile's geometry, made again in each pass, a large share
of the step, so 2D lists run whole to twice the 3D size (docs/architecture.md, Tiles)."""


def pair_bytes(n: int, k: int, dim: int, itemsize: int) -> int:
    """Bytes of the pair data of a whole list ``[n, k]``: per slot the displacement and the
    kernel gradient (d values each), the distance, the kernel and its radial derivative,
    and the mask and index."""
    return n * k * ((2 * dim + 3) * itemsize + 5)


def tile_rows(n: int, k: int, dim: int, itemsize: int, terms) -> int | None:
    """Rows per tile of the right-hand side for a list ``[n, k]``, or None to evaluate it whole.

    A model whose terms are all row-local (`terms.ModelTerms.row_local`) evaluates a list of
    at least `MIN_TILES` tiles of `TILE_SLOTS` slots, whose whole pair data would take
    `TILE_ABOVE_BYTES` [dim] or more, tile by tile (`lax.map`): each tile's pair geometry and
    kernel values are made, used and dropped, and made again in the next pass, instead of
    arrays ``[n, k]`` (d of them per vector) of the whole list held through the step. The values
    are those of the whole evaluation; tiles trade time for memory.
    """
    rows = max(64, TILE_SLOTS // max(k, 1))
    long_enough = n >= MIN_TILES * rows and pair_bytes(n, k, dim, itemsize) >= TILE_ABOVE_BYTES[dim]
    return rows if terms.row_local and long_enough else None


def stored(make, always):
    """``make()``, its arrays stored in buffers of their own: the result of a conditional on
    ``always`` (a traced predicate that is always true).

    XLA:CPU drops optimisation barriers. Inside the loop over tiles, a tile's pair data with
    one consumer per pass would be fused into that pass's reductions and re-derived there,
    slot by slot, in a scalar loop; a conditional's results are buffers, so the reductions
    read stored pair data, as they do for a whole list.
    """
    def blank():
        return jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), jax.eval_shape(make))

    return jax.lax.cond(always, make, blank)


def _added(total, term):
    return term if total is None else total + term


def make_rhs(model, space, blocks: RowBlocks | None = None, *, equation):
    """Build the right-hand side for ``model`` in the `Space` ``space`` (see module docstring).

    ``equation``: the scheme's `eos.Equation` (pressure from ρ, its inverse for the walls,
    the sound speed of δ-SPH), handed in by the scheme (`jaxsph.schemes`); None leaves the
    pressure out (p = 0, no pressure gradient, walls give only their ghost velocity): the
    non-pressure right-hand side of an incompressible scheme, which solves for p itself.

    ``blocks`` (static `RowBlocks` or None): with a wall block the wall pass runs over those
    rows only (`walls.wall_values`); with a fluid block the density rate and the forces are
    evaluated on the fluid rows only (wall rows get zeros, as they would after masking); with
    a block of moving rows the forces and the shift are evaluated on those only (zeros
    elsewhere).
    Long lists of row-local models are evaluated in tiles (`tile_rows`). The values are those
    of the full evaluation.
    """
    if equation is None and model.density_diffusion:
        raise ConfigError("Model.density_diffusion: δ-SPH takes its sound speed from the equation of state, "
                          "and this right-hand side has none (equation=None); use density_diffusion=False")
    kernel = get_kernel(model.kernel, model.dim)
    terms = model_terms(model)
    wall_rows = blocks.wall if blocks is not None else None
    open_domain = bool(getattr(getattr(space, "domain", None), "zones", ()))
    fluid_rows = blocks.fluid if blocks is not None and terms.row_block else None
    moving_rows = blocks.moving if blocks is not None else None
    if fluid_rows is not None and moving_rows is not None:
        raise ValueError("make_rhs: a fluid block and a block of moving rows do not combine")

    def rhs(x, v, rho, m, kind, idx, params, rho_dt=0.0, v_transport=None) -> Derivatives:
        h = params.h
        n, k = idx.shape
        tile = tile_rows(n, k, x.shape[1], x.dtype.itemsize, terms)

        def pair_data(idx_rows, offset=None):
            pairs = pair_geometry(space, x, idx_rows, h, offset)
            f_ab = jnp.where(pairs.mask, kernel.dw_dr_over_r(pairs.r, h), 0.0)
            w_ab = jnp.where(pairs.mask, kernel.w(pairs.r, h), 0.0) if terms.needs_w else None
            # A barrier for a backend that keeps it: the pair geometry stored once, not re-derived
            # in each reduction that consumes it. XLA:CPU drops barriers (its compiled step is
            # the same without); it stores a whole list's pair data, which has several
            # consumers, and a tile's through `stored`.
            pairs, f_ab, w_ab = jax.lax.optimization_barrier((pairs, f_ab, w_ab))
            return PairData(pairs, pairs.dx * f_ab, f_ab, w_ab)

        all_pairs = pair_data(idx) if tile is None else None

        def over_rows(fn, span):
            """``fn(data)`` on the `PairData` of the rows ``span`` = (start, stop): one call on
            the rows of the whole list's data, or one per tile (the last tile ends at stop)."""
            lo, hi = span
            if tile is None:
                return fn(all_pairs if (lo, hi) == (0, n) else all_pairs.block(lo, hi))
            size = min(tile, hi - lo)
            count = -(-(hi - lo) // size)
            starts = jnp.minimum(lo + size * jnp.arange(count, dtype=jnp.int32), hi - size)
            out = jax.lax.map(lambda s: fn(stored(lambda: pair_data(jax.lax.dynamic_slice_in_dim(idx, s, size), s),
                                                  s >= 0)), starts)
            overlap = count * size - (hi - lo)  # rows the last tile shares with the one before
            return jax.tree_util.tree_map(
                lambda a: jnp.concatenate([a[:-1].reshape((-1,) + a.shape[2:]), a[-1, overlap:]]), out)

        def place(a, span, fill):
            """Rows ``span`` of a per-particle array: ``a`` there, ``fill`` (``[n, ...]``) elsewhere."""
            if span == (0, n):
                return a
            return jax.lax.dynamic_update_slice(fill, a, (span[0],) + (0,) * (a.ndim - 1))

        fluid = kind == FLUID
        every_row = (0, n)
        force_rows = fluid_rows or every_row
        accelerated = moving_rows or force_rows
        # Particles move with the transport velocity when the model has one.
        v_move = v if v_transport is None else v_transport

        def context(data, rho, p=None, v_viscous=None, prepared=None):
            """The whole `Context` of a span's pair data (its rows are the block; a tile is also
            `all`) at one stage: the density terms read it before the pressure, the wall values
            and the viscosity's per-particle values are known (None), the forces after."""
            return Context(model=model, params=params, kernel=kernel, all=all_pairs if tile is None else data,
                           block=data, x=x, v=v, m=m, kind=kind, rho=rho, p=p, v_viscous=v_viscous, v_move=v_move,
                           prepared=prepared)

        if terms.density.summation is not None:
            with jax.named_scope(f"density_{model.density}"):
                summed = over_rows(lambda d: terms.density.summation(context(d, rho)), every_row)
            # A PAD particle (padding, or a retired one) keeps its density: with no mass of its
            # own it would sum to (nearly) nothing, and its k = p/ρ² would overflow.
            rho = jnp.where(kind == PAD, rho, summed)
            drho = jnp.zeros_like(rho)
        else:
            def rate(d):
                if not model.density_diffusion:
                    return terms.density.rate(context(d, rho))
                c0 = equation.sound_speed(params.rho0, params)
                g = params.gravity if model.gravity else None
                if terms.density.rate_pairs is None:
                    return terms.density.rate(context(d, rho)) + density_lib.density_diffusion_rate(
                        d.pairs, d.f_ab, m, rho, kind, params, c0, g)
                # One sum over the slots of both terms' pair contributions (see forces.sum_pairs);
                # the rows of non-fluid particles are zeroed below.
                diffusion = density_lib.density_diffusion_pairs(d.pairs, d.f_ab, m, rho, kind, params, c0, g)
                return jnp.sum(terms.density.rate_pairs(context(d, rho)) + diffusion, axis=1)

            with jax.named_scope(f"density_{model.density}"):
                drho = place(over_rows(rate, force_rows), force_rows, jnp.zeros_like(rho))
            drho = jnp.where(fluid, drho, 0.0)
            rho = rho + rho_dt * drho

        p = jnp.zeros_like(rho) if equation is None else equation.pressure(rho, params)
        v_visc = v
        if terms.walls is not None:
            span = wall_rows or every_row
            # Walls extrapolate from the open boundaries' buffers as from the fluid.
            kind_w = jnp.where(buffer_mask(kind), FLUID, kind) if open_domain else kind
            with jax.named_scope(f"walls_{model.walls}"):
                ghost = over_rows(lambda d: wall_rows_values(model, d.pairs, d.w, kind_w, rho, p, v, params,
                                                             terms.walls.ghost_velocity, equation), span)
            rho, p, v_visc = place(ghost.rho, span, rho), place(ghost.p, span, p), place(ghost.v_viscous, span, v)
        prepared = None
        if terms.viscosity is not None and terms.viscosity.prepare is not None:
            with jax.named_scope(f"viscosity_{model.viscosity}"):
                prepared = over_rows(lambda d: terms.viscosity.prepare(context(d, rho, p, v_visc)), every_row)

        def on(data):
            """The forces' whole `Context` of a span's data."""
            return context(data, rho, p, v_visc, prepared)

        tension = terms.surface_tension
        shifting = terms.shifting

        def pair_forces(d):
            # Pair contributions of every term are added first and summed once (see sum_pairs).
            c = on(d)
            push_only = None
            if terms.walls is not None and not model.wall_suction:
                push_only = gather(kind == WALL, d.pairs.idx)
            pair_terms = None
            if equation is not None:
                with jax.named_scope("pressure"):
                    pair_terms = forces.pressure_pairs(d.pairs, d.grad_w, m, rho, p, push_only)
            if terms.viscosity is not None:
                with jax.named_scope(f"viscosity_{model.viscosity}"):
                    pair_terms = _added(pair_terms, terms.viscosity.pairs(c))
            if terms.artificial_viscosity is not None:
                with jax.named_scope(f"artificial_viscosity_{model.artificial_viscosity}"):
                    pair_terms = _added(pair_terms, terms.artificial_viscosity.pairs(c))
            if tension is not None and tension.pairs is not None:
                with jax.named_scope(f"surface_tension_{model.surface_tension}"):
                    pair_terms = _added(pair_terms, tension.pairs(c))
            if shifting is not None and shifting.stress_pairs is not None and v_transport is not None:
                with jax.named_scope(f"shifting_{model.shifting}"):
                    pair_terms = _added(pair_terms, shifting.stress_pairs(c))
            if pair_terms is None:
                return jnp.zeros((d.f_ab.shape[0], model.dim), x.dtype)
            return forces.sum_pairs(pair_terms)

        acc = place(over_rows(pair_forces, accelerated), accelerated, jnp.zeros_like(x))

        if model.gravity:
            acc = acc + forces.gravity_acceleration(n, params, x.dtype)
        if tension is not None and tension.acceleration is not None:
            with jax.named_scope(f"surface_tension_{model.surface_tension}"):
                acc = acc + tension.acceleration(on(all_pairs))

        shift = None
        if shifting is not None:
            with jax.named_scope(f"shifting_{model.shifting}"):
                span = moving_rows or every_row
                shift = jnp.where(fluid[:, None], place(over_rows(lambda d: shifting.shift(on(d)), span), span,
                                                        jnp.zeros_like(x)), 0.0)

        acc = jnp.where(fluid[:, None], acc, 0.0)
        return Derivatives(acc=acc, drho=drho, rho=rho, p=p, shift=shift)

    return rhs
