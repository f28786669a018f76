"""The term families of the right-hand side: one small contract each, one registry each.

A `Model` names one entry per family (``Model.density``, ``Model.viscosity``,
``Model.surface_tension``, ``Model.walls``, and the shifting that is on), and may add an
artificial viscosity from the viscosity registry (``Model.artificial_viscosity``); the
right-hand side (`jaxsph.rhs`) composes those entries and nothing else, so a term left out is
absent from the compiled program. The Model's valid options are the registries' keys, and
the time-step rule takes each entry's own limit (`jaxsph.timestep`).

Every term reads one `Context`: the pair data of all rows (`Context.all`), the pair data of
the rows whose density rate and forces are evaluated (`Context.block`: all rows, or the
fluid block of a scene when every term of its model takes a block), and the per-particle
arrays of every row. Pair terms return contributions (a `neighbors.PairVec`) that the right-hand
side adds and sums once over the neighbour slots (`forces.sum_pairs`).

Adding a viscosity form is one function and one entry::

    def my_pairs(ctx):                      # -> a PairVec, rows of ctx.block
        b = ctx.block
        return ... (uses b.pairs, b.grad_w, ctx.m, ctx.rho, ctx.v_viscous, ctx.params)

    js.terms.VISCOSITY.register("mine", js.terms.Viscosity(pairs=my_pairs))
    model = js.Model(viscosity="mine")

A term that sets ``row_block=True`` must give the rows of ``ctx.block`` (its pairs'
particles start at ``ctx.block.pairs.start``; read their own values with `neighbors.own`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from jaxsph import density as density_lib
from jaxsph import eos as eos_lib
from jaxsph import forces, surface_tension, walls
from jaxsph.errors import ConfigError
from jaxsph.pairs import PairVec, Pairs, row_block

__all__ = [
    "DENSITY",
    "SHIFTING",
    "SURFACE_TENSION",
    "VISCOSITY",
    "WALLS",
    "Context",
    "DensityMethod",
    "PairData",
    "Registry",
    "Shifting",
    "SurfaceTension",
    "Viscosity",
    "WallCondition",
    "model_terms",
]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PairData:
    """Pair geometry and kernel values of a set of rows.

    Attributes:
      pairs: the `Pairs` (``[rows, k]``, vectors a `neighbors.PairVec`).
      grad_w: ∇_a W_ab, a `neighbors.PairVec` (zero where masked).
      f_ab: (dW/dr)/r ``[rows, k]`` (zero where masked).
      w: W_ab ``[rows, k]``, or None when no term of the model asked for it.
    """

    pairs: Pairs
    grad_w: PairVec
    f_ab: jax.Array
    w: jax.Array | None

    def rows(self, start: int, stop: int) -> PairData:
        """The data of rows ``start`` .. ``stop`` − 1."""
        w = None if self.w is None else self.w[start:stop]
        return PairData(row_block(self.pairs, start, stop), self.grad_w.rows(start, stop), self.f_ab[start:stop], w)


@dataclasses.dataclass(frozen=True)
class Context:
    """What a term reads in one evaluation of the right-hand side.

    Attributes:
      model, params, kernel: the `Model`, the `Params` and the `Kernel`.
      all: `PairData` of every row; block: `PairData` of the evaluated rows.
      x, v, m, kind: per-particle positions, velocities, masses and kinds ``[n, ...]``.
      rho, p: densities and pressures ``[n]`` (after the walls' values, for the forces).
      v_viscous: the velocities the viscous terms see (wall particles: the ghost velocity).
      v_move: the velocity particles move with (the transport velocity where there is one).
      prepared: the viscosity's per-particle values (`Viscosity.prepare`), or None.
    """

    model: Any
    params: Any
    kernel: Any
    all: PairData
    block: PairData
    x: jax.Array
    v: jax.Array
    m: jax.Array
    kind: jax.Array
    rho: jax.Array
    p: jax.Array | None = None
    v_viscous: jax.Array | None = None
    v_move: jax.Array | None = None
    prepared: Any = None

    def replace(self, **changes) -> Context:
        return dataclasses.replace(self, **changes)


class Registry(dict):
    """Option name → entry of one term family (a ``dict`` that refuses silent overwrites)."""

    def __init__(self, family: str, entries: dict):
        super().__init__(entries)
        self.family = family

    def register(self, name: str, entry, *, replace: bool = False):
        """Add ``entry`` under ``name``; ``replace=True`` to change an existing one."""
        if not isinstance(name, str) or not name:
            raise ConfigError(f"terms.{self.family}: an option name must be a non-empty string, got {name!r}")
        if name in self and not replace:
            raise ConfigError(f"terms.{self.family}: {name!r} is registered already (pass replace=True)")
        self[name] = entry
        return entry


# ----------------------------------------------------------------------------- contracts


@dataclasses.dataclass(frozen=True)
class DensityMethod:
    """How ρ is obtained: ``summation(ctx) -> ρ [n]`` over all rows, or the continuity
    ``rate(ctx) -> dρ/dt [rows]`` over the rows of ``ctx.block``, with the velocity
    ``Model.density_velocity`` names: the one the particles move with (``ctx.v_move``) or
    the fluid's (``ctx.v``). ``rate_pairs(ctx) -> [rows, k]``, where given, is the rate's
    terms per pair (their sum over the slots is ``rate``): with δ-SPH diffusion the
    right-hand side adds the diffusion's pair terms to them and sums once."""

    summation: Callable | None = None
    rate: Callable | None = None
    rate_pairs: Callable | None = None
    needs_w: bool = False
    row_block: bool = False
    row_local: bool = False

    def dt_limit(self, params, rho):
        return None


@dataclasses.dataclass(frozen=True)
class Viscosity:
    """A viscosity form: ``pairs(ctx) -> PairVec`` of the evaluated rows.

    ``physical``: the form models a kinematic viscosity ``Params.nu``, so the viscous
    time-step limit dt <= cfl_viscous·h²/ν applies (artificial viscosities scale with c
    and fall under the acoustic limit).

    ``prepare(ctx) -> [rows, ...]``: per-particle values of the rows of ``ctx.block`` from
    their own pairs, evaluated over every row after the walls' values and before the
    forces; ``pairs`` reads them, for all particles, as ``ctx.prepared``. The right-hand side
    runs the ``prepare`` of the Model's ``viscosity`` entry (the artificial viscosities have
    none).
    """

    pairs: Callable
    physical: bool = False
    prepare: Callable | None = None
    needs_w: bool = False
    row_block: bool = False
    row_local: bool = False

    def dt_limit(self, params, rho):
        if not self.physical:
            return None
        tiny = jnp.finfo(rho.dtype).tiny
        return params.cfl_viscous * params.h * params.h / jnp.maximum(params.nu, tiny)


@dataclasses.dataclass(frozen=True)
class SurfaceTension:
    """Surface tension as pair terms ``pairs(ctx) -> PairVec`` and/or a per-particle
    ``acceleration(ctx) -> [n, d]``; ``dt_limit(params, rho)`` its own step limit (or None)."""

    pairs: Callable | None = None
    acceleration: Callable | None = None
    needs_w: bool = False
    row_block: bool = False
    row_local: bool = False
    limit: Callable | None = None

    def dt_limit(self, params, rho):
        return None if self.limit is None else self.limit(rho, params)


@dataclasses.dataclass(frozen=True)
class WallCondition:
    """A wall condition of Adami's form: the wall pressure and density extrapolated from the
    fluid, and ``ghost_velocity(v_wall, v_fluid)`` for the viscous terms (`jaxsph.walls`)."""

    ghost_velocity: Callable
    needs_w: bool = True
    row_block: bool = True
    row_local: bool = True

    def dt_limit(self, params, rho):
        return None


@dataclasses.dataclass(frozen=True)
class Shifting:
    """A drift correction: ``shift(ctx) -> [n, d]`` carried to the next step,
    ``drift(v_half, shift, params, dt) -> v_move`` the velocity the particles then move with,
    and the optional extra stress ``stress_pairs(ctx) -> PairVec`` of moving with it."""

    shift: Callable
    drift: Callable
    stress_pairs: Callable | None = None
    needs_w: bool = False
    row_block: bool = False
    row_local: bool = False

    def dt_limit(self, params, rho):
        return None


# ----------------------------------------------------------------------------- built-in entries


def _summation(ctx):
    return density_lib.density_summation(ctx.all.pairs, ctx.m, ctx.kernel, ctx.params.h, ctx.all.w)


def _density_velocity(ctx):
    """The velocity of the continuity rate (``Model.density_velocity``)."""
    return ctx.v if ctx.model.density_velocity == "fluid" else ctx.v_move


def _continuity(ctx):
    b = ctx.block
    return density_lib.continuity_rate(b.pairs, b.grad_w, ctx.m, _density_velocity(ctx))


def _continuity_pairs(ctx):
    b = ctx.block
    return density_lib.continuity_pairs(b.pairs, b.grad_w, ctx.m, _density_velocity(ctx))


def _continuity_divergence(ctx):
    b = ctx.block
    return density_lib.continuity_divergence_rate(b.pairs, b.grad_w, ctx.m, ctx.rho, _density_velocity(ctx))


def _monaghan(ctx):
    b = ctx.block
    c = eos_lib.sound_speed(ctx.model.eos, ctx.rho, ctx.params)
    return forces.monaghan_pairs(b.pairs, b.grad_w, ctx.m, ctx.rho, c, ctx.v_viscous, ctx.params)


def _simplified(ctx):
    b = ctx.block
    c = eos_lib.sound_speed(ctx.model.eos, ctx.rho, ctx.params)
    return forces.simplified_pairs(b.pairs, b.grad_w, ctx.m, ctx.rho, c, ctx.v_viscous, ctx.params)


def _morris(ctx):
    b = ctx.block
    return forces.morris_pairs(b.pairs, b.f_ab, ctx.m, ctx.rho, ctx.v_viscous, ctx.params)


def _morris_normaliser(ctx):
    b = ctx.block
    return forces.morris_normaliser(b.pairs, b.f_ab, ctx.m, ctx.rho, ctx.params)


def _morris_normalised(ctx):
    b = ctx.block
    return forces.normalised_morris_pairs(b.pairs, b.f_ab, ctx.m, ctx.rho, ctx.v_viscous, ctx.params, ctx.prepared)


def _laplacian(ctx):
    return forces.laplacian_pairs(ctx.block.pairs, ctx.kernel, ctx.m, ctx.rho, ctx.v_viscous, ctx.params)


def _colour_normal(ctx):
    a = ctx.all
    return forces.sum_pairs(surface_tension.colour_normal_pairs(a.pairs, a.grad_w, ctx.m, ctx.rho, ctx.kind))


def _csf_laplacian(ctx):
    a = ctx.all
    lap_w = jnp.where(a.pairs.mask, ctx.kernel.laplacian(a.pairs.r, ctx.params.h), 0.0)
    lap_c = jnp.sum(surface_tension.colour_laplacian_pairs(a.pairs, lap_w, ctx.m, ctx.rho, ctx.kind), axis=1)
    return surface_tension.csf_acceleration(_colour_normal(ctx), lap_c, ctx.rho, ctx.kind, ctx.params)


def _csf(ctx):
    a = ctx.all
    normal = _colour_normal(ctx)
    kappa = surface_tension.curvature(a.pairs, a.grad_w, normal, ctx.m, ctx.rho, ctx.kind, ctx.params)
    return surface_tension.csf_curvature_acceleration(kappa, normal, ctx.rho, ctx.kind, ctx.params)


def _cohesion(ctx):
    return surface_tension.cohesion_pairs(ctx.all.pairs, ctx.all.w, ctx.m, ctx.kind, ctx.params)


def _transport_shift(ctx):
    a = ctx.all
    return forces.transport_shift(a.pairs, a.grad_w, ctx.m, ctx.rho, ctx.params)


def _transport_drift(v_half, shift, params, dt):
    return v_half + 0.5 * dt * shift


def _transport_stress(ctx):
    a = ctx.all
    return forces.transport_stress_pairs(a.pairs, a.grad_w, ctx.m, ctx.rho, ctx.v, ctx.v_move)


def _concentration_gradient(ctx):
    a = ctx.all
    return density_lib.concentration_gradient(a.pairs, a.grad_w, ctx.m, ctx.rho)


def _fickian_drift(v_half, shift, params, dt):
    speed = jnp.sqrt(jnp.sum(v_half * v_half, axis=-1, keepdims=True))
    return v_half - params.shift_coefficient * 0.5 * params.h * speed * shift


def _delta_plus_shift(ctx):
    a = ctx.all
    return density_lib.delta_plus_gradient(a.pairs, a.grad_w, a.w, ctx.m, ctx.rho, ctx.kernel, ctx.params.h)


def _delta_plus_drift(v_half, shift, params, dt):
    # δr = −CFL·Ma·(2h_s)² ∇C̃ with CFL·Ma = U dt/h_s and h_s = h/2: δr/dt = −2 U h ∇C̃,
    # U = Params.u_ref, or the largest particle speed of the step where u_ref = 0.
    speed_sq = jnp.max(jnp.sum(v_half * v_half, axis=-1))
    largest = jnp.sqrt(jnp.maximum(speed_sq, jnp.finfo(v_half.dtype).tiny))  # finite gradient at rest
    speed = jnp.where(params.u_ref > 0, params.u_ref, largest)
    return v_half - 2.0 * params.h * speed * shift


DENSITY = Registry("DENSITY", {
    "summation": DensityMethod(summation=_summation, needs_w=True, row_local=True),
    "continuity": DensityMethod(rate=_continuity, rate_pairs=_continuity_pairs, row_block=True, row_local=True),
    "continuity_divergence": DensityMethod(rate=_continuity_divergence, row_block=True, row_local=True),
})

VISCOSITY = Registry("VISCOSITY", {
    "none": None,
    "monaghan": Viscosity(_monaghan, row_block=True, row_local=True),
    "simplified": Viscosity(_simplified, row_block=True, row_local=True),
    "laplacian": Viscosity(_laplacian, physical=True, row_block=True, row_local=True),
    "morris": Viscosity(_morris, physical=True, row_block=True, row_local=True),
    "morris_normalised": Viscosity(_morris_normalised, physical=True, prepare=_morris_normaliser, row_block=True,
                                   row_local=True),
})

SURFACE_TENSION = Registry("SURFACE_TENSION", {
    "none": None,
    "csf": SurfaceTension(acceleration=_csf, limit=surface_tension.capillary_dt),
    "csf_laplacian": SurfaceTension(acceleration=_csf_laplacian, limit=surface_tension.capillary_dt),
    "cohesion": SurfaceTension(pairs=_cohesion, needs_w=True),
})

WALLS = Registry("WALLS", {
    "none": None,
    "no_slip": WallCondition(walls.no_slip_velocity),
    "free_slip": WallCondition(walls.free_slip_velocity),
})

# Keyed by ``Model.shifting``: "transport_velocity" (``Model.transport_velocity``), or the
# form named by ``Model.particle_shifting`` (True is "fickian").
SHIFTING = Registry("SHIFTING", {
    "transport_velocity": Shifting(_transport_shift, _transport_drift, stress_pairs=_transport_stress),
    "fickian": Shifting(_concentration_gradient, _fickian_drift, row_local=True),
    "delta_plus": Shifting(_delta_plus_shift, _delta_plus_drift, needs_w=True, row_local=True),
})


@dataclasses.dataclass(frozen=True)
class ModelTerms:
    """The entries a `Model` names (None for a family it leaves out); hashable, so that it
    keys the compiled programs together with the Model."""

    density: DensityMethod
    viscosity: Viscosity | None
    surface_tension: SurfaceTension | None
    walls: WallCondition | None
    shifting: Shifting | None
    artificial_viscosity: Viscosity | None = None

    def present(self):
        return [t for t in (self.density, self.viscosity, self.artificial_viscosity, self.surface_tension,
                            self.walls, self.shifting) if t is not None]

    @property
    def needs_w(self) -> bool:
        return any(t.needs_w for t in self.present())

    @property
    def row_block(self) -> bool:
        """Every term evaluates a block of rows (the fluid block can then be used)."""
        return all(t.row_block for t in self.present())

    @property
    def row_local(self) -> bool:
        """Every term's value on a row depends only on that row's pairs (and per-particle
        arrays, read through `neighbors.own`), so the right-hand side may evaluate the list
        in tiles of rows (`rhs.tile_rows`)."""
        return all(t.row_local for t in self.present())


def model_terms(model) -> ModelTerms:
    """The registry entries ``model`` names."""
    return ModelTerms(
        density=DENSITY[model.density],
        viscosity=VISCOSITY[model.viscosity],
        surface_tension=SURFACE_TENSION[model.surface_tension],
        walls=WALLS[model.walls],
        shifting=SHIFTING[model.shifting] if model.shifting is not None else None,
        artificial_viscosity=VISCOSITY[model.artificial_viscosity],
    )
