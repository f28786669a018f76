"""The loop carry and the status-checked step of a scheme.

A step advances the state with the `Scheme` the Model names (`jaxsph.schemes`: leapfrog or
symplectic-Euler WCSPH), runs the open boundaries' zone step (`jaxsph.zone_step`), retires the fluid particles that left a non-periodic domain
(`retire`), checks the new state and, on the first failure, keeps the old one (see
`status`). The scheme owns its part of the carry (`Carry.scheme`) and its dt limit.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import eos as eos_lib
from jaxsph.zone_step import make_zone_step
from jaxsph.kernels import get_kernel
from jaxsph.kinds import FLUID, PAD
from jaxsph.neighbors import to_box
from jaxsph.schemes import resolve
from jaxsph.status import FAILURE_MASK, StatusFlag

__all__ = ["Carry", "blank_carry", "first_carry", "make_step", "retire", "update_neighbors"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Carry:
    """Loop carry: the state, the scheme's own state (`jaxsph.schemes`: WCSPH's cached
    derivatives), neighbour list, clock, status, the
    stability limit of the state (the scheme's ``next_dt``, found by the step's status check;
    ``inf`` in a blank carry), the smallest and largest time step taken (``inf`` and 0
    before the first; kept by the run's chunk loop, `run.chunk.make_chunk`, not by the
    step), the number of fluid particles retired so far (`retire`), and the mass that
    crossed each open-boundary zone's face so far ``[Z]`` (`jaxsph.zones`; empty without
    zones)."""

    state: object
    scheme: object
    nbrs: object
    t: jax.Array
    step: jax.Array
    status: jax.Array
    fail_step: jax.Array
    fail_particle: jax.Array
    dt_stable: jax.Array
    dt_min: jax.Array
    dt_max: jax.Array
    retired: jax.Array
    crossed: jax.Array
    fail_value: jax.Array


def update_neighbors(space):
    """The list's own update: its skin check and, where it fires, a rebuild."""
    return lambda nbrs, x: nbrs.update(to_box(space, x))


def blank_carry(model, state, nbrs, zones: int = 0) -> Carry:
    """A carry at t = 0 with the scheme's blank state (host arrays, or tracers if ``state`` is
    traced), for a domain of ``zones`` open-boundary zones; `first_carry` turns it into the
    carry a run starts from."""
    dtype = state.x.dtype

    def full(shape, value=0, of=dtype):
        # Placed from the host: nothing is compiled for the constants.
        return jax.device_put(np.full(shape, value, of))

    return Carry(
        state=state, scheme=resolve(model).blank(model, state), nbrs=nbrs, t=full(()),
        step=full((), of=np.int32), status=full((), of=np.int32),
        fail_step=full((), -1, np.int32), fail_particle=full((), -1, np.int32),
        dt_stable=full((), np.inf), dt_min=full((), np.inf), dt_max=full(()), retired=full((), of=np.int32),
        crossed=full((zones,)), fail_value=full((), -np.inf),
    )


def first_carry(advance, blank: Carry, params, zero_dt) -> Carry:
    """The carry a run starts from: one step of dt = 0 from a `blank_carry`, step count 0.

    The drift and the kicks vanish, so the step evaluates the scheme at the initial state
    (density, accelerations, shift) and checks that state's status. ``advance(carry,
    params, dt)`` is the model's step, or a compiled loop that takes one step: `simulate`
    and `sweep` pass their compiled chunk, so no second program is compiled, and `rollout`
    passes the step itself, so gradients flow through the start.
    """
    carry = advance(blank, params, zero_dt)
    return dataclasses.replace(carry, step=jax.device_put(np.zeros(np.shape(carry.step), carry.step.dtype)))


def _or_and_first(a, b):
    return a[0] | b[0], jnp.minimum(a[1], b[1])


def retire(space, state, params, retired, owned=None, total=None):
    """Retire the fluid particles outside the domain's non-periodic bounds: each becomes
    `PAD` (no mass, velocity 0, density ρ0; only fluid particles move, so it stays where it
    crossed), so that no sum, no dt rule and no check sees it again.

    ``retired`` is the count retired before this step. Returns the new state, the count
    retired so far, and the mask ``[n]`` of this step's particles where the fraction of the
    fluid retired so far passes ``Params.max_retired`` (the particles `StatusFlag.ESCAPE`
    blames; all False below it). A scene periodic on every axis returns its state as it is.
    In a run split over devices (`jaxsph.run.slabs`) the counts are of the rows ``owned`` ``[n]``,
    summed over the mesh by ``total``.
    """
    fluid = state.kind == FLUID
    domain = space.domain
    if all(domain.periodic):
        return state, retired, jnp.zeros_like(fluid)
    lower = jnp.asarray(domain.lower, state.x.dtype)[None, :]
    upper = jnp.asarray(domain.upper, state.x.dtype)[None, :]
    outside = ((state.x < lower) | (state.x > upper)) & ~jnp.asarray(domain.periodic)[None, :]
    gone = fluid & jnp.any(outside, axis=-1)
    state = state.replace(
        kind=jnp.where(gone, PAD, state.kind).astype(state.kind.dtype),
        m=jnp.where(gone, 0.0, state.m).astype(state.m.dtype),
        v=jnp.where(gone[:, None], 0.0, state.v).astype(state.v.dtype),
        rho=jnp.where(gone, params.rho0, state.rho).astype(state.rho.dtype),
    )
    owned = True if owned is None else owned
    total = total or (lambda a: a)
    retired = retired + total(jnp.sum(gone & owned, dtype=jnp.int32))
    left = total(jnp.sum((state.kind == FLUID) & owned, dtype=jnp.int32))
    fraction = retired.astype(state.x.dtype) / jnp.maximum(retired + left, 1).astype(state.x.dtype)
    return state, retired, gone & (fraction > params.max_retired)


def _check(model, scheme, state, own, nbrs, params, dt, escaped, dry, part=None, owned=None):
    """Status bits of a new state, the first particle to blame (-1 if none), the state's
    stability limit and the value the scheme's own check measured (−inf without one); ``escaped`` ``[n]`` marks the particles whose retirement passed
    ``Params.max_retired`` (`StatusFlag.ESCAPE`); ``dry``: an inflow found no free slot
    (`StatusFlag.POOL`; False without zones). With ``part`` (`jaxsph.run.slabs`) only the rows
    ``owned`` by this device are checked, and the bits, the particle (a global index) and
    the limit are the mesh's."""
    if part is not None:
        state = state.replace(kind=jnp.where(owned, state.kind, PAD).astype(state.kind.dtype))
    fluid = state.kind == FLUID
    real = state.kind != PAD
    finite = (
        jnp.all(jnp.isfinite(state.x), axis=-1)
        & jnp.all(jnp.isfinite(state.v), axis=-1)
        & jnp.isfinite(state.rho)
    )
    bad_finite = real & ~finite
    rho_ratio = state.rho / params.rho0
    bad_density = fluid & ((rho_ratio < params.rho_min_ratio) | (rho_ratio > params.rho_max_ratio))
    bad_escape = escaped
    def limit_of(rule):
        if part is None:
            return rule(model, params, state, own)
        return part.mesh_dt(lambda s, o: rule(model, params, s, o), state, own)

    limit = limit_of(scheme.next_dt)
    stable = limit if scheme.stable_limit is None else limit_of(scheme.stable_limit)
    too_big = dt > params.dt_tolerance * stable

    # One pass over the particles for the status bits and the first particle to blame
    # (a reduction with two outputs; `neighbors.slot_sums`).
    codes = (jnp.where(bad_finite, int(StatusFlag.NONFINITE), 0)
             | jnp.where(bad_density, int(StatusFlag.DENSITY), 0)
             | jnp.where(bad_escape, int(StatusFlag.ESCAPE), 0)).astype(jnp.int32)
    n = codes.shape[0]
    index = jnp.where(codes != 0, jnp.arange(n, dtype=jnp.int32), n)
    found, first = jax.lax.reduce((codes, index), (jnp.int32(0), jnp.int32(n)), _or_and_first, (0,))
    if part is not None:
        found, first = part.bits(found), part.first(codes != 0, nbrs)
        n = part.size
    bits = (
        found
        | jnp.where(too_big, int(StatusFlag.TIMESTEP), 0)
        | jnp.where(nbrs.did_buffer_overflow, int(StatusFlag.NEIGHBOR_OVERFLOW), 0)
    )
    if dry is not None:
        bits = bits | jnp.where(dry, int(StatusFlag.POOL), 0)
    if part is not None:
        bits = part.bits(bits)
    bits = bits.astype(jnp.int32)
    particle = jnp.where(first < n, first, -1).astype(jnp.int32)
    value = jnp.full((), -jnp.inf, state.x.dtype)  # none (−inf, not nan: equal to itself across processes)
    if scheme.check is not None:
        own_bits, own_particle, own_value = scheme.check(own, params)
        particle = jnp.where((particle < 0) & (own_bits != 0), own_particle, particle).astype(jnp.int32)
        value = jnp.where(own_bits != 0, own_value, value).astype(state.x.dtype)
        bits = bits | own_bits
    return bits, particle, limit, value


def make_step(model, space, neighbor_update=None, blocks=None, part=None):
    """``step(carry, params, dt) -> carry``: one status-checked step of the Model's scheme.

    ``neighbor_update(nbrs, x) -> nbrs`` defaults to jax-md's update (`update_neighbors`);
    batched runs pass one that rebuilds every member's list together. ``blocks``: the static
    `rhs.RowBlocks` of the scene (or None). ``part``: the device's part of a run split over
    a mesh (`jaxsph.run.slab_part.Part`): its ``before(carry)`` moves particles between devices and
    fills the halo before the scheme steps, and the checks are the mesh's.
    """
    scheme = resolve(model)
    update = neighbor_update or update_neighbors(space)
    advance = (scheme.make_advance(model, space, blocks, update) if part is None
               else scheme.make_advance(model, space, blocks, update, part=part))
    zone_step = make_zone_step(model, space, get_kernel(model.kernel, model.dim), eos_lib.equation(model.eos))

    def step(carry, params, dt, active=True):
        """One step; with ``active`` False the carry is returned unchanged (batched loops run
        every member for the longest member's step count and hold the finished ones)."""
        if part is not None:
            carry = part.before(carry, params, dt)
        state, own, nbrs = advance(carry.scheme, carry.state, carry.nbrs, params, dt)
        crossed, dry = carry.crossed, None
        if zone_step is not None:
            state, crossed, dry = zone_step(state, nbrs.idx, carry.crossed, params, carry.t + dt, dt)
        owned = None if part is None else part.owned(nbrs)
        state, retired, escaped = retire(space, state, params, carry.retired, owned, part and part.total)
        bits, particle, limit, value = _check(model, scheme, state, own, nbrs, params, dt, escaped, dry, part, owned)
        bits = jnp.where(active, bits, 0)
        proposed = dataclasses.replace(
            carry, state=state, scheme=own, nbrs=nbrs,
            t=carry.t + dt, step=carry.step + 1, dt_stable=limit.astype(carry.dt_stable.dtype), retired=retired,
            crossed=crossed,
        )
        frozen = (carry.status != 0) | ~jnp.asarray(active)
        stop = frozen | (bits != 0)
        # The neighbour list is not frozen: it stays valid for whichever positions are kept
        # (the host never continues a failed run, and reruns an overflowed chunk from its start),
        # and selecting its [n, k] index array every step would cost as much as a force term.
        new = jax.tree_util.tree_map(
            lambda old, upd: jnp.where(stop, old, upd),
            dataclasses.replace(carry, nbrs=None), dataclasses.replace(proposed, nbrs=None),
        )
        # A blank carry's limit (inf) is not kept: a failed first step (dt = 0) checked the
        # positions the carry holds, so its limit is theirs.
        blank = jnp.isinf(carry.dt_stable)
        new = dataclasses.replace(new, nbrs=proposed.nbrs,
                                  dt_stable=jnp.where(blank, proposed.dt_stable, new.dt_stable))
        first = ~frozen & ((bits & FAILURE_MASK) != 0)
        return dataclasses.replace(
            new,
            status=carry.status | jnp.where(frozen, 0, bits),
            fail_step=jnp.where(first, carry.step, carry.fail_step),
            fail_particle=jnp.where(first, particle, carry.fail_particle),
            fail_value=jnp.where(first, value, carry.fail_value).astype(carry.fail_value.dtype),
        )

    return step
