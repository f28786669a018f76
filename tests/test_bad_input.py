"""The bad-input corpus: every front door (simulate, sweep, rollout, the scene factories,
NeighborConfig, the CLI) answers a bad input with one clear error that names the argument
and the value, before anything runs; the valid controls still run."""

import importlib
import os
import re

import numpy as np
import pytest

import jaxsph as js
from jaxsph.cli import main as cli_main


@pytest.fixture(scope="module")
def tg(tg_tiny):
    return tg_tiny


def _params(scene, **changes):
    return scene.replace(params=scene.params.replace(**changes))


# (case id, Params changes, pattern of the message)
PARAM_CASES = [
    *[(f"{name}-string", {name: "1"}, rf"Params.{name}: must be a number, got '1'")
      for name in ("h", "dt", "cfl", "cfl_viscous", "cfl_force", "rho0", "stiffness", "exponent", "p_background",
                   "p_transport", "shift_coefficient", "u_ref", "alpha", "beta", "nu", "eps", "rho_min_ratio",
                   "rho_max_ratio", "delta", "sigma")],
    *[(f"{name}-none", {name: None}, rf"Params.{name}: must be a number, got None")
      for name in ("h", "nu", "stiffness", "cfl")],
    *[(f"{name}-nan", {name: float("nan")}, rf"Params.{name}: must be a finite scalar, got nan")
      for name in ("h", "dt", "rho0", "stiffness", "p_background", "p_transport", "shift_coefficient", "alpha",
                   "nu", "eps", "rho_min_ratio", "rho_max_ratio", "delta", "sigma", "cfl")],
    ("gravity-string", {"gravity": "down"}, r"Params.gravity: must be a number or a \[2\] vector, got 'down'"),
    ("gravity-nan", {"gravity": [0.0, float("nan")]}, r"Params.gravity: must be finite numbers"),
    ("dt_tolerance-nan", {"dt_tolerance": float("nan")}, r"Params.dt_tolerance: must be a scalar > 0"),
    ("dt_tolerance-string", {"dt_tolerance": "inf"}, r"Params.dt_tolerance: must be a scalar > 0 .*got 'inf'"),
    ("cfl-50", {"cfl": 50.0}, r"Params.cfl: must be > 0 and <= 1, got 50.0"),
    ("cfl-0", {"cfl": 0.0}, r"Params.cfl: must be > 0 and <= 1, got 0.0"),
    ("cfl_viscous-2", {"cfl_viscous": 2.0}, r"Params.cfl_viscous: must be > 0 and <= 1, got 2.0"),
    ("cfl_force-0", {"cfl_force": 0.0}, r"Params.cfl_force: must be > 0 and <= 1, got 0.0"),
    ("rho0-0", {"rho0": 0.0}, r"Params.rho0: must be > 0, got 0.0"),
    ("stiffness-neg", {"stiffness": -1.0}, r"Params.stiffness: must be > 0, got -1.0"),
    ("p_transport-neg", {"p_transport": -1.0}, r"Params.p_transport: must be >= 0, got -1.0"),
    ("shift-neg", {"shift_coefficient": -20.0}, r"Params.shift_coefficient: must be >= 0, got -20.0"),
    ("u_ref-neg", {"u_ref": -1.0}, r"Params.u_ref: must be >= 0, got -1.0"),
    ("alpha-neg", {"alpha": -1.0}, r"Params.alpha: must be >= 0, got -1.0"),
    ("beta-neg", {"beta": -1.0}, r"Params.beta: must be >= 0, got -1.0"),
    ("eps-neg", {"eps": -1.0}, r"Params.eps: must be >= 0, got -1.0"),
    ("delta-neg", {"delta": -0.1}, r"Params.delta: must be >= 0, got -0.1"),
    ("rho_min-0", {"rho_min_ratio": 0.0}, r"Params.rho_min_ratio: must be > 0 and <= 1, got 0.0"),
    ("rho_min-big", {"rho_min_ratio": 1.5}, r"Params.rho_min_ratio: must be > 0 and <= 1, got 1.5"),
    ("rho_max-small", {"rho_max_ratio": 0.5}, r"Params.rho_max_ratio: must be >= 1, got 0.5"),
    ("rho_min-equal", {"rho_min_ratio": 1.0, "rho_max_ratio": 1.0}, r"Params.rho_min_ratio: must be below rho_max"),
    ("h-inf", {"h": float("inf")}, r"Params.h: must be a finite scalar, got inf"),
    ("nu-array", {"nu": np.array([0.1, 0.2])}, r"Params.nu: must be a finite scalar, got an array of shape \(2,\)"),
]


@pytest.mark.parametrize("changes,pattern", [c[1:] for c in PARAM_CASES], ids=[c[0] for c in PARAM_CASES])
def test_bad_params_leaf(tg, changes, pattern):
    with pytest.raises(js.ConfigError, match=pattern):
        js.simulate(_params(tg, **changes), 0.1)


def test_tait_exponent_is_checked_only_where_it_is_used(tg):
    tait = tg.replace(model=tg.model.replace(eos="tait"))
    with pytest.raises(js.ConfigError, match="Params.exponent: the Tait exponent must be > 0, got 0.0"):
        js.validate(_params(tait, exponent=0.0))
    js.validate(_params(tg, exponent=0.0))  # the linear EOS does not read it


RUN_CASES = [
    ("t_end-string", dict(t_end="0.1"), r"t_end: must be a finite time > 0, got '0.1'"),
    ("t_end-none", dict(t_end=None), r"t_end: must be a finite time > 0, got None"),
    ("t_end-inf", dict(t_end=float("inf")), r"t_end: must be a finite time > 0, got inf"),
    ("n_frames-string", dict(t_end=0.1, n_frames="3"), r"n_frames: must be an integer >= 1, got '3'"),
    ("n_frames-none", dict(t_end=0.1, n_frames=None), r"n_frames: must be an integer >= 1, got None"),
    ("max_steps-0", dict(t_end=0.1, max_steps=0), r"max_steps: must be an integer >= 1, got 0"),
    ("neighbors-string", dict(t_end=0.1, neighbors="dense"), r"neighbors: must be a NeighborConfig, got 'dense'"),
]


@pytest.mark.parametrize("kwargs,pattern", [c[1:] for c in RUN_CASES], ids=[c[0] for c in RUN_CASES])
def test_bad_run_argument(tg, kwargs, pattern):
    with pytest.raises(js.ConfigError, match=pattern):
        js.simulate(tg, **kwargs)


NEIGHBOR_CASES = [
    (dict(skin=float("nan")), r"NeighborConfig.skin: must be a number in \[0, 2\], got nan"),
    (dict(skin=-0.1), r"NeighborConfig.skin: must be a number in \[0, 2\], got -0.1"),
    (dict(skin="0.4"), r"NeighborConfig.skin: must be a number in \[0, 2\], got '0.4'"),
    (dict(capacity_multiplier=float("nan")), r"NeighborConfig.capacity_multiplier: .* got nan"),
    (dict(capacity_multiplier=0.5), r"NeighborConfig.capacity_multiplier: must be a number in \[1, 100\], got 0.5"),
]


@pytest.mark.parametrize("kwargs,pattern", NEIGHBOR_CASES)
def test_bad_neighbor_config(kwargs, pattern):
    with pytest.raises(js.ConfigError, match=pattern):
        js.NeighborConfig(**kwargs)


def test_output_checked_before_the_run(tg, tmp_path):
    folder = tmp_path / "a_folder"
    folder.mkdir()
    with pytest.raises(js.ConfigError, match=r"output: .*a_folder' is a folder; give the path of a file in it"):
        js.simulate(tg, 0.1, output=folder)
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(js.ConfigError, match=r"output: cannot make the folder of .*afile/run.h5"):
        js.simulate(tg, 0.1, output=afile / "run.h5")
    with pytest.raises(js.ConfigError, match=r"checkpoint: must differ from output"):
        js.simulate(tg, 0.1, output=tmp_path / "r.h5", checkpoint=tmp_path / "r.h5")
    with pytest.raises(js.ConfigError, match=r"output: must be a file path, got 3"):
        js.simulate(tg, 0.1, output=3)


UNWRITABLE = ["/proc/jaxsph-run.h5", "x" * 300 + ".h5"]  # a file system that takes no files; a name too long


@pytest.mark.parametrize("where", ["proc", "long name"])
def test_an_output_file_that_cannot_be_made_is_a_config_error_naming_it(tg, tmp_path, where):
    path = UNWRITABLE[0] if where == "proc" else str(tmp_path / UNWRITABLE[1])
    named = re.escape(repr(path))
    for argument in ("output", "checkpoint"):
        with pytest.raises(js.ConfigError, match=rf"{argument}: cannot write {named}: "):
            js.simulate(tg, 0.1, **{argument: path})
    with pytest.raises(js.ConfigError, match=rf"cannot write {named}: "):
        js.io.write_rows(path, [dict(a=1.0)])
    x = np.asarray(tg.state.x)
    with pytest.raises(js.ConfigError, match=rf"cannot write {re.escape(repr(path[:-3] + '.png'))}: "):
        js.viz.render_frame(path[:-3] + ".png", x, np.asarray(tg.state.kind), np.zeros(len(x)))
    assert not os.path.exists(path)


def test_a_domain_whose_neighbour_grid_is_too_large_is_refused(tg):
    # 64 particles in a 1,000 × 1,000 periodic box: (1,000 / (1.2 h))² cells (the 2D skin 0.2 h).
    huge = tg.replace(domain=js.Domain((0.0, 0.0), (1000.0, 1000.0), (True, True)))
    assert js.neighbors.SKIN[2] == 0.2 and float(tg.params.h) == 0.25
    with pytest.raises(js.ConfigError, match=r"domain: its neighbour grid would have 11,108,889 cells of side "
                                             r"h·\(1 \+ skin\) = 0.3 \(at most 4,194,304\); shrink the domain"):
        js.simulate(huge, 0.1)


def test_overlapping_particles_are_refused(tg):
    x = np.asarray(tg.state.x).copy()
    x[:50] = x[0]
    with pytest.raises(js.ConfigError, match=r"state.x: particles 0 and 1 overlap at .* \(50 particles share"):
        js.simulate(tg.replace(state=tg.state.replace(x=x)), 0.1)


def test_the_overlap_check_compares_the_cells_of_rows_whose_hashes_collide(tg, monkeypatch):
    validate_lib = importlib.import_module("jaxsph.run.validate")  # the module, not the function
    monkeypatch.setattr(validate_lib, "_MIX", np.zeros(3, np.int64))  # every hash the same
    js.validate(tg)  # distinct positions pass
    x = np.asarray(tg.state.x).copy()
    x[7] = x[3]
    with pytest.raises(js.ConfigError, match=r"state.x: particles 3 and 7 overlap at .* \(2 particles share"):
        js.validate(tg.replace(state=tg.state.replace(x=x)))


@pytest.mark.parametrize("field,value,pattern", [
    ("v", np.full((64, 2), "a"), r"state.v: must be numbers, got dtype <U1"),
    ("kind", np.zeros(64, float), r"state.kind: values must be FLUID=0, WALL=1 or PAD=2"),
    ("x", "positions", r"state.x: positions must have shape \[n, dim\]"),
])
def test_bad_state_leaves(tg, field, value, pattern):
    with pytest.raises(js.ConfigError, match=pattern):
        js.simulate(tg.replace(state=tg.state.replace(**{field: value})), 0.1)


def test_a_run_of_too_many_steps_is_refused_before_it_starts(tg):
    fast = np.asarray(tg.state.v).copy()
    fast[0] = [1e6, 0.0]
    with pytest.raises(js.ConfigError, match=r"t_end: 1 s needs [\d,]+ steps of dt = .* more than max_steps = 1,000,000"):
        js.simulate(tg.replace(state=tg.state.replace(v=fast)), 1.0)
    with pytest.raises(js.ConfigError, match=r"needs [\d,]+ steps .* more than max_steps = 10;"):
        js.simulate(tg, 0.1, max_steps=10)


ROLLOUT_CASES = [
    ("nu-neg", dict(params=("nu", -1.0)), r"Params.nu: must be >= 0, got -1.0"),
    ("dt-neg", dict(params=("dt", -1e-3)), r"Params.dt: must be > 0 \(or 0 to choose it .*got -0.001"),
    ("h-nan", dict(params=("h", float("nan"))), r"Params.h: must be a finite scalar, got nan"),
    ("rho0-0", dict(params=("rho0", 0.0)), r"Params.rho0: must be > 0, got 0.0"),
    ("nu-string", dict(params=("nu", "0.01")), r"Params.nu: must be a number, got '0.01'"),
    ("dt-10", dict(params=("dt", 10.0)), r"Params.dt: 10 s exceeds dt_tolerance = 1.5 times the stability limit"),
    ("capacity-0", dict(capacity_factor=0), r"capacity_factor: must be a number in \[1, 100\], got 0"),
    ("capacity-string", dict(capacity_factor="2"), r"capacity_factor: must be a number in \[1, 100\], got '2'"),
    ("n_steps-string", dict(n_steps="4"), r"n_steps: must be an integer >= 1, got '4'"),
    ("state-shape", dict(state="bad"), r"state.v: expected shape \(63, 2\) for 63 particles, got \(64, 2\)"),
]


@pytest.mark.parametrize("kwargs,pattern", [c[1:] for c in ROLLOUT_CASES], ids=[c[0] for c in ROLLOUT_CASES])
def test_rollout_validates_what_it_is_handed(tg, kwargs, pattern):
    kwargs = dict(kwargs)
    if "params" in kwargs:
        name, value = kwargs.pop("params")
        kwargs["params"] = tg.params.replace(**{name: value})
    if kwargs.get("state") == "bad":
        kwargs["state"] = tg.state.replace(x=np.asarray(tg.state.x)[:63])
    kwargs.setdefault("n_steps", 4)
    with pytest.raises(js.ConfigError, match=pattern):
        js.rollout(tg, save_every=1 if isinstance(kwargs["n_steps"], str) else 2, **kwargs)


def test_rollout_with_validate_false_skips_the_checks(tg):
    """The documented escape hatch for a loss evaluated many times: no host checks."""
    traj = js.rollout(tg, tg.params.replace(nu=-1.0, dt=1e-4), n_steps=2, save_every=1, validate=False)
    assert traj.x.shape == (2,) + np.shape(tg.state.x)


SCENE_CASES = [
    ("taylor_green", dict(c0=-1.0), r"taylor_green: c0 must be > 0 and finite, got -1.0"),
    ("taylor_green", dict(c0=0), r"taylor_green: c0 must be > 0 and finite, got 0"),
    ("taylor_green", dict(nx="abc"), r"taylor_green: nx must be an integer >= 4, got 'abc'"),
    ("taylor_green", dict(nx=8.5), r"taylor_green: nx must be an integer >= 4, got 8.5"),
    ("taylor_green", dict(dtype=np.int32), r"taylor_green: dtype must be float32 or float64"),
    ("taylor_green", dict(h_over_dx=float("nan")), r"taylor_green: h_over_dx must be > 0 and finite, got nan"),
    ("dam_break", dict(rho0=-1.0), r"dam_break: rho0 must be > 0 and finite, got -1.0"),
    ("dam_break", dict(dx="one"), r"dam_break: dx must be > 0 and finite, got 'one'"),
    ("dam_break", dict(column_height=None), r"dam_break: column_height must be > 0 and finite, got None"),
    ("dam_break", dict(alpha=-0.1), r"dam_break: alpha must be >= 0 and finite, got -0.1"),
    ("droplet", dict(radius=-1.0), r"droplet: radius must be > 0 and finite, got -1.0"),
    ("droplet", dict(amplitude=1.5), r"droplet: amplitude must be in \[0, 1\) and finite, got 1.5"),
    ("droplet", dict(sigma=-1.0), r"droplet: sigma must be >= 0 and finite, got -1.0"),
    ("square_droplet", dict(half_width=0.0), r"square_droplet: half_width must be > 0 and finite, got 0.0"),
    ("hydrostatic_tank", dict(height=-1.0), r"hydrostatic_tank: height must be > 0 and finite, got -1.0"),
    ("couette", dict(mach=0), r"couette: mach must be > 0 and finite, got 0"),
    ("poiseuille", dict(nu=0.0), r"poiseuille: nu must be > 0 and finite, got 0.0"),
    ("poiseuille", dict(ny=True), r"poiseuille: ny must be an integer >= 4, got True"),
    ("lid_driven_cavity", dict(reynolds=-1.0), r"lid_driven_cavity: reynolds must be > 0 and finite, got -1.0"),
    ("lid_driven_cavity", dict(lid_speed="1"), r"lid_driven_cavity: lid_speed must be > 0 and finite, got '1'"),
]


@pytest.mark.parametrize("name,kwargs,pattern", SCENE_CASES,
                         ids=[f"{c[0]}-{next(iter(c[1]))}" for c in SCENE_CASES])
def test_bad_scene_factory_argument(name, kwargs, pattern):
    with pytest.raises(js.ConfigError, match=pattern):
        getattr(js.scenes, name)(**kwargs)


SWEEP_CASES = [
    (dict(nu=["a", "b"]), r"sweep: axis 'nu' must hold numbers, got \['a', 'b'\]"),
    (dict(nu=[0.01], batch_size=0), r"sweep: batch_size must be an integer >= 1, got 0"),
    (dict(nu=[0.01], batch_size=1.5), r"sweep: batch_size must be an integer >= 1, got 1.5"),
    (dict(nu=[0.01], vectorize=True), r"sweep: vectorize must be an integer >= 1, got True"),
    (dict(nu=[0.01], max_steps=0), r"max_steps: must be an integer >= 1, got 0"),
    (dict(nu=[0.01, -0.01]), r"Params.nu: must be >= 0, got -0.01"),
]


@pytest.mark.parametrize("kwargs,pattern", SWEEP_CASES)
def test_bad_sweep_argument(tg, kwargs, pattern):
    with pytest.raises(js.ConfigError, match=pattern):
        js.sweep(tg, 0.1, **kwargs)


def test_the_controls_still_run(tg):
    res = js.simulate(tg, 0.01, n_frames=2)
    assert res.status.ok and res.frames.t.tolist() == [0.0, 0.01]
    sw = js.sweep(tg, 0.01, n_frames=2, nu=[0.01, 0.02])
    assert all(s.ok for s in sw.status)
    traj = js.rollout(tg, tg.params.replace(dt=1e-4), n_steps=2, save_every=1)
    assert int(traj.status) == 0


# ----------------------------------------------------------------------------- the CLI


def _corrupt_run(tmp_path):
    folder = tmp_path / "corrupt"
    folder.mkdir()
    (folder / "trajectory.h5").write_bytes(b"not an HDF5 file")
    return folder


def _truncated_checkpoint(tmp_path):
    folder = tmp_path / "resume"
    folder.mkdir()
    (folder / "checkpoint.h5").write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 40)
    return folder


def _afile(tmp_path):
    path = tmp_path / "afile"
    path.write_text("x")
    return path


def _earlier_run(tmp_path):
    folder = tmp_path / "earlier"
    folder.mkdir()
    (folder / "trajectory.h5").write_bytes(b"")
    return folder


TG = ["run", "taylor_green", "--quiet", "--set", "nx=8", "--set", "h_over_dx=2.0", "--t-end", "0.001"]

# (argv, a function of tmp_path giving a path to append to argv or None, words the line must hold)
CLI_CASES = [
    (["run", "taylor_green", "--set", "nx=abc"], None, ["nx", "'abc'"]),
    (["run", "taylor_green", "--set", "nu=abc"], None, ["Params.nu", "'abc'"]),
    (["run", "taylor_green", "--set", "gravity=yes"], None, ["gravity", "params.gravity=", "model.gravity="]),
    (["run", "dam_break", "--set", "dx=one"], None, ["dx", "'one'"]),
    (["run", "droplet", "--set", "radius=-1"], None, ["radius", "-1"]),
    (["run", "couette", "--set", "mach=0"], None, ["mach", "0"]),
    (["run", "taylor_green", "--set", "cfl=50"], None, ["Params.cfl", "50"]),
    (["run", "taylor_green", "--set", "model.gravity=yes"], None, ["Model.gravity", "'yes'"]),
    (["run", "taylor_green", "--set", "params.nu=-1"], None, ["Params.nu", "-1"]),
    (["run", "taylor_green", "--set", "foo.nu=1"], None, ["foo.nu", "prefix"]),
    (["run", "taylor_green", "--set", "model.nx=9"], None, ["model.nx", "'nx'"]),
    (["run", "taylor_green", "--set", "kernel=gauss"], None, ["Model.kernel", "'gauss'"]),
    (["run", "taylor_green", "--set", "nx"], None, ["--set", "'nx'"]),
    (["run", "taylor_green", "--set", "dtype=float16"], None, ["dtype", "float16"]),
    (["run", "taylor_green", "--set", "h_over_dx=-1"], None, ["h_over_dx", "-1"]),
    (["run", "no_such_scene"], None, ["scene", "'no_such_scene'"]),
    (["run", "taylor_green", "--field", "bogus"], None, ["--field", "bogus"]),
    (["run", "taylor_green", "--frames", "0"], None, ["--frames", "0"]),
    (["run", "taylor_green", "--frames", "abc"], None, ["--frames", "'abc'"]),
    (["run", "taylor_green", "--t-end", "abc"], None, ["--t-end", "'abc'"]),
    (["run", "taylor_green", "--t-end", "-1"], None, ["t_end", "-1"]),
    (["run", "taylor_green", "--out", "/proc/x"], None, ["--out", "/proc/x"]),
    (TG + ["--out"], _afile, ["--out", "afile", "not a folder"]),
    (TG + ["--out"], lambda p: _afile(p) / "sub", ["--out", "afile/sub"]),
    (TG + ["--out"], _earlier_run, ["--out", "earlier", "--overwrite"]),
    (TG + ["--checkpoint", "--out"], _truncated_checkpoint, ["checkpoint", "resume/checkpoint.h5", "not a readable"]),
    (["render"], _corrupt_run, ["render", "trajectory.h5", "not a readable"]),
    (["render", "/nonexistent/folder"], None, ["render", "/nonexistent/folder"]),
    (["render", "/tmp", "--field", "bogus"], None, ["--field", "bogus"]),
    ([], None, ["command"]),
    (["run", "taylor_green", "--set", "viscosityy=1"], None, ["viscosityy", "unknown key"]),
]


@pytest.mark.parametrize("argv,path,words", CLI_CASES, ids=[" ".join(c[0][:4]) + f"-{i}" for i, c in enumerate(CLI_CASES)])
def test_cli_bad_input_exits_2_with_one_line(argv, path, words, tmp_path, capsys):
    argv = list(argv) + ([str(path(tmp_path))] if path else [])
    assert cli_main(argv) == 2
    captured = capsys.readouterr()
    lines = [line for line in captured.err.splitlines() if line.strip()]
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("jaxsph: error: ")
    for word in words:
        assert word in lines[0], (word, lines[0])


def test_cli_overwrite_replaces_an_earlier_run(tmp_path, capsys):
    out = tmp_path / "run"
    base = TG + ["--out", str(out), "--no-files"]
    assert cli_main(base + ["--frames", "4"]) == 0
    assert (out / "frame_00003.png").exists()
    assert cli_main(base + ["--frames", "2"]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert cli_main(base + ["--frames", "2", "--overwrite"]) == 0
    assert not (out / "frame_00003.png").exists() and (out / "frame_00001.png").exists()
    assert js.io.load_result(out / "trajectory.h5").frames.t.tolist() == [0.0, 0.001]


def test_cli_inf_literal_and_prefixed_keys(tmp_path, capsys):
    out = tmp_path / "inf"
    code = cli_main(TG + ["--set", "dt_tolerance=inf", "--set", "model.gravity=False", "--set", "params.nu=0.02",
                          "--out", str(out), "--no-render", "--no-files"])
    assert code == 0
    back = js.io.load_result(out / "trajectory.h5")
    assert float(back.params.dt_tolerance) == float("inf") and float(back.params.nu) == pytest.approx(0.02)


def test_cli_failed_run_prints_the_simulation_error_and_keeps_it(tmp_path, capsys):
    import h5py

    out = tmp_path / "fail"
    code = cli_main(TG + ["--set", "rho_max_ratio=1.0000001", "--out", str(out), "--no-render", "--no-files"])
    assert code == 1
    err = capsys.readouterr().err
    assert "simulation failed at step" in err and "density" in err and "stability limits allow" in err
    with h5py.File(out / "trajectory.h5") as f:
        assert "simulation failed at step" in f.attrs["message"]
        assert int(f.attrs["fail_step"]) >= 0 and float(f.attrs["stable_dt"]) > 0
    assert not os.path.exists(out / "movie.mp4") or os.path.getsize(out / "movie.mp4") > 0


def test_the_corpus_ran_and_is_large(request):
    """The cases of this file's tables that ran and passed in this session (the tests before
    this one, which runs last in the file): every collected case, at least 80 of the API's and
    25 of the CLI's. Skipped where the file was not collected whole (a ``-k`` selection)."""
    from conftest import PASSED

    here = request.node.module
    cases = [item for item in request.session.items
             if getattr(item, "module", None) is here and hasattr(item, "callspec")]
    tables = (len(PARAM_CASES) + len(RUN_CASES) + len(NEIGHBOR_CASES) + len(ROLLOUT_CASES) + len(SCENE_CASES)
              + len(SWEEP_CASES))
    cli = [item for item in cases if item.originalname == "test_cli_bad_input_exits_2_with_one_line"]
    api = [item for item in cases if item.originalname in (
        "test_bad_params_leaf", "test_bad_run_argument", "test_bad_neighbor_config",
        "test_rollout_validates_what_it_is_handed", "test_bad_scene_factory_argument", "test_bad_sweep_argument")]
    if len(api) < tables or len(cli) < len(CLI_CASES):
        pytest.skip("the corpus was not collected whole")
    passed = [item for item in api + cli if item.nodeid in PASSED]
    assert len(passed) == len(api) + len(cli)
    assert len(api) >= 80 and len(cli) >= 25
