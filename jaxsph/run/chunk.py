"""The compiled loop of one frame interval: `make_chunk` (fixed or adaptive steps, stopping
early on a failure, landing on the frame time)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxsph.integrators import Carry
from jaxsph.status import StatusFlag

__all__ = ["make_chunk"]


def make_chunk(step, axis_name=None, adaptive_dt=False):
    """``chunk(carry, params, dt, n_steps, t_frame)``: the steps of one frame interval,
    stopping early on a failure, then the clock set to the frame time (un-jitted).

    Fixed step: ``n_steps`` steps of ``dt``. With ``adaptive_dt``: before each step, dt is
    the time left to ``t_frame`` spread evenly over the fewest steps within the carry's
    stability limit (``Carry.dt_stable``, which the step's status check found), so the last
    step lands on the frame time; ``n_steps`` is a bound, and an interval that does not
    end within it sets `StatusFlag.STEP_LIMIT`. A member whose ``Params.dt`` is positive
    still takes ``n_steps`` steps of ``dt``.

    With ``axis_name`` (the vmapped axis of a sweep) the loop's condition is taken across the
    batch (``lax.psum``): the loop runs while any member still has steps to take and each
    member's step is held once it is done. A condition that differed between members would
    make `vmap` select the whole carry, neighbour list included, after every step.
    """

    def fixed(carry, params, dt, n_steps):
        def running(i, cr):
            return (i < n_steps) & (cr.status == 0)

        def cond(c):
            i, cr = c
            if axis_name is None:
                return running(i, cr)
            return jax.lax.psum(running(i, cr).astype(jnp.int32), axis_name) > 0

        def body(c):
            i, cr = c
            if axis_name is None:
                return i + 1, step(cr, params, dt)
            return i + 1, step(cr, params, dt, active=i < n_steps)

        _, out = jax.lax.while_loop(cond, body, (jnp.zeros((), jnp.int32), carry))
        taken = (out.step > carry.step) & (dt > 0)  # the dt = 0 start is not a time step
        return out, jnp.where(taken, dt, jnp.inf), jnp.where(taken, dt, 0.0), jnp.ones((), bool)

    def adaptive(carry, params, dt, n_steps, t_frame):
        def running(c):
            i, cr, done = c[:3]
            return (i < n_steps) & (cr.status == 0) & ~done

        def cond(c):
            if axis_name is None:
                return running(c)
            return jax.lax.psum(running(c).astype(jnp.int32), axis_name) > 0

        def body(c):
            i, cr, done, low, high = c
            # The time left, spread evenly over the fewest steps within the current limit; a
            # positive Params.dt keeps the fixed step.
            left = t_frame - cr.t
            count = jnp.maximum(jnp.ceil(left / cr.dt_stable), 1.0)
            given = params.dt > 0
            step_dt = jnp.where(given, dt, left / count).astype(cr.t.dtype)
            last = jnp.where(given, i + 1 >= n_steps, count <= 1.0)
            if axis_name is None:
                new, active = step(cr, params, step_dt), True
            else:
                active = running(c)
                new = step(cr, params, step_dt, active=active)
            taken = (new.step > cr.step) & (step_dt > 0)
            return (i + 1, new, done | (active & last), jnp.where(taken, jnp.minimum(low, step_dt), low),
                    jnp.where(taken, jnp.maximum(high, step_dt), high))

        # The counters start from the carry's own values, so that under shard_map they vary
        # along the member axis as the carry does (a constant start would not). A carry
        # already at a frame time after the start (a sweep member that reached it before
        # another member's list overflowed, `run.overflow.resume_groups`) is done and takes no
        # step; the first carry's dt = 0 step to t = 0 (`Simulation.init`) is taken.
        zero_t = carry.t * 0
        done = (carry.t >= t_frame) & (t_frame > 0)
        start = ((carry.step * 0).astype(jnp.int32), carry, done, zero_t + jnp.inf, zero_t)
        _, out, done, low, high = jax.lax.while_loop(cond, body, start)
        return out, low, high, done | (params.dt > 0)

    def chunk(carry: Carry, params, dt, n_steps, t_frame):
        t_frame = t_frame.astype(carry.t.dtype)
        # The step leaves the dt record alone; the loop keeps it outside its own state.
        inner = dataclasses.replace(carry, dt_min=None, dt_max=None)
        if not adaptive_dt:
            out, low, high, done = fixed(inner, params, dt, n_steps)
        else:
            out, low, high, done = adaptive(inner, params, dt, n_steps, t_frame)
        short = (out.status == 0) & ~done  # an adaptive interval that ran out of steps
        status = out.status | jnp.where(short, int(StatusFlag.STEP_LIMIT), 0)
        # Land exactly on the frame time (the clock accumulates dt in floating point).
        return dataclasses.replace(
            out, status=status, fail_step=jnp.where(short, out.step, out.fail_step),
            t=jnp.where(status == 0, t_frame, out.t),
            dt_min=jnp.minimum(carry.dt_min, low).astype(carry.dt_min.dtype),
            dt_max=jnp.maximum(carry.dt_max, high).astype(carry.dt_max.dtype),
        )

    return chunk
