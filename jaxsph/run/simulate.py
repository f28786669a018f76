"""The front door `simulate` (the differentiable `rollout` is in `jaxsph.run.rollout`).

`simulate` validates on the host, makes the scene's `Simulation` (space, neighbour list with
a skin, compiled chunk loop), starts from its first carry and hands one group to the run
driver (`run.driver.drive`), with the frame store, the HDF5 writer, the checkpoint, the
progress bar and the user's own (``observers=``) as observers. dt and the step count are traced, so new `Params` never
recompile. Frames land at exact times t_k = k·t_end/(F − 1): dt is the largest value below
the stability limit that divides the frame interval.
"""

from __future__ import annotations

import os
import time

import jax
import numpy as np

from jaxsph.errors import ConfigError, SimulationError
from jaxsph.io import remove_stale_temporaries
from jaxsph.neighbors import NeighborConfig
from jaxsph.results import Frames, Result, decode_status, dt_words, solver_attrs, solver_summary
from jaxsph.run import checkpoint as checkpoint_lib
from jaxsph.run import slabs
from jaxsph.run.driver import FrameStore, Group, ProgressBar, drive, frame_targets, plan_steps, stack_kept
from jaxsph.run.program import make_simulation
from jaxsph.run.timing import CompileTimer
from jaxsph.run.validate import check_output, check_split, validate, validate_count, validate_time

# The step count above which `simulate` and `sweep` refuse a run unless asked for more.
MAX_STEPS = 1_000_000

__all__ = ["MAX_STEPS", "simulate"]


class _User:
    """Observer that hands each frame's time and `State` to a user's observer: a callable
    ``f(t, state)`` or an object with ``frame(t, state)`` (and, optionally, ``close()``)."""

    def __init__(self, observer):
        self.observer = observer
        frame = getattr(observer, "frame", None)
        self._frame = frame if callable(frame) else observer

    def show(self, t, state):
        self._frame(float(t), state)

    def frame(self, t, carries, ok):
        self.show(t, carries[0].state)

    def close(self):
        close = getattr(self.observer, "close", None)
        if callable(close):
            close()


def _user_observers(observers) -> list:
    """``observers`` as `_User` adapters, or a ConfigError naming the one that is neither
    callable nor has a ``frame`` method."""
    if observers is None:
        return []
    if callable(observers) or callable(getattr(observers, "frame", None)) or isinstance(observers, (str, bytes)):
        raise ConfigError(f"observers: must be a list of observers, got {observers!r}")
    users = []
    for i, observer in enumerate(observers):
        if not (callable(getattr(observer, "frame", None)) or callable(observer)):
            raise ConfigError(f"observers[{i}]: must be a callable f(t, state) or have a frame(t, state) method, "
                              f"got {observer!r}")
        users.append(_User(observer))
    return users


class _Writer:
    """Observer that appends each frame to a `jaxsph.io.TrajectoryWriter`."""

    def __init__(self, writer, sim, params):
        self.writer, self.sim, self.params = writer, sim, params

    def append(self, t, state, kept, retired, crossed):
        self.writer.append(t, state.x, state.v, state.rho, self.sim.pressure(state.rho, kept, self.params),
                           kind=state.kind, retired=retired, zone_mass=crossed,
                           m=state.m if self.sim.space.domain.zones else None)

    def frame(self, t, carries, ok):
        self.append(t, carries[0].state, self.sim.kept(carries[0]), carries[0].retired, carries[0].crossed)

    def close(self):
        pass


def simulate(
    scene,
    t_end: float,
    n_frames: int = 11,
    *,
    throw: bool = True,
    neighbors: NeighborConfig | None = None,
    progress: bool = False,
    output=None,
    checkpoint=None,
    keep_frames: bool = True,
    max_steps: int = MAX_STEPS,
    observers=None,
    mesh=None,
) -> Result:
    """Run ``scene`` to ``t_end`` and save ``n_frames`` frames at exact, equally spaced times.

    The time step is ``Params.dt`` when positive, lowered to divide the frame interval
    exactly. Otherwise ``Model.time_step`` chooses it: ``"adaptive"`` (the default) takes at
    every step the largest dt the acoustic, viscous, body-force and capillary limits of the
    current state allow (`jaxsph.timestep`, h the support radius), shortening the steps of an
    interval so that each frame lands on its time; ``"initial"`` fixes that dt from the
    initial state, lowered to divide the frame interval.

    Args:
      scene: the `Scene` to run.
      t_end: final time (s), > 0.
      n_frames: number of frames; frame k is at k·t_end/(n_frames − 1) (one frame: t_end only).
      throw: raise `SimulationError` on failure (else return the result with its status).
      neighbors: `NeighborConfig` (skin and capacity head-room).
      progress: show a tqdm progress bar over simulated time (steps, steps per second, ETA).
      output: path of an HDF5 trajectory (`jaxsph.io.TrajectoryWriter`): frames are appended
        as they are computed and the file is published atomically at the end (also after a
        failure, with the failure's step, time, reason, particle and stable dt). The path is
        checked before the run; temporary files a killed run left beside it are removed.
      checkpoint: path of an HDF5 checkpoint, rewritten atomically after every frame interval
        with the loop state, the neighbour list (a split run: its layout's capacities) and
        the frames so far. If the file exists when the run starts (same scene, t_end and
        n_frames, and the same device count), the run resumes from it and ends bitwise
        equal to an uninterrupted run.
      keep_frames: hold every frame in memory for ``Result.frames`` (True), or only the last
        one (False: for long runs streamed to ``output``; with a ``checkpoint`` the frames are
        held all the same, since a resume writes them again).
      max_steps: refuse (ConfigError, before the run) a run that needs more steps than this.
      observers: a list of the user's observers of the run, each a callable ``f(t, state)``
        or an object with ``frame(t, state)`` and, optionally, ``close()`` (called once the
        run ends): each sees every frame in order, t = 0 (with more than one frame) and a
        checkpoint's frames included, with the frame's `State` (device arrays), as the
        frames and the output file do; e.g. to save a function of the state per frame or
        to write another file format (diffrax's ``SaveAt`` and ``progress_meter``, as objects).
      mesh: split the run over devices: a `jax.sharding.Mesh` with one ``"space"`` axis, or
        a device count (the first devices of `jax.devices()`, every process's under
        `jax.distributed`, where the first process writes ``output`` and ``checkpoint``,
        which every process reads to resume). The domain is cut into one
        slab per device along its longest axis (`jaxsph.run.slabs`); the frames, the status
        and the result are those of one device, in the user's particle order. None (the
        default): one device.

    Returns:
      A `Result`; on failure its frames end at the last good frame.

    Raises:
      ConfigError: bad input (before tracing), or a run of more than ``max_steps`` steps.
      SimulationError: the run failed and ``throw`` is True.
    """
    neighbors = neighbors or NeighborConfig()
    validate(scene, neighbors=neighbors)
    validate_time(t_end, n_frames)
    max_steps = validate_count("max_steps", max_steps)
    users = _user_observers(observers)
    if output is not None:
        output = check_output("output", output)
    if checkpoint is not None:
        checkpoint = check_output("checkpoint", checkpoint)
        if output is not None and os.path.abspath(output) == os.path.abspath(checkpoint):
            raise ConfigError(f"checkpoint: must differ from output, got {checkpoint!r} for both")
    if mesh is not None:
        check_split(scene)
    start = time.perf_counter()
    model = scene.model
    writer = None
    with CompileTimer() as timer:
        sim = make_simulation(scene, neighbors)
        state, params = sim.prepare(scene.state, scene.params)
        split = None if mesh is None else slabs.SplitRun(scene, sim, mesh)
        carry = sim.init(state, params) if split is None else split.init(state, params)
        plan = plan_steps(model, float(params.dt), float(carry.dt_stable), t_end, n_frames, max_steps)
        dt, n_sub = float(plan.dt[0]), int(plan.n_steps[0])

        keep = keep_frames or checkpoint is not None
        store = FrameStore(keep_all=keep, keep=sim.kept)
        if n_frames > 1:
            store.frame(0.0, [carry], np.ones(1, bool))
        targets = list(frame_targets(t_end, n_frames))
        digest = checkpoint_lib.fingerprint(scene, t_end, n_frames) if checkpoint is not None else ""
        for path in (output, checkpoint):
            if path is not None:
                remove_stale_temporaries(path)
        if checkpoint is not None and os.path.exists(checkpoint):
            recorded = checkpoint_lib.split_layout(checkpoint)
            if split is not None:
                split.restore(recorded, checkpoint)
            elif recorded is not None:
                raise ConfigError(f"checkpoint: {checkpoint!r} was written by a run on {recorded['devices']} devices; "
                                  f"resume it with mesh={recorded['devices']} or delete it")
            carry, store = checkpoint_lib.load(checkpoint, digest, carry, sim.kept)
            targets = targets[len(store.t) - (1 if n_frames > 1 else 0):]
        loop_observers = [store]
        try:
            # A run split over the devices of several processes is written once, by the first.
            if output is not None and (split is None or jax.process_index() == 0):
                from jaxsph.io import TrajectoryWriter

                writer = _Writer(TrajectoryWriter(output, state.kind, state.m, params, model,
                                                  scene.meta.get("name", "")), sim, params)
                for t, states, kept, retired, crossed in zip(store.t, store.states, store.kept, store.retired,
                                                             store.crossed):
                    writer.append(t, states[0], kept[0], retired[0], crossed[0])
                loop_observers.append(writer)
            if checkpoint is not None and (split is None or jax.process_index() == 0):
                loop_observers.append(checkpoint_lib.Checkpoint(checkpoint, digest, store,
                                                                None if split is None else split.capacities))
            for user in users:
                for t, states in zip(store.t, store.states):
                    user.show(t, states[0])
            loop_observers.extend(users)
            if progress:
                loop_observers.append(ProgressBar(float(t_end), scene.meta.get("name", "simulate"),
                                             initial=store.t[-1] if store.t else 0.0, steps_before=int(carry.step)))
            group = Group(carry, params, *jax.device_put((np.asarray(dt, sim.dtype), np.int32(n_sub))))
            if split is None:
                (carry,), n_regrow = drive(sim, [group], targets, loop_observers)
            else:
                carry, n_regrow = split.drive(carry, params, group.dt, group.n_steps, targets, loop_observers)
        except BaseException:
            if writer is not None:
                writer.writer.abort()
            raise
    wall = time.perf_counter() - start

    status = decode_status(carry.status, carry.fail_step, carry.t, carry.fail_particle, carry.fail_value)
    steps = int(carry.step)
    dt, dt_min, dt_max = (float(a[0]) for a in plan.reported(float(carry.t), steps, float(carry.dt_min),
                                                              float(carry.dt_max)))
    host = jax.device_get([s[0] for s in store.states])
    empty = np.zeros((0,) + state.x.shape), np.zeros((0, state.n))
    rho = np.stack([s.rho for s in host]) if host else empty[1]
    frames = Frames(
        t=np.asarray(store.t),
        x=np.stack([s.x for s in host]) if host else empty[0],
        v=np.stack([s.v for s in host]) if host else empty[0],
        rho=rho,
        p=sim.pressure(rho, stack_kept([k[0] for k in store.kept]), params) if host else empty[1],
        kind=np.stack([s.kind for s in host]) if host else np.zeros((0, state.n), np.int32),
        m=(np.stack([s.m for s in host]) if host else empty[1]) if sim.space.domain.zones else None,
    )
    retired = np.asarray([int(r[0]) for r in jax.device_get(store.retired)], np.int64)
    zones = len(sim.space.domain.zones)
    zone_mass = np.asarray([np.asarray(c[0], float) for c in jax.device_get(store.crossed)]).reshape(len(store.crossed), zones)
    result = Result(
        frames=frames, kind=np.asarray(state.kind), status=status, steps=steps, dt=dt, dt_min=dt_min, dt_max=dt_max,
        wall_time=wall, compile_time=timer.total, compile_count=timer.count, neighbor_regrowths=n_regrow,
        state=carry.state, params=params, scene=scene, retired=retired, zone_mass=zone_mass,
        solver=solver_summary(sim.scheme, carry.scheme),
    )
    failure = None
    if not status.ok:
        stable = float(carry.dt_stable)
        particle = status.particle
        where = f"particle {particle} at x = {np.asarray(carry.state.x[particle])}" if particle >= 0 else "the whole system"
        failure = SimulationError(
            f"simulation failed at step {status.step} (t = {status.time:.6g} s): {status.message}; "
            f"first failing: {where}; dt used {dt_words(dt, dt_min, dt_max)}, the stability limits allow "
            f"{stable:.4g} s at the last good state",
            status=status, step=status.step, time=status.time, particle=particle,
            stable_dt=stable, result=result,
        )
    if writer is not None:
        extra = {} if failure is None else dict(
            message=str(failure), fail_step=status.step, fail_time=status.time, fail_particle=status.particle,
            stable_dt=failure.stable_dt)
        extra.update(solver_attrs(result.solver))
        writer.writer.close(status=status.code, steps=result.steps, dt=dt, wall_time=wall, **extra)
    if failure is not None and throw:
        raise failure
    return result
