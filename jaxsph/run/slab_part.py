"""The device side of a run split over devices (`jaxsph.run.slabs`): each device's rows and
neighbour list (`SlabList`), the static `Layout`, the halo width (`halo_levels`), the
scheme state's per-particle part (`split_own`), and what a device does before each step,
its halo refills and the mesh's reductions (`Part`). The programs under `jax.shard_map` are
in `jaxsph.run.slab_program`; the host side, and the design, in `jaxsph.run.slabs`."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from jaxsph._jax_md import partition
from jaxsph.cell_grid import CellGrid
from jaxsph.cell_list import build as build_list
from jaxsph.integrators import Carry
from jaxsph.kinds import FLUID, PAD
from jaxsph.neighbors import to_box
from jaxsph.terms import model_terms

__all__ = ["AXIS", "CODE_WORDS", "Layout", "Part", "SlabList", "halo_levels", "join_own", "split_own"]

AXIS = "space"
"""The mesh axis a run's slabs are split over."""
MAX_REGROWTHS = 12
"""Regrowths of one interval after which a split run gives up (each doubles what ran out)."""
_PEC = partition.PartitionErrorCode

# `SlabList.code` bits: what ran out within an interval.
LIST, RUN, OWNED, HALO, MOVING, STALE = 1, 2, 4, 8, 16, 32
CODE_WORDS = {LIST: "neighbour list", RUN: "cell run", OWNED: "owned rows", HALO: "halo rows",
              MOVING: "moving rows", STALE: "rebuild margin"}


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SlabList:
    """A device's neighbour list and its slab's bookkeeping (`Carry.nbrs` of a split run).

    Attributes (one device's arrays; on the mesh each has a leading device axis):
      idx: the dense list ``[rows, k]`` of local rows (padded with ``rows``).
      gid: each row's global particle index ``[rows]`` (−1: empty).
      ref: the positions at the last rebuild ``[rows, d]``.
      send: the owned rows the lower and the upper neighbour hold as halo ``[2, halo]``
        (``rows``: none).
      bounds: the slab's lower and upper bound along the split axis ``[1, 2]``.
      code: what ran out since the interval started ``[1]`` (the module's bits).
      due: rebuild before the next step ``[1]``.
      moved: the particles this device sent to a neighbour since the interval started and
        the rebuilds it took part in ``[1, 2]``.
    """

    idx: jax.Array
    gid: jax.Array
    ref: jax.Array
    send: jax.Array
    bounds: jax.Array
    code: jax.Array
    due: jax.Array
    moved: jax.Array

    @property
    def did_buffer_overflow(self):
        return self.code[0] != 0


@dataclasses.dataclass(frozen=True)
class Layout:
    """The static shape of a split run (part of its compiled program's key).

    Attributes:
      devices: slabs (devices along `AXIS`); axis: the split axis.
      owned, halo, moving: rows per device for owned particles, for each halo, and for the
        particles that move to each neighbour at a rebuild.
      capacity, run_capacity: the neighbour list's row and cell-run capacities.
      width: the halo width (`halo_levels` support radii plus the skin).
      threshold: half the skin (a rebuild is due before any particle moves that far).
      margin: the rebuild is due this many times the last step's drift before ``threshold``.
      grid: the cell grid of a slab with its halos (the device's neighbour box).
      frame: the local box starts ``frame`` before the slab's lower bound along the axis.
      periodic: the domain is periodic along the axis; length: its length along the axis.
      count: the particles of the run.
    """

    devices: int
    axis: int
    owned: int
    halo: int
    moving: int
    capacity: int
    run_capacity: int
    width: float
    threshold: float
    margin: float
    grid: CellGrid
    frame: float
    periodic: bool
    length: float
    count: int

    @property
    def rows(self) -> int:
        return self.owned + 2 * self.halo


def halo_levels(model) -> int:
    """The passes over the pairs within one step whose values reach the forces: the density
    (summed, or advanced by its rate), the wall values, a viscosity's per-particle values,
    surface tension's normals and curvature (two), and the forces themselves."""
    terms = model_terms(model)
    levels = 2  # density, forces
    levels += terms.walls is not None
    levels += terms.viscosity is not None and terms.viscosity.prepare is not None
    levels += 2 * (terms.surface_tension is not None)
    return levels


def split_own(own, fields):
    """A scheme state as ``(rows, run)``: its per-particle fields (a dict of them; the whole
    state where ``fields``, `Scheme.particle_fields`, is None) and the rest (the state with
    those fields None; None where every field is per particle)."""
    if fields is None:
        return own, None
    return {f: getattr(own, f) for f in fields}, dataclasses.replace(own, **{f: None for f in fields})


def join_own(rows, run, fields):
    """The scheme state of `split_own`'s parts."""
    return rows if fields is None else dataclasses.replace(run, **rows)


class Part:
    """A device's part of a split run, inside the compiled program (`integrators.make_step`'s
    ``part``): the rows it owns, the mesh's reductions, and `before`, what happens before
    each step. ``fields``: the scheme state's per-particle fields (`Scheme.particle_fields`)."""

    def __init__(self, layout: Layout, space, fields=None):
        self.layout, self.space, self.fields = layout, space, fields
        self.size = layout.count

    # -- reductions over the mesh
    def owned(self, nbrs):
        return (jnp.arange(nbrs.gid.shape[0]) < self.layout.owned) & (nbrs.gid >= 0)

    def total(self, a):
        return jax.lax.psum(a, AXIS)

    def bits(self, b):
        every = jax.lax.all_gather(b, AXIS)
        return jax.lax.reduce(every, jnp.zeros((), every.dtype), jax.lax.bitwise_or, (0,))

    def mesh_dt(self, limit_of, state, own):
        """The stability limit of the whole mesh's particles: ``limit_of(state, own)`` (the
        scheme's, a function of maxima over the fluid) of the rows that hold each device's
        extremes (largest and smallest density, largest speed, largest norm of each vector
        of the scheme state), gathered from every device; the scheme state's fields of the
        whole run are the mesh's already (`largest`)."""
        fluid = state.kind == FLUID
        low = jnp.asarray(-jnp.inf, state.rho.dtype)
        rows, run = split_own(own, self.fields)
        keys = [state.rho, -state.rho, jnp.sum(state.v * state.v, axis=-1)]
        keys += [jnp.sum(a * a, axis=-1) for a in jax.tree_util.tree_leaves(rows)
                 if a.ndim == 2 and a.shape == state.v.shape]
        extremes = jnp.stack([jnp.argmax(jnp.where(fluid, k, low)) for k in keys])
        pick = functools.partial(jax.tree_util.tree_map, lambda a: jnp.take(a, extremes, axis=0))
        every_state, every_rows = jax.lax.all_gather((pick(state), pick(rows)), AXIS, tiled=True)
        return limit_of(every_state, join_own(every_rows, run, self.fields))

    def largest(self, a):
        """The mesh's largest of a device's ``a`` (outside the gradient)."""
        return jax.lax.pmax(jax.lax.stop_gradient(a), AXIS)

    def argmax(self, values, nbrs):
        """The global index of the owned row with the mesh's largest of ``values`` ``[rows]``."""
        mine = jnp.where(self.owned(nbrs), jax.lax.stop_gradient(values), -jnp.inf)
        i = jnp.argmax(mine)
        best, who = jax.lax.all_gather((mine[i], nbrs.gid[i]), AXIS)
        return who[jnp.argmax(best)]

    def refill(self, a, nbrs):
        """``a`` ``[rows, ...]`` with its halo rows refilled from their owners' rows, for a
        value a scheme computes within a step."""
        return a if self.layout.devices == 1 else self._from_owners(a, nbrs.send)

    def _from_owners(self, tree, send):
        """Every array of ``tree`` with its halo rows taken from their owners (one `ppermute`
        each way): the rows below from the lower neighbour's upper send list, the rows above
        from the upper neighbour's lower one; a row sent by nobody is zeros."""
        below = self._send(self._take(tree, send[1]), +1)
        above = self._send(self._take(tree, send[0]), -1)
        return jax.tree_util.tree_map(
            lambda a, b, c: jnp.concatenate([a[:self.layout.owned], b.astype(a.dtype), c.astype(a.dtype)]),
            tree, below, above)

    def first(self, mask, nbrs):
        gid = jnp.where(mask & self.owned(nbrs), nbrs.gid, self.size)
        return jax.lax.pmin(jnp.min(gid), AXIS)

    # -- moving particles between devices
    def _send(self, tree, direction: int):
        """``tree`` from each device to its neighbour ``direction`` (+1 up, −1 down) along the
        axis; a device without that neighbour (the ends of a walled axis) gets zeros."""
        lay = self.layout
        pairs = [(d, d + direction) for d in range(lay.devices) if 0 <= d + direction < lay.devices]
        if lay.periodic:
            pairs.append((lay.devices - 1, 0) if direction > 0 else (0, lay.devices - 1))
        return jax.lax.ppermute(tree, AXIS, pairs)

    @staticmethod
    def _take(particles, index):
        """The rows ``index`` of every per-particle array; an index beyond them gives zeros."""
        return jax.tree_util.tree_map(lambda a: jnp.take(a, index, axis=0, mode="fill", fill_value=0), particles)

    @staticmethod
    def _put(particles, index, values):
        return jax.tree_util.tree_map(lambda a, b: a.at[index].set(b.astype(a.dtype), mode="drop"), particles, values)

    def _relative(self, x, bounds):
        """Each row's position along the axis relative to the slab's centre (minimum image on
        a periodic axis) and the slab's half width."""
        lay = self.layout
        lo, hi = bounds[0, 0], bounds[0, 1]
        r = x[:, lay.axis] - 0.5 * (lo + hi)
        if lay.periodic:
            r = r - lay.length * jnp.round(r / lay.length)
        return r, 0.5 * (hi - lo)

    def _ends(self):
        """Whether this device has a lower and an upper neighbour."""
        lay = self.layout
        d = jax.lax.axis_index(AXIS)
        return (d > 0) | lay.periodic, (d < lay.devices - 1) | lay.periodic

    def _emptied(self, particles, empty, params):
        """``rows`` with the rows ``empty`` made empty: no particle (gid −1), PAD, no mass."""
        state, own, gid = particles
        state = state.replace(
            kind=jnp.where(empty, PAD, state.kind).astype(state.kind.dtype),
            m=jnp.where(empty, 0.0, state.m).astype(state.m.dtype),
            v=jnp.where(empty[:, None], 0.0, state.v).astype(state.v.dtype),
            rho=jnp.where(empty, params.rho0, state.rho).astype(state.rho.dtype))
        return state, own, jnp.where(empty, -1, gid)

    def _beyond(self, particles, bounds, reach):
        """The owned rows below the slab's lower bound plus ``reach`` and those at or above
        its upper bound less ``reach`` (``reach`` 0: outside the slab), on the sides that
        have a neighbour."""
        lay = self.layout
        state, _, gid = particles
        live = (jnp.arange(gid.shape[0]) < lay.owned) & (gid >= 0)
        r, half = self._relative(state.x, bounds)
        has_lo, has_hi = self._ends()
        return live & (r < -half + reach) & has_lo, live & (r >= half - reach) & has_hi

    def _encoded(self, particles, index):
        """The rows ``index`` to send, with gid + 1 in transit, so that a row of zeros (an index
        beyond the rows, or nothing received) is no particle."""
        s, o, g = self._take(particles, index)
        return s, o, jnp.where(index < particles[2].shape[0], g + 1, 0)

    def _migrate(self, particles, bounds, params):
        """Owned particles outside the slab to the neighbour's free owned rows; the code bits
        of what did not fit."""
        lay = self.layout
        n = particles[2].shape[0]
        down, up = self._beyond(particles, bounds, 0.0)
        i_down = jnp.nonzero(down, size=lay.moving, fill_value=n)[0]
        i_up = jnp.nonzero(up, size=lay.moving, fill_value=n)[0]
        code = jnp.where((jnp.sum(down) > lay.moving) | (jnp.sum(up) > lay.moving), MOVING, 0)
        self._count = jnp.sum(down | up).astype(jnp.int32)
        from_above = self._send(self._encoded(particles, i_down), -1)
        from_below = self._send(self._encoded(particles, i_up), +1)
        particles = self._emptied(particles, down | up, params)
        incoming = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), from_below, from_above)
        valid = incoming[2] > 0
        order = jnp.nonzero(valid, size=2 * lay.moving, fill_value=2 * lay.moving)[0]
        incoming = self._take(incoming, order)
        incoming = (incoming[0], incoming[1], incoming[2] - 1)
        free = (jnp.arange(n) < lay.owned) & (particles[2] < 0)
        slots = jnp.nonzero(free, size=2 * lay.moving, fill_value=n)[0]
        count = jnp.sum(valid)
        code = code | jnp.where(count > jnp.sum(free), OWNED, 0)
        slots = jnp.where(jnp.arange(2 * lay.moving) < count, slots, n)
        return self._put(particles, slots, incoming), code

    def _choose_halo(self, particles, bounds):
        """The owned rows within the halo width of each bound ``[2, halo]`` and the code bit
        where they do not fit."""
        lay = self.layout
        n = particles[2].shape[0]
        near_lo, near_hi = self._beyond(particles, bounds, lay.width)
        send = jnp.stack([jnp.nonzero(near_lo, size=lay.halo, fill_value=n)[0],
                          jnp.nonzero(near_hi, size=lay.halo, fill_value=n)[0]]).astype(jnp.int32)
        code = jnp.where((jnp.sum(near_lo) > lay.halo) | (jnp.sum(near_hi) > lay.halo), HALO, 0)
        return send, code

    def _exchange(self, particles, send, params):
        """The halo rows refilled from their owners (`_from_owners`), with gid + 1 in transit
        so that a halo row sent by nobody is empty."""
        state, own, gid = particles
        state, own, code = self._from_owners((state, own, gid + 1), send)
        particles = (state, own, code - 1)
        halo = jnp.arange(gid.shape[0]) >= self.layout.owned
        return self._emptied(particles, halo & (particles[2] < 0), params)

    def _local_frame(self, x, bounds):
        """Positions in the device's neighbour box (the slab and its halos)."""
        lay = self.layout
        xb = to_box(self.space, x)
        if lay.devices == 1:
            return xb
        along = x[:, lay.axis] - (bounds[0, 0] - lay.frame)
        if lay.periodic:
            along = jnp.mod(along, lay.length)
        return xb.at[:, lay.axis].set(along)

    def _rebuild(self, particles, bounds, params, code):
        lay = self.layout
        self._count = jnp.zeros((), jnp.int32)
        if lay.devices > 1:
            particles, moved = self._migrate(particles, bounds, params)
            send, halo = self._choose_halo(particles, bounds)
            particles = self._exchange(particles, send, params)
            code = code | moved | halo
        else:
            send = jnp.full((2, 0), particles[2].shape[0], jnp.int32)
        x = particles[0].x
        live = particles[2] >= 0
        idx, err = build_list(lay.grid, jax.lax.stop_gradient(self._local_frame(x, bounds)), lay.run_capacity,
                              lay.capacity, live=live)
        code = (code | jnp.where((err & int(_PEC.CELL_LIST_OVERFLOW)) != 0, RUN, 0)
                | jnp.where((err & int(_PEC.NEIGHBOR_LIST_OVERFLOW)) != 0, LIST, 0))
        return particles, idx, send, x, code, jnp.stack([self._count, jnp.ones((), jnp.int32)])

    def before(self, carry: Carry, params, dt) -> Carry:
        """Rebuild where due (migration, halo lists, neighbour list), then refill the halo."""
        lay = self.layout
        nb = carry.nbrs
        rows, run = split_own(carry.scheme, self.fields)
        particles = (carry.state, rows, nb.gid)
        live = nb.gid >= 0
        d = jax.vmap(self.space.displacement)(carry.state.x, nb.ref)
        moved = jnp.sqrt(jnp.max(jnp.where(live, jnp.sum(d * d, axis=-1), 0.0)))
        speed = jnp.max(jnp.where(live, jnp.sqrt(jnp.sum(carry.state.v ** 2, axis=-1)), 0.0))
        due = nb.due[0] | (moved + lay.margin * dt * speed > lay.threshold)
        due = self.total(due.astype(jnp.int32)) > 0

        def rebuild(args):
            particles, idx, send, ref, code = args
            return self._rebuild(particles, nb.bounds, params, code)

        def refill(args):
            particles, idx, send, ref, code = args
            if lay.devices > 1:
                particles = self._exchange(particles, send, params)
            return particles, idx, send, ref, code, jnp.zeros((2,), jnp.int32)

        particles, idx, send, ref, code, moved = jax.lax.cond(due, rebuild, refill,
                                                         (particles, nb.idx, nb.send, nb.ref, nb.code[0]))
        state, own, gid = particles
        nbrs = SlabList(idx=idx, gid=gid, ref=ref, send=send, bounds=nb.bounds, code=code[None].astype(jnp.int32),
                        due=jnp.zeros((1,), bool), moved=nb.moved + moved[None])
        return dataclasses.replace(carry, state=state, scheme=join_own(own, run, self.fields), nbrs=nbrs)

    def update(self, nbrs: SlabList, x) -> SlabList:
        """The scheme's neighbour update: the list stays (the rebuild is `before`'s); a row
        that moved past half the skin since the rebuild marks the margin as too small."""
        d = jax.vmap(self.space.displacement)(jax.lax.stop_gradient(x), nbrs.ref)
        stale = jnp.any((nbrs.gid >= 0) & (jnp.sum(d * d, axis=-1) > self.layout.threshold ** 2))
        return dataclasses.replace(nbrs, code=nbrs.code | jnp.where(stale, STALE, 0).astype(jnp.int32))
