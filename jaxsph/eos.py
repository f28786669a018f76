"""Equations of state p(ρ) and sound speeds c(ρ) = sqrt(dp/dρ) (Becker & Teschner 2007).

- ideal gas:  p = k ρ,                      c² = k
- linear:     p = k (ρ − ρ0),               c² = k
- Tait:       p = k1 ((ρ/ρ0)^k2 − 1),       c² = k1 k2/ρ0 (ρ/ρ0)^(k2 − 1)

k and k1 are ``Params.stiffness``, k2 is ``Params.exponent``; ``Params.p_background`` is added
to every pressure. Each function takes ρ ``[n]`` and `Params` and returns ``[n]``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import jax.numpy as jnp

from jaxsph.errors import ConfigError

__all__ = [
    "Equation",
    "density_from_pressure",
    "equation",
    "ideal_gas_pressure",
    "ideal_gas_sound_speed",
    "linear_pressure",
    "linear_sound_speed",
    "pressure",
    "sound_speed",
    "stiffness_for_sound_speed",
    "tait_pressure",
    "tait_sound_speed",
]


def ideal_gas_pressure(rho, params):
    """p = k ρ + p_background."""
    return params.stiffness * rho + params.p_background


def linear_pressure(rho, params):
    """p = k (ρ − ρ0) + p_background."""
    return params.stiffness * (rho - params.rho0) + params.p_background


def tait_pressure(rho, params):
    """p = k1 ((ρ/ρ0)^k2 − 1) + p_background."""
    return params.stiffness * ((rho / params.rho0) ** params.exponent - 1.0) + params.p_background


def ideal_gas_sound_speed(rho, params):
    """c = sqrt(k), broadcast to the shape of ρ."""
    return jnp.sqrt(params.stiffness) * jnp.ones_like(rho)


linear_sound_speed = ideal_gas_sound_speed


def tait_sound_speed(rho, params):
    """c = sqrt(k1 k2/ρ0 (ρ/ρ0)^(k2 − 1))."""
    ratio = jnp.maximum(rho / params.rho0, 0.0)
    return jnp.sqrt(params.stiffness * params.exponent / params.rho0 * ratio ** (params.exponent - 1.0))


_PRESSURE = {"ideal_gas": ideal_gas_pressure, "linear": linear_pressure, "tait": tait_pressure}
_SOUND = {"ideal_gas": ideal_gas_sound_speed, "linear": linear_sound_speed, "tait": tait_sound_speed}


def _check(eos):
    if eos not in _PRESSURE:
        raise ConfigError(f"eos: unknown equation of state {eos!r}; valid ones are {sorted(_PRESSURE)}")


def pressure(eos: str, rho, params):
    """Pressure ``[n]`` from density ``[n]`` with the named EOS."""
    _check(eos)
    return _PRESSURE[eos](rho, params)


def sound_speed(eos: str, rho, params):
    """Sound speed ``[n]`` from density ``[n]`` with the named EOS."""
    _check(eos)
    return _SOUND[eos](rho, params)


def density_from_pressure(eos: str, p, params):
    """Inverse EOS: the density that gives pressure p (used to start from an exact pressure)."""
    _check(eos)
    p = p - params.p_background
    if eos == "ideal_gas":
        return p / params.stiffness
    if eos == "linear":
        return params.rho0 + p / params.stiffness
    return params.rho0 * (1.0 + p / params.stiffness) ** (1.0 / params.exponent)


def stiffness_for_sound_speed(eos: str, c0: float, rho0: float, exponent: float = 7.0) -> float:
    """The stiffness that gives sound speed c0 at ρ = ρ0 (k = c0² or k1 = ρ0 c0²/k2)."""
    _check(eos)
    if eos == "tait":
        return rho0 * c0**2 / exponent
    return c0**2


class Equation(NamedTuple):
    """A named EOS as the functions a scheme hands the right-hand side and the walls:
    ``pressure(rho, params)``, its inverse ``density(p, params)`` and ``sound_speed(rho, params)``."""

    pressure: Callable
    density: Callable
    sound_speed: Callable


def equation(eos: str) -> Equation:
    """The `Equation` of the named EOS."""
    _check(eos)
    return Equation(functools.partial(pressure, eos), functools.partial(density_from_pressure, eos),
                    functools.partial(sound_speed, eos))
