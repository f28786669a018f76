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

Only fluid particles are integrated by the scheme; the zone step (`zone_step.make_zone_step`, after the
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

import jax.numpy as jnp
import numpy as np

from jaxsph.errors import ConfigError
from jaxsph.kinds import INFLOW, OUTFLOW

__all__ = ["OUTFLOW_CONDITIONS", "PROFILES", "REFILL_GAP", "ZONE_KINDS", "Zone", "buffer_mask", "buffer_rows",
           "check_zones", "depth_behind", "face_area", "inflow_speed_at", "inflow_velocity", "lane_index",
           "park_positions", "profile_factor", "profile_mean", "ramp"]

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


def lane_index(zone: Zone, x, domain):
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
