"""`rollout` split over devices: ``rollout(scene, ..., mesh=...)``, the differentiable run on
slabs (`jaxsph.run.slabs`).

The layout (the slab bounds, the rows of each device and the neighbour-list capacity) is
chosen on the host from the scene's concrete state, since no capacity can grow inside a
trace, and the particles are dealt out to the rows by a gather of the (possibly traced)
state. Two programs under `jax.shard_map` follow: the first carry (a dt = 0 step) and the
scan of frame blocks. Particles migrate between the slabs at the rebuilds as in `simulate`,
but the bounds stay those of the scene's state for the whole rollout. Each frame is the
owned rows of every device with their global indices; outside the mesh they are scattered
into the user's particle order, so a frame's gradient reaches each particle once.

Differentiation goes through the halo exchanges and migrations (`jax.lax.ppermute`, whose
transpose is the reverse permutation) and the gathers and scatters of the layout; the
mesh's reductions are of integers or of values outside the gradient (the stability limit),
and a replicated input's cotangent (the `Params`) is summed over the devices by
`shard_map`'s transpose.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec

from jaxsph.integrators import blank_carry, first_carry
from jaxsph.kinds import PAD
from jaxsph.results import Trajectory
from jaxsph.run.slab_part import AXIS, join_own, split_own
from jaxsph.run.slab_program import carry_specs, split_step
from jaxsph.run.slabs import SplitRun, laid_out, row_index, slab_list
from jaxsph.schemes import resolve
from jaxsph.timestep import fixed_or_stable

__all__ = ["SplitRollout"]


class SplitRollout:
    """The layout and the two programs of a rollout split over ``mesh``, sized from the
    scene's state as `simulate` sizes one frame interval."""

    def __init__(self, scene, sim, mesh):
        with jax.ensure_compile_time_eval():
            run = SplitRun(scene, sim, mesh)
            x = np.asarray(scene.state.x)
            self.bounds = run._bounds(x)
            self.index = row_index(run.layout, self.bounds, x)
        self.sim, self.mesh, self.layout = sim, run.mesh, run.layout
        self.step = split_step(sim.model, sim.space, self.layout)

    def _specs(self, carry):
        return carry_specs(jax.tree_util.tree_structure(carry), resolve(self.sim.model).particle_fields)

    def init(self, state, params):
        """The first carry of ``state`` (a dt = 0 step), on the mesh; differentiable."""
        lay, sim = self.layout, self.sim
        blank = blank_carry(sim.model, state, None, 0)
        fills = dict(rho=params.rho0, kind=PAD)
        local = laid_out(self.index, state, fills, xp=jnp)
        local = local.replace(kind=local.kind.astype(jnp.int32))
        fields = resolve(sim.model).particle_fields
        rows, run = split_own(blank.scheme, fields)
        own = join_own(laid_out(self.index, rows, {}, xp=jnp), run, fields)
        with jax.ensure_compile_time_eval():
            nbrs = slab_list(lay, self.index, self.bounds, np.zeros((self.index.size, sim.model.dim)), sim.dtype)
        nbrs = dataclasses.replace(nbrs, ref=jax.lax.stop_gradient(local.x))
        carry = dataclasses.replace(blank, state=local, scheme=own, nbrs=nbrs)
        specs, whole = self._specs(carry), PartitionSpec()
        zero = jnp.zeros((), sim.dtype)
        first = jax.shard_map(lambda c, p: first_carry(self.step, c, p, zero), mesh=self.mesh,
                              in_specs=(specs, whole), out_specs=specs, check_vma=False)
        return first(carry, params)

    def run(self, carry, params, n_steps: int, save_every: int, checkpoint: bool) -> Trajectory:
        """``n_steps`` steps of ``params.dt`` (where positive, else the first carry's
        stability limit, outside the gradient) from the carry of `init`, a frame every
        ``save_every``; frames and the final state in the user's particle order."""
        lay, step = self.layout, self.step
        specs, whole = self._specs(carry), PartitionSpec()
        rows = PartitionSpec(None, AXIS)

        def loop(carry, params):
            dt = fixed_or_stable(params, carry.dt_stable)

            def block(cr, _):
                cr, _ = jax.lax.scan(lambda c, _: (step(c, params, dt), None), cr, None, length=save_every)
                s = cr.state
                return cr, (cr.t, s.x[:lay.owned], s.v[:lay.owned], s.rho[:lay.owned], cr.nbrs.gid[:lay.owned])

            if checkpoint:
                block = jax.checkpoint(block)
            carry, frames = jax.lax.scan(block, carry, None, length=n_steps // save_every)
            s = carry.state
            final = jax.tree_util.tree_map(lambda a: a[:lay.owned], s), carry.nbrs.gid[:lay.owned]
            return carry.status, frames, final

        program = jax.shard_map(loop, mesh=self.mesh, in_specs=(specs, whole),
                                out_specs=(whole, (whole, rows, rows, rows, rows), PartitionSpec(AXIS)),
                                check_vma=False)
        status, (t, x, v, rho, gid), (state, final_gid) = program(carry, params)
        n = lay.count
        frame = jnp.arange(gid.shape[0])[:, None]
        where = jnp.where(gid >= 0, gid, n)

        def ordered(a):  # [frames, rows, ...] in the user's order [frames, n, ...]
            return jnp.zeros((a.shape[0], n) + a.shape[2:], a.dtype).at[frame, where].set(a, mode="drop")

        last = jnp.where(final_gid >= 0, final_gid, n)
        final = jax.tree_util.tree_map(
            lambda a: jnp.zeros((n,) + a.shape[1:], a.dtype).at[last].set(a, mode="drop"), state)
        return Trajectory(t=t, x=ordered(x), v=ordered(v), rho=ordered(rho), status=status, final=final)
