"""Start-up channel flows between walls: plane Poiseuille and Couette, with their series solutions.

The channel is periodic along x and bounded by walls at y = 0 and y = L (the inner faces of
the wall layers); the fluid starts from rest. Series solutions of Morris, Fox & Zhu (1997):

Poiseuille (body force F along x):
    u(y, t) = F/(2ν) y (L − y) − Σ_{n≥0} 4FL²/(νπ³(2n+1)³) sin((2n+1)πy/L) e^{−(2n+1)²π²νt/L²}
Couette (upper wall moving at V):
    u(y, t) = V y/L + Σ_{n≥1} 2V/(nπ) (−1)ⁿ sin(nπy/L) e^{−n²π²νt/L²}

The defaults are Morris' parameters (L = 1 mm, ν = 1e-6 m²/s, ρ0 = 1000 kg/m³, F = 2e-4 m/s²
or V = 2.5e-5 m/s, Re = 0.025); with them ν t/L² equals t in seconds, as in the reference
table ``jaxsph/data/poiseuille_morris1997_transient.csv``.
"""

from __future__ import annotations

import math

import numpy as np

from jaxsph import eos as eos_lib
from jaxsph.errors import ConfigError
from jaxsph.model import FLUID, WALL, Domain, Model, Params, State
from jaxsph.scene import Scene
from jaxsph.scenes._checks import checked
from jaxsph.scenes._lattice import lattice
from jaxsph.scenes._walls import wall_layers, wall_particles

__all__ = [
    "couette",
    "couette_velocity",
    "poiseuille",
    "poiseuille_reference_path",
    "poiseuille_velocity",
]


def poiseuille_reference_path() -> str:
    """Path of the packaged start-up table (u/u_max against y/L at five ν t/L² and steady)."""
    from importlib.resources import files

    return str(files("jaxsph") / "data" / "poiseuille_morris1997_transient.csv")


def poiseuille_velocity(y, t, force, nu, length, terms: int = 200):
    """Series solution u(y, t) of start-up Poiseuille flow (NumPy, any shape of y)."""
    y = np.asarray(y, dtype=float)
    u = force / (2.0 * nu) * y * (length - y)
    for n in range(terms):
        k = 2 * n + 1
        u = u - 4.0 * force * length**2 / (nu * math.pi**3 * k**3) * np.sin(k * math.pi * y / length) * math.exp(
            -(k**2) * math.pi**2 * nu * t / length**2
        )
    return u


def couette_velocity(y, t, wall_speed, nu, length, terms: int = 200):
    """Series solution u(y, t) of start-up Couette flow, upper wall at y = L moving at V."""
    y = np.asarray(y, dtype=float)
    u = wall_speed * y / length
    for n in range(1, terms + 1):
        u = u + 2.0 * wall_speed / (n * math.pi) * (-1) ** n * np.sin(n * math.pi * y / length) * math.exp(
            -(n**2) * math.pi**2 * nu * t / length**2
        )
    return u


def _channel(name, ny, length, nu, rho0, c0, force, wall_speed, model, h_over_dx, dtype):
    if int(ny) != ny or ny < 4:
        raise ConfigError(f"{name}: ny must be an integer >= 4, got {ny!r}")
    for arg, value in (("length", length), ("nu", nu), ("rho0", rho0)):
        if not value > 0:
            raise ConfigError(f"{name}: {arg} must be > 0, got {value!r}")
    if model.dim != 2:
        raise ConfigError(f"{name}: the channel is 2D, got model.dim = {model.dim}")
    if model.walls == "none":
        raise ConfigError(f"{name}: the channel needs walls, got model.walls = 'none'")
    dx = length / ny
    h = h_over_dx * dx
    layers = wall_layers(h, dx)
    # Periodic length: enough cells for jax-md's cell list (3 cut-offs of h·1.4) and more.
    nx = max(12, int(math.ceil(3.0 * 1.4 * h / dx)) + 2)
    width = nx * dx
    fluid = lattice((0.0, 0.0), (width, length), dx)
    walls, side = wall_particles((0.0, 0.0), (width, length), dx, layers, [(False, False), (True, True)])
    x = np.concatenate([fluid, walls])
    v = np.zeros_like(x)
    v[len(fluid):, 0] = np.where(side == 3, wall_speed, 0.0)
    kind = np.concatenate([np.full(len(fluid), FLUID), np.full(len(walls), WALL)]).astype(np.int32)
    params = Params(
        h=h, rho0=rho0, stiffness=eos_lib.stiffness_for_sound_speed(model.eos, c0, rho0), exponent=7.0,
        nu=nu, gravity=np.array([force, 0.0]),
    )
    rho = np.full(len(x), rho0)
    state = State(
        x=x.astype(dtype), v=v.astype(dtype), rho=rho.astype(dtype), m=np.full(len(x), rho0 * dx * dx, dtype),
        kind=kind,
    )
    domain = Domain(lower=(0.0, 0.0), upper=(width, length), periodic=(True, False))
    return state, params, domain, dict(dx=dx, length=length, nu=nu, layers=layers)


def _default_model(gravity):
    return Model(
        dim=2, kernel="cubic_spline", density="summation", eos="linear", viscosity="morris", walls="no_slip",
        gravity=gravity,
    )


@checked(counts={"ny": 4}, positive=("length", "nu", "rho0", "force", "mach", "h_over_dx"))
def poiseuille(
    ny: int = 10,
    *,
    length: float = 1.0e-3,
    nu: float = 1.0e-6,
    rho0: float = 1000.0,
    force: float = 2.0e-4,
    mach: float = 0.1,
    model: Model | None = None,
    h_over_dx: float = 2.0,
    dtype=np.float32,
) -> Scene:
    """Start-up plane Poiseuille flow driven by a body force (Morris, Fox & Zhu 1997).

    Args:
      ny: particles across the channel (dx = L/ny).
      length: channel width L (m); nu: kinematic viscosity (m²/s); rho0: density (kg/m³).
      force: body force per unit mass F along x (m/s²); u_max = F L²/(8ν).
      mach: u_max/c0, the artificial sound speed's Mach number.
      model: the `Model`; default the cubic spline with h = 2·dx, summation density, linear
        EOS, Morris viscosity, no-slip Adami walls and the body force as gravity: at ny = 10
        it is within 0.8 % of u_max of the series at every time (tests/test_walls.py);
        Wendland C2 with h = 3·dx needs ny = 20 for 1.3 %.
      h_over_dx: support radius in units of dx.
      dtype: working dtype.

    Returns:
      A `Scene`; ``meta["exact_velocity"](y, t)`` is the series solution, ``meta["u_max"]``
      its steady maximum.
    """
    model = model or _default_model(True)
    if not model.gravity:
        raise ConfigError("poiseuille: the body force needs model.gravity = True")
    u_max = force * length**2 / (8.0 * nu)
    state, params, domain, meta = _channel(
        "poiseuille", ny, length, nu, rho0, u_max / mach, force, 0.0, model, h_over_dx, dtype
    )
    meta.update(
        name="poiseuille", u_max=u_max, force=force, c0=u_max / mach,
        exact_velocity=lambda y, t: poiseuille_velocity(y, t, force, nu, length),
    )
    return Scene(state=state, model=model, params=params, domain=domain, meta=meta)


@checked(counts={"ny": 4}, positive=("length", "nu", "rho0", "wall_speed", "mach", "h_over_dx"))
def couette(
    ny: int = 10,
    *,
    length: float = 1.0e-3,
    nu: float = 1.0e-6,
    rho0: float = 1000.0,
    wall_speed: float = 2.5e-5,
    mach: float = 0.1,
    model: Model | None = None,
    h_over_dx: float = 2.0,
    dtype=np.float32,
) -> Scene:
    """Start-up Couette flow: the wall at y = L moves at ``wall_speed`` along x from t = 0.

    Arguments as in `poiseuille` (no body force); ``meta["exact_velocity"](y, t)`` is the
    series solution and ``meta["u_max"]`` = ``wall_speed``.
    """
    model = model or _default_model(False)
    state, params, domain, meta = _channel(
        "couette", ny, length, nu, rho0, wall_speed / mach, 0.0, wall_speed, model, h_over_dx, dtype
    )
    meta.update(
        name="couette", u_max=wall_speed, wall_speed=wall_speed, c0=wall_speed / mach,
        exact_velocity=lambda y, t: couette_velocity(y, t, wall_speed, nu, length),
    )
    return Scene(state=state, model=model, params=params, domain=domain, meta=meta)
