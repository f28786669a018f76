"""Surface probes: small pure functions of particle positions (NumPy or JAX arrays).

Each takes positions ``x`` ``[n, d]`` (or a frame stack ``[F, n, d]``) and kinds ``[n]``;
they are pure array code, so they work on `Frames` from `simulate`, under `jit`, and inside a
differentiable loss on a `rollout` trajectory. `body_force` is the exception: it evaluates the
scene's right-hand side on each frame of a `Result`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph.interpolate import interpolate
from jaxsph.kinds import FLUID

__all__ = ["body_force", "body_force_of", "column_height", "frame_state", "front_position", "rollout_body_force",
           "wall_pressure"]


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


def frame_state(result, k: int, member: int | None = None, m0=None):
    """The `State` of frame ``k`` of a `Result` (or of sweep member ``member`` of a
    `SweepResult`): its positions, velocities, densities and kinds, and its masses:
    ``frames.m`` where kept, else ``m0`` (default the start's: ``result.scene``'s, or the
    final state's) with none where the frame's kind differs from the start's."""
    from jaxsph.model import State

    f = result.frames
    pick = (lambda a: a[k]) if member is None else (lambda a: a[member, k])
    kind = np.asarray(result.kind if f.kind is None else pick(f.kind), np.int32)
    if f.m is not None:
        m = np.asarray(pick(f.m))
    else:
        if m0 is None:
            start = getattr(result, "scene", None)
            if start is None and member is not None:
                raise ValueError("frame_state: a sweep member's frames hold no masses; pass the scene's as m0")
            m0 = start.state.m if start is not None else result.state.m
        m0 = np.asarray(m0)
        m = np.where(kind != np.asarray(result.kind), 0, m0).astype(m0.dtype)
    return State(x=pick(f.x), v=pick(f.v), rho=pick(f.rho), m=m, kind=kind)


def body_force_of(sim, state, params, idx, body):
    """The force of the fluid on a body at one state ``[d]``, as `body_force` defines it:
    pure and differentiable (``sim``: the scene's `Simulation`, ``idx``: a neighbour list of
    ``state``'s positions, ``body`` ``[n]``: the body's particles)."""
    from jaxsph.kinds import FLUID

    full = sim.rhs(state.x, state.v, state.rho, state.m, state.kind, idx, params).acc
    bare = sim.rhs(state.x, state.v, state.rho, jnp.where(body, 0.0, state.m), state.kind, idx, params).acc
    fluid = (state.kind == FLUID)[:, None]
    return -jnp.sum(jnp.where(fluid, state.m[:, None] * (full - bare), 0.0), axis=0)


def body_force(scene, result, body, neighbors=None, member: int | None = None):
    """The force of the fluid on a body, per frame ``[F, d]`` (N, or N/m in 2D).

    ``body`` ``[n]`` marks the body's (wall) particles. The force is minus the momentum the
    fluid receives from them: F = −Σ_fluid m_a (a_a − a_a'), with a_a the scene's
    right-hand side on the frame and a_a' the same without the body's particles (their masses
    set to 0), so that it holds the pressure and the viscous force of the body's walls as the
    step applies them (body forces such as gravity cancel), with the `Params` the run had
    (``result.params``). ``neighbors``: the run's
    `NeighborConfig`. ``member``: with a `SweepResult`, the member whose frames and `Params`
    to take (a sweep of a scene without zones keeps no masses per frame: its frames' masses
    are the scene's, none where a kind is PAD). `body_force_of` is the same at one state, for
    a differentiable loss.
    """
    from jaxsph.run.program import make_simulation

    sim = make_simulation(scene, neighbors)
    body = jax.device_put(np.asarray(body, bool))
    force = jax.jit(lambda state, params, idx: body_force_of(sim, state, params, idx, body))
    # The run's own Params (a sweep member's, or the ones `simulate` ran with).
    ran = getattr(result, "params", None)
    if member is not None:
        params = jax.tree_util.tree_map(lambda a: np.asarray(a)[member], ran)
    else:
        params = scene.params if ran is None else ran
    m0 = np.asarray(scene.state.m)
    out = []
    for k in range(len(result.frames.t)):
        state, run = sim.prepare(frame_state(result, k, member, m0), params)
        out.append(np.asarray(force(state, run, sim.allocate(state.x).idx)))
    return np.stack(out) if out else np.zeros((0, scene.model.dim))


def rollout_body_force(scene, body, n_steps: int, neighbors=None):
    """``force(params) -> [d]``: the force of the fluid on a body (`body_force_of`) at the end
    of an ``n_steps`` `rollout` of ``scene`` with ``params``, differentiable in ``params``
    (``params.dt`` must be a fixed step, > 0). The final positions' neighbour list is the
    list of the scene's start updated under the trace (jax-md's skin check and rebuild)."""
    from jaxsph.integrators import update_neighbors
    from jaxsph.run.program import make_simulation
    from jaxsph.run.rollout import rollout

    sim = make_simulation(scene, neighbors)
    state, _ = sim.prepare(scene.state, scene.params)
    nbrs = sim.allocate(state.x, extra_capacity=8)
    update = update_neighbors(sim.space)
    body = jnp.asarray(np.asarray(body, bool))

    def force(params):
        final = rollout(scene, params, n_steps=n_steps, save_every=n_steps, neighbors=neighbors, validate=False).final
        run = params.astype(sim.dtype)
        return body_force_of(sim, final, run, update(nbrs, final.x).idx, body)

    return force
