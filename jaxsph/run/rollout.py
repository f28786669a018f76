"""The differentiable run `rollout`: a pure, fixed-step function (``lax.scan`` of
``lax.scan``) of `Params` and the initial `State`, for `jax.grad`, `jax.vmap` and `jax.jit`;
split over devices by `jaxsph.run.slab_rollout`."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxsph.errors import ConfigError
from jaxsph.model import Params, State
from jaxsph.neighbors import NeighborConfig
from jaxsph.results import Trajectory
from jaxsph.rhs import row_blocks
from jaxsph.run.program import make_simulation
from jaxsph.run.slab_rollout import SplitRollout
from jaxsph.run.validate import check_split, validate_count, validate_params
from jaxsph.run.validate import validate as validate_scene  # `rollout`'s keyword `validate` is a bool
from jaxsph.timestep import fixed_or_stable

__all__ = ["rollout"]


def rollout(
    scene,
    params: Params | None = None,
    n_steps: int = 100,
    save_every: int = 1,
    *,
    state: State | None = None,
    checkpoint: bool = True,
    neighbors: NeighborConfig | None = None,
    capacity_factor: float = 2.0,
    validate: bool = True,
    mesh=None,
) -> Trajectory:
    """Fixed-step, differentiable run: ``n_steps`` steps, a frame every ``save_every`` steps.

    A pure function of ``params`` and ``state`` (both may be traced): use it under `jax.grad`,
    `jax.vmap` or `jax.jit`. The time step is ``params.dt`` where positive, else the stability
    limit of the initial state (held constant and excluded from differentiation).

    The neighbour list is allocated on the host from ``scene.state`` with ``capacity_factor``
    times the occupancy found there, since no reallocation is possible inside a trace; an
    overflow sets `StatusFlag.NEIGHBOR_OVERFLOW` in the returned status and freezes the state.

    With ``Model(scheme="dfsph")`` the solves iterate under `lax.while_loop` and differentiate
    implicitly: the derivative of each converged solve on the particles it leaves under
    pressure, with no iteration stored for the reverse pass (`jaxsph.schemes.dfsph`). With
    ``Model.solver_iterations`` = K the gradient is that of K Jacobi iterations per solve,
    unrolled. The solves' masks make the step piecewise smooth in the state, so compare either
    with differences smaller than the distance to the nearest switch.

    Memory: with ``checkpoint=True`` each block of ``save_every`` steps is wrapped in
    `jax.checkpoint`, so the backward pass stores one state per frame and recomputes the steps
    inside a block (about one extra forward pass) instead of storing every step.

    Args:
      scene: the `Scene` (its state seeds the neighbour list; its model is used).
      params: `Params` to run with (default ``scene.params``).
      n_steps: total steps, a multiple of ``save_every``.
      save_every: steps between saved frames.
      state: initial `State` (default ``scene.state``); must stay close to ``scene.state``.
      checkpoint: rematerialise each block of steps in the backward pass.
      neighbors: `NeighborConfig`.
      capacity_factor: neighbour-capacity head-room over the occupancy of ``scene.state``.
      validate: check the scene and the concrete parts of ``params`` and ``state`` (leaves
        that are traced, under `jax.grad` or `jax.jit`, cannot be checked and are skipped),
        and that a given dt is within ``dt_tolerance`` of the initial state's stability
        limit. Pass False to skip the host checks inside a loss evaluated many times.
      mesh: split the run over devices as `simulate` does (a `jax.sharding.Mesh` with one
        ``"space"`` axis, or a device count; `jaxsph.run.slab_rollout`). The slab bounds and
        every device's rows are sized from ``scene.state`` as `simulate` sizes one frame
        interval; a slab that runs out sets `StatusFlag.NEIGHBOR_OVERFLOW` as the
        neighbour list does.

    Returns:
      A `Trajectory` with frames at steps save_every, 2·save_every, ..., n_steps.

    Raises:
      ConfigError: bad input (before the loop is traced).
    """
    neighbors = neighbors or NeighborConfig()
    n_steps = validate_count("n_steps", n_steps)
    if isinstance(save_every, bool) or int(save_every) != save_every or save_every < 1 or n_steps % save_every:
        raise ConfigError(f"save_every: must be a positive divisor of n_steps = {n_steps}, got {save_every!r}")
    if isinstance(capacity_factor, bool) or not isinstance(capacity_factor, (int, float)) or not (
            1.0 <= capacity_factor <= 100.0):
        raise ConfigError(f"capacity_factor: must be a number in [1, 100], got {capacity_factor!r}")
    if mesh is not None:
        check_split(scene, differentiable=True)
        if any(type(leaf).__name__ == "BatchTracer" for leaf in jax.tree_util.tree_leaves((params, state))):
            raise ConfigError("mesh: a rollout split over devices cannot run under jax.vmap (XLA:CPU crashes on the "
                              "batched shard_map); run the members in a loop, or sweep them on one device each")
    if validate:
        validate_scene(scene, neighbors=neighbors)
        if params is not None and not _traced(params):
            validate_params(params, scene.model, scene.model.dim)
        if state is not None and not _traced(state):
            validate_scene(scene.replace(state=state), neighbors=neighbors)
    # The neighbour list is allocated from the scene's concrete state even when rollout is
    # traced (under jit or grad), so that its capacity is a Python int.
    with jax.ensure_compile_time_eval():
        sim = make_simulation(scene, dataclasses.replace(neighbors, capacity_multiplier=capacity_factor))
        host_state, host_params = sim.prepare(scene.state, scene.params)
        nbrs = sim.allocate(host_state.x) if mesh is None else None  # a split run sizes its own lists
    params = host_params if params is None else params
    params = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype=sim.dtype), params)
    if state is None:
        state = host_state
    else:  # the row blocks of the given kinds (none where they are traced)
        sim = dataclasses.replace(sim, blocks=None if sim.space.domain.zones else row_blocks(sim.model, state.kind))
    split = None if mesh is None else SplitRollout(scene, sim, mesh)
    if split is None:
        carry = sim.init(state, params, nbrs, differentiable=True)
    else:
        carry = split.init(state, params)
    limit = carry.dt_stable  # the first carry's status check found it
    if validate and not _traced((params.dt, params.dt_tolerance, limit)):
        given, tolerance = float(params.dt), float(params.dt_tolerance)
        if given > tolerance * float(limit):
            raise ConfigError(
                f"Params.dt: {given:.4g} s exceeds dt_tolerance = {tolerance:g} times the stability limit "
                f"{float(limit):.4g} s of the initial state; use a smaller dt (or 0 to take the limit)")
    if split is not None:
        return split.run(carry, params, n_steps, save_every, checkpoint)
    step = sim.step
    dt = fixed_or_stable(params, limit)

    def block(cr, _):
        cr, _ = jax.lax.scan(lambda c, _: (step(c, params, dt), None), cr, None, length=save_every)
        return cr, (cr.t, cr.state.x, cr.state.v, cr.state.rho)

    if checkpoint:
        block = jax.checkpoint(block)
    carry, (t, x, v, rho) = jax.lax.scan(block, carry, None, length=n_steps // save_every)
    return Trajectory(t=t, x=x, v=v, rho=rho, status=carry.status, final=carry.state)


def _traced(tree) -> bool:
    """Whether any leaf of ``tree`` is a tracer (inside `jit`, `grad` or `vmap`)."""
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(tree))
