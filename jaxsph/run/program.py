"""The program of a run: `make_simulation` and the `Simulation` it returns.

``sim = make_simulation(scene)`` holds what a run of ``scene`` needs, in jax-md's
``(init_fn, step_fn)`` idiom:

    sim.space, sim.neighbor_fn        # `neighbors.Space` and `neighbors.NeighborFn` (h, skin)
    nbrs = sim.allocate(state.x)      # a neighbour list, on the host
    carry = sim.init(state, params)   # the first carry (`integrators.first_carry`)
    sim.step(carry, params, dt)       # one status-checked step (pure, traceable)
    sim.chunk(carry, params, dt, n_steps, t_frame)   # the compiled loop of one frame interval
    carry.limit                       # the stability limit of a carry's state (its status check's)
    sim.rhs(x, v, rho, m, kind, idx, params)         # the right-hand side (pure)
    sim.derivatives(state, params)    # the right-hand side at a state
    sim.pair_data(x)                  # pair geometry and kernel values at positions x

``sim.rows`` are the scene's static row blocks (`rhs.row_blocks`). A sweep's simulation
(``members=Members(width, mesh)``) runs groups of ``width`` members on each device of
``mesh``: its chunk and `init` take carries and `Params` with a leading member axis.

Caches (bounded, all here or with the object they serve):
- compiled chunk loops, keyed by the Model, its registry entries, the
  space, the row blocks and the member grouping: `_programs`, 32 entries;
- compiled frame-pressure calls of a scheme: `_pressure_program`, 16 entries;
- compiled rebuilds of a sweep's lists after an overflow, keyed by the space: `_rebuild_program`, 16;
- spaces and neighbour functions: `neighbors.make_space`, `neighbors.make_neighbor_fn`, 64
  each; the cell-list functions its lists share: each `neighbors.NeighborFn`;
- compiler-option probes: `compiler._accepted`.
A second run with new `Params` hits these caches and compiles nothing.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxsph._jax_md import partition
from jaxsph.compiler import jit
from jaxsph.integrators import Carry, blank_carry, first_carry, make_step
from jaxsph.model import State, as_device
from jaxsph.kernels import get_kernel
from jaxsph.neighbors import NeighborConfig, allocate, make_neighbor_fn, make_space, pair_geometry, to_box
from jaxsph.rhs import row_blocks
from jaxsph.schemes import resolve
from jaxsph.status import StatusFlag
from jaxsph.terms import PairData, model_terms

__all__ = ["Members", "Simulation", "make_chunk", "make_simulation"]

_AXIS = "batch"  # the mesh axis a sweep's members are split over
_MEMBERS = "members"  # the vmapped axis inside a group of members


def make_chunk(step, axis_name=None, adaptive_dt=False):
    """``chunk(carry, params, dt, n_steps, t_frame)``: the steps of one frame interval,
    stopping early on a failure, then the clock set to the frame time (un-jitted).

    Fixed step: ``n_steps`` steps of ``dt``. With ``adaptive_dt``: before each step, dt is
    the time left to ``t_frame`` spread evenly over the fewest steps within the carry's
    stability limit (``Carry.limit``, which the step's status check found), so the last
    step lands on the frame time; ``n_steps`` is a bound, and an interval that does not
    end within it sets `StatusFlag.STEP_LIMIT`. A member whose ``Params.dt`` is positive
    still takes ``n_steps`` steps of ``dt``.

    With ``axis_name`` (the vmapped axis of a sweep) the loop's condition is taken across the
    batch (``lax.psum``): the loop runs while any member still has steps to take and each
    member's step is held once it is done. A condition that differed between members would
    make `vmap` select the whole carry, neighbour list included, after every step.
    """

    def fixed(carry, params, dt, n_steps):
        def running(i, cr):
            return (i < n_steps) & (cr.status == 0)

        def cond(c):
            i, cr = c
            if axis_name is None:
                return running(i, cr)
            return jax.lax.psum(running(i, cr).astype(jnp.int32), axis_name) > 0

        def body(c):
            i, cr = c
            if axis_name is None:
                return i + 1, step(cr, params, dt)
            return i + 1, step(cr, params, dt, active=i < n_steps)

        _, out = jax.lax.while_loop(cond, body, (jnp.zeros((), jnp.int32), carry))
        taken = (out.step > carry.step) & (dt > 0)  # the dt = 0 start is not a time step
        return out, jnp.where(taken, dt, jnp.inf), jnp.where(taken, dt, 0.0), jnp.ones((), bool)

    def adaptive(carry, params, dt, n_steps, t_frame):
        def running(c):
            i, cr, done = c[:3]
            return (i < n_steps) & (cr.status == 0) & ~done

        def cond(c):
            if axis_name is None:
                return running(c)
            return jax.lax.psum(running(c).astype(jnp.int32), axis_name) > 0

        def body(c):
            i, cr, done, low, high = c
            # The time left, spread evenly over the fewest steps within the current limit; a
            # positive Params.dt keeps the fixed step.
            left = t_frame - cr.t
            count = jnp.maximum(jnp.ceil(left / cr.limit), 1.0)
            given = params.dt > 0
            step_dt = jnp.where(given, dt, left / count).astype(cr.t.dtype)
            last = jnp.where(given, i + 1 >= n_steps, count <= 1.0)
            if axis_name is None:
                new, active = step(cr, params, step_dt), True
            else:
                active = running(c)
                new = step(cr, params, step_dt, active=active)
            taken = (new.step > cr.step) & (step_dt > 0)
            return (i + 1, new, done | (active & last), jnp.where(taken, jnp.minimum(low, step_dt), low),
                    jnp.where(taken, jnp.maximum(high, step_dt), high))

        # The counters start from the carry's own values, so that under shard_map they vary
        # along the member axis as the carry does (a constant start would not). A carry
        # already at a frame time after the start (a sweep member that reached it before
        # another member's list overflowed, `Simulation.resume_groups`) is done and takes no
        # step; the first carry's dt = 0 step to t = 0 (`Simulation.init`) is taken.
        zero_t = carry.t * 0
        done = (carry.t >= t_frame) & (t_frame > 0)
        start = ((carry.step * 0).astype(jnp.int32), carry, done, zero_t + jnp.inf, zero_t)
        _, out, done, low, high = jax.lax.while_loop(cond, body, start)
        return out, low, high, done | (params.dt > 0)

    def chunk(carry: Carry, params, dt, n_steps, t_frame):
        t_frame = t_frame.astype(carry.t.dtype)
        # The step leaves the dt record alone; the loop keeps it outside its own state.
        inner = dataclasses.replace(carry, dt_min=None, dt_max=None)
        if not adaptive_dt:
            out, low, high, done = fixed(inner, params, dt, n_steps)
        else:
            out, low, high, done = adaptive(inner, params, dt, n_steps, t_frame)
        short = (out.status == 0) & ~done  # an adaptive interval that ran out of steps
        status = out.status | jnp.where(short, int(StatusFlag.STEP_LIMIT), 0)
        # Land exactly on the frame time (the clock accumulates dt in floating point).
        return dataclasses.replace(
            out, status=status, fail_step=jnp.where(short, out.step, out.fail_step),
            t=jnp.where(status == 0, t_frame, out.t),
            dt_min=jnp.minimum(carry.dt_min, low).astype(carry.dt_min.dtype),
            dt_max=jnp.maximum(carry.dt_max, high).astype(carry.dt_max.dtype),
        )

    return chunk


@dataclasses.dataclass(frozen=True)
class Members:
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
        sharding = NamedSharding(self.mesh, PartitionSpec(_AXIS))
        return jax.tree_util.tree_map(lambda a: jax.device_put(a, sharding), tree)


def local_mesh() -> Mesh | None:
    """A one-axis mesh over the local devices (None for a single device)."""
    devices = jax.devices()
    return Mesh(np.asarray(devices), (_AXIS,)) if len(devices) > 1 else None


@functools.lru_cache(maxsize=32)
def _programs(model, terms, sp, rows, members, threshold_sq):
    """The compiled chunk loop of one run (``members`` None) or of one group of members.

    ``terms`` (the Model's registry entries) is part of the key, so that re-registering an
    option under the same name builds a new program.
    """
    del terms  # a key only: make_step reads the registry again
    adaptive_dt = model.time_step == "adaptive"
    if members is None:
        return jit(make_chunk(make_step(model, sp, rows=rows), adaptive_dt=adaptive_dt))
    box = np.asarray(sp.box, dtype=sp.dtype)  # a constant of the program (jnp.asarray would compile one)

    def update(nbrs, x):
        # Every list of a vmapped group is rebuilt when any member's particles moved half the
        # skin (lax.psum), so that the rebuild stays a real branch under vmap.
        xb = to_box(sp, x)
        d = jax.vmap(sp.displacement)(xb, nbrs.reference_position)
        moved = jnp.max(jnp.sum(d * d, axis=-1)) > threshold_sq
        anyone = jax.lax.psum(moved.astype(jnp.int32), _MEMBERS) > 0

        def rebuild(nb):
            # Move the reference away by half a box so that jax-md's own check fires.
            far = nb.reference_position + 0.5 * box[None, :].astype(nb.reference_position.dtype)
            return dataclasses.replace(nb, reference_position=far).update(xb)

        return jax.lax.cond(anyone, rebuild, lambda nb: nb, nbrs)

    if members.width == 1:
        # One member per device runs the solo program (its own neighbour update).
        solo = make_chunk(make_step(model, sp, rows=rows), adaptive_dt=adaptive_dt)

        def local(carry, params, dt, n_steps, t_frame):
            squeeze = functools.partial(jax.tree_util.tree_map, lambda a: a[0])
            out = solo(squeeze(carry), squeeze(params), dt[0], n_steps[0], t_frame)
            return jax.tree_util.tree_map(lambda a: a[None], out)
    else:
        step = make_step(model, sp, neighbor_update=update, rows=rows)
        local = jax.vmap(make_chunk(step, axis_name=_MEMBERS, adaptive_dt=adaptive_dt), in_axes=(0, 0, 0, 0, None),
                         axis_name=_MEMBERS)
    if members.mesh is not None:
        spec = PartitionSpec(_AXIS)
        local = jax.shard_map(local, mesh=members.mesh, in_specs=(spec, spec, spec, spec, PartitionSpec()),
                              out_specs=spec)
    return jit(local)


@functools.lru_cache(maxsize=16)
def _pressure_program(model, batched):
    scheme = resolve(model)

    def fn(rho, kept, params):
        return scheme.pressure(model, rho, kept, params)

    return jit(jax.vmap(fn) if batched else fn)


@functools.lru_cache(maxsize=16)
def _rebuild_program(sp):
    def rebuild(template, positions, half_box):
        # The template's reference positions are moved half a box away so that jax-md's skin
        # check fires and every list is built afresh from its member's positions (wrapped
        # into the box here, not by an eager call that would compile a program of its own).
        far = dataclasses.replace(template, reference_position=template.reference_position + half_box[None, :])
        return jax.vmap(lambda x: far.update(to_box(sp, x)))(positions)

    return jit(rebuild)


@dataclasses.dataclass(frozen=True)
class Simulation:
    """What a run of one scene needs (see the module docstring); made by `make_simulation`.

    Attributes:
      model: the `Model`; space: the `Space`; neighbor_fn: the `NeighborFn`;
      neighbors: the `NeighborConfig`; rows: the static `RowBlocks` (or None);
      dtype: the working dtype; members: the sweep's `Members` (None for one run);
      h: the support radius the neighbour functions were made for.
    """

    model: object
    space: object
    neighbor_fn: object
    neighbors: NeighborConfig
    rows: object
    dtype: np.dtype
    members: Members | None = None

    h: float = 0.0

    @property
    def chunk(self):
        """The compiled chunk loop (`make_chunk`) of this scene, from the `_programs` cache."""
        threshold_sq = (0.5 * self.neighbors.skin * self.h) ** 2 if self.members else None
        return _programs(self.model, model_terms(self.model), self.space, self.rows, self.members, threshold_sq)

    @property
    def step(self):
        return make_step(self.model, self.space, rows=self.rows)

    @property
    def scheme(self):
        """The `schemes.Scheme` the Model names."""
        return resolve(self.model)

    @property
    def rhs(self):
        """The scheme's right-hand side (`rhs.make_rhs` with its EOS, or without pressure)."""
        return self.scheme.make_rhs(self.model, self.space, self.rows)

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
        return allocate(self.neighbor_fn, self.space, x, extra_capacity=extra_capacity, at_least=at_least)

    def init(self, state: State, params, nbrs=None, *, differentiable: bool = False) -> Carry:
        """The first carry: a dt = 0 step from a blank carry (`integrators.first_carry`).

        By default the step is taken by the compiled chunk (nothing else is compiled); with
        ``differentiable=True`` by the step itself, so that ``init`` can be traced under
        `jax.grad` or `jax.vmap` (as `rollout` does). For a sweep's simulation ``params``
        has a leading member axis of one group and the carry is the group's, on the mesh.
        """
        nbrs = self.allocate(state.x) if nbrs is None else nbrs
        blank = blank_carry(self.model, state, nbrs)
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

    def regrow(self, starts: list[Carry]) -> list[Carry]:
        """The carries ``starts`` with neighbour lists of a larger capacity, built at their
        positions, to rerun a chunk from its start after an overflow on jax-md's build (on the
        cell build one run goes on from where it stopped, `resume`, and a sweep's groups
        `resume_groups`): every row and cell gets half again (one capacity for a sweep's
        groups)."""
        if self.members is None:
            (start,) = starts
            nbrs = self.allocate(start.state.x, extra_capacity=max(4, start.nbrs.idx.shape[1] // 2))
            return [dataclasses.replace(start, nbrs=nbrs)]
        rows, cells = starts[0].nbrs.idx.shape[-1], int(starts[0].nbrs.cell_list_capacity)
        return self._rebuilt(starts, rows + max(4, rows // 2), cells + max(2, cells // 2))

    def _rebuilt(self, carries: list[Carry], rows: int, cells: int) -> list[Carry]:
        """A sweep's group ``carries`` with lists of one capacity, at least ``rows`` and
        ``cells``, built at their positions (one host allocation, then one jitted, vmapped
        rebuild per group), grown by half again while any of them overflows."""
        x0 = carries[0].state.x[0]
        half_box = 0.5 * np.asarray(self.space.box, dtype=x0.dtype)
        while True:
            if self.neighbor_fn.sized_by_need:
                template = self.allocate(x0, at_least=(rows, cells))
            else:
                template = self.allocate(x0)
                extra = max(0, rows - template.idx.shape[1])
                if extra:
                    template = self.allocate(x0, extra_capacity=extra)
            lists = [_rebuild_program(self.space)(template, c.state.x, half_box) for c in carries]
            if not any(np.any(jax.device_get(nb.did_buffer_overflow)) for nb in lists):
                return [dataclasses.replace(c, nbrs=self.members.shard(nb)) for c, nb in zip(carries, lists)]
            rows = int(1.5 * template.idx.shape[1]) + 1
            cells = int(1.5 * template.cell_list_capacity) + 1

    @property
    def resumes_after_overflow(self) -> bool:
        """Whether an overflowed chunk goes on from where it stopped (`resume`): one run on
        the cell build. A sweep on the cell build goes on group by group (`resume_groups`);
        jax-md's build reruns the interval (`regrow`)."""
        return self.members is None and self.neighbor_fn.sized_by_need

    def resume_groups(self, starts: list[Carry], stopped: list[Carry], n_steps: list) -> tuple[list, list, list]:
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
        rows = max(c.nbrs.idx.shape[-1] for c in (*starts, *stopped))
        cells = max(int(c.nbrs.cell_list_capacity) for c in (*starts, *stopped))
        overflowed, over = [], []
        for c in stopped:
            members = np.flatnonzero(np.atleast_1d(np.asarray(c.status)) & flag)
            codes = np.atleast_1d(np.asarray(c.nbrs.error.code))
            overflowed += [(self.allocate(np.asarray(c.state.x[m])), int(codes[m])) for m in members]
            over.append(len(members) > 0)
        rows, cells = self.sized_capacities(rows, cells, overflowed)
        bases, steps_left, pending = [], [], []
        for start, stop, n, grew in zip(starts, stopped, n_steps, over):
            if grew:
                bases.append(dataclasses.replace(stop, status=stop.status & ~flag))
                steps_left.append(n - (stop.step - start.step))
            else:
                bases.append(stop), steps_left.append(n)
            pending.append(grew)
        return self._rebuilt(bases, rows, cells), steps_left, pending

    def resume(self, stopped: list[Carry]) -> list[Carry]:
        """The carry an overflowed chunk returned (its last good state: positions, velocities,
        densities and cached derivatives of the step before the overflow) with a list built
        at its positions, sized there (`sized_capacities`), and the overflow cleared, for the
        chunk to go on from. The pairs inside h are those of any list that holds them all,
        so the run is that of a list that never overflowed (to rounding: its rows are built at
        other steps, so their pairs come in another order)."""
        (stop,) = stopped
        old = stop.nbrs
        need = self.allocate(stop.state.x)
        at_least = self.sized_capacities(old.idx.shape[1], old.cell_list_capacity,
                                         [(need, int(np.asarray(old.error.code)))])
        if at_least == (need.idx.shape[1], need.cell_list_capacity):
            nbrs = need
        else:
            nbrs = self.allocate(stop.state.x, at_least=at_least)
        status = stop.status & ~int(StatusFlag.NEIGHBOR_OVERFLOW)
        return [dataclasses.replace(stop, nbrs=nbrs, status=status)]

    def sized_capacities(self, rows: int, cells: int, overflowed) -> tuple[int, int]:
        """Row and cell capacities for lists regrown after an overflow of lists of ``rows``
        and ``cells``: at least those of the lists allocated at each overflowed state (the
        allocation's margins at the density there), and where that is no more than before, a
        quarter more room for the rows or the cells that ran out (``overflowed``: pairs of
        such a list and the overflowed list's jax-md partition error code)."""
        new_rows, new_cells, code = rows, cells, 0
        for need, member_code in overflowed:
            new_rows, new_cells = max(new_rows, need.idx.shape[1]), max(new_cells, int(need.cell_list_capacity))
            code |= member_code
        errors = partition.PartitionErrorCode
        if code & errors.NEIGHBOR_LIST_OVERFLOW and new_rows <= rows:
            new_rows = rows + max(4, rows // 4)
        if code & errors.CELL_LIST_OVERFLOW and new_cells <= cells:
            new_cells = cells + max(2, cells // 4)
        if (new_rows, new_cells) == (rows, cells):  # no code to go by: grow both
            new_rows, new_cells = rows + max(4, rows // 4), cells + max(2, cells // 4)
        return new_rows, new_cells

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
        return np.asarray(_pressure_program(self.model, batched)(rho, kept, params))


def make_simulation(scene, neighbors: NeighborConfig | None = None, *, members: Members | None = None) -> Simulation:
    """The `Simulation` of ``scene``: space and neighbour functions for its h and the skin,
    its row blocks, and its compiled programs (made on first use, then cached).

    Args:
      scene: the `Scene` (its Model, domain, h, working dtype and kinds are used).
      neighbors: `NeighborConfig` (skin and capacity head-room).
      members: group a sweep's members (`Members`); None for one run.
    """
    neighbors = (neighbors or NeighborConfig()).for_dim(scene.model.dim)
    dtype = np.dtype(np.asarray(scene.state.x).dtype)
    h = float(np.asarray(scene.params.h).reshape(-1)[0])
    sp = make_space(scene.domain, h * (1 + neighbors.skin), dtype)
    nfn = make_neighbor_fn(sp, h, neighbors.skin * h, neighbors.capacity_multiplier, neighbors.build)
    return Simulation(model=scene.model, space=sp, neighbor_fn=nfn, neighbors=neighbors,
                      rows=row_blocks(scene.model, scene.state.kind), dtype=dtype, members=members, h=h)
