"""Surface probes: small pure functions of particle positions (NumPy or JAX arrays).

Each takes positions ``x`` ``[n, d]`` (or a frame stack ``[F, n, d]``) and kinds ``[n]``;
they are pure array code, so they work on `Frames` from `simulate`, under `jit`, and inside a
differentiable loss on a `rollout` trajectory.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxsph.interpolate import interpolate
from jaxsph.kinds import FLUID

__all__ = ["column_height", "front_position", "wall_pressure"]


def front_position(x, kind, axis: int = 0):
    """Largest coordinate of any fluid particle along ``axis`` (the surge front), per frame."""
    x = jnp.asarray(x)
    fluid = jnp.asarray(kind) == FLUID
    return jnp.max(jnp.where(fluid, x[..., axis], -jnp.inf), axis=-1)


def column_height(x, kind, width: float, wall: float = 0.0, axis: int = 0, up: int = 1):
    """Height of the fluid column against a wall, per frame.

    The largest ``up`` coordinate among fluid particles within ``width`` (about 2·dx) of the
    wall face at ``x[axis] = wall``.
    """
    x = jnp.asarray(x)
    fluid = jnp.asarray(kind) == FLUID
    near = fluid & (jnp.abs(x[..., axis] - wall) <= width)
    return jnp.max(jnp.where(near, x[..., up], -jnp.inf), axis=-1)


def wall_pressure(points, x, m, rho, p, kind, kernel, h, shepard: bool = True):
    """Pressure at ``points`` ``[q, d]`` by SPH interpolation over the fluid particles.

    p(x_q) = Σ_f (m_f/ρ_f) p_f W(x_q − x_f) / Σ_f (m_f/ρ_f) W(x_q − x_f) (Shepard-normalised
    by default, so that a sensor on a wall face, where half the support is empty, reads the
    fluid's pressure rather than half of it).
    """
    fluid = jnp.asarray(kind) == FLUID
    m_f = jnp.where(fluid, jnp.asarray(m), 0.0)
    return interpolate(points, x, m_f, rho, p, kernel, h, shepard=shepard)
