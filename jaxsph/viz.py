"""Rendering: particles to PNG and video, free surfaces by marching squares/cubes.

matplotlib draws the particles (2D scatter with particle-sized markers, 3D scatter views),
imageio writes MP4 (ffmpeg) and GIF, and scikit-image reconstructs iso-surfaces of the SPH
colour field c(x) = Σ_f (m_f/ρ_f) W(x − x_f), sampled on a grid by SPH interpolation:
`skimage.measure.find_contours` in 2D and `skimage.measure.marching_cubes` in 3D. The
``viz`` extra installs them: ``pip install -e ".[viz]"``.
"""

from __future__ import annotations

import os
import warnings

import jax.numpy as jnp
import numpy as np

from jaxsph.errors import ConfigError
from jaxsph.interpolate import interpolate
from jaxsph.io import atomic_path
from jaxsph.kernels import get_kernel
from jaxsph.kinds import FLUID, PAD

__all__ = [
    "FIELDS",
    "animate",
    "colour_field_grid",
    "field_values",
    "frame_kind",
    "reconstruct_surface",
    "render_frame",
    "render_mesh",
    "render_result",
    "surface_area_volume",
    "write_mesh",
]

FIELDS = ("speed", "pressure", "density", "vx", "vy", "vz")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def field_values(frames, k, field: str):
    """Per-particle values of ``field`` (one of `FIELDS`) in frame ``k``."""
    if field == "speed":
        return np.linalg.norm(frames.v[k], axis=1)
    if field == "pressure":
        return np.asarray(frames.p[k])
    if field == "density":
        return np.asarray(frames.rho[k])
    axes = {"vx": 0, "vy": 1, "vz": 2}
    if field in axes and axes[field] < frames.v.shape[2]:
        return np.asarray(frames.v[k][:, axes[field]])
    raise ConfigError(f"field: unknown field {field!r}; valid fields are {list(FIELDS)}")


def _spacing(x, sample: int = 256):
    """Median nearest-neighbour distance of a sample of particles (the marker size)."""
    rng = np.random.default_rng(0)
    pick = x[rng.choice(len(x), size=min(sample, len(x)), replace=False)]
    d2 = np.sum((pick[:, None, :] - x[None, :, :]) ** 2, axis=-1)
    d2[d2 == 0] = np.inf
    return float(np.sqrt(np.median(np.min(d2, axis=1))))


def _figure(x, kind, values, field, title, size_px, dpi, limits=None, vrange=None):
    plt = _plt()
    dim = x.shape[1]
    fig = plt.figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi)
    fluid = kind == FLUID
    solid = (kind != FLUID) & (kind != PAD)  # padding and retired particles are not drawn
    lo = x.min(axis=0) if limits is None else limits[0]
    hi = x.max(axis=0) if limits is None else limits[1]
    vmin, vmax = (np.nanmin(values[fluid]), np.nanmax(values[fluid])) if vrange is None else vrange
    if dim == 3:
        ax = fig.add_subplot(projection="3d")
        ax.scatter(*x[solid].T, s=0.5, c="0.7", alpha=0.2)
        sc = ax.scatter(*x[fluid].T, s=2, c=values[fluid], cmap="viridis", vmin=vmin, vmax=vmax)
        ax.set_xlim(lo[0], hi[0]), ax.set_ylim(lo[1], hi[1]), ax.set_zlim(lo[2], hi[2])
        ax.set_box_aspect(np.maximum(hi - lo, 1e-9))
    else:
        ax = fig.add_subplot()
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1] if dim > 1 else -1, hi[1] if dim > 1 else 1)
        ax.set_aspect("equal")
        y = x[:, 1] if dim > 1 else np.zeros(len(x))
        # Marker area of about one particle spacing, in points².
        spacing = _spacing(x)
        width_pts = fig.get_size_inches()[0] * 72 * ax.get_position().width
        size = max((spacing / max(hi[0] - lo[0], 1e-9) * width_pts) ** 2, 0.5)
        ax.scatter(x[solid, 0], y[solid], s=size, c="0.6", marker="s", linewidths=0)
        sc = ax.scatter(x[fluid, 0], y[fluid], s=size, c=values[fluid], cmap="viridis", vmin=vmin, vmax=vmax,
                        linewidths=0)
    fig.colorbar(sc, ax=ax, label=field, shrink=0.8)
    ax.set_title(title)
    return fig


def render_frame(path, x, kind, values, field: str = "speed", title: str = "", size_px=(800, 600), dpi: int = 100,
                 limits=None, vrange=None):
    """One frame to PNG: fluid coloured by ``values``, walls grey. Returns ``path``."""
    plt = _plt()
    fig = _figure(np.asarray(x), np.asarray(kind), np.asarray(values), field, title, size_px, dpi, limits, vrange)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    plt.close(fig)
    return path


def frame_kind(result, k):
    """The particle kinds of frame ``k`` of a `Result` (``frames.kind[k]``, or the kinds at the
    start where the frames hold none)."""
    return result.kind if result.frames.kind is None else result.frames.kind[k]


def render_result(folder, result, field: str = "speed", frames=None, size_px=(800, 600)):
    """PNG snapshots of ``frames`` (default: first, middle, last) of a `Result`. Returns the paths."""
    f = result.frames
    frames = frames if frames is not None else sorted({0, len(f.t) // 2, len(f.t) - 1})
    limits = (f.x.reshape(-1, f.x.shape[2]).min(axis=0), f.x.reshape(-1, f.x.shape[2]).max(axis=0))
    paths = []
    for k in frames:
        values = field_values(f, k, field)
        path = os.path.join(folder, f"frame_{k:05d}.png")
        render_frame(path, f.x[k], frame_kind(result, k), values, field, f"t = {f.t[k]:.4g} s", size_px,
                     limits=limits)
        paths.append(path)
    return paths


def animate(path, result, field: str = "speed", fps: int = 15, size_px=(800, 600), dpi: int = 100):
    """A video of all frames with a time label: MP4 (ffmpeg) or GIF by the file extension."""
    import imageio.v2 as imageio

    plt = _plt()
    f = result.frames
    limits = (f.x.reshape(-1, f.x.shape[2]).min(axis=0), f.x.reshape(-1, f.x.shape[2]).max(axis=0))
    all_values = np.concatenate([field_values(f, k, field)[frame_kind(result, k) == FLUID] for k in range(len(f.t))])
    vrange = (float(np.nanmin(all_values)), float(np.nanmax(all_values)))
    ext = os.path.splitext(path)[1].lower()
    with atomic_path(path) as tmp, warnings.catch_warnings():
        # imageio-ffmpeg starts ffmpeg with a preexec_fn, so Python runs its fork handlers and
        # JAX warns that a fork of a multithreaded process may deadlock. The child only execs
        # ffmpeg and never runs JAX code, so the warning does not apply here.
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
        kwargs = {"fps": fps, "macro_block_size": 1} if ext == ".mp4" else {"duration": 1.0 / fps}
        with imageio.get_writer(tmp, format="FFMPEG" if ext == ".mp4" else "GIF", **kwargs) as writer:
            for k in range(len(f.t)):
                fig = _figure(np.asarray(f.x[k]), np.asarray(frame_kind(result, k)), field_values(f, k, field), field,
                              f"t = {f.t[k]:.4g} s", size_px, dpi, limits, vrange)
                fig.canvas.draw()
                frame = np.asarray(fig.canvas.buffer_rgba())[:, :, :3]
                plt.close(fig)
                writer.append_data(frame)
    return path


def colour_field_grid(x, m, rho, kind, kernel_name: str, h: float, spacing: float, pad: float | None = None):
    """The colour field c on a regular grid around the fluid: ``(c, origin, spacing)``.

    c has shape ``[nx, ny(, nz)]`` (axis order x, y, z); ``origin`` is the grid's first point.
    """
    x = np.asarray(x, float)
    fluid = np.asarray(kind) == FLUID
    pad = h if pad is None else pad
    lo, hi = x[fluid].min(axis=0) - pad, x[fluid].max(axis=0) + pad
    axes = [np.arange(a, b + spacing, spacing) for a, b in zip(lo, hi)]
    grid = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)
    kernel = get_kernel(kernel_name, x.shape[1])
    xf = jnp.asarray(x[fluid])
    ones = jnp.ones(len(xf))
    c = interpolate(jnp.asarray(grid), xf, jnp.asarray(np.asarray(m)[fluid], float),
                    jnp.asarray(np.asarray(rho)[fluid], float), ones, kernel, h)
    return np.array(c).reshape([len(a) for a in axes]), lo, spacing


def reconstruct_surface(x, m, rho, kind, kernel_name: str, h: float, spacing: float | None = None, level: float = 0.5):
    """The free surface as the ``level`` iso-line/surface of the colour field.

    Returns, in 3D, ``(vertices [v, 3], faces [f, 3])`` from marching cubes; in 2D a list of
    closed polylines ``[p, 2]`` from marching squares. ``spacing`` defaults to h/4.
    """
    from skimage import measure

    spacing = spacing or h / 4
    c, origin, spacing = colour_field_grid(x, m, rho, kind, kernel_name, h, spacing)
    if c.ndim == 3:
        verts, faces, _, _ = measure.marching_cubes(c, level=level, spacing=(spacing,) * 3)
        return verts + origin[None, :], faces
    return [line * spacing + origin[None, :] for line in measure.find_contours(c, level)]


def surface_area_volume(vertices, faces):
    """Area and enclosed volume of a closed triangle mesh (divergence theorem)."""
    v = np.asarray(vertices, float)[np.asarray(faces)]
    cross = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    area = 0.5 * np.sum(np.linalg.norm(cross, axis=1))
    volume = abs(np.sum(np.einsum("ij,ij->i", v[:, 0], cross))) / 6.0
    return area, volume


def write_mesh(path, vertices, faces):
    """A triangle mesh to PLY, OBJ or VTU (by extension, with meshio), atomically."""
    import meshio

    mesh = meshio.Mesh(points=np.asarray(vertices, float), cells=[("triangle", np.asarray(faces, np.int32))])
    ext = os.path.splitext(path)[1].lower()
    fmt = {".ply": "ply", ".obj": "obj", ".vtu": "vtu"}.get(ext)
    if fmt is None:
        raise ValueError(f"write_mesh: unknown extension {ext!r}; use .ply, .obj or .vtu")
    with atomic_path(path) as tmp:
        meshio.write(tmp, mesh, file_format=fmt)
    return path


def draw_mesh(ax, vertices, faces, light=(0.3, -0.5, 0.8)):
    """Add a shaded triangle mesh to a matplotlib 3D axis (limits and aspect set to the mesh)."""
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    v = np.asarray(vertices, float)
    tri = v[np.asarray(faces)]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    light = np.asarray(light, float) / np.linalg.norm(light)
    shade = 0.35 + 0.65 * np.abs(normal @ light)
    ax.add_collection3d(Poly3DCollection(tri, facecolors=plt.cm.Blues(0.3 + 0.6 * shade), edgecolor="none"))
    lo, hi = v.min(axis=0), v.max(axis=0)
    ax.set_xlim(lo[0], hi[0]), ax.set_ylim(lo[1], hi[1]), ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(np.maximum(hi - lo, 1e-9))
    return ax


def render_mesh(path, vertices, faces, title: str = "", size_px=(800, 600), dpi: int = 100):
    """A shaded view of a triangle mesh to PNG."""
    plt = _plt()
    fig = plt.figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi)
    ax = draw_mesh(fig.add_subplot(projection="3d"), vertices, faces)
    ax.set_title(title)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    plt.close(fig)
    return path
