"""Static model choices, traced parameters, particle state and the simulation domain.

The split follows the design brief: a `Model` holds every choice that shapes the compiled
program (it is hashable and static under `jit`); `Params` holds every number a user may sweep
or differentiate (a pytree of float leaves, so `vmap`/`grad` over it never recompile);
`State` holds the particles. All three are frozen dataclasses with ``.replace(...)``;
`Params` lives in `jaxsph.params` and is re-exported here.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Any

import numpy as np

from jaxsph import term_names
from jaxsph import zones as zones_lib
from jaxsph.errors import ConfigError
from jaxsph.kinds import FLUID, PAD, WALL, kind_block
from jaxsph.params import Params, as_device, pytree_dataclass

__all__ = [
    "DENSITY_VELOCITIES",
    "EOS_CHOICES",
    "FLUID",
    "INTEGRATORS",
    "TIME_STEPS",
    "KERNEL_CHOICES",
    "PAD",
    "SCHEME_CHOICES",
    "WALL",
    "Domain",
    "Model",
    "Params",
    "State",
    "as_device",
    "kind_block",
]

EOS_CHOICES = ("ideal_gas", "linear", "tait")
SCHEME_CHOICES = ("wcsph", "dfsph")
INTEGRATORS = ("leapfrog", "symplectic_euler")
TIME_STEPS = ("initial", "adaptive")
DENSITY_VELOCITIES = ("moving", "fluid")
KERNEL_CHOICES = ("cubic_spline", "wendland_c2", "quintic_spline")


def _choice(name: str, value: Any, valid) -> str:
    if isinstance(value, enum.Enum):
        value = value.value
    valid = tuple(valid)
    if not isinstance(value, str) or value not in valid:
        raise ConfigError(f"Model.{name}: unknown option {value!r}; valid options are {list(valid)}")
    return value


@dataclasses.dataclass(frozen=True)
class Model:
    """The choices that shape the compiled step (static, hashable).

    A right-hand side is composed only of the terms named here; a term left out is absent
    from the compiled program, not multiplied by zero.

    Attributes:
      dim: spatial dimension, 1, 2 or 3.
      kernel: ``"cubic_spline"`` (the seed's), ``"wendland_c2"`` or ``"quintic_spline"``.
      density: ``"summation"`` (ρ_a = Σ m_b W_ab), ``"continuity"`` (dρ_a/dt = Σ m_b v_ab·∇W_ab)
        or ``"continuity_divergence"`` (dρ_a/dt = −ρ_a Σ m_b/ρ_b v_b·∇W_ab).
      eos: ``"ideal_gas"`` (p = kρ), ``"linear"`` (p = k(ρ − ρ0)) or ``"tait"``
        (p = k1((ρ/ρ0)^k2 − 1)); k, k1 = ``Params.stiffness``, k2 = ``Params.exponent``.
      viscosity: ``"none"``, ``"monaghan"`` (α–β with μ_ab), ``"simplified"`` (α with c_s),
        ``"laplacian"`` (ν Σ m_b/ρ_b v_ba ∇²W_ab), ``"morris"`` (Morris, Fox & Zhu 1997) or
        ``"morris_normalised"`` (Morris's form, each pair divided by ½(N_a + N_b), N_a its
        value at a on |x − x_a|²/(2d); momentum-conserving, the Taylor–Green scene's).
      artificial_viscosity: the scheme's own stabilisation, added to ``viscosity``:
        ``"none"``, ``"monaghan"`` or ``"simplified"`` (``Params.alpha``, ``beta``). The
        physical viscosity (``viscosity="morris"``, ``Params.nu``) and the stabilisation are
        separate choices, so a sweep of ν down to water's keeps the stabilisation.
      gravity: add the body force ``Params.gravity`` (a ``[dim]`` vector) to fluid particles.
      integrator: ``"leapfrog"`` (kick–drift–kick) or ``"symplectic_euler"`` (the seed's step).
      transport_velocity: move particles with the transport velocity of Adami, Hu & Adams
        (2013): ṽ = v + background-pressure correction, plus the extra stress A = ρ v ⊗ (ṽ − v)
        in the momentum equation. Keeps the particles evenly spread in shear flows such as
        Taylor–Green, where plain WCSPH clumps along the stagnation lines (leapfrog only).
      particle_shifting: move particles down the gradient of the particle concentration
        C = Σ_b (m_b/ρ_b) W_ab at each drift (leapfrog only). ``"delta_plus"``: the shifting
        of δ⁺-SPH (Sun et al. 2017), δr = −CFL·Ma·(2h_s)² ∇C̃ = −2 U h dt ∇C̃ with U the
        reference speed ``Params.u_ref`` (or the largest particle speed) and ∇C̃ the
        concentration gradient with the anti-clumping
        weight, tangential near a free surface and off on it
        (`density.delta_plus_gradient`); no coefficient to set. ``"fickian"`` (or True):
        Lind et al. (2012), δr = −A (h/2) |v| dt ∇C, A = ``Params.shift_coefficient``, with
        the particle's own speed and no free-surface treatment. False: no shifting.
      density_velocity: the velocity of a continuity density's rate where the particles move
        with a drift correction (shifting or the transport velocity). ``"moving"``: the one
        they move with, so that each particle's density follows its own spacing, the shift's
        divergence included; needed where shifting moves a free surface (an inviscid
        oscillating drop's period came out 13 % long without it). ``"fluid"``: the fluid
        velocity, as in δ⁺-SPH (Sun et al. 2017), where the shift re-samples the flow and
        compresses nothing; counting the shift's divergence made an inviscid Taylor–Green
        vortex gain 2 % of its kinetic energy by t = 0.15 and slowed its viscous decay.
        Without a drift correction the two are the same.
      walls: ``"none"`` (wall particles, if any, act as plain fixed particles), or the
        generalized wall condition of Adami, Hu & Adams (2012) with ``"no_slip"`` or
        ``"free_slip"``: each wall particle takes the pressure extrapolated from its fluid
        neighbours (with the hydrostatic term), the density of that pressure, and for the
        viscous terms a ghost velocity (see `jaxsph.walls`).
      wall_suction: keep the wall pressure as extrapolated, negative values included (Adami's
        condition); False makes walls push and never pull: the wall pressure is floored at 0
        (the wall density at that of zero pressure), and so is each fluid–wall pair's
        coefficient p_a/ρ_a² + p_w/ρ_w² in the pressure gradient, so that neither a tensile
        wall nor a fluid particle in tension (a free surface running along a wall, the
        rebound of an impact) draws fluid into the wall. The free-surface scenes' default;
        leave it on where a wall must hold a tensile pressure (a lid-driven cavity's corners).
      density_diffusion: add the δ-SPH density diffusion of Molteni & Colagrossi (2009) to a
        continuity density, δ = ``Params.delta`` (with gravity, the hydrostatic part of the
        density difference is left out, after Fourtakas et al. 2019).
      surface_tension: ``"none"``, ``"csf"`` (colour-field continuum surface force, σ =
        ``Params.sigma``), ``"csf_laplacian"`` (the seed's −σ∇²c n̂ form) or ``"cohesion"``
        (the seed's pairwise cohesion, κ = ``Params.sigma``); see `jaxsph.surface_tension`.
        The CSF forms add the capillary time-step limit.
      time_step: the rule for ``Params.dt = 0`` (a positive ``Params.dt`` is always a fixed
        step): ``"adaptive"`` (the default), dt from the limits of the current state at every
        step inside the compiled loop (the acoustic limit with the current sound speeds and
        particle speeds, the body-force, viscous and capillary limits), each frame
        interval's steps spread evenly over what remains of it so that frames land on their
        times; or ``"initial"``, one fixed dt from the stability limits of the initial state,
        lowered to divide the frame interval. `rollout` always takes a fixed step.
      scheme: the time-stepping scheme (`jaxsph.schemes`): ``"wcsph"``, weakly compressible
        SPH, p = EOS(ρ), advanced by ``integrator`` under the acoustic time-step limit; or
        ``"dfsph"``, incompressible divergence-free SPH (`jaxsph.schemes.dfsph`): the
        pressure from two iterative solves a step, the step from the flow speed
        (``Params.cfl_velocity``), summation density; ``integrator``, ``density`` and
        ``eos`` are not used by its step (the EOS gives the scene's initial pressure).
      solver_iterations: DFSPH's iterations per solve: 0 (the default) iterates until the
        tolerance (``Params.solver_tolerance``, ``divergence_tolerance``) within
        ``Params.min_iterations`` .. ``max_iterations``, under `lax.while_loop`, and
        differentiates implicitly (the converged solve on the particles under pressure,
        `jaxsph.schemes.dfsph`); K > 0 runs exactly K iterations (a fixed loop, which
        `jax.grad` differentiates iteration by iteration), and a density solve still above
        its tolerance after them sets `StatusFlag.SOLVER`.
    """

    dim: int = 2
    kernel: str = "cubic_spline"
    density: str = "summation"
    eos: str = "tait"
    viscosity: str = "morris"
    gravity: bool = False
    integrator: str = "leapfrog"
    transport_velocity: bool = False
    particle_shifting: bool | str = False
    walls: str = "none"
    wall_suction: bool = True
    density_diffusion: bool = False
    surface_tension: str = "none"
    time_step: str = "adaptive"
    artificial_viscosity: str = "none"
    density_velocity: str = "moving"
    scheme: str = "wcsph"
    solver_iterations: int = 0

    def __post_init__(self):
        # Model is static (never a pytree), so host-side validation here is safe.
        if self.dim not in (1, 2, 3) or isinstance(self.dim, bool):
            raise ConfigError(f"Model.dim: must be 1, 2 or 3, got {self.dim!r}")
        object.__setattr__(self, "kernel", _choice("kernel", self.kernel, KERNEL_CHOICES))
        object.__setattr__(self, "density", _choice("density", self.density, term_names.names("DENSITY")))
        object.__setattr__(self, "eos", _choice("eos", self.eos, EOS_CHOICES))
        object.__setattr__(self, "viscosity", _choice("viscosity", self.viscosity, term_names.names("VISCOSITY")))
        object.__setattr__(self, "integrator", _choice("integrator", self.integrator, INTEGRATORS))
        object.__setattr__(self, "time_step", _choice("time_step", self.time_step, TIME_STEPS))
        object.__setattr__(self, "walls", _choice("walls", self.walls, term_names.names("WALLS")))
        object.__setattr__(self, "density_velocity", _choice("density_velocity", self.density_velocity,
                                                             DENSITY_VELOCITIES))
        object.__setattr__(
            self, "surface_tension", _choice("surface_tension", self.surface_tension,
                                              term_names.names("SURFACE_TENSION"))
        )
        object.__setattr__(self, "artificial_viscosity", _choice(
            "artificial_viscosity", self.artificial_viscosity,
            [k for k in term_names.names("VISCOSITY") if k == "none" or not term_names.physical(k)]))
        if self.artificial_viscosity != "none" and not term_names.physical(self.viscosity):
            raise ConfigError(
                f"Model.artificial_viscosity: {self.artificial_viscosity!r} is added to a physical viscosity, "
                f"but viscosity={self.viscosity!r}; use viscosity='none' or a physical form such as 'morris'"
            )
        shifting = self.particle_shifting
        if shifting is True:
            shifting = "fickian"
        if not isinstance(shifting, bool):
            forms = [k for k in term_names.names("SHIFTING") if k != "transport_velocity"]
            object.__setattr__(self, "particle_shifting", _choice("particle_shifting", shifting, forms))
        for flag in ("gravity", "transport_velocity", "density_diffusion", "wall_suction"):
            if not isinstance(getattr(self, flag), bool):
                raise ConfigError(f"Model.{flag}: must be True or False, got {getattr(self, flag)!r}")
        for flag in ("transport_velocity", "particle_shifting"):
            if getattr(self, flag) and self.integrator != "leapfrog":
                raise ConfigError(f"Model.{flag}: needs integrator='leapfrog', got {self.integrator!r}")
        if not self.wall_suction and self.walls == "none":
            raise ConfigError("Model.wall_suction: False floors the wall pressure, but walls='none'")
        if self.density_diffusion and self.density == "summation":
            raise ConfigError("Model.density_diffusion: needs a continuity density, got density='summation'")
        if self.transport_velocity and self.particle_shifting:
            raise ConfigError("Model: choose transport_velocity or particle_shifting, not both")
        object.__setattr__(self, "scheme", _choice("scheme", self.scheme, SCHEME_CHOICES))
        count = self.solver_iterations
        if isinstance(count, (bool, np.bool_)) or not isinstance(count, (int, np.integer)) or count < 0:
            raise ConfigError(f"Model.solver_iterations: must be an integer >= 0, got {count!r}")
        if count and self.scheme != "dfsph":
            raise ConfigError(f"Model.solver_iterations: a fixed iteration count is for scheme 'dfsph', "
                              f"got scheme {self.scheme!r}")
        if self.scheme == "dfsph":
            if self.density != "summation":
                raise ConfigError(f"Model.density: scheme 'dfsph' takes the density by summation, got {self.density!r}")
            if self.shifting is not None:
                raise ConfigError(f"Model.scheme: 'dfsph' has no drift correction, got {self.shifting!r} on")

    def replace(self, **changes) -> Model:
        """A copy with the named fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    @property
    def shifting(self) -> str | None:
        """The name of the drift correction that is on (an option of `terms.SHIFTING`), or None."""
        if self.transport_velocity:
            return "transport_velocity"
        return self.particle_shifting or None

    @property
    def integrates_density(self) -> bool:
        """True when density is a state variable advanced by the continuity equation."""
        return self.density != "summation"


@pytree_dataclass
class State:
    """Particle state; positions set the working dtype.

    Attributes:
      x: positions ``[n, dim]``.
      v: velocities ``[n, dim]`` (for walls: the prescribed wall velocity).
      rho: densities ``[n]``.
      m: masses ``[n]``.
      kind: particle kind ``[n]`` int32 (`FLUID`, `WALL`, `PAD`).
    """

    x: Any
    v: Any
    rho: Any
    m: Any
    kind: Any

    @property
    def n(self) -> int:
        return self.x.shape[0]


@dataclasses.dataclass(frozen=True)
class Domain:
    """The simulation box [lower, upper] with a periodic flag per axis (static, host side).

    Periodic axes wrap; on the others a fluid particle leaving [lower, upper] has escaped
    (it crossed a wall or left the open box). Wall particles lie outside [lower, upper], within
    one neighbour cut-off h·(1 + skin) of it, where the neighbour search pads closed axes.

    ``zones``: open boundaries, a tuple of `jaxsph.zones.Zone` (inflow and outflow buffers
    behind faces of the box, on non-periodic axes); the neighbour search then pads every
    closed axis by their reach as well (`reach`).
    """

    lower: tuple[float, ...]
    upper: tuple[float, ...]
    periodic: tuple[bool, ...]
    zones: tuple = ()

    def __post_init__(self):
        lo = tuple(float(a) for a in np.atleast_1d(self.lower))
        hi = tuple(float(a) for a in np.atleast_1d(self.upper))
        per = tuple(bool(a) for a in np.atleast_1d(self.periodic))
        if not (len(lo) == len(hi) == len(per)) or len(lo) not in (1, 2, 3):
            raise ConfigError(
                f"Domain: lower, upper and periodic need one entry per axis (1 to 3), got "
                f"{len(lo)}, {len(hi)}, {len(per)}"
            )
        if not all(np.isfinite(lo + hi)) or any(b <= a for a, b in zip(lo, hi)):
            raise ConfigError(f"Domain: need finite lower < upper on every axis, got {lo} and {hi}")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)
        object.__setattr__(self, "periodic", per)
        object.__setattr__(self, "zones", zones_lib.check_zones(self.zones, lo, hi, per))

    @property
    def reach(self) -> float:
        """How far beyond the box the zones' particles may lie (0 without zones)."""
        return max((z.reach for z in self.zones), default=0.0)

    @property
    def dim(self) -> int:
        return len(self.lower)

    @property
    def box(self) -> np.ndarray:
        return np.asarray(self.upper) - np.asarray(self.lower)

    @property
    def any_periodic(self) -> bool:
        return any(self.periodic)
