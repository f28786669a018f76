"""The one host loop of `simulate` and `sweep`.

``drive(sim, groups, targets, observers)`` advances groups of carries (one carry for
`simulate`; one per group of members for `sweep`) through the frame times ``targets``: for
each frame interval it dispatches the compiled chunk of every group, reads the status codes
once, and on a neighbour-list overflow asks the simulation how to go on
(`Simulation.recover`, `run.overflow`: a larger list, from the state where it overflowed or
from the interval's start, as the neighbour build decides), so the result is that of a list
that never overflowed. Then each
observer sees the frame. The loop ends after the last frame, or once every member has failed.

Observers are objects with ``frame(t, carries, ok)`` (``ok``: a bool per member) and
``close()``: the frame store, the HDF5 writer, the checkpoint and the progress bar are
observers, so the loop knows none of them.

Ctrl-C (SIGINT) during the loop is taken at the next frame boundary, after every observer
has seen the frame (the checkpoint holds it): a KeyboardInterrupt raised wherever Python
happens to be could land in a finaliser, where Python prints and drops it. A second Ctrl-C
raises at once. Where the loop is not on the main thread, or SIGINT has a handler other than
Python's default, the loop leaves it alone.
"""

from __future__ import annotations

import contextlib
import dataclasses
import signal
import threading
import time

import jax
import numpy as np

from jaxsph.errors import ConfigError
from jaxsph.run.members import to_host
from jaxsph.status import FAILURE_MASK, StatusFlag

__all__ = ["FrameStore", "Group", "ProgressBar", "StepPlan", "check_step_count", "drive", "frame_targets",
           "frame_times", "plan_steps", "stack_kept", "steps_per_interval"]


def frame_times(t_end, n_frames) -> np.ndarray:
    """Frame k at k·t_end/(n_frames − 1); one frame: t_end only."""
    if n_frames == 1:
        return np.array([float(t_end)])
    return np.linspace(0.0, float(t_end), int(n_frames))


def frame_targets(t_end, n_frames) -> np.ndarray:
    """The frame times a run advances to (all but t = 0, which is the initial state)."""
    times = frame_times(t_end, n_frames)
    return times[1:] if n_frames > 1 else times


def steps_per_interval(interval: float, dt_max):
    """``(dt, n)``: the fewest ``n`` steps of ``dt`` <= ``dt_max`` that fill ``interval``
    exactly (elementwise for arrays of limits)."""
    dt_max = np.asarray(dt_max, float)
    n = np.maximum(1, np.ceil(interval / dt_max * (1 - 1e-12))).astype(np.int32)
    return interval / n, n


def check_step_count(steps: int, dt: float, t_end, max_steps: int) -> None:
    """Refuse a run of more than ``max_steps`` steps, naming dt and the count."""
    if steps > max_steps:
        raise ConfigError(
            f"t_end: {float(t_end):.6g} s needs {steps:,} steps of dt = {dt:.4g} s, more than max_steps = "
            f"{max_steps:,}; pass a larger max_steps to run it (a fast particle, a stiff equation of state "
            "or a large viscosity makes dt small)"
        )


@dataclasses.dataclass(frozen=True)
class StepPlan:
    """How each member of a run steps (arrays over the members; one for `simulate`).

    The one place that decides it: a positive ``Params.dt`` is a fixed step, lowered to fill
    each frame interval with whole steps; otherwise ``Model.time_step`` decides,
    ``"initial"`` the same from the first carry's stability limit, ``"adaptive"`` a dt chosen
    in the loop before every step (`run.chunk.make_chunk`).

    Attributes:
      dt: the step of a fixed-step member (for an adaptive one, its first carry's plan).
      n_steps: the steps of one frame interval (an adaptive member's bound: max_steps).
      adaptive: the member chooses its dt in the loop.
    """

    dt: np.ndarray
    n_steps: np.ndarray
    adaptive: np.ndarray

    def members(self, count: int) -> StepPlan:
        """The plan of the first ``count`` members (a sweep's batch without its padding)."""
        return StepPlan(self.dt[:count], self.n_steps[:count], self.adaptive[:count])

    def reported(self, reached, steps, low, high):
        """``(dt, dt_min, dt_max)`` per member as a result reports them, from the time each
        member reached, its step count and the smallest and largest step it took: a fixed
        step's dt, an adaptive member's mean step; a member that took no step its planned dt."""
        steps = np.asarray(steps)
        mean = np.where(steps > 0, np.asarray(reached, float) / np.maximum(steps, 1), self.dt)
        dt = np.where(self.adaptive, mean, self.dt)
        return dt, np.where(steps > 0, low, dt), np.where(steps > 0, high, dt)


def plan_steps(model, given, limits, t_end, n_frames, max_steps: int) -> StepPlan:
    """The `StepPlan` of members whose ``Params.dt`` are ``given`` and whose first carries'
    stability limits are ``limits`` (arrays, or scalars for one run); refuses (ConfigError) a
    plan of more than ``max_steps`` steps for its slowest member."""
    given = np.atleast_1d(np.asarray(given, float))
    limits = np.atleast_1d(np.asarray(limits, float))
    interval = float(t_end) / max(int(n_frames) - 1, 1)
    dt, n_sub = steps_per_interval(interval, np.where(given > 0, given, limits))
    worst = int(np.argmax(n_sub))
    check_step_count(int(n_sub[worst]) * max(int(n_frames) - 1, 1), float(dt[worst]), t_end, max_steps)
    adaptive = (given <= 0) & (model.time_step == "adaptive")
    return StepPlan(dt, np.where(adaptive, max_steps, n_sub).astype(np.int32), adaptive)


@dataclasses.dataclass
class Group:
    """One call of the chunk loop: its carry, `Params`, dt and step count (device arrays)."""

    carry: object
    params: object
    dt: object
    n_steps: object


def status_codes(carries) -> np.ndarray:
    """The status bits of every member of ``carries`` (one host sync)."""
    return np.concatenate([np.atleast_1d(a) for a in to_host([c.status for c in carries])])


@contextlib.contextmanager
def interrupts_at_frame_boundaries():
    """Within the block, the first SIGINT only sets the returned event (the default handler
    is restored, so a second one raises at once); see the module docstring."""
    requested = threading.Event()
    if threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield requested
        return

    def defer(signum, frame):
        requested.set()
        signal.signal(signal.SIGINT, signal.default_int_handler)

    signal.signal(signal.SIGINT, defer)
    try:
        yield requested
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def drive(sim, groups: list[Group], targets, observers=()) -> tuple[list, int]:
    """Run ``groups`` through the frame times ``targets``; returns the final carries and the
    number of neighbour-list regrowths (see the module docstring)."""
    with interrupts_at_frame_boundaries() as interrupted:
        return _drive(sim, groups, targets, observers, interrupted)


def _drive(sim, groups, targets, observers, interrupted):
    carries = [g.carry for g in groups]
    regrowths = 0
    for t_frame in targets:
        t_arr = jax.device_put(np.asarray(t_frame, sim.dtype))
        starts = carries
        n_steps = [g.n_steps for g in groups]
        pending = [True] * len(groups)
        while True:
            # Dispatched one after another without waiting; the host syncs on the codes.
            carries = [sim.chunk(c, g.params, g.dt, n, t_arr) if run else c
                       for c, g, n, run in zip(starts, groups, n_steps, pending)]
            codes = status_codes(carries)
            overflow = ((codes & StatusFlag.NEIGHBOR_OVERFLOW) != 0) & ((codes & FAILURE_MASK) == 0)
            if not overflow.any():
                break
            starts, n_steps, pending = sim.recover(starts, carries, n_steps, pending)
            regrowths += 1
        ok = (codes & FAILURE_MASK) == 0
        if not ok.any():
            break
        for observer in observers:
            observer.frame(float(t_frame), carries, ok)
        if interrupted.is_set():
            raise KeyboardInterrupt
    for observer in observers:
        observer.close()
    jax.block_until_ready(carries)
    return carries, regrowths


class FrameStore:
    """Observer that keeps each frame's states (device arrays), what the scheme keeps of its
    own state for the frame's pressure (``keep(carry)``, `Simulation.kept`; None for WCSPH),
    the particles retired by then (`Carry.retired`), the mass through each open-boundary
    zone's face by then (`Carry.crossed`) and which members were ok; with
    ``keep_all=False`` only the latest frame."""

    def __init__(self, t=(), states=(), ok=(), keep_all: bool = True, kept=None, keep=None, retired=None,
                 crossed=None):
        self.t = list(t)
        self.states = list(states)
        self.ok = list(ok)
        self.kept = list(kept) if kept is not None else [[None] * len(s) for s in self.states]
        self.retired = list(retired) if retired is not None else [[0] * len(s) for s in self.states]
        self.crossed = list(crossed) if crossed is not None else [[np.zeros(0)] * len(s) for s in self.states]
        self.keep_all = keep_all
        self.keep = keep or (lambda carry: None)

    def frame(self, t, carries, ok):
        if not self.keep_all:
            self.t, self.states, self.ok, self.kept, self.retired, self.crossed = [], [], [], [], [], []
        self.t.append(float(t))
        self.states.append([c.state for c in carries])
        self.kept.append([self.keep(c) for c in carries])
        self.retired.append([c.retired for c in carries])
        self.crossed.append([c.crossed for c in carries])
        self.ok.append(np.asarray(ok))

    def close(self):
        pass


def stack_kept(kept):
    """The kept values of frames (a list of equally shaped arrays, or of None) as one host
    array with a leading frame axis, or None."""
    if not kept or any(k is None for k in kept):
        return None
    return np.stack(to_host(list(kept)))


class ProgressBar:
    """Observer that shows simulated time, steps and steps per second (tqdm)."""

    def __init__(self, total: float, desc: str, initial: float = 0.0, steps_before: int = 0):
        from tqdm.auto import tqdm

        self._bar = tqdm(total=float(total), initial=float(initial), desc=desc, unit="s",
                         bar_format="{desc}: {percentage:3.0f}%|{bar}| t = {n:.4g}/{total:.4g} s "
                                    "[{elapsed}<{remaining}{postfix}]")
        self._steps_before = steps_before
        self._clock = time.perf_counter()

    def frame(self, t, carries, ok):
        self._bar.update(float(t) - self._bar.n)
        steps = max(int(np.max(a)) for a in to_host([c.step for c in carries]))
        rate = (steps - self._steps_before) / max(time.perf_counter() - self._clock, 1e-9)
        self._bar.set_postfix_str(f"{steps} steps, {rate:.0f} steps/s")

    def close(self):
        self._bar.close()
