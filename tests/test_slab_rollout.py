"""`rollout` split over devices (`jaxsph.run.slab_rollout`): on four fake CPU devices the
frames and the gradients of one device, through particles that migrate between slabs.

The device count of a process is fixed when JAX starts, so the split rollouts go in one child
process with four CPU devices, whose findings the tests read."""

import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsph as js

_CHILD = textwrap.dedent('''
    import json, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np
    import jaxsph as js
    from jaxsph.run import slab_rollout, slabs

    assert len(jax.devices()) == 4
    made = []

    class Recording(slab_rollout.SplitRollout):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            made.append(self)

    sys.modules["jaxsph.run.rollout"].SplitRollout = Recording

    # The a/25 dam break with the fluid set moving along the split axis at 1 m/s, and a
    # random velocity of 5 cm/s on top: no pair starts at the artificial viscosity's switch
    # (v_ij . r_ij = 0), where the derivative is one-sided and round-off picks the side.
    scene = js.scenes.dam_break(dx=1 / 25, dtype=np.float64)
    fluid = np.asarray(scene.state.kind) == 0
    rng = np.random.default_rng(1)
    v = np.where(fluid[:, None], rng.normal(0.0, 0.05, scene.state.v.shape) + [1.0, 0.0], 0.0)
    scene = scene.replace(state=scene.state.replace(v=v))
    params = scene.params.replace(dt=2e-4)
    weights = jnp.asarray(rng.normal(size=scene.state.x.shape))
    x0 = jnp.asarray(scene.state.x)

    def loss(alpha, stiffness, x, mesh):
        traj = js.rollout(scene, params.replace(alpha=alpha, stiffness=stiffness), n_steps=200, save_every=10,
                          state=scene.state.replace(x=x), mesh=mesh)
        return jnp.sum(weights * traj.x[-1]) + jnp.sum(traj.v[-1] ** 2) + 1e-6 * jnp.sum((traj.rho[-1] - 1e3) ** 2), traj

    grad = jax.value_and_grad(loss, argnums=(0, 1, 2), has_aux=True)
    runs = {m: grad(0.05, float(params.stiffness), x0, m) for m in (None, 4)}
    (l1, t1), g1 = runs[None]
    (l4, t4), g4 = runs[4]
    bounds = made[-1].bounds
    crossed = slabs.owners(np.asarray(t4.x[-1])[:, 0], bounds) != slabs.owners(np.asarray(x0)[:, 0], bounds)
    rel = lambda a, b: float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(b)))
    found = dict(
        status=[int(t1.status), int(t4.status)], devices=made[-1].layout.devices, crossed=int(crossed.sum()),
        frames=int(t4.x.shape[0]), t=bool(np.array_equal(t1.t, t4.t)),
        x=float(jnp.max(jnp.abs(t4.x - t1.x))), v=float(jnp.max(jnp.abs(t4.v - t1.v))),
        rho=float(jnp.max(jnp.abs(t4.rho - t1.rho))),
        final=max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(jax.tree_util.tree_leaves(t4.final),
                                                              jax.tree_util.tree_leaves(t1.final))),
        loss=abs(float(l4 - l1)) / abs(float(l1)),
        alpha=[float(g1[0]), float(g4[0])], stiffness=[float(g1[1]), float(g4[1])], positions=rel(g4[2], g1[2]),
        positions_norm=float(jnp.linalg.norm(g1[2])))
    print("FOUND" + json.dumps(found))
''')


@pytest.fixture(scope="module")
def split_rollout():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", _CHILD], capture_output=True, text=True, env=env, timeout=1200)
    assert out.returncode == 0, out.stderr[-4000:]
    return json.loads(out.stdout.split("FOUND", 1)[1])


@pytest.mark.slow
def test_a_rollout_on_four_devices_is_the_rollout_of_one(split_rollout):
    """200 fixed steps of the moving a/25 dam break on 4 slabs: every frame and the final state
    within 1e-12 of one device's, with particles moved across the slab bounds."""
    run = split_rollout
    assert run["status"] == [0, 0] and run["devices"] == 4 and run["frames"] == 20 and run["t"]
    assert run["crossed"] >= 3
    assert run["x"] < 1e-12 and run["v"] < 1e-12 and run["rho"] < 1e-9 and run["final"] < 1e-9  # ρ ~ 1000


@pytest.mark.slow
def test_rollout_gradients_on_four_devices_are_those_of_one(split_rollout):
    """The gradients of a loss of the last frame with respect to α, the stiffness (replicated
    `Params`, summed over the devices) and every initial position (per particle, through the
    halo exchanges and migrations): one device's to 1e-8 relative."""
    run = split_rollout
    assert run["loss"] < 1e-12
    for name in ("alpha", "stiffness"):
        one, four = run[name]
        assert one != 0 and four == pytest.approx(one, rel=1e-8)
    assert run["positions_norm"] > 0 and run["positions"] < 1e-8


def test_a_split_rollout_refuses_what_the_split_run_does_not_take():
    with pytest.raises(js.ConfigError, match="DFSPH's implicit derivative .* runs on one device"):
        js.rollout(js.scenes.dam_break(dx=1 / 10, scheme="dfsph"), n_steps=2, mesh=1)
    with pytest.raises(js.ConfigError, match="mesh: must be a jax.sharding.Mesh or a device count"):
        js.rollout(js.scenes.taylor_green(nx=16), n_steps=2, mesh="two")
    tg = js.scenes.taylor_green(nx=16)
    with pytest.raises(js.ConfigError, match="mesh: a rollout split over devices cannot run under jax.vmap"):
        jax.vmap(lambda nu: js.rollout(tg, tg.params.replace(nu=nu), n_steps=2, mesh=1).x)(jnp.asarray([0.01, 0.02]))


@pytest.mark.slow
def test_a_rollout_on_a_mesh_of_one_device_is_the_rollout(tgv_small):
    """On one device the split rollout (no halos) gives the plain rollout's frames (about
    45 s, most of it compiling the split programs: in the slow tier)."""
    sc = tgv_small.replace(params=tgv_small.params.replace(dt=1e-3))
    solo = js.rollout(sc, n_steps=20, save_every=10)
    split = js.rollout(sc, n_steps=20, save_every=10, mesh=1)
    assert int(split.status) == 0
    np.testing.assert_array_equal(np.asarray(split.t), np.asarray(solo.t))
    np.testing.assert_allclose(np.asarray(split.x), np.asarray(solo.x), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(split.v), np.asarray(solo.v), rtol=0, atol=1e-12)
