"""A sweep whose members each run split over devices: ``sweep(scene, ..., mesh=mesh)`` with a
`jax.sharding.Mesh` of the axes ``("members", "space")``.

Each row of the mesh (one index along ``"members"``) is a one-axis mesh over ``"space"``. The
members are dealt to the rows in turn (member i to row i mod rows); each row runs its members
one after another as split runs (`simulate(..., mesh=row)`, `jaxsph.run.slabs`), and the rows
run at once, one host thread each: their programs run on disjoint devices, and JAX dispatches
from several threads. A member is the split run of its `Params`, which is the run of one device
to rounding (docs/architecture.md, One run on several devices).

What the vectorised sweep adds beyond this is not here: frames streamed to a file and a
checkpoint (``output=``, ``checkpoint=``, ``keep_frames=False``), members batched by
``vectorize`` or ``batch_size``, and a mesh over several processes are refused.
"""

from __future__ import annotations

import concurrent.futures
import time

import jax
import numpy as np
from jax.sharding import Mesh

from jaxsph.errors import ConfigError
from jaxsph.results import Frames, SweepResult
from jaxsph.run.driver import frame_times
from jaxsph.run.simulate import simulate
from jaxsph.run.timing import CompileTimer

__all__ = ["AXES", "check_mesh", "split_sweep"]

AXES = ("members", "space")
"""The axes of a sweep's mesh: members over the first, each member's slabs over the second."""


def check_mesh(mesh, **refused) -> Mesh:
    """``mesh`` if it is a `Mesh` of the axes `AXES` whose devices are this process's, else a
    `ConfigError`; so is any of ``refused`` (argument name -> whether it was given), which a
    split sweep does not do."""
    if not isinstance(mesh, Mesh):
        raise ConfigError(f"sweep: mesh must be a jax.sharding.Mesh with the axes {AXES}, got {mesh!r}")
    if tuple(mesh.axis_names) != AXES:
        raise ConfigError(f"sweep: mesh must have the axes {AXES} (members, then each member's slabs), got "
                          f"{tuple(mesh.axis_names)}")
    if not all(d.process_index == jax.process_index() for d in mesh.devices.flat):
        raise ConfigError("sweep: a members × space mesh must hold this process's devices only (one process "
                          "drives its rows)")
    for name, given in refused.items():
        if given:
            raise ConfigError(f"sweep: {name} is not available with a members × space mesh")
    return mesh


def split_sweep(scene, batch, count: int, take, t_end: float, n_frames: int, mesh: Mesh, neighbors,
                max_steps: int, progress: bool) -> SweepResult:
    """The members ``take(batch, i)`` (i < ``count``) of ``scene``, each a split run on a row of
    ``mesh`` (see the module docstring), as one `SweepResult`: a member that fails keeps its
    frames up to its failure, the later ones repeat its last frame (``valid`` False)."""
    rows = [Mesh(mesh.devices[r], (AXES[1],)) for r in range(mesh.devices.shape[0])]

    def run_row(r):
        return [(i, simulate(scene.replace(params=take(batch, i)), t_end, n_frames, throw=False, neighbors=neighbors,
                             progress=progress, max_steps=max_steps, mesh=rows[r]))
                for i in range(r, count, len(rows))]

    start = time.perf_counter()
    with CompileTimer() as timer:
        with concurrent.futures.ThreadPoolExecutor(len(rows)) as pool:
            done = [f.result() for f in [pool.submit(run_row, r) for r in range(len(rows))]]
    wall = time.perf_counter() - start
    results = [res for _, res in sorted((pair for row in done for pair in row), key=lambda pair: pair[0])]

    def padded(a):
        """A member's per-frame array with its frames after a failure repeating its last."""
        a = np.asarray(a)
        return np.concatenate([a, np.repeat(a[-1:], n_frames - len(a), axis=0)]) if len(a) < n_frames else a

    frames = Frames(t=frame_times(t_end, n_frames), **{name: np.stack([padded(getattr(r.frames, name)) for r in results])
                       for name in ("x", "v", "rho", "p", "kind")})
    solver = None
    if results[0].solver is not None:
        solver = {name: np.asarray([r.solver[name] for r in results]) for name in results[0].solver}
    return SweepResult(
        frames=frames, valid=np.stack([np.arange(n_frames) < len(r.frames.t) for r in results]),
        params=jax.tree_util.tree_map(np.asarray, batch), status=[r.status for r in results],
        steps=np.asarray([r.steps for r in results]), dt=np.asarray([r.dt for r in results]), wall_time=wall,
        compile_time=timer.total, compile_count=timer.count,
        neighbor_regrowths=sum(r.neighbor_regrowths for r in results), kind=np.asarray(scene.state.kind),
        dt_min=np.asarray([r.dt_min for r in results]), dt_max=np.asarray([r.dt_max for r in results]),
        retired=np.stack([padded(r.retired) for r in results]), solver=solver,
    )

