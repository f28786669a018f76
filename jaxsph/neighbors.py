"""Spaces, neighbour lists and pair geometry, on `jax_md.space` and `jax_md.partition`.

The neighbour list is jax-md's dense format (``idx`` of shape ``[n, capacity]``, padded with
n) built on a uniform cell grid, with a skin: the list holds every pair closer than h + skin
and is rebuilt only when some particle has moved more than skin/2 since the last build, so the
pairs inside the support h stay complete between rebuilds. The build is `cell_list.build`
(blocked, one block of candidates at a time) or jax-md's own (``NeighborConfig.build``); both
give the same pairs, in another order within a row.

Periodic axes use ``space.periodic`` over the domain box. Non-periodic axes are padded by one
cut-off on each side of the domain (so no pair wraps) and a fully non-periodic domain uses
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
from jaxsph._jax_md import partition, space

from jaxsph.cell_list import CellGrid, CellNeighborFns, clamped, take
from jaxsph.errors import ConfigError

__all__ = [
    "BUILDS",
    "NeighborConfig",
    "NeighborFn",
    "PairVec",
    "Pairs",
    "SKIN",
    "Space",
    "allocate",
    "clamped",
    "gather",
    "gather_vector",
    "make_neighbor_fn",
    "make_space",
    "own",
    "pair_difference",
    "pair_geometry",
    "pair_sum",
    "row_block",
    "slot_sums",
    "take",
]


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
    pad = float(cutoff)
    periodic = np.asarray(domain.periodic)
    origin = np.where(periodic, lower, lower - pad)
    box = np.where(periodic, box, box + 2.0 * pad)
    if domain.any_periodic:
        displacement, _ = space.periodic(jax.device_put(np.asarray(box, dtype)))
    else:
        displacement, _ = space.free()
    return Space(displacement, tuple(origin.tolist()), tuple(box.tolist()), domain, pad, dtype)


@dataclasses.dataclass(frozen=True)
class NeighborConfig:
    """Neighbour-list settings (static).

    Attributes:
      skin: skin as a fraction of h; pairs closer than (1 + skin)·h are listed and the list is
        rebuilt once a particle has moved skin·h/2. A larger skin means fewer rebuilds but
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


class NeighborFn:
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
    def sized_by_need(self) -> bool:
        """Whether `allocate` takes ``at_least`` (the cell build; jax-md's takes only
        ``extra_capacity``)."""
        return isinstance(self._fns, CellNeighborFns)

    def allocate(self, x_box, extra_capacity: int = 0, at_least: tuple[int, int] = (0, 0)):
        """A new list for positions ``x_box`` (on the host; not under `jit`); with the cell
        build its row and cell capacities are at least ``at_least`` (row, cell)."""
        if not self.sized_by_need:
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
        if self.sized_by_need:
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
def make_neighbor_fn(sp: Space, r_cutoff: float, skin: float, capacity_multiplier: float,
                     build: str = "cells") -> NeighborFn:
    """The `NeighborFn` for pairs closer than ``r_cutoff + skin`` in ``sp``, built by ``build``
    (see `NeighborConfig`).

    Cached (64 geometries), so that repeated runs with the same geometry reuse the same
    functions and the compiled time loop is not rebuilt.
    """
    if build == "cells":
        grid = CellGrid.make(sp.box, sp.domain.periodic, r_cutoff + skin)
        return NeighborFn(CellNeighborFns(sp.displacement, grid, skin, capacity_multiplier))
    return NeighborFn(partition.neighbor_list(
        sp.displacement,
        jnp.asarray(sp.box),
        r_cutoff=r_cutoff,
        dr_threshold=skin,
        capacity_multiplier=capacity_multiplier,
        format=partition.NeighborListFormat.Dense,
    ))


def allocate(nfn: NeighborFn, sp: Space, x, extra_capacity: int = 0, at_least: tuple[int, int] = (0, 0)):
    """Allocate a neighbour list for positions ``x`` (user coordinates) on the host (row and
    cell capacities at least ``at_least`` with the cell build)."""
    return nfn.allocate(to_box(sp, np.asarray(x)), extra_capacity=extra_capacity, at_least=at_least)


def to_box(sp: Space, x):
    """Positions relative to the neighbour box's lower corner (what jax-md expects); a host
    array stays on the host."""
    return x - np.asarray(sp.origin, x.dtype)[None, :]


@jax.tree_util.register_pytree_node_class
class PairVec:
    """A vector per neighbour slot: one ``[rows, k]`` array per axis (``parts``).

    Pair vectors (x_ab, ∇_a W_ab, v_ab and the force terms made of them) are kept as d
    separate component arrays, not as one ``[rows, d, k]`` array: XLA:CPU fuses the
    per-slot scalar work (gathers, kernel values, coefficients) of component arrays into
    the sums over the slots once, where an array with a vector axis made it either store
    that work or do it again for each component (docs/architecture.md, Pair arrays).

    Arithmetic is per component: ``a + b``, ``a - b`` and ``-a`` of two `PairVec` s;
    ``a * s`` and ``a / s`` with ``s`` a scalar, a ``[rows, k]`` array or a ``[rows, 1]``
    column; `dot` gives ``[rows, k]``, `sum` the sum over the slots ``[rows, d]``. A
    component may also be a ``[rows, 1]`` column: a per-particle vector seen from every slot
    (`of_rows`).
    """

    __slots__ = ("parts",)

    def __init__(self, parts):
        self.parts = tuple(parts)

    def tree_flatten(self):
        return self.parts, None

    @classmethod
    def tree_unflatten(cls, _, parts):
        return cls(parts)

    @classmethod
    def of_rows(cls, a) -> PairVec:
        """Per-particle vectors ``a`` ``[rows, d]`` as columns ``[rows, 1]`` (the same vector
        at every slot of a row)."""
        return cls(a[:, i:i + 1] for i in range(a.shape[1]))

    @property
    def dim(self) -> int:
        return len(self.parts)

    def array(self):
        """The vectors as one array ``[rows, d, k]``."""
        return jnp.stack(jnp.broadcast_arrays(*self.parts), axis=1)

    def rows(self, start: int, stop: int) -> PairVec:
        """Rows ``start`` .. ``stop`` − 1."""
        return PairVec(p[start:stop] for p in self.parts)

    def __add__(self, other: PairVec) -> PairVec:
        return PairVec(a + b for a, b in zip(self.parts, other.parts, strict=True))

    def __sub__(self, other: PairVec) -> PairVec:
        return PairVec(a - b for a, b in zip(self.parts, other.parts, strict=True))

    def __neg__(self) -> PairVec:
        return PairVec(-a for a in self.parts)

    def __mul__(self, s) -> PairVec:
        return PairVec(a * s for a in self.parts)

    __rmul__ = __mul__

    def __truediv__(self, s) -> PairVec:
        return PairVec(a / s for a in self.parts)

    def dot(self, other) -> jax.Array:
        """Σ_i a_i b_i per slot, ``[rows, k]``; ``other`` is a `PairVec` or a constant vector
        ``[d]`` (the same at every slot)."""
        if isinstance(other, PairVec):
            terms = [a * b for a, b in zip(self.parts, other.parts, strict=True)]
        else:
            terms = [a * other[i] for i, a in enumerate(self.parts)]
        out = terms[0]
        for t in terms[1:]:
            out = out + t
        return out

    def sum(self) -> jax.Array:
        """Σ_b over the slots of each row, ``[rows, d]`` (the components in one pass,
        `slot_sums`)."""
        return jnp.stack(slot_sums(*self.parts), axis=-1)


def slot_sums(*arrays) -> tuple:
    """The sums over the slots (axis 1) of arrays broadcast to one ``[rows, k]`` shape; three
    or more as one reduction with an output per array.

    XLA:CPU splits a reduction over more than 32 slots into a windowed partial sum and a
    final one (its tree-reduction rewrite) and stores the array being reduced in between; a
    reduction with several outputs is left whole, and the per-slot work that feeds it
    (gathers, kernel values, products) runs in the reduction's own loop. That is faster for
    three or more sums of one pass (a 3D vector, the δ⁺ shift's eight) and slower for one
    or two, which are summed apart (docs/architecture.md, Pair arrays).
    """
    shape = jnp.broadcast_shapes(*(jnp.shape(a) for a in arrays))
    if len(arrays) < VARIADIC_SUMS:
        return tuple(jnp.sum(jnp.broadcast_to(a, shape), axis=1) for a in arrays)
    dtype = jnp.result_type(*arrays)
    operands = tuple(jnp.broadcast_to(jnp.asarray(a, dtype), shape) for a in arrays)
    zeros = tuple(jnp.zeros((), dtype) for _ in operands)
    return tuple(jax.lax.reduce(operands, zeros, _add_all, (1,)))


VARIADIC_SUMS = 3
"""The fewest sums `slot_sums` takes in one reduction."""


def _add_all(a, b):
    return tuple(x + y for x, y in zip(a, b))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Pairs:
    """Geometry of the neighbour pairs of every particle.

    Pair arrays put the neighbour slot last: scalars are ``[n, k]`` and vectors a `PairVec`
    of d arrays ``[n, k]``, so that sums over neighbours run along the contiguous axis (on
    XLA:CPU several times faster than summing ``[n, k, d]`` over its middle axis).

    Attributes:
      idx: neighbour index b of each slot ``[n, k]`` (n for an empty slot).
      dx: x_ab = x_a − x_b, a `PairVec` (``[n, k]`` per axis), wrapped on periodic axes.
      r: |x_ab| ``[n, k]`` (h for empty slots, so that nothing divides by zero).
      mask: the slot holds a real neighbour with r < h ``[n, k]``.
      start: static index of the particle of the first row (0 for the full list; a block of
        rows cut by `row_block` starts later). Per-particle arrays stay whole: their rows for
        the pairs' own particles are `own` (a), their neighbours' values `gather` (b).
      offset: a traced index added to ``start`` (None for none): the first row of a tile of
        the list whose place is known only at run time (the right-hand side's tiles).
    """

    idx: jax.Array
    dx: PairVec
    r: jax.Array
    mask: jax.Array
    start: int = dataclasses.field(default=0, metadata=dict(static=True))
    offset: jax.Array | None = None


def row_block(pairs: Pairs, start: int, stop: int) -> Pairs:
    """The pairs of the particles ``start`` .. ``stop`` − 1 (their rows of ``pairs``)."""
    return Pairs(idx=pairs.idx[start:stop], dx=pairs.dx.rows(start, stop), r=pairs.r[start:stop],
                 mask=pairs.mask[start:stop], start=pairs.start + start, offset=pairs.offset)


def own(a, pairs: Pairs):
    """The rows of the per-particle array ``a`` that belong to the pairs' own particles."""
    rows = pairs.idx.shape[0]
    if pairs.offset is not None:
        return jax.lax.dynamic_slice_in_dim(a, pairs.offset + pairs.start, rows)
    if pairs.start == 0 and a.shape[0] == rows:
        return a
    return jax.lax.slice_in_dim(a, pairs.start, pairs.start + rows)


def pair_difference_rows(a_rows, a, idx) -> PairVec:
    """a_a − a_b with ``a_rows`` ``[rows, d]`` the rows' own vectors and ``a`` ``[n, d]``
    gathered at ``idx`` ``[rows, k]``."""
    i = clamped(idx, a.shape[0])
    return PairVec(a_rows[:, c:c + 1] - take(a[:, c], i) for c in range(a.shape[1]))


def pair_difference(a, pairs: Pairs) -> PairVec:
    """a_a − a_b for per-particle vectors ``a`` ``[n, d]`` over ``pairs``."""
    return pair_difference_rows(own(a, pairs), a, pairs.idx)


def gather(a, idx):
    """Per-particle scalars ``a`` ``[n]`` at the neighbour slots ``idx`` ``[n, k]``."""
    return take(a, clamped(idx, a.shape[0]))


def gather_vector(a, idx) -> PairVec:
    """Per-particle vectors ``a`` ``[n, d]`` at the neighbour slots, one component at a time."""
    i = clamped(idx, a.shape[0])
    return PairVec(take(a[:, c], i) for c in range(a.shape[1]))


def pair_sum(coef, vec: PairVec):
    """Σ_b coef_ab vec_ab for coef ``[n, k]`` and a `PairVec` ``vec``; returns ``[n, d]``."""
    return (vec * coef).sum()


def pair_geometry(displacement, x, idx, h, offset=None) -> Pairs:
    """Pair vectors and distances for a dense neighbour list ``idx`` ``[n, k]``.

    ``displacement`` is a `Space` (fast path) or any jax-md displacement function. Empty
    slots (index n) and pairs beyond the support radius h are masked; their distance is set
    to h before the square root so that values and gradients stay finite. With ``offset`` (an
    index, traced or not) ``idx`` holds the rows of the particles ``offset`` ..
    ``offset + len(idx)`` − 1 only (a tile of the list).
    """
    n = x.shape[0]
    in_list = idx < n
    x_rows = None if offset is None else jax.lax.dynamic_slice_in_dim(x, offset, idx.shape[0])
    if isinstance(displacement, Space):
        dx = displacement.pair_displacement(x, idx, x_rows)
    else:
        xb = take(x, clamped(idx, n))
        d = jax.vmap(jax.vmap(displacement, (None, 0)), (0, 0))(x if x_rows is None else x_rows, xb)
        dx = PairVec(d[..., c] for c in range(d.shape[-1]))
    r2 = dx.dot(dx)
    h2 = h * h
    r2 = jnp.where(in_list, r2, h2)
    r = jnp.sqrt(jnp.where(r2 > 0, r2, h2))
    mask = in_list & (r2 < h2) & (r2 > 0)
    return Pairs(idx=idx, dx=dx, r=r, mask=mask, offset=offset)
