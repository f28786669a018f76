"""The scheme contract (`jaxsph.schemes`): names resolve to entries, and the run layer takes a
frame's pressure from what the scheme keeps of its carry state, through frames, the HDF5
output, checkpoints and sweeps."""

import dataclasses

import h5py
import numpy as np
import pytest

import jaxsph as js
from jaxsph import model as model_lib
from jaxsph import schemes
from jaxsph.schemes import wcsph


def test_names_resolve_to_the_scheme_entries():
    assert schemes.resolve(js.Model()) is schemes.SCHEMES["wcsph_leapfrog"]
    assert schemes.resolve(js.Model(integrator="symplectic_euler")) is schemes.SCHEMES["wcsph_symplectic_euler"]
    assert schemes.resolve(js.Model(density="summation", scheme="dfsph")) is schemes.SCHEMES["dfsph"]
    assert js.Model().scheme == "wcsph"


def test_unknown_scheme_is_a_config_error():
    with pytest.raises(js.ConfigError,
                       match=r"Model.scheme: unknown option 'iisph'; valid options are \['wcsph', 'dfsph'.*\]"):
        js.Model(scheme="iisph")


def test_a_scheme_without_an_entry_is_a_config_error(monkeypatch):
    monkeypatch.setattr(model_lib, "SCHEME_CHOICES", ("wcsph", "unregistered"))
    with pytest.raises(js.ConfigError, match="Model.scheme: no scheme entry 'unregistered'"):
        schemes.resolve(js.Model(scheme="unregistered"))


def _vertical_acceleration(own):
    return own.acc[..., -1]  # a sweep's carry has a leading member axis


def _kept_pressure(model, rho, kept, params):
    return 2.0 * kept


# Leapfrog WCSPH whose frames report 2·a_y (the cached vertical acceleration) as pressure:
# a value that lives only in the scheme's carry state, not in the State.
KEPT = dataclasses.replace(wcsph.LEAPFROG, name="kept", frame=_vertical_acceleration, pressure=_kept_pressure)


@pytest.fixture(scope="module")
def kept_scene():
    schemes.register("kept", KEPT, replace=True)
    base = js.scenes.hydrostatic_tank(nx=8, dtype=np.float64)
    return base, base.replace(model=base.model.replace(scheme="kept"))


def test_a_scheme_not_ready_for_a_mesh_is_refused_on_one(kept_scene):
    """A registered scheme runs split over devices only where it says so (`mesh_ready`)."""
    schemes.register("kept_alone", dataclasses.replace(KEPT, name="kept_alone", mesh_ready=False), replace=True)
    base, _ = kept_scene
    alone = base.replace(model=base.model.replace(scheme="kept_alone"))
    with pytest.raises(js.ConfigError, match="mesh: Model.scheme = 'kept_alone' runs on one device"):
        js.simulate(alone, 0.01, 2, mesh=1)


def test_register_refuses_the_wcsph_names_and_silent_overwrites(kept_scene):
    for name in ("wcsph", "wcsph_leapfrog", ""):
        with pytest.raises(js.ConfigError, match="schemes.register: a scheme name must be"):
            schemes.register(name, KEPT)
    with pytest.raises(js.ConfigError, match="'kept' is registered already"):
        schemes.register("kept", KEPT)
    assert "kept" in model_lib.SCHEME_CHOICES


@pytest.mark.slow
def test_frame_pressure_comes_from_the_scheme_state(kept_scene, tmp_path):
    base, scene = kept_scene
    res = js.simulate(scene, t_end=0.04, n_frames=3, output=tmp_path / "run.h5")
    ref = js.simulate(base, t_end=0.04, n_frames=3)
    # The same step: the states are those of leapfrog WCSPH, only the reported pressure differs.
    np.testing.assert_array_equal(res.frames.x, ref.frames.x)
    np.testing.assert_array_equal(res.frames.rho, ref.frames.rho)
    # At t = 0 the cached acceleration is the right-hand side's at the initial state.
    a0 = np.asarray(js.make_simulation(base).derivatives(base.state, base.params).acc)[:, -1]
    np.testing.assert_allclose(res.frames.p[0], 2.0 * a0, rtol=1e-10, atol=1e-10)
    assert not np.allclose(res.frames.p, ref.frames.p)
    with h5py.File(tmp_path / "run.h5") as f:
        np.testing.assert_array_equal(f["p"][()], res.frames.p)


def test_kept_pressure_survives_a_checkpoint(kept_scene, tmp_path):
    _, scene = kept_scene
    path = tmp_path / "c.h5"
    whole = js.simulate(scene, t_end=0.04, n_frames=3)
    js.simulate(scene, t_end=0.02, n_frames=2, checkpoint=tmp_path / "other.h5")  # a different run
    first = js.simulate(scene, t_end=0.04, n_frames=3, checkpoint=path)
    again = js.simulate(scene, t_end=0.04, n_frames=3, checkpoint=path)  # read back from the file
    with h5py.File(path) as f:
        assert "frames/kept" in f
    for res in (first, again):
        np.testing.assert_array_equal(res.frames.p, whole.frames.p)


def test_sweep_members_report_their_own_kept_pressure(kept_scene):
    _, scene = kept_scene
    sw = js.sweep(scene, t_end=0.02, n_frames=2, alpha=[0.05, 0.2])
    for b, alpha in enumerate([0.05, 0.2]):
        solo = js.simulate(scene.replace(params=scene.params.replace(alpha=alpha)), t_end=0.02, n_frames=2)
        np.testing.assert_allclose(sw.frames.p[b], solo.frames.p, rtol=1e-10, atol=1e-10)


def test_a_scheme_registered_again_under_its_name_builds_a_new_program(kept_scene):
    """The compiled programs are keyed by the scheme entry, not only by the Model's name for it."""
    _, scene = kept_scene
    first = js.simulate(scene, t_end=0.02, n_frames=2)
    tripled = dataclasses.replace(KEPT, pressure=lambda model, rho, kept, params: 3.0 * kept)
    try:
        schemes.register("kept", tripled, replace=True)
        again = js.simulate(scene, t_end=0.02, n_frames=2)
    finally:
        schemes.register("kept", KEPT, replace=True)
    np.testing.assert_allclose(again.frames.p, 1.5 * first.frames.p, rtol=1e-12)
    np.testing.assert_array_equal(again.frames.x, first.frames.x)
