"""The 3D dam break rendered as a free surface: marching cubes on the SPH colour field.

    python experiments/dam_break_3d_surface.py            # dx = a/8, to T = 1.5 and 3 (about 4 minutes)
    python experiments/dam_break_3d_surface.py --dx 0.05

Writes experiments/results/dam_break_3d_surface.png (shaded meshes at two times) and
experiments/results/dam_break_3d_surface.ply (the later surface).
"""

from __future__ import annotations

import argparse
import os

import jaxsph as js
from _common import add_out, pyplot, save_figure



def main(argv=None):
    parser = argparse.ArgumentParser(description="3D dam-break free surface by marching cubes")
    parser.add_argument("--dx", type=float, default=1.0 / 8)
    add_out(parser, what="folder for the PLY and PNG files")
    args = parser.parse_args(argv)
    scene = js.scenes.dam_break(dx=args.dx, dim=3)
    ts = scene.meta["time_scale"]
    times = (1.5, 3.0)
    res = js.simulate(scene, t_end=times[-1] * ts, n_frames=3)
    print(f"3D dam break: {scene.state.n} particles, {res.steps} steps, {res.wall_time:.1f} s, {res.status.message}")
    plt = pyplot()

    fig = plt.figure(figsize=(12, 4.5))
    h = float(scene.params.h)
    for i, k in enumerate((1, 2)):
        verts, faces = js.viz.reconstruct_surface(res.frames.x[k], scene.state.m, res.frames.rho[k], res.kind,
                                                  scene.model.kernel, h, spacing=h / 3)
        ax = js.viz.draw_mesh(fig.add_subplot(1, 2, i + 1, projection="3d"), verts, faces, light=(0.4, -0.6, 0.7))
        ax.set_xlim(0, scene.meta["tank_length"]), ax.set_ylim(0, 0.5), ax.set_zlim(0, 2)
        ax.set_box_aspect((scene.meta["tank_length"], 0.5, 2))
        ax.view_init(elev=22, azim=-70)
        ax.set_title(f"T = {res.frames.t[k] / ts:.1f} ({len(faces)} triangles)")
        if k == 2:
            js.viz.write_mesh(os.path.join(args.out, "dam_break_3d_surface.ply"), verts, faces)
    fig.tight_layout()
    save_figure(fig, os.path.join(args.out, "dam_break_3d_surface.png"))


if __name__ == "__main__":
    main()
