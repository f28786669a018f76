"""Regular particle lattices shared by the scenes."""

from __future__ import annotations

import numpy as np


def lattice(lower, upper, dx):
    """Cell-centred points of a regular lattice in the box [lower, upper], ``[n, d]``.

    Each axis gets the whole number of spacings that fit, floor((upper − lower)/dx) (at least
    one), at lower + (i + ½)·dx, so every point lies at least dx/2 inside the box whatever
    the ratio of its size to dx (a box of 7.5 spacings takes 7 points, the last dx from the
    upper face); a size that is a whole number of spacings is filled exactly.
    """
    lower = np.atleast_1d(np.asarray(lower, dtype=float))
    upper = np.atleast_1d(np.asarray(upper, dtype=float))
    axes = []
    for lo, hi in zip(lower, upper):
        n = max(int(np.floor((hi - lo) / dx + 1e-9)), 1)
        axes.append(lo + (np.arange(n) + 0.5) * dx)
    grids = np.meshgrid(*axes, indexing="ij")
    return np.stack([g.ravel() for g in grids], axis=1)
