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
from typing import Any, Protocol, runtime_checkable

import jax
import jax.numpy as jnp

from jaxsph import surface_tension, term_names, walls
from jaxsph import term_forms as forms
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
    "Term",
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

    def block(self, start: int, stop: int) -> PairData:
        """The data of rows ``start`` .. ``stop`` − 1."""
        w = None if self.w is None else self.w[start:stop]
        return PairData(row_block(self.pairs, start, stop), self.grad_w.block(start, stop), self.f_ab[start:stop], w)


@dataclasses.dataclass(frozen=True)
class Context:
    """What a term reads in one evaluation of the right-hand side, built whole for each stage
    of it (`rhs.make_rhs`): the density terms read it before the pressure, the wall values and
    the viscosity's per-particle values exist (``p``, ``v_viscous`` and ``prepared`` are None
    there); a viscosity's ``prepare`` reads it with them but for ``prepared``; the forces,
    surface tension and shifting read it complete.

    Attributes:
      model, params, kernel: the `Model`, the `Params` and the `Kernel`.
      all: `PairData` of every row; block: `PairData` of the evaluated rows.
      x, v, m, kind: per-particle positions, velocities, masses and kinds ``[n, ...]``.
      rho, p: densities and pressures ``[n]`` (after the walls' values, for the forces).
      v_viscous: the velocities the viscous terms see (wall particles: the ghost velocity).
      v_move: the velocity particles move with (the transport velocity where there is one).
      prepared: the viscosity's per-particle values (`Viscosity.prepare`; None without one).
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
    p: jax.Array | None
    v_viscous: jax.Array | None
    v_move: jax.Array
    prepared: Any


def _is_physical(entry) -> bool:
    """Whether a viscosity entry models a kinematic viscosity ν ("none", an absent entry, counts)."""
    return entry is None or bool(getattr(entry, "physical", False))


class Registry(dict):
    """Option name → entry of one term family (a ``dict`` that refuses silent overwrites and,
    where it has an ``entry_type``, entries of another family's type). It keeps the
    names-only index that `Model` validates against (`jaxsph.term_names`) in step with its
    entries."""

    def __init__(self, family: str, entries: dict, entry_type: type | None = None):
        indexed = term_names.names(family)
        if tuple(entries) != indexed:
            raise AssertionError(f"terms.{family}: the entries {list(entries)} are not the index's {list(indexed)}")
        if family == "VISCOSITY":
            differ = [k for k, e in entries.items() if term_names.physical(k) != _is_physical(e)]
            if differ:
                raise AssertionError(f"terms.VISCOSITY: the index's physical flags of {differ} are not the entries'")
        super().__init__(entries)
        self.family = family
        self.entry_type = entry_type

    def __setitem__(self, name, entry):
        super().__setitem__(name, entry)
        term_names.add(self.family, name, is_physical=_is_physical(entry))

    def __delitem__(self, name):
        super().__delitem__(name)
        term_names.remove(self.family, name)

    def pop(self, name, *default):
        term_names.remove(self.family, name)
        return super().pop(name, *default)

    def update(self, *args, **entries):
        for name, entry in dict(*args, **entries).items():
            self[name] = entry

    def setdefault(self, name, entry=None):
        if name not in self:
            self[name] = entry
        return self[name]

    def popitem(self):
        raise TypeError(f"terms.{self.family}: take an option out with del or pop(name)")

    def clear(self):
        raise TypeError(f"terms.{self.family}: a registry cannot be cleared")

    def register(self, name: str, entry, *, replace: bool = False):
        """Add ``entry`` under ``name``; ``replace=True`` to change an existing one."""
        if not isinstance(name, str) or not name:
            raise ConfigError(f"terms.{self.family}: an option name must be a non-empty string, got {name!r}")
        if name in self and not replace:
            raise ConfigError(f"terms.{self.family}: {name!r} is registered already (pass replace=True)")
        wanted = self.entry_type
        if wanted is not None and not isinstance(entry, wanted):
            raise ConfigError(f"terms.{self.family}: the entry for {name!r} must be a terms.{wanted.__name__}, "
                              f"got {type(entry).__name__}")
        self[name] = entry
        return entry


# ----------------------------------------------------------------------------- contracts


@runtime_checkable
class Term(Protocol):
    """What the right-hand side and the time-step rule ask of every term, whatever its family.

    Attributes:
      needs_w: the term reads the kernel values W_ab (``ctx.block.w``), so the pair data
        carries them.
      row_block: the term can evaluate a block of rows (``ctx.block``, starting at
        ``ctx.block.pairs.start``), so that a scene's fluid block may be evaluated alone.
      row_local: the term's value on a row depends only on that row's pairs and on
        per-particle arrays, so the list may be evaluated in tiles of rows (`rhs.tile_rows`).
    """

    needs_w: bool
    row_block: bool
    row_local: bool

    def dt_limit(self, params, rho) -> jax.Array | None:
        """The term's own time-step limit (a scalar), or None."""


@dataclasses.dataclass(frozen=True)
class _Traits:
    """The `Term` flags as keyword-only fields (False unless a family or an entry says so),
    and no time-step limit of its own."""

    needs_w: bool = dataclasses.field(default=False, kw_only=True)
    row_block: bool = dataclasses.field(default=False, kw_only=True)
    row_local: bool = dataclasses.field(default=False, kw_only=True)

    def dt_limit(self, params, rho):
        return None


@dataclasses.dataclass(frozen=True)
class DensityMethod(_Traits):
    """How ρ is obtained: ``summation(ctx) -> ρ [n]`` over all rows, or the continuity
    ``rate(ctx) -> dρ/dt [rows]`` over the rows of ``ctx.block``, with the velocity
    ``Model.density_velocity`` names: the one the particles move with (``ctx.v_move``) or
    the fluid's (``ctx.v``). ``rate_pairs(ctx) -> [rows, k]``, where given, is the rate's
    terms per pair (their sum over the slots is ``rate``): with δ-SPH diffusion the
    right-hand side adds the diffusion's pair terms to them and sums once."""

    summation: Callable | None = None
    rate: Callable | None = None
    rate_pairs: Callable | None = None


@dataclasses.dataclass(frozen=True)
class Viscosity(_Traits):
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

    def dt_limit(self, params, rho):
        if not self.physical:
            return None
        tiny = jnp.finfo(rho.dtype).tiny
        return params.cfl_viscous * params.h * params.h / jnp.maximum(params.nu, tiny)


@dataclasses.dataclass(frozen=True)
class SurfaceTension(_Traits):
    """Surface tension as pair terms ``pairs(ctx) -> PairVec`` and/or a per-particle
    ``acceleration(ctx) -> [n, d]``; ``dt_rule(rho, params)`` its own step limit (or None)."""

    pairs: Callable | None = None
    acceleration: Callable | None = None
    dt_rule: Callable | None = None

    def dt_limit(self, params, rho):
        return None if self.dt_rule is None else self.dt_rule(rho, params)


@dataclasses.dataclass(frozen=True)
class WallCondition(_Traits):
    """A wall condition of Adami's form: the wall pressure and density extrapolated from the
    fluid, and ``ghost_velocity(v_wall, v_fluid)`` for the viscous terms (`jaxsph.walls`).
    It reads W_ab and takes blocks of rows, row by row."""

    ghost_velocity: Callable
    needs_w: bool = dataclasses.field(default=True, kw_only=True)
    row_block: bool = dataclasses.field(default=True, kw_only=True)
    row_local: bool = dataclasses.field(default=True, kw_only=True)


@dataclasses.dataclass(frozen=True)
class Shifting(_Traits):
    """A drift correction: ``shift(ctx) -> [n, d]`` carried to the next step,
    ``drift(v_half, shift, params, dt) -> v_move`` the velocity the particles then move with,
    and the optional extra stress ``stress_pairs(ctx) -> PairVec`` of moving with it."""

    shift: Callable
    drift: Callable
    stress_pairs: Callable | None = None


DENSITY = Registry("DENSITY", {
    "summation": DensityMethod(summation=forms.summation, needs_w=True, row_local=True),
    "continuity": DensityMethod(rate=forms.continuity, rate_pairs=forms.continuity_pairs, row_block=True, row_local=True),
    "continuity_divergence": DensityMethod(rate=forms.continuity_divergence, row_block=True, row_local=True),
}, DensityMethod)

VISCOSITY = Registry("VISCOSITY", {
    "none": None,
    "monaghan": Viscosity(forms.monaghan, row_block=True, row_local=True),
    "simplified": Viscosity(forms.simplified, row_block=True, row_local=True),
    "laplacian": Viscosity(forms.laplacian, physical=True, row_block=True, row_local=True),
    "morris": Viscosity(forms.morris, physical=True, row_block=True, row_local=True),
    "morris_normalised": Viscosity(forms.morris_normalised, physical=True, prepare=forms.morris_normaliser, row_block=True,
                                   row_local=True),
}, Viscosity)

SURFACE_TENSION = Registry("SURFACE_TENSION", {
    "none": None,
    "csf": SurfaceTension(acceleration=forms.csf, dt_rule=surface_tension.capillary_dt),
    "csf_laplacian": SurfaceTension(acceleration=forms.csf_laplacian, dt_rule=surface_tension.capillary_dt),
    "cohesion": SurfaceTension(pairs=forms.cohesion, needs_w=True),
}, SurfaceTension)

WALLS = Registry("WALLS", {
    "none": None,
    "no_slip": WallCondition(walls.no_slip_velocity),
    "free_slip": WallCondition(walls.free_slip_velocity),
}, WallCondition)

# Keyed by ``Model.shifting``: "transport_velocity" (``Model.transport_velocity``), or the
# form named by ``Model.particle_shifting`` (True is "fickian").
SHIFTING = Registry("SHIFTING", {
    "transport_velocity": Shifting(forms.transport_shift, forms.transport_drift, stress_pairs=forms.transport_stress),
    "fickian": Shifting(forms.concentration_gradient, forms.fickian_drift, row_local=True),
    "delta_plus": Shifting(forms.delta_plus_shift, forms.delta_plus_drift, needs_w=True, row_local=True),
}, Shifting)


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
