"""Inverse problems with optax, differentiating through `js.rollout`.

(a) The viscosity of a Taylor–Green flow from a synthetic observed trajectory: the observation
    is a rollout at ν_true; the fit starts from 3 ν_true and minimises the relative
    mean-square velocity misfit over log ν with L-BFGS (optax's, with a backtracking line search).
(b) Viscosity and stiffness together from a 2D dam break's front history: the observation is
    the front x_f(t) of a rollout at (ν_true, k_true) (Morris viscosity, Tait EOS with
    c0 = 3 sqrt(2gH), where the front depends on the stiffness at all); the fit
    starts from (2 ν_true, 0.5 k_true) and minimises the mean-square front misfit over
    (log ν, log k) with Adam. The front is a smooth maximum of the fluid's x (log-sum-exp
    with a width of dx/4), so that it has a gradient.

    python experiments/inverse_viscosity.py            # (a) nx = 20, 60 steps; (b) dx = a/8
    python experiments/inverse_viscosity.py --quick    # (a) nx = 16 only
    python experiments/inverse_viscosity.py --only dam_break   # (b) only

Writes inverse_viscosity.{csv,png} and inverse_dam_break.{csv,png} to ``--out`` (experiments/results).
"""

from __future__ import annotations

import argparse
import os

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
import optax

import jaxsph as js
from _common import RESULTS, add_out, pyplot, save_figure, save_rows



def fit_viscosity(scene, nu_true, nu_start, *, n_steps=60, save_every=20, max_iter=50, tol=1e-8):
    """L-BFGS (optax, with a backtracking line search) on log ν until the relative misfit falls
    below ``tol``; returns the history (iteration, misfit, ν), one row per gradient."""
    observed = js.rollout(scene, scene.params.replace(nu=nu_true), n_steps=n_steps, save_every=save_every).v

    def loss(log_nu):
        traj = js.rollout(scene, scene.params.replace(nu=jnp.exp(log_nu)), n_steps=n_steps, save_every=save_every)
        return jnp.mean((traj.v - observed) ** 2) / jnp.mean(observed**2)

    # The line search tries steps on the misfit alone; the gradient is one program, the
    # search (forward rollouts only) another.
    opt = optax.lbfgs(linesearch=optax.scale_by_backtracking_linesearch(max_backtracking_steps=15))
    value_and_grad = js.compiler.jit(jax.value_and_grad(loss))

    @js.compiler.jit
    def step(log_nu, opt_state, value, grad):
        updates, opt_state = opt.update(grad, opt_state, log_nu, value=value, grad=grad, value_fn=loss)
        return optax.apply_updates(log_nu, updates), opt_state

    log_nu = jnp.log(jnp.asarray(nu_start, dtype=observed.dtype))
    # Strongly typed leaves, as the step returns them: the step compiles once.
    opt_state = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype=a.dtype), opt.init(log_nu))
    history = []
    for it in range(max_iter):
        value, grad = value_and_grad(log_nu)
        history.append((it, float(value), float(jnp.exp(log_nu))))
        if float(value) < tol:
            break
        log_nu, opt_state = step(log_nu, opt_state, value, grad)
    return history


def dam_break_scene(n_per_a=8, nu=0.02, c0_factor=10.0):
    """A small dam break with Morris viscosity ν (m²/s) and Tait stiffness for c0 = f sqrt(2gH)."""
    model = js.Model(kernel="wendland_c2", density="continuity", eos="tait", viscosity="morris",
                     walls="no_slip", gravity=True, density_diffusion=True)
    scene = js.scenes.dam_break(dx=1.0 / n_per_a, model=model, dtype=np.float64)
    rho0, exponent = float(scene.params.rho0), float(scene.params.exponent)
    c0 = c0_factor * np.sqrt(2 * 9.81 * scene.meta["column_height"])
    return scene.replace(params=scene.params.replace(nu=nu, stiffness=rho0 * c0**2 / exponent))


def smooth_front(x, fluid, width):
    """A differentiable front position: width · log Σ exp(x/width) over the fluid, per frame."""
    z = jnp.where(fluid, x[..., 0] / width, -jnp.inf)
    return width * jax.scipy.special.logsumexp(z, axis=-1)


def fit_dam_break(scene, nu_true, k_true, nu_start, k_start, *, T_end=1.5, frames=15, learning_rate=0.1,
                  max_iter=100, tol=1e-9):
    """Adam on (log ν, log k) against the front history of a rollout at (ν_true, k_true).

    The time step is fixed at the acoustic limit of the stiffest value allowed (4 k_true) so
    that every iterate is stable. Returns the history (iteration, misfit, ν, k).
    """
    p0 = scene.params
    h = float(p0.h)
    c_max = np.sqrt(4 * k_true * float(p0.exponent) / float(p0.rho0))
    u = np.sqrt(2 * 9.81 * scene.meta["column_height"])
    dt_max = float(p0.cfl) * h / (c_max + u)
    t_end = T_end * scene.meta["time_scale"]
    save_every = int(np.ceil(t_end / frames / dt_max))
    dt = t_end / (frames * save_every)
    fluid = jnp.asarray(scene.state.kind) == js.FLUID
    width = 0.25 * scene.meta["dx"]
    a = scene.meta["a"]

    def front(log_nu, log_k):
        params = p0.replace(dt=dt, nu=jnp.exp(log_nu), stiffness=jnp.exp(log_k))
        traj = js.rollout(scene, params, n_steps=frames * save_every, save_every=save_every)
        return smooth_front(traj.x, fluid, width) / a

    observed = front(jnp.log(nu_true), jnp.log(k_true))

    def loss(theta):
        return jnp.mean((front(theta[0], theta[1]) - observed) ** 2)

    value_and_grad = js.compiler.jit(jax.value_and_grad(loss))
    opt = optax.adam(learning_rate)
    theta = jnp.log(jnp.asarray([nu_start, k_start]))
    lower, upper = jnp.log(jnp.asarray([1e-4, 0.25 * k_true])), jnp.log(jnp.asarray([1.0, 4.0 * k_true]))
    opt_state = opt.init(theta)
    history = []
    for it in range(max_iter):
        value, grad = value_and_grad(theta)
        history.append((it, float(value), float(jnp.exp(theta[0])), float(jnp.exp(theta[1]))))
        if float(value) < tol:
            break
        updates, opt_state = opt.update(grad, opt_state, theta)
        # The stiffness stays within [k/4, 4k], where the fixed time step is stable.
        theta = jnp.clip(optax.apply_updates(theta, updates), lower, upper)
    return history, np.asarray(observed)


def dam_break_inverse(out=RESULTS, n_per_a=8):
    # At c0 = 10 sqrt(2gH) the front hardly depends on the stiffness (2x k moves it by 0.003 a,
    # against 0.037 a for 2x ν): weak compressibility is chosen to make the flow independent of
    # c0. At c0 = 3 sqrt(2gH) the water is compressible enough (2x k: 0.008 a, 0.5x k: 0.024 a)
    # for the front to carry the stiffness, early in the collapse, and ν later.
    nu_true, c0_factor = 0.02, 3.0
    scene = dam_break_scene(n_per_a, nu_true, c0_factor)
    k_true = float(scene.params.stiffness)
    history, observed = fit_dam_break(scene, nu_true, k_true, 2 * nu_true, 0.5 * k_true)
    it, value, nu, k = history[-1]
    print(f"dam break a/{n_per_a}: nu = {nu:.5g} (true {nu_true}, error {abs(nu / nu_true - 1):.2e}), "
          f"stiffness = {k:.5g} (true {k_true:.5g}, error {abs(k / k_true - 1):.2e}) after {it} iterations, "
          f"misfit {value:.2e}")
    save_rows(os.path.join(out, "inverse_dam_break.csv"), [
        dict(iteration=row[0], front_misfit=float(row[1]), nu=float(row[2]), stiffness=float(row[3]), nu_true=nu_true,
             stiffness_true=k_true) for row in history], digits=8)
    plt = pyplot()

    hist = np.asarray(history)
    fig, (a, b, c) = plt.subplots(1, 3, figsize=(13, 3.6))
    a.semilogy(hist[:, 0], hist[:, 1], "o-", ms=3)
    a.set_xlabel("Adam iteration"), a.set_ylabel("mean-square front misfit (Z²)")
    b.plot(hist[:, 0], hist[:, 2] / nu_true, "o-", ms=3)
    b.axhline(1.0, color="k", lw=1)
    b.set_xlabel("Adam iteration"), b.set_ylabel("ν / ν_true")
    c.plot(hist[:, 0], hist[:, 3] / k_true, "o-", ms=3)
    c.axhline(1.0, color="k", lw=1)
    c.set_xlabel("Adam iteration"), c.set_ylabel("stiffness / stiffness_true")
    fig.suptitle(f"Dam break a/{n_per_a}: ν and stiffness from the front history (T ≤ 1.5)")
    fig.tight_layout()
    save_figure(fig, os.path.join(out, "inverse_dam_break.png"))
    return history


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--only", choices=["taylor_green", "dam_break"])
    add_out(parser)
    args = parser.parse_args(argv)
    if args.only == "dam_break":
        dam_break_inverse(args.out)
        return
    nx = 16 if args.quick else 20
    scene = js.scenes.taylor_green(nx=nx, reynolds=100.0, h_over_dx=3.0, dtype=np.float64)
    scene = scene.replace(params=scene.params.replace(dt=2e-3))
    nu_true = 0.01
    history = fit_viscosity(scene, nu_true, 3 * nu_true)
    it, value, nu = history[-1]
    print(f"nx = {nx}: nu = {nu:.6g} after {it} iterations (true {nu_true}, error {abs(nu / nu_true - 1):.2e}), "
          f"misfit {value:.2e}")

    save_rows(os.path.join(args.out, "inverse_viscosity.csv"), [
        dict(iteration=row[0], relative_misfit=float(row[1]), nu=float(row[2]), nu_true=nu_true) for row in history],
        digits=8)

    plt = pyplot()

    h = np.asarray(history)
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.5))
    a.semilogy(h[:, 0], h[:, 1], "o-", ms=3)
    a.set_xlabel("L-BFGS iteration"), a.set_ylabel("relative velocity misfit")
    b.plot(h[:, 0], h[:, 2], "o-", ms=3, label="estimate")
    b.axhline(nu_true, color="k", lw=1, label="true ν")
    b.set_xlabel("L-BFGS iteration"), b.set_ylabel("ν (m²/s)"), b.legend()
    fig.suptitle(f"Taylor–Green nx = {nx}: viscosity from a synthetic trajectory")
    fig.tight_layout()
    save_figure(fig, os.path.join(args.out, "inverse_viscosity.png"))
    if not args.quick and args.only is None:
        dam_break_inverse(args.out)


if __name__ == "__main__":
    main()
