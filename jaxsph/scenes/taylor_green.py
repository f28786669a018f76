"""Taylor–Green vortex in a periodic unit box, with its exact solution.

u = −U e^{bt} cos(2πx) sin(2πy),  v = U e^{bt} sin(2πx) cos(2πy),
p = −(ρ0 U²/4) e^{2bt} (cos 4πx + cos 4πy),  b = −8π²/Re  (U = L = 1, ν = U L/Re),

so the velocity decays as exp(−8π²t/Re) and the kinetic energy as exp(−16π²t/Re)
(reference table: ``jaxsph/data/tgv2d_re100_analytic_decay.csv``). In 3D the same field is
extruded along z (w = 0), which is still an exact solution of the Navier–Stokes equations.

The particles start on a lattice with one mass each (m = ρ0 dx^d), the exact velocity and,
under a continuity density, the exact pressure, carried in ρ through the inverse EOS.
Summation density recomputes ρ from the masses, so that start has uniform density and the
pressure field builds up from zero in the first acoustic times.
"""

from __future__ import annotations

import math

import numpy as np

from jaxsph import eos as eos_lib
from jaxsph.errors import ConfigError
from jaxsph.model import FLUID, Domain, Model, Params, State
from jaxsph.scene import Scene
from jaxsph.scenes._checks import checked
from jaxsph.scenes._lattice import lattice

__all__ = ["taylor_green", "taylor_green_pressure", "taylor_green_reference_path", "taylor_green_velocity",
           "velocity_error"]


def taylor_green_reference_path() -> str:
    """Path of the packaged decay table (t, u_max/U, E/E0, E per area) for Re = 100."""
    from importlib.resources import files

    return str(files("jaxsph") / "data" / "tgv2d_re100_analytic_decay.csv")


def taylor_green_velocity(x, t, reynolds, u0=1.0):
    """Exact velocity ``[n, d]`` at positions ``x`` ``[n, d]`` and time t (NumPy)."""
    x = np.asarray(x, dtype=float)
    b = -8.0 * math.pi**2 / reynolds
    decay = u0 * math.exp(b * t)
    v = np.zeros_like(x)
    v[:, 0] = -decay * np.cos(2 * math.pi * x[:, 0]) * np.sin(2 * math.pi * x[:, 1])
    v[:, 1] = decay * np.sin(2 * math.pi * x[:, 0]) * np.cos(2 * math.pi * x[:, 1])
    return v


def taylor_green_pressure(x, t, reynolds, rho0=1.0, u0=1.0):
    """Exact pressure ``[n]`` at positions ``x`` and time t (NumPy)."""
    x = np.asarray(x, dtype=float)
    b = -8.0 * math.pi**2 / reynolds
    return -0.25 * rho0 * u0**2 * math.exp(2 * b * t) * (
        np.cos(4 * math.pi * x[:, 0]) + np.cos(4 * math.pi * x[:, 1])
    )


def velocity_error(x, v, t, reynolds):
    """Relative L2 error of velocities ``v`` at positions ``x`` against the exact field."""
    exact = taylor_green_velocity(x, t, reynolds)
    return float(np.sqrt(np.sum((np.asarray(v) - exact) ** 2) / np.sum(exact**2)))


@checked(counts={"nx": 4}, positive=("reynolds", "c0", "h_over_dx"), nonnegative=("shift_coefficient",),
         fractions=("jitter",))
def taylor_green(
    nx: int = 50,
    reynolds: float = 100.0,
    dim: int = 2,
    *,
    model: Model | None = None,
    c0: float = 10.0,
    h_over_dx: float = 4.0,
    shift_coefficient: float = 2.0,
    jitter: float = 0.0,
    dtype=np.float32,
) -> Scene:
    """Periodic Taylor–Green vortex on an ``nx``^dim lattice (U = L = ρ0 = 1).

    Args:
      nx: particles per side (dx = 1/nx).
      reynolds: Re = U L/ν.
      dim: 2, or 3 for the 2D field extruded along z.
      model: the `Model`. The default is δ⁺-SPH (Sun et al. 2017): Wendland C2 with
        h = 4·dx, continuity density with δ-SPH diffusion and the fluid velocity's rate
        (``density_velocity="fluid"``), linear EOS, Morris viscosity normalised on the particle
        set (``viscosity="morris_normalised"``), leapfrog and the δ⁺ particle shifting.
        Without shifting the particles follow the Lagrangian lattice, which the stagnation
        points stretch by e^{2πt}; its kernel sums then err by 10 % at t = 0.1 and the flow
        turns to noise (see docs/architecture.md).
      c0: artificial sound speed (10 U keeps density variations near 1 %).
      h_over_dx: support radius in units of dx.
      shift_coefficient: A of the Fickian particle shifting (``particle_shifting="fickian"``).
      jitter: displace every particle of the lattice by up to ± ``jitter``·dx along each axis
        (uniform, a fixed seed), with the exact velocity and pressure at the displaced
        positions. A perfect lattice gives the δ⁺ shift nothing to act on: in float32 the
        rounding of the positions seeds the disorder it evens out, in float64 the lattice stays
        regular until it collapses at the stagnation points; 0.01 gives both precisions the
        same run.
      dtype: working dtype of the positions (float32 is the fast default).

    Returns:
      A `Scene`; ``meta`` has ``exact_velocity(x, t)``, ``kinetic_energy_ratio(t)``,
      ``velocity_error(x, v, t)``, ``dx``, ``reynolds``.

    Raises:
      ConfigError: nx < 4, reynolds <= 0, dim not 2 or 3, jitter outside [0, 1).
    """
    if int(nx) != nx or nx < 4:
        raise ConfigError(f"taylor_green: nx must be an integer >= 4, got {nx!r}")
    if not reynolds > 0:
        raise ConfigError(f"taylor_green: reynolds must be > 0, got {reynolds!r}")
    if dim not in (2, 3):
        raise ConfigError(f"taylor_green: dim must be 2 or 3, got {dim!r}")
    model = model or Model(
        dim=dim, kernel="wendland_c2", density="continuity", eos="linear", viscosity="morris_normalised",
        density_diffusion=True, particle_shifting="delta_plus", density_velocity="fluid",
    )
    if model.dim != dim:
        raise ConfigError(f"taylor_green: model.dim = {model.dim} but dim = {dim}")
    dx = 1.0 / nx
    rho0 = 1.0
    x = lattice(np.zeros(dim), np.ones(dim), dx)
    if jitter > 0:
        x = np.mod(x + np.random.default_rng(0).uniform(-jitter, jitter, x.shape) * dx, 1.0)
    v = taylor_green_velocity(x, 0.0, reynolds)
    params = Params(
        h=h_over_dx * dx, rho0=rho0, stiffness=eos_lib.stiffness_for_sound_speed(model.eos, c0, rho0),
        exponent=7.0, nu=1.0 / reynolds, alpha=0.0, gravity=np.zeros(dim), p_transport=rho0 * c0**2,
        shift_coefficient=shift_coefficient,
    )
    if model.eos == "ideal_gas":
        # p = kρ: shift so that ρ0 carries the mean pressure k ρ0.
        params = params.replace(p_background=-params.stiffness * rho0)
    rho = np.asarray(eos_lib.density_from_pressure(model.eos, taylor_green_pressure(x, 0.0, reynolds), params))
    m = np.full(len(x), rho0 * dx**dim)
    state = State(
        x=x.astype(dtype), v=v.astype(dtype), rho=rho.astype(dtype), m=m.astype(dtype),
        kind=np.full(len(x), FLUID, np.int32),
    )
    domain = Domain(lower=(0.0,) * dim, upper=(1.0,) * dim, periodic=(True,) * dim)
    meta = dict(
        name="taylor_green", dx=dx, reynolds=float(reynolds), u0=1.0, c0=c0,
        exact_velocity=lambda xs, t: taylor_green_velocity(xs, t, reynolds),
        kinetic_energy_ratio=lambda t: math.exp(-16.0 * math.pi**2 * t / reynolds),
        velocity_error=lambda xs, vs, t: velocity_error(xs, vs, t, reynolds),
    )
    return Scene(state=state, model=model, params=params, domain=domain, meta=meta)
