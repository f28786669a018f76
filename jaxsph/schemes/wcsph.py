"""Weakly compressible SPH: p = EOS(ρ), two explicit integrators (two `Scheme` entries).

Both evaluate the right-hand side (`jaxsph.rhs`, with the Model's EOS) once per step.

- ``symplectic_euler`` (the seed's step): ρ_{n+1} = ρ_n + dt ρ̇(x_n, v_n) (continuity forms;
  summation takes ρ from x_n); a_n = a(x_n, v_n, ρ_{n+1}); v_{n+1} = v_n + dt a_n;
  x_{n+1} = x_n + dt v_{n+1}. Each pair (x, v) and (ρ, v) is advanced in symplectic order;
  advancing ρ and v both from step-n values would be explicit Euler for sound waves, whose
  energy then grows every step.
- ``leapfrog`` (kick–drift–kick): v_{n+½} = v_n + ½dt a_n; x_{n+1} = x_n + dt v_{n+½};
  ρ_{n+1} = ρ_n + dt ρ̇(x_{n+1}, v_{n+½}) (density drifts with the positions);
  a_{n+1} = a(x_{n+1}, v_{n+½}, ρ_{n+1}); v_{n+1} = v_{n+½} + ½dt a_{n+1}. Second order and
  time-reversible for conservative forces; a_{n+1} is carried to the next step. Treating ρ
  as a position-like variable matters: kicking ρ with a rate from the previous step, like a
  velocity, makes acoustic waves gain energy every step. With a transport velocity
  (Adami, Hu & Adams 2013) the drift uses ṽ_{n+½} = v_{n+½} + ½dt δa_n instead of v_{n+½},
  and with particle shifting v_{n+½} plus the shift; ρ̇ takes that velocity, or v_{n+½}
  with ``Model(density_velocity="fluid")``.

The scheme's carry state is the cached acceleration and drift correction (`WcsphState`);
its dt limit is the acoustic rule of `jaxsph.timestep`; a frame's pressure is EOS(ρ).
Only fluid particles move; walls keep their (prescribed) velocity and stay in place.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import eos as eos_lib
from jaxsph.kinds import FLUID
from jaxsph.rhs import make_rhs
from jaxsph.schemes import Scheme
from jaxsph.terms import model_terms
from jaxsph.timestep import stable_dt

__all__ = ["LEAPFROG", "SYMPLECTIC_EULER", "WcsphState"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class WcsphState:
    """The WCSPH scheme's carry state: the acceleration of the current state ``[n, d]``
    (leapfrog's first kick) and the drift correction ``[n, d]`` of the shifting term (None
    without one)."""

    acc: jax.Array
    shift: jax.Array | None


def _blank(model, state) -> WcsphState:
    zeros = jax.device_put(np.zeros(state.x.shape, state.x.dtype))  # placed from the host
    return WcsphState(acc=zeros, shift=zeros if model.shifting is not None else None)


def _rhs(model, space, blocks):
    return make_rhs(model, space, blocks, equation=eos_lib.equation(model.eos))


def _limit(model, params, state, own):
    return stable_dt(model, params, state.rho, state.v, own.acc, state.kind)


def _frame(own):
    return None


def _pressure(model, rho, kept, params):
    return eos_lib.pressure(model.eos, rho, params)


def _make_advance(leapfrog: bool):
    def make_advance(model, space, blocks, update, part=None):
        # Split over devices, `Part.before` refills the halo with the whole state: nothing of
        # the step needs the mesh.
        rhs = _rhs(model, space, blocks)
        shifting = model_terms(model).shifting

        def evaluate(s, x, v, nbrs, params, rho_dt=0.0, v_transport=None):
            nbrs = update(nbrs, x)
            return rhs(x, v, s.rho, s.m, s.kind, nbrs.idx, params, rho_dt, v_transport), nbrs

        def advance(own, s, nbrs, params, dt):
            moving = (s.kind == FLUID)[:, None]
            if leapfrog:
                v_half = s.v + 0.5 * dt * own.acc
                v_move = None if shifting is None else shifting.drift(v_half, own.shift, params, dt)
                drift = v_half if v_move is None else v_move
                x_new = space.wrap(jnp.where(moving, s.x + dt * drift, s.x))
                der, nbrs = evaluate(s, x_new, v_half, nbrs, params, dt, v_move)
                v_new = v_half + 0.5 * dt * der.acc
            else:
                der, nbrs = evaluate(s, s.x, s.v, nbrs, params, dt)
                v_new = s.v + dt * der.acc
                x_new = space.wrap(jnp.where(moving, s.x + dt * v_new, s.x))
            state = s.replace(x=x_new, v=v_new, rho=der.rho)
            return state, WcsphState(acc=der.acc, shift=der.shift), nbrs

        return advance

    return make_advance


LEAPFROG = Scheme(name="wcsph_leapfrog", blank=_blank, make_advance=_make_advance(True), make_rhs=_rhs,
                  next_dt=_limit, frame=_frame, pressure=_pressure, mesh_ready=True)
SYMPLECTIC_EULER = Scheme(name="wcsph_symplectic_euler", blank=_blank, make_advance=_make_advance(False),
                          make_rhs=_rhs, next_dt=_limit, frame=_frame, pressure=_pressure, mesh_ready=True)
