"""Open boundaries (`jaxsph.zones`): inflow and outflow buffers, free slots, the mass through
each face, the force on a body, and the scenes built on them."""

import numpy as np
import pytest

import jaxsph as js
from jaxsph.kinds import FLUID, INFLOW, OUTFLOW, PAD, WALL


@pytest.fixture(scope="module")
def channel():
    """An open Poiseuille channel (ny = 10, L = 2H) run from its steady solution for 2 s."""
    scene = js.scenes.open_channel(10)
    return scene, js.simulate(scene, 2.0, n_frames=9)


def test_open_channel_keeps_its_poiseuille_flow(channel):
    scene, res = channel
    assert res.status.ok
    u_max, dx = scene.meta["u_max"], scene.meta["dx"]
    late = range(4, len(res.frames.t))  # t >= 1 s, after the start's transient
    profiles = []
    for k in late:
        fluid = res.frames.kind[k] == FLUID
        x, v = res.frames.x[k][fluid], res.frames.v[k][fluid]
        error = v[:, 0] - scene.meta["exact_velocity"](x[:, 1])
        # Frame by frame the channel rings as a quarter-wave resonator (a velocity inlet, a
        # pressure outlet) by a few per cent of u_max about the steady flow.
        assert np.sqrt(np.mean(error**2)) < 0.04 * u_max
        assert np.sqrt(np.mean(v[:, 1] ** 2)) < 0.02 * u_max
        lanes = np.floor(x[:, 1] / dx).astype(int)
        profiles.append([error[lanes == j].mean() for j in range(10)])
        # Every fluid particle inside the channel.
        assert np.all((x >= 0.0) & (x <= np.asarray(scene.domain.upper)))
    # Over the frames the profile is Poiseuille's, lane by lane.
    assert np.max(np.abs(np.mean(profiles, axis=0))) < 0.015 * u_max


def test_mass_in_the_channel_changes_by_what_crossed_its_faces(channel):
    scene, res = channel
    kinds, masses = res.frames.kind, res.frames.m
    fluid_mass = np.array([masses[k][kinds[k] == FLUID].sum() for k in range(len(res.frames.t))])
    inflow, outflow = res.zone_mass[:, 0], res.zone_mass[:, 1]
    assert np.allclose(fluid_mass - fluid_mass[0], inflow - outflow, rtol=0, atol=1e-6 * fluid_mass[0])
    assert np.all(res.retired == 0)
    # Over the last second the flux through each face is the inflow's, ρ U_mean H.
    window = res.frames.t[-1] - res.frames.t[4]
    for through in (inflow, outflow):
        assert (through[-1] - through[4]) / window == pytest.approx(scene.meta["mass_flux"], rel=0.05)


def test_buffers_hold_what_they_prescribe(channel):
    scene, res = channel
    for k in range(len(res.frames.t)):
        kind, x, v = res.frames.kind[k], res.frames.x[k], res.frames.v[k]
        inflow, outflow = kind == INFLOW, kind == OUTFLOW
        # The inflow's parabolic profile, pointing into the channel, at every buffer particle.
        assert np.allclose(v[inflow, 0], scene.meta["exact_velocity"](x[inflow, 1]), rtol=0, atol=1e-6)
        assert np.all(v[inflow, 1] == 0)
        assert np.all(x[inflow, 0] < 0) and np.all(x[outflow, 0] > scene.meta["length"])
        # The outflow's pressure, p_out = 0.
        assert np.all(res.frames.p[k][outflow] == 0)
        # The buffers stay full enough: every inflow lane holds at least its support's depth.
        lanes = np.floor(x[inflow, 1] / scene.meta["dx"]).astype(int)
        assert len(np.unique(lanes)) == 10
        for lane in range(10):
            assert x[inflow, 0][lanes == lane].min() <= -scene.params.h


def test_free_slots_are_parked_apart(channel):
    scene, res = channel
    x = res.frames.x[-1][res.frames.kind[-1] == PAD]
    assert len(x) > 0
    gaps = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=-1) + np.eye(len(x))
    assert gaps.min() > 0.5 * scene.meta["dx"]


def test_outputs_keep_the_zone_mass_and_the_frames_masses(channel, tmp_path):
    scene, res = channel
    path = tmp_path / "channel.h5"
    js.io.save_result(path, res)
    back = js.io.load_result(path)
    assert np.array_equal(back.zone_mass, res.zone_mass)
    assert np.array_equal(back.frames.m, res.frames.m)
    assert np.array_equal(back.state.m, res.frames.m[-1])


def test_a_pool_that_runs_dry_stops_the_run():
    # Started from rest almost at once, the soft fluid (Mach 0.3) takes in more than the 6
    # slots of one parking row before the outflow drains.
    scene = js.scenes.open_channel(6, t_ramp=0.05, mach=0.3, spare=1)
    with pytest.raises(js.SimulationError, match="no free particle slot"):
        js.simulate(scene, 1.0, n_frames=3)


@pytest.fixture(scope="module")
def channel_3d():
    """The open Poiseuille channel in 3D: plates periodic across z (ny = 6, L = 2H, W = 6 dx),
    from its steady solution for 3 s."""
    scene = js.scenes.open_channel(6, dim=3)
    return scene, js.simulate(scene, 3.0, n_frames=13)


def test_a_3d_open_channel_keeps_its_mass_budget_and_its_flow(channel_3d):
    """In 3D the buffers come and go as in 2D: the fluid's mass is its start plus what
    entered minus what left, every frame (1e-6), and stays within two lattice rows of its
    start; the inflow holds the plates' parabola, uniform across the periodic z; over
    t = 1–3 s the flux through each face is ρ U_mean H W within 1 %; the flow stays a channel
    flow: its mean profile symmetric about the mid-plane and no velocity across z."""
    scene, res = channel_3d
    assert res.status.ok and np.all(res.retired == 0)
    assert scene.model.dim == 3 and scene.domain.periodic == (False, False, True)
    kinds, masses = res.frames.kind, res.frames.m
    fluid_mass = np.array([masses[k][kinds[k] == FLUID].sum() for k in range(len(res.frames.t))])
    inflow, outflow = res.zone_mass[:, 0], res.zone_mass[:, 1]
    assert inflow[-1] > 0.9 * fluid_mass[0]  # about one channel's mass came in
    assert np.allclose(fluid_mass - fluid_mass[0], inflow - outflow, rtol=0, atol=1e-6 * fluid_mass[0])
    row = 6 * 6 * float(scene.params.rho0) * scene.meta["dx"] ** 3  # one lattice layer across the face
    assert np.all(np.abs(fluid_mass - fluid_mass[0]) <= 2 * row + 1e-6 * fluid_mass[0])
    window = res.frames.t[-1] - res.frames.t[4]
    for through in (inflow, outflow):
        assert (through[-1] - through[4]) / window == pytest.approx(scene.meta["mass_flux"], rel=0.01)
    u_max, dx = scene.meta["u_max"], scene.meta["dx"]
    profiles = []
    for k in range(len(res.frames.t)):
        kind, x, v = kinds[k], res.frames.x[k], res.frames.v[k]
        buffer = kind == INFLOW
        assert np.allclose(v[buffer, 0], scene.meta["exact_velocity"](x[buffer, 1]), rtol=0, atol=1e-6)
        assert np.all(v[buffer, 1:] == 0)
        fluid = kind == FLUID
        assert np.all((x[fluid] >= 0.0) & (x[fluid] <= np.asarray(scene.domain.upper)))
        assert np.sqrt(np.mean(v[fluid, 2] ** 2)) < 1e-4 * u_max
        lanes = np.floor(x[fluid, 1] / dx).astype(int)
        profiles.append([v[fluid, 0][lanes == j].mean() for j in range(6)])
    mean = np.mean(profiles[4:], axis=0)
    assert np.max(np.abs(mean - mean[::-1])) < 0.01 * u_max


@pytest.mark.parametrize("kwargs, match", [
    (dict(dim=4), "dim must be 2 or 3"),
    (dict(width=0.5), "width is the 3D channel's"),
    (dict(dim=3, width=0.05), "whole number of spacings"),
    (dict(dim=3, width=5.0 / 6.0), "more than twice the cut-off"),
    (dict(dim=3, width=-1.0), "open_channel: width"),
])
def test_a_3d_channel_of_a_bad_width_is_refused(kwargs, match):
    with pytest.raises(js.ConfigError, match=match):
        js.scenes.open_channel(6, **kwargs)


@pytest.fixture(scope="module")
def ringing():
    """The ny = 10 channel from its steady solution to t = 3 s, a frame every 0.05 s, with each
    outflow condition: the mean fluid pressure less the steady solution's, per frame, and the
    outflow buffer's pressures."""
    out = {}
    for condition in js.zones.OUTFLOW_CONDITIONS:
        scene = js.scenes.open_channel(10, outflow=condition)
        res = js.simulate(scene, 3.0, n_frames=61)
        fluid0 = np.asarray(scene.state.kind) == FLUID
        steady = np.mean(scene.meta["exact_pressure"](np.asarray(scene.state.x)[fluid0, 0]))
        kinds = res.frames.kind
        deviation = np.array([res.frames.p[k][kinds[k] == FLUID].mean() - steady for k in range(len(kinds))])
        out[condition] = (scene, res, deviation, [res.frames.p[k][kinds[k] == OUTFLOW] for k in range(len(kinds))])
    return out


def test_a_characteristic_outflow_lets_waves_leave(ringing):
    """A velocity inlet and a pressure outlet make the channel a quarter-wave resonator that
    the start sets ringing; a characteristic outflow (p = p_out + ρ0 c0 (ū − ū_in)) lets the
    waves out: after the first second the mean pressure swings at most 0.7 times as far from
    the steady solution's, the buffer takes one pressure per frame, and over the frames that
    pressure averages to p_out within 2 % of ρ0 c0 ū_in."""
    scene, res, deviation, _ = ringing["pressure"]
    _, res_c, deviation_c, buffer_p = ringing["characteristic"]
    assert res.status.ok and res_c.status.ok
    late = np.asarray(res.frames.t) >= 1.0
    print(f"largest |mean p - steady| after t = 1 s: pressure outlet {np.abs(deviation[late]).max():.1f} Pa, "
          f"characteristic {np.abs(deviation_c[late]).max():.1f} Pa")
    assert np.abs(deviation_c[late]).max() <= 0.7 * np.abs(deviation[late]).max()
    for p in buffer_p:
        assert np.ptp(p) <= 1e-4 * (np.abs(p).max() + 1.0)
    u_in = scene.meta["u_mean"]
    impedance = float(scene.params.rho0) * scene.meta["c0"] * u_in
    assert abs(np.mean([p.mean() for p in buffer_p])) < 0.02 * impedance


def test_the_vortex_street_case_takes_its_background_pressure():
    """2D-2 runs with 2 ρ U_max² of background pressure (its wake opens voids without), 2D-1
    with none, and a given background overrides the case's."""
    for case, expected in (("2D-1", 0.0), ("2D-2", 2.0 * 1.0 * 1.5**2)):
        params = js.scenes.cylinder_channel(12, case=case).params
        assert float(params.p_background) == pytest.approx(expected) and float(params.p_out) == pytest.approx(expected)
    assert float(js.scenes.cylinder_channel(12, case="2D-2", background=0.0).params.p_background) == 0.0
    with pytest.raises(js.ConfigError, match="cylinder_channel: background must be >= 0"):
        js.scenes.cylinder_channel(12, background=-1.0)


def test_body_force_is_archimedes_buoyancy():
    """A block of wall particles in a tank at rest: the fluid pushes it up by ρ g V."""
    scene = js.scenes.hydrostatic_tank(20)
    x, kind = np.asarray(scene.state.x), np.asarray(scene.state.kind).copy()
    block = (kind == FLUID) & (np.abs(x[:, 0] - 0.5) < 0.1) & (np.abs(x[:, 1] - 0.4) < 0.1)
    kind[block] = WALL
    scene = scene.replace(state=scene.state.replace(kind=kind))
    res = js.simulate(scene, 0.01, n_frames=2)
    force = js.probes.body_force(scene, res, block)
    buoyancy = scene.params.rho0 * 9.81 * block.sum() * scene.meta["dx"] ** 2
    assert force[0, 1] == pytest.approx(buoyancy, rel=2e-3)
    assert abs(force[0, 0]) < 1e-4 * buoyancy


@pytest.mark.parametrize("make, match", [
    (lambda: js.Zone("sideways", 0, 0, 0.1, 0.01), "Zone.kind"),
    (lambda: js.Zone("inflow", 0, 2, 0.1, 0.01), "Zone.side"),
    (lambda: js.Zone("inflow", 0, 0, -0.1, 0.01), "Zone.depth"),
    (lambda: js.Zone("inflow", 0, 0, 0.1, 0.01, profile="cubic"), "Zone.profile"),
    (lambda: js.Zone("outflow", 0, 1, 0.1, 0.01, profile="parabolic"), "Zone.profile"),
    (lambda: js.Zone("outflow", 0, 1, 0.1, 0.01, condition="absorbing"), "Zone.condition: unknown condition"),
    (lambda: js.Zone("inflow", 0, 0, 0.1, 0.01, condition="characteristic"), "an inflow prescribes its velocity"),
    (lambda: js.Domain((0, 0), (1, 1), (False, False), zones=(js.Zone("outflow", 0, 1, 0.1, 0.1,
                                                                       condition="characteristic"),)),
     "characteristic outflow takes its reference speed from the inflows"),
    (lambda: js.scenes.open_channel(10, outflow="open"), "open_channel: outflow must be one of"),
    (lambda: js.scenes.cylinder_channel(12, outflow="open"), "cylinder_channel: outflow must be one of"),
    (lambda: js.Domain((0, 0), (1, 1), (True, False), zones=(js.Zone("inflow", 0, 0, 0.1, 0.1),)), "periodic"),
    (lambda: js.Domain((0, 0), (1, 1), (False, False), zones=(js.Zone("inflow", 0, 0, 0.1, 0.3),)), "whole number"),
    (lambda: js.Domain((0, 0), (1, 1), (False, False), zones=(js.Zone("inflow", 0, 0, 0.1, 0.1),
                                                               js.Zone("outflow", 0, 0, 0.1, 0.1))), "second zone"),
    (lambda: js.Domain((0, 0), (1, 1), (False, False), zones=("inflow",)), "Zone"),
    (lambda: js.scenes.open_channel(10, length=2.05), "whole number of spacings"),
    (lambda: js.scenes.cylinder_channel(20, case="3D-1"), "case"),
])
def test_bad_zones_are_refused(make, match):
    with pytest.raises(js.ConfigError, match=match):
        make()


def test_zones_need_a_continuity_density_and_kinds_need_zones(channel):
    scene, _ = channel
    with pytest.raises(js.ConfigError, match="continuity density"):
        js.validate(scene.replace(model=scene.model.replace(density="summation", density_diffusion=False)))
    closed = js.Domain(scene.domain.lower, scene.domain.upper, scene.domain.periodic)
    with pytest.raises(js.ConfigError, match="INFLOW and OUTFLOW need"):
        js.validate(scene.replace(domain=closed))
    with pytest.raises(js.ConfigError, match="Params.t_ramp"):
        js.validate(scene.replace(params=scene.params.replace(t_ramp=-1.0)))


def test_zone_particles_are_checked_before_the_run(channel):
    scene, _ = channel
    state = scene.state
    kind = np.asarray(state.kind).copy()
    # No free slot for the inflow.
    no_pool = np.where(kind == PAD, WALL, kind)
    with pytest.raises(js.ConfigError, match="free slots"):
        js.validate(scene.replace(state=state.replace(kind=no_pool)))
    # A wall particle inside the inflow's buffer.
    walled = kind.copy()
    walled[np.flatnonzero(kind == INFLOW)[0]] = WALL
    with pytest.raises(js.ConfigError, match=r"zones\[0\]: wall particle .* lies in the inflow buffer"):
        js.validate(scene.replace(state=state.replace(kind=walled)))
    # An inflow particle in the middle of the channel.
    stray = kind.copy()
    stray[np.flatnonzero(kind == FLUID)[0]] = INFLOW
    with pytest.raises(js.ConfigError, match="INFLOW particle .* outside every inflow zone"):
        js.validate(scene.replace(state=state.replace(kind=stray)))


def test_the_command_line_runs_the_open_channel_and_names_what_crossed(tmp_path, capsys):
    from jaxsph.cli import main

    code = main(["run", "open_channel", "--t-end", "0.1", "--frames", "2", "--set", "ny=6", "--no-render",
                 "--no-files", "--out", str(tmp_path / "run")])
    assert code == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith("open_channel: ok") and "mass through the zones' faces inflow" in line
    back = js.io.load_result(tmp_path / "run" / "trajectory.h5")
    assert back.zone_mass.shape == (2, 2) and back.zone_mass[-1, 0] > 0


@pytest.mark.slow
def test_drag_gradient_with_respect_to_the_inflow_speed_matches_central_differences():
    """d F_x / d u_in through `rollout` (20 fixed steps, the lanes refilled and particles
    crossing the inflow face on the way) against central differences, in float64."""
    import jax

    scene = js.scenes.cylinder_channel(12, dtype=np.float64)
    sim = js.make_simulation(scene)
    dt = 0.5 * float(sim.init(*sim.prepare(scene.state, scene.params)).dt_stable)
    force = js.probes.rollout_body_force(scene, scene.meta["body"], 20)

    def drag(u):
        return force(scene.params.replace(u_in=u, dt=dt))[0]

    u, eps = 0.3, 1e-4
    grad = jax.grad(drag)(u)
    central = (drag(u + eps) - drag(u - eps)) / (2 * eps)
    assert float(grad) == pytest.approx(float(central), rel=1e-6)
    assert float(grad) > 0  # a faster inflow pushes harder


@pytest.mark.slow
def test_cylinder_in_a_channel_meets_schaefer_turek_2d1():
    """Re = 20 at D/dx = 10 (ny = 41) to t = 4 s, a frame every 0.05 s: the mean over
    2 <= t <= 4 s of c_D within 5 % of 5.5795 and Δp within 10 % of 0.11752, and the lift
    near nought (0.0106; frame by frame WCSPH's c_L scatters by about ±0.7, so the mean of
    41 frames is good to about ±0.15); the inflow's mass flux ρ U_mean H = 0.082 through both
    faces; no particle lost."""
    scene = js.scenes.cylinder_channel(41)
    res = js.simulate(scene, 4.0, n_frames=81)
    assert res.status.ok and res.retired[-1] == 0
    late = res.frames.t >= 2.0
    c_d, c_l = (a[late].mean() for a in scene.meta["drag_lift"](res))
    dp = scene.meta["pressure_difference"](res)[late].mean()
    ref = scene.meta["reference"]
    assert c_d == pytest.approx(ref["c_d"], rel=0.05)
    assert abs(c_l - ref["c_l"]) < 0.25
    assert dp == pytest.approx(ref["delta_p"], rel=0.10)
    k = np.flatnonzero(late)[0]
    flux = (res.zone_mass[-1] - res.zone_mass[k]) / (res.frames.t[-1] - res.frames.t[k])
    assert flux == pytest.approx([0.082, 0.082], rel=0.03)


def test_a_viscosity_sweep_of_the_cylinder_equals_its_solo_runs(tmp_path):
    """Members of a ν sweep (Re = 40 and 20) against solo runs: frames, kinds, masses, the mass
    through the faces and the drag (with each member's own ν); the sweep file keeps them."""
    scene = js.scenes.cylinder_channel(12)
    nus = [5e-4, 1e-3]
    sw = js.sweep(scene, t_end=0.05, n_frames=3, nu=nus, output=tmp_path / "sweep.h5")
    back = js.io.load_sweep(tmp_path / "sweep.h5")
    for b, nu in enumerate(nus):
        solo = js.simulate(scene.replace(params=scene.params.replace(nu=nu)), 0.05, n_frames=3)
        assert np.array_equal(sw.frames.x[b], solo.frames.x) and np.array_equal(sw.frames.kind[b], solo.frames.kind)
        assert np.array_equal(sw.frames.m[b], solo.frames.m) and np.array_equal(sw.zone_mass[b], solo.zone_mass)
        assert np.allclose(scene.meta["drag_lift"](sw, member=b), scene.meta["drag_lift"](solo), rtol=1e-6, atol=0)
    assert np.array_equal(back.zone_mass, sw.zone_mass) and np.array_equal(back.frames.m, sw.frames.m)
