"""Pair data of a dense neighbour list: gathers, pair vectors and their algebra, pair geometry.

A neighbour list is ``idx`` ``[n, k]`` (jax-md's dense format, padded with n). Per-particle
arrays are read at the slots by `gather` / `gather_vector` (through `clamped` and `take`, a
gather with no index normalisation: the caller masks what a padded slot reads); pair vectors
are `PairVec` s, one ``[rows, k]`` array per axis, summed over the slots by `slot_sums`; the
geometry of the pairs (x_ab, r, the mask of pairs inside h) is `Pairs`, made by
`pair_geometry`. `jaxsph.neighbors` builds the lists and re-exports these names.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

__all__ = [
    "VARIADIC_SUMS",
    "PairVec",
    "Pairs",
    "clamped",
    "gather",
    "gather_vector",
    "own",
    "pair_difference",
    "pair_difference_rows",
    "pair_geometry",
    "pair_sum",
    "row_block",
    "slot_sums",
    "take",
]


def clamped(i, rows: int):
    """Non-negative indices ``i`` as gather indices into ``rows`` rows: anything above
    ``rows`` − 1 (a list's padding index n) clamped to it, unsigned, so that a gather through
    `take` needs no index normalisation or bounds handling of its own (the caller masks what
    a clamped index reads)."""
    return jnp.minimum(i, rows - 1).astype(jnp.uint32)


def take(a, i):
    """Rows ``a[i]`` of ``a`` at indices made by `clamped`: a gather with no index
    normalisation or bounds handling (docs/architecture.md, Gathers)."""
    return jnp.asarray(a).at[i].get(mode="promise_in_bounds")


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

    def block(self, start: int, stop: int) -> PairVec:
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


def slot_sums(*arrays, together: bool = False) -> tuple:
    """The sums over the slots (axis 1) of arrays broadcast to one ``[rows, k]`` shape; three
    or more (or, with ``together``, any number) as one reduction with an output per array.

    XLA:CPU splits a reduction over more than 32 slots into a windowed partial sum and a
    final one (its tree-reduction rewrite) and stores the array being reduced in between; a
    reduction with several outputs is left whole, and the per-slot work that feeds it
    (gathers, kernel values, products) runs in the reduction's own loop. That is faster for
    three or more sums of one pass (a 3D vector, the δ⁺ shift's eight) and slower for one
    or two of a force pass, which are summed apart (docs/architecture.md, Pair arrays); the
    two sums of a gathered scalar times a 2D vector (DFSPH's pressure kick) are faster
    together.
    """
    shape = jnp.broadcast_shapes(*(jnp.shape(a) for a in arrays))
    if len(arrays) < VARIADIC_SUMS and not together:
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
    return Pairs(idx=pairs.idx[start:stop], dx=pairs.dx.block(start, stop), r=pairs.r[start:stop],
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

    ``displacement`` is a `neighbors.Space` (fast path: its ``pair_displacement``) or any
    jax-md displacement function. Empty
    slots (index n) and pairs beyond the support radius h are masked; their distance is set
    to h before the square root so that values and gradients stay finite. With ``offset`` (an
    index, traced or not) ``idx`` holds the rows of the particles ``offset`` ..
    ``offset + len(idx)`` − 1 only (a tile of the list).
    """
    n = x.shape[0]
    in_list = idx < n
    x_rows = None if offset is None else jax.lax.dynamic_slice_in_dim(x, offset, idx.shape[0])
    if hasattr(displacement, "pair_displacement"):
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
