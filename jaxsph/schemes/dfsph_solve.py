"""The two DFSPH solves (`jaxsph.schemes.dfsph`): their inputs (`Problem`), which solve
(`Solve`: its residual, the scale of its increments, the unit and tolerance of its error), the
Jacobi iterations on k = p/ρ² (`iterate`), and their implicit derivative (`converged`).

`converged` runs `iterate` under `lax.while_loop` and is a `jax.custom_jvp`: the forward pass
is the iteration; the tangent is that of the converged solve on the particles it leaves under
pressure (k > 0), whose residual r(k; θ) holds its value — ∂r/∂k dk = −∂r/∂θ dθ on that set,
dk = 0 elsewhere — solved by BiCGSTAB preconditioned with the solve's diagonal under
`lax.custom_linear_solve`, whose transpose gives reverse mode the adjoint solve. Nothing of the
iterations is stored for the reverse pass.

The pair data a solve works on (``Problem.op``) is the scheme's per-step operator: ``rate(v)``
(Σ_j m_j (v_i − v_j)·∇W_ij), ``kick(k, dt, together)`` (the velocity change of a pressure k;
``together=False`` where it is transposed), ``inv_d``
(1/D_i) and ``fluid``.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["DENSITY", "DIVERGENCE", "Problem", "Solve", "iterate", "converged"]

DENSITY, DIVERGENCE = 0, 1
"""The solves' positions in `DfsphState`'s per-solve arrays."""


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Problem:
    """One solve's inputs: the velocity it starts from, its warm start, the step's pair data,
    the density at x_n, dt, the Params, the rows it acts on (``[n]`` bool), and, split over
    devices, the device's neighbour list (`jaxsph.run.slab_part.SlabList`; None on one)."""

    v: jax.Array
    warm: jax.Array
    op: object  # the scheme's per-step operator
    rho: jax.Array
    dt: jax.Array
    params: object
    solved_rows: jax.Array
    halo: object = None


@dataclasses.dataclass(frozen=True)
class Solve:
    """Which of the two solves (`DENSITY` or `DIVERGENCE`): its residual, the factor of
    s_i/D_i, the unit of its error and its tolerance; ``part``: the device's
    `jaxsph.run.slab_part.Part` of a run split over devices (None: one device)."""

    which: int
    part: object = None

    def safe_dt(self, pb):
        return jnp.where(pb.dt > 0, pb.dt, 1.0)

    def linear(self, pb, dv):
        """The residual's change with the velocity change ``dv`` ``[n]``."""
        rate = pb.op.rate(dv)
        return jnp.where(pb.solved_rows, rate if self.which == DIVERGENCE else pb.dt * rate, 0.0)

    def residual(self, pb, v):
        """The residual before its clamp ``[n]``: the density rate (divergence solve) or the
        predicted density's excess over ρ0 (density solve), zero off the rows."""
        if self.which == DIVERGENCE:
            return self.linear(pb, v)
        return jnp.where(pb.solved_rows, pb.rho + self.linear(pb, v) - pb.params.rho0, 0.0)

    def scale(self, pb):
        safe = self.safe_dt(pb)
        return 1.0 / safe if self.which == DIVERGENCE else 1.0 / (safe * safe)

    def unit(self, pb):
        return self.safe_dt(pb) / pb.params.rho0 if self.which == DIVERGENCE else 1.0 / pb.params.rho0

    def tolerance(self, pb):
        return pb.params.divergence_tolerance if self.which == DIVERGENCE else pb.params.solver_tolerance


def iterate(solve, pb, fixed=0):
    """Jacobi iterations from the warm start (see the module docstring); ``fixed`` > 0:
    exactly that many iterations (`Model.solver_iterations`). Returns v, the solve's k (warm
    start included), its error, its iterations and the clamped residual it left.

    Split over devices (``solve.part``), the warm start and each iteration's increment of k
    are refilled on the halo rows from their owners before they kick (a halo of two support
    radii then holds every value an owned row reads), and the error is the mean over the
    mesh's owned fluid rows, so that every device iterates as often."""
    op, params, dt, part = pb.op, pb.params, pb.dt, solve.part
    v = pb.v + op.kick(pb.warm, dt)
    if part is None:
        n_fluid = jnp.maximum(jnp.sum(op.fluid), 1).astype(v.dtype)
    else:
        owned = part.owned(pb.halo)
        n_fluid = jnp.maximum(part.total(jnp.sum(op.fluid & owned)), 1).astype(v.dtype)
    omega, scale, unit, tolerance = params.relaxation, solve.scale(pb), solve.unit(pb), solve.tolerance(pb)

    def clamped(v):
        return jnp.maximum(solve.residual(pb, v), 0.0)

    def error(s):
        if part is None:
            return jnp.sum(s) * unit / n_fluid
        return part.total(jnp.sum(jnp.where(owned, jax.lax.stop_gradient(s), 0.0))) * unit / n_fluid

    def iterate(c):
        v, k, it, s, _ = c
        dk = omega * scale * s * op.inv_d
        if part is not None:
            dk = part.refill(dk, pb.halo)
        v = v + op.kick(dk, dt)
        s = clamped(v)
        return v, k + dk, it + 1, s, error(s)

    def unmet(c):
        it = c[2].astype(v.dtype)
        return (dt > 0) & (it < params.max_iterations) & ((it < params.min_iterations) | (c[4] > tolerance))

    s0 = clamped(v)
    start = (v, pb.warm, jnp.zeros((), jnp.int32), s0, error(s0))
    if fixed:  # a fixed loop, which reverse-mode differentiation goes through
        v, k, it, s, err = jax.lax.fori_loop(0, fixed, lambda _, c: iterate(c), start)
    else:
        v, k, it, s, err = jax.lax.while_loop(unmet, iterate, start)
    return v, k, err, it, s


GRADIENT_TOLERANCE = {np.dtype(np.float32): 1e-6, np.dtype(np.float64): 1e-12}
"""The relative residual (2-norm) to which the implicit gradient's linear solves iterate, by
dtype; they stop after `GRADIENT_ITERATIONS` if they do not reach it."""

GRADIENT_ITERATIONS = 1000


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def converged(solve, pb):
    """`iterate` under `lax.while_loop`, differentiated implicitly (`_converged_jvp`)."""
    return iterate(solve, pb)


@converged.defjvp
def _converged_jvp(solve, primals, tangents):
    """The solve's derivative on the particles it leaves under pressure (k > 0): their
    residual r(k; θ) keeps its converged value, ∂r/∂k dk = −∂r/∂θ dθ, solved by BiCGSTAB
    (Jacobi, the forward iteration, diverges on this unclamped system) preconditioned with the
    solve's diagonal, under `lax.custom_linear_solve` (whose transpose gives reverse mode the
    adjoint solve); a particle without pressure keeps k = 0. The tangents of v are those of
    v + kick(k) with dk."""
    (pb,), (dpb,) = primals, tangents
    out = iterate(solve, pb)
    k = out[1]
    dtype = k.dtype
    active = (k > 0) & pb.solved_rows & (pb.dt > 0)
    mask = active.astype(dtype)

    def velocity(p, kk):
        return p.v + p.op.kick(kk, p.dt)

    _, dr = jax.jvp(lambda p: solve.residual(p, velocity(p, k)), (pb,), (dpb,))
    inverse = jnp.where(active, solve.scale(pb) * pb.op.inv_d, 1.0)  # the inverse of matvec's diagonal
    tolerance = GRADIENT_TOLERANCE[np.dtype(dtype)]

    def matvec(x):  # −∂r/∂k on the particles under pressure, the identity elsewhere
        return -mask * solve.linear(pb, pb.op.kick(mask * x, pb.dt, together=False)) + (1.0 - mask) * x

    def krylov(mv, b):
        return jax.scipy.sparse.linalg.bicgstab(mv, b, tol=tolerance, atol=0.0, maxiter=GRADIENT_ITERATIONS,
                                                M=lambda r: inverse * r)[0]

    dk = jax.lax.custom_linear_solve(matvec, mask * dr, solve=krylov, transpose_solve=krylov)
    _, dv = jax.jvp(velocity, (pb, k), (dpb, dk))
    zero_it = np.zeros(out[3].shape, jax.dtypes.float0)
    return out, (dv, dk, jnp.zeros_like(out[2]), zero_it, jnp.zeros_like(out[4]))
