"""Checks of a scene and of run arguments, on the host, before anything is traced."""

from __future__ import annotations

import numpy as np

from jaxsph.errors import ConfigError
from jaxsph.kinds import FLUID, PAD, WALL
from jaxsph.neighbors import NeighborConfig

__all__ = ["validate", "validate_count"]


def _scalar(params, name):
    value = np.asarray(getattr(params, name))
    if value.shape != () or not np.isfinite(value):
        raise ConfigError(f"Params.{name}: must be a finite scalar, got {getattr(params, name)!r}")
    return float(value)


def validate(scene, t_end=None, n_frames=None, neighbors: NeighborConfig | None = None) -> None:
    """Check a scene (and run arguments) on the host before anything is traced.

    Raises:
      ConfigError: naming the argument, the value received and what would be valid.
    """
    state, model, params, domain = scene.state, scene.model, scene.params, scene.domain
    x = np.asarray(state.x)
    if x.ndim != 2 or x.shape[1] not in (1, 2, 3):
        raise ConfigError(f"state.x: positions must have shape [n, dim] with dim 1-3, got {x.shape}")
    n, dim = x.shape
    if not np.issubdtype(x.dtype, np.floating):
        raise ConfigError(f"state.x: positions must be floating point, got dtype {x.dtype}")
    if dim != model.dim or dim != domain.dim:
        raise ConfigError(
            f"state.x: positions are {dim}-D but Model.dim = {model.dim} and the domain is {domain.dim}-D"
        )
    for name, shape in (("v", (n, dim)), ("rho", (n,)), ("m", (n,)), ("kind", (n,))):
        got = np.shape(getattr(state, name))
        if got != shape:
            raise ConfigError(f"state.{name}: expected shape {shape} for {n} particles, got {got}")
    if np.asarray(state.v).dtype != x.dtype:
        raise ConfigError(f"state.v: dtype {np.asarray(state.v).dtype} differs from positions' {x.dtype}")
    kind = np.asarray(state.kind)
    if not np.all(np.isin(kind, (FLUID, WALL, PAD))):
        raise ConfigError(f"state.kind: values must be FLUID=0, WALL=1 or PAD=2, got {np.unique(kind)}")
    real = kind != PAD
    if not np.all(np.isfinite(x[real])):
        bad = int(np.argmax(~np.all(np.isfinite(x), axis=1) & real))
        raise ConfigError(f"state.x: non-finite position at particle {bad}: {x[bad]}")
    if not np.all(np.isfinite(np.asarray(state.v)[real])):
        raise ConfigError("state.v: non-finite velocities")
    m = np.asarray(state.m)
    if np.any(m < 0) or not np.all(np.isfinite(m)):
        raise ConfigError(f"state.m: masses must be finite and >= 0, got minimum {m.min()}")
    rho = np.asarray(state.rho)
    if np.any(rho[real] <= 0) or not np.all(np.isfinite(rho[real])):
        raise ConfigError(f"state.rho: densities must be finite and > 0, got minimum {rho[real].min()}")
    if not np.any(kind == FLUID):
        raise ConfigError("state.kind: the scene has no fluid particles")

    h = _scalar(params, "h")
    if h <= 0:
        raise ConfigError(f"Params.h: the support radius must be > 0, got {h}")
    dt = _scalar(params, "dt")
    if dt < 0:
        raise ConfigError(f"Params.dt: must be > 0 (or 0 to choose it from the stability limits), got {dt}")
    for name in ("cfl", "cfl_viscous", "cfl_force", "rho0", "stiffness"):
        if _scalar(params, name) <= 0:
            raise ConfigError(f"Params.{name}: must be > 0, got {getattr(params, name)}")
    tolerance = np.asarray(params.dt_tolerance)
    if tolerance.shape != () or not tolerance > 0:
        raise ConfigError(f"Params.dt_tolerance: must be a scalar > 0 (inf disables the check), got {params.dt_tolerance!r}")
    for name in ("nu", "alpha", "beta", "eps", "delta", "sigma"):
        if _scalar(params, name) < 0:
            raise ConfigError(f"Params.{name}: must be >= 0, got {getattr(params, name)}")
    if model.eos == "tait" and _scalar(params, "exponent") <= 0:
        raise ConfigError(f"Params.exponent: the Tait exponent must be > 0, got {params.exponent}")
    if model.gravity:
        g = np.asarray(params.gravity)
        if g.shape != (dim,) or not np.all(np.isfinite(g)):
            raise ConfigError(f"Params.gravity: Model.gravity needs a finite [{dim}] vector, got {params.gravity!r}")

    nb = neighbors or NeighborConfig()
    if nb.skin < 0 or nb.capacity_multiplier < 1:
        raise ConfigError(f"neighbors: need skin >= 0 and capacity_multiplier >= 1, got {nb}")
    cutoff = h * (1 + nb.skin)
    lower, upper = np.asarray(domain.lower), np.asarray(domain.upper)
    closed = ~np.asarray(domain.periodic)
    fluid = kind == FLUID
    outside = ((x < lower) | (x > upper)) & closed & fluid[:, None]
    if np.any(outside):
        bad = int(np.argmax(np.any(outside, axis=1)))
        raise ConfigError(
            f"state.x: fluid particle {bad} at {x[bad]} lies outside the domain [{domain.lower}, {domain.upper}]"
        )
    beyond = ((x < lower - cutoff) | (x > upper + cutoff)) & closed & real[:, None]
    if np.any(beyond):
        bad = int(np.argmax(np.any(beyond, axis=1)))
        raise ConfigError(
            f"state.x: particle {bad} at {x[bad]} lies more than the neighbour cut-off h·(1 + skin) = "
            f"{cutoff:.4g} outside the domain [{domain.lower}, {domain.upper}]; wall layers must lie "
            "within it (lower the number of layers or raise h or the skin)"
        )
    for axis, periodic in enumerate(domain.periodic):
        if periodic and cutoff >= 0.5 * domain.box[axis]:
            raise ConfigError(
                f"Params.h: cut-off h·(1 + skin) = {cutoff:.4g} must be below half the periodic box "
                f"({0.5 * domain.box[axis]:.4g} on axis {axis}); lower h or the skin"
            )
    if t_end is not None:
        if not np.isfinite(t_end) or t_end <= 0:
            raise ConfigError(f"t_end: must be a finite time > 0, got {t_end!r}")
    if n_frames is not None:
        validate_count("n_frames", n_frames)


def validate_count(name, value, *, minimum=1) -> int:
    """An integer run argument (not a bool) of at least ``minimum``, as an int."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) and not (
            isinstance(value, (float, np.floating)) and float(value).is_integer()):
        raise ConfigError(f"{name}: must be an integer >= {minimum}, got {value!r}")
    if int(value) < minimum:
        raise ConfigError(f"{name}: must be an integer >= {minimum}, got {value!r}")
    return int(value)
