"""One run split over devices: slabs along the domain's longest axis, under `jax.shard_map`
(the host side here; the device side, `Part` and the compiled loop, in `run.slab_part`).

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
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxsph.cell_grid import CellGrid
from jaxsph.errors import ConfigError
from jaxsph.integrators import Carry
from jaxsph.kinds import PAD
from jaxsph.model import State
from jaxsph.run.members import to_host
from jaxsph.run.slab_part import (AXIS, CODE_WORDS, HALO, LIST, MAX_REGROWTHS, MOVING, OWNED, RUN, STALE, Layout,
                                  Part, SlabList, halo_levels, join_own, split_own)
from jaxsph.run.slab_program import chunk_program
from jaxsph.schemes import resolve

__all__ = ["AXIS", "Layout", "Part", "SlabList", "SplitRun", "collect", "distribute", "halo_levels", "laid_out",
           "make_layout", "mesh_of", "owners", "row_index", "slab_bounds", "slab_list"]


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


def row_index(layout: Layout, bounds, x) -> np.ndarray:
    """The particle in each device row ``[devices · rows]`` (−1: empty) for the host
    positions ``x``: each slab's particles in its owned rows in the user's order, empty rows
    after them and in the halos. Raises ValueError where a slab holds more than the owned
    rows (`layout.owned`)."""
    lay = layout
    who = owners(np.asarray(x)[:, lay.axis], bounds)
    counts = np.bincount(who, minlength=lay.devices)
    if counts.max() > lay.owned:
        raise ValueError(f"a slab holds {counts.max()} particles, more than {lay.owned} owned rows")
    index = np.full((lay.devices, lay.rows), -1, np.int64)
    for d in range(lay.devices):
        mine = np.flatnonzero(who == d)
        index[d, :mine.size] = mine
    return index.reshape(-1)


def slab_list(layout: Layout, index, bounds, ref, dtype) -> SlabList:
    """The `SlabList` (host arrays, every device's) of the rows ``index`` (`row_index`) with
    the reference positions ``ref``: no list yet and a rebuild due."""
    lay = layout
    return SlabList(
        idx=np.full((lay.devices * lay.rows, lay.capacity), lay.rows, np.int32), gid=index.astype(np.int32),
        ref=ref, send=np.full((lay.devices * 2, lay.halo), lay.rows, np.int32),
        bounds=np.stack([bounds[:-1], bounds[1:]], axis=1).astype(dtype),
        code=np.zeros(lay.devices, np.int32), due=np.ones(lay.devices, bool),
        moved=np.zeros((lay.devices, 2), np.int32))


def laid_out(index, tree, fills: dict, xp=np):
    """Every per-particle array of ``tree`` (a `State` or a scheme state) in the device rows
    ``index`` (`row_index`): an empty row holds ``fills`` of its field (by name; 0 where
    not named). ``xp``: `numpy` for host arrays, `jax.numpy` for traced ones."""
    empty = index < 0
    safe = np.where(empty, 0, index)

    def laid(path, a):
        out = xp.take(xp.asarray(a), safe, axis=0)
        fill = fills.get(jax.tree_util.keystr(path[-1:]).lstrip("."), 0)
        mask = empty.reshape((-1,) + (1,) * (out.ndim - 1))
        return xp.where(mask, xp.asarray(fill, out.dtype), out)

    return jax.tree_util.tree_map_with_path(laid, tree)


def distribute(layout: Layout, mesh: Mesh, bounds, state: State, scheme, carry: Carry, params,
               fields=None) -> Carry:
    """The carry of a split run from a run's host arrays in the user's order (``state``,
    the scheme state ``scheme`` with its per-particle ``fields``, `Scheme.particle_fields`,
    the scalars of ``carry``), laid out by `row_index`, a rebuild due. Raises ValueError
    where a slab holds more than the owned rows."""
    x = np.asarray(state.x)
    index = row_index(layout, bounds, x)
    fills = dict(rho=float(np.asarray(params.rho0)), kind=PAD)
    local = laid_out(index, jax.tree_util.tree_map(np.asarray, state), fills)
    local = local.replace(kind=local.kind.astype(np.int32))
    rows, run = split_own(jax.tree_util.tree_map(np.asarray, scheme), fields)
    rows = laid_out(index, rows, {})
    nbrs = slab_list(layout, index, bounds, local.x.copy(), x.dtype)
    sharding = NamedSharding(mesh, PartitionSpec(AXIS))
    whole = NamedSharding(mesh, PartitionSpec())
    put = functools.partial(jax.tree_util.tree_map, lambda a: _placed(a, sharding))
    copy = functools.partial(jax.tree_util.tree_map, lambda a: _placed(np.asarray(a), whole))
    scalars = copy(dataclasses.replace(carry, state=None, scheme=None, nbrs=None))
    return dataclasses.replace(scalars, state=put(local), scheme=join_own(put(rows), copy(run), fields),
                               nbrs=put(nbrs))


def _placed(a, sharding):
    """Host array ``a`` (the same in every process) as a global array of ``sharding``: each
    process places its own devices' parts (`jax.make_array_from_callback`), so the same code
    runs under `jax.distributed`."""
    a = np.asarray(a)
    return jax.make_array_from_callback(a.shape, sharding, lambda index: a[index])


def collect(layout: Layout, carry: Carry, fields=None):
    """``(state, scheme, carry)``: a split run's owned particles as host arrays in the
    user's order, its scheme state likewise (the per-particle ``fields``; the others are
    the mesh's), and ``carry`` with those (no neighbour list)."""
    lay = layout
    rows, run = split_own(carry.scheme, fields)
    state, own, gid, run = to_host((carry.state, rows, carry.nbrs.gid, run))
    rows = np.arange(gid.shape[0]) % lay.rows
    keep = np.flatnonzero((rows < lay.owned) & (gid >= 0))
    order = keep[np.argsort(gid[keep], kind="stable")]
    if order.size != lay.count or not np.array_equal(gid[order], np.arange(lay.count)):
        raise RuntimeError("a split run lost or duplicated particles: its layout is inconsistent")
    pick = functools.partial(jax.tree_util.tree_map, lambda a: np.asarray(a)[order])
    state, own = pick(state), join_own(pick(own), run, fields)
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
        self.fields = resolve(sim.model).particle_fields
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

    def capacities(self) -> dict:
        """The capacities the layout is made of, and the device count (what a checkpoint
        records, so that a resumed run has the uninterrupted run's layout)."""
        return dict(self.need, devices=self.devices)

    def restore(self, capacities: dict, path) -> None:
        """The layout of ``capacities`` (`capacities`, read from the checkpoint ``path``), or a
        ConfigError where they are another device count's."""
        if capacities is None or capacities.get("devices") != self.devices:
            written = "one device" if capacities is None else f"{capacities.get('devices')} devices"
            raise ConfigError(f"checkpoint: {path!r} was written by a run on {written}, not {self.devices}; resume it "
                              "on the same devices or delete it")
        self.need = {k: capacities[k] for k in self.need}
        self.layout = make_layout(self.scene, self.sim, self.devices, self.need)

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
            carry = distribute(self.layout, self.mesh, bounds, host.state, host.scheme, host, params, self.fields)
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
        _, _, host = collect(self.layout, out, self.fields)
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
                _, _, carry = collect(self.layout, out, self.fields)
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
