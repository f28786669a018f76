"""The run layer: validation, the program of a run, the one host loop, and the front doors.

    validate.py    checks of a scene and of run arguments (host, before tracing)
    program.py     make_simulation -> Simulation: space, neighbour functions, first carry,
                   compiled chunk loop of a scene (the compiled-program cache)
    chunk.py       make_chunk: the loop of one frame interval (fixed or adaptive steps)
    members.py     MemberGroups, local_mesh: a sweep's groups of members and their devices
    overflow.py    recover: how a run goes on after a neighbour-list overflow
    driver.py      drive: the host loop over frame intervals (chunks, overflow regrowth,
                   status) with observers (frame store, progress bar)
    checkpoint.py  checkpoint files of simulate, from the carry's own pytree
    timing.py      compile-time accounting
    simulate.py    simulate (the host loop's front door)
    rollout.py     rollout (pure, differentiable)
    slabs.py       one run split over devices, the host side (mesh, bounds, layout, frame loop)
    slab_part.py   its device side (rows, halos, migration, the mesh's reductions)
    slab_program.py  its compiled step and chunk loop under shard_map
    slab_rollout.py  rollout split over devices
    sweep.py       sweep and member_params (groups of members through the same driver)
"""

from jaxsph.neighbors import NeighborConfig
from jaxsph.run.members import MemberGroups
from jaxsph.run.program import Simulation, make_simulation
from jaxsph.run.rollout import rollout
from jaxsph.run.simulate import simulate
from jaxsph.run.sweep import member_params, sweep
from jaxsph.run.validate import validate

__all__ = ["MemberGroups", "NeighborConfig", "Simulation", "make_simulation", "member_params", "rollout", "simulate",
           "sweep", "validate"]
