"""A sweep streamed to one HDF5 file with a member axis, held a frame at a time, and resumed
from its per-batch checkpoint, bitwise."""

import os

import numpy as np
import pytest
from conftest import kill_when, run_python

import jaxsph as js
from jaxsph import io

SWEEP = dict(t_end=0.02, n_frames=3, zip=True, nu=[0.01, 0.02, 0.03], dt=[0.0, 0.0, 0.05])


@pytest.fixture(scope="module")
def scene():
    return js.scenes.taylor_green(nx=12, dtype=np.float64)


@pytest.fixture(scope="module")
def reference(scene):
    """The sweep in memory, two members to a batch (the second batch padded); its third member
    fails (a fixed dt of 0.05 s, ten times the stability limit)."""
    return js.sweep(scene, batch_size=2, **SWEEP)


def _same(a, b):
    for name in ("x", "v", "rho", "p", "kind"):
        np.testing.assert_array_equal(getattr(a.frames, name), getattr(b.frames, name), err_msg=name)
    for name in ("valid", "retired", "steps", "dt", "dt_min", "dt_max"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert [(s.code, s.step, s.particle) for s in a.status] == [(s.code, s.step, s.particle) for s in b.status]


def test_the_output_file_reads_back_as_the_sweep(scene, reference, tmp_path):
    path = tmp_path / "sweep.h5"
    res = js.sweep(scene, batch_size=2, output=str(path), **SWEEP)
    _same(res, reference)
    back = io.load_sweep(str(path))
    _same(back, reference)
    np.testing.assert_array_equal(back.frames.t, reference.frames.t)
    np.testing.assert_array_equal(back.params.nu, reference.params.nu)
    assert reference.status[0].ok and reference.status[1].ok
    assert js.StatusFlag.TIMESTEP in back.status[2].flags and back.status[2].step == 0
    np.testing.assert_array_equal(back.kind, np.asarray(scene.state.kind))
    assert not list(tmp_path.glob(".tmp-*")), "a temporary file was left"


def test_without_keep_frames_only_the_last_frame_is_held(scene, reference, tmp_path):
    path = tmp_path / "sweep.h5"
    res = js.sweep(scene, batch_size=1, output=str(path), keep_frames=False, **SWEEP)
    assert res.frames.x.shape[1] == 1 and list(res.frames.t) == [SWEEP["t_end"]]
    np.testing.assert_array_equal(res.frames.x[:, 0], reference.frames.x[:, -1])
    np.testing.assert_array_equal(res.retired[:, 0], reference.retired[:, -1])
    _same(io.load_sweep(str(path)), reference)  # the file has every frame


def test_a_checkpoint_resumes_the_batches_it_lacks(scene, reference, tmp_path):
    folder = tmp_path / "ckpt"
    js.sweep(scene, batch_size=2, checkpoint=str(folder), **SWEEP)
    assert sorted(os.listdir(folder)) == ["batch_000000.h5", "batch_000002.h5"]
    os.remove(folder / "batch_000002.h5")
    resumed = js.sweep(scene, batch_size=2, checkpoint=str(folder), **SWEEP)
    _same(resumed, reference)
    # With every batch on disk nothing runs, and the result is the same.
    loaded = js.sweep(scene, batch_size=2, checkpoint=str(folder), **SWEEP)
    _same(loaded, reference)
    assert loaded.compile_count == 0


def test_a_resumed_checkpoint_removes_what_a_killed_sweep_left_of_a_batch(scene, reference, tmp_path):
    """A sweep killed while it wrote a batch leaves that batch's temporary file; the sweep
    that goes on writes the batch and removes it."""
    folder = tmp_path / "ckpt"
    js.sweep(scene, batch_size=2, checkpoint=str(folder), **SWEEP)
    os.remove(folder / "batch_000002.h5")
    stale = folder / ".tmp-batch_000002.h5-killed.h5"
    stale.write_bytes(b"part of a batch")
    _same(js.sweep(scene, batch_size=2, checkpoint=str(folder), **SWEEP), reference)
    assert sorted(os.listdir(folder)) == ["batch_000000.h5", "batch_000002.h5"]


KILLED = dict(t_end=0.2, n_frames=3, nu=[0.01, 0.018, 0.026, 0.034, 0.042, 0.05], batch_size=1)
_KILLED_SCRIPT = f'''
import sys
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import jaxsph as js
scene = js.scenes.taylor_green(nx=16, dtype=np.float64)
res = js.sweep(scene, checkpoint=sys.argv[1], **{KILLED!r})
np.save(sys.argv[2], np.stack([res.frames.x, res.frames.v]))
'''


@pytest.mark.slow
def test_a_killed_sweep_resumes_bitwise(tmp_path):
    script = tmp_path / "run.py"
    script.write_text(_KILLED_SCRIPT)
    folder = tmp_path / "ckpt"

    def batches():
        return sorted(f for f in os.listdir(folder) if f.startswith("batch_")) if folder.exists() else []

    kill_when([script, folder, tmp_path / "killed.npy"], lambda: len(batches()) >= 2)
    assert 2 <= len(batches()) < 6 and not (tmp_path / "killed.npy").exists()
    assert run_python([script, folder, tmp_path / "resumed.npy"]) == 0
    assert not list(folder.glob(".tmp-*")), "the resumed sweep left a temporary file"
    whole = js.sweep(js.scenes.taylor_green(nx=16, dtype=np.float64), **KILLED)  # uninterrupted, here
    np.testing.assert_array_equal(np.load(tmp_path / "resumed.npy"), np.stack([whole.frames.x, whole.frames.v]))


def test_bad_sweep_files_are_refused(scene, tmp_path):
    folder = tmp_path / "ckpt"
    js.sweep(scene, batch_size=2, checkpoint=str(folder), **SWEEP)
    other = dict(SWEEP, nu=[0.01, 0.02, 0.04])
    with pytest.raises(js.ConfigError, match=r"checkpoint: .*batch_000000.h5' belongs to another sweep"):
        js.sweep(scene, batch_size=2, checkpoint=str(folder), **other)
    a_file = tmp_path / "file.h5"
    a_file.write_text("")
    with pytest.raises(js.ConfigError, match=r"checkpoint: .*file.h5' is a file; a sweep's checkpoint is a folder"):
        js.sweep(scene, checkpoint=str(a_file), **SWEEP)
    with pytest.raises(js.ConfigError, match=r"output: .* is a folder"):
        js.sweep(scene, output=str(tmp_path), **SWEEP)
    with pytest.raises(js.ConfigError, match=r"keep_frames: must be True or False, got 'no'"):
        js.sweep(scene, keep_frames="no", **SWEEP)
    with pytest.raises(js.ConfigError, match=r"is not a readable jaxsph sweep file"):
        io.load_sweep(str(a_file))
