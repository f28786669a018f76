"""Particle kinds, and where the particles of one kind sit in the arrays.

PAD particles pad arrays to a fixed size: no mass, no forces, they never move (a scene with
open boundaries keeps its free slots as PAD and parks them, `jaxsph.zones`). INFLOW and
OUTFLOW particles are the buffers of open boundaries (`jaxsph.zones`): they act on the fluid
as neighbours, with velocities and densities the zone prescribes or extrapolates, and are not
integrated.
"""

from __future__ import annotations

import jax
import numpy as np

__all__ = ["BUFFER_KINDS", "FLUID", "INFLOW", "KINDS", "OUTFLOW", "PAD", "WALL", "kind_block"]

FLUID = 0
WALL = 1
PAD = 2
INFLOW = 3
OUTFLOW = 4
BUFFER_KINDS = (INFLOW, OUTFLOW)
KINDS = (FLUID, WALL, PAD, INFLOW, OUTFLOW)


def kind_block(kind, value) -> tuple[int, int] | None:
    """``(start, stop)`` if the particles of kind ``value`` fill one block of rows, else None.

    ``kind`` must be concrete (a host or device array, not a tracer); a traced one, no such
    particle, or particles in several blocks give None.
    """
    try:
        kind = np.asarray(kind)
    except (TypeError, jax.errors.TracerArrayConversionError):
        return None
    rows = np.flatnonzero(kind == value)
    if len(rows) == 0 or rows[-1] - rows[0] + 1 != len(rows):
        return None
    return int(rows[0]), int(rows[-1]) + 1
