"""Inverse problem with optax: the inflow speed of a cylinder channel from the drag it measured.

    python experiments/inverse_inflow.py            # about two minutes on 2 CPU cores

`js.scenes.cylinder_channel(12)` in float64 (D/dx ≈ 3: a small case for the method, not for
Schäfer & Turek's numbers) runs ``N_STEPS`` fixed steps through `js.rollout` from the
channel's profile; the observation is the drag F_x on the cylinder at the end of a run at
U_max = 0.3 (`js.probes.body_force_of` on the final state). From U_max = 0.15, L-BFGS
(optax's, with a backtracking line search) minimises the relative squared misfit of the drag
over log U_max, the gradient taken through the rollout: its inflow zone's prescribed
velocities, the particles that cross the inflow face and the lanes' refills.

Writes experiments/results/inverse_inflow.csv (iteration, misfit, U_max) and prints the
history.
"""

from __future__ import annotations

import argparse
import os

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402

import jaxsph as js  # noqa: E402
from _common import add_out, save_rows

N_STEPS = 40
U_TRUE, U_START = 0.3, 0.15


def drag_of(scene):
    """``drag(u) -> F_x`` at the end of an ``N_STEPS`` rollout with ``Params.u_in = u`` (a
    fixed dt of half the initial stability limit), differentiable in u."""
    sim = js.make_simulation(scene)
    dt = 0.5 * float(sim.init(*sim.prepare(scene.state, scene.params)).dt_stable)
    force = js.probes.rollout_body_force(scene, scene.meta["body"], N_STEPS)
    return lambda u: force(scene.params.replace(u_in=u, dt=dt))[0]


def fit(scene, u_true=U_TRUE, u_start=U_START, *, max_iter=20, tol=1e-10):
    """L-BFGS on U_max until the relative misfit falls below ``tol``; the history
    (iteration, misfit, U_max), one row per gradient."""
    drag = drag_of(scene)
    observed = drag(u_true)

    def loss(u):
        return ((drag(u) - observed) / observed) ** 2

    opt = optax.lbfgs(linesearch=optax.scale_by_backtracking_linesearch(max_backtracking_steps=15))
    value_and_grad = jax.jit(jax.value_and_grad(loss))
    u = jnp.asarray(u_start, jnp.float64)
    opt_state = opt.init(u)
    history = []
    for it in range(max_iter):
        value, grad = value_and_grad(u)
        history.append((it, float(value), float(u)))
        if value < tol:
            break
        updates, opt_state = opt.update(grad, opt_state, u, value=value, grad=grad, value_fn=loss)
        u = optax.apply_updates(u, updates)
    return history


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_out(parser)
    args = parser.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    history = fit(js.scenes.cylinder_channel(12, dtype=np.float64))
    for it, misfit, u in history:
        print(f"iteration {it}: misfit {misfit:.3e}, U_max = {u:.8f} (true {U_TRUE})")
    rows = [dict(iteration=it, misfit=misfit, u_max=u, u_true=U_TRUE) for it, misfit, u in history]
    save_rows(os.path.join(args.out, "inverse_inflow.csv"), rows)


if __name__ == "__main__":
    main()
