"""The cell grid of the neighbour build (`jaxsph.cell_list`): cells, runs and candidates.

A uniform grid of cells no smaller than cut-off / split along each axis (`SPLIT`, the last
axis fastest, as in a lattice's particle order; a periodic axis with fewer than 2·split + 1
cells is one cell wide, so that no cell is visited twice); the particles sorted by cell
(`stable_order`); a table of each cell's run, the particles of the 2·split + 1 cells around it
along the last axis, contiguous in the sorted order (`run_counts` measures the fullest); and
a block of rows' candidates, the runs of the (2·split + 1)^(d − 1) cells around each row's own
across the last axis, with the minimum image on periodic axes. The same code runs on device
arrays (jnp) and on the host (numpy).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph.pairs import clamped, take

__all__ = ["FINE_CELLS", "SPLIT", "CellGrid", "blocks", "device_take", "host_take", "row_candidates", "run_counts",
           "run_lengths", "run_table", "sorted_cells", "stable_order"]

SPLIT = {2: 2, 3: 1}
"""Cells per cut-off along an axis, by dimension: a row's candidates are the runs of
2·split + 1 cells along the last axis at (2·split + 1)^(d − 1) offsets. In 2D, 5 runs of 5 cells of
side cut-off / 2 span 6.25 cut-off² against the 9 of 3 × 3 cells of side cut-off. In 3D at
split 2 a run is 1.3 dx wide at h = 2 dx and a 0.3 h skin: on a lattice it holds up to 4
lattice lines, 28 particles against 11 on average, and its capacity undoes the gain; 3D
grids keep cells of side cut-off, in runs of 3."""
FINE_CELLS = 1 << 22
"""The most cells a split grid may have; a larger one has cells of side cut-off."""

@dataclasses.dataclass(frozen=True)
class CellGrid:
    """The static cell grid of a neighbour box.

    Attributes:
      cells: cells along each axis.
      size: side of a cell along each axis (>= the cut-off).
      box: side lengths of the box.
      periodic: periodic axes.
      cutoff: the interaction cut-off.
      split: cells per cut-off along an axis (a cell's side is at least cutoff / split).
    """

    cells: tuple[int, ...]
    size: tuple[float, ...]
    box: tuple[float, ...]
    periodic: tuple[bool, ...]
    cutoff: float
    split: int = 1

    @classmethod
    def make(cls, box, periodic, cutoff: float, split: int | None = None) -> CellGrid:
        """The grid of ``box`` for ``cutoff``, with cells of at least ``cutoff`` / ``split``
        (`SPLIT` of the dimension where the grid has at most `FINE_CELLS` cells, else 1, when
        None)."""
        if split is None:
            fine = cls.make(box, periodic, cutoff, SPLIT.get(len(box), 1))
            return fine if fine.count <= FINE_CELLS else cls.make(box, periodic, cutoff, 1)
        box = np.asarray(box, float)
        cells = np.maximum(np.floor(box * split / cutoff).astype(int), 1)
        # A periodic axis of fewer than 2·split + 1 cells would meet one cell from both sides.
        cells = np.where(np.asarray(periodic) & (cells < 2 * split + 1), 1, cells)
        return cls(tuple(int(c) for c in cells), tuple((box / cells).tolist()), tuple(box.tolist()),
                   tuple(bool(p) for p in periodic), float(cutoff), int(split))

    @property
    def dim(self) -> int:
        return len(self.cells)

    @property
    def count(self) -> int:
        return math.prod(self.cells)

    def reach(self) -> tuple[int, ...]:
        """The cells within the cut-off of a cell along each axis: ``split``, or none along
        a periodic axis of one cell."""
        return tuple(0 if (p and c == 1) else self.split for p, c in zip(self.periodic, self.cells))

    def offsets(self) -> np.ndarray:
        """The stencil of runs ``[S, d]``: a row's candidates are the runs of the cells at
        these offsets from its own (none along the last axis, ± `reach` along the others)."""
        axes = [list(range(-r, r + 1)) for r in self.reach()[:-1]] + [[0]]
        return np.array(np.meshgrid(*axes, indexing="ij")).reshape(self.dim, -1).T.astype(np.int32)

    def run_volume(self) -> float:
        """The volume of a run: 2·reach + 1 cells along the last axis."""
        return math.prod(self.size) * (2 * self.reach()[-1] + 1)

    def cell_of(self, x, xp=jnp):
        """Integer cell coordinates ``[n, d]`` of positions ``x`` (clipped to the grid), with
        the array module ``xp`` (jax.numpy under `jit`, numpy on the host: the same cells, as
        both divide and floor in the positions' dtype)."""
        size = xp.asarray(self.size, x.dtype)
        upper = np.asarray(self.cells, np.int32) - 1
        return xp.clip(xp.floor(x / size).astype(np.int32), 0, upper)

    def linear(self, c, xp=jnp):
        """Linear cell index of integer coordinates ``c`` ``[..., d]`` (the last axis fastest,
        as in a lattice's particle order)."""
        mult = np.cumprod([1] + list(self.cells[:0:-1]))[::-1].astype(np.int32)
        return xp.sum(c * mult, axis=-1)


def run_lengths(grid: CellGrid, counts, xp):
    """Each cell's run count ``[lines, width]`` (`run_table`) and its first cell along the
    line, from the cells' counts ``counts`` (array module ``xp``)."""
    width, reach = grid.cells[-1], grid.reach()[-1]
    per_line = counts.reshape(-1, width)
    c0 = xp.broadcast_to(xp.arange(width, dtype=np.int32)[None, :], per_line.shape)
    if grid.periodic[-1]:
        first = xp.mod(c0 - reach, width)
        count = sum(xp.roll(per_line, -o, axis=1) for o in range(-reach, reach + 1))
    else:
        first = xp.maximum(c0 - reach, 0)
        last = xp.minimum(c0 + reach, width - 1)
        ends = xp.cumsum(per_line, axis=1)
        count = xp.take_along_axis(ends, last, axis=1) - xp.take_along_axis(ends - per_line, first, axis=1)
    return count, first


def run_table(grid: CellGrid, order, counts, capacity: int, n: int, xp, gather):
    """The runs of the cells ``[cells + 1, capacity]`` and the fullest run's count.

    A cell's run is the particles of the cells within `CellGrid.reach` of it along the last
    axis (a line of the grid, wrapped on a periodic axis), taken from ``order`` (the
    particles sorted by cell, the last axis fastest, so that a line's cells are contiguous
    in it) from the run's first cell on and padded with n; the extra row is empty, for the
    runs beyond a wall-bounded edge. ``counts`` is each cell's count, ``xp`` the array
    module and ``gather(a, i)`` reads rows ``a[i]`` at indices it clamps to ``a``."""
    width = grid.cells[-1]
    count, first = run_lengths(grid, counts, xp)
    starts = (xp.cumsum(counts) - counts).reshape(-1, width)
    line_start = starts[:, :1]
    line_len = xp.sum(counts.reshape(-1, width), axis=1, keepdims=True)
    offset = xp.take_along_axis(starts, first, axis=1) - line_start
    slot = xp.arange(capacity, dtype=np.int32)
    within = xp.mod(offset.reshape(-1)[:, None] + slot[None, :], xp.maximum(line_len, 1).repeat(width)[:, None])
    at = xp.broadcast_to(line_start, count.shape).reshape(-1)[:, None] + within
    table = xp.where(slot[None, :] < count.reshape(-1)[:, None], gather(order, at), n)
    table = xp.concatenate([table, xp.full((1, capacity), n, np.int32)]).astype(np.int32)
    return table, xp.max(count)


def run_counts(grid: CellGrid, x) -> int:
    """The fullest run's count (`run_table`) of host positions ``x`` (box frame)."""
    x = np.asarray(x)
    if x.shape[0] == 0:
        return 0
    cid = grid.linear(grid.cell_of(x, np), np)
    return int(np.max(run_lengths(grid, np.bincount(cid, minlength=grid.count), np)[0]))


def row_candidates(grid: CellGrid, rows, x_rows, c_rows, x_pad, table, n: int, xp, gather):
    """The candidates of ``rows`` (positions ``x_rows`` and cells ``c_rows``, ``[B, d]``):
    the particles of the runs of the cells around each row's (`CellGrid.offsets`), ``[B,
    S·run capacity]``, in the stencil's order; the mask of those closer than the cut-off (minimum image on periodic
    axes; never the row itself, and none for padding rows n), and their squared distances
    in the positions' dtype. ``x_pad`` is the positions with a row for index n; ``xp`` and
    ``gather`` as in `run_table`. The compiled build and `host_build` both use it."""
    d = grid.dim
    nc = c_rows[:, None, :] + grid.offsets()[None, :, :]  # [B, S, d]
    inside = xp.ones(nc.shape[:2], bool)
    axes = []
    for a in range(d):
        if grid.periodic[a]:
            axes.append(xp.mod(nc[..., a], grid.cells[a]))
        else:
            inside = inside & (nc[..., a] >= 0) & (nc[..., a] < grid.cells[a])
            axes.append(nc[..., a])
    ncid = xp.where(inside, grid.linear(xp.stack(axes, axis=-1), xp), grid.count)
    cand = gather(table, ncid).reshape(rows.shape[0], -1)
    r2 = xp.zeros(cand.shape, x_pad.dtype)
    for a in range(d):
        dxa = x_rows[:, a, None] - gather(x_pad[:, a], cand)
        if grid.periodic[a]:
            length = xp.asarray(grid.box[a], x_pad.dtype)
            dxa = dxa - length * xp.round(dxa / length)
        r2 = r2 + dxa * dxa
    cutoff_sq = xp.asarray(grid.cutoff ** 2, x_pad.dtype)
    mask = (r2 < cutoff_sq) & (cand < n) & (cand != rows[:, None]) & (rows[:, None] < n)
    return cand, mask, r2


def device_take(a, i):
    return take(a, clamped(i, a.shape[0]))


def host_take(a, i):
    return a[np.minimum(i, a.shape[0] - 1)]


def stable_order(keys, bound: int):
    """``jnp.argsort(keys, stable=True)`` (int32) of integer ``keys`` ``[n]`` in [0, ``bound``),
    as a least-significant-digit radix sort whose passes are sorts of one uint32 key each.

    A pass packs a digit of the keys above each particle's position in the current order
    (log2 n bits) and sorts those packed keys: they are distinct, so the order is the stable
    one, and the position is read back from the low bits. As many passes as the keys' bits
    need digits of 32 − log2 n bits (one pass where both fit in 32 bits; at a million
    particles, two for up to 2^24 keys). XLA:CPU sorts one key with the type's own comparison,
    where an argsort sorts a key and an index through a comparison routine called per pair
    (docs/architecture.md, The neighbour build)."""
    n = keys.shape[0]
    position_bits = max(1, (n - 1).bit_length())  # at most 31: the list's indices are int32
    key_bits = max(1, (int(bound) - 1).bit_length())
    passes = -(-key_bits // (32 - position_bits))
    digit_bits = -(-key_bits // passes)
    position = jnp.arange(n, dtype=jnp.uint32)
    low = jnp.uint32((1 << position_bits) - 1)
    order = jnp.arange(n, dtype=jnp.int32)
    current = keys.astype(jnp.uint32)  # the keys in the current order
    for p in range(passes):
        digit = (current >> (p * digit_bits)) & jnp.uint32((1 << digit_bits) - 1)
        moved = jax.lax.sort((digit << position_bits) | position) & low  # positions, stably sorted by digit
        order, current = take(order, moved), take(current, moved)
    return order


def sorted_cells(grid: CellGrid, x, run_capacity: int, live=None):
    """Cell coordinates, cell order of the particles, the run table and its largest count.

    ``live`` ``[n]`` (bool, None: all) marks the particles the build sees: the others sort
    after every cell's and are in no run, so no row finds them."""
    ci = grid.cell_of(x)
    cid = grid.linear(ci)
    if live is not None:
        cid = jnp.where(live, cid, grid.count)
    order = stable_order(cid, grid.count + (live is not None))
    counts = jnp.zeros(grid.count, jnp.int32).at[cid].add(1, mode="drop")
    return (ci, order) + run_table(grid, order, counts, run_capacity, x.shape[0], jnp, device_take)


def blocks(grid: CellGrid, x, ci, order, table, row_fn, candidates: int, live=None):
    """``row_fn(rows, candidates, mask, r2)`` over the rows in cell order, in blocks of about
    ``candidates`` candidates (at least 64 rows): ``mask`` marks the candidates closer than
    the cut-off, ``r2`` their squared distances. Rows not ``live`` (None: all are) have no
    candidates."""
    n, d = x.shape
    per_row = len(grid.offsets()) * table.shape[1]
    block = max(1, min(max(64, candidates // per_row), n))
    n_blocks = -(-n // block)
    ordered = order if live is None else jnp.where(device_take(live, order), order, n)
    rows = jnp.concatenate([ordered, jnp.full((n_blocks * block - n,), n, jnp.int32)]).reshape(n_blocks, block)
    x_pad = jnp.concatenate([x, jnp.zeros((1, d), x.dtype)])
    c_pad = jnp.concatenate([ci, jnp.zeros((1, d), jnp.int32)])

    def one(r):
        # Rows n pad the last block: they have no pairs.
        cand, mask, r2 = row_candidates(grid, r, device_take(x_pad, r), device_take(c_pad, r), x_pad, table, n, jnp, device_take)
        return row_fn(r, cand, mask, r2)

    return jax.lax.map(one, rows)
