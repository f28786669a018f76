"""Surface-tension scenes: resting drop (Laplace pressure, CSF and the cohesion calibration),
oscillating drop against Rayleigh (viscous, and inviscid for three periods at nx = 15, 20,
30), square drop relaxing to a circle.

    python experiments/droplets.py        # about 8 minutes on 2 CPU cores

Writes droplets.{csv,png} to ``--out`` (experiments/results). The cohesion force has no physical σ: its
effective σ is read off the Laplace pressure of a resting drop, σ_eff = R·p_inner.
"""

from __future__ import annotations

import argparse
import math
import os

import numpy as np

import jaxsph as js
from _common import add_out, pyplot, save_figure, save_rows


def inner_pressure(scene, res):
    values = []
    for x, p in zip(res.frames.x, res.frames.p):
        r = np.hypot(*(x - x.mean(axis=0)).T)
        values.append(p[r < 0.5 * scene.meta["radius"]].mean())
    return np.asarray(values)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_out(parser)
    args = parser.parse_args(argv)
    rows = []
    # Resting drops: CSF (σ = 1) and cohesion (κ = 1, 2).
    resting = {}
    for name, coefficient in (("csf", 1.0), ("cohesion", 1.0), ("cohesion", 2.0)):
        scene = js.scenes.droplet(nx=15, nu=0.05, sigma=coefficient)
        scene = scene.replace(model=scene.model.replace(surface_tension=name))
        res = js.simulate(scene, t_end=5.0, n_frames=251)
        p = inner_pressure(scene, res)
        mean = float(p[125:].mean())
        resting[(name, coefficient)] = (res.frames.t, p)
        rows.append(["resting", name, coefficient, f"{mean:.4g}", f"{mean * scene.meta['radius']:.4g}", res.status.message])
        print(f"resting drop {name} coefficient {coefficient}: inner pressure {mean:.4f} -> sigma_eff = {mean:.4f} "
              f"(R = 1), {res.status.message}")
    sigma_eff = float(rows[0][4])
    # Oscillating drop (CSF).
    scene = js.scenes.droplet(nx=15, nu=0.05, amplitude=0.1)
    res = js.simulate(scene, t_end=6.0, n_frames=241)
    d = js.scenes.deformation(res.frames.x)
    period = js.scenes.oscillation_period(res.frames.t, d)
    rayleigh = 2 * math.pi / scene.meta["rayleigh_omega"]
    rayleigh_eff = 2 * math.pi / js.scenes.rayleigh_frequency(sigma_eff, 1.0, 1.0)
    rows.append(["oscillating", "csf", 1.0, f"{period:.4g}", f"{rayleigh:.4g}", f"{rayleigh_eff:.4g}"])
    print(f"oscillating drop: period {period:.3f}, Rayleigh {rayleigh:.3f} (with sigma_eff {rayleigh_eff:.3f})")
    # Inviscid drops (ν = 0: the scheme's stabilisation only), three periods.
    inviscid = {}
    for nx in (15, 20, 30):
        sc = js.scenes.droplet(nx=nx, nu=0.0, amplitude=0.1)
        inv = js.simulate(sc, t_end=3 * rayleigh, n_frames=121, throw=False)
        d_inv = js.scenes.deformation(inv.frames.x)
        p_inv = js.scenes.oscillation_period(inv.frames.t, d_inv)
        inviscid[nx] = (inv.frames.t, d_inv, p_inv)
        rows.append([f"inviscid nx={nx}", "csf", 1.0, f"{p_inv:.4g}", f"{p_inv / rayleigh:.4g}", inv.status.message])
        print(f"inviscid drop nx={nx}: period {p_inv:.3f} = {p_inv / rayleigh:.3f} Rayleigh, {inv.status.message}")
    # Square drop (CSF).
    squares = {}
    for nu in (0.3, 0.1):  # the scene's default, and an underdamped drop
        sq = js.scenes.square_droplet(nx=15, nu=nu)
        sq_res = js.simulate(sq, t_end=2.0, n_frames=41, throw=False)
        circ = np.array([js.scenes.circularity(x) for x in sq_res.frames.x])
        squares[nu] = (sq_res.frames.t, circ)
        late = circ[sq_res.frames.t >= 0.5]
        rows.append([f"square nu={nu:g}", "csf", 1.0, f"{circ.max():.4g}", f"{late.min():.4g}", sq_res.status.message])
        print(f"square drop nu={nu:g}: circularity max {circ.max():.3f}, lowest from t = 0.5 on {late.min():.3f}")

    columns = ("case", "model", "coefficient", "value_1", "value_2", "value_3")
    save_rows(os.path.join(args.out, "droplets.csv"), [dict(zip(columns, row)) for row in rows])
    print("droplets.csv's values: (resting: inner pressure, sigma_eff, status; oscillating: period, Rayleigh, "
          "Rayleigh with sigma_eff; inviscid: period, period/Rayleigh, status; square: max circularity, "
          "lowest from t = 0.5 on, status)")

    plt = pyplot()

    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    window = 50  # one time unit of frames
    for i, ((name, k), (t, p)) in enumerate(resting.items()):
        axes[0].plot(t, p, color=f"C{i}", lw=0.3, alpha=0.5)
        smooth = np.convolve(p, np.ones(window) / window, mode="valid")
        axes[0].plot(t[window - 1:], smooth, color=f"C{i}", label=f"{name}, coefficient {k:g} (1 s mean)")
    axes[0].axhline(1.0, color="k", ls=":", label="σ/R (CSF target)")
    axes[0].set_xlabel("t"), axes[0].set_ylabel("inner pressure"), axes[0].legend(fontsize=8)
    axes[0].set_title("resting drop, R = 1, nx = 15")
    axes[1].plot(res.frames.t, d, label=f"ν = 0.05, nx = 15: period {period:.2f}")
    for nx, (t_inv, d_inv, p_inv) in inviscid.items():
        axes[1].plot(t_inv, d_inv, lw=0.8, label=f"ν = 0, nx = {nx}: period {p_inv:.2f}")
    amp = np.max(np.abs(d[res.frames.t < rayleigh]))
    t = np.linspace(0.0, 3 * rayleigh, 400)
    axes[1].plot(t, amp * np.sin(2 * math.pi * t / rayleigh), "k:", label=f"Rayleigh period {rayleigh:.2f}")
    axes[1].plot(t, amp * np.sin(2 * math.pi * t / rayleigh_eff), "--", color="0.5", lw=0.8,
                 label=f"Rayleigh with σ_eff = {sigma_eff:.2f}: {rayleigh_eff:.2f}")
    axes[1].set_xlabel("t"), axes[1].set_ylabel("(Ixx − Iyy)/(Ixx + Iyy)"), axes[1].legend(fontsize=8)
    axes[1].set_title("mode-2 oscillation (CSF, σ = 1)")
    for nu, (t_sq, circ) in squares.items():
        axes[2].plot(t_sq, circ, "o-", ms=3, label=f"ν = {nu:g}" + (" (default)" if nu == 0.3 else ""))
    axes[2].legend(fontsize=8)
    axes[2].axhline(0.97, color="k", ls=":"), axes[2].axhline(math.pi / 4, color="0.5", ls=":")
    axes[2].set_xlabel("t"), axes[2].set_ylabel("circularity 4πA/P²"), axes[2].set_title("square drop, nx = 15")
    fig.tight_layout()
    save_figure(fig, os.path.join(args.out, "droplets.png"))


if __name__ == "__main__":
    main()
