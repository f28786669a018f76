"""What a run does when a neighbour list overflows: `recover`, owned by the neighbour build.

The pairs inside h are those of any list that holds them all, so a run that recovers from an
overflow is that of a list that never overflowed. On the cell build (`NeighborConfig(build=
"cells")`, the default) one run goes on from the state where its list overflowed with a list
sized there (`resume`), and a sweep's groups do so group by group (`resume_groups`: those
that did not overflow keep their frame); on jax-md's build every group reruns the interval
with half again the capacity (`regrow`).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import numpy as np

from jaxsph._jax_md import partition
from jaxsph.compiler import jit
from jaxsph.integrators import Carry
from jaxsph.neighbors import far_reference, to_box
from jaxsph.run.members import to_host
from jaxsph.status import StatusFlag

__all__ = ["recover", "regrow", "resume", "resume_groups", "sized_capacities"]


def recover(sim, starts: list[Carry], stopped: list[Carry], n_steps: list, pending: list) -> tuple[list, list, list]:
    """The carries, step counts and pending flags a frame interval goes on with after an
    overflow: ``starts`` are the groups' carries at the interval's start, ``stopped`` what
    their chunks returned, ``n_steps`` their step bounds (see the module docstring)."""
    if sim.members is None and sim.list_builder.allocates_at_least:
        left = [n - (c.step - s.step) for n, c, s in zip(n_steps, stopped, starts)]
        return resume(sim, stopped), left, pending
    if sim.members is not None and sim.list_builder.allocates_at_least:
        return resume_groups(sim, starts, stopped, n_steps)
    return regrow(sim, starts), n_steps, pending


@functools.lru_cache(maxsize=16)
def _rebuild_program(space):
    def rebuild(template, positions, half_box):
        # The template's reference positions are moved away (`far_reference`) so that the
        # skin check fires and every list is built afresh from its member's positions (wrapped
        # into the box here, not by an eager call that would compile a program of its own).
        far = dataclasses.replace(template, reference_position=far_reference(template.reference_position, half_box))
        return jax.vmap(lambda x: far.update(to_box(space, x)))(positions)

    return jit(rebuild)


def regrow(sim, starts: list[Carry]) -> list[Carry]:
    """The carries ``starts`` with neighbour lists of a larger capacity, built at their
    positions, to rerun a chunk from its start after an overflow on jax-md's build (on the
    cell build one run goes on from where it stopped, `resume`, and a sweep's groups
    `resume_groups`): every row and cell gets half again (one capacity for a sweep's
    groups)."""
    if sim.members is None:
        (start,) = starts
        nbrs = sim.allocate(start.state.x, extra_capacity=max(4, start.nbrs.idx.shape[1] // 2))
        return [dataclasses.replace(start, nbrs=nbrs)]
    slots, cells = starts[0].nbrs.idx.shape[-1], int(starts[0].nbrs.cell_list_capacity)
    return rebuilt(sim, starts, slots + max(4, slots // 2), cells + max(2, cells // 2))

def rebuilt(sim, carries: list[Carry], slots: int, cells: int) -> list[Carry]:
    """A sweep's group ``carries`` with lists of one capacity, at least ``slots`` (neighbour
    slots per row) and ``cells``, built at their positions (one host allocation, then one
    jitted, vmapped rebuild per group), grown by half again while any of them overflows."""
    x0 = carries[0].state.x[0]
    half_box = 0.5 * np.asarray(sim.space.box, dtype=x0.dtype)
    while True:
        if sim.list_builder.allocates_at_least:
            template = sim.allocate(x0, at_least=(slots, cells))
        else:
            template = sim.allocate(x0)
            extra = max(0, slots - template.idx.shape[1])
            if extra:
                template = sim.allocate(x0, extra_capacity=extra)
        lists = [_rebuild_program(sim.space)(template, c.state.x, half_box) for c in carries]
        if not any(np.any(a) for a in to_host([nb.did_buffer_overflow for nb in lists])):
            return [dataclasses.replace(c, nbrs=sim.members.shard(nb)) for c, nb in zip(carries, lists)]
        slots = int(1.5 * template.idx.shape[1]) + 1
        cells = int(1.5 * template.cell_list_capacity) + 1

def resume_groups(sim, starts: list[Carry], stopped: list[Carry], n_steps: list) -> tuple[list, list, list]:
    """A sweep's groups after an overflow (cell build): ``(carries, n_steps, pending)``.

    The groups share one capacity, sized over every overflowed member's stopped state
    (`sized_capacities`) and at least every group's current one. A group none of whose
    members overflowed keeps what its chunk returned (the frame reached, or a failure)
    and is not run again (``pending`` False). A group with an overflowed member goes on
    from what its chunk returned, the overflow cleared, each member with the steps it has
    left (as `resume` does for one run): a member that reached the frame time or failed
    takes no step. Every group's list is rebuilt, at the capacity, at the state it goes
    on from."""
    flag = int(StatusFlag.NEIGHBOR_OVERFLOW)
    slots = max(c.nbrs.idx.shape[-1] for c in (*starts, *stopped))
    cells = max(int(c.nbrs.cell_list_capacity) for c in (*starts, *stopped))
    overflowed, over = [], []
    for c in stopped:
        status, codes, x = to_host((c.status, c.nbrs.error.code, c.state.x))
        members = np.flatnonzero(np.atleast_1d(status) & flag)
        codes = np.atleast_1d(codes)
        overflowed += [(sim.allocate(x[m]), int(codes[m])) for m in members]
        over.append(len(members) > 0)
    slots, cells = sized_capacities(slots, cells, overflowed)
    bases, steps_left, pending = [], [], []
    for start, stop, n, grew in zip(starts, stopped, n_steps, over):
        if grew:
            bases.append(dataclasses.replace(stop, status=stop.status & ~flag))
            steps_left.append(n - (stop.step - start.step))
        else:
            bases.append(stop), steps_left.append(n)
        pending.append(grew)
    return rebuilt(sim, bases, slots, cells), steps_left, pending

def resume(sim, stopped: list[Carry]) -> list[Carry]:
    """The carry an overflowed chunk returned (its last good state: positions, velocities,
    densities and cached derivatives of the step before the overflow) with a list built
    at its positions, sized there (`sized_capacities`), and the overflow cleared, for the
    chunk to go on from. The pairs inside h are those of any list that holds them all,
    so the run is that of a list that never overflowed (to rounding: its rows are built at
    other steps, so their pairs come in another order)."""
    (stop,) = stopped
    old = stop.nbrs
    need = sim.allocate(stop.state.x)
    at_least = sized_capacities(old.idx.shape[1], old.cell_list_capacity,
                                     [(need, int(np.asarray(old.error.code)))])
    if at_least == (need.idx.shape[1], need.cell_list_capacity):
        nbrs = need
    else:
        nbrs = sim.allocate(stop.state.x, at_least=at_least)
    status = stop.status & ~int(StatusFlag.NEIGHBOR_OVERFLOW)
    return [dataclasses.replace(stop, nbrs=nbrs, status=status)]

def sized_capacities(slots: int, cells: int, overflowed) -> tuple[int, int]:
    """Slot and cell capacities for lists regrown after an overflow of lists of ``slots``
    (neighbour slots per row) and ``cells``: at least those of the lists allocated at each
    overflowed state (the allocation's margins at the density there), and where that is no
    more than before, a quarter more room for the slots or the cells that ran out
    (``overflowed``: pairs of such a list and the overflowed list's jax-md partition error
    code)."""
    new_slots, new_cells, code = slots, cells, 0
    for need, member_code in overflowed:
        new_slots, new_cells = max(new_slots, need.idx.shape[1]), max(new_cells, int(need.cell_list_capacity))
        code |= member_code
    errors = partition.PartitionErrorCode
    if code & errors.NEIGHBOR_LIST_OVERFLOW and new_slots <= slots:
        new_slots = slots + max(4, slots // 4)
    if code & errors.CELL_LIST_OVERFLOW and new_cells <= cells:
        new_cells = cells + max(2, cells // 4)
    if (new_slots, new_cells) == (slots, cells):  # no code to go by: grow both
        new_slots, new_cells = slots + max(4, slots // 4), cells + max(2, cells // 4)
    return new_slots, new_cells
