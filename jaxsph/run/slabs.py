"""One run split over devices: slabs along the domain's longest axis, under `jax.shard_map`.

``simulate(scene, ..., mesh=...)`` cuts the domain into one slab per device of a mesh axis
`AXIS` (``"space"``) along its longest axis. A device holds a fixed number of rows (`Layout`):
``owned`` rows for the particles inside its slab, then two halos of ``halo`` rows, copies of
its neighbours' particles within the halo width of its lower and its upper bound. Every
per-particle array of the carry (the `State`, the scheme's state and the global index of each
row, `SlabList.gid`, −1 for an empty row) has that layout on each device.

Before each step (`Part.before`, run by `integrators.make_step`):

- when a particle has moved more than half the skin less a margin since the last rebuild
  (any device: the decision is the mesh's), the particles that left their slab move to the
  neighbour's free rows (`jax.lax.ppermute` both ways; periodic domains wrap, walled ones
  get nothing at the ends), the rows each neighbour needs are chosen again (the particles
  within the halo width of the bound), and the neighbour list of the device's rows is built
  (`cell_list.build` on a grid of the slab and its halos; empty rows are in no list);
- every step, the halo rows are refilled from their owners (the whole per-particle carry,
  one `ppermute` each way), so that a halo particle's drift and kick are its owner's.

The scheme then steps all of a device's rows; only the owned rows are kept, so the halo must
hold every particle whose values reach an owned row within one step: `halo_levels` passes
over the pairs (density, wall values, a viscosity's per-particle values, surface tension's
normals and curvature, then the forces), each reaching one support radius, plus the skin.
The status check is of the owned rows, with bits, the first failing particle (its global
index), the retired count and the stability limit taken over the mesh (`Part`), so dt is
the mesh's ``pmin``.

Between frame intervals the host gathers the owned rows (`collect`, in the user's particle
order) and deals them out again (`distribute`) with slab bounds that split the particles
evenly, so a collapsing column does not leave one device with the work. A capacity that ran
out within an interval (owned rows, halo rows, the rows moving at a rebuild, the neighbour
list or a cell run; `SlabList.code`) is grown and the interval run again from its start.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxsph._jax_md import partition
from jaxsph.cell_grid import CellGrid
from jaxsph.cell_list import build as build_list
from jaxsph.compiler import jit
from jaxsph.errors import ConfigError
from jaxsph.integrators import Carry, make_step
from jaxsph.kinds import FLUID, PAD
from jaxsph.model import State
from jaxsph.neighbors import to_box
from jaxsph.rhs import RowBlocks
from jaxsph.run.chunk import make_chunk
from jaxsph.run.members import to_host
from jaxsph.terms import model_terms

__all__ = ["AXIS", "Layout", "Part", "SlabList", "collect", "distribute", "halo_levels", "make_layout",
           "mesh_of", "slab_bounds"]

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


def mesh_of(mesh) -> Mesh:
    """``mesh`` (a `jax.sharding.Mesh` with an `AXIS` axis, or a device count) as a one-axis
    mesh, or a ConfigError naming the argument."""
    if isinstance(mesh, Mesh):
        if AXIS not in mesh.axis_names:
            raise ConfigError(f"mesh: must have a {AXIS!r} axis, got axes {mesh.axis_names}")
        if len(mesh.axis_names) != 1:
            raise ConfigError(f"mesh: one run splits over one {AXIS!r} axis, got axes {mesh.axis_names}")
        devices = list(mesh.devices.reshape(-1))
    elif isinstance(mesh, (int, np.integer)) and not isinstance(mesh, bool):
        available = jax.devices()
        if not 1 <= int(mesh) <= len(available):
            raise ConfigError(f"mesh: must be a device count in [1, {len(available)}], got {mesh!r}")
        devices = available[:int(mesh)]
        mesh = Mesh(np.asarray(devices), (AXIS,))
    else:
        raise ConfigError(f"mesh: must be a jax.sharding.Mesh or a device count, got {mesh!r}")
    kinds = {d.device_kind for d in devices}
    if len(kinds) > 1:
        raise ConfigError(f"mesh: its devices must be of one kind, got {sorted(kinds)}")
    return mesh


def slab_bounds(coord, lower: float, upper: float, devices: int, width: float) -> np.ndarray:
    """Bounds ``[devices + 1]`` along the axis that split the coordinates ``coord`` into
    slabs of about equal counts, no slab thinner than ``width`` (two halo widths)."""
    inner = np.quantile(np.clip(coord, lower, upper), np.arange(1, devices) / devices) if devices > 1 else []
    bounds = np.concatenate([[lower], inner, [upper]]).astype(float)
    for i in range(1, devices):  # forward: each slab at least `width` above the previous bound
        bounds[i] = max(bounds[i], bounds[i - 1] + width)
    for i in range(devices - 1, 0, -1):  # backward: room for the slabs above
        bounds[i] = min(bounds[i], bounds[i + 1] - width)
    return bounds


def owners(coord, bounds) -> np.ndarray:
    """The slab of each coordinate (outside the domain: the end slab)."""
    return np.clip(np.searchsorted(bounds, coord, side="right") - 1, 0, len(bounds) - 2)


def make_layout(scene, sim, devices: int, capacities: dict) -> Layout:
    """The `Layout` of ``scene`` on ``devices`` slabs with the row counts in ``capacities``
    (``owned``, ``halo``, ``moving``, ``capacity``, ``run_capacity``); ConfigError where
    the domain is too short for slabs of two halo widths."""
    domain = scene.domain
    axis = int(np.argmax(domain.box))
    h = sim.h
    skin = sim.neighbors.skin * h
    width = halo_levels(scene.model) * h + skin
    length = float(domain.box[axis])
    cutoff = h + skin
    if devices > 1 and length < devices * 2 * width:
        raise ConfigError(
            f"mesh: {devices} slabs of the domain's {length:.4g} m along axis {axis} would be thinner than two halo "
            f"widths ({2 * width:.4g} m: {halo_levels(scene.model)} support radii and the skin, twice); use at most "
            f"{max(1, int(length // (2 * width)))} devices")
    periodic = bool(domain.periodic[axis])
    box = list(sim.space.box)
    if devices > 1:
        # The widest slab the bounds allow and its halos, with a cut-off of room each side.
        frame = width + cutoff
        widest = capacities["slab"]
        box[axis] = widest + 2 * frame
        grid_periodic = tuple(p and a != axis for a, p in enumerate(domain.periodic))
    else:
        frame = 0.0
        grid_periodic = tuple(domain.periodic)
    grid = CellGrid.make(tuple(box), grid_periodic, cutoff)
    return Layout(devices=devices, axis=axis, owned=capacities["owned"], halo=capacities["halo"] if devices > 1 else 0,
                  moving=capacities["moving"] if devices > 1 else 0, capacity=capacities["capacity"],
                  run_capacity=capacities["run_capacity"], width=float(width), threshold=0.5 * skin,
                  margin=capacities["margin"], grid=grid, frame=float(frame), periodic=periodic, length=length,
                  count=int(scene.state.n))


class Part:
    """A device's part of a split run, inside the compiled program (`integrators.make_step`'s
    ``part``): the rows it owns, the mesh's reductions, and `before`, what happens before
    each step."""

    def __init__(self, layout: Layout, sp):
        self.layout, self.sp = layout, sp
        self.size = layout.count

    # -- reductions over the mesh
    def owned(self, nbrs):
        return (jnp.arange(nbrs.gid.shape[0]) < self.layout.owned) & (nbrs.gid >= 0)

    def total(self, a):
        return jax.lax.psum(a, AXIS)

    def bits(self, b):
        every = jax.lax.all_gather(b, AXIS)
        return jax.lax.reduce(every, jnp.zeros((), every.dtype), jax.lax.bitwise_or, (0,))

    def limit(self, limit_of, state, own):
        """The stability limit of the whole mesh's particles: ``limit_of(state, own)`` (the
        scheme's, a function of maxima over the fluid) of the rows that hold each device's
        extremes (largest and smallest density, largest speed, largest norm of each vector
        of the scheme state), gathered from every device."""
        fluid = state.kind == FLUID
        low = jnp.asarray(-jnp.inf, state.rho.dtype)
        keys = [state.rho, -state.rho, jnp.sum(state.v * state.v, axis=-1)]
        keys += [jnp.sum(a * a, axis=-1) for a in jax.tree_util.tree_leaves(own)
                 if a.ndim == 2 and a.shape == state.v.shape]
        extremes = jnp.stack([jnp.argmax(jnp.where(fluid, k, low)) for k in keys])
        pick = functools.partial(jax.tree_util.tree_map, lambda a: jnp.take(a, extremes, axis=0)
                                 if a.ndim and a.shape[0] == fluid.shape[0] else a)
        every = jax.lax.all_gather((pick(state), pick(own)), AXIS, tiled=True)
        return limit_of(*every)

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
        """The halo rows refilled from their owners: the rows below from the lower neighbour's
        upper send list, the rows above from the upper neighbour's lower one."""
        lay = self.layout
        n = particles[2].shape[0]
        below = self._send(self._encoded(particles, send[1]), +1)
        above = self._send(self._encoded(particles, send[0]), -1)
        halo = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), below, above)
        halo = (halo[0], halo[1], halo[2] - 1)
        particles = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[:lay.owned], b.astype(a.dtype)]),
                                           particles, halo)
        return self._emptied(particles, (jnp.arange(n) >= lay.owned) & (particles[2] < 0), params)

    def _local_frame(self, x, bounds):
        """Positions in the device's neighbour box (the slab and its halos)."""
        lay = self.layout
        xb = to_box(self.sp, x)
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
        particles = (carry.state, carry.scheme, nb.gid)
        live = nb.gid >= 0
        d = jax.vmap(self.sp.displacement)(carry.state.x, nb.ref)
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
        return dataclasses.replace(carry, state=state, scheme=own, nbrs=nbrs)

    def update(self, nbrs: SlabList, x) -> SlabList:
        """The scheme's neighbour update: the list stays (the rebuild is `before`'s); a row
        that moved past half the skin since the rebuild marks the margin as too small."""
        d = jax.vmap(self.sp.displacement)(jax.lax.stop_gradient(x), nbrs.ref)
        stale = jnp.any((nbrs.gid >= 0) & (jnp.sum(d * d, axis=-1) > self.layout.threshold ** 2))
        return dataclasses.replace(nbrs, code=nbrs.code | jnp.where(stale, STALE, 0).astype(jnp.int32))


def _specs(carry: Carry):
    """The `PartitionSpec` tree of a split run's carry: per-device arrays split along `AXIS`,
    the clock and the status replicated."""
    split = PartitionSpec(AXIS)
    whole = jax.tree_util.tree_map(lambda _: PartitionSpec(), carry)
    return dataclasses.replace(
        whole, state=jax.tree_util.tree_map(lambda _: split, carry.state),
        scheme=jax.tree_util.tree_map(lambda _: split, carry.scheme),
        nbrs=jax.tree_util.tree_map(lambda _: split, carry.nbrs))


@functools.lru_cache(maxsize=16)
def chunk_program(model, sp, layout: Layout, mesh: Mesh, adaptive: bool, structure):
    """The compiled chunk loop (`run.chunk.make_chunk`) of a split run: ``chunk(carry,
    params, dt, n_steps, t_frame)`` on carries laid out by `distribute`. ``structure`` is
    the carry's tree structure (a key; the specs follow it)."""
    part = Part(layout, sp)
    # The halo rows need their density and wall values, not their accelerations.
    rows = RowBlocks(None, None, (0, layout.owned)) if layout.devices > 1 else None
    step = make_step(model, sp, neighbor_update=part.update, rows=rows, part=part)
    chunk = make_chunk(step, adaptive_dt=adaptive)
    # A template carry of the structure, for the specs.
    template = jax.tree_util.tree_unflatten(structure, [0] * structure.num_leaves)
    specs = _specs(template)
    whole = PartitionSpec()
    program = jax.shard_map(chunk, mesh=mesh, in_specs=(specs, whole, whole, whole, whole), out_specs=specs,
                            check_vma=False)
    return jit(program)


def distribute(layout: Layout, mesh: Mesh, bounds, state: State, scheme, carry: Carry, params) -> Carry:
    """The carry of a split run from a run's host arrays in the user's order (``state``,
    the scheme state ``scheme``, the scalars of ``carry``): each slab's particles in its
    owned rows in the user's order, empty rows after them and in the halos, a rebuild due.
    Raises ValueError where a slab holds more than the owned rows (`layout.owned`)."""
    lay = layout
    n_rows = lay.rows
    x = np.asarray(state.x)
    who = owners(x[:, lay.axis], bounds)
    counts = np.bincount(who, minlength=lay.devices)
    if counts.max() > lay.owned:
        raise ValueError(f"a slab holds {counts.max()} particles, more than {lay.owned} owned rows")
    index = np.full((lay.devices, n_rows), -1, np.int64)
    for d in range(lay.devices):
        mine = np.flatnonzero(who == d)
        index[d, :mine.size] = mine
    flat = index.reshape(-1)
    empty = flat < 0
    safe = np.where(empty, 0, flat)
    rho0 = float(np.asarray(params.rho0))

    def laid(a, fill=0):
        a = np.asarray(a)
        out = a[safe]
        out[empty] = fill
        return out

    local = State(x=laid(state.x), v=laid(state.v), rho=laid(state.rho, rho0), m=laid(state.m),
                  kind=laid(state.kind, PAD).astype(np.int32))
    own = jax.tree_util.tree_map(lambda a: laid(a), scheme)
    k = lay.capacity
    nbrs = SlabList(
        idx=np.full((lay.devices * n_rows, k), n_rows, np.int32), gid=flat.astype(np.int32),
        ref=local.x.copy(), send=np.full((lay.devices * 2, lay.halo), n_rows, np.int32),
        bounds=np.stack([bounds[:-1], bounds[1:]], axis=1).astype(x.dtype),
        code=np.zeros(lay.devices, np.int32), due=np.ones(lay.devices, bool),
        moved=np.zeros((lay.devices, 2), np.int32))
    sharding = NamedSharding(mesh, PartitionSpec(AXIS))
    whole = NamedSharding(mesh, PartitionSpec())
    put = functools.partial(jax.tree_util.tree_map, lambda a: _placed(a, sharding))
    scalars = dataclasses.replace(carry, state=None, scheme=None, nbrs=None)
    scalars = jax.tree_util.tree_map(lambda a: _placed(np.asarray(a), whole), scalars)
    return dataclasses.replace(scalars, state=put(local), scheme=put(own), nbrs=put(nbrs))


def _placed(a, sharding):
    """Host array ``a`` (the same in every process) as a global array of ``sharding``: each
    process places its own devices' parts (`jax.make_array_from_callback`), so the same code
    runs under `jax.distributed`."""
    a = np.asarray(a)
    return jax.make_array_from_callback(a.shape, sharding, lambda index: a[index])


def collect(layout: Layout, carry: Carry):
    """``(state, scheme, carry)``: a split run's owned particles as host arrays in the
    user's order, its scheme state likewise, and ``carry`` with those (no neighbour list)."""
    lay = layout
    host = to_host((carry.state, carry.scheme, carry.nbrs.gid))
    state, own, gid = host
    rows = np.arange(gid.shape[0]) % lay.rows
    keep = np.flatnonzero((rows < lay.owned) & (gid >= 0))
    order = keep[np.argsort(gid[keep], kind="stable")]
    if order.size != lay.count or not np.array_equal(gid[order], np.arange(lay.count)):
        raise RuntimeError("a split run lost or duplicated particles: its layout is inconsistent")
    pick = functools.partial(jax.tree_util.tree_map, lambda a: np.asarray(a)[order])
    state, own = pick(state), pick(own)
    scalars = to_host(dataclasses.replace(carry, state=None, scheme=None, nbrs=None))
    return state, own, dataclasses.replace(scalars, state=state, scheme=own, nbrs=None)


def _grown(need: dict, code: int) -> dict:
    """Capacities after an interval whose code bits say what ran out: that part doubled."""
    need = dict(need)
    for bit, key in ((LIST, "capacity"), (RUN, "run_capacity"), (OWNED, "owned"), (HALO, "halo"), (MOVING, "moving")):
        if code & bit:
            need[key] = int(math.ceil(need[key] * 2))
    if code & STALE:
        need["margin"] = need["margin"] * 2 + 1.0
    return need


class SplitRun:
    """The host side of ``simulate(scene, ..., mesh=...)``: the layout and its programs, the
    first carry, and the frame loop (`drive`), which deals the particles out over the mesh
    before each interval and gathers them back after it.

    The carries it hands out are host carries (`collect`): the state in the user's order and
    no neighbour list, as the observers and the result expect.
    """

    def __init__(self, scene, sim, mesh):
        self.scene, self.sim = scene, sim
        self.mesh = mesh_of(mesh)
        self.devices = self.mesh.devices.size
        domain = scene.domain
        self.axis = int(np.argmax(domain.box))
        self.lower, self.upper = float(domain.lower[self.axis]), float(domain.upper[self.axis])
        nbrs = sim.allocate(np.asarray(scene.state.x))
        self.need = dict(capacity=int(nbrs.idx.shape[1]), run_capacity=int(nbrs.cell_list_capacity),
                         owned=1, halo=1, moving=1, slab=0.0, margin=2.0)
        probe = make_layout(scene, sim, self.devices, dict(self.need, slab=1.0))  # the widths; refuses thin slabs
        self.width = probe.width
        self.layout = None
        self._size(np.asarray(scene.state.x))
        self.migrations = 0  # particles moved between devices at rebuilds (all intervals)
        self.rebuilds = 0  # rebuilds of the lists (all intervals)

    def _bounds(self, x):
        return slab_bounds(x[:, self.axis], self.lower, self.upper, self.devices, 2 * self.width)

    def _size(self, x):
        """Grow the capacities to hold the slabs of positions ``x`` with head-room, and the
        layout with them (a new layout compiles its program once)."""
        bounds = self._bounds(x)
        coord = x[:, self.axis]
        counts = np.bincount(owners(coord, bounds), minlength=self.devices)
        near = 0
        if self.devices > 1:
            inner = bounds[1:-1] if not self.scene.domain.periodic[self.axis] else bounds[:-1]
            for b in inner:
                gap = coord - b
                if self.scene.domain.periodic[self.axis]:
                    length = self.upper - self.lower
                    gap = gap - length * np.round(gap / length)
                near = max(near, int(np.sum((gap >= 0) & (gap < self.width))),
                           int(np.sum((gap < 0) & (gap >= -self.width))))
        need = self.need
        # The bounds are dealt out again before each interval, so the counts drift only by the
        # particles that cross a bound within one.
        want = dict(owned=int(1.03 * counts.max()) + 32, halo=int(1.25 * near) + 32,
                    moving=max(16, int(0.1 * near) + 16), slab=float(np.max(np.diff(bounds))))
        grow = {k: v for k, v in want.items() if v > need[k]}
        if grow or self.layout is None:
            for k, v in grow.items():
                # What grew once grows on: room for a quarter more (slabs: for the widest).
                room = 1.25 if self.layout is not None or k == "slab" else 1.0
                need[k] = min(room * v, self.upper - self.lower) if k == "slab" else int(room * v)
            self.layout = make_layout(self.scene, self.sim, self.devices, need)
        return bounds

    def program(self, carry):
        structure = jax.tree_util.tree_structure(carry)
        return chunk_program(self.sim.model, self.sim.space, self.layout, self.mesh,
                             self.sim.model.time_step == "adaptive", structure)

    def _run(self, host, params, dt, n_steps, t_frame):
        """One interval from the host carry ``host``; regrows and runs again from ``host``
        while a capacity ran out. Returns the device carry, its layout and the regrowths."""
        from jaxsph.status import FAILURE_MASK, StatusFlag

        regrowths = 0
        while True:
            bounds = self._size(np.asarray(host.state.x))
            carry = distribute(self.layout, self.mesh, bounds, host.state, host.scheme, host, params)
            out = self.program(carry)(carry, params, dt, n_steps, t_frame)
            status, code = (int(np.bitwise_or.reduce(np.atleast_1d(a))) for a in to_host((out.status, out.nbrs.code)))
            if not (status & StatusFlag.NEIGHBOR_OVERFLOW) or (status & FAILURE_MASK):
                return out, regrowths
            if code == 0:  # an overflow without a code is not this layout's to fix
                return out, regrowths
            self.need = _grown(dict(self.need, **{k: getattr(self.layout, k) for k in
                                                  ("owned", "halo", "moving", "capacity", "run_capacity",
                                                   "margin")}), code)
            self.layout = make_layout(self.scene, self.sim, self.devices, self.need)
            regrowths += 1
            if regrowths > MAX_REGROWTHS:
                words = ", ".join(w for bit, w in CODE_WORDS.items() if code & bit)
                raise RuntimeError(f"a split run's {words} ran out {regrowths} times in one interval")

    def init(self, state, params) -> Carry:
        """The first carry (a dt = 0 step from a blank carry), on the host."""
        from jaxsph.integrators import blank_carry

        blank = blank_carry(self.sim.model, state, None, len(self.scene.domain.zones))
        blank = jax.tree_util.tree_map(np.asarray, blank)
        zero = np.zeros((), self.sim.dtype)
        out, _ = self._run(blank, params, zero, np.ones((), np.int32), zero)
        _, _, host = collect(self.layout, out)
        return dataclasses.replace(host, step=np.zeros((), host.step.dtype))

    def drive(self, carry, params, dt, n_steps, targets, observers=()):
        """The frame loop of `run.driver.drive` for a split run: ``(carry, regrowths)``."""
        from jaxsph.run.driver import interrupts_at_frame_boundaries
        from jaxsph.status import FAILURE_MASK

        regrowths = 0
        with interrupts_at_frame_boundaries() as interrupted:
            for t_frame in targets:
                out, grown = self._run(carry, params, dt, n_steps, np.asarray(t_frame, self.sim.dtype))
                regrowths += grown
                moved = to_host(out.nbrs.moved)
                self.migrations += int(moved[:, 0].sum())
                self.rebuilds += int(moved[0, 1])
                _, _, carry = collect(self.layout, out)
                ok = (int(carry.status) & FAILURE_MASK) == 0
                if not ok:
                    break
                for observer in observers:
                    observer.frame(float(t_frame), [carry], np.ones(1, bool))
                if interrupted.is_set():
                    raise KeyboardInterrupt
            for observer in observers:
                observer.close()
        return carry, regrowths
