"""Spaces and neighbour lists, on `jax_md.space` and `jax_md.partition`; the pair data of a
list (gathers, `PairVec`, `Pairs`, `pair_geometry`) lives in `jaxsph.pairs` and is re-exported
here.

The neighbour list is jax-md's dense format (``idx`` of shape ``[n, capacity]``, padded with
n) built on a uniform cell grid, with a skin: the list holds every pair closer than h + skin
and is rebuilt only when two particles may have come closer by more than the skin since the
last build (`cell_list.may_have_closed_in`; jax-md's build: when one has moved skin/2), so the
pairs inside the support h stay complete between rebuilds. The build is `cell_list.build`
(blocked, one block of candidates at a time) or jax-md's own (``NeighborConfig.build``); both
give the same pairs, in another order within a row.

Periodic axes use ``space.periodic`` over the domain box. Non-periodic axes are padded by one
cut-off on each side of the domain (so no pair wraps), and by the reach of its open-boundary
zones (`jaxsph.zones`), and a fully non-periodic domain uses
``space.free``. Positions are handed to jax-md relative to the padded box's lower corner, as
its cell list expects; displacements are translation invariant, so the physics sees the
user's coordinates.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from jaxsph._jax_md import partition
from jaxsph._jax_md import space as md_space

from jaxsph.cell_grid import CellGrid
from jaxsph.cell_list import CellNeighborFns
from jaxsph.errors import ConfigError
from jaxsph.pairs import *  # noqa: F403 (the pair data of a list, re-exported: js.neighbors.gather, ...)
from jaxsph.pairs import PairVec, pair_difference_rows
from jaxsph.pairs import __all__ as _pair_names

__all__ = ["BUILDS", "ListBuilder", "NeighborConfig", "SKIN", "Space", "allocate", "far_reference", "make_list_builder",
           "make_space", "to_box", *_pair_names]


@dataclasses.dataclass(frozen=True)
class Space:
    """Displacement, wrapping and the neighbour-search box of a `Domain` (host side).

    Attributes:
      displacement: jax-md displacement ``(Ra, Rb) -> Ra − Rb`` with periodic wrapping.
      origin: lower corner of the neighbour box ``[dim]``.
      box: side lengths of the neighbour box ``[dim]``.
      domain: the `Domain` it was made from.
      pad: padding added to each side of non-periodic axes.
    """

    displacement: object
    origin: tuple[float, ...]
    box: tuple[float, ...]
    domain: object  # the `model.Domain` (the neighbour floor does not import the model)
    pad: float
    dtype: str = "float32"

    def pair_displacement(self, x, idx, x_rows=None):
        """x_a − x_b for every neighbour slot, a `PairVec` ``[rows, k]`` per axis, wrapped on
        periodic axes.

        ``x_rows`` are the positions of the rows of ``idx`` (``x`` itself when None). The
        minimum image on the periodic axes, as ``displacement`` gives it to rounding.

        The image is d − L·round(d/L) on a periodic axis: products and a rounding only, exact
        where |d| < L/2. (jax-md's ``mod(d + L/2, L) − L/2`` rounds d + L/2 first, and
        XLA:CPU emits a remainder whose divisor it cannot fold, as in the body of a loop over
        tiles, as a scalar library call per element.) Other axes are left as they are.
        """
        d = pair_difference_rows(x if x_rows is None else x_rows, x, idx)
        if not self.domain.any_periodic:
            return d
        parts = []
        for axis, part in enumerate(d.parts):
            if self.domain.periodic[axis]:
                length = jnp.asarray(self.box[axis], x.dtype)
                inverse = jnp.asarray(1.0 / self.box[axis], x.dtype)
                part = part - length * jnp.round(part * inverse)
            parts.append(part)
        return PairVec(tuple(parts))

    def wrap(self, x):
        """Map positions on periodic axes back into [lower, upper); other axes unchanged."""
        if not self.domain.any_periodic:
            return x
        lower = jnp.asarray(self.domain.lower, x.dtype)[None, :]
        length = jnp.asarray(self.domain.box, x.dtype)[None, :]
        periodic = jnp.asarray(self.domain.periodic)[None, :]
        wrapped = lower + jnp.mod(x - lower, length)
        return jnp.where(periodic, wrapped, x)


def make_space(domain, cutoff: float, dtype=np.float32) -> Space:
    """The `Space` of ``domain`` for interactions up to ``cutoff`` (support radius plus skin).

    ``dtype`` is the working dtype of the positions: the periodic box is stored in it, so that
    float32 displacements stay float32. Cached (64 spaces): a space is part of the key of the
    compiled programs, so the same domain must give the same space.
    """
    return _make_space(domain, float(cutoff), np.dtype(dtype).name)


@functools.lru_cache(maxsize=64)
def _make_space(domain, cutoff: float, dtype: str) -> Space:
    lower = np.asarray(domain.lower)
    box = domain.box.copy()
    pad = float(cutoff) + float(getattr(domain, "reach", 0.0))
    periodic = np.asarray(domain.periodic)
    origin = np.where(periodic, lower, lower - pad)
    box = np.where(periodic, box, box + 2.0 * pad)
    if domain.any_periodic:
        displacement, _ = md_space.periodic(jax.device_put(np.asarray(box, dtype)))
    else:
        displacement, _ = md_space.free()
    return Space(displacement, tuple(origin.tolist()), tuple(box.tolist()), domain, pad, dtype)


@dataclasses.dataclass(frozen=True)
class NeighborConfig:
    """Neighbour-list settings (static).

    Attributes:
      skin: skin as a fraction of h; pairs closer than (1 + skin)·h are listed and the list is
        rebuilt once two particles may have closed in by skin·h (`cell_list.may_have_closed_in`;
        jax-md's build: once one has moved skin·h/2). A larger skin means fewer rebuilds but
        more pairs per step. None (the default) is `SKIN` [dim]: 0.2 in 1D and 2D, where a
        rebuild costs a few steps, 0.3 in 3D, where it costs more (docs/architecture.md,
        The neighbour build). `for_dim` gives the config with the skin set.
      capacity_multiplier: head-room of the list over the occupancy found at allocation.
      build: ``"cells"`` (`jaxsph.cell_list`: the candidates of one block of rows at a time)
        or ``"jax_md"`` (jax-md's dense cell-list build: every particle's candidates at once).
    """

    skin: float | None = None
    capacity_multiplier: float = 1.25
    build: str = "cells"

    def __post_init__(self):
        if self.build not in BUILDS:
            raise ConfigError(f"NeighborConfig.build: must be one of {BUILDS}, got {self.build!r}")
        for name, lower, upper in (("skin", 0.0, 2.0), ("capacity_multiplier", 1.0, 100.0)):
            value = getattr(self, name)
            if name == "skin" and value is None:
                continue
            ok = (not isinstance(value, (bool, np.bool_)) and isinstance(value, (int, float, np.integer, np.floating))
                  and np.isfinite(value) and lower <= value <= upper)
            if not ok:
                raise ConfigError(f"NeighborConfig.{name}: must be a number in [{lower:g}, {upper:g}], got {value!r}")

    def for_dim(self, dim: int) -> NeighborConfig:
        """This config with the skin set: its own, or `SKIN` [dim] where it is None."""
        return self if self.skin is not None else dataclasses.replace(self, skin=SKIN[dim])


BUILDS = ("cells", "jax_md")
SKIN = {1: 0.2, 2: 0.2, 3: 0.3}
"""The default skin per dimension (`NeighborConfig.skin` None)."""


class ListBuilder:
    """Dense neighbour-list functions for one `Space` and cut-off (jax-md's or `cell_list`'s).

    jax-md makes new cell-list functions at every allocation. They are static fields of the
    list, so a list with fresh ones would recompile the time loop; the lists this object
    allocates share one set per cell size (held here, one entry per cell size it has seen),
    so runs with new `Params` reuse the compiled program.

    Positions are in the neighbour box's frame (`to_box`), as jax-md expects.
    """

    def __init__(self, fns):
        self._fns = fns
        self._cell_list_fns: dict = {}

    @property
    def allocates_at_least(self) -> bool:
        """Whether `allocate` takes ``at_least`` (the cell build; jax-md's takes only
        ``extra_capacity``)."""
        return isinstance(self._fns, CellNeighborFns)

    def allocate(self, x_box, extra_capacity: int = 0, at_least: tuple[int, int] = (0, 0)):
        """A new list for positions ``x_box`` (on the host; not under `jit`); with the cell
        build its row and cell capacities are at least ``at_least`` (row, cell)."""
        if not self.allocates_at_least:
            x_box = jnp.asarray(x_box)  # jax-md's build takes device arrays
            with _jax_md_build():
                nbrs = self._fns.allocate(x_box, extra_capacity=extra_capacity)
        else:
            nbrs = self._fns.allocate(x_box, extra_capacity=extra_capacity, at_least=at_least)
        if nbrs.cell_list_fn is None:
            return nbrs
        key = tuple(np.atleast_1d(np.asarray(nbrs.cell_size)).tolist())
        shared = self._cell_list_fns.setdefault(key, nbrs.cell_list_fn)
        return dataclasses.replace(nbrs, cell_list_fn=shared)

    def update(self, x_box, nbrs):
        """jax-md's update: the skin check and, where needed, a rebuild (traceable)."""
        if self.allocates_at_least:
            return self._fns.update(x_box, nbrs)
        with _jax_md_build():
            return self._fns.update(x_box, nbrs)


@contextlib.contextmanager
def _jax_md_build():
    """jax-md's dense build under x64 scatters its int64 candidate indices into its int32
    list (`jax_md.partition`'s ``prune_neighbor_list_dense``), which JAX warns will become an
    error; the warning is jax-md's own, and only that one is silenced here, while jaxsph's
    calls stay under the test suite's error filter."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="scatter inputs have incompatible types", category=FutureWarning)
        yield


@functools.lru_cache(maxsize=64)
def make_list_builder(space: Space, r_cutoff: float, skin: float, capacity_multiplier: float,
                     build: str = "cells") -> ListBuilder:
    """The `ListBuilder` for pairs closer than ``r_cutoff + skin`` in ``space``, built by ``build``
    (see `NeighborConfig`).

    Cached (64 geometries), so that repeated runs with the same geometry reuse the same
    functions and the compiled time loop is not rebuilt.
    """
    if build == "cells":
        grid = CellGrid.make(space.box, space.domain.periodic, r_cutoff + skin)
        return ListBuilder(CellNeighborFns(space.displacement, grid, skin, capacity_multiplier))
    return ListBuilder(partition.neighbor_list(
        space.displacement,
        jnp.asarray(space.box),
        r_cutoff=r_cutoff,
        dr_threshold=skin,
        capacity_multiplier=capacity_multiplier,
        format=partition.NeighborListFormat.Dense,
    ))


def allocate(list_builder: ListBuilder, space: Space, x, extra_capacity: int = 0, at_least: tuple[int, int] = (0, 0)):
    """Allocate a neighbour list for positions ``x`` (user coordinates) on the host (row and
    cell capacities at least ``at_least`` with the cell build)."""
    return list_builder.allocate(to_box(space, np.asarray(x)), extra_capacity=extra_capacity, at_least=at_least)


def far_reference(reference, half_box):
    """Reference positions ``[..., n, d]`` from which a list's skin check fires (a rebuild
    forced through jax-md's ``update``): every other particle moved by ``half_box`` (a scalar or
    ``[d]``, about half the box), so that the largest displacement and the spread of the
    displacements (`cell_list.may_have_closed_in`) both reach it."""
    odd = (jnp.arange(reference.shape[-2]) % 2).astype(reference.dtype)
    return reference + odd[:, None] * jnp.asarray(half_box, reference.dtype)


def to_box(space: Space, x):
    """Positions relative to the neighbour box's lower corner (what jax-md expects); a host
    array stays on the host."""
    return x - np.asarray(space.origin, x.dtype)[None, :]
