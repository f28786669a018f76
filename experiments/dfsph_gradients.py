"""DFSPH's gradients three ways: implicit (the while-loop solves), unrolled (a fixed count of
iterations per solve, `Model.solver_iterations`) and central differences of the forward pass.

    python experiments/dfsph_gradients.py          # a few minutes on 2 CPU cores, float64

Cases (float64, fixed dt = 2e-3 s):

- the tank at H/8, one step from the lattice, its solves iterated to the rounding level
  (tolerances 1e-13 / 1e-12): every particle the density solve puts under pressure ends on
  ρ0, and the divergence solve takes none;
- the dam break at a/8 from its state at t = 0.1 s, 20 steps at the default tolerances, and at
  tolerances 1e-10 / 1e-9: here the clamped iterations leave particles under pressure below
  ρ0.

The loss is the mean final fluid position weighted (1, 0.3); the derivative is taken along a
random displacement of the start (1e-3 m per particle) and, for the dam break, with respect to
α. The unrolled count is 300 iterations per solve for the tank and 30 for the dam break at the
default tolerances (a different forward pass from the while-loop one, so each gradient is
compared with central differences of its own forward); at 1e-10 only the implicit one (30
iterations do not reach that tolerance).

Writes experiments/results/dfsph_gradients.csv.
"""

from __future__ import annotations

import argparse
import os

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import jaxsph as js  # noqa: E402
from _common import add_out, save_rows

TIGHT = dict(solver_tolerance=1e-13, divergence_tolerance=1e-12, max_iterations=5000)
TIGHTER_DAM = dict(solver_tolerance=1e-10, divergence_tolerance=1e-9, max_iterations=1000)


def _losses(scene, n_steps, shift_eps):
    fluid = np.asarray(scene.state.kind) == js.FLUID
    direction = np.where(fluid[:, None], np.random.default_rng(1).normal(size=scene.state.x.shape), 0.0) * 1e-3

    def mean_x(params, state):
        x = js.rollout(scene, params, n_steps=n_steps, save_every=n_steps, state=state, validate=False).x[-1]
        return jnp.sum(jnp.where(fluid[:, None], x, 0.0) * jnp.array([1.0, 0.3])) / np.sum(fluid)

    def shift(s):
        return mean_x(scene.params, scene.state.replace(x=jnp.asarray(scene.state.x) + s * direction))

    def alpha(a):
        return mean_x(scene.params.replace(alpha=a), scene.state)

    return {"shift": (shift, 0.0, shift_eps), "alpha": (alpha, float(scene.params.alpha), 1e-5 * float(scene.params.alpha))}


def compare(case, scene, n_steps, unrolled, which, shift_eps):
    """The implicit gradient and, with ``unrolled`` > 0, the unrolled one (that many iterations
    per solve), each against central differences of its own forward pass."""
    rows = []
    implicit_losses = _losses(scene, n_steps, shift_eps)
    unrolled_losses = None
    if unrolled:
        unrolled_losses = _losses(scene.replace(model=scene.model.replace(solver_iterations=unrolled)), n_steps,
                                  shift_eps)
    for name in which:
        loss, x0, eps = implicit_losses[name]
        implicit = float(jax.grad(loss)(jnp.float64(x0)))
        fd = float((loss(x0 + eps) - loss(x0 - eps)) / (2 * eps))
        row = dict(case=case, wrt=name, steps=n_steps, eps=eps, implicit=implicit, central_differences=fd,
                   implicit_rel_error=abs(implicit - fd) / abs(fd), unrolled_iterations=unrolled, unrolled=np.nan,
                   unrolled_central_differences=np.nan, unrolled_rel_error=np.nan)
        text = (f"{case}, d/d{name}: implicit {implicit:.8e} against central differences {fd:.8e} "
                f"(rel {row['implicit_rel_error']:.1e})")
        if unrolled_losses is not None:
            u_loss = unrolled_losses[name][0]
            u_grad = float(jax.grad(u_loss)(jnp.float64(x0)))
            u_fd = float((u_loss(x0 + eps) - u_loss(x0 - eps)) / (2 * eps))
            row.update(unrolled=u_grad, unrolled_central_differences=u_fd, unrolled_rel_error=abs(u_grad - u_fd) / abs(u_fd))
            text += f"; unrolled ({unrolled}) {u_grad:.8e} against {u_fd:.8e} (rel {row['unrolled_rel_error']:.1e})"
        print(text, flush=True)
        rows.append(row)
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_out(parser, what="folder for dfsph_gradients.csv")
    args = parser.parse_args(argv)
    tank = js.scenes.hydrostatic_tank(nx=8, scheme="dfsph", dtype=np.float64)
    tank = tank.replace(params=tank.params.replace(dt=2e-3, **TIGHT))
    rows = compare("tank H/8, 1 step, tolerance 1e-13", tank, 1, 300, ["shift"], 1e-5)
    dam = js.scenes.dam_break(dx=1 / 8, scheme="dfsph", dtype=np.float64)
    moved = js.simulate(dam, t_end=0.1, n_frames=2).state
    dam = dam.replace(state=moved, params=dam.params.replace(dt=2e-3))
    # Shifts of 1e-6 m: a mask of the solves switches within about 1e-5 m of this state.
    rows += compare("dam break a/8, 20 steps, default tolerances", dam, 20, 30, ["shift", "alpha"], 1e-6)
    dam = dam.replace(params=dam.params.replace(**TIGHTER_DAM))
    # (30 fixed iterations do not reach these tolerances: the unrolled run would stop.)
    rows += compare("dam break a/8, 20 steps, tolerance 1e-10", dam, 20, 0, ["shift", "alpha"], 1e-6)
    save_rows(os.path.join(args.out, "dfsph_gradients.csv"), rows)


if __name__ == "__main__":
    main()
