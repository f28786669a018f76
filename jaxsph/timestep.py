"""Time-step limits of explicit weakly compressible SPH.

With h the kernel's **support radius** (not the smoothing length; h = 2·dx by default):

- acoustic (CFL):  dt <= C h/(c_max + |v|max),  C = ``Params.cfl`` (0.125)
- body force:      dt <= C_f sqrt(h/|a|max),     C_f = ``Params.cfl_force`` (0.25)
- the limits of the model's terms (their ``dt_limit``, `jaxsph.terms`):
  viscous          dt <= C_ν h²/ν,              C_ν = ``Params.cfl_viscous`` (0.03125, Morris'
  0.125 h_s²/ν with the smoothing length h_s = h/2), for a physical viscosity
  (``morris``, ``laplacian``);
  capillary        dt <= 0.25 sqrt(ρ0 h³/(2πσ)), for CSF surface tension

(Monaghan 1992; Morris, Fox & Zhu 1997.) Maxima run over fluid particles. A run flags
`StatusFlag.TIMESTEP` when its dt exceeds ``Params.dt_tolerance`` (default ``DT_TOLERANCE``)
times the limit of the current state: the coefficients carry a safety margin of about two, and velocities and sound speeds
grow during a run, so a dt chosen at t = 0 may drift a little past the limit without harm.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxsph import eos as eos_lib
from jaxsph.kinds import FLUID
from jaxsph.terms import model_terms

__all__ = ["DT_TOLERANCE", "fixed_or_stable", "stable_dt"]

DT_TOLERANCE = 1.5


def fixed_or_stable(params, limit):
    """The step of a traced fixed-step loop (`rollout`): ``Params.dt`` where it is positive,
    else the stability limit ``limit`` (outside the gradient: the step size is not
    differentiated). The host's plan of a run's steps makes the same choice
    (`jaxsph.run.driver.plan_steps`), and so does the adaptive chunk loop before each step."""
    return jnp.where(params.dt > 0, params.dt, jax.lax.stop_gradient(limit))


def _maxima(a, b):
    return tuple(jnp.maximum(x, y) for x, y in zip(a, b))


def stable_dt(model, params, rho, v, acc, kind):
    """The largest dt the acoustic and body-force limits and the terms' own limits allow (a scalar).

    Args:
      model: the `Model`.
      params: the `Params` (h is the support radius).
      rho: densities ``[n]``; v: velocities ``[n, d]``; acc: accelerations ``[n, d]``;
      kind: particle kinds ``[n]``.
    """
    fluid = kind == FLUID
    c = eos_lib.sound_speed(model.eos, rho, params)
    # The three largest values in one pass over the particles (a reduction with three
    # outputs, as in `neighbors.slot_sums`). The step size is not differentiated: the values
    # are taken without their tangents, which that reduction has no rule for.
    dtype = jnp.result_type(c, v, acc, rho)
    zero = jnp.zeros((), dtype)
    values = jax.lax.stop_gradient((c, jnp.sum(v * v, axis=-1), jnp.sum(acc * acc, axis=-1)))
    c_max, v2_max, a2_max = jax.lax.reduce(tuple(jnp.where(fluid, a, zero).astype(dtype) for a in values),
                                           (zero,) * 3, _maxima, (0,))
    v_max, a_max = jnp.sqrt(v2_max), jnp.sqrt(a2_max)
    h = params.h
    tiny = jnp.finfo(rho.dtype).tiny
    dt = params.cfl * h / jnp.maximum(c_max + v_max, tiny)
    dt = jnp.minimum(dt, params.cfl_force * jnp.sqrt(h / jnp.maximum(a_max, tiny)))
    for term in model_terms(model).present():
        own = term.dt_limit(params, rho)
        if own is not None:
            dt = jnp.minimum(dt, own)
    return dt
