"""Channels with open ends: an inflow zone upstream, an outflow zone downstream (`jaxsph.zones`).

- `open_channel`: plane Poiseuille flow between walls at y = 0 and y = H, fed by a parabolic
  inflow and drained at p = 0; it starts from the steady solution
  u(y) = 4 U y (H − y)/H², p(x) = 8 μ U (L − x)/H² (U the largest speed) and should keep it.
  In 3D (``dim=3``) the plates are periodic across z, of width W.
- `cylinder_channel`: the 2D benchmark of Schäfer & Turek (1996), a cylinder of diameter
  D = 0.1 at (0.2, 0.2) in a channel 2.2 × 0.41, parabolic inflow of largest speed U_max,
  ν = 1e-3, ρ = 1: case 2D-1 (U_max = 0.3, Re = U_mean D/ν = 20, steady) and 2D-2
  (U_max = 1.5, Re = 100, a vortex street). Its reference values are in ``meta``;
  ``meta["drag_lift"](result)`` gives c_D and c_L per frame from the force on the cylinder's
  wall particles (`jaxsph.probes.body_force`), c = 2 F/(ρ U_mean² D).

Both place the inflow buffer, several layers deep, behind x = 0 and the outflow buffer behind
x = L, the walls along the whole length (buffers included), and a pool of free slots parked
behind the inflow (``spare`` of them).
"""

from __future__ import annotations

import math

import numpy as np

from jaxsph import eos as eos_lib
from jaxsph.errors import ConfigError
from jaxsph.kinds import FLUID, INFLOW, OUTFLOW, PAD, WALL
from jaxsph.model import Domain, Model, Params, State
from jaxsph.neighbors import SKIN
from jaxsph.scene import Scene
from jaxsph.scenes._checks import checked
from jaxsph.scenes._lattice import lattice
from jaxsph.scenes._walls import wall_layers, wall_particles
from jaxsph.zones import OUTFLOW_CONDITIONS, Zone, park_positions

__all__ = ["SCHAEFER_TUREK", "cylinder_channel", "open_channel"]

SCHAEFER_TUREK = {
    "2D-1": dict(u_max=0.3, reynolds=20.0, c_d=5.5795, c_l=0.010619, delta_p=0.11752),
    "2D-2": dict(u_max=1.5, reynolds=100.0, strouhal=(0.295, 0.305), c_d_max=(3.22, 3.24), c_l_max=(0.99, 1.01)),
}
"""Schäfer & Turek (1996), Table 3 (2D-1: the mean of the reference interval's bounds is
quoted; c_D in [5.57, 5.59], c_L in [0.0104, 0.0110], Δp in [0.1172, 0.1176])."""

BACKGROUND = {"2D-1": 0.0, "2D-2": 2.0}
"""`cylinder_channel`'s background pressure per case, in units of ρ U_max² (see its docstring)."""


def _open_model(shifting=False):
    return Model(
        dim=2, kernel="cubic_spline", density="continuity", eos="linear", viscosity="morris", walls="no_slip",
        density_diffusion=True, particle_shifting=shifting,
    )


def _open_box(length, height, dx, h, spare, solid=None, width=None, outflow="pressure"):
    """Fluid on the lattice of [0, length] × [0, height] (× [0, width], periodic, in 3D; less
    the points ``solid(x)`` marks), the inflow and outflow buffers, the walls along y (over
    the buffers and the parking rows), the parked pool of ``spare`` free slots, and the
    `Domain` with its zones."""
    layers = wall_layers(h, dx)
    depth = (layers + 2) * dx
    across = () if width is None else (width,)  # the periodic z extent, in 3D
    dim = 2 + len(across)
    lanes = int(round(height / dx)) * int(np.prod([round(w / dx) for w in across]))
    park_rows = max(1, int(math.ceil(spare / lanes)))
    inflow = Zone("inflow", axis=0, side=0, depth=depth, spacing=dx, profile="parabolic", park_rows=park_rows)
    outlet = Zone("outflow", axis=0, side=1, depth=depth, spacing=dx, condition=outflow)
    zero = (0.0,) * len(across)
    domain = Domain(lower=(0.0, 0.0) + zero, upper=(length, height) + across,
                    periodic=(False, False) + (True,) * len(across), zones=(inflow, outlet))
    fluid = lattice((0.0, 0.0) + zero, (length, height) + across, dx)
    body = np.zeros((0, dim))
    if solid is not None:
        inside, body = solid(fluid)
        fluid = fluid[~inside]
    buffer_in = lattice((-depth, 0.0) + zero, (0.0, height) + across, dx)
    buffer_out = lattice((length, 0.0) + zero, (length + depth, height) + across, dx)
    far = max(inflow.reach, outlet.reach)
    walls, _ = wall_particles((-far, 0.0) + zero, (length + far, height) + across, dx, layers,
                              [(False, False), (True, True)] + [(False, False)] * len(across))
    pool = park_positions(inflow, np.arange(park_rows * lanes), domain, np.float64, xp=np)
    parts = [(fluid, FLUID), (buffer_in, INFLOW), (buffer_out, OUTFLOW), (walls, WALL), (body, WALL), (pool, PAD)]
    x = np.concatenate([p for p, _ in parts])
    kind = np.concatenate([np.full(len(p), k) for p, k in parts]).astype(np.int32)
    m = np.where(kind == PAD, 0.0, dx**dim)  # scaled by ρ0 by the caller
    first_body = len(fluid) + len(buffer_in) + len(buffer_out) + len(walls)
    body_mask = np.zeros(len(x), bool)
    body_mask[first_body:first_body + len(body)] = True
    return x, kind, m, domain, body_mask, dict(layers=layers, zone_depth=depth, spare=park_rows * lanes)


def _state(x, kind, m, rho0, velocity, pressure, model, params, dtype):
    v = np.zeros_like(x)
    moving = (kind == FLUID) | (kind == INFLOW) | (kind == OUTFLOW)
    v[moving, 0] = velocity(x[moving, 1])
    rho = np.full(len(x), rho0)
    p = pressure(x[moving, 0])
    rho[moving] = np.asarray(eos_lib.density_from_pressure(model.eos, p, params))
    return State(x=x.astype(dtype), v=v.astype(dtype), rho=rho.astype(dtype), m=(m * rho0).astype(dtype),
                 kind=kind)


def _parabola(u_max, height):
    """u(y) = 4 U y (H − y)/H², the channel's profile."""
    return lambda y: 4.0 * u_max * np.asarray(y) * (height - np.asarray(y)) / height**2


def _spare(spare, columns, ny, length, height, dx, t_ramp, layers_across=1):
    """The pool: ``spare``, or by default ``columns`` columns of the channel and, for a start
    from rest (the fluid compresses before the outflow drains), 3 % of the channel
    (``layers_across``: the lattice's layers across a 3D channel's width)."""
    return spare or layers_across * (columns * ny + (int(0.03 * length * height / dx**2) if t_ramp > 0 else 0))


def _check_outflow(name, outflow):
    if outflow not in OUTFLOW_CONDITIONS:
        raise ConfigError(f"{name}: outflow must be one of {list(OUTFLOW_CONDITIONS)}, got {outflow!r}")


def _check_model(name, model, dims=(2,)):
    if model.dim not in dims:
        raise ConfigError(f"{name}: the channel is {' or '.join(f'{d}D' for d in dims)}, got model.dim = {model.dim}")
    if model.walls == "none":
        raise ConfigError(f"{name}: the channel needs walls, got model.walls = 'none'")
    if model.density == "summation":
        raise ConfigError(f"{name}: open boundaries need a continuity density, got model.density = 'summation'")


@checked(counts={"ny": 4}, positive=("height", "length", "u_max", "reynolds", "rho0", "mach", "h_over_dx", "width"),
         nonnegative=("spare", "t_ramp"))
def open_channel(
    ny: int = 10,
    *,
    t_ramp: float = 0.0,
    height: float = 1.0,
    length: float = 2.0,
    u_max: float = 1.0,
    reynolds: float = 10.0,
    rho0: float = 1000.0,
    mach: float = 0.1,
    spare: int = 0,
    model: Model | None = None,
    h_over_dx: float = 2.0,
    dim: int = 2,
    width: float | None = None,
    outflow: str = "pressure",
    dtype=np.float32,
) -> Scene:
    """Plane Poiseuille flow through an open channel, from its steady solution.

    Args:
      ny: particles across the channel (dx = height/ny).
      height: H; length: L (a whole number of spacings; m).
      u_max: the largest speed U (the inflow's, ``Params.u_in``); reynolds: U_mean H/ν with
        U_mean = 2U/3 (sets ν).
      rho0: density; mach: U/c0.
      spare: free slots to park behind the inflow (0: 4 columns of the channel, and 3 % of
        the channel for a start from rest).
      t_ramp: 0 starts from the steady solution; a positive value starts the fluid at rest
        and p = 0, the inflow rising over t_ramp (``Params.t_ramp``).
      model: default WCSPH with continuity density and δ-SPH, a linear EOS, Morris
        viscosity and no-slip walls.
      h_over_dx: support radius in units of dx.
      dim: 2, or 3 for plates periodic across z (the default model then in 3D).
      width: the 3D channel's periodic width W (a whole number of spacings, more than twice
        the default neighbour list's reach h·(1 + skin); None: three support radii).
      outflow: the outflow zone's condition (`zones.Zone.condition`): ``"pressure"`` or
        ``"characteristic"`` (waves leave through it).
      dtype: working dtype.

    Returns:
      A `Scene`; ``meta["exact_velocity"](y)`` and ``meta["exact_pressure"](x)`` are the
      steady solution, ``meta["mass_flux"]`` its mass flux through the channel's cross
      section (ρ U_mean H, per unit depth in 2D; ρ U_mean H W in 3D).
    """
    if dim not in (2, 3):
        raise ConfigError(f"open_channel: dim must be 2 or 3, got {dim!r}")
    _check_outflow("open_channel", outflow)
    model = model or _open_model().replace(dim=dim)
    _check_model("open_channel", model, dims=(dim,))
    dx = height / ny
    if abs(length / dx - round(length / dx)) > 1e-6 * length / dx:
        raise ConfigError(f"open_channel: length ({length!r}) must be a whole number of spacings dx = {dx:.6g}")
    if dim == 2 and width is not None:
        raise ConfigError(f"open_channel: width is the 3D channel's (dim=3), got width = {width!r} with dim = 2")
    if dim == 3:
        width = 3.0 * h_over_dx * dx if width is None else width
        layers_across = width / dx
        cutoff = h_over_dx * dx * (1.0 + SKIN[3])  # the default neighbour list's reach
        if not (np.isfinite(layers_across) and abs(layers_across - round(layers_across)) <= 1e-6 * layers_across
                and width > 2.0 * cutoff):
            raise ConfigError(f"open_channel: width ({width!r}) must be a whole number of spacings dx = {dx:.6g} "
                              f"and more than twice the cut-off h·(1 + skin) = {cutoff:.6g}")
    h = h_over_dx * dx
    u_mean = 2.0 * u_max / 3.0
    nu = u_mean * height / reynolds
    c0 = u_max / mach
    params = Params(h=h, rho0=rho0, stiffness=eos_lib.stiffness_for_sound_speed(model.eos, c0, rho0), nu=nu,
                    u_in=u_max, u_ref=u_max, t_ramp=t_ramp)
    spare = _spare(spare, 4, ny, length, height, dx, t_ramp, 1 if width is None else int(round(layers_across)))
    x, kind, m, domain, _, meta = _open_box(length, height, dx, h, spare, width=width, outflow=outflow)
    gradient = 8.0 * rho0 * nu * u_max / height**2
    velocity = _parabola(u_max, height)

    def pressure(xs):
        return gradient * (length - np.asarray(xs))

    start = 0.0 if t_ramp > 0 else 1.0
    state = _state(x, kind, m, rho0, lambda y: start * velocity(y), lambda xs: start * pressure(xs), model, params,
                   dtype)
    meta.update(name="open_channel", dx=dx, nu=nu, c0=c0, u_max=u_max, u_mean=u_mean, reynolds=reynolds,
                length=length, height=height, width=width, exact_velocity=velocity, exact_pressure=pressure,
                mass_flux=rho0 * u_mean * height * (1.0 if width is None else width), pressure_gradient=gradient)
    return Scene(state=state, model=model, params=params, domain=domain, meta=meta)


def _circle(center, radius, dx, layers):
    """``solid(fluid) -> (inside, body)``: fluid points within ``radius`` + dx/4 of ``center``
    are removed; the body is rings of wall particles at radius − (j + ½) dx, about dx apart."""
    center = np.asarray(center, float)

    def solid(points):
        inside = np.linalg.norm(points - center, axis=1) < radius + 0.25 * dx
        rings = []
        for j in range(layers):
            r = radius - (j + 0.5) * dx
            if r <= 0.25 * dx:
                rings.append(center[None, :])
                break
            count = max(int(round(2.0 * math.pi * r / dx)), 3)
            angle = (np.arange(count) + 0.5 * (j % 2)) * 2.0 * math.pi / count
            rings.append(center + r * np.stack([np.cos(angle), np.sin(angle)], axis=1))
        return inside, np.concatenate(rings)

    return solid


@checked(counts={"ny": 8}, positive=("u_max", "rho0", "mach", "h_over_dx"),
         nonnegative=("spare", "t_ramp", "background"))
def cylinder_channel(
    ny: int = 41,
    *,
    case: str = "2D-1",
    u_max: float | None = None,
    t_ramp: float = 0.0,
    background: float | None = None,
    nu: float = 1.0e-3,
    rho0: float = 1.0,
    mach: float = 0.1,
    spare: int = 0,
    model: Model | None = None,
    h_over_dx: float = 2.0,
    outflow: str = "pressure",
    dtype=np.float32,
) -> Scene:
    """Schäfer & Turek's flow past a cylinder in a channel (see the module docstring).

    Args:
      ny: particles across the channel's 0.41 (dx = 0.41/ny; D/dx = 0.1/dx).
      case: ``"2D-1"`` (Re = 20) or ``"2D-2"`` (Re = 100): the inflow's U_max and the
        reference values in ``meta``.
      u_max: the inflow's largest speed (``Params.u_in``); None takes the case's.
      t_ramp: 0 starts the fluid with the channel's parabolic profile; a positive value
        starts it at rest, the inflow rising over t_ramp (``Params.t_ramp``).
      background: a background pressure in units of ρ U_max² (``Params.p_background``, and
        the outflow's ``Params.p_out``); None takes the case's: 0 for 2D-1, since the
        transport velocity keeps the wake's particles apart where its pressure is negative,
        and 2 for 2D-2, whose wake without one opens voids until the run stops on the
        time-step guard.
      nu: kinematic viscosity; rho0: density; mach: U_max/c0.
      spare: free slots parked behind the inflow (0: 8 columns of the channel, and 3 % of
        the channel for a start from rest).
      model: default as `open_channel`'s with the transport velocity of Adami et al. (2013)
        at ``Params.p_transport`` = ρ c0² (with plain WCSPH the wake clumps and opens voids;
        δ⁺ shifting with a background pressure measured c_D 5–18 % high and twice as noisy).
      h_over_dx: support radius in units of dx.
      outflow: the outflow zone's condition (`zones.Zone.condition`): ``"pressure"`` or
        ``"characteristic"``.
      dtype: working dtype.

    Returns:
      A `Scene` that starts from the channel's parabolic profile (the cylinder's wake forms
      within a few D/U_mean); ``meta``: ``case``, ``reference`` (the case's values),
      ``u_mean`` (2/3 U_max), ``diameter``, ``center``, ``body`` (the cylinder's particles,
      a mask ``[n]``), ``drag_lift(result)`` → ``(c_D, c_L)`` per frame (``drag_lift(sweep,
      member=b)`` for a member of a `SweepResult`),
      ``pressure_difference(result)`` → Δp between the front and back points per frame.
    """
    if case not in SCHAEFER_TUREK:
        raise ConfigError(f"cylinder_channel: case must be one of {sorted(SCHAEFER_TUREK)}, got {case!r}")
    model = model or _open_model().replace(transport_velocity=True)
    _check_model("cylinder_channel", model)
    _check_outflow("cylinder_channel", outflow)
    reference = SCHAEFER_TUREK[case]
    u_max = reference["u_max"] if u_max is None else float(u_max)
    if background is None:
        background = BACKGROUND[case]
    height, length, diameter, center = 0.41, 2.2, 0.1, (0.2, 0.2)
    dx = height / ny
    length = round(length / dx) * dx  # the channel's length to a whole number of spacings
    h = h_over_dx * dx
    c0 = u_max / mach
    p_background = background * rho0 * u_max**2
    params = Params(h=h, rho0=rho0, stiffness=eos_lib.stiffness_for_sound_speed(model.eos, c0, rho0), nu=nu,
                    u_in=u_max, u_ref=u_max, t_ramp=t_ramp, p_background=p_background, p_out=p_background,
                    p_transport=rho0 * c0**2)
    layers = wall_layers(h, dx)
    spare = _spare(spare, 8, ny, length, height, dx, t_ramp)
    x, kind, m, domain, body, meta = _open_box(length, height, dx, h, spare,
                                               solid=_circle(center, 0.5 * diameter, dx, layers), outflow=outflow)

    profile = _parabola(u_max, height)
    start = 0.0 if t_ramp > 0 else 1.0
    state = _state(x, kind, m, rho0, lambda y: start * profile(y), lambda xs: np.full_like(xs, p_background), model, params, dtype)
    u_mean = 2.0 * u_max / 3.0
    scene = Scene(state=state, model=model, params=params, domain=domain)

    def drag_lift(result, member=None):
        from jaxsph.probes import body_force

        force = body_force(scene, result, body, member=member)
        scale = 0.5 * rho0 * u_mean**2 * diameter
        return force[:, 0] / scale, force[:, 1] / scale

    def pressure_difference(result):
        """p(front) − p(back) per frame: the Shepard-interpolated fluid pressure at the
        cylinder's points (0.15, 0.2) and (0.25, 0.2)."""
        from jaxsph.kernels import get_kernel
        from jaxsph.probes import frame_state, wall_pressure

        points = np.array([[center[0] - 0.5 * diameter, center[1]], [center[0] + 0.5 * diameter, center[1]]])
        kernel = get_kernel(model.kernel, model.dim)
        out = []
        for k in range(len(result.frames.t)):
            s_k = frame_state(result, k)
            p = wall_pressure(points, s_k.x, s_k.m, s_k.rho, result.frames.p[k], s_k.kind, kernel, h)
            out.append(float(p[0] - p[1]))
        return np.asarray(out)

    meta.update(name="cylinder_channel", case=case, reference=dict(reference), dx=dx, nu=nu, c0=c0, u_max=u_max,
                u_mean=u_mean, reynolds=u_mean * diameter / nu, diameter=diameter, center=center, length=length,
                height=height, body=body, drag_lift=drag_lift, pressure_difference=pressure_difference,
                p_background=p_background)
    return scene.replace(meta=meta)
