"""Schemes: how one time step advances the particles, and what it owns.

A scheme is one entry of `SCHEMES` (in the spirit of diffrax's solvers: ``init``/``step``
with a state of their own). It owns

- its carry state (`integrators.Carry.scheme`): leapfrog's cached acceleration and shift,
  DFSPH's pressure, warm starts and solver counts; made by ``blank``;
- its step, ``make_advance(model, space, blocks, neighbor_update)`` →
  ``advance(own, state, nbrs, params, dt) -> (state, own, nbrs)``, unchecked (the status
  check around it is `integrators.make_step`'s); a scheme that runs split over devices
  (``mesh_ready``) also takes ``part=``, the device's `jaxsph.run.slab_part.Part` (its
  reductions over the mesh and its halo refill, for values the scheme computes within a
  step);
- which fields of its state are per particle (``particle_fields``: their names, None for
  every field), the others being of the whole run (counters, the last step's errors);
- its right-hand side for `Simulation.rhs` and `Simulation.derivatives`;
- its dt rule, ``next_dt(model, params, state, own)`` (a scalar): the next step's dt, and
  the bound the status check holds the step just taken to (`StatusFlag.TIMESTEP` past
  ``Params.dt_tolerance`` times it), unless the scheme gives that bound apart as
  ``stable_limit`` (same signature);
- the pressure it reports for a frame: ``frame(own)`` is what a frame keeps of its carry
  state beyond the `State` (None for a scheme whose pressure follows from ρ; arrays that
  keep ``own``'s leading axes, since a sweep's carry has a member axis), and
  ``pressure(model, rho, kept, params)`` the frame pressure from it, per frame ``[n]``;
- optionally a check of its own, ``check(own, params) -> (bits, particle, value)``: status
  bits (`status.StatusFlag`) of the step just taken, the particle to blame and the value
  the check measured (kept in `integrators.Carry.fail_value` at the first failure);
- optionally ``summary(own) -> dict`` of host numbers for `Result.solver` (a solver's
  iteration counts).
The run layer asks the scheme and knows no equation of state. ``Model.scheme`` names the
scheme: ``"wcsph"`` resolves with ``Model.integrator`` to ``"wcsph_leapfrog"`` or
``"wcsph_symplectic_euler"`` (`jaxsph.schemes.wcsph`), ``"dfsph"`` is the incompressible
divergence-free SPH (`jaxsph.schemes.dfsph`); `register` adds a scheme of one's
own under a name of its own. `resolve` is called by `make_simulation` and the step.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from jaxsph.errors import ConfigError

__all__ = ["SCHEMES", "Scheme", "register", "resolve"]


@dataclasses.dataclass(frozen=True)
class Scheme:
    """A time-stepping scheme (see the module docstring for each field's contract)."""

    name: str
    blank: Callable
    make_advance: Callable
    make_rhs: Callable
    next_dt: Callable
    frame: Callable
    pressure: Callable
    check: Callable | None = None
    stable_limit: Callable | None = None
    summary: Callable | None = None
    particle_fields: tuple | None = None
    mesh_ready: bool = False


def _registry() -> dict:
    from jaxsph.schemes import dfsph, wcsph

    return {
        "wcsph_leapfrog": wcsph.LEAPFROG,
        "wcsph_symplectic_euler": wcsph.SYMPLECTIC_EULER,
        "dfsph": dfsph.DFSPH,
    }


SCHEMES = _registry()
"""Entry name → `Scheme`."""


def register(name: str, scheme: Scheme, *, replace: bool = False) -> Scheme:
    """Add ``scheme`` under ``name``, so that ``Model(scheme=name)`` runs it (``replace=True``
    to change an existing entry). The Model's valid names are the registered ones."""
    from jaxsph import model as model_lib

    if not isinstance(name, str) or not name or name == "wcsph" or name.startswith("wcsph_"):
        raise ConfigError(f"schemes.register: a scheme name must be a non-empty string other than the WCSPH "
                          f"entries, got {name!r}")
    if name in SCHEMES and not replace:
        raise ConfigError(f"schemes.register: {name!r} is registered already (pass replace=True)")
    SCHEMES[name] = scheme
    if name not in model_lib.SCHEME_CHOICES:
        model_lib.SCHEME_CHOICES = model_lib.SCHEME_CHOICES + (name,)
    return scheme


def resolve(model) -> Scheme:
    """The `Scheme` ``model`` names (``Model.scheme``, with ``Model.integrator`` for WCSPH)."""
    key = f"wcsph_{model.integrator}" if model.scheme == "wcsph" else model.scheme
    if key not in SCHEMES:
        raise ConfigError(f"Model.scheme: no scheme entry {key!r}; entries are {sorted(SCHEMES)}")
    return SCHEMES[key]
