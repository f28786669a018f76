"""jaxsph: weakly compressible SPH in JAX — pure functions, jax-md neighbour lists, a compiled
``lax.scan`` time loop, ``vmap`` sweeps and differentiable rollouts."""

from jaxsph import (
    density,
    eos,
    forces,
    interpolate,
    io,
    kernels,
    probes,
    scenes,
    schemes,
    surface_tension,
    terms,
    timestep,
    viz,
    walls,
    zones,
)
from jaxsph.errors import ConfigError, SimulationError
from jaxsph.kinds import INFLOW, OUTFLOW
from jaxsph.model import FLUID, PAD, WALL, Domain, Model, Params, State
from jaxsph.neighbors import NeighborConfig
from jaxsph.results import Frames, Result, SweepResult, Trajectory
from jaxsph.run import make_simulation, rollout, simulate, sweep, validate
from jaxsph.scene import Scene
from jaxsph.status import Status, StatusFlag
from jaxsph.zones import Zone

__version__ = "0.1.0"

__all__ = [
    "FLUID", "INFLOW", "OUTFLOW", "PAD", "WALL", "ConfigError", "Domain", "Frames", "Model", "NeighborConfig",
    "Params", "Result", "Scene", "SimulationError", "State", "Status", "StatusFlag", "SweepResult", "Trajectory",
    "Zone",
    "density", "eos", "forces", "interpolate", "io", "kernels", "make_simulation", "probes", "rollout", "scenes",
    "schemes", "simulate", "surface_tension", "sweep", "terms", "timestep", "validate", "viz", "walls",
    "zones",
]
