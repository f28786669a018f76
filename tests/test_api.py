"""The public surface users' scripts rely on."""

import jaxsph as js


def test_exported_names_are_pinned():
    assert sorted(js.__all__) == sorted([
        "ConfigError", "Domain", "FLUID", "Frames", "INFLOW", "Model", "NeighborConfig", "OUTFLOW", "PAD", "Params",
        "Result", "Scene", "SimulationError", "State", "Status", "StatusFlag", "SweepResult",
        "Trajectory", "WALL", "density", "eos", "forces", "interpolate", "io", "kernels", "make_simulation",
        "probes", "rollout", "scenes", "schemes", "simulate", "surface_tension", "sweep", "terms", "timestep",
        "validate", "viz", "walls", "Zone", "zones",
    ])
    for name in js.__all__:
        assert hasattr(js, name)


def test_kernel_api_of_the_design_brief():
    k = js.kernels.cubic_spline(dim=2)
    for method in ("w", "dw_dr", "laplacian", "grad_w"):
        assert callable(getattr(k, method))
    for factory in ("cubic_spline", "wendland_c2", "quintic_spline"):
        assert callable(getattr(js.kernels, factory))


def test_status_messages_are_words():
    assert js.Status(0).ok and js.Status(0).message == "ok"
    s = js.Status(int(js.StatusFlag.TIMESTEP | js.StatusFlag.DENSITY), step=3, time=0.1, particle=2)
    assert not s.ok
    assert "time step" in s.message and "density" in s.message
    assert js.Status(int(js.StatusFlag.NEIGHBOR_OVERFLOW)).ok


def test_scenes_of_the_design_brief_exist():
    for name in ("taylor_green", "poiseuille", "couette", "hydrostatic_tank", "lid_driven_cavity", "dam_break",
                 "droplet", "square_droplet", "open_channel", "cylinder_channel"):
        assert callable(getattr(js.scenes, name))


def test_the_incompressible_schemes_names():
    import inspect

    assert "scheme" in inspect.signature(js.scenes.dam_break).parameters
    assert "scheme" in inspect.signature(js.scenes.hydrostatic_tank).parameters
    assert js.Model(density="summation", scheme="dfsph", solver_iterations=3).solver_iterations == 3
    for leaf in ("cfl_velocity", "solver_tolerance", "divergence_tolerance", "min_iterations", "max_iterations",
                 "relaxation", "warm_start"):
        assert hasattr(js.Params(), leaf)
    assert int(js.StatusFlag.SOLVER) == 128
    assert "dfsph" in js.schemes.SCHEMES
