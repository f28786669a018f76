"""How a sweep's members are grouped and placed: `MemberGroups` (members per device, the mesh),
`local_mesh` (one axis over the devices, `jax.sharding`: under `jax.distributed` those of
every process) and `to_host` (member arrays back to every process)."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

__all__ = ["AXIS", "MEMBERS", "MemberGroups", "local_mesh", "to_host"]

AXIS = "batch"
"""The mesh axis a sweep's members are split over."""
MEMBERS = "members"
"""The vmapped axis inside a group of members."""


@dataclasses.dataclass(frozen=True)
class MemberGroups:
    """How a sweep groups its members: ``width`` per device of ``mesh`` (None: one device)."""

    width: int = 1
    mesh: Mesh | None = None

    @property
    def group(self) -> int:
        """Members per call of the chunk loop (devices × width)."""
        return self.width * (1 if self.mesh is None else self.mesh.devices.size)

    def shard(self, tree):
        """``tree`` placed on the mesh, split along its leading member axis."""
        if self.mesh is None:  # device_put: jnp.asarray of a host array compiles a program per shape
            return jax.tree_util.tree_map(jax.device_put, tree)
        sharding = NamedSharding(self.mesh, PartitionSpec(AXIS))
        return jax.tree_util.tree_map(lambda a: jax.device_put(a, sharding), tree)


def local_mesh() -> Mesh | None:
    """A one-axis mesh over the devices, every process's under `jax.distributed` (None for a
    single device)."""
    devices = jax.devices()
    return Mesh(np.asarray(devices), (AXIS,)) if len(devices) > 1 else None


def to_host(tree):
    """NumPy copies of ``tree``'s arrays on the host. Where an array spans devices of other
    processes (a sweep under `jax.distributed`), the whole tree is gathered from every process
    (`multihost_utils.process_allgather`): a collective, which every process reaches in the
    same order since all run the same sweep, and after which each holds every member."""
    leaves = jax.tree_util.tree_leaves(tree)
    if any(isinstance(a, jax.Array) and not a.is_fully_addressable for a in leaves):
        return jax.tree_util.tree_map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))
    return jax.tree_util.tree_map(np.asarray, jax.device_get(tree))
