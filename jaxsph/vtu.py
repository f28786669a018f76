"""ParaView files: one VTU file per frame and a ``.pvd`` series (meshio, the ``io`` extra:
``pip install -e ".[io]"``), written through `jaxsph.files.atomic_path`; `jaxsph.io`
re-exports `write_vtu_series` and `read_vtu`."""

from __future__ import annotations

import os

import numpy as np

from jaxsph.files import atomic_path

__all__ = ["read_vtu", "write_vtu_series"]


def _meshio():
    try:
        import meshio
    except ImportError as err:  # pragma: no cover - depends on the installation
        raise ImportError('VTU files need meshio: pip install -e ".[io]"') from err
    return meshio


def write_vtu_series(folder, result, prefix: str = "frame"):
    """One VTU file per frame (particles as vertices, with v, speed, rho, p, kind) and a
    ``<prefix>.pvd`` series that ParaView opens with the frame times. Returns the .pvd path."""
    meshio = _meshio()
    os.makedirs(folder, exist_ok=True)
    f = result.frames
    entries = []
    for k in range(len(f.t)):
        x = np.asarray(f.x[k], float)
        if x.shape[1] < 3:
            x = np.concatenate([x, np.zeros((len(x), 3 - x.shape[1]))], axis=1)
        v = np.asarray(f.v[k], float)
        v3 = np.concatenate([v, np.zeros((len(v), 3 - v.shape[1]))], axis=1) if v.shape[1] < 3 else v
        mesh = meshio.Mesh(
            points=x, cells=[("vertex", np.arange(len(x)).reshape(-1, 1))],
            point_data={"velocity": v3, "speed": np.linalg.norm(v, axis=1), "density": np.asarray(f.rho[k], float),
                        "pressure": np.asarray(f.p[k], float),
                        "kind": np.asarray(result.kind if f.kind is None else f.kind[k], np.int32)},
        )
        name = f"{prefix}_{k:05d}.vtu"
        with atomic_path(os.path.join(folder, name)) as tmp:
            meshio.write(tmp, mesh, file_format="vtu")
        entries.append(f'    <DataSet timestep="{float(f.t[k])!r}" part="0" file="{name}"/>')
    pvd = os.path.join(folder, f"{prefix}.pvd")
    with atomic_path(pvd) as tmp:
        with open(tmp, "w") as out:
            out.write('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n  <Collection>\n')
            out.write("\n".join(entries) + "\n  </Collection>\n</VTKFile>\n")
    return pvd


def read_vtu(path):
    """Points ``[n, 3]`` and point data (dict) of one VTU file."""
    mesh = _meshio().read(os.fspath(path))
    return mesh.points, dict(mesh.point_data)
