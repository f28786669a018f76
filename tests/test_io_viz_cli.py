"""Files (atomic writes, HDF5, VTU, checkpoint/resume), rendering (PNG, MP4/GIF, marching
squares/cubes surfaces) and the command line."""

import os
import signal
import subprocess
import sys
import textwrap
import time
import warnings

import h5py
import imageio.v2 as imageio
import numpy as np
import pytest

import jaxsph as js
from jaxsph import io, viz
from jaxsph.cli import main as cli_main
from conftest import kill_when, run_python


@pytest.fixture(scope="module")
def short_run(tgv_small, tmp_path_factory):
    path = tmp_path_factory.mktemp("h5") / "run.h5"
    res = js.simulate(tgv_small, t_end=0.02, n_frames=5, output=str(path))
    return res, str(path)


def test_atomic_path_leaves_the_target_alone_on_failure(tmp_path):
    target = tmp_path / "data.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), io.atomic_path(target) as tmp:
        with open(tmp, "w") as f:
            f.write("partial")
        raise RuntimeError("crash")
    assert target.read_text() == "old"
    assert sorted(os.listdir(tmp_path)) == ["data.txt"]
    with io.atomic_path(target) as tmp, open(tmp, "w") as f:
        f.write("new")
    assert target.read_text() == "new"


def test_write_rows_table(tmp_path):
    import csv

    path = tmp_path / "table.csv"
    io.write_rows(path, [dict(name="a", n=3, error=0.123456789), dict(name="b", n=4, error=float("nan"))])
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows == [dict(name="a", n="3", error="0.123457"), dict(name="b", n="4", error="nan")]
    assert sorted(os.listdir(tmp_path)) == ["table.csv"]


def test_hdf5_trajectory_round_trip(short_run, tmp_path):
    res, path = short_run
    back = io.load_result(path)
    for name in ("t", "x", "v", "rho", "p"):
        np.testing.assert_array_equal(getattr(back.frames, name), getattr(res.frames, name))
    np.testing.assert_array_equal(back.kind, res.kind)
    assert back.steps == res.steps and back.dt == res.dt
    assert float(back.params.nu) == float(res.params.nu)
    np.testing.assert_array_equal(np.asarray(back.params.gravity), np.asarray(res.params.gravity))
    with h5py.File(path) as f:
        assert io.model_from_json(f.attrs["model"]) == res.scene.model
        assert f.attrs["scene"] == "taylor_green"
    again = tmp_path / "again.h5"
    io.save_result(again, res)
    np.testing.assert_array_equal(io.load_result(again).frames.x, res.frames.x)


def test_vtu_series_round_trip(short_run, tmp_path):
    res, _ = short_run
    pvd = io.write_vtu_series(tmp_path / "vtu", res)
    text = open(pvd).read()
    assert text.count("<DataSet") == len(res.frames.t)
    points, data = io.read_vtu(tmp_path / "vtu" / "frame_00003.vtu")
    np.testing.assert_allclose(points[:, :2], res.frames.x[3], rtol=0, atol=0)
    np.testing.assert_array_equal(points[:, 2], 0.0)
    np.testing.assert_allclose(data["pressure"], res.frames.p[3])
    np.testing.assert_allclose(data["velocity"][:, :2], res.frames.v[3])
    np.testing.assert_array_equal(data["kind"], res.kind)


_RESUME_SCRIPT = textwrap.dedent(
    """
    import sys, jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np, jaxsph as js
    scene = js.scenes.taylor_green(nx=16, reynolds=100.0, h_over_dx=3.0, dtype=np.float64)
    res = js.simulate(scene, t_end=0.3, n_frames=61, checkpoint=sys.argv[1], output=sys.argv[1] + ".traj.h5")
    np.save(sys.argv[2], res.frames.x)
    """
)


@pytest.mark.slow
def test_checkpoint_resume_is_bitwise_equal_to_an_uninterrupted_run(tmp_path):
    script = tmp_path / "run.py"
    script.write_text(_RESUME_SCRIPT)
    ckpt = tmp_path / "ckpt.h5"

    def five_frames():
        if not ckpt.exists():
            return False
        with h5py.File(ckpt) as f:
            return len(f["frames/t"]) >= 5

    kill_when([script, ckpt, tmp_path / "killed.npy"], five_frames)
    assert not (tmp_path / "killed.npy").exists()
    with h5py.File(ckpt) as f:
        assert 5 <= len(f["frames/t"]) < 61
    # The killed run left its partial trajectory under a temporary name.
    assert list(tmp_path.glob(".tmp-ckpt.h5.traj.h5-*"))
    assert run_python([script, ckpt, tmp_path / "resumed.npy"]) == 0
    assert not list(tmp_path.glob(".tmp-*")), "the resumed run left a temporary file"
    assert len(io.load_result(str(ckpt) + ".traj.h5").frames.t) == 61
    assert run_python([script, tmp_path / "fresh.h5", tmp_path / "fresh.npy"]) == 0
    a, b = np.load(tmp_path / "resumed.npy"), np.load(tmp_path / "fresh.npy")
    assert a.shape == (61,) + a.shape[1:]
    np.testing.assert_array_equal(a, b)


def test_checkpoint_of_another_run_is_refused(tgv_small, tmp_path):
    ckpt = str(tmp_path / "c.h5")
    js.simulate(tgv_small, t_end=0.01, n_frames=3, checkpoint=ckpt)
    other = tgv_small.replace(params=tgv_small.params.replace(nu=0.02))
    with pytest.raises(js.ConfigError, match="checkpoint: .* belongs to another run"):
        js.simulate(other, t_end=0.01, n_frames=3, checkpoint=ckpt)


def test_progress_bar_reports_steps_per_second(tgv_small, capsys):
    res = js.simulate(tgv_small, t_end=0.01, n_frames=3, progress=True)
    err = capsys.readouterr().err
    assert "taylor_green" in err and "steps/s" in err
    # Simulated time with a few significant digits, and the step count of the run.
    assert "t = 0.01/0.01 s" in err and f"{res.steps} steps" in err


def test_render_png_mp4_and_gif(short_run, tmp_path):
    res, _ = short_run
    png = viz.render_frame(str(tmp_path / "f.png"), res.frames.x[-1], res.kind, viz.field_values(res.frames, 4, "pressure"),
                           "pressure", size_px=(640, 480))
    assert imageio.imread(png).shape[:2] == (480, 640)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mp4 = viz.animate(str(tmp_path / "m.mp4"), res, size_px=(640, 480))
    assert not [w for w in caught if "fork" in str(w.message)], "the MP4 writer showed JAX's fork warning"
    reader = imageio.get_reader(mp4)
    assert reader.count_frames() == len(res.frames.t)
    assert reader.get_data(0).shape[:2] == (480, 640)
    gif = viz.animate(str(tmp_path / "m.gif"), res, field="density", size_px=(320, 240))
    assert os.path.getsize(gif) > 1000 and len(imageio.mimread(gif)) == len(res.frames.t)
    paths = viz.render_result(str(tmp_path), res)
    assert len(paths) == 3 and all(os.path.getsize(p) > 1000 for p in paths)
    with pytest.raises(ValueError, match="field: unknown field 'vorticity'"):
        viz.field_values(res.frames, 0, "vorticity")


def _ball(dim, radius, dx):
    axis = np.arange(-radius, radius + dx / 2, dx)
    axis = axis[:-1] + dx / 2 if len(axis) % 2 == 0 else axis
    grid = np.stack([g.ravel() for g in np.meshgrid(*([axis] * dim), indexing="ij")], axis=1)
    x = grid[np.linalg.norm(grid, axis=1) < radius]
    return x, np.full(len(x), 1000.0 * dx**dim), np.full(len(x), 1000.0), np.zeros(len(x), np.int32)


def test_marching_cubes_sphere_area_and_volume_within_five_percent(tmp_path):
    radius, dx = 1.0, 0.1
    x, m, rho, kind = _ball(3, radius, dx)
    verts, faces = viz.reconstruct_surface(x, m, rho, kind, "wendland_c2", 3 * dx)
    area, volume = viz.surface_area_volume(verts, faces)
    print(f"sphere: area/exact {area / (4 * np.pi):.4f}, volume/exact {volume / (4 / 3 * np.pi):.4f}")
    assert area == pytest.approx(4 * np.pi * radius**2, rel=0.05)
    assert volume == pytest.approx(4 / 3 * np.pi * radius**3, rel=0.05)
    for ext in (".ply", ".obj", ".vtu"):
        path = viz.write_mesh(str(tmp_path / f"s{ext}"), verts, faces)
        import meshio

        back = meshio.read(path)
        np.testing.assert_allclose(back.points, verts, rtol=1e-6, atol=1e-6)
    png = viz.render_mesh(str(tmp_path / "s.png"), verts, faces, size_px=(400, 300))
    assert imageio.imread(png).shape[:2] == (300, 400)


def test_marching_squares_circle_perimeter_within_five_percent():
    x, m, rho, kind = _ball(2, 1.0, 0.05)
    lines = viz.reconstruct_surface(x, m, rho, kind, "wendland_c2", 0.15)
    assert len(lines) == 1
    line = lines[0]
    perimeter = np.sum(np.linalg.norm(np.diff(line, axis=0), axis=1))
    assert perimeter == pytest.approx(2 * np.pi, rel=0.05)


def test_cli_list_and_run(tmp_path, capsys):
    assert cli_main(["list"]) == 0
    out = capsys.readouterr().out
    for name in ("dam_break", "taylor_green", "lid_driven_cavity", "droplet"):
        assert name in out
    folder = tmp_path / "tgv"
    code = cli_main(["run", "taylor_green", "--t-end", "0.02", "--frames", "3", "--set", "nx=12", "--set", "nu=0.02",
                     "--set", "h_over_dx=3.0", "--out", str(folder), "--quiet"])
    assert code == 0
    summary = capsys.readouterr().out
    assert "taylor_green: ok" in summary and str(folder) in summary
    for name in ("trajectory.h5", "movie.mp4", "vtu/frame.pvd", "frame_00000.png", "frame_00002.png"):
        assert (folder / name).exists(), name
    back = io.load_result(folder / "trajectory.h5")
    assert float(back.params.nu) == pytest.approx(0.02)
    assert cli_main(["render", str(folder), "--field", "pressure"]) == 0


@pytest.mark.parametrize(
    "argv,message",
    [
        (["run", "taylor_green", "--set", "viscosityy=1"], "--set viscosityy: unknown key for scene 'taylor_green'"),
        (["run", "taylor_green", "--set", "nx=2"], "taylor_green: nx must be an integer >= 4"),
        (["run", "taylor_green", "--set", "kernel=gauss"], "Model.kernel: unknown option 'gauss'"),
        (["run", "taylor_green", "--set", "nx"], "--set 'nx': expected key=value"),
        (["run", "no_such_scene"], "unknown scene 'no_such_scene'"),
        (["run", "taylor_green", "--t-end", "-1", "--quiet"], "t_end: must be a finite time > 0"),
        (["render", "/nonexistent/folder"], "render: no trajectory.h5"),
    ],
)
def test_cli_errors_exit_2_with_a_message(argv, message, capsys):
    assert cli_main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_python_m_jaxsph_bad_set_exits_2_without_traceback():
    proc = subprocess.run([sys.executable, "-m", "jaxsph", "run", "dam_break", "--set", "bogus=1"],
                          capture_output=True, text=True, env=dict(os.environ, JAX_PLATFORMS="cpu"))
    assert proc.returncode == 2
    assert "unknown key" in proc.stderr and "Traceback" not in proc.stderr


def test_files_are_published_with_the_umask_mode(tgv_small, tmp_path):
    old = os.umask(0o022)
    try:
        res = js.simulate(tgv_small, t_end=0.01, n_frames=2, output=tmp_path / "t.h5", checkpoint=tmp_path / "c.h5")
        io.write_rows(tmp_path / "rows.csv", [{"a": 1.0}])
        pvd = io.write_vtu_series(tmp_path / "vtu", res)
        png = viz.render_frame(str(tmp_path / "f.png"), res.frames.x[-1], res.kind,
                               viz.field_values(res.frames, 1, "speed"), "speed", size_px=(64, 48))
        for path in (tmp_path / "t.h5", tmp_path / "c.h5", tmp_path / "rows.csv", pvd, png):
            assert os.stat(path).st_mode & 0o777 == 0o644, path
        os.umask(0o077)
        io.write_rows(tmp_path / "private.csv", [{"a": 1.0}])
        assert os.stat(tmp_path / "private.csv").st_mode & 0o777 == 0o600
    finally:
        os.umask(old)


def test_trajectory_carries_units_kind_legend_and_version(short_run):
    import json

    _, path = short_run
    with h5py.File(path) as f:
        assert f.attrs["jaxsph_version"] == js.__version__
        assert json.loads(f.attrs["kind_legend"]) == {"0": "FLUID", "1": "WALL", "2": "PAD"}
        assert f["x"].attrs["units"] == "m" and f["v"].attrs["units"] == "m/s" and f["p"].attrs["units"] == "Pa"
        assert f["t"].attrs["units"] == "s" and f["m"].attrs["units"] == "kg"


def test_keep_frames_false_holds_the_last_frame_and_writes_them_all(tgv_small, tmp_path):
    res = js.simulate(tgv_small, t_end=0.01, n_frames=5, output=tmp_path / "t.h5", keep_frames=False)
    assert res.frames.t.tolist() == [0.01] and res.frames.x.shape[0] == 1
    full = js.simulate(tgv_small, t_end=0.01, n_frames=5)
    back = io.load_result(tmp_path / "t.h5")
    np.testing.assert_array_equal(back.frames.x, full.frames.x)
    np.testing.assert_array_equal(res.frames.x[0], full.frames.x[-1])


def _default_sigint():
    """SIGINT back to its default action in a child process (a shell without job control
    starts background commands with SIGINT ignored, and children inherit that)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_in_the_loop_waits_for_the_frame_boundary_and_a_second_one_raises():
    from jaxsph.run.driver import interrupts_at_frame_boundaries

    inherited = signal.signal(signal.SIGINT, signal.default_int_handler)  # Python's own handler
    try:
        with interrupts_at_frame_boundaries() as interrupted:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
            assert interrupted.is_set()
            with pytest.raises(KeyboardInterrupt):
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, inherited)


@pytest.mark.slow
def test_ctrl_c_exits_130_with_one_line_and_the_run_resumes(tmp_path):
    out = tmp_path / "run"
    argv = [sys.executable, "-m", "jaxsph", "run", "taylor_green", "--set", "nx=16", "--set", "h_over_dx=3.0",
            "--t-end", "0.6", "--frames", "121", "--checkpoint", "--quiet", "--no-render", "--no-files",
            "--out", str(out)]
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint)
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        try:
            with h5py.File(out / "checkpoint.h5") as f:
                if len(f["frames/t"]) >= 3:
                    break
        except (OSError, KeyError):
            pass
        time.sleep(0.2)
    assert proc.poll() is None, "the run ended before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("jaxsph: interrupted; the checkpoint holds t = ") and "resume" in lines[0]
    assert not (out / "trajectory.h5").exists() and not list(out.glob(".tmp-*"))
    resumed = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr
    assert len(io.load_result(out / "trajectory.h5").frames.t) == 121
