"""Run status as data: a sticky bit field carried through the compiled loop.

Under `jit`, `scan` and `vmap` nothing raises: each step ORs the bits of what went wrong into
the carry and the state freezes on the first failure. The host decodes the bits into a
`Status`, whose flags are their own messages.
"""

from __future__ import annotations

import dataclasses
import enum
import math

__all__ = ["FAILURE_MASK", "Status", "StatusFlag"]


class StatusFlag(enum.IntFlag):
    """One bit per way a step can fail."""

    NONFINITE = 1
    DENSITY = 2
    ESCAPE = 4
    TIMESTEP = 8
    NEIGHBOR_OVERFLOW = 16
    STEP_LIMIT = 32
    POOL = 64
    SOLVER = 128

    @property
    def message(self) -> str:
        return _MESSAGES[self]


_MESSAGES = {
    StatusFlag.NONFINITE: "non-finite position, velocity or density",
    StatusFlag.DENSITY: "fluid density left [rho_min_ratio, rho_max_ratio]·rho0",
    StatusFlag.ESCAPE: "more than Params.max_retired of the fluid particles left the domain",
    StatusFlag.TIMESTEP: "the time step exceeds the acoustic/viscous/force stability limit",
    StatusFlag.NEIGHBOR_OVERFLOW: "neighbour list overflow (capacity too small)",
    StatusFlag.STEP_LIMIT: "the adaptive time step collapsed: max_steps steps did not reach the frame time",
    StatusFlag.POOL: "the inflow found no free particle slot (PAD) for a new buffer particle, or the buffers "
                     "hold more particles than the zone step reads; make the scene with more spare slots",
    StatusFlag.SOLVER: "the pressure solve reached Params.max_iterations without meeting Params.solver_tolerance",
}

# Bits that end a run; an overflow only asks the host to grow the list and rerun the chunk.
FAILURE_MASK = int(StatusFlag.NONFINITE | StatusFlag.DENSITY | StatusFlag.ESCAPE | StatusFlag.TIMESTEP
                   | StatusFlag.STEP_LIMIT | StatusFlag.POOL | StatusFlag.SOLVER)


@dataclasses.dataclass(frozen=True)
class Status:
    """Decoded status of a run (or of one sweep member).

    Attributes:
      code: the raw bit field.
      step: first failing step (-1 if none).
      time: simulated time at the start of that step (nan if none).
      particle: first failing particle (-1 if none).
      value: what a scheme's own check measured at the failure (`StatusFlag.SOLVER`: the
        mean density error the solve reached; nan otherwise).
    """

    code: int
    step: int = -1
    time: float = float("nan")
    particle: int = -1
    value: float = float("nan")

    @property
    def flags(self) -> list[StatusFlag]:
        return [f for f in StatusFlag if self.code & f]

    @property
    def ok(self) -> bool:
        return not (self.code & FAILURE_MASK)

    @property
    def message(self) -> str:
        if self.ok:
            return "ok"
        words = []
        for flag in self.flags:
            if flag & FAILURE_MASK:
                detail = (f" (the mean density error reached {self.value:.3g})"
                          if flag == StatusFlag.SOLVER and math.isfinite(self.value) else "")
                words.append(flag.message + detail)
        return "; ".join(words)

    def __str__(self) -> str:
        return self.message
