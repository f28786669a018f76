"""Divergence-free SPH (Bender & Koschier 2015, 2017) on the scheme contract, on the resting tank.

A measurement, not a library scheme: DFSPH written as a `jaxsph.schemes.Scheme` and
registered for this script (``js.schemes.register``), run on the 2D hydrostatic tank, where
it does not hold the water at rest (docs/benchmarks.md, "A first DFSPH on the scheme
contract"). Its step, in SPlisHSPlasH's order: summation density and the solve's diagonal
D_i = G'_i·G_i + Σ_j |m_j ∇W_ij|² at x_n (G_i = Σ_j m_j ∇W_ij, walls weighted β in G');
the divergence solve; gravity and the walls' hydrostatic term; the density solve on the
predicted density ρ_i + dt Dρ_i/Dt; the drift. Each solve is relaxed, projected Jacobi on
k = p/ρ² ≥ 0 (ω = 0.5), from the previous step's k (the density solve's first from the
scene's initial pressure), until the mean complementarity residual is below its tolerance
(0.01 % density, 0.1 % divergence), at most 100 iterations here. The pair gradients of a
step are reused by every iteration.

    python experiments/dfsph_tank.py            # about a minute on 2 CPU cores
    python experiments/dfsph_tank.py --density continuity --wall-increment linear --tolerance 1e-7
    python experiments/dfsph_tank.py --density continuity --wall-increment linear --tolerance 1e-6 \
        --steps 400 --nx 20                     # the surface breaks up (a few minutes)

Prints, for H/20 and H/40: the pressure solved to a 1e-7 mean density error on the resting
lattice against ρ g (H − y) (L2), the mean acceleration it leaves, and the largest speed over
40 steps of 0.005 s (H/20) and 0.0035 s (H/40) with the pressure's L2 at the last. Options:
``--density continuity`` corrects the density carried from the last step's prediction in
place of the summation density; ``--wall-increment linear`` gives every wall particle the
hydrostatic increment, not only those below the fluid particle; ``--viscosity monaghan``
adds the scene's artificial viscosity; ``--tolerance`` sets the runs' density tolerance,
``--steps`` their length (speeds and the pressure's L2 are printed at its quarters), ``--nx``
the tanks.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import jax
import jax.numpy as jnp
import numpy as np

import jaxsph as js
from jaxsph import eos as eos_lib
from jaxsph.integrators import blank_carry
from jaxsph.kernels import get_kernel
from jaxsph.kinds import FLUID, WALL
from jaxsph.neighbors import gather, pair_difference, pair_geometry
from jaxsph.rhs import make_rhs
from jaxsph.schemes import Scheme
from jaxsph.terms import model_terms

CFL_VELOCITY = 0.1
DENSITY_TOLERANCE = 1e-4
DIVERGENCE_TOLERANCE = 1e-3
MIN_ITERATIONS = 2
MAX_ITERATIONS = 100
RELAXATION = 0.5
DENSITY_TOLERANCE_DEFAULT = DENSITY_TOLERANCE

WALL_MIRROR = 2.0
"""β: a wall particle's pressure term is β k_i (p_b = p_i in the symmetric gradient: 2)."""

DENSITY = "summation"
"""The fluid density the solve corrects: "summation" (SPlisHSPlasH's, ρ_i = Σ_j m_j W_ij at
x_n) or "continuity" (carried from the last step's predicted ρ_i + dt Dρ_i/Dt, ρ0 at t = 0)."""

VISCOSITY = "none"
"""The Model's viscosity: "none", or "monaghan" (the tank scene's α = 0.05 at its c0)."""

WALL_INCREMENT = "below"
"""The wall's hydrostatic increment ρ_i g·(x_b − x_i): "below" only for wall particles below
the fluid particle (max(·, 0)), or "linear" for every wall particle (negative above it)."""


def lattice_mass(kernel: str, dim: int, dx: float, h: float, rho0: float) -> float:
    """The particle mass whose summation density on a full square lattice of spacing dx is
    ρ0: ρ0 / Σ_b W(|x_b|, h) over the lattice (the lattice sum of the cubic spline at h = 2·dx
    is 1.00086 dx⁻² in 2D). With m = ρ0 dx^d a lattice at rest would be 0.086 % compressed,
    more than the density tolerance, and the solve would push the whole fluid apart."""
    reach = int(np.ceil(h / dx))
    axis = np.arange(-reach, reach + 1) * dx
    points = np.stack(np.meshgrid(*([axis] * dim)), axis=-1).reshape(-1, dim)
    w = np.asarray(get_kernel(kernel, dim).w(np.linalg.norm(points, axis=1), h), dtype=float)
    return float(rho0 / np.sum(w))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DfsphState:
    """DFSPH's carry state.

    Attributes:
      k_density, k_divergence: the solves' k = p/ρ² ``[n]`` of the last step (warm starts).
      p: the pressure k_density·ρ² of the last step ``[n]`` (the frame pressure).
      density_error, divergence_error: the last step's residuals (relative, as the
        tolerances are measured).
      density_iterations, divergence_iterations: the last step's iteration counts.
      iteration_sum: per solve (density, divergence) the iterations summed over the steps ``[2]``.
      iteration_max: per solve the most iterations of one step ``[2]``.
      solves: the number of steps with dt > 0.
    """

    k_density: jax.Array
    k_divergence: jax.Array
    p: jax.Array
    density_error: jax.Array
    divergence_error: jax.Array
    density_iterations: jax.Array
    divergence_iterations: jax.Array
    iteration_sum: jax.Array
    iteration_max: jax.Array
    solves: jax.Array


def _blank(model, state) -> DfsphState:
    n, dtype = state.x.shape[0], state.x.dtype

    def full(shape, of=dtype):
        return jax.device_put(np.zeros(shape, of))  # placed from the host

    return DfsphState(k_density=full((n,)), k_divergence=full((n,)), p=full((n,)), density_error=full(()),
                      divergence_error=full(()), density_iterations=full((), np.int32),
                      divergence_iterations=full((), np.int32), iteration_sum=full((2,), np.int32),
                      iteration_max=full((2,), np.int32), solves=full((), np.int32))


def _rhs(model, sp, rows):
    return make_rhs(model, sp, rows, equation=None)


def _limit(model, params, state, own):
    fluid = state.kind == FLUID
    speed2 = jnp.where(fluid, jnp.sum(state.v * state.v, axis=-1), 0.0)
    v_max = jnp.sqrt(jax.lax.stop_gradient(jnp.max(speed2)))
    tiny = jnp.finfo(state.x.dtype).tiny
    h = params.h
    dt = CFL_VELOCITY * h / jnp.maximum(v_max, tiny)
    if model.gravity:
        g = jnp.sqrt(jnp.sum(jnp.asarray(params.gravity, state.x.dtype) ** 2))
        dt = jnp.minimum(dt, params.cfl_force * jnp.sqrt(h / jnp.maximum(g, tiny)))
    for term in model_terms(model).present():
        own_limit = term.dt_limit(params, state.rho)
        if own_limit is not None:
            dt = jnp.minimum(dt, own_limit)
    return dt


def _frame(own):
    return own.p


def _pressure(model, rho, kept, params):
    return kept


class _Pairs:
    """The pair data of one step, shared by both solves: ∇W (masked), m_b, the fluid and wall
    neighbour masks, and the diagonal's inverse 1/D (0 where D vanishes or for non-fluid)."""

    def __init__(self, pairs, grad_w, m, kind, dtype):
        self.pairs, self.grad_w = pairs, grad_w
        self.m_b = gather(m, pairs.idx)
        fluid_b = gather(kind == FLUID, pairs.idx) & pairs.mask
        wall_b = gather(kind == WALL, pairs.idx) & pairs.mask
        self.wall_b = wall_b.astype(dtype)
        self.wall_weight = 1.0 + (WALL_MIRROR - 1.0) * self.wall_b  # β on wall slots
        mg = grad_w * self.m_b
        g = mg.sum()
        g_own = (mg * self.wall_weight).sum()
        sq = jnp.sum(jnp.where(fluid_b, mg.dot(mg), 0.0), axis=1)
        d = jnp.sum(g * g_own, axis=-1) + sq
        fluid = kind == FLUID
        ok = fluid & (d > jnp.finfo(dtype).tiny)
        self.inv_d = jnp.where(ok, 1.0 / jnp.where(ok, d, 1.0), 0.0)
        self.fluid = fluid

    def hydrostatic_walls(self, g, rho):
        """The walls' hydrostatic pressure term, −Σ_b m_b max(g·(x_b − x_i), 0)/ρ_i ∇_i W_ib ``[n, d]``:
        a wall particle's pressure is the fluid particle's plus ρ_i g·(x_b − x_i) (Adami et
        al. 2012), and that part does not depend on the solve's k."""
        rise = -self.pairs.dx.dot(g)
        coef = (rise if WALL_INCREMENT == "linear" else jnp.maximum(rise, 0.0)) / rho[:, None]
        dv = (self.grad_w * (-(self.m_b * self.wall_b) * coef)).sum()
        return jnp.where(self.fluid[:, None], dv, 0.0)

    def rate(self, v):
        """Dρ_i/Dt = Σ_j m_j (v_i − v_j)·∇W_ij ``[n]`` (zero off the fluid)."""
        r = jnp.sum(self.m_b * pair_difference(v, self.pairs).dot(self.grad_w), axis=1)
        return jnp.where(self.fluid, r, 0.0)

    def kick(self, k, dt):
        """The velocity change dt·a of a pressure k = p/ρ² ``[n]`` (zero off the fluid), ``[n, d]``."""
        k = jnp.where(self.fluid, k, 0.0)
        coef = self.m_b * (k[:, None] * self.wall_weight + gather(k, self.pairs.idx))
        dv = (self.grad_w * (-dt * coef)).sum()
        return jnp.where(self.fluid[:, None], dv, 0.0)


def _solve(pd, v, k0, residual, scale, unit, tol, params, dt, fixed: int):
    """Relaxed, projected Jacobi on k ≥ 0 with ``residual(v) -> signed [n]`` (the predicted
    compression, or the density rate) and the increment ω·signed·scale/D.

    The error is the mean over the fluid of the complementarity residual times ``unit``:
    |signed| where k > 0 (a particle under pressure must sit at ρ0), max(signed, 0) where
    k = 0 (a free particle may expand). Counting the over-pressured particles matters with
    a warm start: a pressure kept where the fluid has begun to expand (below a free
    surface) would otherwise never be taken back, and push the surface up.
    Returns the velocities, k, the error and the iterations."""
    omega = RELAXATION
    go = dt > 0
    v = v + pd.kick(k0, dt)
    n_fluid = jnp.maximum(jnp.sum(pd.fluid), 1).astype(v.dtype)

    def error(signed, k):
        r = jnp.where(k > 0, jnp.abs(signed), jnp.maximum(signed, 0.0))
        return jnp.sum(jnp.where(pd.fluid, r, 0.0)) * unit / n_fluid

    def iterate(c):
        v, k, it, signed, _ = c
        k_new = jnp.where(go, jnp.maximum(k + omega * scale * signed * pd.inv_d, 0.0), k)
        v = v + pd.kick(k_new - k, dt)
        signed = residual(v)
        return v, k_new, it + 1, signed, error(signed, k_new)

    signed0 = residual(v)
    start = (v, k0, jnp.zeros((), jnp.int32), signed0, error(signed0, k0))
    if fixed:
        out, _ = jax.lax.scan(lambda c, _: (iterate(c), None), start, None, length=fixed)
    else:
        def cond(c):
            it, err = c[2], c[4]
            it_f = it.astype(err.dtype)
            return go & (it_f < MAX_ITERATIONS) & ((it_f < MIN_ITERATIONS) | (err > tol))

        out = jax.lax.while_loop(cond, iterate, start)
    v, k, it, _, err = out
    return v, k, err, it


def _make_advance(model, sp, rows, update):
    kernel = get_kernel(model.kernel, model.dim)
    terms = model_terms(model)
    needs_rhs = terms.viscosity is not None or terms.surface_tension is not None
    rhs = _rhs(model, sp, rows) if needs_rhs else None
    fixed = 0

    def advance(own, s, nbrs, params, dt):
        dtype = s.x.dtype
        h, rho0 = params.h, params.rho0
        fluid = (s.kind == FLUID)[:, None]
        pairs = pair_geometry(sp, s.x, nbrs.idx, h)
        f_ab = jnp.where(pairs.mask, kernel.dw_dr_over_r(pairs.r, h), 0.0)
        w_ab = jnp.where(pairs.mask, kernel.w(pairs.r, h), 0.0)
        m_a = s.m
        rho = m_a * kernel.w(jnp.zeros_like(m_a), h) + jnp.sum(w_ab * gather(s.m, pairs.idx), axis=1)
        if DENSITY == "continuity":
            rho = jnp.where(dt > 0, s.rho, rho0)
        rho = jnp.where(s.kind == FLUID, rho, s.rho)
        pd = _Pairs(pairs, pairs.dx * f_ab, s.m, s.kind, dtype)
        safe_dt = jnp.where(dt > 0, dt, 1.0)

        def divergence(v):
            return pd.rate(v)

        def density(v):
            return jnp.where(pd.fluid, rho + dt * pd.rate(v) - rho0, 0.0)

        # The first carry (dt = 0) takes the scene's initial pressure, which lives in ρ through
        # the Model's EOS, as the density solve's warm start: a hydrostatic column's pressure
        # would take the Jacobi iterations a few hundred steps to build from nothing.
        p0 = jnp.where(pd.fluid, jnp.maximum(eos_lib.pressure(model.eos, s.rho, params), 0.0), 0.0)
        k_start = jnp.where(dt > 0, own.k_density, p0 / (rho * rho))
        v, k_div, div_err, div_it = _solve(pd, s.v, jnp.zeros_like(own.k_divergence), divergence, 1.0 / safe_dt, dt / rho0,
                                           DIVERGENCE_TOLERANCE, params, dt, fixed)
        if rhs is not None:
            acc = rhs(s.x, v, rho, s.m, s.kind, nbrs.idx, params).acc
        elif model.gravity:
            acc = jnp.broadcast_to(jnp.asarray(params.gravity, dtype)[None, :], s.x.shape)
        else:
            acc = jnp.zeros_like(s.x)
        if model.gravity:
            acc = acc + pd.hydrostatic_walls(jnp.asarray(params.gravity, dtype), rho)
        v = jnp.where(fluid, v + dt * acc, s.v)
        v, k_rho, rho_err, rho_it = _solve(pd, v, k_start, density, 1.0 / (safe_dt * safe_dt), 1.0 / rho0,
                                           DENSITY_TOLERANCE, params, dt, fixed)
        predicted = jnp.where(pd.fluid, rho + dt * pd.rate(v), rho)
        x_new = sp.wrap(jnp.where(fluid, s.x + dt * v, s.x))
        nbrs = update(nbrs, x_new)
        taken = (dt > 0).astype(jnp.int32)
        counts = jnp.stack([rho_it, div_it])
        new_own = DfsphState(
            k_density=k_rho, k_divergence=k_div, p=k_rho * rho * rho,
            density_error=rho_err.astype(dtype), divergence_error=div_err.astype(dtype),
            density_iterations=rho_it, divergence_iterations=div_it,
            iteration_sum=own.iteration_sum + taken * counts,
            iteration_max=jnp.maximum(own.iteration_max, taken * counts), solves=own.solves + taken,
        )
        return s.replace(x=x_new, v=v, rho=predicted), new_own, nbrs

    return advance


DFSPH = Scheme(name="dfsph_experiment", blank=_blank, make_advance=_make_advance, make_rhs=_rhs, limit=_limit,
               frame=_frame, pressure=_pressure)


def _tank(nx, tolerance, max_iterations):
    """The resting tank at H/nx on the scheme, its compiled step (traced anew, so that it reads
    the solve's tolerance and bound set here) and its first carry."""
    global DENSITY_TOLERANCE, MAX_ITERATIONS
    DENSITY_TOLERANCE, MAX_ITERATIONS = tolerance, max_iterations
    scene = js.scenes.hydrostatic_tank(nx=nx)
    dx = scene.meta["dx"]
    model = js.Model(dim=2, kernel="cubic_spline", density="summation", viscosity=VISCOSITY, walls="no_slip",
                     gravity=True, scheme="dfsph_experiment")
    state = scene.state.replace(m=np.full(scene.state.n, lattice_mass("cubic_spline", 2, dx, 2 * dx, 1000.0),
                                          np.float32))
    scene = scene.replace(model=model, state=state)
    sim = js.make_simulation(scene)
    state, params = sim.prepare(scene.state, scene.params)
    carry = blank_carry(model, state, sim.allocate(state.x))
    step = jax.jit(sim.step)  # compiled anew for each tolerance (a module constant)
    return scene, step, step(carry, params, jnp.zeros((), jnp.float32)), params


def main(argv=None) -> int:
    global DENSITY, WALL_INCREMENT, VISCOSITY
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--density", choices=("summation", "continuity"), default="summation")
    parser.add_argument("--wall-increment", choices=("below", "linear"), default="below")
    parser.add_argument("--viscosity", choices=("none", "monaghan"), default="none")
    parser.add_argument("--tolerance", type=float, default=DENSITY_TOLERANCE_DEFAULT,
                        help="the density solve's tolerance in the runs (default 1e-4)")
    parser.add_argument("--steps", type=int, default=40, help="steps of each run (default 40)")
    parser.add_argument("--nx", type=int, nargs="*", default=[20, 40], help="tanks H/nx (20 and 40)")
    args = parser.parse_args(argv)
    DENSITY, WALL_INCREMENT, VISCOSITY = args.density, args.wall_increment, args.viscosity
    js.schemes.register("dfsph_experiment", DFSPH, replace=True)
    print(f"density {DENSITY}, wall increment {WALL_INCREMENT}, viscosity {VISCOSITY}, "
          f"run tolerance {args.tolerance:g}, {args.steps} steps")
    for nx in args.nx:
        dt = {20: 0.005, 40: 0.0035}.get(nx, 0.1 / nx)
        scene, step, carry, params = _tank(nx, 1e-7, 5000)
        solved = step(carry, params, jnp.float32(0.002))
        fluid = np.asarray(scene.state.kind) == FLUID
        y = np.asarray(scene.state.x)[fluid, 1]
        exact = scene.meta["exact_pressure"](y)

        def l2(c):
            p = np.asarray(c.scheme.p)[fluid]
            return np.sqrt(np.mean((p - exact) ** 2) / np.mean(exact ** 2))

        acc = np.linalg.norm(np.asarray(solved.state.v)[fluid] / 0.002, axis=1)
        print(f"H/{nx}: solved at rest in {int(solved.scheme.density_iterations)} iterations, "
              f"p L2 against rho g (H - y) {l2(solved):.4f}, mean |a| {acc.mean():.3f} m/s^2, largest {acc.max():.3f}")
        scene, step, carry, params = _tank(nx, args.tolerance, 5000 if args.tolerance < 1e-5 else 1000)
        speeds, pressures = [], []
        for _ in range(args.steps):
            carry = step(carry, params, jnp.float32(dt))
            speeds.append(float(np.abs(np.asarray(carry.state.v)[fluid]).max()))
            pressures.append(l2(carry))
        marks = [max(1, round(args.steps * q / 4)) - 1 for q in (1, 2, 3, 4)]
        print(f"H/{nx}: largest speed after " + ", ".join(str(k + 1) for k in marks) + f" steps of {dt} s: "
              + ", ".join(f"{speeds[k]:.3f}" for k in marks) + " m/s; p L2 then "
              + ", ".join(f"{pressures[k]:.4f}" for k in marks)
              + ("" if int(carry.status) == 0 else f"; stopped at step {int(carry.fail_step)} (status {int(carry.status)})"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
