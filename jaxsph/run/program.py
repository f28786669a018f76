"""The program of a run: `make_simulation` and the `Simulation` it returns.

``sim = make_simulation(scene)`` holds what a run of ``scene`` needs, in jax-md's
``(init_fn, step_fn)`` idiom:

    sim.space, sim.list_builder        # `neighbors.Space` and `neighbors.ListBuilder` (h, skin)
    nbrs = sim.allocate(state.x)      # a neighbour list, on the host
    carry = sim.init(state, params)   # the first carry (`integrators.first_carry`)
    sim.step(carry, params, dt)       # one status-checked step (pure, traceable)
    sim.chunk(carry, params, dt, n_steps, t_frame)   # the compiled loop of one frame interval
    carry.dt_stable                       # the stability limit of a carry's state (its status check's)
    sim.rhs(x, v, rho, m, kind, idx, params)         # the right-hand side (pure)
    sim.derivatives(state, params)    # the right-hand side at a state
    sim.pair_data(x)                  # pair geometry and kernel values at positions x
    sim.recover(starts, stopped, n_steps, pending)   # carries to go on with after an overflow

``sim.blocks`` are the scene's static row blocks (`rhs.row_blocks`). A sweep's simulation
(``members=MemberGroups(width, mesh)``) runs groups of ``width`` members on each device of
``mesh``: its chunk and `init` take carries and `Params` with a leading member axis.

Caches (bounded, all here or with the object they serve):
- compiled chunk loops, keyed by the Model, its registry entries and scheme entry, the
  space, the row blocks and the member grouping: `_chunk_program`, 32 entries;
- compiled frame-pressure calls of a scheme, keyed by the Model and the scheme entry:
  `_pressure_program`, 16 entries;
- compiled rebuilds of a sweep's lists after an overflow, keyed by the space:
  `overflow._rebuild_program`, 16;
- spaces and neighbour functions: `neighbors.make_space`, `neighbors.make_list_builder`, 64
  each; the cell-list functions its lists share: each `neighbors.ListBuilder`;
- compiler-option probes: `compiler._accepted`.
A second run with new `Params` hits these caches and compiles nothing.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec

from jaxsph.compiler import jit
from jaxsph.integrators import Carry, blank_carry, first_carry, make_step
from jaxsph.kernels import get_kernel
from jaxsph.model import State, as_device
from jaxsph.cell_list import may_have_closed_in
from jaxsph.neighbors import (NeighborConfig, allocate, far_reference, make_list_builder, make_space, pair_geometry,
                              to_box)
from jaxsph.rhs import row_blocks
from jaxsph.run import overflow
from jaxsph.run.chunk import make_chunk
from jaxsph.run.members import AXIS, MEMBERS, MemberGroups
from jaxsph.schemes import resolve
from jaxsph.terms import PairData, model_terms

__all__ = ["Simulation", "make_simulation"]


@functools.lru_cache(maxsize=32)
def _chunk_program(model, terms, scheme, space, blocks, members, skin):
    """The compiled chunk loop of one run (``members`` None) or of one group of members.

    ``terms`` and ``scheme`` (the Model's registry entries) are part of the key, so that
    re-registering an option or a scheme under the same name builds a new program.
    """
    del terms, scheme  # keys only: make_step reads the registries again
    adaptive_dt = model.time_step == "adaptive"
    if members is None:
        return jit(make_chunk(make_step(model, space, blocks=blocks), adaptive_dt=adaptive_dt))
    box = np.asarray(space.box, dtype=space.dtype)  # a constant of the program (jnp.asarray would compile one)

    def update(nbrs, x):
        # Every list of a vmapped group is rebuilt when any member's particles may have closed
        # in by the skin (lax.psum), so that the rebuild stays a real branch under vmap.
        xb = to_box(space, x)
        d = jax.vmap(space.displacement)(xb, nbrs.reference_position)
        moved = may_have_closed_in(d, skin)
        anyone = jax.lax.psum(moved.astype(jnp.int32), MEMBERS) > 0

        def rebuild(nb):
            # Move the reference away (`far_reference`) so that the list's own check fires.
            far = far_reference(nb.reference_position, 0.5 * box)
            return dataclasses.replace(nb, reference_position=far).update(xb)

        return jax.lax.cond(anyone, rebuild, lambda nb: nb, nbrs)

    if members.width == 1:
        # One member per device runs the solo program (its own neighbour update).
        solo = make_chunk(make_step(model, space, blocks=blocks), adaptive_dt=adaptive_dt)

        def local(carry, params, dt, n_steps, t_frame):
            squeeze = functools.partial(jax.tree_util.tree_map, lambda a: a[0])
            out = solo(squeeze(carry), squeeze(params), dt[0], n_steps[0], t_frame)
            return jax.tree_util.tree_map(lambda a: a[None], out)
    else:
        step = make_step(model, space, neighbor_update=update, blocks=blocks)
        local = jax.vmap(make_chunk(step, axis_name=MEMBERS, adaptive_dt=adaptive_dt), in_axes=(0, 0, 0, 0, None),
                         axis_name=MEMBERS)
    if members.mesh is not None:
        spec = PartitionSpec(AXIS)
        # Unchecked replication: the vmapped group's psum over its own named axis inside
        # shard_map trips the replication check (an assertion in `pvary`); every output is
        # per device.
        local = jax.shard_map(local, mesh=members.mesh, in_specs=(spec, spec, spec, spec, PartitionSpec()),
                              out_specs=spec, check_vma=False)
    return jit(local)


@functools.lru_cache(maxsize=16)
def _pressure_program(model, scheme, batched):

    def fn(rho, kept, params):
        return scheme.pressure(model, rho, kept, params)

    return jit(jax.vmap(fn) if batched else fn)


@dataclasses.dataclass(frozen=True)
class Simulation:
    """What a run of one scene needs (see the module docstring); made by `make_simulation`.

    Attributes:
      model: the `Model`; space: the `Space`; list_builder: the `ListBuilder`;
      neighbors: the `NeighborConfig`; blocks: the static `RowBlocks` (or None);
      dtype: the working dtype; members: the sweep's `MemberGroups` (None for one run);
      h: the support radius the neighbour functions were made for.
    """

    model: object
    space: object
    list_builder: object
    neighbors: NeighborConfig
    blocks: object
    dtype: np.dtype
    members: MemberGroups | None = None

    h: float = 0.0

    @property
    def chunk(self):
        """The compiled chunk loop (`make_chunk`) of this scene, from the `_chunk_program` cache."""
        skin = self.neighbors.skin * self.h if self.members else None
        return _chunk_program(self.model, model_terms(self.model), self.scheme, self.space, self.blocks, self.members,
                              skin)

    @property
    def step(self):
        return make_step(self.model, self.space, blocks=self.blocks)

    @property
    def scheme(self):
        """The `schemes.Scheme` the Model names."""
        return resolve(self.model)

    @property
    def rhs(self):
        """The scheme's right-hand side (`rhs.make_rhs` with its EOS, or without pressure)."""
        return self.scheme.make_rhs(self.model, self.space, self.blocks)

    def kept(self, carry):
        """What a frame keeps of ``carry``'s scheme state beyond its `State` (the scheme's
        ``frame``; None where the pressure follows from ρ)."""
        return self.scheme.frame(carry.scheme)

    def prepare(self, state, params):
        """``state`` and ``params`` as device arrays in the working dtype (kinds int32).

        Host arrays are converted on the host and then placed (no program is compiled for
        the conversions); device arrays and tracers are converted by JAX."""
        params = params.astype(self.dtype)
        state = state.replace(x=as_device(state.x, self.dtype), v=as_device(state.v, self.dtype),
                              rho=as_device(state.rho, self.dtype), m=as_device(state.m, self.dtype),
                              kind=as_device(state.kind, np.int32))
        return state, params

    def derivatives(self, state: State, params, nbrs=None):
        """The right-hand side (`rhs.Derivatives`) at ``state``, with a neighbour list
        allocated at its positions when none is given."""
        state, params = self.prepare(state, params)
        nbrs = self.allocate(state.x) if nbrs is None else nbrs
        return self.rhs(state.x, state.v, state.rho, state.m, state.kind, nbrs.idx, params)

    def pair_data(self, x, nbrs=None):
        """`terms.PairData` of positions ``x`` (pairs, ∇W, (dW/dr)/r and W of the model's
        kernel at ``params.h``), with a list allocated at ``x`` when none is given."""
        x = jnp.asarray(x, self.dtype)
        nbrs = self.allocate(x) if nbrs is None else nbrs
        kernel = get_kernel(self.model.kernel, self.model.dim)
        pairs = pair_geometry(self.space, x, nbrs.idx, self.h)
        f_ab = jnp.where(pairs.mask, kernel.dw_dr_over_r(pairs.r, self.h), 0.0)
        w = jnp.where(pairs.mask, kernel.w(pairs.r, self.h), 0.0)
        return PairData(pairs, pairs.dx * f_ab, f_ab, w)

    def allocate(self, x, extra_capacity: int = 0, at_least: tuple[int, int] = (0, 0)):
        """A neighbour list for positions ``x`` (host side); ``at_least``: the smallest row
        and cell capacities (cell build)."""
        return allocate(self.list_builder, self.space, x, extra_capacity=extra_capacity, at_least=at_least)

    def init(self, state: State, params, nbrs=None, *, differentiable: bool = False) -> Carry:
        """The first carry: a dt = 0 step from a blank carry (`integrators.first_carry`).

        By default the step is taken by the compiled chunk (nothing else is compiled); with
        ``differentiable=True`` by the step itself, so that ``init`` can be traced under
        `jax.grad` or `jax.vmap` (as `rollout` does). For a sweep's simulation ``params``
        has a leading member axis of one group and the carry is the group's, on the mesh.
        """
        nbrs = self.allocate(state.x) if nbrs is None else nbrs
        blank = blank_carry(self.model, state, nbrs, len(self.space.domain.zones))
        if differentiable:
            if self.members is not None:
                raise ValueError("Simulation.init: differentiable=True is for a simulation of one run")
            return first_carry(self.step, blank, params, jnp.zeros((), state.x.dtype))
        shape = () if self.members is None else (self.members.group,)
        place = jax.device_put if self.members is None else self.members.shard
        if self.members is not None:
            blank = place(jax.tree_util.tree_map(lambda a: np.broadcast_to(np.asarray(a), shape + np.shape(a)), blank))
        zero_dt, one = place((np.zeros(shape, self.dtype), np.ones(shape, np.int32)))
        t0 = jax.device_put(np.zeros((), self.dtype))
        return first_carry(lambda c, p, dt: self.chunk(c, p, dt, one, t0), blank, params, zero_dt)
    def recover(self, starts: list[Carry], stopped: list[Carry], n_steps: list, pending: list):
        """``(carries, n_steps, pending)`` to go on with after a neighbour-list overflow, as
        the neighbour build decides (`run.overflow.recover`)."""
        return overflow.recover(self, starts, stopped, n_steps, pending)

    def pressure(self, rho, kept, params) -> np.ndarray:
        """The scheme's pressure of frame densities ``rho`` and what the frames kept of the
        scheme state (`kept`, stacked like ``rho``; None for WCSPH, whose pressure is
        EOS(ρ)), through one compiled call (for a sweep's simulation, ``rho`` ``[B, ...]``
        with ``params`` leaves ``[B]``)."""
        batched = self.members is not None
        # Host arrays go straight to the compiled call (converting them first with jnp.asarray
        # would compile a small program per shape).
        params = jax.tree_util.tree_map(lambda a: a if isinstance(a, jax.Array) else np.asarray(a), params)
        rho = rho if isinstance(rho, jax.Array) else np.asarray(rho)
        return np.asarray(_pressure_program(self.model, self.scheme, batched)(rho, kept, params))


def make_simulation(scene, neighbors: NeighborConfig | None = None, *,
                    members: MemberGroups | None = None) -> Simulation:
    """The `Simulation` of ``scene``: space and neighbour functions for its h and the skin,
    its row blocks, and its compiled programs (made on first use, then cached).

    Args:
      scene: the `Scene` (its Model, domain, h, working dtype and kinds are used).
      neighbors: `NeighborConfig` (skin and capacity head-room).
      members: group a sweep's members (`MemberGroups`); None for one run.
    """
    neighbors = (neighbors or NeighborConfig()).for_dim(scene.model.dim)
    dtype = np.dtype(np.asarray(scene.state.x).dtype)
    h = float(np.asarray(scene.params.h).reshape(-1)[0])
    space = make_space(scene.domain, h * (1 + neighbors.skin), dtype)
    list_builder = make_list_builder(space, h, neighbors.skin * h, neighbors.capacity_multiplier, neighbors.build)
    return Simulation(model=scene.model, space=space, list_builder=list_builder, neighbors=neighbors,
                      # Kinds change at open boundaries: no row is known to stay fluid or wall.
                      blocks=None if scene.domain.zones else row_blocks(scene.model, scene.state.kind), dtype=dtype,
                      members=members, h=h)
