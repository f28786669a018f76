"""SPH interpolation of fields at arbitrary points and the seed's two gradient forms.

- interpolation (seed; Monaghan 2005 eq. 2.6): A(x) = Σ_b (m_b/ρ_b) A_b W(|x − x_b|, h),
  optionally Shepard-normalised by Σ_b (m_b/ρ_b) W(|x − x_b|, h) (exact for constants, and
  the right choice near free surfaces where the kernel is cut off)
- gradient, first form:      ∇A_a = Σ_b (m_b/ρ_b) A_b ∇_a W_ab
- gradient, difference form: ∇A_a = (1/ρ_a) Σ_b m_b (A_b − A_a) ∇_a W_ab (exact for constants,
  less sensitive to particle disorder)

h is the support radius. Query points are processed in blocks against all particles
(O(q·n) work, bounded memory), which suits probes, centre lines and rendering grids.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jaxsph.kernels import Kernel
from jaxsph.pairs import gather, pair_geometry, pair_sum

__all__ = ["gradient", "gradient_difference", "interpolate"]


def interpolate(points, x, m, rho, field, kernel: Kernel, h, *, displacement=None, shepard=False,
                block: int = 256):
    """Field values at ``points`` ``[q, d]`` from particles ``x`` ``[n, d]``.

    Args:
      points: query points ``[q, d]``.
      x, m, rho: particle positions ``[n, d]``, masses and densities ``[n]``.
      field: particle values ``[n]`` or ``[n, c]``.
      kernel: a `Kernel`; h its support radius.
      displacement: jax-md displacement (periodic boxes); default free space.
      shepard: divide by the kernel sum (zero where no particle is within h).
      block: query points per block.

    Returns:
      ``[q]`` or ``[q, c]`` interpolated values.
    """
    return _interpolate(points, x, m, rho, field, h, kernel=kernel, displacement=displacement, shepard=shepard,
                        block=block)


# A plain `jax.jit`, not `compiler.jit`: interpolation is called inside users' jitted losses,
# and JAX refuses compiler options on a nested jit. One compiled program per shape and kernel:
# probes and centre lines are read frame by frame, and run eagerly each call would compile its
# block loop anew.
@functools.partial(jax.jit, static_argnames=("kernel", "displacement", "shepard", "block"))
def _interpolate(points, x, m, rho, field, h, *, kernel, displacement, shepard, block):
    points = jnp.asarray(points, x.dtype)
    field = jnp.asarray(field, x.dtype)
    vol = m / rho
    disp = displacement or (lambda a, b: a - b)
    q = points.shape[0]
    n_blocks = -(-q // block)
    padded = jnp.concatenate([points, jnp.broadcast_to(points[:1], (n_blocks * block - q, points.shape[1]))])

    def one_block(pts):
        dx = jax.vmap(jax.vmap(disp, (None, 0)), (0, None))(pts, x)
        r = jnp.sqrt(jnp.sum(dx * dx, axis=-1))
        w = kernel.w(r, h) * vol[None, :]
        value = jnp.tensordot(w, field, axes=(1, 0))
        if shepard:
            norm = jnp.sum(w, axis=1)
            norm = norm.reshape(norm.shape + (1,) * (value.ndim - 1))
            value = jnp.where(norm > 0, value / jnp.where(norm > 0, norm, 1.0), 0.0)
        return value

    out = jax.lax.map(one_block, padded.reshape(n_blocks, block, -1))
    return out.reshape((n_blocks * block,) + out.shape[2:])[:q]


def _pair_terms(displacement, x, idx, kernel, h):
    pairs = pair_geometry(displacement, x, idx, h)
    f = jnp.where(pairs.mask, kernel.dw_dr_over_r(pairs.r, h), 0.0)
    return pairs, pairs.dx * f


def gradient(displacement, x, idx, m, rho, field, kernel: Kernel, h):
    """First form ∇A_a = Σ_b (m_b/ρ_b) A_b ∇_a W_ab for scalar ``field`` ``[n]``; ``[n, d]``.

    ``idx`` is a dense neighbour list ``[n, k]`` (padded with n), e.g. ``nbrs.idx`` of jax-md.
    """
    pairs, grad_w = _pair_terms(displacement, x, idx, kernel, h)
    return pair_sum(gather(m / rho * field, pairs.idx), grad_w)


def gradient_difference(displacement, x, idx, m, rho, field, kernel: Kernel, h):
    """Difference form ∇A_a = (1/ρ_a) Σ_b m_b (A_b − A_a) ∇_a W_ab; ``[n, d]``."""
    pairs, grad_w = _pair_terms(displacement, x, idx, kernel, h)
    coef = gather(m, pairs.idx) * (gather(field, pairs.idx) - field[:, None])
    return pair_sum(coef, grad_w) / rho[:, None]
