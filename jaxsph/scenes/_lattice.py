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


def lattice_mass(kernel: str, dim: int, dx: float, h: float, rho0: float) -> float:
    """The particle mass whose summation density on a full lattice of spacing dx is ρ0:
    ρ0 / Σ_b W(|x_b|, h) over the lattice points around one (the lattice sum of the cubic
    spline at h = 2·dx is 1.00086 dx⁻² in 2D, 0.99997 dx⁻³ in 3D). An incompressible solve
    holds ρ = ρ0 to 0.01 %; with m = ρ0 dx^d a lattice at rest would start 0.086 % compressed
    in 2D and the solve would push the fluid apart."""
    from jaxsph.kernels import get_kernel

    reach = int(np.ceil(h / dx))
    axis = np.arange(-reach, reach + 1) * dx
    points = np.stack(np.meshgrid(*([axis] * dim)), axis=-1).reshape(-1, dim)
    w = np.asarray(get_kernel(kernel, dim).w(np.linalg.norm(points, axis=1), h), dtype=float)
    return float(rho0 / np.sum(w))
