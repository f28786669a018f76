"""Every scene factory places its particles properly whatever the ratio of its sizes to dx:
every fluid particle inside the domain (within the box on a periodic axis), at least dx/2
from a closed face and dx from every wall particle, and the scene passes `js.validate`."""

import numpy as np
import pytest

import jaxsph as js

# (factory, keyword arguments): resolutions and sizes that are and are not whole numbers of
# spacings (a 3D tank 7.5 spacings deep once put its last fluid layer on the side wall's face).
CASES = [
    ("taylor_green", dict(nx=12)), ("taylor_green", dict(nx=12, dim=3)),
    ("poiseuille", dict(ny=7)), ("couette", dict(ny=9)),
    ("hydrostatic_tank", dict(nx=9)), ("hydrostatic_tank", dict(nx=8, width=0.73)),
    ("hydrostatic_tank", dict(nx=5, dim=3, width=0.55)),
    ("lid_driven_cavity", dict(nx=11)),
    ("dam_break", dict(dx=1 / 10)), ("dam_break", dict(dx=1 / 13, column_height=1.7, tank_length=3.3)),
    ("dam_break", dict(dx=1 / 15, dim=3)), ("dam_break", dict(dx=1 / 9, dim=3, tank_depth=0.37)),
    ("dam_break", dict(dx=1 / 12, column_width=0.9, tank_height=3.1)),
    ("droplet", dict(nx=9)), ("square_droplet", dict(nx=11, half_width=0.95)),
    ("open_channel", dict(ny=7, length=1.0)), ("open_channel", dict(ny=9, height=0.37, length=0.74)),
    ("open_channel", dict(ny=5, length=1.0, dim=3)), ("open_channel", dict(ny=6, length=0.5, dim=3, width=7 / 6)),
    ("cylinder_channel", dict(ny=20)), ("cylinder_channel", dict(ny=33)),
]
# A circle on a square lattice: the fluid keeps the points 3/4 dx from the cylinder's first
# ring of wall particles (its surface a quarter spacing nearer), not a whole spacing.
GAP = {"cylinder_channel": 0.75}


def _nearest(a, b, chunk=2048):
    """The distance from each point of ``a`` to its nearest point of ``b``."""
    out = np.empty(len(a))
    for s in range(0, len(a), chunk):
        d = a[s:s + chunk, None, :] - b[None, :, :]
        out[s:s + chunk] = np.sqrt(np.min(np.sum(d * d, axis=-1), axis=1))
    return out


@pytest.mark.parametrize("name, kwargs", CASES, ids=[f"{n}-{'-'.join(f'{k}={v:.3g}' for k, v in a.items())}"
                                                     for n, a in CASES])
def test_scene_particles_start_inside_and_apart(name, kwargs):
    scene = getattr(js.scenes, name)(**kwargs)
    x = np.asarray(scene.state.x, float)
    kind = np.asarray(scene.state.kind)
    dx = float(scene.meta["dx"])
    fluid, wall = x[kind == js.FLUID], x[kind == js.WALL]
    lower, upper = np.asarray(scene.domain.lower), np.asarray(scene.domain.upper)
    assert len(fluid) > 0
    assert np.all(fluid >= lower - 1e-9 * dx) and np.all(fluid <= upper + 1e-9 * dx), "a fluid particle outside"
    closed = ~np.asarray(scene.domain.periodic)
    margin = np.minimum(fluid - lower, upper - fluid)[:, closed]
    assert margin.size == 0 or margin.min() >= 0.5 * dx * (1 - 1e-6), "a fluid particle within dx/2 of a face"
    if len(wall):
        gap = _nearest(fluid, wall)
        assert gap.min() >= 0.999 * GAP.get(name, 1.0) * dx, f"a fluid particle {gap.min() / dx:.3f} dx from a wall"
    js.validate(scene)
