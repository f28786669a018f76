"""A blocked cell-list neighbour build behind jax-md's dense `NeighborList` interface.

The list is jax-md's dense format: ``idx`` ``[n, capacity]`` holds, for every particle, the
particles closer than the cut-off (support radius plus skin), padded with n; the list is
allocated on the host, updated under `jit` (rebuilt once two particles may have closed in by
the skin, `may_have_closed_in`) and says through ``did_buffer_overflow`` that a cell or a row ran out of room. Only the build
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
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
from jaxsph import compiler
from jaxsph._jax_md import partition

from jaxsph.cell_grid import (CellGrid, blocks, host_take, row_candidates, run_counts, run_table, sorted_cells,
                               stable_order)
from jaxsph.pairs import clamped, take

__all__ = ["CellGrid", "CellNeighborFns", "build", "count_neighbors", "host_build", "may_have_closed_in", "run_counts",
           "stable_order"]

_PEC = partition.PartitionErrorCode
BLOCK_CANDIDATES = 1 << 19
"""Candidates per block of the build (rows × stencil × run capacity)."""
HOST_ENTRIES = 1 << 26
"""Allocation builds and measures the list on the host (`host_build`) where the widest list
(particles × stencil × the fullest run's count) has at most this many entries."""
HOST_BLOCK_CANDIDATES = 1 << 20
"""Candidates per block of `host_build`."""
THIN_RUN_ROOM = 1.5
"""Room for this many times a uniform fluid's count in a run of a split grid (2D: a box half
a cut-off wide and 2.5 long), on top of two standard deviations of a Poisson count. A thin
run's count strays further than a ball's: in 2D dam breaks at a/20 to a/80 the fullest run
held 27–29 particles against a uniform 16.3 (1.65–1.78 times), in Taylor–Green flows
1.44–1.48 times; the runs of a grid of whole cells keep room for the uniform count."""
REUSE_BYTES = 1 << 27
"""`CellNeighborFns.allocate` keeps its last list up to this size, and hands it out again for
the same positions and capacities."""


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
    ci, order, table, _ = sorted_cells(grid, x, run_capacity)

    def most(r, cand, mask, r2):
        return jnp.max(jnp.sum(mask, axis=1)), _density_of_rows(grid, mask, r2)

    counts, density = blocks(grid, x, ci, order, table, most, candidates)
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
    table, _ = run_table(grid, order, np.bincount(cid, minlength=grid.count), run_capacity, n, np, host_take)
    x_pad = np.concatenate([x, np.zeros((1, d), x.dtype)])
    block = max(1, candidates // (len(grid.offsets()) * run_capacity))

    def one(lo):
        rows = np.arange(lo, min(lo + block, n), dtype=np.int32)
        cand, mask, r2 = row_candidates(grid, rows, x[rows], ci[rows], x_pad, table, n, np, host_take)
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


def build(grid: CellGrid, x, run_capacity: int, capacity: int, candidates: int = BLOCK_CANDIDATES, live=None):
    """The dense list ``[n, capacity]`` of positions ``x`` (in the box frame) and its error
    code (`partition.PartitionErrorCode` bits: a row or a run overflowed; a run's overflow
    is jax-md's cell-list overflow). ``live`` ``[n]`` (None: all) marks the particles of the
    list: the others have an empty row and are in no row (`sorted_cells`).

    A row's neighbours come in the same order whatever ``run_capacity`` and ``capacity``
    are (the candidates' order, padding skipped), so a list built with more room, cut to
    ``capacity`` columns, is the list built with ``capacity``."""
    n = x.shape[0]
    # The list is piecewise constant in x: no derivative flows through it, and none of the
    # build's intermediates is kept for a backward pass.
    x = jax.lax.stop_gradient(x)
    ci, order, table, max_run = sorted_cells(grid, x, run_capacity, live)

    def pack(r, cand, mask, r2):
        cs = _row_prefix_count(mask, run_capacity)
        # One flat index a candidate: a full row's extra pairs fall beyond its capacity + 1
        # slots and are dropped with the misses.
        width = capacity + 1
        slot = jnp.where(mask & (cs <= capacity), cs - 1, capacity)
        flat = (jnp.arange(r.shape[0], dtype=jnp.int32)[:, None] * width + slot).reshape(-1)
        packed = jnp.full((r.shape[0] * width,), n, jnp.int32).at[flat].set(cand.reshape(-1), mode="drop")
        return packed.reshape(-1, width)[:, :capacity], jnp.max(cs[:, -1])

    packed, most = blocks(grid, x, ci, order, table, pack, candidates, live)
    in_cell_order = packed.reshape(-1, capacity)[:n]
    inverse = jnp.zeros(n, jnp.int32).at[order].set(jnp.arange(n, dtype=jnp.int32))
    idx = take(in_cell_order, clamped(inverse, n))
    code = (jnp.where(jnp.max(most) > capacity, int(_PEC.NEIGHBOR_LIST_OVERFLOW), 0)
            | jnp.where(max_run > run_capacity, int(_PEC.CELL_LIST_OVERFLOW), 0)).astype(jnp.uint8)
    return idx, code


def may_have_closed_in(d, skin):
    """Whether two particles may have come closer by more than ``skin`` given their
    displacements ``d`` ``[n, dim]`` since the last build: a pair not in the list was at least
    the cut-off apart then, and is closer than h now only if |d_i − d_j| > skin. The largest
    |d_i − d_j| is bounded by twice the largest |d| (jax-md's rule: rebuild at half the skin)
    and by the diagonal of the box that holds every d; the smaller bound is used. Where part
    of the fluid is at rest and part moves one way (a dam break's collapse and surge) the box's
    diagonal is about the largest |d|, so a list lasts about twice as long."""
    twice = 4.0 * jnp.max(jnp.sum(d * d, axis=-1))
    box = jnp.sum((jnp.max(d, axis=0) - jnp.min(d, axis=0)) ** 2)
    return jnp.minimum(twice, box) > skin * skin


class CellNeighborFns:
    """``allocate`` and ``update`` of dense neighbour lists built by `build`.

    Args:
      displacement: jax-md displacement of the box (periodic wrap where the box has it).
      grid: the `CellGrid` (its cut-off is the list's: support radius plus skin).
      skin: the lists are rebuilt once two particles may have closed in by ``skin``
        (`may_have_closed_in`).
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
        self.skin = skin
        self.capacity_multiplier = capacity_multiplier
        self.candidates = candidates
        self.host_entries = host_entries
        self._last = None  # (positions, capacities asked for, list) of the last allocation
        self._count = compiler.jit(lambda x, c: count_neighbors(grid, x, c, candidates), static_argnums=1)
        self._build = compiler.jit(lambda x, c, k: build(grid, x, c, k, candidates), static_argnums=(1, 2))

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
        """The list at positions ``x``: rebuilt when two particles may have closed in by more
        than the skin since the last build (`may_have_closed_in`), else ``nbrs`` (traceable)."""
        x = jax.lax.stop_gradient(x)
        d = jax.vmap(self.displacement)(x, nbrs.reference_position)
        moved = may_have_closed_in(d, self.skin)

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
