"""Scenes: initial particles, model, parameters and domain, each with its reference solution."""

from jaxsph.scenes._lattice import lattice
from jaxsph.scenes._tables import read_table
from jaxsph.scenes.cavity import ghia_centerlines, lid_driven_cavity
from jaxsph.scenes.channels import (
    couette,
    couette_velocity,
    poiseuille,
    poiseuille_reference_path,
    poiseuille_velocity,
)
from jaxsph.scenes.droplets import (
    circularity,
    deformation,
    droplet,
    oscillation_period,
    rayleigh_frequency,
    square_droplet,
)
from jaxsph.scenes.free_surface import (
    dam_break,
    hydrostatic_reference_path,
    hydrostatic_tank,
    martin_moyce_front,
    martin_moyce_reference_path,
)
from jaxsph.scenes.open_flows import SCHAEFER_TUREK, cylinder_channel, open_channel
from jaxsph.scenes.taylor_green import (
    taylor_green,
    taylor_green_pressure,
    taylor_green_reference_path,
    taylor_green_velocity,
)

__all__ = [
    "SCHAEFER_TUREK",
    "circularity",
    "couette",
    "couette_velocity",
    "cylinder_channel",
    "dam_break",
    "deformation",
    "droplet",
    "ghia_centerlines",
    "hydrostatic_reference_path",
    "hydrostatic_tank",
    "lattice",
    "lid_driven_cavity",
    "martin_moyce_front",
    "martin_moyce_reference_path",
    "open_channel",
    "oscillation_period",
    "poiseuille",
    "poiseuille_reference_path",
    "poiseuille_velocity",
    "rayleigh_frequency",
    "read_table",
    "square_droplet",
    "taylor_green",
    "taylor_green_pressure",
    "taylor_green_reference_path",
    "taylor_green_velocity",
]
