"""Batched parameter sweeps: many members of one scene through one compiled program.

``sweep(scene, t_end, n_frames=..., nu=[...], stiffness=[...])`` runs the grid (or, with
``zip=True``, the paired values; or an explicit batched `Params`) with one program, compiled
once whatever the number of members, through the same run driver as `simulate`
(`run.driver.drive`), one group of carries per call of the chunk loop:

- the members form groups of ``devices × vectorize`` (`run.members.MemberGroups`); each group is
  one call of the compiled chunk loop, sharded over the devices (``jax.sharding.Mesh``,
  ``NamedSharding`` and ``jax.shard_map``). Under ``jax.distributed`` the mesh spans every
  process's devices: each process runs the same sweep, its devices take their members, and
  every process gets every member back (`run.members.to_host`); the first process writes the
  output and checkpoint files. On a device the ``vectorize`` members of a group advance as one vmapped loop (the
  default on accelerators) or, with ``vectorize=1`` (the default on CPU), as the solo program;
- every member has its own stable time step (viscous and acoustic limits move with ν and the
  stiffness), lowered so that an integer number of its steps fills each frame interval, so
  frames land on the same times for all members;
- a member that fails freezes with its own status while the others go on (a vmapped loop
  runs while any member has steps left, ``lax.psum`` over the members, and holds the ones
  that are done);
- the neighbour lists share one capacity; when a member's list overflows, `run.overflow.recover`
  decides: on the cell build (the default) the groups that overflowed go on from where they
  stopped with lists sized there and the others keep their frame (`resume_groups`); on
  jax-md's build every group reruns the interval with half again the capacity (`regrow`).
- a fluid particle that leaves the domain is retired per member (`Params.max_retired`);
  `SweepResult.retired` counts them per member and frame.
"""

from __future__ import annotations

import builtins
import dataclasses
import itertools
import math
import os
import time

import jax
import numpy as np

from jaxsph.errors import ConfigError
from jaxsph.io import SweepWriter, remove_stale_temporaries
from jaxsph.model import Params
from jaxsph.neighbors import NeighborConfig
from jaxsph.results import Frames, SweepResult, decode_status, solver_summary
from jaxsph.run import sweep_checkpoint
from jaxsph.run.driver import FrameStore, Group, ProgressBar, drive, frame_targets, frame_times, plan_steps, stack_kept
from jaxsph.run.members import MemberGroups, local_mesh, to_host
from jaxsph.run.program import make_simulation
from jaxsph.run.timing import CompileTimer
from jaxsph.run.simulate import MAX_STEPS
from jaxsph.run.sweep_split import check_mesh, split_sweep
from jaxsph.run.validate import check_output, ensure_folder, validate, validate_count, validate_params, validate_time
from jaxsph.status import Status

__all__ = ["member_params", "sweep"]

_zip = builtins.zip  # `sweep` takes a keyword argument named zip


def _param_names():
    return [f.name for f in dataclasses.fields(Params)]


def member_params(base: Params, *, zip: bool = False, params: Params | None = None, **axes) -> Params:
    """Batched `Params` (leaves with a leading member axis) for a grid or a zip of axes.

    Args:
      base: values of the leaves that are not swept.
      zip: pair the axes element by element instead of taking their product.
      params: an explicit batch (every leaf ``[B]`` or ``[B, ...]``), instead of axes.
      **axes: Params leaf name -> 1-D sequence of values.

    Raises:
      ConfigError: unknown leaf names (listing the valid ones), empty or non-1-D axes,
        unequal lengths under ``zip``, both ``params`` and axes, or neither.
    """
    names = _param_names()
    if params is not None:
        if axes:
            raise ConfigError(f"sweep: give either params= or named axes, not both (got axes {sorted(axes)})")
        leaves = [np.asarray(a) for a in jax.tree_util.tree_leaves(params)]
        sizes = {a.shape[0] if a.ndim else None for a in leaves}
        if None in sizes or len(sizes) != 1:
            raise ConfigError(f"sweep: every leaf of params= needs the same leading member axis, got sizes {sizes}")
        return jax.tree_util.tree_map(np.asarray, params)
    if not axes:
        raise ConfigError(f"sweep: name at least one Params leaf to sweep; valid names are {names}")
    for name, values in axes.items():
        if name not in names:
            raise ConfigError(f"sweep: unknown Params leaf {name!r}; valid names are {names}")
        try:
            arr = np.asarray(values, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(f"sweep: axis {name!r} must hold numbers, got {values!r}") from None
        if arr.ndim != 1 or arr.size == 0:
            raise ConfigError(f"sweep: axis {name!r} must be a non-empty 1-D sequence, got shape {arr.shape}")
        if name == "h" and np.ptp(arr) > 0:
            raise ConfigError("sweep: all members must share h (it sets the neighbour list), got several values")
    arrays = {k: np.asarray(v, dtype=float) for k, v in axes.items()}
    if zip:
        lengths = {k: len(v) for k, v in arrays.items()}
        if len(set(lengths.values())) != 1:
            raise ConfigError(f"sweep: zip=True needs axes of equal length, got {lengths}")
        columns = arrays
        count = next(iter(lengths.values()))
    else:
        grid = list(itertools.product(*arrays.values()))
        columns = {k: np.array([g[i] for g in grid]) for i, k in enumerate(arrays)}
        count = len(grid)
    changes = {}
    for name in names:
        if name in columns:
            changes[name] = columns[name]
        else:
            value = np.asarray(getattr(base, name))
            changes[name] = np.broadcast_to(value, (count,) + value.shape).copy()
    return Params(**changes)


def _take(tree, index):
    return jax.tree_util.tree_map(lambda a: a[index], tree)


def sweep(
    scene,
    t_end: float,
    *,
    n_frames: int = 11,
    zip: bool = False,
    params: Params | None = None,
    batch_size: int | None = None,
    neighbors: NeighborConfig | None = None,
    progress: bool = False,
    vectorize: int | None = None,
    max_steps: int = MAX_STEPS,
    output=None,
    checkpoint=None,
    keep_frames: bool = True,
    mesh=None,
    **axes,
) -> SweepResult:
    """Run ``scene`` for every member of a parameter grid, as one vmapped compiled program.

    Args:
      scene: the `Scene`; its `Params` give the values of the leaves not swept.
      t_end: final time (s); frames at k·t_end/(n_frames − 1) for every member.
      n_frames: number of frames.
      zip: pair the axes instead of taking their product.
      params: an explicit batch of `Params` (leaves ``[B]``) instead of named axes.
      batch_size: members per compiled batch (memory bound); default all at once. The batch
        is padded to a multiple of the local device count.
      neighbors: `NeighborConfig`.
      progress: show a tqdm bar over simulated time for each batch.
      vectorize: members advanced together as one vmapped loop on each device. Default: 1 on
        CPU (each member runs the solo program in turn, inside the one compiled sweep; on a
        CPU one member's step already fills the cores) and all of a device's members on
        accelerators. Batches are padded to a multiple of devices × vectorize.
      max_steps: refuse (ConfigError, before the members run) a member that needs more steps.
      output: path of an HDF5 file of the sweep (`jaxsph.io.SweepWriter`: frames with a
        member axis, kinds, retired counts, status, steps and dt per member, the members'
        Params), filled batch by batch as they finish and published atomically at the end;
        `jaxsph.io.load_sweep` reads it back. Checked before the sweep runs.
      checkpoint: a folder for one file per finished batch (`run.sweep_checkpoint`), each
        written atomically; rerun with the same arguments, a killed sweep loads the batches
        it finds and runs the rest, bitwise equal to an uninterrupted sweep.
      keep_frames: hold every frame in memory for ``SweepResult.frames`` (True), or only each
        member's last one (False; ``frames.t`` is then ``[t_end]``): with ``output`` and a
        ``batch_size``, the sweep holds one batch at a time.
      mesh: a `jax.sharding.Mesh` of the axes ``("members", "space")``: each member runs split
        over the devices of one row (its slabs over ``"space"``), the rows at once
        (`run.sweep_split`); not with ``output``, ``checkpoint``, ``keep_frames=False``,
        ``vectorize`` or ``batch_size``, and within one process. None: members over every
        device, one device each.
      **axes: Params leaf name -> values, e.g. ``nu=np.geomspace(1e-4, 1e-2, 8)``.

    Returns:
      A `SweepResult`; nothing raises for a failed member, its `Status` says what happened.

    Raises:
      ConfigError: bad axes or any member's parameters invalid (before tracing), or a member
        of more than ``max_steps`` steps.
    """
    neighbors = neighbors or NeighborConfig()
    batch = member_params(scene.params, zip=zip, params=params, **axes)
    count = int(np.asarray(batch.h).shape[0])
    validate_time(t_end, n_frames)
    validate(scene.replace(params=_take(batch, 0)), neighbors=neighbors)  # the state, once
    for i in range(1, count):
        try:
            validate_params(_take(batch, i), scene.model, scene.model.dim)
        except ConfigError as err:
            raise ConfigError(f"sweep member {i}: {err}") from None
    if np.ptp(np.asarray(batch.h)) > 0:
        raise ConfigError("sweep: all members must share h (it sets the neighbour list)")
    max_steps = validate_count("max_steps", max_steps)
    if batch_size is not None and (isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer))
                                   or batch_size < 1):
        raise ConfigError(f"sweep: batch_size must be an integer >= 1, got {batch_size!r}")
    if vectorize is not None and (isinstance(vectorize, bool) or not isinstance(vectorize, (int, np.integer))
                                  or vectorize < 1):
        raise ConfigError(f"sweep: vectorize must be an integer >= 1, got {vectorize!r}")
    if output is not None:
        output = check_output("output", output)
    if checkpoint is not None:
        if not isinstance(checkpoint, (str, os.PathLike)):
            raise ConfigError(f"checkpoint: must be a folder path, got {checkpoint!r}")
        checkpoint = os.fspath(checkpoint)
        if os.path.isfile(checkpoint):
            raise ConfigError(f"checkpoint: {checkpoint!r} is a file; a sweep's checkpoint is a folder (one file "
                              "per batch)")
        ensure_folder("checkpoint", checkpoint)
    if not isinstance(keep_frames, (bool, np.bool_)):
        raise ConfigError(f"keep_frames: must be True or False, got {keep_frames!r}")
    if mesh is not None:
        check_mesh(mesh, output=output is not None, checkpoint=checkpoint is not None,
                   **{"keep_frames=False": not keep_frames, "vectorize": vectorize is not None,
                      "batch_size": batch_size is not None})
        return split_sweep(scene, batch, count, _take, t_end, n_frames, mesh, neighbors, max_steps, progress)

    start = time.perf_counter()
    mesh = local_mesh()
    n_dev = 1 if mesh is None else mesh.devices.size
    size = count if batch_size is None else min(int(batch_size), count)
    if vectorize is None:
        width = 1 if jax.default_backend() == "cpu" else math.ceil(size / n_dev)
    else:
        width = min(int(vectorize), math.ceil(size / n_dev))
    members = MemberGroups(width, mesh)
    group = members.group
    size = group * math.ceil(size / group)

    with CompileTimer() as timer:
        sim = make_simulation(scene.replace(params=_take(batch, 0)), neighbors, members=members)
        state0, _ = sim.prepare(scene.state, scene.params)
        nbrs0 = sim.allocate(state0.x)
        host_batch = jax.tree_util.tree_map(lambda a: np.asarray(a, dtype=sim.dtype), batch)
        times = frame_times(t_end, n_frames)
        digest = sweep_checkpoint.fingerprint(scene, batch, t_end, n_frames, size) if checkpoint is not None else ""
        writer = None
        # Every process holds every member (`to_host`); the first one writes the files.
        first_process = jax.process_index() == 0
        if output is not None and first_process:
            remove_stale_temporaries(output)
            writer = SweepWriter(output, count, times, state0.n, state0.x.shape[1], sim.dtype, state0.kind, state0.m,
                                 host_batch, scene.model, scene.meta.get("name", ""),
                                 zones=len(scene.domain.zones))
        parts, regrowths = [], 0
        try:
            for b0 in range(0, count, size):
                loaded = sweep_checkpoint.load_batch(checkpoint, digest, b0) if checkpoint is not None else None
                if loaded is None:
                    part, grown = _run_batch(sim, scene, batch, host_batch, state0, nbrs0, members, b0, size, count,
                                             t_end, n_frames, max_steps, progress)
                    if checkpoint is not None and first_process:
                        sweep_checkpoint.save_batch(checkpoint, digest, b0, part, grown)
                else:
                    part, grown = loaded
                regrowths += grown
                if writer is not None:
                    writer.write(b0, part)
                # Without keep_frames only each member's last frame stays in memory.
                parts.append(part if keep_frames else _last_frame(part))
        except BaseException:
            if writer is not None:
                writer.abort()
            raise
    wall = time.perf_counter() - start
    if writer is not None:
        writer.close(wall_time=wall, neighbor_regrowths=regrowths)

    def joined(name):
        return np.concatenate([part[name] for part in parts])

    values = joined("fail_value") if "fail_value" in parts[0] else np.full(len(joined("status")), np.nan)
    statuses = [Status(code=int(c), step=int(s), time=float(t), particle=int(q), value=float(u)) for c, s, t, q, u in
                _zip(joined("status"), joined("fail_step"), joined("fail_time"), joined("fail_particle"), values)]
    zones = "zone_mass" in parts[0]
    frames = Frames(t=times if keep_frames else times[-1:], x=joined("x"), v=joined("v"), rho=joined("rho"),
                    p=joined("p"), kind=joined("kind"), m=joined("m") if zones else None)
    return SweepResult(
        frames=frames, valid=joined("valid"), params=host_batch, status=statuses, steps=joined("steps"),
        dt=joined("dt"), wall_time=wall, compile_time=timer.total, compile_count=timer.count,
        neighbor_regrowths=regrowths, kind=np.asarray(scene.state.kind), dt_min=joined("dt_min"),
        dt_max=joined("dt_max"), retired=joined("retired"), zone_mass=joined("zone_mass") if zones else None,
        solver={name[len("solver_"):]: joined(name) for name in parts[0] if name.startswith("solver_")} or None,
    )


def _last_frame(part: dict) -> dict:
    """``part`` with only its last frame (the per-frame fields keep a frame axis of 1)."""
    framed = ("x", "v", "rho", "p", "kind", "valid", "retired", "m", "zone_mass")
    return {name: (value[:, -1:] if name in framed else value) for name, value in part.items()}


def _run_batch(sim, scene, batch, host_batch, state0, nbrs0, members, b0, size, count, t_end, n_frames, max_steps,
               progress) -> tuple[dict, int]:
    """Run the members ``b0`` .. ``b0 + size`` (the last batch padded by repeating its last
    member); returns their part (host arrays with a leading member axis, `PART_FIELDS`, the
    padding dropped) and the neighbour-list regrowths."""
    n_times = len(frame_times(t_end, n_frames))
    group = members.group
    kept = list(range(b0, min(b0 + size, count)))
    picks = np.asarray(kept + [kept[-1]] * (size - len(kept)))
    groups = []
    for g0 in range(0, size, group):
        group_params = members.shard(_take(host_batch, picks[g0:g0 + group]))
        groups.append(Group(sim.init(state0, group_params, nbrs0), group_params, None, None))
    limits = np.concatenate([np.atleast_1d(a) for a in to_host([g.carry.dt_stable for g in groups])])
    plan = plan_steps(scene.model, np.asarray(batch.dt, float)[picks], limits, t_end, n_frames, max_steps)
    dt, n_sub = plan.dt, plan.n_steps
    for k, g in enumerate(groups):
        part = slice(k * group, (k + 1) * group)
        g.dt, g.n_steps = members.shard((dt[part].astype(sim.dtype), n_sub[part]))

    store = FrameStore(keep=sim.kept)
    if n_frames > 1:
        store.frame(0.0, [g.carry for g in groups], np.ones(size, bool))
    observers = [store]
    if progress:
        observers.append(ProgressBar(float(t_end), f"sweep {b0 // size + 1}/{math.ceil(count / size)}"))
    carries, grown = drive(sim, groups, frame_targets(t_end, n_frames), observers)
    # Frames after every member failed repeat the frozen (last good) states.
    while len(store.states) < n_times:
        store.states.append([c.state for c in carries])
        store.kept.append([sim.kept(c) for c in carries])
        store.retired.append([c.retired for c in carries])
        store.crossed.append([c.crossed for c in carries])
        store.ok.append(np.zeros(size, bool))
    keep = len(kept)
    host = to_host(store.states)

    def stacked(field, rows_kept=size):
        return np.stack([np.concatenate([getattr(s, field) for s in frame])[:rows_kept] for frame in host], axis=1)

    # The pressure of all `size` members (padding included), so that every batch calls one program.
    rho = stacked("rho")
    kept_frames = [stack_kept(frame) for frame in store.kept]  # each [members, ...] or None
    kept_all = None if kept_frames[0] is None else np.stack(
        [k.reshape((-1,) + k.shape[2:]) for k in kept_frames], axis=1)
    p = sim.pressure(rho, kept_all, _take(host_batch, picks))[:keep]
    final = to_host([(c.status, c.fail_step, c.t, c.fail_particle, c.step, c.dt_min, c.dt_max, c.fail_value)
                     for c in carries])
    code, fail_step, t_fail, particle, steps, low, high, value = (np.concatenate(col)[:keep] for col in _zip(*final))
    status = [decode_status(*member) for member in _zip(code, fail_step, t_fail, particle, value)]
    reported_dt, reported_low, reported_high = plan.members(keep).reported(t_fail, steps, low, high)
    part = dict(
        x=stacked("x")[:keep], v=stacked("v")[:keep], rho=rho[:keep], p=p, kind=stacked("kind")[:keep],
        valid=np.stack(store.ok, axis=1)[:keep],
        retired=np.stack([np.concatenate([np.ravel(r) for r in frame])[:keep]
                          for frame in to_host(store.retired)], axis=1).astype(np.int64),
        status=np.asarray([st.code for st in status], np.int64),
        fail_step=np.asarray([st.step for st in status], np.int64),
        fail_time=np.asarray([st.time for st in status], np.float64),
        fail_particle=np.asarray([st.particle for st in status], np.int64),
        fail_value=np.asarray([st.value for st in status], np.float64),
        steps=np.asarray(steps, np.int64), dt=np.asarray(reported_dt, np.float64),
        dt_min=np.asarray(reported_low, np.float64), dt_max=np.asarray(reported_high, np.float64),
    )
    summaries = [solver_summary(sim.scheme, c.scheme) for c in carries]
    if summaries[0] is not None:  # a scheme's solver counts, per member
        for name in summaries[0]:
            part[f"solver_{name}"] = np.concatenate([np.ravel(s[name]) for s in summaries])[:keep]
    if scene.domain.zones:  # open boundaries move masses between slots, and count what crossed
        part["m"] = stacked("m")[:keep]
        part["zone_mass"] = np.stack([np.concatenate(frame)[:keep] for frame in to_host(store.crossed)],
                                     axis=1).astype(np.float64)
    return part, grown
