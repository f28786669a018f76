"""The zone step of open boundaries: what happens to the buffers after each step of the scheme.

`make_zone_step` builds it for a domain's zones (`jaxsph.zones`, which describes them and
their geometry): the buffers drift, take their values from the fluid, particles move
between kinds at the faces, and the inflow lanes are refilled from the free slots.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxsph.kinds import FLUID, INFLOW, OUTFLOW, PAD
from jaxsph.pairs import clamped, gather, gather_vector
from jaxsph.zones import (REFILL_GAP, buffer_mask, buffer_rows, depth_behind, inflow_speed_at, inflow_velocity,
                          lane_index, park_positions)

__all__ = ["make_zone_step"]


def make_zone_step(model, space, kernel, equation):
    """``zone_step(state, idx, crossed, params, t, dt) -> (state, crossed, dry)`` for the
    zones of ``space.domain`` (None without zones), run after the scheme's step to the time
    ``t`` = t_n + dt: it drifts the buffers, sets their values, moves particles between kinds
    and refills the inflow lanes (see the module docstring). ``idx`` is the neighbour list of
    the new positions; ``crossed`` ``[Z]`` the mass through each zone's face so far; ``dry`` is
    True when a refill found no free slot, or the buffers hold more particles than
    `buffer_rows`. ``kernel``: the Model's `kernels.Kernel`; ``equation``: its `eos.Equation`
    (an outflow's density from ``Params.p_out``).

    The Shepard pass reads the buffer's rows only (gathered, at most `buffer_rows` of them),
    and the refill, with its search for free slots, runs only at a refill event."""
    domain = space.domain
    zones = domain.zones
    if not zones:
        return None
    parking = next((z for z in zones if z.park_rows > 0), None)

    def shepard(x, v, rho, kind, depth, idx, h):
        """Over the buffer's rows: the Shepard averages of ρ and v over the fluid neighbours
        and the same buffer's neighbours nearer the face, and whether a row has any."""
        n = x.shape[0]
        cap = min(buffer_rows(zones, domain), n)
        rows = jnp.nonzero(buffer_mask(kind), size=cap, fill_value=n)[0]
        real = rows < n
        at = clamped(rows, n)
        idx_rows = jnp.where(real[:, None], idx[at], n)
        dx = space.pair_displacement(x, idx_rows, x[at])
        r2 = dx.dot(dx)
        in_list = idx_rows < n
        near = in_list & (r2 < h * h)
        r = jnp.sqrt(jnp.where(near, r2, h * h))
        nearer = (gather(depth, idx_rows) < depth[at][:, None]) & (gather(kind, idx_rows) == kind[at][:, None])
        w = jnp.where(near, kernel.w(r, h), 0.0) * (gather(kind == FLUID, idx_rows) | nearer)
        sum_w = jnp.sum(w, axis=1)
        seen = sum_w > 0
        inv = jnp.where(seen, 1.0 / jnp.where(seen, sum_w, 1.0), 0.0)
        rho_f = jnp.sum(w * gather(rho, idx_rows), axis=1) * inv
        v_f = (gather_vector(v, idx_rows) * w).sum() * inv[:, None]
        place = jnp.where(real, rows, n)  # rows past the buffer's particles are dropped
        seen_all = jnp.zeros(n, bool).at[place].set(seen, mode="drop")
        rho_all = rho.at[place].set(rho_f, mode="drop")
        v_all = v.at[place].set(v_f, mode="drop")
        overflow = jnp.sum(buffer_mask(kind), dtype=jnp.int32) > cap
        return rho_all, v_all, seen_all, overflow

    def refill(x, v, rho, m, kind, spawn, shift):
        """The event: each lane's new particle into a free slot; the other free slots parked."""
        n = x.shape[0]
        free = kind == PAD
        slots = jnp.nonzero(free, size=n, fill_value=n)[0]
        rank = jnp.cumsum(spawn.astype(jnp.int32)) - 1
        n_free = jnp.sum(free, dtype=jnp.int32)
        dry = jnp.sum(spawn, dtype=jnp.int32) > n_free
        target = jnp.where(spawn & (rank < n_free), slots[jnp.clip(rank, 0, n - 1)], n)
        x = x.at[target].set(x + shift, mode="drop")
        v = v.at[target].set(v, mode="drop")
        rho = rho.at[target].set(rho, mode="drop")
        m = m.at[target].set(m, mode="drop")
        kind = kind.at[target].set(INFLOW, mode="drop")
        if parking is not None:
            free = kind == PAD
            park = park_positions(parking, jnp.cumsum(free.astype(jnp.int32)) - 1, domain, x.dtype)
            x = jnp.where(free[:, None], park, x)
        return x, v, rho, m, kind, dry

    def zone_step(state, idx, crossed, params, t, dt):
        x, v, rho, m, kind = state.x, state.v, state.rho, state.m, state.kind
        dtype = x.dtype
        depths = [depth_behind(z, x, domain) for z in zones]
        member = [((kind == (INFLOW if z.kind == "inflow" else OUTFLOW)) & (d > -z.spacing)
                   & (d <= z.reach)) for z, d in zip(zones, depths)]
        # Drift: an inflow with its velocity at mid-step, an outflow with its own.
        for z, own in zip(zones, member):
            if z.kind == "inflow":
                u_mid = inflow_velocity(z, x, t - 0.5 * dt, params, domain)
                x = jnp.where(own[:, None], x + dt * u_mid, x)
            else:
                x = jnp.where(own[:, None], x + dt * v, x)
        x = space.wrap(x)
        # Shepard averages at the drifted positions over the fluid neighbours and the
        # neighbours of the particle's own buffer nearer the face, so that the values the
        # fluid gives the buffer's first layers are carried on to the deeper ones.
        depth = jnp.full(x.shape[0], jnp.inf, dtype)
        for z, own in zip(zones, member):
            depth = jnp.where(own, depth_behind(z, x, domain), depth)
        rho_f, v_f, seen, overflow = shepard(x, v, rho, kind, depth, idx, params.h)
        rho_out = {}  # per outflow zone: the density of its pressure
        for i, (z, own) in enumerate(zip(zones, member)):
            if z.kind == "inflow":
                v = jnp.where(own[:, None], inflow_velocity(z, x, t, params, domain), v)
                rho = jnp.where(own & seen, rho_f, rho)
            else:
                v = jnp.where((own & seen)[:, None], v_f, v)
                p_b = params.p_out + jnp.zeros((), dtype)
                if z.condition == "characteristic":
                    # The fluid's mean outward speed over a band of the buffer's depth before the
                    # face (the buffer's own Shepard values are smoothed across the lanes, and its
                    # slow lanes empty sooner, which biases their mean). The drift moved only the
                    # buffers, so the fluid's depths from before it hold.
                    band = (kind == FLUID) & (depths[i] > -z.depth) & (depths[i] <= 0)
                    weight = jnp.where(band, m, 0.0)
                    outward = -z.direction * v[:, z.axis]
                    mean = jnp.sum(weight * outward) / jnp.maximum(jnp.sum(weight), jnp.finfo(dtype).tiny)
                    c0 = equation.sound_speed(params.rho0, params)
                    p_b = p_b + params.rho0 * c0 * (mean - inflow_speed_at(z, zones, domain, t, params))
                rho_out[i] = equation.density(p_b, params)
                rho = jnp.where(own, rho_out[i], rho)
        # Moves between kinds at the faces.
        depths = [depth_behind(z, x, domain) for z in zones]
        new_kind = kind
        flux = []
        for i, (z, own, d) in enumerate(zip(zones, member, depths)):
            if z.kind == "inflow":
                entered = own & (d <= 0)
                back = (kind == FLUID) & (d > 0)
                new_kind = jnp.where(entered, FLUID, jnp.where(back, INFLOW, new_kind))
                flux.append(jnp.sum(jnp.where(entered, m, 0.0)) - jnp.sum(jnp.where(back, m, 0.0)))
            else:
                left = (kind == FLUID) & (d > 0)
                back = own & (d <= 0)
                spent = own & (d > z.depth)
                new_kind = jnp.where(left, OUTFLOW, jnp.where(back, FLUID, jnp.where(spent, PAD, new_kind)))
                rho = jnp.where(left, rho_out[i], rho)
                m = jnp.where(spent, 0.0, m)
                v = jnp.where(spent[:, None], 0.0, v)
                rho = jnp.where(spent, params.rho0, rho)
                flux.append(jnp.sum(jnp.where(left, m, 0.0)) - jnp.sum(jnp.where(back, m, 0.0)))
        kind = new_kind.astype(state.kind.dtype)
        crossed = crossed + jnp.stack(flux).astype(crossed.dtype)

        # Refill the inflow lanes together, once some lane's gap reaches REFILL_GAP spacings.
        spawn = jnp.zeros(x.shape[0], bool)
        event = jnp.zeros((), bool)
        shift = jnp.zeros_like(x)
        for z, d in zip(zones, depths):
            if z.kind != "inflow":
                continue
            lane, lanes = lane_index(z, x, domain)
            own = (kind == INFLOW) & (d > -z.spacing) & (d <= z.reach)
            back = jax.ops.segment_max(jnp.where(own, d, -jnp.inf), lane, num_segments=lanes)
            gap = z.depth - back
            filled = jnp.isfinite(back)
            event = event | jnp.any(filled & (gap >= REFILL_GAP * z.spacing))
            needs = filled & (gap >= z.spacing * (1.0 - 1e-3))
            last = own & (d == back[lane]) & needs[lane]
            spawn = spawn | last
            shift = shift.at[:, z.axis].set(jnp.where(last, -z.direction * z.spacing, shift[:, z.axis]))
        x, v, rho, m, kind, dry = jax.lax.cond(
            event, refill, lambda x, v, rho, m, kind, spawn, shift: (x, v, rho, m, kind, jnp.zeros((), bool)),
            x, v, rho, m, kind, spawn, shift)
        dry = dry | overflow
        return state.replace(x=x, v=v, rho=rho, m=m, kind=kind), crossed, dry

    return zone_step
