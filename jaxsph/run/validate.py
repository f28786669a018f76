"""Checks of a scene and of run arguments, on the host, before anything is traced.

One place for every front door: `simulate`, `sweep` and `rollout` call `validate`, and
`check_output` checks an output path before a run. Each message names the argument, the
value received and what would be valid.
"""

from __future__ import annotations

import math
import numbers
import os

import numpy as np

from jaxsph.cell_grid import CellGrid
from jaxsph.errors import ConfigError
from jaxsph.io import check_writable
from jaxsph.kinds import FLUID, INFLOW, KINDS, OUTFLOW, PAD, WALL
from jaxsph.neighbors import NeighborConfig, make_space

# The most cells a neighbour grid may have (its cell table holds a row per cell).
MAX_CELLS = 2**22

__all__ = ["check_output", "ensure_folder", "validate", "validate_count", "validate_params", "validate_time"]

# Params leaf -> (lower bound, lower bound included, upper bound or None); every leaf must be
# a finite number (dt_tolerance may be inf).
_RANGES = {
    "h": (0.0, False, None),
    "dt": (0.0, True, None),
    "cfl": (0.0, False, 1.0),
    "cfl_viscous": (0.0, False, 1.0),
    "cfl_force": (0.0, False, 1.0),
    "rho0": (0.0, False, None),
    "stiffness": (0.0, False, None),
    "exponent": (0.0, False, None),
    "p_background": (-math.inf, True, None),
    "p_transport": (0.0, True, None),
    "shift_coefficient": (0.0, True, None),
    "u_ref": (0.0, True, None),
    "alpha": (0.0, True, None),
    "beta": (0.0, True, None),
    "nu": (0.0, True, None),
    "eps": (0.0, True, None),
    "rho_min_ratio": (0.0, False, 1.0),
    "rho_max_ratio": (1.0, True, None),
    "delta": (0.0, True, None),
    "sigma": (0.0, True, None),
    "max_retired": (0.0, True, 1.0),
    "u_in": (-math.inf, True, None),
    "t_ramp": (0.0, True, None),
    "p_out": (-math.inf, True, None),
    "cfl_velocity": (0.0, False, 1.0),
    "solver_tolerance": (0.0, False, 1.0),
    "divergence_tolerance": (0.0, False, 1.0),
    "min_iterations": (0.0, True, None),
    "max_iterations": (1.0, True, None),
    "relaxation": (0.0, False, 1.0),
    "warm_start": (0.0, True, 1.0),
}

_MESSAGES = {
    "h": "the support radius must be > 0",
    "dt": "must be > 0 (or 0 to choose it from the stability limits)",
}


def _number(name: str, value, *, allow_inf: bool = False) -> float:
    """``value`` as a float, or a ConfigError naming ``name`` (strings, None, bools and
    non-scalars are refused)."""
    if value is None or isinstance(value, (str, bytes, bool, np.bool_)):
        raise ConfigError(f"{name}: must be a number, got {value!r}")
    try:
        a = np.asarray(value)
    except Exception:  # an object numpy cannot hold
        raise ConfigError(f"{name}: must be a number, got {value!r}") from None
    if a.dtype.kind not in "fiu":
        raise ConfigError(f"{name}: must be a number, got {value!r}")
    if a.shape != ():
        raise ConfigError(f"{name}: must be a finite scalar, got an array of shape {a.shape}")
    f = float(a)
    if math.isnan(f) or (math.isinf(f) and not allow_inf):
        raise ConfigError(f"{name}: must be a finite scalar, got {value!r}")
    return f


def validate_params(params, model, dim: int) -> None:
    """Check every `Params` leaf: a number of the right range, the gravity vector."""
    for name, (lower, closed, upper) in _RANGES.items():
        if name == "exponent" and model.eos != "tait":
            _number(f"Params.{name}", getattr(params, name))
            continue
        value = _number(f"Params.{name}", getattr(params, name))
        ok = (value >= lower if closed else value > lower) and (upper is None or value <= upper)
        if not ok:
            bound = f"{'>=' if closed else '>'} {lower:g}" + ("" if upper is None else f" and <= {upper:g}")
            what = _MESSAGES.get(name, f"must be {bound}")
            if name == "exponent":
                what = "the Tait exponent must be > 0"
            raise ConfigError(f"Params.{name}: {what}, got {value}")
    tolerance = getattr(params, "dt_tolerance")
    try:
        tol = _number("Params.dt_tolerance", tolerance, allow_inf=True)
    except ConfigError:
        tol = float("nan")
    if not tol > 0:
        raise ConfigError(f"Params.dt_tolerance: must be a scalar > 0 (inf disables the check), got {tolerance!r}")
    for name in ("min_iterations", "max_iterations"):
        if not float(getattr(params, name)).is_integer():
            raise ConfigError(f"Params.{name}: must be a whole number of iterations, got {float(getattr(params, name))}")
    if float(params.max_iterations) < float(params.min_iterations):
        raise ConfigError(f"Params.max_iterations: must be >= min_iterations = {float(params.min_iterations):g}, "
                          f"got {float(params.max_iterations):g}")
    if float(params.rho_min_ratio) >= float(params.rho_max_ratio):
        raise ConfigError(f"Params.rho_min_ratio: must be below rho_max_ratio = {float(params.rho_max_ratio)}, "
                          f"got {float(params.rho_min_ratio)}")
    g = params.gravity
    if isinstance(g, (str, bytes, bool, np.bool_)) or g is None:
        raise ConfigError(f"Params.gravity: must be a number or a [{dim}] vector, got {g!r}")
    ga = np.asarray(g)
    if ga.dtype.kind not in "fiu" or not np.all(np.isfinite(ga)):
        raise ConfigError(f"Params.gravity: must be finite numbers, got {g!r}")
    if model.gravity and ga.shape != (dim,):
        raise ConfigError(f"Params.gravity: Model.gravity needs a finite [{dim}] vector, got {g!r}")


def validate_time(t_end, n_frames) -> None:
    """Check ``t_end`` (a finite time > 0) and ``n_frames`` (an integer >= 1)."""
    try:
        t = _number("t_end", t_end)
    except ConfigError:
        raise ConfigError(f"t_end: must be a finite time > 0, got {t_end!r}") from None
    if t <= 0:
        raise ConfigError(f"t_end: must be a finite time > 0, got {t_end!r}")
    validate_count("n_frames", n_frames)


def validate_count(name, value, *, minimum=1) -> int:
    """An integer run argument (not a bool) of at least ``minimum``, as an int."""
    integral = isinstance(value, (numbers.Integral, np.integer)) or (
        isinstance(value, (float, np.floating)) and math.isfinite(value) and float(value).is_integer())
    if isinstance(value, (bool, np.bool_)) or not integral or int(value) < minimum:
        raise ConfigError(f"{name}: must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _state(state, model, domain) -> None:
    try:
        x = np.asarray(state.x)
    except Exception:
        raise ConfigError(f"state.x: positions must be an array [n, dim], got {type(state.x).__name__}") from None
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
    for name in ("v", "rho", "m"):
        kind_of = np.asarray(getattr(state, name)).dtype.kind
        if kind_of not in "fiu":
            raise ConfigError(f"state.{name}: must be numbers, got dtype {np.asarray(getattr(state, name)).dtype}")
    if np.asarray(state.v).dtype != x.dtype:
        raise ConfigError(f"state.v: dtype {np.asarray(state.v).dtype} differs from positions' {x.dtype}")
    kind = np.asarray(state.kind)
    if domain.zones:
        if kind.dtype.kind not in "iu" or not np.all(np.isin(kind, KINDS)):
            raise ConfigError(f"state.kind: values must be FLUID=0, WALL=1, PAD=2, INFLOW=3 or OUTFLOW=4, "
                              f"got {np.unique(kind)}")
        if model.density == "summation":
            raise ConfigError("Model.density: open boundaries (Domain.zones) need a continuity density (a summed "
                              "density would be short in the buffers), got density='summation'")
        if model.scheme != "wcsph":
            raise ConfigError(f"Model.scheme: open boundaries (Domain.zones) run with 'wcsph', got {model.scheme!r}")
        _zones(np.asarray(state.x, float), kind, domain)
    elif kind.dtype.kind not in "iu" or not np.all(np.isin(kind, (FLUID, WALL, PAD))):
        raise ConfigError(f"state.kind: values must be FLUID=0, WALL=1 or PAD=2 (INFLOW and OUTFLOW need "
                          f"Domain.zones), got {np.unique(kind)}")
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


# Odd 64-bit multipliers of a cell's hash (`_overlaps`), one per axis.
_MIX = np.array([0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9], dtype=np.uint64).view(np.int64)


def _overlaps(x, real, h) -> None:
    """Two real particles closer than 1e-6·h (a lattice built twice, or particles at one
    point) would divide by zero distances in the pair terms: refuse them.

    Particles are binned in cells of 1e-6·h; one sort of the cells' 64-bit hashes finds the
    rows whose hash another row shares, and only those rows' cells are compared exactly."""
    pts = x[real]
    if len(pts) < 2:
        return
    cells = np.floor(pts / (1e-6 * h)).astype(np.int64)
    with np.errstate(over="ignore"):
        key = np.sum(cells * _MIX[: cells.shape[1]], axis=1)  # wraps around: a hash
    ordered = np.sort(key)
    shared = ordered[1:][ordered[1:] == ordered[:-1]]
    if not shared.size:
        return
    suspects = np.flatnonzero(np.isin(key, shared))
    _, first, counts = np.unique(cells[suspects], axis=0, return_index=True, return_counts=True)
    if np.any(counts > 1):
        rows = np.flatnonzero(real)
        cell = cells[suspects[first[np.argmax(counts > 1)]]]
        twins = rows[np.all(cells == cell, axis=1)][:2]
        raise ConfigError(
            f"state.x: particles {twins[0]} and {twins[1]} overlap at {x[twins[0]]} "
            f"({int(np.sum(counts[counts > 1]))} particles share a position with another, within 1e-6·h)"
        )


def _zones(x, kind, domain) -> None:
    """The particles of open boundaries: free slots for an inflow, buffer particles in their
    zones, no wall particle in a zone's buffer."""
    from jaxsph.zones import depth_behind

    if any(z.kind == "inflow" for z in domain.zones) and not np.any(kind == PAD):
        raise ConfigError("state.kind: an inflow zone adds particles into free slots (PAD), and the scene has "
                          "none; give it spare slots")
    inside = {INFLOW: np.zeros(len(x), bool), OUTFLOW: np.zeros(len(x), bool)}
    lower, upper = np.asarray(domain.lower), np.asarray(domain.upper)
    for i, zone in enumerate(domain.zones):
        depth = np.asarray(depth_behind(zone, x, domain))
        across = np.all([(x[:, b] >= lower[b]) & (x[:, b] <= upper[b]) for b in range(x.shape[1]) if b != zone.axis],
                        axis=0)
        buffer = across & (depth > 0) & (depth <= zone.depth + 0.01 * zone.spacing)
        inside[INFLOW if zone.kind == "inflow" else OUTFLOW] |= buffer
        walls = np.flatnonzero(buffer & (kind == WALL))
        if len(walls):
            raise ConfigError(f"Domain.zones[{i}]: wall particle {walls[0]} at {x[walls[0]]} lies in the {zone.kind} "
                              f"buffer (depth {zone.depth:.4g} behind the face on axis {zone.axis}); move the wall "
                              "or the zone")
    for k, name in ((INFLOW, "INFLOW"), (OUTFLOW, "OUTFLOW")):
        stray = np.flatnonzero((kind == k) & ~inside[k])
        if len(stray):
            raise ConfigError(f"state.kind: {name} particle {stray[0]} at {x[stray[0]]} lies outside every "
                              f"{name.lower()} zone's buffer")


def validate(scene, t_end=None, n_frames=None, neighbors: NeighborConfig | None = None) -> None:
    """Check a scene (and run arguments) on the host before anything is traced.

    Raises:
      ConfigError: naming the argument, the value received and what would be valid.
    """
    state, model, params, domain = scene.state, scene.model, scene.params, scene.domain
    _state(state, model, domain)
    x, kind = np.asarray(state.x), np.asarray(state.kind)
    dim = x.shape[1]
    validate_params(params, model, dim)
    h = float(params.h)
    real = kind != PAD
    _overlaps(x.astype(np.float64), real, h)

    nb = neighbors or NeighborConfig()
    if not isinstance(nb, NeighborConfig):
        raise ConfigError(f"neighbors: must be a NeighborConfig, got {nb!r}")
    cutoff = h * (1 + nb.for_dim(dim).skin)
    lower, upper = np.asarray(domain.lower), np.asarray(domain.upper)
    closed = ~np.asarray(domain.periodic)
    fluid = kind == FLUID
    outside = ((x < lower) | (x > upper)) & closed & fluid[:, None]
    if np.any(outside):
        bad = int(np.argmax(np.any(outside, axis=1)))
        raise ConfigError(
            f"state.x: fluid particle {bad} at {x[bad]} lies outside the domain [{domain.lower}, {domain.upper}]"
        )
    reach = cutoff + domain.reach
    beyond = ((x < lower - reach) | (x > upper + reach)) & closed & real[:, None]
    if np.any(beyond):
        bad = int(np.argmax(np.any(beyond, axis=1)))
        raise ConfigError(
            f"state.x: particle {bad} at {x[bad]} lies more than the neighbour cut-off h·(1 + skin) = "
            f"{cutoff:.4g} (plus the zones' reach, {domain.reach:.4g}) outside the domain [{domain.lower}, {domain.upper}]; wall layers must lie "
            "within it (lower the number of layers or raise h or the skin)"
        )
    for axis, periodic in enumerate(domain.periodic):
        if periodic and cutoff >= 0.5 * domain.box[axis]:
            raise ConfigError(
                f"Params.h: cut-off h·(1 + skin) = {cutoff:.4g} must be below half the periodic box "
                f"({0.5 * domain.box[axis]:.4g} on axis {axis}); lower h or the skin"
            )
    # The neighbour grid spans the neighbour box: a grid far larger than the particles need
    # would be allocated whole.
    cells = CellGrid.make(make_space(domain, cutoff).box, domain.periodic, cutoff, split=1).count
    if cells > MAX_CELLS:
        raise ConfigError(
            f"domain: its neighbour grid would have {cells:,} cells of side h·(1 + skin) = {cutoff:.4g} "
            f"(at most {MAX_CELLS:,}); shrink the domain to where the particles can go, or raise h"
        )
    if t_end is not None:
        validate_time(t_end, 1 if n_frames is None else n_frames)
    elif n_frames is not None:
        validate_count("n_frames", n_frames)


def check_output(name: str, path) -> str:
    """An output file path that can be written: not a folder, in a folder that exists or can
    be made. Returns the path as a string."""
    if not isinstance(path, (str, os.PathLike)):
        raise ConfigError(f"{name}: must be a file path, got {path!r}")
    path = os.fspath(path)
    if os.path.isdir(path):
        raise ConfigError(f"{name}: {path!r} is a folder; give the path of a file in it")
    ensure_folder(name, os.path.dirname(os.path.abspath(path)), f"the folder of {path!r}")
    check_writable(name, path)
    return path


def ensure_folder(name: str, folder, what: str | None = None) -> None:
    """Make ``folder`` if needed and check that it can be written to (``what`` names it in
    the message)."""
    what = what or f"the folder {os.fspath(folder)!r}"
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"{name}: cannot make {what}: {err.strerror or err}") from None
    if not os.access(folder, os.W_OK):
        raise ConfigError(f"{name}: {what} is not writable")


def check_split(scene, differentiable: bool = False) -> None:
    """What a run split over devices (``simulate(..., mesh=...)``) does not take yet: open
    boundaries, a scheme that is not ready for a mesh, and (``differentiable``, for
    `rollout`) DFSPH's implicit derivative (ConfigError naming it)."""
    if scene.domain.zones:
        raise ConfigError(f"mesh: a run with open boundaries ({len(scene.domain.zones)} zones) runs on one device; "
                          "pass mesh=None")
    from jaxsph.schemes import resolve

    if not resolve(scene.model).mesh_ready:
        raise ConfigError(f"mesh: Model.scheme = {scene.model.scheme!r} runs on one device; the split run takes "
                          "the WCSPH schemes and DFSPH")
    if differentiable and scene.model.scheme == "dfsph" and not scene.model.solver_iterations:
        raise ConfigError("mesh: DFSPH's implicit derivative (Model.solver_iterations = 0) runs on one device; "
                          "differentiate a split DFSPH rollout with Model.solver_iterations > 0 (unrolled)")
