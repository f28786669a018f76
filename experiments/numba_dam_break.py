"""A hand-written numba step of jaxsph's default 2D dam break, for `benchmark.py --only dam_break`.

Run by an interpreter that has numba; it needs no jaxsph. It reads the initial state and the
parameters that `benchmark.py` writes from ``jaxsph.scenes.dam_break`` (an ``.npz``) and
advances them with the scheme of the scene's defaults, term for term as jaxsph writes them:
Wendland C2 with support h, continuity density with δ-SPH diffusion (Fourtakas' hydrostatic
correction), Tait, Monaghan artificial viscosity with the no-slip ghost velocity, Adami walls
that push and never pull, gravity, leapfrog (kick, drift, density at the new positions,
kick), and the adaptive step dt = min(C h/(c_max + |v|max), C_f sqrt(h/|a|max)) of each new
state. It is a yardstick of what compiled loops over the pairs take for the same work, not a
part of the project.

Each step sorts the particles into a grid of cells of side h (a counting sort; the arrays are
kept in cell order, rows of cells along x contiguous) and visits the 3 × 3 cells around each
particle: no neighbour list, no skin. The three passes over the pairs (density rate of the
fluid, the walls' values, the forces on the fluid) copy the candidates of a cell's 3 × 3
block into contiguous buffers once for all the particles of the cell, and evaluate every
candidate without branches (the kernel's (1 − q)_+ is zero beyond h and at the particle
itself), in the working dtype; rows of cells run on ``--threads`` threads (numba's
``prange``), as in the seed physics' numba step (`limit_numba.py`).

    ../venv-numba/bin/python experiments/numba_dam_break.py --state STATE.npz --t-end 0.677

Prints one JSON line: the wall time of the steps (numba's compilation excluded), the step
count, the smallest and largest dt, the front position x/a of the fluid at t_end, whether
every fluid particle is inside the tank's box, and particle-steps per second.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numba
import numpy as np
from numba import njit, prange

FLUID, WALL = 0, 1

# Constants of the scheme, in the working dtype (a float64 scalar would promote the pair loops).
(K_ZERO, K_ONE, K_FOUR, K_H, K_INVH, K_SIGMA, K_FSCALE, K_EPSH2, K_DIFF, K_HYDRO, K_GY, K_ALPHA, K_BETA, K_RHO0,
 K_B, K_GAMMA, K_C0, K_PFLOOR, K_CHALF) = range(19)
CAP = 256  # candidates of one cell's 3 × 3 block


@njit(parallel=True, fastmath=True)
def bin_cells(x, lower, inv_cell, ncx, ncy, cell):
    for i in prange(x.shape[0]):
        cx = min(max(int((x[i, 0] - lower[0]) * inv_cell), 0), ncx - 1)
        cy = min(max(int((x[i, 1] - lower[1]) * inv_cell), 0), ncy - 1)
        cell[i] = cy * ncx + cx


@njit
def counting_sort(cell, start, perm):
    start[:] = 0
    for i in range(cell.shape[0]):
        start[cell[i] + 1] += 1
    for c in range(1, start.shape[0]):
        start[c] += start[c - 1]
    cursor = start[:-1].copy()
    for i in range(cell.shape[0]):
        perm[cursor[cell[i]]] = i
        cursor[cell[i]] += 1


@njit(parallel=True)
def reorder(perm, src, dst):
    for k in prange(perm.shape[0]):
        for f in range(src.shape[1]):
            dst[k, f] = src[perm[k], f]


# Columns of the state table (one row a particle, kept in cell order): the state and its
# acceleration, then the pressure and what the fluid sees of a particle (ρ, p and the viscous
# velocity: a wall's from `wall_values`, a fluid particle's own).
X, Y, VX, VY, RHO, M, KIND, AX, AY, P, RS, PS, GX, GY = range(14)
NCOL = 14


@njit(inline="always")
def gather_block(s, start, ncx, ncy, cx, cy, buf, cols):
    """Copy the columns ``cols`` of the candidates of cell (cx, cy)'s 3 × 3 block into ``buf``."""
    n = 0
    for ry in range(max(cy - 1, 0), min(cy + 2, ncy)):
        lo = start[ry * ncx + max(cx - 1, 0)]
        hi = start[ry * ncx + min(cx + 1, ncx - 1) + 1]
        for j in range(lo, hi):
            for f in range(cols.shape[0]):
                buf[f, n] = s[j, cols[f]]
            n += 1
    return n


@njit(parallel=True, fastmath=True)
def density_rate(s, start, ncx, ncy, K, scratch, drho):
    """dρ/dt of the fluid: continuity Σ m_b v_ab·∇W_ab plus δ-SPH diffusion over fluid b."""
    zero, one, fscale, epsh2 = K[K_ZERO], K[K_ONE], K[K_FSCALE], K[K_EPSH2]
    invh, diff, hydro = K[K_INVH], K[K_DIFF], K[K_HYDRO]
    cols = np.array([X, Y, VX, VY, RHO, M, KIND])
    for cy in prange(ncy):
        buf = scratch[cy]
        for cx in range(ncx):
            c = cy * ncx + cx
            if start[c] == start[c + 1]:
                continue
            n = gather_block(s, start, ncx, ncy, cx, cy, buf, cols)
            for j in range(n):  # m_b/ρ_b of fluid neighbours, 0 for walls (diffusion weight)
                buf[7, j] = buf[5, j] / buf[4, j] if buf[6, j] == FLUID else zero
            for a in range(start[c], start[c + 1]):
                if s[a, KIND] != FLUID:
                    drho[a] = zero
                    continue
                xa, ya, vxa, vya, rhoa = s[a, X], s[a, Y], s[a, VX], s[a, VY], s[a, RHO]
                acc = zero
                for j in range(n):
                    dx = xa - buf[0, j]
                    dy = ya - buf[1, j]
                    r2 = dx * dx + dy * dy
                    t = max(one - math.sqrt(r2) * invh, zero)
                    f = fscale * t * t * t  # (dW/dr)/r
                    cont = buf[5, j] * ((vxa - buf[2, j]) * dx + (vya - buf[3, j]) * dy)
                    psi = rhoa - buf[4, j] - hydro * dy
                    acc += f * (cont + diff * buf[7, j] * r2 / (r2 + epsh2) * psi)
                drho[a] = acc


@njit(parallel=True, fastmath=True)
def wall_values(s, start, ncx, ncy, K, scratch):
    """Adami's wall pressure (floored at 0), density and no-slip ghost velocity of the wall rows
    into the columns the fluid sees (RS, PS, GX, GY); fluid rows keep their own values."""
    zero, one, four, invh, sigma, gy = K[K_ZERO], K[K_ONE], K[K_FOUR], K[K_INVH], K[K_SIGMA], K[K_GY]
    rho0, b, gamma, pfloor = K[K_RHO0], K[K_B], K[K_GAMMA], K[K_PFLOOR]
    cols = np.array([X, Y, VX, VY, RHO, KIND, P])
    for cy in prange(ncy):
        buf = scratch[cy]
        for cx in range(ncx):
            c = cy * ncx + cx
            walls = False
            for a in range(start[c], start[c + 1]):
                s[a, RS], s[a, PS], s[a, GX], s[a, GY] = s[a, RHO], s[a, P], s[a, VX], s[a, VY]
                walls = walls or s[a, KIND] == WALL
            if not walls:
                continue
            n = gather_block(s, start, ncx, ncy, cx, cy, buf, cols)
            for j in range(n):  # walls take their values from fluid neighbours only
                buf[5, j] = one if buf[5, j] == FLUID else zero
            for a in range(start[c], start[c + 1]):
                if s[a, KIND] != WALL:
                    continue
                xa, ya = s[a, X], s[a, Y]
                sw = zero
                sp = zero
                svx = zero
                svy = zero
                for j in range(n):
                    dx = xa - buf[0, j]
                    dy = ya - buf[1, j]
                    q = math.sqrt(dx * dx + dy * dy) * invh
                    t = max(one - q, zero)
                    w = buf[5, j] * sigma * t * t * t * t * (one + four * q)
                    sw += w
                    sp += w * (buf[6, j] + buf[4, j] * dy * gy)
                    svx += w * buf[2, j]
                    svy += w * buf[3, j]
                if sw > zero:
                    pw = max(sp / sw, zero)
                    s[a, PS] = pw
                    s[a, RS] = rho0 * (one + max(pw, pfloor) / b) ** (one / gamma)
                    s[a, GX] = 2 * s[a, VX] - svx / sw
                    s[a, GY] = 2 * s[a, VY] - svy / sw
                else:
                    s[a, PS] = zero
                    s[a, RS] = rho0


@njit(parallel=True, fastmath=True)
def forces(s, start, ncx, ncy, K, scratch):
    """dv/dt of the fluid (columns AX, AY): symmetric pressure gradient (fluid–wall pairs
    floored at 0), Monaghan artificial viscosity on the viscous velocities, gravity."""
    zero, one, invh, fscale, epsh2, h = K[K_ZERO], K[K_ONE], K[K_INVH], K[K_FSCALE], K[K_EPSH2], K[K_H]
    alpha, beta, gy, c0, chalf, rho0 = K[K_ALPHA], K[K_BETA], K[K_GY], K[K_C0], K[K_CHALF], K[K_RHO0]
    cols = np.array([X, Y, GX, GY, RS, PS, M, KIND])
    for cy in prange(ncy):
        buf = scratch[cy]
        for cx in range(ncx):
            c = cy * ncx + cx
            if start[c] == start[c + 1]:
                continue
            n = gather_block(s, start, ncx, ncy, cx, cy, buf, cols)
            for j in range(n):  # p/ρ², 1 for walls (push only), the Tait sound speed
                buf[5, j] = buf[5, j] / (buf[4, j] * buf[4, j])
                buf[7, j] = one if buf[7, j] == WALL else zero
                buf[8, j] = c0 * (buf[4, j] / rho0) ** chalf
            for a in range(start[c], start[c + 1]):
                if s[a, KIND] != FLUID:
                    s[a, AX] = zero
                    s[a, AY] = zero
                    continue
                xa, ya, vxa, vya, rhoa = s[a, X], s[a, Y], s[a, GX], s[a, GY], s[a, RS]
                pa = s[a, PS] / (rhoa * rhoa)
                ca = c0 * (rhoa / rho0) ** chalf
                ax = zero
                ay = zero
                for j in range(n):
                    dx = xa - buf[0, j]
                    dy = ya - buf[1, j]
                    r2 = dx * dx + dy * dy
                    t = max(one - math.sqrt(r2) * invh, zero)
                    f = fscale * t * t * t
                    coef = pa + buf[5, j]
                    coef = coef - buf[7, j] * min(coef, zero)  # walls push, never pull
                    mu = h * min((vxa - buf[2, j]) * dx + (vya - buf[3, j]) * dy, zero) / (r2 + epsh2)
                    coef += (-alpha * (ca + buf[8, j]) * mu + beta * mu * mu) / (rhoa + buf[4, j])
                    g = -buf[6, j] * coef * f
                    ax += g * dx
                    ay += g * dy
                s[a, AX] = ax
                s[a, AY] = ay + gy


@njit(parallel=True, fastmath=True)
def tait(s, K):
    one, b, gamma, rho0 = K[K_ONE], K[K_B], K[K_GAMMA], K[K_RHO0]
    for i in prange(s.shape[0]):
        s[i, P] = b * ((s[i, RHO] / rho0) ** gamma - one)


@njit(parallel=True, fastmath=True)
def kick(s, dt_half):
    for i in prange(s.shape[0]):
        if s[i, KIND] == FLUID:
            s[i, VX] += dt_half * s[i, AX]
            s[i, VY] += dt_half * s[i, AY]


@njit(parallel=True, fastmath=True)
def kick_drift(s, dt):
    half = dt * 0.5
    for i in prange(s.shape[0]):
        if s[i, KIND] == FLUID:
            s[i, VX] += half * s[i, AX]
            s[i, VY] += half * s[i, AY]
            s[i, X] += dt * s[i, VX]
            s[i, Y] += dt * s[i, VY]


@njit
def stable_dt(s, K, cfl, cfl_force):
    c_max = 0.0
    v2 = 0.0
    a2 = 0.0
    c0, chalf, rho0 = K[K_C0], K[K_CHALF], K[K_RHO0]
    for i in range(s.shape[0]):
        if s[i, KIND] == FLUID:
            c_max = max(c_max, c0 * (s[i, RHO] / rho0) ** chalf)
            v2 = max(v2, s[i, VX] ** 2 + s[i, VY] ** 2)
            a2 = max(a2, s[i, AX] ** 2 + s[i, AY] ** 2)
    h = K[K_H]
    dt = cfl * h / max(c_max + math.sqrt(v2), 1e-30)
    return min(dt, cfl_force * math.sqrt(h / max(math.sqrt(a2), 1e-30)))


class Run:
    """The state table in cell order, the grid and the scheme's constants."""

    def __init__(self, state, dtype):
        self.dtype = dtype
        x = np.asarray(state["x"], np.float64)
        n = len(x)
        s = np.zeros((n, NCOL), dtype)
        s[:, X], s[:, Y] = x[:, 0], x[:, 1]
        s[:, VX], s[:, VY] = state["v"][:, 0], state["v"][:, 1]
        s[:, RHO], s[:, M], s[:, KIND] = state["rho"], state["m"], state["kind"]
        self.s, self.spare = s, np.empty_like(s)
        g = lambda k: float(state[k])  # noqa: E731
        h, rho0, b, gamma = g("h"), g("rho0"), g("stiffness"), g("exponent")
        c0 = math.sqrt(gamma * b / rho0)
        sigma = 7.0 / math.pi / h ** 2
        K = np.zeros(19, dtype)
        K[K_ONE], K[K_FOUR], K[K_H], K[K_INVH], K[K_SIGMA] = 1.0, 4.0, h, 1.0 / h, sigma
        K[K_FSCALE] = -20.0 * sigma / h ** 2
        K[K_EPSH2] = g("eps") * h * h
        K[K_DIFF] = g("delta") * h * c0
        K[K_HYDRO] = rho0 / c0 ** 2 * g("gravity_y")
        K[K_GY], K[K_ALPHA], K[K_BETA], K[K_RHO0], K[K_B], K[K_GAMMA] = g("gravity_y"), g("alpha"), g("beta"), rho0, b, gamma
        K[K_C0], K[K_CHALF] = c0, 0.5 * (gamma - 1.0)
        K[K_PFLOOR] = b * (g("rho_min_ratio") ** gamma - 1.0)
        self.K, self.cfl, self.cfl_force = K, g("cfl"), g("cfl_force")
        lo, hi = x.min(axis=0) - h, x.max(axis=0) + h
        self.lower, self.inv_cell = lo, 1.0 / h
        self.ncx, self.ncy = (int(math.ceil((hi[i] - lo[i]) / h)) for i in range(2))
        self.start = np.zeros(self.ncx * self.ncy + 1, np.int64)
        self.cell, self.perm = np.empty(n, np.int64), np.empty(n, np.int64)
        self.scratch = np.zeros((self.ncy, 9, CAP), dtype)
        self.drho = np.zeros(n, dtype)
        self.sort()
        self.accelerations()

    def sort(self):
        bin_cells(self.s, self.lower, self.inv_cell, self.ncx, self.ncy, self.cell)
        counting_sort(self.cell, self.start, self.perm)
        most = max(np.diff(self.start).max() * 9, 1)
        if most > CAP:  # a 3 × 3 block can hold at most 9 times the fullest cell
            self.scratch = np.zeros((self.ncy, 9, int(most)), self.dtype)
        reorder(self.perm, self.s, self.spare)
        self.s, self.spare = self.spare, self.s

    def accelerations(self):
        """Walls' values, then the fluid's accelerations at the current ρ."""
        tait(self.s, self.K)
        wall_values(self.s, self.start, self.ncx, self.ncy, self.K, self.scratch)
        forces(self.s, self.start, self.ncx, self.ncy, self.K, self.scratch)

    def limit(self):
        return stable_dt(self.s, self.K, self.cfl, self.cfl_force)

    def step(self, dt):
        dt = self.dtype.type(dt)
        kick_drift(self.s, dt)
        self.sort()
        density_rate(self.s, self.start, self.ncx, self.ncy, self.K, self.scratch, self.drho)
        self.s[:, RHO] += dt * self.drho
        self.accelerations()
        kick(self.s, dt * self.dtype.type(0.5))


def advance(run, t_end):
    t, steps, dts = 0.0, 0, []
    dt = run.limit()
    while t < t_end * (1 - 1e-9):
        dt = min(dt, t_end - t)
        run.step(dt)
        t += dt
        steps += 1
        dts.append(dt)
        if not np.all(np.isfinite(run.s[:, :2])):
            raise SystemExit(f"non-finite positions at step {steps}, t = {t:g}")
        dt = run.limit()
    return steps, dts


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--state", required=True, help="the .npz benchmark.py writes")
    parser.add_argument("--t-end", type=float, required=True, help="simulated seconds")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    args = parser.parse_args()
    numba.set_num_threads(args.threads)
    state = dict(np.load(args.state))
    dtype = np.dtype(args.dtype)
    advance(Run(state, dtype), 20 * float(state["h"]) / 1000.0)  # compile every function first
    run = Run(state, dtype)
    start = time.perf_counter()
    steps, dts = advance(run, args.t_end)
    wall = time.perf_counter() - start
    s = run.s
    fluid = s[:, KIND] == FLUID
    xf = s[fluid][:, :2]
    lower, upper = state["domain_lower"], state["domain_upper"]
    print(json.dumps(dict(
        wall_time_s=wall, steps=steps, particles=len(s), fluid=int(fluid.sum()), dt_min=min(dts), dt_max=max(dts),
        front=float(xf[:, 0].max() / float(state["a"])), inside=bool(np.all((xf >= lower) & (xf <= upper))),
        particle_steps_per_s=steps * len(s) / wall, threads=args.threads, dtype=args.dtype,
    )))


if __name__ == "__main__":
    main()
