"""Particles that leave a closed domain are retired and counted; the run fails only past
``Params.max_retired`` (per member in a sweep)."""

import h5py
import numpy as np
import pytest

import jaxsph as js
from jaxsph import io

T_END, N_FRAMES = 0.3, 4


@pytest.fixture(scope="module")
def thrown():
    """The resting tank (H/12, float64) with one more fluid particle in the air above it,
    rising at 3 m/s: it leaves through the open top (y = 1.5 m) near t = 0.09 s. One
    particle is 0.7 % of the fluid, under the default threshold of 1 %."""
    sc = js.scenes.hydrostatic_tank(nx=12, dtype=np.float64)
    s = sc.state
    state = js.State(
        x=np.concatenate([np.asarray(s.x), [[0.5, 1.25]]]),
        v=np.concatenate([np.asarray(s.v), [[0.0, 3.0]]]),
        rho=np.concatenate([np.asarray(s.rho), [1000.0]]),
        m=np.concatenate([np.asarray(s.m), [float(np.asarray(s.m)[0])]]),
        kind=np.concatenate([np.asarray(s.kind), [js.FLUID]]).astype(np.int32),
    )
    return sc.replace(state=state)


@pytest.fixture(scope="module")
def thrown_run(thrown):
    return js.simulate(thrown, t_end=T_END, n_frames=N_FRAMES)


def test_a_particle_that_leaves_is_retired_and_the_run_goes_on(thrown, thrown_run):
    res, n = thrown_run, thrown.state.n
    gone = n - 1
    assert res.status.ok
    np.testing.assert_array_equal(res.retired, [0, 1, 1, 1])
    np.testing.assert_array_equal(res.frames.kind[:, gone], [js.FLUID, js.PAD, js.PAD, js.PAD])
    fluid0 = int(np.sum(np.asarray(thrown.state.kind) == js.FLUID))
    assert [int(np.sum(k == js.FLUID)) for k in res.frames.kind] == [fluid0, fluid0 - 1, fluid0 - 1, fluid0 - 1]
    # Frozen just past the top, where it crossed, with no mass and density rho0.
    x = res.frames.x[1:, gone]
    np.testing.assert_array_equal(x, np.repeat(x[:1], len(x), axis=0))
    assert 1.5 < x[0, 1] < 1.5 + 3.0 * res.dt_max and x[0, 0] == 0.5
    assert float(res.state.m[gone]) == 0.0 and float(res.state.rho[gone]) == 1000.0
    # The rest of the fluid is untouched by it: its mass is the scene's less one particle.
    kept = np.asarray(res.state.kind) == js.FLUID
    np.testing.assert_allclose(np.sum(np.asarray(res.state.m)[kept]),
                               np.sum(np.asarray(thrown.state.m)[np.asarray(thrown.state.kind) == js.FLUID])
                               - float(thrown.state.m[gone]), rtol=1e-12)
    assert np.all(np.isfinite(res.frames.x)) and np.all(np.isfinite(res.frames.p))


def test_an_isolated_particle_keeps_its_continuity_density(thrown):
    """In flight, with no neighbour, the continuity density has no pair to change it (the
    tank's Model); summation would give it m W(0) alone (documented in Params)."""
    res = js.simulate(thrown, t_end=0.08, n_frames=5)
    gone = thrown.state.n - 1
    assert np.all(res.frames.kind[:, gone] == js.FLUID)
    np.testing.assert_array_equal(res.frames.rho[:, gone], np.full(5, 1000.0))


def test_no_retirement_allowed_fails_at_the_first(thrown):
    strict = thrown.replace(params=thrown.params.replace(max_retired=0.0))
    with pytest.raises(js.SimulationError, match=r"more than Params.max_retired of the fluid particles left the "
                                                 r"domain; first failing: particle 248 at x") as info:
        js.simulate(strict, t_end=T_END, n_frames=N_FRAMES)
    err = info.value
    assert js.StatusFlag.ESCAPE in err.status.flags and err.particle == thrown.state.n - 1
    # The state kept is the last good one: the particle still inside, still fluid.
    assert 1.4 < float(err.result.state.x[-1, 1]) <= 1.5 and int(err.result.state.kind[-1]) == js.FLUID
    assert 0.08 < err.time < 0.1


def test_a_sweep_member_past_its_threshold_fails_alone(thrown, thrown_run):
    sw = js.sweep(thrown, t_end=T_END, n_frames=N_FRAMES, max_retired=[0.0, 0.01])
    assert not sw.status[0].ok and js.StatusFlag.ESCAPE in sw.status[0].flags
    assert "more than Params.max_retired" in sw.status[0].message
    assert sw.status[1].ok
    np.testing.assert_array_equal(sw.retired, [[0, 0, 0, 0], [0, 1, 1, 1]])
    np.testing.assert_array_equal(sw.frames.kind[1], thrown_run.frames.kind)
    np.testing.assert_allclose(sw.frames.x[1], thrown_run.frames.x, rtol=0, atol=1e-12)


def test_retired_particles_in_hdf5_vtu_and_checkpoint(thrown, thrown_run, tmp_path):
    path, ckpt = tmp_path / "run.h5", tmp_path / "ckpt.h5"
    res = js.simulate(thrown, t_end=T_END, n_frames=N_FRAMES, output=str(path), checkpoint=str(ckpt))
    back = io.load_result(str(path))
    np.testing.assert_array_equal(back.frames.kind, res.frames.kind)
    np.testing.assert_array_equal(back.retired, res.retired)
    assert int(back.state.kind[-1]) == js.PAD and float(back.state.m[-1]) == 0.0
    with h5py.File(path) as f:
        assert f["frame_kind"].shape == (N_FRAMES, thrown.state.n) and list(f["retired"][()]) == [0, 1, 1, 1]
    # A finished run's checkpoint gives its frames back, kinds and counts included.
    again = js.simulate(thrown, t_end=T_END, n_frames=N_FRAMES, checkpoint=str(ckpt))
    np.testing.assert_array_equal(again.frames.kind, res.frames.kind)
    np.testing.assert_array_equal(again.retired, res.retired)
    np.testing.assert_array_equal(again.frames.x, res.frames.x)
    pvd = io.write_vtu_series(str(tmp_path / "vtu"), res)
    _, data = io.read_vtu(str(tmp_path / "vtu" / "frame_00003.vtu"))
    assert pvd.endswith(".pvd") and int(data["kind"][-1]) == js.PAD and int(data["kind"][0]) != js.PAD


@pytest.mark.parametrize("value", [-0.1, 1.5, float("nan")])
def test_max_retired_outside_0_1_is_refused(thrown, value):
    bad = thrown.replace(params=thrown.params.replace(max_retired=value))
    with pytest.raises(js.ConfigError, match=r"Params.max_retired: must be"):
        js.simulate(bad, t_end=T_END, n_frames=N_FRAMES)


@pytest.mark.slow
def test_a_dam_break_splashing_over_its_walls_runs_on_where_it_may_lose_5_percent():
    """a/20, walls as high as the column (2a), to T = 8: the run-ups on both walls throw
    fluid over them. With max_retired = 5 % the member runs on, each particle that leaves
    retired and counted; with the default 1 % its member of the same sweep stops, alone."""
    dam = js.scenes.dam_break(dx=1 / 20, tank_height=2.0)
    sw = js.sweep(dam, t_end=8.0 * dam.meta["time_scale"], n_frames=13, max_retired=[0.01, 0.05])
    fluid0 = int(np.sum(np.asarray(dam.state.kind) == js.FLUID))
    strict, loose = sw.status
    assert not strict.ok and js.StatusFlag.ESCAPE in strict.flags and strict.time > 0
    assert loose.ok
    lost = sw.retired[1]
    assert np.all(np.diff(lost) >= 0) and 0.01 * fluid0 < lost[-1] <= 0.05 * fluid0
    assert np.all(sw.retired[0] <= 0.01 * fluid0)
    lower, upper = np.asarray(dam.domain.lower), np.asarray(dam.domain.upper)
    for k in range(len(sw.frames.t)):
        kind, x = sw.frames.kind[1, k], sw.frames.x[1, k]
        inside = np.all((x >= lower) & (x <= upper), axis=1)
        assert np.all(inside[kind == js.FLUID]), "a fluid particle outside the tank in a frame"
        assert int(np.sum(kind == js.FLUID)) + int(lost[k]) == fluid0
