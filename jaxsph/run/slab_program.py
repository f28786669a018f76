"""The compiled programs of a run split over devices: one device's step (`split_step`), the
`PartitionSpec` tree of a split carry (`carry_specs`), and the chunk loop under
`jax.shard_map` (`chunk_program`; `rollout`'s are in `jaxsph.run.slab_rollout`)."""

from __future__ import annotations

import dataclasses
import functools

import jax
from jax.sharding import Mesh, PartitionSpec

from jaxsph.compiler import jit
from jaxsph.integrators import make_step
from jaxsph.rhs import RowBlocks
from jaxsph.run.chunk import make_chunk
from jaxsph.run.slab_part import AXIS, Layout, Part, join_own, split_own
from jaxsph.schemes import resolve

__all__ = ["carry_specs", "chunk_program", "split_step"]


def split_step(model, space, layout: Layout):
    """One device's step of a split run (`integrators.make_step` with its `Part`)."""
    part = Part(layout, space, resolve(model).particle_fields)
    # The halo rows need their density and wall values, not their accelerations.
    blocks = RowBlocks(None, None, (0, layout.owned)) if layout.devices > 1 else None
    return make_step(model, space, neighbor_update=part.update, blocks=blocks, part=part)


def carry_specs(structure, fields=None):
    """The `PartitionSpec` tree of a split run's carry of tree structure ``structure``:
    per-device arrays (the scheme state's per-particle ``fields``, `Scheme.particle_fields`)
    split along `AXIS`, the clock, the status and the scheme's run fields replicated."""
    carry = jax.tree_util.tree_unflatten(structure, [0] * structure.num_leaves)
    split = PartitionSpec(AXIS)
    whole = jax.tree_util.tree_map(lambda _: PartitionSpec(), carry)
    per_particle, run = split_own(carry.scheme, fields)
    return dataclasses.replace(
        whole, state=jax.tree_util.tree_map(lambda _: split, carry.state),
        scheme=join_own(jax.tree_util.tree_map(lambda _: split, per_particle),
                        jax.tree_util.tree_map(lambda _: PartitionSpec(), run), fields),
        nbrs=jax.tree_util.tree_map(lambda _: split, carry.nbrs))


@functools.lru_cache(maxsize=16)
def chunk_program(model, space, layout: Layout, mesh: Mesh, adaptive: bool, structure):
    """The compiled chunk loop (`run.chunk.make_chunk`) of a split run: ``chunk(carry,
    params, dt, n_steps, t_frame)`` on carries laid out by `distribute`. ``structure`` is
    the carry's tree structure (a key; the specs follow it)."""
    chunk = make_chunk(split_step(model, space, layout), adaptive_dt=adaptive)
    specs = carry_specs(structure, resolve(model).particle_fields)
    whole = PartitionSpec()
    program = jax.shard_map(chunk, mesh=mesh, in_specs=(specs, whole, whole, whole, whole), out_specs=specs,
                            check_vma=False)
    return jit(program)
