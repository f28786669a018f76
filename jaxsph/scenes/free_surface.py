"""Free-surface scenes under gravity: the hydrostatic tank and the dam break.

Both start from rest with the hydrostatic density ρ(y) = EOS⁻¹(ρ0 g (H − y)) in the fluid
(so the first steps do not launch a pressure wave) and one mass for every particle,
m = ρ0 dx^d: the pressure lives in ρ, none of it in the masses. Walls are layers of
particles (the Adami, Hu & Adams 2012 condition); the top is open, and a fluid particle that
leaves the box (through a wall or over the top) is reported as an escape.
"""

from __future__ import annotations

import math

import numpy as np

from jaxsph import eos as eos_lib
from jaxsph.errors import ConfigError
from jaxsph.model import FLUID, WALL, Domain, Model, Params, State
from jaxsph.scene import Scene
from jaxsph.scenes._checks import checked
from jaxsph.scenes._lattice import lattice, lattice_mass
from jaxsph.scenes._tables import read_table, table_path
from jaxsph.scenes._walls import wall_layers, wall_particles

__all__ = [
    "dam_break",
    "hydrostatic_reference_path",
    "hydrostatic_tank",
    "martin_moyce_front",
    "martin_moyce_reference_path",
]

G = 9.81


def martin_moyce_reference_path() -> str:
    """Path of the packaged surge-front table of Martin & Moyce (1952), n² = 2: T, Z."""
    return table_path("dambreak_martin_moyce_1952_surge_front_n2.csv")


def hydrostatic_reference_path() -> str:
    """Path of the packaged hydrostatic profile table (y/H, p/(ρgH), ρ/ρ0 for Tait γ = 7)."""
    return table_path("hydrostatic_tank_analytic.csv")


def martin_moyce_front():
    """The measured front: ``(T, Z)`` arrays, T = t·sqrt(2g/a), Z = x_front/a."""
    table = read_table("dambreak_martin_moyce_1952_surge_front_n2.csv")
    return table["T"], table["Z"]


def _tank(dim, dx, fluid_upper, box_upper, h, model, params, walled_top=False):
    """Fluid lattice in [0, fluid_upper], wall layers around [0, box_upper] (open top)."""
    layers = wall_layers(h, dx)
    up = dim - 1  # the vertical axis
    fluid = lattice(np.zeros(dim), fluid_upper, dx)
    walled = [(True, True)] * dim
    walled[up] = (True, walled_top)
    walls, _ = wall_particles(np.zeros(dim), box_upper, dx, layers, walled)
    x = np.concatenate([fluid, walls])
    kind = np.concatenate([np.full(len(fluid), FLUID), np.full(len(walls), WALL)]).astype(np.int32)
    depth = fluid_upper[up]
    p = np.where(kind == FLUID, params.rho0 * G * (depth - x[:, up]), 0.0)
    rho = np.asarray(eos_lib.density_from_pressure(model.eos, p, params), dtype=float)
    m = np.full(len(x), params.rho0 * dx**dim)
    return x, kind, rho, m, layers


def _free_surface_params(model, dim, h, c0, rho0, alpha, nu):
    gravity = np.zeros(dim)
    gravity[dim - 1] = -G
    return Params(
        h=h, rho0=rho0, stiffness=eos_lib.stiffness_for_sound_speed(model.eos, c0, rho0), exponent=7.0,
        alpha=alpha, nu=nu, gravity=gravity, delta=0.1,
    )


def _check_model(name, model, dim):
    if model.dim != dim:
        raise ConfigError(f"{name}: model.dim = {model.dim} but dim = {dim}")
    if not model.gravity:
        raise ConfigError(f"{name}: the scene needs gravity, got model.gravity = False")
    if model.walls == "none":
        raise ConfigError(f"{name}: the scene needs walls, got model.walls = 'none'")


def _free_surface_model(dim, kernel="cubic_spline"):
    return Model(
        dim=dim, kernel=kernel, density="continuity", eos="tait", viscosity="none",
        artificial_viscosity="monaghan", walls="no_slip", wall_suction=False, gravity=True,
        density_diffusion=True,
    )


def _dfsph_model(dim):
    """The free-surface scenes' DFSPH model: cubic spline (h = 2·dx, 8 neighbours inside h
    on the lattice in 2D against Wendland C2's 28 at 3·dx: each solver iteration is a pass
    over the pairs), summation density, Monaghan's artificial viscosity at the scene's c0
    and no-slip walls; the Tait EOS gives only the initial pressure."""
    return Model(dim=dim, kernel="cubic_spline", density="summation", eos="tait", viscosity="none",
                 artificial_viscosity="monaghan", walls="no_slip", gravity=True, scheme="dfsph")


def _scheme_model(name, scheme, model, dim, kernel):
    """The scene's Model: ``model`` if given (its scheme must be ``scheme``, when one is named),
    else the WCSPH or DFSPH default."""
    if scheme not in (None, "wcsph", "dfsph"):
        raise ConfigError(f"{name}: scheme must be 'wcsph' or 'dfsph', got {scheme!r}")
    if model is not None:
        if scheme is not None and model.scheme != scheme:
            raise ConfigError(f"{name}: scheme = {scheme!r} but model.scheme = {model.scheme!r}")
        return model
    return _dfsph_model(dim) if scheme == "dfsph" else _free_surface_model(dim, kernel)


def _dfsph_params(model, params, height):
    """DFSPH's step takes the free-fall speed sqrt(2 g H) as its floor of the flow speed
    (``Params.u_ref``), so that water at rest takes the steps the moving water will."""
    if model.scheme != "dfsph":
        return params
    return params.replace(u_ref=math.sqrt(2.0 * G * height))


def _masses(model, dim, dx, h, rho0, m):
    """DFSPH's masses: the lattice's summation density is ρ0 (`lattice_mass`); WCSPH's stay
    ρ0 dx^d."""
    if model.scheme != "dfsph":
        return m
    return np.full_like(m, lattice_mass(model.kernel, dim, dx, h, rho0))


@checked(counts={"nx": 4}, positive=("height", "width", "rho0", "h_over_dx"), nonnegative=("alpha",))
def hydrostatic_tank(
    nx: int = 20,
    dim: int = 2,
    *,
    height: float = 1.0,
    width: float = 1.0,
    rho0: float = 1000.0,
    alpha: float = 0.05,
    model: Model | None = None,
    h_over_dx: float = 2.0,
    dtype=np.float32,
    scheme: str | None = None,
) -> Scene:
    """Water at rest in a tank under gravity; the pressure should stay ρ0 g (H − y).

    Args:
      nx: particles across the depth H (dx = H/nx).
      dim: 2 or 3 (a square tank in 3D).
      height: water depth H (m); width: tank width (m); rho0: density (kg/m³).
      alpha: artificial viscosity, which damps the start-up waves.
      model: the `Model`; default cubic spline (h = 2·dx), continuity density with δ-SPH
        diffusion, Tait (γ = 7, c0 = 10 sqrt(2gH)), Monaghan artificial viscosity and no
        physical one, no-slip walls.
      h_over_dx: support radius in units of dx.
      dtype: working dtype.
      scheme: ``"dfsph"`` for the incompressible scheme's model (cubic spline, summation
        density, the same artificial viscosity, no-slip walls; masses from `lattice_mass`);
        ``"wcsph"`` or None for the default.

    Returns:
      A `Scene`; ``meta["exact_pressure"](y)`` = ρ0 g (H − y), ``meta["height"]``.
    """
    if int(nx) != nx or nx < 4:
        raise ConfigError(f"hydrostatic_tank: nx must be an integer >= 4, got {nx!r}")
    if dim not in (2, 3):
        raise ConfigError(f"hydrostatic_tank: dim must be 2 or 3, got {dim!r}")
    model = _scheme_model("hydrostatic_tank", scheme, model, dim, "cubic_spline")
    _check_model("hydrostatic_tank", model, dim)
    dx = height / nx
    h = h_over_dx * dx
    c0 = 10.0 * math.sqrt(2.0 * G * height)
    params = _dfsph_params(model, _free_surface_params(model, dim, h, c0, rho0, alpha, 0.0), height)
    fluid_upper = np.full(dim, width)
    fluid_upper[-1] = height
    box_upper = fluid_upper.copy()
    box_upper[-1] = 1.5 * height
    x, kind, rho, m, layers = _tank(dim, dx, fluid_upper, box_upper, h, model, params)
    m = _masses(model, dim, dx, h, rho0, m)
    state = State(
        x=x.astype(dtype), v=np.zeros_like(x, dtype=dtype), rho=rho.astype(dtype), m=m.astype(dtype), kind=kind,
    )
    domain = Domain(lower=(0.0,) * dim, upper=tuple(box_upper), periodic=(False,) * dim)
    meta = dict(
        name="hydrostatic_tank", dx=dx, height=height, width=width, c0=c0, layers=layers, g=G,
        exact_pressure=lambda y: rho0 * G * (height - np.asarray(y)),
    )
    return Scene(state=state, model=model, params=params, domain=domain, meta=meta)


@checked(positive=("dx", "column_width", "column_height", "tank_length", "tank_depth", "tank_height", "rho0",
                   "h_over_dx"), nonnegative=("alpha",))
def dam_break(
    dx: float | None = None,
    dim: int = 2,
    *,
    column_width: float = 1.0,
    column_height: float = 2.0,
    tank_length: float | None = None,
    tank_depth: float | None = None,
    tank_height: float | None = None,
    rho0: float = 1000.0,
    alpha: float | None = None,
    model: Model | None = None,
    h_over_dx: float | None = None,
    dtype=np.float32,
    scheme: str | None = None,
) -> Scene:
    """Collapse of a water column on a dry bed (Martin & Moyce 1952).

    The fluid fills [0, a] × [0, 2a] (a = ``column_width``), the inner faces of the left
    wall and of the floor at x = 0 and y = 0; the tank is ``tank_length`` = 4a long, so the
    front reaches the far wall near T = 3.3. In 3D the column is extruded along y over the
    tank depth (default a/2) between side walls, and z is vertical. The water is released at
    t = 0 with no gate and no time offset: T = t·sqrt(2g/a) compares directly with the
    measured front (``meta["reference_front"]``).

    Args:
      dx: particle spacing (default a/25, whose front stays within 0.15 of the measurement
        for T <= 2.5: max |ΔZ| = 0.135; finer runs move ahead of it, 0.17 at a/40, see
        docs/architecture.md).
      dim: 2 or 3.
      column_width, column_height: a and the column height (2a in the experiment).
      tank_length: tank length (default 4a); tank_depth: 3D tank depth (default a/2);
        tank_height: height of the walls (default twice the column; a wide column's runup
        on the far wall needs more). The top is open.
      rho0: density (kg/m³); alpha: Monaghan artificial viscosity α (default 0.05; with
        ``scheme="dfsph"`` 0.05·3dx/h, 0.075 at its h = 2·dx: the viscosity α c0 h/8 of
        the WCSPH default, Wendland C2 at h = 3·dx).
      model: the `Model`; default Wendland C2 (cubic spline in 3D), continuity density with
        δ-SPH diffusion (δ = 0.1), Tait (γ = 7, c0 = 10 sqrt(2 g H), about 10× the fastest
        front), Monaghan artificial viscosity (α = 0.05) and no physical viscosity (set
        ``viscosity="morris"`` and ``Params.nu`` to add one), no-slip Adami walls that push
        and never pull (``wall_suction=False``), leapfrog, adaptive time step.
      h_over_dx: support radius in units of dx (default 3 for Wendland C2, 2 otherwise: in
        3D, Wendland C2 at h = 3·dx needs about 390 neighbour slots per particle against 115).
      dtype: working dtype.
      scheme: ``"dfsph"`` for the incompressible scheme's model (cubic spline at h = 2·dx,
        summation density, the same artificial viscosity, no-slip walls; masses from
        `lattice_mass`); ``"wcsph"`` or None for the default.

    Returns:
      A `Scene`; ``meta`` has ``a``, ``time_scale`` sqrt(a/(2g)) (t = T·time_scale),
      ``reference_front`` (T, Z), ``dx``, and ``pressure_probes``: points ``[5, dim]`` on
      the far wall's face at heights 0.1, 0.2, ..., 0.5 × column_height (mid-depth in 3D),
      for `probes.wall_pressure`.
    """
    if dim not in (2, 3):
        raise ConfigError(f"dam_break: dim must be 2 or 3, got {dim!r}")
    a = float(column_width)
    if not a > 0 or not column_height > 0:
        raise ConfigError(f"dam_break: column sizes must be > 0, got {column_width!r}, {column_height!r}")
    dx = a / 25 if dx is None else float(dx)
    if not 0 < dx <= a / 4:
        raise ConfigError(f"dam_break: dx must be in (0, column_width/4], got {dx!r}")
    length = 4.0 * a if tank_length is None else float(tank_length)
    if length < a:
        raise ConfigError(f"dam_break: tank_length must be >= column_width, got {tank_length!r}")
    depth = 0.5 * a if tank_depth is None else float(tank_depth)
    top = 2.0 * column_height if tank_height is None else float(tank_height)
    if top < column_height:
        raise ConfigError(f"dam_break: tank_height must be >= column_height, got {tank_height!r}")
    model = _scheme_model("dam_break", scheme, model, dim, "wendland_c2" if dim == 2 else "cubic_spline")
    _check_model("dam_break", model, dim)
    if h_over_dx is None:
        h_over_dx = 3.0 if model.kernel == "wendland_c2" else 2.0
    h = h_over_dx * dx
    c0 = 10.0 * math.sqrt(2.0 * G * column_height)
    if alpha is None:
        alpha = 0.05 * (3.0 * dx / h if model.scheme == "dfsph" else 1.0)
    params = _dfsph_params(model, _free_surface_params(model, dim, h, c0, rho0, alpha, 0.0), column_height)
    if dim == 2:
        fluid_upper = np.array([a, column_height])
        box_upper = np.array([length, top])
    else:
        fluid_upper = np.array([a, depth, column_height])
        box_upper = np.array([length, depth, top])
    x, kind, rho, m, layers = _tank(dim, dx, fluid_upper, box_upper, h, model, params)
    m = _masses(model, dim, dx, h, rho0, m)
    state = State(
        x=x.astype(dtype), v=np.zeros_like(x, dtype=dtype), rho=rho.astype(dtype), m=m.astype(dtype), kind=kind,
    )
    domain = Domain(lower=(0.0,) * dim, upper=tuple(box_upper), periodic=(False,) * dim)
    time_scale = math.sqrt(a / (2.0 * G))
    heights = column_height * np.array([0.1, 0.2, 0.3, 0.4, 0.5])
    probes = np.zeros((len(heights), dim))
    probes[:, 0] = length
    probes[:, -1] = heights
    if dim == 3:
        probes[:, 1] = 0.5 * depth
    meta = dict(
        name="dam_break", dx=dx, a=a, column_height=column_height, tank_length=length, tank_height=top,
        c0=c0, layers=layers, g=G, time_scale=time_scale, reference_front=martin_moyce_front(),
        pressure_probes=probes,
    )
    return Scene(state=state, model=model, params=params, domain=domain, meta=meta)
