"""Open boundaries: inflow and outflow zones whose buffer particles come and go under `jit`.

A `Zone` is a buffer of particles behind one face of the domain (``Domain.zones``), several
layers deep (at least the support radius plus two spacings), on the fluid's lattice:

- **inflow** (`kinds.INFLOW`): the velocity is prescribed, u = ``Params.u_in`` times the
  zone's profile across the face (``"uniform"``, or ``"parabolic"``: 4 s (1 − s) over each
  transverse axis that is not periodic, u_in its largest value) times the start-up ramp
  (½(1 − cos(π t / ``Params.t_ramp``)) until t_ramp), pointing into the domain; the density is extrapolated
  from the fluid (the Shepard average of the fluid neighbours' densities: zeroth order, so
  the face sees no pressure gradient from the buffer; a deeper particle averages over the
  fluid and its buffer's particles nearer the face, so the values reach the whole buffer).
  A buffer particle that crosses the face becomes fluid; a fluid particle that flows back
  across it rejoins the buffer. The buffer moves in rigid lanes (one per transverse lattice
  position); a lane whose last particle is a spacing or more from the buffer's back gets a
  new particle one spacing behind it, in a free slot (`kinds.PAD`).
- **outflow** (`kinds.OUTFLOW`): the pressure is prescribed (``Params.p_out``: the density
  of that pressure under the Model's EOS; with ``condition="characteristic"`` p_out plus
  ρ0 c0 times the mean outward speed of the fluid before the face less the inflows', so
  that waves leave instead of reflecting) and the velocity extrapolated from the fluid (the
  Shepard average of the fluid neighbours' and its buffer's nearer particles' velocities;
  a particle with neither keeps its own). A fluid particle that crosses the face joins the
  buffer, a buffer particle that comes back rejoins the fluid, and one that leaves the
  buffer's back frees its slot.

Only fluid particles are integrated by the scheme; the zone step (`make_zone_step`, after the
scheme's step) drifts the buffers with their own velocities, sets their values and moves
particles between kinds. New particles jump into place, which makes the neighbour list
rebuild; so that the list is not rebuilt every step, the lanes are refilled together, in one
event, once some lane's gap reaches 1.5 spacings (the buffer's depth keeps a full support of
particles before the face until a gap of 2). At the same event the free slots are parked on a
lattice behind the zone with ``park_rows`` > 0, so that they never pile up. The mass that
crossed each zone's face (into the domain for an inflow, out of it for an outflow) is summed
in the carry (`integrators.Carry.crossed`, per frame `Result.zone_mass`). A refill that finds
no free slot, or buffers of more particles than the zone step reads (`buffer_rows`), set
`StatusFlag.POOL`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph.errors import ConfigError
from jaxsph.kinds import FLUID, INFLOW, OUTFLOW, PAD

__all__ = ["OUTFLOW_CONDITIONS", "PROFILES", "ZONE_KINDS", "Zone", "buffer_mask", "depth_behind", "face_area",
           "inflow_speed_at", "inflow_velocity", "make_zone_step", "park_positions", "profile_mean"]

ZONE_KINDS = ("inflow", "outflow")
PROFILES = ("uniform", "parabolic")
OUTFLOW_CONDITIONS = ("pressure", "characteristic")
REFILL_GAP = 1.5
"""A lane refill event happens once some lane's gap at the buffer's back reaches this many spacings."""


@dataclasses.dataclass(frozen=True)
class Zone:
    """A buffer behind one face of the domain (static, hashable; see the module docstring).

    Attributes:
      kind: ``"inflow"`` or ``"outflow"``.
      axis: the axis the flow crosses (not periodic).
      side: 0 for the domain's lower face on that axis, 1 for its upper face.
      depth: the buffer's depth behind the face (m): at least the support radius plus two
        spacings, so that the fluid at the face always sees a full support of buffer.
      spacing: the lattice spacing of the buffer's particles (the fluid's dx).
      profile: the inflow's velocity profile across the face, ``"uniform"`` or
        ``"parabolic"`` (an outflow has none: ``"uniform"``).
      park_rows: rows of the lattice behind this zone's buffer on which the free slots are
        parked (0: none here). One zone of a scene with zones parks them.
      condition: an outflow's pressure: ``"pressure"``, p = ``Params.p_out``; or
        ``"characteristic"``, p = p_out + ρ0 c0 (ū − ū_in), with ū the mean outward speed of
        the fluid over a band of the buffer's depth before the face and ū_in the inflows'
        mean speed carried to this face (their flux over its area): a wave that reaches the face leaves through it instead of
        being reflected (the upstream-running characteristic is held at its steady value),
        while the mean pressure stays p_out. Needs an inflow zone.
    """

    kind: str
    axis: int
    side: int
    depth: float
    spacing: float
    profile: str = "uniform"
    park_rows: int = 0
    condition: str = "pressure"

    def __post_init__(self):
        if self.kind not in ZONE_KINDS:
            raise ConfigError(f"Zone.kind: unknown kind {self.kind!r}; valid kinds are {list(ZONE_KINDS)}")
        if self.condition not in OUTFLOW_CONDITIONS:
            raise ConfigError(f"Zone.condition: unknown condition {self.condition!r}; valid conditions are "
                              f"{list(OUTFLOW_CONDITIONS)}")
        if self.kind == "inflow" and self.condition != "pressure":
            raise ConfigError(f"Zone.condition: an inflow prescribes its velocity, it takes no outflow condition "
                              f"(got {self.condition!r})")
        if self.profile not in PROFILES:
            raise ConfigError(f"Zone.profile: unknown profile {self.profile!r}; valid profiles are {list(PROFILES)}")
        if self.kind == "outflow" and self.profile != "uniform":
            raise ConfigError(f"Zone.profile: an outflow's velocity is extrapolated, it takes no profile "
                              f"(got {self.profile!r})")
        for name in ("axis", "side", "park_rows"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ConfigError(f"Zone.{name}: must be an integer >= 0, got {value!r}")
        if self.side not in (0, 1):
            raise ConfigError(f"Zone.side: 0 (the lower face) or 1 (the upper face), got {self.side!r}")
        for name in ("depth", "spacing"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float, np.floating)) and np.isfinite(value) and value > 0):
                raise ConfigError(f"Zone.{name}: must be a finite number > 0, got {value!r}")
        object.__setattr__(self, "axis", int(self.axis))
        object.__setattr__(self, "side", int(self.side))
        object.__setattr__(self, "park_rows", int(self.park_rows))
        object.__setattr__(self, "depth", float(self.depth))
        object.__setattr__(self, "spacing", float(self.spacing))

    @property
    def direction(self) -> float:
        """+1 where the domain lies towards +axis from the face (the lower face), else −1."""
        return 1.0 if self.side == 0 else -1.0

    @property
    def reach(self) -> float:
        """How far behind the face its particles may be: the buffer, a spacing beyond it (an
        outflow particle about to free its slot) and the parking rows."""
        return self.depth + self.spacing * (1 + self.park_rows)


def check_zones(zones, lower, upper, periodic) -> tuple:
    """``zones`` as a tuple of `Zone`, or a ConfigError (for `model.Domain`)."""
    zones = tuple(zones)
    faces = set()
    for i, zone in enumerate(zones):
        if not isinstance(zone, Zone):
            raise ConfigError(f"Domain.zones[{i}]: must be a jaxsph.zones.Zone, got {zone!r}")
        if zone.axis >= len(lower):
            raise ConfigError(f"Domain.zones[{i}]: axis {zone.axis} does not exist in a {len(lower)}-D domain")
        if periodic[zone.axis]:
            raise ConfigError(f"Domain.zones[{i}]: axis {zone.axis} is periodic; a zone needs an open axis")
        if (zone.axis, zone.side) in faces:
            raise ConfigError(f"Domain.zones[{i}]: a second zone on the face (axis {zone.axis}, side {zone.side})")
        faces.add((zone.axis, zone.side))
        for b in range(len(lower)):
            if b != zone.axis:
                lanes = (upper[b] - lower[b]) / zone.spacing
                if abs(lanes - round(lanes)) > 1e-6 * max(lanes, 1.0):
                    raise ConfigError(f"Domain.zones[{i}]: the domain's width on axis {b} "
                                      f"({upper[b] - lower[b]:.6g}) is not a whole number of spacings "
                                      f"({zone.spacing:.6g}); the lanes must tile the face")
    if sum(z.park_rows > 0 for z in zones) > 1:
        raise ConfigError("Domain.zones: at most one zone parks the free slots (park_rows > 0)")
    if any(z.condition == "characteristic" for z in zones) and not any(z.kind == "inflow" for z in zones):
        raise ConfigError("Domain.zones: a characteristic outflow takes its reference speed from the inflows, "
                          "and there is none")
    return zones


def depth_behind(zone: Zone, x, domain):
    """How far behind the zone's face each position lies ``[n]`` (negative inside the domain)."""
    a = zone.axis
    if zone.side == 0:
        return domain.lower[a] - x[:, a]
    return x[:, a] - domain.upper[a]


def buffer_mask(kind):
    """True for the particles of the buffers (INFLOW or OUTFLOW) ``[n]``."""
    return (kind == INFLOW) | (kind == OUTFLOW)


def _transverse(zone: Zone, domain):
    return [b for b in range(domain.dim) if b != zone.axis]


def _lanes(zone: Zone, x, domain):
    """The lane of each position ``[n]`` (int32) and the number of lanes (static)."""
    lane = jnp.zeros(x.shape[0], jnp.int32)
    count = 1
    for b in _transverse(zone, domain):
        width = domain.upper[b] - domain.lower[b]
        cells = int(round(width / zone.spacing))
        j = jnp.clip(jnp.floor((x[:, b] - domain.lower[b]) / zone.spacing), 0, cells - 1).astype(jnp.int32)
        lane = lane * cells + j
        count *= cells
    return lane, count


def profile_factor(zone: Zone, x, domain):
    """The profile across the face at positions ``x`` ``[n]`` (1 for uniform)."""
    factor = jnp.ones(x.shape[0], x.dtype)
    if zone.profile == "parabolic":
        for b in _transverse(zone, domain):
            if domain.periodic[b]:
                continue  # no walls across a periodic axis, so no profile across it
            s = (x[:, b] - domain.lower[b]) / (domain.upper[b] - domain.lower[b])
            factor = factor * 4.0 * s * (1.0 - s)
    return factor


def face_area(zone: Zone, domain) -> float:
    """The zone's face: the product of the domain's widths across it (a length in 2D)."""
    return float(np.prod([domain.upper[b] - domain.lower[b] for b in _transverse(zone, domain)]))


def profile_mean(zone: Zone, domain) -> float:
    """The mean over the face of `profile_factor` (2/3 per walled axis for a parabola)."""
    if zone.profile == "uniform":
        return 1.0
    return (2.0 / 3.0) ** sum(not domain.periodic[b] for b in _transverse(zone, domain))


def inflow_speed_at(zone: Zone, zones, domain, t, params):
    """The mean outward speed that carries the inflows' volume flux through ``zone``'s face."""
    flux = sum(params.u_in * ramp(t, params) * profile_mean(z, domain) * face_area(z, domain)
               for z in zones if z.kind == "inflow")
    return flux / face_area(zone, domain)


def ramp(t, params):
    """The start-up ramp of the inflow speed: ½(1 − cos(π t / t_ramp)) until t_ramp, then 1."""
    t_ramp = params.t_ramp
    safe = jnp.where(t_ramp > 0, t_ramp, 1.0)
    rising = 0.5 * (1.0 - jnp.cos(jnp.pi * jnp.minimum(t / safe, 1.0)))
    return jnp.where(t_ramp > 0, rising, 1.0)


def inflow_velocity(zone: Zone, x, t, params, domain):
    """The prescribed inflow velocity at positions ``x`` and time ``t`` ``[n, d]``."""
    speed = params.u_in * ramp(t, params) * profile_factor(zone, x, domain)
    return jnp.zeros_like(x).at[:, zone.axis].set(zone.direction * speed)


def park_positions(zone: Zone, rank, domain, dtype, xp=jnp):
    """Parking positions ``[n, d]`` of the free slots of ranks ``rank`` ``[n]``: a lattice of
    ``park_rows`` rows behind the zone's buffer, lane by lane (ranks past its capacity wrap).
    ``xp``: the array module (``jax.numpy`` in the step, ``numpy`` for a scene)."""
    widths = [(b, int(round((domain.upper[b] - domain.lower[b]) / zone.spacing))) for b in _transverse(zone, domain)]
    lanes = int(np.prod([cells for _, cells in widths]))
    rank = rank % (lanes * zone.park_rows)
    row = rank // lanes
    lane = rank % lanes
    face = domain.lower[zone.axis] if zone.side == 0 else domain.upper[zone.axis]
    columns = {zone.axis: face - zone.direction * (zone.depth + zone.spacing * (1.5 + row.astype(dtype)))}
    for b, cells in reversed(widths):
        columns[b] = domain.lower[b] + ((lane % cells).astype(dtype) + 0.5) * zone.spacing
        lane = lane // cells
    return xp.stack([xp.asarray(columns[b], dtype) for b in range(domain.dim)], axis=1)


def buffer_rows(zones, domain) -> int:
    """The rows the zone step's Shepard pass reads (static): every inflow buffer particle
    (whole lanes of depth/spacing + 2 particles) and three times as many outflow buffer
    particles (fluid that crowds into the outflow). More buffer particles than this set
    `StatusFlag.POOL`."""
    rows = 0
    for z in zones:
        lanes = 1
        for b in _transverse(z, domain):
            lanes *= int(round((domain.upper[b] - domain.lower[b]) / z.spacing))
        rows += lanes * (int(np.ceil(z.depth / z.spacing)) + 2) * (1 if z.kind == "inflow" else 3)
    return rows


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
    from jaxsph.pairs import clamped, gather, gather_vector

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
                    # slow lanes empty sooner, which biases their mean).
                    ahead = depth_behind(z, x, domain)
                    band = (kind == FLUID) & (ahead > -z.depth) & (ahead <= 0)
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
            lane, lanes = _lanes(z, x, domain)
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
