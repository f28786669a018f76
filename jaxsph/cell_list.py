"""A blocked cell-list neighbour build behind jax-md's dense `NeighborList` interface.

The list is jax-md's dense format: ``idx`` ``[n, capacity]`` holds, for every particle, the
particles closer than the cut-off (support radius plus skin), padded with n; the list is
allocated on the host, updated under `jit` (rebuilt once a particle has moved half the skin)
and says through ``did_buffer_overflow`` that a cell or a row ran out of room. Only the build
differs from jax-md's:

1. each particle's cell on a uniform grid of cells no smaller than cut-off / split along
   each axis (the last axis fastest, as in a lattice's particle order; the split is `SPLIT`
   of the dimension); a periodic axis with fewer than 2·split + 1 cells is one cell wide, so
   that no cell is visited twice;
2. the particles sorted by cell, the cells' counts and starts, and a table ``[cells + 1, run
   capacity]`` of each cell's run: the particles of the 2·split + 1 cells around it along
   the last axis, which are contiguous in the sorted order (the extra row is empty, for the runs
   beyond a wall-bounded edge);
3. the rows, in cell order, in blocks of about ``candidates`` / (stencil × run capacity)
   rows (`lax.map`): each row's candidates are the runs of the (2·split + 1)^(d − 1) cells
   around its own across the last axis, with the minimum image on periodic axes; those closer than
   the cut-off are packed into the row's slots (a prefix count and one scatter);
4. the rows put back in particle order.

Only one block's candidates (about ``candidates`` of them) exist at a time, where jax-md's
build holds every particle's at once; each distance is computed once; and the runs of small
cells hold fewer candidates than jax-md's 3^d cells of side cut-off: in 2D a row's 5 runs
span 6.25 cut-off² against 9, for a ball of π.

Allocation runs the same build in numpy on the host (`host_build`) where the widest list
fits `HOST_ENTRIES`, so that it compiles nothing; larger lists are measured and built by
compiled programs. Both give the same list.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
from jaxsph._jax_md import partition

__all__ = ["CellGrid", "CellNeighborFns", "build", "clamped", "count_neighbors", "host_build", "run_counts", "stable_order",
           "take"]

_PEC = partition.PartitionErrorCode
BLOCK_CANDIDATES = 1 << 19
"""Candidates per block of the build (rows × stencil × run capacity)."""
HOST_ENTRIES = 1 << 26
"""Allocation builds and measures the list on the host (`host_build`) where the widest list
(particles × stencil × the fullest run's count) has at most this many entries."""
HOST_BLOCK_CANDIDATES = 1 << 20
"""Candidates per block of `host_build`."""
SPLIT = {2: 2, 3: 1}
"""Cells per cut-off along an axis, by dimension: a row's candidates are the runs of
2·split + 1 cells along the last axis at (2·split + 1)^(d − 1) offsets. In 2D, 5 runs of 5 cells of
side cut-off / 2 span 6.25 cut-off² against the 9 of 3 × 3 cells of side cut-off. In 3D at
split 2 a run is 1.3 dx wide at h = 2 dx and a 0.3 h skin: on a lattice it holds up to 4
lattice lines, 28 particles against 11 on average, and its capacity undoes the gain; 3D
grids keep cells of side cut-off, in runs of 3."""
FINE_CELLS = 1 << 22
"""The most cells a split grid may have; a larger one has cells of side cut-off."""
THIN_RUN_ROOM = 1.5
"""Room for this many times a uniform fluid's count in a run of a split grid (2D: a box half
a cut-off wide and 2.5 long), on top of two standard deviations of a Poisson count. A thin
run's count strays further than a ball's: in 2D dam breaks at a/20 to a/80 the fullest run
held 27–29 particles against a uniform 16.3 (1.65–1.78 times), in Taylor–Green flows
1.44–1.48 times; the runs of a grid of whole cells keep room for the uniform count."""
REUSE_BYTES = 1 << 27
"""`CellNeighborFns.allocate` keeps its last list up to this size, and hands it out again for
the same positions and capacities."""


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


def _run_lengths(grid: CellGrid, counts, xp):
    """Each cell's run count ``[lines, width]`` (`_run_table`) and its first cell along the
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


def _run_table(grid: CellGrid, order, counts, capacity: int, n: int, xp, gather):
    """The runs of the cells ``[cells + 1, capacity]`` and the fullest run's count.

    A cell's run is the particles of the cells within `CellGrid.reach` of it along the last
    axis (a line of the grid, wrapped on a periodic axis), taken from ``order`` (the
    particles sorted by cell, the last axis fastest, so that a line's cells are contiguous
    in it) from the run's first cell on and padded with n; the extra row is empty, for the
    runs beyond a wall-bounded edge. ``counts`` is each cell's count, ``xp`` the array
    module and ``gather(a, i)`` reads rows ``a[i]`` at indices it clamps to ``a``."""
    width = grid.cells[-1]
    count, first = _run_lengths(grid, counts, xp)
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
    """The fullest run's count (`_run_table`) of host positions ``x`` (box frame)."""
    x = np.asarray(x)
    if x.shape[0] == 0:
        return 0
    cid = grid.linear(grid.cell_of(x, np), np)
    return int(np.max(_run_lengths(grid, np.bincount(cid, minlength=grid.count), np)[0]))


def _row_candidates(grid: CellGrid, rows, x_rows, c_rows, x_pad, table, n: int, xp, gather):
    """The candidates of ``rows`` (positions ``x_rows`` and cells ``c_rows``, ``[B, d]``):
    the particles of the runs of the cells around each row's (`CellGrid.offsets`), ``[B,
    S·run capacity]``, in the stencil's order; the mask of those closer than the cut-off (minimum image on periodic
    axes; never the row itself, and none for padding rows n), and their squared distances
    in the positions' dtype. ``x_pad`` is the positions with a row for index n; ``xp`` and
    ``gather`` as in `_run_table`. The compiled build and `host_build` both use it."""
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


def _take(a, i):
    return take(a, clamped(i, a.shape[0]))


def _host_take(a, i):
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


def _sorted_cells(grid: CellGrid, x, run_capacity: int):
    """Cell coordinates, cell order of the particles, the run table and its largest count."""
    ci = grid.cell_of(x)
    cid = grid.linear(ci)
    order = stable_order(cid, grid.count)
    counts = jnp.zeros(grid.count, jnp.int32).at[cid].add(1)
    return (ci, order) + _run_table(grid, order, counts, run_capacity, x.shape[0], jnp, _take)


def _blocks(grid: CellGrid, x, ci, order, table, row_fn, candidates: int):
    """``row_fn(rows, candidates, mask, r2)`` over the rows in cell order, in blocks of about
    ``candidates`` candidates (at least 64 rows): ``mask`` marks the candidates closer than
    the cut-off, ``r2`` their squared distances."""
    n, d = x.shape
    per_row = len(grid.offsets()) * table.shape[1]
    block = max(1, min(max(64, candidates // per_row), n))
    n_blocks = -(-n // block)
    rows = jnp.concatenate([order, jnp.full((n_blocks * block - n,), n, jnp.int32)]).reshape(n_blocks, block)
    x_pad = jnp.concatenate([x, jnp.zeros((1, d), x.dtype)])
    c_pad = jnp.concatenate([ci, jnp.zeros((1, d), jnp.int32)])

    def one(r):
        # Rows n pad the last block: they have no pairs.
        cand, mask, r2 = _row_candidates(grid, r, _take(x_pad, r), _take(c_pad, r), x_pad, table, n, jnp, _take)
        return row_fn(r, cand, mask, r2)

    return jax.lax.map(one, rows)


def _ball_volume(dim: int, radius: float) -> float:
    return math.pi ** (dim / 2) / math.gamma(dim / 2 + 1) * radius ** dim


def _density_of_rows(grid: CellGrid, mask, r2, xp=jnp):
    """The largest local number density of the rows: (1 + Σ_j w_ij) / ∫ w dV with
    w = (1 − r²/R²)² over the ball of the cut-off R (array module ``xp``)."""
    dim = grid.dim
    # ∫ (1 − r²/R²)² dV over the ball, as a share of its volume.
    weight_volume = (1.0 - 2.0 * dim / (dim + 2) + dim / (dim + 4)) * _ball_volume(dim, grid.cutoff)
    w = xp.where(mask, (1.0 - r2 / grid.cutoff ** 2) ** 2, 0.0)
    return xp.max(1.0 + xp.sum(w, axis=1)) / weight_volume


def count_neighbors(grid: CellGrid, x, run_capacity: int, candidates: int = BLOCK_CANDIDATES):
    """The largest number of neighbours of a particle and the largest local number density
    (traceable; ``run_capacity`` must hold the fullest run, `run_counts`).

    The density of a particle is (1 + Σ_j w_ij) / ∫ w dV with w = (1 − r²/R²)² over the ball
    of the cut-off R. Where a count jumps by a whole lattice shell as the cut-off crosses
    one, this density does not: it is the fluid's, ordered or not."""
    ci, order, table, _ = _sorted_cells(grid, x, run_capacity)

    def most(r, cand, mask, r2):
        return jnp.max(jnp.sum(mask, axis=1)), _density_of_rows(grid, mask, r2)

    counts, density = _blocks(grid, x, ci, order, table, most, candidates)
    return jnp.max(counts), jnp.max(density)


def host_build(grid: CellGrid, x: np.ndarray, run_capacity: int, candidates: int = HOST_BLOCK_CANDIDATES,
               workers: int | None = None):
    """`build` in numpy, on the host, with a slot for every candidate: ``(rows_of, most,
    density)`` for positions ``x`` (box frame; ``run_capacity`` must hold the fullest run),
    with ``most`` the largest number of neighbours of a particle and ``density`` the largest
    local number density (as `count_neighbors` gives them); ``rows_of(capacity)`` is the list
    ``[n, capacity]`` for a capacity of at least ``most``.

    The candidates and the distances are those of `build`, in the positions' dtype and in the
    same order (runs by the stencil, a run's particles in cell order), so a row's pairs come in
    the order `build` packs them: padded to a capacity that holds them, this is `build`'s list.
    The blocks of rows run on ``workers`` threads (numpy releases the interpreter lock in its
    array loops; the default is one per available core).
    """
    x = np.asarray(x)
    n, d = x.shape
    ci = grid.cell_of(x, np)
    cid = grid.linear(ci, np)
    order = np.argsort(cid, kind="stable").astype(np.int32)  # jnp.argsort's order
    table, _ = _run_table(grid, order, np.bincount(cid, minlength=grid.count), run_capacity, n, np, _host_take)
    x_pad = np.concatenate([x, np.zeros((1, d), x.dtype)])
    block = max(1, candidates // (len(grid.offsets()) * run_capacity))

    def one(lo):
        rows = np.arange(lo, min(lo + block, n), dtype=np.int32)
        cand, mask, r2 = _row_candidates(grid, rows, x[rows], ci[rows], x_pad, table, n, np, _host_take)
        counts = mask.sum(axis=1)
        width = int(counts.max())
        packed = np.full((len(rows), width), n, np.int32)
        at, col = np.nonzero(mask)  # row-major: each row's pairs in the candidates' order
        packed[at, (np.cumsum(mask, axis=1) - 1)[at, col]] = cand[at, col]
        return lo, packed, width, float(_density_of_rows(grid, mask, r2, np))

    starts = range(0, n, block)
    if workers is None:
        workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if workers > 1 and len(starts) > 1:
        with concurrent.futures.ThreadPoolExecutor(min(workers, len(starts))) as pool:
            pieces = list(pool.map(one, starts))
    else:
        pieces = [one(lo) for lo in starts]
    most = max((p[2] for p in pieces), default=0)
    density = max((p[3] for p in pieces), default=0.0)

    def rows_of(capacity: int) -> np.ndarray:
        out = np.full((n, capacity), n, np.int32)
        for lo, packed, width, _ in pieces:
            out[lo:lo + len(packed), :width] = packed
        return out

    return rows_of, most, density


def _capacity(measured: int, expected: float, multiplier: float, extra: int, room: float = 1.0) -> int:
    """Room for ``multiplier`` × the ``measured`` occupancy (jax-md's rule) and for ``room``
    × an ``expected`` one plus two standard deviations of a Poisson count, whichever is
    larger."""
    return max(1, int(measured * multiplier + extra),
               math.ceil(room * expected + 2.0 * math.sqrt(max(expected, 0.0)) + extra))


def _row_prefix_count(mask, run_capacity: int):
    """The running count of ``mask`` ``[B, S·run_capacity]`` along each row (int32), as
    ``cumsum(mask, axis=1)`` gives it, in two levels: within each run's ``run_capacity``
    candidates, then over the stencil's S runs, each a product with a triangular matrix of
    ones (in float32, exact for counts below 2^24). XLA:CPU makes a running sum a window
    of the row's length at every position, a scalar loop; a matrix product runs in its
    vectorised library."""
    rows = mask.shape[0]
    upper = jnp.triu(jnp.ones((run_capacity, run_capacity), jnp.float32))
    in_run = jnp.matmul(mask.reshape(rows, -1, run_capacity).astype(jnp.float32), upper)
    runs = in_run.shape[1]
    strict = jnp.triu(jnp.ones((runs, runs), jnp.float32), k=1)
    before = jnp.matmul(in_run[:, :, -1], strict)
    return (in_run + before[:, :, None]).reshape(rows, -1).astype(jnp.int32)


def build(grid: CellGrid, x, run_capacity: int, capacity: int, candidates: int = BLOCK_CANDIDATES):
    """The dense list ``[n, capacity]`` of positions ``x`` (in the box frame) and its error
    code (`partition.PartitionErrorCode` bits: a row or a run overflowed; a run's overflow
    is jax-md's cell-list overflow).

    A row's neighbours come in the same order whatever ``run_capacity`` and ``capacity``
    are (the candidates' order, padding skipped), so a list built with more room, cut to
    ``capacity`` columns, is the list built with ``capacity``."""
    n = x.shape[0]
    # The list is piecewise constant in x: no derivative flows through it, and none of the
    # build's intermediates is kept for a backward pass.
    x = jax.lax.stop_gradient(x)
    ci, order, table, max_run = _sorted_cells(grid, x, run_capacity)

    def pack(r, cand, mask, r2):
        cs = _row_prefix_count(mask, run_capacity)
        # One flat index a candidate: a full row's extra pairs fall beyond its capacity + 1
        # slots and are dropped with the misses.
        width = capacity + 1
        slot = jnp.where(mask & (cs <= capacity), cs - 1, capacity)
        flat = (jnp.arange(r.shape[0], dtype=jnp.int32)[:, None] * width + slot).reshape(-1)
        packed = jnp.full((r.shape[0] * width,), n, jnp.int32).at[flat].set(cand.reshape(-1), mode="drop")
        return packed.reshape(-1, width)[:, :capacity], jnp.max(cs[:, -1])

    packed, most = _blocks(grid, x, ci, order, table, pack, candidates)
    in_cell_order = packed.reshape(-1, capacity)[:n]
    inverse = jnp.zeros(n, jnp.int32).at[order].set(jnp.arange(n, dtype=jnp.int32))
    idx = take(in_cell_order, clamped(inverse, n))
    code = (jnp.where(jnp.max(most) > capacity, int(_PEC.NEIGHBOR_LIST_OVERFLOW), 0)
            | jnp.where(max_run > run_capacity, int(_PEC.CELL_LIST_OVERFLOW), 0)).astype(jnp.uint8)
    return idx, code


class CellNeighborFns:
    """``allocate`` and ``update`` of dense neighbour lists built by `build`.

    Args:
      displacement: jax-md displacement of the box (periodic wrap where the box has it).
      grid: the `CellGrid` (its cut-off is the list's: support radius plus skin).
      skin: the lists are rebuilt once a particle has moved ``skin / 2``.
      capacity_multiplier: head-room of the row and cell capacities over the occupancy found
        at allocation.
      candidates: candidates per block of the build.
      host_entries: the largest list (entries) that allocation builds at its widest on the
        host (see `allocate`).
    """

    def __init__(self, displacement, grid: CellGrid, skin: float, capacity_multiplier: float,
                 candidates: int = BLOCK_CANDIDATES, host_entries: int = HOST_ENTRIES):
        self.displacement = displacement
        self.grid = grid
        self.threshold_sq = (0.5 * skin) ** 2
        self.capacity_multiplier = capacity_multiplier
        self.candidates = candidates
        self.host_entries = host_entries
        self._last = None  # (positions, capacities asked for, list) of the last allocation
        self._count = jax.jit(lambda x, c: count_neighbors(grid, x, c, candidates), static_argnums=1)
        self._build = jax.jit(lambda x, c, k: build(grid, x, c, k, candidates), static_argnums=(1, 2))

    def allocate(self, x, extra_capacity: int = 0, at_least: tuple[int, int] = (0, 0)) -> partition.NeighborList:
        """A new list for positions ``x`` in the box frame (on the host; not under `jit`);
        ``extra_capacity`` slots are added to every row and to every cell, as jax-md does,
        and the row and cell capacities are at least ``at_least`` (row, cell).

        Where the widest list fits ``host_entries``, `host_build` builds it on the host (every
        candidate of the fullest cells has a slot) and measures the occupancy, and the rows
        are cut to the capacity: nothing is compiled. Else one compiled program measures and
        a second builds.

        The last list (up to `REUSE_BYTES`) is kept with a copy of its positions: an
        allocation at equal positions with the same capacities asked for returns it instead
        of building it again (a script that runs one scene with new `Params` pays the build
        once)."""
        x_host = np.asarray(x)
        asked = (int(extra_capacity), int(at_least[0]), int(at_least[1]))
        last = self._last
        if (last is not None and last[1] == asked and last[0].shape == x_host.shape
                and last[0].dtype == x_host.dtype and np.array_equal(last[0], x_host)):
            return last[2]
        nbrs = self._allocate(x, x_host, extra_capacity, at_least)
        self._last = (x_host.copy(), asked, nbrs) if nbrs.idx.nbytes <= REUSE_BYTES else None
        return nbrs

    def _allocate(self, x, x_host, extra_capacity, at_least):
        n = x_host.shape[0]
        most_in_run = max(1, run_counts(self.grid, x_host))
        widest = len(self.grid.offsets()) * most_in_run
        on_host = n * widest <= self.host_entries
        if on_host:
            rows_of, most, density = host_build(self.grid, x_host, most_in_run)
        else:
            x = jnp.asarray(x)
            most, density = self._count(x, most_in_run)
        most, density = int(most), float(density)
        # A row's expected neighbours: its ball's particles but itself.
        capacity = _capacity(most, density * _ball_volume(self.grid.dim, self.grid.cutoff) - 1.0,
                             self.capacity_multiplier, extra_capacity)
        run_capacity = _capacity(most_in_run, density * self.grid.run_volume(), self.capacity_multiplier,
                                 extra_capacity, room=THIN_RUN_ROOM if self.grid.split > 1 else 1.0)
        capacity, run_capacity = max(capacity, int(at_least[0])), max(run_capacity, int(at_least[1]))
        if not on_host:
            idx, code = self._build(x, run_capacity, capacity)
            return self._list(idx, x, code, run_capacity, capacity)
        # No row holds more than ``most`` <= ``capacity`` pairs and no run more than
        # ``most_in_run`` <= ``run_capacity`` particles: the cut loses none and nothing
        # overflowed.
        idx = rows_of(capacity)
        x = x if isinstance(x, jax.Array) else jax.device_put(x_host)
        return self._list(jax.device_put(idx), x, jax.device_put(np.zeros((), np.uint8)), run_capacity, capacity)

    def update(self, x, nbrs: partition.NeighborList, **unused) -> partition.NeighborList:
        """The list at positions ``x``: rebuilt when a particle has moved half the skin since
        the last build, else ``nbrs`` (traceable)."""
        x = jax.lax.stop_gradient(x)
        d = jax.vmap(self.displacement)(x, nbrs.reference_position)
        moved = jnp.max(jnp.sum(d * d, axis=-1)) > self.threshold_sq

        def rebuild(nb):
            idx, code = build(self.grid, x, nb.cell_list_capacity, nb.idx.shape[1], self.candidates)
            return self._list(idx, x, code | nb.error.code, nb.cell_list_capacity, nb.idx.shape[1])

        return jax.lax.cond(moved, rebuild, lambda nb: nb, nbrs)

    def _list(self, idx, x, code, run_capacity, capacity):
        return partition.NeighborList(
            idx=idx, reference_position=x, error=partition.PartitionError(code),
            cell_list_capacity=run_capacity, max_occupancy=capacity,
            format=partition.NeighborListFormat.Dense, cell_size=None, cell_list_fn=None,
            update_fn=self.update,
        )
