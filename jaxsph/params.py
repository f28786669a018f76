"""Traced parameters: `Params`, every number of a run that a user may sweep or differentiate.

A pytree of float leaves, so that `vmap` and `grad` over it never recompile (`jaxsph.model`
holds the static `Model`, the `State` and the `Domain`, and re-exports `Params`).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import numpy as np

__all__ = ["Params", "as_device", "pytree_dataclass"]


def pytree_dataclass(cls):
    """Freeze ``cls`` and register it as a pytree whose fields are all children."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    jax.tree_util.register_dataclass(cls, data_fields=names, meta_fields=[])
    cls.replace = lambda self, **changes: dataclasses.replace(self, **changes)
    return cls


@pytree_dataclass
class Params:
    """Every number of a run that a user may sweep or differentiate (a pytree of floats).

    Lengths are in metres, times in seconds, SI units throughout.

    Attributes:
      h: kernel support radius (W = 0 for r >= h); default resolution h = 2·dx.
      dt: time step; 0 means "choose it from the stability limits" (see `jaxsph.timestep`).
      cfl: acoustic Courant number C in dt <= C·h/(c + |v|max) (h the support radius).
      cfl_viscous: coefficient of the viscous limit dt <= cfl_viscous·h²/ν (0.03125 is
        Morris et al.'s 0.125 h_s²/ν with the smoothing length h_s = h/2).
      cfl_force: coefficient of the body-force limit dt <= cfl_force·sqrt(h/|a|max).
      rho0: reference density.
      stiffness: k of the ideal-gas and linear EOS, k1 of Tait (Pa).
      exponent: Tait exponent k2 (γ, 7 for water).
      p_background: constant added to the EOS pressure (Pa).
      p_transport: background pressure of the transport velocity (Pa; Adami et al. 2013 use
        ρ0 c0²), used when ``Model.transport_velocity``.
      shift_coefficient: A of Fickian particle shifting (``particle_shifting="fickian"``).
      u_ref: reference speed U of the δ⁺-SPH shifting (Ma = U/c0, Sun et al. 2017: the
        largest speed the flow is expected to reach); 0 takes the largest particle speed of
        each step instead, which is not differentiable where two particles tie for it. Also
        the floor of the flow speed in DFSPH's time step (``cfl_velocity``).
      alpha, beta: artificial-viscosity coefficients (``monaghan``, ``simplified``).
      nu: kinematic viscosity ν (m²/s) for ``morris``, ``morris_normalised`` and ``laplacian``.
      eps: regulariser ε in r² + ε h².
      gravity: body force per unit mass, ``[dim]`` (m/s²), used when ``Model.gravity``.
      rho_min_ratio, rho_max_ratio: fluid density outside [ratio·rho0] flags DENSITY.
      delta: δ of the density diffusion (``Model.density_diffusion``; 0.1 is usual).
      sigma: surface-tension coefficient σ (N/m) of ``csf``, or κ of ``cohesion``.
      dt_tolerance: a step whose dt exceeds dt_tolerance × the stability limit of the current
        state stops the run with `StatusFlag.TIMESTEP` (see `jaxsph.timestep`); ``inf``
        lets a run go on past the limit, to see where and how a method fails.
      max_retired: the fraction of the fluid particles that may leave a non-periodic domain.
        A fluid particle that leaves it is retired (it becomes `PAD`: no mass, density ρ0,
        frozen where it crossed; `Result.retired` counts them) and the run goes on; once
        more than this fraction of the fluid has left, the run stops with
        `StatusFlag.ESCAPE`. 0 stops it at the first.
      u_in: the inflow speed of open boundaries (`jaxsph.zones`; m/s): the uniform speed, or
        the largest of a parabolic profile.
      t_ramp: the inflow's start-up time (s): its speed rises as ½(1 − cos(π t/t_ramp))
        until then; 0 starts it at full speed.
      p_out: the pressure an outflow zone prescribes (Pa, as the EOS gives it).
      cfl_velocity: the Courant number of ``Model(scheme="dfsph")`` on the flow speed:
        dt <= cfl_velocity·h / max(|v|max, u_ref, sqrt(|g| h)) (0.1 of h = 2·dx is
        SPlisHSPlasH's 0.2 of a particle diameter).
      solver_tolerance: the DFSPH density solve's tolerance: the mean over the fluid of the
        compression left, max(ρ* − ρ0, 0)/ρ0 (1e-4 is SPlisHSPlasH's 0.01 %).
      divergence_tolerance: the divergence solve's: the mean of max(Dρ/Dt, 0)·dt/ρ0.
      min_iterations, max_iterations: each solve's iteration bounds (whole numbers); a
        density solve that reaches ``max_iterations`` above its tolerance stops the run
        with `StatusFlag.SOLVER`.
      relaxation: the Jacobi iterations' ω, in (0, 1].
      warm_start: the fraction of the last step's pressure each solve starts from, in [0, 1].
    """

    h: Any = 0.04
    dt: Any = 0.0
    cfl: Any = 0.125
    cfl_viscous: Any = 0.03125
    cfl_force: Any = 0.25
    rho0: Any = 1000.0
    stiffness: Any = 1.0e5
    exponent: Any = 7.0
    p_background: Any = 0.0
    p_transport: Any = 0.0
    shift_coefficient: Any = 2.0
    u_ref: Any = 0.0
    alpha: Any = 0.0
    beta: Any = 0.0
    nu: Any = 0.0
    eps: Any = 0.0001
    gravity: Any = 0.0
    rho_min_ratio: Any = 0.1
    rho_max_ratio: Any = 10.0
    delta: Any = 0.1
    sigma: Any = 0.0
    dt_tolerance: Any = 1.5
    max_retired: Any = 0.01
    u_in: Any = 0.0
    t_ramp: Any = 0.0
    p_out: Any = 0.0
    cfl_velocity: Any = 0.1
    solver_tolerance: Any = 1e-4
    divergence_tolerance: Any = 1e-3
    min_iterations: Any = 2.0
    max_iterations: Any = 100.0
    relaxation: Any = 1.0
    warm_start: Any = 0.5

    def astype(self, dtype) -> Params:
        """All leaves as ``dtype`` arrays (the working dtype of the positions), by `as_device`."""
        return jax.tree_util.tree_map(lambda a: as_device(a, dtype), self)


def as_device(a, dtype):
    """``a`` as a device array of ``dtype``: host values are converted on the host and placed
    (no program is compiled for that); JAX arrays and tracers are converted by JAX."""
    if isinstance(a, jax.Array):
        return a.astype(dtype)
    return jax.device_put(np.asarray(a, dtype))
