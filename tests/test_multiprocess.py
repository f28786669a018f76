"""Two localhost processes (`jax.distributed`, gloo collectives on the CPU), two devices
each: a sweep across them gives every process the whole sweep, equal to the members run
alone; one run split over their four devices (`simulate(..., mesh=4)`) is the run of one
device."""

import socket
import subprocess
import sys

import numpy as np
import pytest

import jaxsph as js

NU = [0.01, 0.02, 0.03, 0.04, 0.05]

_WORKER = '''
import os, sys
os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
os.environ["JAX_PLATFORMS"] = "cpu"
import jax
jax.config.update("jax_cpu_collectives_implementation", "gloo")
jax.config.update("jax_enable_x64", True)
port, pid, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
jax.distributed.initialize(coordinator_address=f"localhost:{port}", num_processes=2, process_id=pid)
assert len(jax.devices()) == 4 and len(jax.local_devices()) == 2
import numpy as np
import jaxsph as js
scene = js.scenes.taylor_green(nx=12, dtype=np.float64)
sw = js.sweep(scene, t_end=0.02, n_frames=3, nu=%r, output=out + ".h5" if pid == 0 else None)
np.savez(out, x=sw.frames.x, v=sw.frames.v, rho=sw.frames.rho, steps=sw.steps,
         ok=[s.ok for s in sw.status])
jax.distributed.shutdown()
''' % (NU,)


_SPLIT_WORKER = _WORKER.split("import jaxsph as js")[0] + '''import jaxsph as js
scene = js.scenes.dam_break(dx=1 / 25, dtype=np.float64)
r = js.simulate(scene, 0.12, 4, mesh=4, output=out + ".h5")
np.savez(out, x=r.frames.x, v=r.frames.v, rho=r.frames.rho, steps=r.steps, ok=r.status.ok)
jax.distributed.shutdown()
'''


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _two_processes(tmp_path, worker: str, timeout: float):
    """Run ``worker`` as processes 0 and 1 of one `jax.distributed` job; their saved arrays,
    which must be the same in both."""
    script = tmp_path / "worker.py"
    script.write_text(worker)
    port = _free_port()
    procs = [subprocess.Popen([sys.executable, str(script), str(port), str(pid), str(tmp_path / f"p{pid}")])
             for pid in (0, 1)]
    assert [p.wait(timeout=timeout) for p in procs] == [0, 0]
    first, second = (np.load(tmp_path / f"p{pid}.npz") for pid in (0, 1))
    for name in ("x", "v", "rho", "steps", "ok"):
        np.testing.assert_array_equal(first[name], second[name], err_msg=name)
    return first


@pytest.mark.slow
def test_a_sweep_over_two_processes_equals_its_members_run_alone(tmp_path):
    first = _two_processes(tmp_path, _WORKER, 300)
    assert first["ok"].all() and first["x"].shape[0] == len(NU)
    scene = js.scenes.taylor_green(nx=12, dtype=np.float64)
    for k, nu in enumerate(NU):
        solo = js.simulate(scene.replace(params=scene.params.replace(nu=nu)), t_end=0.02, n_frames=3)
        np.testing.assert_allclose(first["x"][k], solo.frames.x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(first["v"][k], solo.frames.v, rtol=0, atol=1e-12)
        assert first["steps"][k] == solo.steps
    # One file, written by the first process, holds every member.
    np.testing.assert_array_equal(js.io.load_sweep(str(tmp_path / "p0.h5")).frames.x, first["x"])
    assert not (tmp_path / "p1.h5").exists()


@pytest.mark.slow
def test_one_run_split_over_two_processes_is_the_run_of_one_device(tmp_path):
    """The a/25 dam break (float64, 517 adaptive steps) on four devices of two processes:
    both processes hold the same frames, within 1e-10 of one device's, and the first alone
    writes the output file."""
    first = _two_processes(tmp_path, _SPLIT_WORKER, 600)
    solo = js.simulate(js.scenes.dam_break(dx=1 / 25, dtype=np.float64), 0.12, 4)
    assert bool(first["ok"]) and int(first["steps"]) == solo.steps >= 500
    np.testing.assert_allclose(first["x"], solo.frames.x, rtol=0, atol=1e-10)
    np.testing.assert_allclose(first["v"], solo.frames.v, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(js.io.load_result(str(tmp_path / "p0.h5")).frames.x, first["x"])
    assert not (tmp_path / "p1.h5").exists()
