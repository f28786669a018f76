"""What runs return: frames, results, trajectories, sweep results, and decoding a status.

The floor below `jaxsph.io` (which writes and reads these) and the run layer (which makes
them): it imports neither.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import numpy as np

from jaxsph.model import Params, State
from jaxsph.status import FAILURE_MASK, Status

__all__ = ["Frames", "Result", "SweepResult", "Trajectory", "decode_status"]


@dataclasses.dataclass(frozen=True)
class Frames:
    """Saved frames as NumPy arrays: t ``[F]``, x ``[F, n, d]``, v ``[F, n, d]``, rho, p ``[F, n]``
    and the particle kinds of each frame, kind ``[F, n]`` (a fluid particle that left the
    domain is `PAD` from then on; None where a file holds no per-frame kinds), and each
    frame's masses, m ``[F, n]``, where open boundaries move masses between slots (None
    otherwise: the start's masses, none where a frame's kind is PAD). A sweep's
    carry a leading member axis on x, v, rho, p and kind."""

    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    rho: np.ndarray
    p: np.ndarray
    kind: np.ndarray | None = None
    m: np.ndarray | None = None


@dataclasses.dataclass(frozen=True)
class Result:
    """What `simulate` returns.

    Attributes:
      frames: the saved `Frames` (up to the last good state on failure).
      kind: particle kinds ``[n]`` at the start (``frames.kind`` per frame).
      retired: fluid particles retired by each frame ``[F]`` (int; those that left a
        non-periodic domain, `Params.max_retired`).
      zone_mass: the mass that crossed each open-boundary zone's face by each frame
        ``[F, Z]`` (`Domain.zones` order; into the domain for an inflow, out of it for an
        outflow; ``[F, 0]`` without zones).
      status: the decoded `Status`.
      steps: number of steps taken.
      dt: the time step: the fixed step, or for an adaptive run (`Model.time_step`) the mean
        step (simulated time / steps).
      dt_min, dt_max: the smallest and largest time step taken.
      wall_time: seconds of wall-clock time, compilation included.
      compile_time: seconds spent compiling during this call.
      compile_count: number of XLA compilations during this call.
      neighbor_regrowths: how often the neighbour list overflowed and was reallocated.
      state: the final `State` (device arrays).
      params: the `Params` used (in the working dtype).
      scene: the input scene.
      solver: a scheme's solver counts over the run (None for WCSPH): for DFSPH
        ``steps``, ``density_iterations_mean`` / ``_max``, ``divergence_iterations_mean`` /
        ``_max`` and ``density_error_mean`` (the density solve's mean error at its end).
    """

    frames: Frames
    kind: np.ndarray
    status: Status
    steps: int
    dt: float
    wall_time: float
    compile_time: float
    compile_count: int
    neighbor_regrowths: int
    state: State
    params: Params
    scene: Any
    dt_min: float = float("nan")
    dt_max: float = float("nan")
    retired: np.ndarray | None = None
    zone_mass: np.ndarray | None = None
    solver: dict | None = None


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Trajectory:
    """What `rollout` returns (device arrays, differentiable).

    Attributes:
      t: frame times ``[F]``; x, v ``[F, n, d]``; rho ``[F, n]``;
      status: sticky status bits (int32 scalar); final: the final `State`.
    """

    t: jax.Array
    x: jax.Array
    v: jax.Array
    rho: jax.Array
    status: jax.Array
    final: State


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """What `sweep` returns.

    Attributes:
      frames: `Frames` with a leading member axis: t ``[F]``, x ``[B, F, n, d]``, v, rho, p.
      valid: ``[B, F]``, False for frames after a member's failure (those repeat its last
        good state).
      params: the members' `Params` (leaves ``[B]``, NumPy).
      status: one `Status` per member.
      steps: steps taken per member ``[B]``; dt: time step per member ``[B]`` (the fixed step,
        or for an adaptive run its mean); dt_min, dt_max: the smallest and largest step taken
        per member ``[B]``.
      wall_time, compile_time, compile_count: for the whole sweep.
      neighbor_regrowths: reallocations of the shared neighbour capacity.
      kind: particle kinds ``[n]`` at the start (``frames.kind`` per member and frame).
      retired: fluid particles retired by each frame, per member ``[B, F]`` (int).
      zone_mass: the mass through each open-boundary zone's face by each frame, per member
        ``[B, F, Z]`` (None without zones; ``frames.m`` then holds each frame's masses).
      solver: a scheme's solver counts per member, each ``[B]`` (`Result.solver`'s keys;
        None for WCSPH).
    """

    frames: Frames
    valid: np.ndarray
    params: Params
    status: list
    steps: np.ndarray
    dt: np.ndarray
    wall_time: float
    compile_time: float
    compile_count: int
    neighbor_regrowths: int
    kind: np.ndarray
    dt_min: np.ndarray | None = None
    dt_max: np.ndarray | None = None
    retired: np.ndarray | None = None
    zone_mass: np.ndarray | None = None
    solver: dict | None = None


def dt_words(dt: float, dt_min: float, dt_max: float) -> str:
    """The time steps of a run in words: ``"2.5e-03 s"`` for one step size (to four digits),
    ``"1.2e-03-2.5e-03 s (mean 1.9e-03 s)"`` for an adaptive run's range and mean."""
    low, high = f"{dt_min:.4g}", f"{dt_max:.4g}"
    if low == high or not (math.isfinite(dt_min) and math.isfinite(dt_max)):
        return f"{dt:.4g} s"
    return f"{low}-{high} s (mean {dt:.4g} s)"


def solver_summary(scheme, own) -> dict | None:
    """A scheme's solver counts of a final carry state (`Result.solver`), as host numbers
    (arrays with a member axis for a sweep's carries); None for a scheme without them."""
    if scheme.summary is None:
        return None
    summary = scheme.summary(jax.device_get(own))
    return {name: (value.item() if np.ndim(value) == 0 else np.asarray(value)) for name, value in summary.items()}


def solver_attrs(solver: dict | None) -> dict:
    """`Result.solver` as HDF5 attributes (``solver_<name>``)."""
    return {} if not solver else {f"solver_{name}": value for name, value in solver.items()}


def decode_status(code, fail_step, t, fail_particle, fail_value=float("nan")) -> Status:
    """The `Status` of a carry's sticky bits, first failing step, clock, particle and the
    value a scheme's check measured (host values; −inf for none); the time is the clock of
    the frozen state, nan when nothing failed, and the value nan where none was measured."""
    failed = int(code) & FAILURE_MASK
    return Status(code=failed, step=int(fail_step), time=float(t) if failed else float("nan"),
                  particle=int(fail_particle),
                  value=float(fail_value) if failed and math.isfinite(float(fail_value)) else float("nan"))
