"""Bad input raises ConfigError before tracing, naming the argument, the value and what is valid."""

import numpy as np
import pytest

import jaxsph as js


@pytest.fixture(scope="module")
def scene(tg_tiny):
    return tg_tiny


def _with_state(scene, **changes):
    return scene.replace(state=scene.state.replace(**changes))


def _with_params(scene, **changes):
    return scene.replace(params=scene.params.replace(**changes))


def test_wrong_position_shape(scene):
    with pytest.raises(js.ConfigError, match=r"state.x: positions must have shape \[n, dim\]"):
        js.simulate(_with_state(scene, x=np.zeros((64, 2, 1), np.float32)), 0.1)


def test_wrong_velocity_shape(scene):
    with pytest.raises(js.ConfigError, match=r"state.v: expected shape \(64, 2\) for 64 particles, got \(64, 3\)"):
        js.simulate(_with_state(scene, v=np.zeros((64, 3), np.float32)), 0.1)


def test_dimension_mismatch(scene):
    with pytest.raises(js.ConfigError, match="positions are 2-D but Model.dim = 3"):
        js.simulate(scene.replace(model=scene.model.replace(dim=3)), 0.1)


def test_non_finite_position(scene):
    x = np.asarray(scene.state.x).copy()
    x[5, 1] = np.nan
    with pytest.raises(js.ConfigError, match="non-finite position at particle 5"):
        js.simulate(_with_state(scene, x=x), 0.1)


def test_non_finite_velocity(scene):
    v = np.asarray(scene.state.v).copy()
    v[3, 0] = np.inf
    with pytest.raises(js.ConfigError, match="state.v: non-finite velocities"):
        js.simulate(_with_state(scene, v=v), 0.1)


@pytest.mark.parametrize("h", [0.0, -0.1])
def test_non_positive_h(scene, h):
    with pytest.raises(js.ConfigError, match=f"Params.h: the support radius must be > 0, got {h}"):
        js.simulate(_with_params(scene, h=h), 0.1)


def test_negative_dt(scene):
    with pytest.raises(js.ConfigError, match="Params.dt: must be > 0 .or 0 to choose it.*got -0.001"):
        js.simulate(_with_params(scene, dt=-1e-3), 0.1)


@pytest.mark.parametrize("value", [0.0, -1.0, float("nan")])
def test_bad_dt_tolerance(scene, value):
    with pytest.raises(js.ConfigError, match=r"Params.dt_tolerance: must be a scalar > 0 \(inf disables the check\)"):
        js.simulate(_with_params(scene, dt_tolerance=value), 0.1)


def test_non_scalar_param(scene):
    with pytest.raises(js.ConfigError, match="Params.nu: must be a finite scalar"):
        js.simulate(_with_params(scene, nu=np.array([0.1, 0.2])), 0.1)


def test_negative_viscosity(scene):
    with pytest.raises(js.ConfigError, match="Params.nu: must be >= 0, got -0.01"):
        js.simulate(_with_params(scene, nu=-0.01), 0.1)


def test_negative_mass(scene):
    m = np.asarray(scene.state.m).copy()
    m[0] = -1.0
    with pytest.raises(js.ConfigError, match="state.m: masses must be finite and >= 0, got minimum -1.0"):
        js.simulate(_with_state(scene, m=m), 0.1)


def test_non_positive_density(scene):
    rho = np.asarray(scene.state.rho).copy()
    rho[2] = 0.0
    with pytest.raises(js.ConfigError, match="state.rho: densities must be finite and > 0, got minimum 0.0"):
        js.simulate(_with_state(scene, rho=rho), 0.1)


def test_unknown_kind(scene):
    kind = np.asarray(scene.state.kind).copy()
    kind[0] = 7
    with pytest.raises(js.ConfigError, match="state.kind: values must be FLUID=0, WALL=1 or PAD=2"):
        js.simulate(_with_state(scene, kind=kind), 0.1)


def test_gravity_needs_a_vector(scene):
    sc = _with_params(scene.replace(model=scene.model.replace(gravity=True)), gravity=9.81)
    with pytest.raises(js.ConfigError, match=r"Params.gravity: Model.gravity needs a finite \[2\] vector"):
        js.simulate(sc, 0.1)


@pytest.mark.parametrize(
    "field,value,valid",
    [("kernel", "gauss", "cubic_spline"), ("density", "sph", "summation"), ("eos", "stiffened", "tait"),
     ("viscosity", "xsph", "morris"), ("integrator", "rk4", "leapfrog"), ("walls", "mirror", "no_slip"),
     ("surface_tension", "akinci", "cohesion")],
)
def test_unknown_model_option_lists_the_valid_ones(field, value, valid):
    with pytest.raises(js.ConfigError, match=f"Model.{field}: unknown option '{value}'; valid options are .*{valid}"):
        js.Model(**{field: value})


def test_bad_model_dim_and_flags():
    with pytest.raises(js.ConfigError, match="Model.dim: must be 1, 2 or 3, got 4"):
        js.Model(dim=4)
    with pytest.raises(js.ConfigError, match="Model.gravity: must be True or False, got 1"):
        js.Model(gravity=1)
    with pytest.raises(js.ConfigError, match="Model.wall_suction: must be True or False, got 'no'"):
        js.Model(wall_suction="no")
    with pytest.raises(js.ConfigError, match="Model.wall_suction: False floors the wall pressure, but walls='none'"):
        js.Model(wall_suction=False)
    with pytest.raises(js.ConfigError, match="Model.particle_shifting: needs integrator='leapfrog'"):
        js.Model(particle_shifting=True, integrator="symplectic_euler")
    with pytest.raises(js.ConfigError, match="choose transport_velocity or particle_shifting"):
        js.Model(particle_shifting=True, transport_velocity=True)


def test_particle_outside_closed_domain(scene):
    sc = scene.replace(domain=js.Domain((0.0, 0.0), (0.5, 1.0), (False, True)))
    with pytest.raises(js.ConfigError, match=r"state.x: fluid particle \d+ at .* lies outside the domain"):
        js.simulate(sc, 0.1)


@pytest.mark.parametrize("t_end", [0.0, -1.0, float("nan")])
def test_bad_t_end(scene, t_end):
    with pytest.raises(js.ConfigError, match="t_end: must be a finite time > 0"):
        js.simulate(scene, t_end)


@pytest.mark.parametrize("n_frames", [0, -2, 2.5, True])
def test_bad_n_frames(scene, n_frames):
    with pytest.raises(js.ConfigError, match="n_frames: must be an integer >= 1"):
        js.simulate(scene, 0.1, n_frames=n_frames)


def test_cutoff_larger_than_half_the_periodic_box(scene):
    with pytest.raises(js.ConfigError, match=r"cut-off h·\(1 \+ skin\) = 0.54 must be below half the periodic box"):
        js.simulate(_with_params(scene, h=0.45), 0.1)


def test_bad_domain():
    with pytest.raises(js.ConfigError, match="Domain: need finite lower < upper"):
        js.Domain((0.0, 1.0), (1.0, 1.0), (True, True))
    with pytest.raises(js.ConfigError, match="one entry per axis"):
        js.Domain((0.0, 0.0), (1.0, 1.0), (True,))


def test_bad_rollout_arguments(scene):
    with pytest.raises(js.ConfigError, match="n_steps: must be an integer >= 1, got 0"):
        js.rollout(scene, n_steps=0)
    with pytest.raises(js.ConfigError, match="save_every: must be a positive divisor of n_steps = 10, got 3"):
        js.rollout(scene, n_steps=10, save_every=3)


def test_bad_scene_arguments():
    with pytest.raises(js.ConfigError, match="taylor_green: nx must be an integer >= 4, got 2"):
        js.scenes.taylor_green(nx=2)
    with pytest.raises(js.ConfigError, match="taylor_green: reynolds must be > 0"):
        js.scenes.taylor_green(nx=8, reynolds=-1.0)


def test_config_error_is_a_value_error():
    assert issubclass(js.ConfigError, ValueError)
    assert issubclass(js.SimulationError, RuntimeError)


def test_time_steps_in_words_give_one_step_or_the_range_and_mean():
    from jaxsph.results import dt_words

    assert dt_words(2.5e-3, 2.5e-3, 2.5e-3) == "0.0025 s"
    assert dt_words(2.5e-3, 2.50001e-3, 2.50004e-3) == "0.0025 s"  # equal to four digits
    assert dt_words(1.9e-3, 1.2e-3, 2.5e-3) == "0.0012-0.0025 s (mean 0.0019 s)"
    assert dt_words(1e-3, float("inf"), 0.0) == "0.001 s"  # no step taken
