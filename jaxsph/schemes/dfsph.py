"""Divergence-free SPH (Bender & Koschier 2015, 2017): an incompressible scheme entry.

``Model(scheme="dfsph")``. The pressure is not an equation of state's: each step solves for
it, so the step is set by the flow speed instead of the sound speed. One step, in
SPlisHSPlasH's order:

1. the density by summation at x_n (fluid and wall neighbours), and the pair data the
   solves share: m_j ∇W_ij for every slot, G_i = Σ_j m_j ∇W_ij, and the diagonal
   D_i = G'_i·G_i + Σ_fluid j |m_j ∇W_ij|² (G'_i: the wall slots weighted β);
2. the divergence-free solve on v_n, on the particles with at least 7 neighbours (20 in
   3D; SPlisHSPlasH's rule, which leaves a splash's loose particles alone);
3. the non-pressure accelerations (`jaxsph.rhs` without pressure: gravity, viscosity,
   artificial viscosity, surface tension), v* = v_n + dt a;
4. the constant-density solve on the predicted density ρ_i + dt Σ_j m_j (v_i − v_j)·∇W_ij;
5. the drift x_{n+1} = x_n + dt v_{n+1}.

Both solves are SPlisHSPlasH's Jacobi iterations on k = p/ρ² (a pressure force
a_i = −Σ_j m_j (k_i + k_j) ∇W_ij, and β k_i ∇W_ib for a wall particle b, `BETA`):
each iteration adds ω·s_i/(dt² D_i) to k_i (density solve; 1/dt for the divergence solve),
where s_i is the residual clamped at zero, max(ρ*_i − ρ0, 0), so that a particle below its
rest density (at a free surface) takes no pressure. The iterations run under
`lax.while_loop` until the mean residual over the fluid is below the tolerance
(``Params.solver_tolerance`` of ρ0, ``Params.divergence_tolerance`` of ρ0/dt) and at least
``Params.min_iterations`` were done, at most ``Params.max_iterations``; with
``Model.solver_iterations`` = K > 0 exactly K iterations (a fixed loop, which `jax.grad`
differentiates iteration by iteration). Each solve starts
from ``Params.warm_start`` times the last step's pressure on the particles whose predicted
residual is positive (SPlisHSPlasH's warm start; the density solve's first step starts from
the scene's initial pressure, which lives in ρ through the Model's EOS). A step whose
density solve stops at the bound with the error above its tolerance sets
`StatusFlag.SOLVER`.

Differentiation of the while-loop form is implicit (`dfsph_solve.converged`, a `jax.custom_jvp`): the
forward pass runs the iterations as above, and the tangent is that of the converged solve on
the particles it leaves under pressure (k > 0), whose residual holds its value — the linear
system ∂r/∂k dk = −∂r/∂θ dθ on that set, solved by BiCGSTAB with the solve's diagonal as its
preconditioner under `lax.custom_linear_solve`, whose transpose gives reverse mode the adjoint
solve; the particles without pressure keep k = 0. Nothing of the iterations is stored for the
reverse pass. Where every particle under pressure ends on the constraint (r = 0) this is the
derivative of the forward pass; the clamped iteration can also leave a particle under pressure
below ρ0 (pushed there by its neighbours' increments), whose k then depends on the path the
iterations took, which no implicit derivative sees: on such steps the unrolled gradient
(``Model.solver_iterations``) is the derivative of the forward pass, and the implicit one that
of the solve's solution set.

dt ≤ ``Params.cfl_velocity``·h / max(|v|max, ``Params.u_ref``, sqrt(|g| h)) (u_ref: the
largest speed the flow is expected to reach, which keeps a flow at rest from taking steps
its solve cannot follow), dt ≤ ``Params.cfl_force``·
sqrt(h/|a|max) with the largest acceleration of the last step (gravity and the pressure:
a dam break's free face starts at many g), and the viscous and capillary limits of the
Model's terms; the frame pressure is the density solve's p = k ρ².
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import eos as eos_lib
from jaxsph.density import density_summation
from jaxsph.kernels import get_kernel
from jaxsph.kinds import FLUID, WALL
from jaxsph.neighbors import gather, gather_vector, pair_geometry, slot_sums
from jaxsph.rhs import make_rhs
from jaxsph.schemes import Scheme
from jaxsph.schemes.dfsph_solve import DENSITY, DIVERGENCE, Problem, Solve, converged, iterate
from jaxsph.status import StatusFlag
from jaxsph.terms import model_terms

__all__ = ["DFSPH", "DfsphState"]

BETA = 2.0
"""A wall particle's pressure term is β k_i ∇W_ib: 2 mirrors the fluid particle's pressure
(p_b = p_i in the symmetric gradient, as Adami et al.'s walls do). SPlisHSPlasH's 1 (Akinci
et al. 2012) leaves the fluid layer on a wall at twice the hydrostatic pressure (1.7 ρ g
(H − y) on the tank's floor at H/20), which the frame pressure and a wall probe then read."""


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DfsphState:
    """DFSPH's carry state.

    Attributes:
      k: the density solve's k = p/ρ² of the last step ``[n]`` (its warm start).
      k_divergence: the divergence solve's k of the last step ``[n]``.
      p: the density solve's pressure k ρ² of the last step ``[n]`` (the frame pressure).
      error: the last step's mean residuals, relative as the tolerances are ``[2]``
        (density, divergence).
      iterations: the last step's iterations ``[2]``.
      iteration_sum: the iterations summed over the steps taken ``[2]``.
      iteration_max: the most iterations of one step ``[2]``.
      error_sum: the density solve's error summed over the steps taken.
      solves: the number of steps taken (dt > 0).
      failed: the last step's density solve stopped at ``Params.max_iterations`` above its
        tolerance.
      worst: the particle with the largest density residual at the last step's end.
      accel: the largest acceleration of a fluid particle over the last step, |Δv|/dt (at
        the first carry: of gravity and the warm start's pressure), for the dt limit.
    """

    k: jax.Array
    k_divergence: jax.Array
    p: jax.Array
    error: jax.Array
    iterations: jax.Array
    iteration_sum: jax.Array
    iteration_max: jax.Array
    error_sum: jax.Array
    solves: jax.Array
    failed: jax.Array
    worst: jax.Array
    accel: jax.Array


def _blank(model, state) -> DfsphState:
    n, dtype = state.x.shape[0], state.x.dtype

    def zeros(shape, of=dtype):
        return jax.device_put(np.zeros(shape, of))  # placed from the host

    return DfsphState(k=zeros((n,)), k_divergence=zeros((n,)), p=zeros((n,)), error=zeros((2,)),
                      iterations=zeros((2,), np.int32), iteration_sum=zeros((2,), np.int32),
                      iteration_max=zeros((2,), np.int32), error_sum=zeros(()), solves=zeros((), np.int32),
                      failed=zeros((), np.bool_), worst=zeros((), np.int32), accel=zeros(()))


def _rhs(model, space, blocks):
    return make_rhs(model, space, blocks, equation=None)


def _limit(model, params, state, own, force=True):
    """The next step's dt (see the module docstring); without ``force``, the bound the status
    check holds the step just taken to (`_stable_limit`)."""
    fluid = state.kind == FLUID
    speed2 = jnp.max(jnp.where(fluid, jnp.sum(state.v * state.v, axis=-1), 0.0))
    h = params.h
    floor = jnp.asarray(jnp.finfo(state.x.dtype).tiny, state.x.dtype)
    if model.gravity:
        g = jnp.sqrt(jnp.sum(jnp.asarray(params.gravity, state.x.dtype) ** 2))
        floor = jnp.maximum(floor, g * h)
    speed = jnp.sqrt(jax.lax.stop_gradient(jnp.maximum(jnp.maximum(speed2, floor), params.u_ref * params.u_ref)))
    dt = params.cfl_velocity * h / speed
    # The body-force limit with the largest acceleration of the last step (pressure included:
    # a dam break's first steps accelerate its free face at many g).
    if force:
        accel = jax.lax.stop_gradient(own.accel)
        if model.gravity:
            accel = jnp.maximum(accel, g)
        dt = jnp.minimum(dt, params.cfl_force * jnp.sqrt(h / jnp.maximum(accel, floor)))
    for term in model_terms(model).present():
        own_limit = term.dt_limit(params, state.rho)
        if own_limit is not None:
            dt = jnp.minimum(dt, own_limit)
    return dt


def _stable_limit(model, params, state, own):
    """The bound of the step just taken (`StatusFlag.TIMESTEP`): `_limit` without its
    body-force limit. That limit takes the largest acceleration of the step itself, which a
    collision's pressure impulse can raise many times over within one step; it sizes the next
    step, while the velocity limit at the new state already bounds how far the step moved a
    particle. (A run of the a/33 dam break at a 0.4 h skin stopped at t = 0.72 s, the far-wall
    impact, where the acceleration of the step cut that limit below the dt used over dt_tolerance.)"""
    return _limit(model, params, state, own, force=False)


def _frame(own):
    return own.p


def _pressure(model, rho, kept, params):
    return kept


def _check(own, params):
    """`StatusFlag.SOLVER` where the last density solve failed, the particle to blame and
    the error it reached (for `integrators.make_step`)."""
    bits = jnp.where(own.failed, int(StatusFlag.SOLVER), 0).astype(jnp.int32)
    return bits, own.worst, own.error[DENSITY]


def _summary(own) -> dict:
    """The solver counts of a run (host numbers; arrays with a member axis for a sweep)."""
    solves = np.maximum(np.asarray(own.solves), 1)
    total = np.asarray(own.iteration_sum)
    most = np.asarray(own.iteration_max)
    return {
        "steps": np.asarray(own.solves),
        "density_iterations_mean": total[..., DENSITY] / solves,
        "density_iterations_max": most[..., DENSITY],
        "divergence_iterations_mean": total[..., DIVERGENCE] / solves,
        "divergence_iterations_max": most[..., DIVERGENCE],
        "density_error_mean": np.asarray(own.error_sum) / solves,
    }


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class _Operator:
    """The pair data of one step that both solves share: m_j ∇W_ij per slot, G_i, G'_i, 1/D_i."""

    idx: jax.Array
    fluid: jax.Array
    mg: object  # PairVec
    g: jax.Array
    g_own: jax.Array
    inv_d: jax.Array

    @classmethod
    def build(cls, idx, grad_w, mask, m, kind) -> _Operator:
        m_b = gather(m, idx)
        fluid = kind == FLUID
        mg = grad_w * m_b  # masked already: ∇W is 0 off the pairs inside h
        g = mg.sum()
        fluid_b = gather(fluid, idx) & mask
        square = jnp.sum(jnp.where(fluid_b, mg.dot(mg), 0.0), axis=1)
        wall_b = gather(kind == WALL, idx) & mask
        g_own = g + (BETA - 1.0) * (mg * wall_b.astype(g.dtype)).sum()  # the wall slots weighted β in k_i's term
        d = jnp.sum(g_own * g, axis=-1) + square
        ok = fluid & (d > jnp.finfo(d.dtype).tiny)
        return cls(idx=idx, fluid=fluid, mg=mg, g=g, g_own=g_own, inv_d=jnp.where(ok, 1.0 / jnp.where(ok, d, 1.0), 0.0))

    def rate(self, v):
        """Σ_j m_j (v_i − v_j)·∇W_ij ``[n]`` on the fluid (0 elsewhere)."""
        r = jnp.sum(v * self.g, axis=-1) - jnp.sum(self.mg.dot(gather_vector(v, self.idx)), axis=1)
        return jnp.where(self.fluid, r, 0.0)

    def kick(self, k, dt, together=True):
        """The velocity change −dt Σ_j m_j (k_i + k_j) ∇W_ij of a pressure k ``[n]`` given
        on the fluid (a wall slot: β k_i), ``[n, d]``, zero off the fluid. ``together``: the
        components summed in one reduction (`slot_sums`), which JAX cannot transpose; a
        linear map that is transposed (the implicit gradient's) sums them apart."""
        k = jnp.where(self.fluid, k, 0.0)
        a = k[:, None] * self.g_own + jnp.stack(slot_sums(*(self.mg * gather(k, self.idx)).parts, together=together),
                                                -1)
        return jnp.where(self.fluid[:, None], -dt * a, 0.0)


def _make_advance(model, space, blocks, update, part=None):
    """The step; ``part`` (a run split over devices, `jaxsph.run.slab_part.Part`): the values
    the step computes for the halo rows from incomplete neighbourhoods (the solves' warm
    starts and increments, the velocity after the non-pressure accelerations, which are
    the owned rows' alone) are refilled from their owners, and the errors, the largest
    acceleration and the worst particle are the mesh's."""
    kernel = get_kernel(model.kernel, model.dim)
    rhs = _rhs(model, space, blocks)

    def advance(own, s, nbrs, params, dt):
        refill = (lambda a: a) if part is None else (lambda a: part.refill(a, nbrs))
        dtype = s.x.dtype
        h = params.h
        fluid = s.kind == FLUID
        go = dt > 0
        safe = jnp.where(go, dt, 1.0)
        pairs = pair_geometry(space, s.x, nbrs.idx, h)
        f_ab = jnp.where(pairs.mask, kernel.dw_dr_over_r(pairs.r, h), 0.0)
        rho = jnp.where(fluid, density_summation(pairs, s.m, kernel, h), s.rho)
        # As SPlisHSPlasH: no divergence solve for a particle with few neighbours (a splash).
        crowded = jnp.sum(pairs.mask, axis=1) >= (7 if model.dim == 2 else 20)
        # The first carry (dt = 0) keeps the scene's initial pressure as the warm start.
        p0 = jnp.where(fluid, jnp.maximum(eos_lib.pressure(model.eos, s.rho, params), 0.0), 0.0)
        start = jnp.where(go, params.warm_start * own.k, p0 / (rho * rho))

        op = _Operator.build(pairs.idx, pairs.dx * f_ab, pairs.mask, s.m, s.kind)
        fixed = model.solver_iterations

        def solved(which, v, warm, solved_rows):
            pb = Problem(v=v, warm=warm, op=op, rho=rho, dt=dt, params=params, solved_rows=solved_rows,
                         halo=None if part is None else nbrs)
            solve = Solve(which, part)
            return iterate(solve, pb, fixed) if fixed else converged(solve, pb)

        def predicted(which, v, solved_rows):
            pb = Problem(v=v, warm=jnp.zeros_like(rho), op=op, rho=rho, dt=dt, params=params, solved_rows=solved_rows)
            return Solve(which).residual(pb, v) > 0

        warm = refill(jnp.where(predicted(DIVERGENCE, s.v, crowded), params.warm_start * own.k_divergence, 0.0))
        v, k_div, div_err, div_it, _ = solved(DIVERGENCE, s.v, warm, crowded)
        acc = rhs(s.x, v, rho, s.m, s.kind, nbrs.idx, params).acc
        v = refill(jnp.where(fluid[:, None], v + dt * acc, s.v))
        warm = refill(jnp.where(predicted(DENSITY, v, fluid), start, 0.0))
        v, k, rho_err, rho_it, residual = solved(DENSITY, v, warm, fluid)
        # The largest acceleration of the step; at the first carry, that of the warm start.
        a_step = jnp.where(go, (v - s.v) / safe, acc + op.kick(warm, 1.0))
        counted = fluid if part is None else fluid & part.owned(nbrs)
        accel = jnp.sqrt(jnp.max(jnp.where(counted, jnp.sum(a_step * a_step, axis=-1), 0.0)))
        worst = jnp.argmax(residual) if part is None else part.argmax(residual, nbrs)
        if part is not None:
            accel = part.largest(accel)
        x_new = space.wrap(jnp.where(fluid[:, None], s.x + dt * v, s.x))
        nbrs = update(nbrs, x_new)
        taken = go.astype(jnp.int32)
        counts = jnp.stack([rho_it, div_it])
        new_own = DfsphState(
            k=jnp.where(go, k, start), k_divergence=k_div, p=jnp.where(go, k * rho * rho, p0),
            error=jnp.stack([rho_err, div_err]).astype(dtype), iterations=counts,
            iteration_sum=own.iteration_sum + taken * counts,
            iteration_max=jnp.maximum(own.iteration_max, taken * counts),
            error_sum=own.error_sum + jnp.where(go, rho_err, 0.0).astype(dtype), solves=own.solves + taken,
            failed=go & (rho_err > params.solver_tolerance),
            worst=worst.astype(jnp.int32), accel=accel.astype(dtype),
        )
        return s.replace(x=x_new, v=v, rho=rho), new_own, nbrs

    return advance


DFSPH = Scheme(name="dfsph", blank=_blank, make_advance=_make_advance, make_rhs=_rhs, next_dt=_limit, frame=_frame,
               pressure=_pressure, check=_check, stable_limit=_stable_limit, summary=_summary, particle_fields=("k", "k_divergence", "p"),
               mesh_ready=True)
