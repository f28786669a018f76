"""Files: atomic writes, HDF5 trajectories, ParaView VTU series, CSV tables (`simulate`'s
checkpoints are `jaxsph.run.checkpoint`, written through `atomic_path`).

Every file is written to a temporary name beside its target and renamed onto it when complete
(`atomic_path`), so a crash never leaves a truncated file: readers see the old file or the new
one. HDF5 uses h5py and VTU uses meshio (the ``io`` extra: ``pip install -e ".[io]"``).

HDF5 layout (one file per run): datasets ``t [F]``, ``x, v [F, n, d]``, ``rho, p [F, n]``,
``frame_kind [F, n]`` (int8: each frame's kinds, a retired particle `PAD`) and ``retired [F]``
(fluid particles retired by each frame), resizable along F and appended frame by frame;
``kind [n]`` and ``m [n]`` at the start; each with a ``units`` attribute (`UNITS`; the kinds a
``legend``); group ``params`` with one dataset per `Params`
leaf; attributes ``model`` (JSON of the `Model`), ``scene``, ``jaxsph_version``,
``kind_legend``, ``units``, ``status``, ``steps``, ``dt``, ``wall_time``, and for a failed run
``message``, ``fail_step``, ``fail_time``, ``fail_particle``, ``stable_dt``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import tempfile

import numpy as np

from jaxsph.errors import ConfigError
from jaxsph.model import Model, Params, State
from jaxsph.results import Frames, Result
from jaxsph.status import Status

__all__ = [
    "TrajectoryWriter",
    "atomic_path",
    "check_writable",
    "load_result",
    "model_from_json",
    "model_to_json",
    "read_vtu",
    "remove_stale_temporaries",
    "save_result",
    "write_rows",
    "write_vtu_series",
]


def _temporary_prefix(path) -> str:
    return f".tmp-{os.path.basename(path)}-"


def _file_mode() -> int:
    """The mode a new file gets under the process's umask (0644 under umask 022)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; on success rename it onto ``path``.

    The rename is atomic on POSIX file systems, so readers see the old file or the new one,
    never a partial write; on an exception the temporary file is removed and ``path`` is
    untouched. The file is published with the mode the umask gives a new file. The temporary
    name is ``.tmp-<name>-<random>``, so `remove_stale_temporaries` finds what a killed
    process left.
    """
    path = os.fspath(path)
    tmp = _temporary_file(path)
    try:
        yield tmp
        os.chmod(tmp, _file_mode())
        try:
            os.replace(tmp, path)
        except OSError as err:
            raise ConfigError(f"cannot write {path!r}: {err.strerror or err}") from None
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)
        raise


def _temporary_file(path: str) -> str:
    """A new, empty temporary file beside ``path`` (`atomic_path`'s), or a `ConfigError`
    naming ``path`` when it cannot be made there (no such folder and none can be made, no
    permission, a read-only or full file system, a name too long)."""
    folder = os.path.dirname(os.path.abspath(path))
    try:
        os.makedirs(folder, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=_temporary_prefix(path), suffix=os.path.splitext(path)[1])
    except OSError as err:
        raise ConfigError(f"cannot write {path!r}: {err.strerror or err}") from None
    os.close(fd)
    return tmp


def check_writable(name: str, path) -> None:
    """Make and remove a temporary file beside ``path``, as `atomic_path` will: a
    `ConfigError` naming ``name`` and ``path`` if it cannot be made."""
    try:
        os.remove(_temporary_file(os.fspath(path)))
    except ConfigError as err:
        raise ConfigError(f"{name}: {err}") from None


def remove_stale_temporaries(path) -> list[str]:
    """Remove the temporary files of `atomic_path` for ``path`` that a killed process left
    beside it; returns their paths."""
    folder = os.path.dirname(os.path.abspath(os.fspath(path)))
    prefix = _temporary_prefix(os.fspath(path))
    removed = []
    if os.path.isdir(folder):
        for name in os.listdir(folder):
            if name.startswith(prefix):
                with contextlib.suppress(FileNotFoundError):
                    os.remove(os.path.join(folder, name))
                    removed.append(os.path.join(folder, name))
    return removed


def write_rows(path, rows):
    """Write ``rows`` (dicts with the same keys) as a CSV table through `atomic_path`; floats
    are written with 6 significant digits."""
    import csv

    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


# What the HDF5 datasets hold (SI units) and what the particle kinds mean.
UNITS = {"t": "s", "x": "m", "v": "m/s", "rho": "kg/m^d (d the dimension)", "p": "Pa", "m": "kg"}
KIND_LEGEND = {"0": "FLUID", "1": "WALL", "2": "PAD"}


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("jaxsph")
    except PackageNotFoundError:  # pragma: no cover - a source tree that was not installed
        return "unknown"


def _h5py():
    try:
        import h5py
    except ImportError as err:  # pragma: no cover - depends on the installation
        raise ImportError('HDF5 files need h5py: pip install -e ".[io]"') from err
    return h5py


def model_to_json(model) -> str:
    """The `Model` as JSON (its fields are strings, ints and booleans)."""
    return json.dumps(dataclasses.asdict(model), sort_keys=True)


def model_from_json(text):
    """The `Model` back from `model_to_json`."""
    return Model(**json.loads(text))


def _write_params(group, params):
    for field in dataclasses.fields(params):
        group.create_dataset(field.name, data=np.asarray(getattr(params, field.name)))


def _read_params(group):
    values = {}
    for name in group:
        value = group[name][()]
        values[name] = float(value) if np.ndim(value) == 0 else np.asarray(value)
    return Params(**values)


class TrajectoryWriter:
    """Append frames to one HDF5 file, published atomically on `close`.

    Frames go to a temporary file beside ``path`` (flushed after every frame); `close` writes
    the run's attributes and renames the file onto ``path``. A crash leaves ``path`` as it was.

    Usage::

        with TrajectoryWriter("run.h5", kind, m, params, model) as w:
            w.append(t, x, v, rho, p)
    """

    def __init__(self, path, kind, m, params, model, scene_name: str = ""):
        h5py = _h5py()
        self._path = os.fspath(path)
        self._ctx = atomic_path(self._path)
        self._tmp = self._ctx.__enter__()
        self._file = h5py.File(self._tmp, "w")
        self._file.create_dataset("kind", data=np.asarray(kind))
        self._file.create_dataset("m", data=np.asarray(m))
        _write_params(self._file.create_group("params"), params)
        self._file.attrs["model"] = model_to_json(model)
        self._file.attrs["scene"] = scene_name
        self._file.attrs["jaxsph_version"] = _version()
        self._file.attrs["kind_legend"] = json.dumps(KIND_LEGEND)
        self._file.attrs["units"] = json.dumps(UNITS)
        self._file["kind"].attrs["legend"] = json.dumps(KIND_LEGEND)
        self._file["m"].attrs["units"] = UNITS["m"]
        self._n = len(np.asarray(kind))
        self._count = 0

    def append(self, t, x, v, rho, p, kind=None, retired=None):
        """Add one frame (NumPy or device arrays); ``kind``: the frame's particle kinds ``[n]``
        (dataset ``frame_kind``, default the file's ``kind``), ``retired``: the fluid
        particles retired by then (dataset ``retired``, default 0)."""
        x, v, rho, p = (np.asarray(a) for a in (x, v, rho, p))
        kind = np.asarray(self._file["kind"] if kind is None else kind).astype(np.int8)
        retired = np.asarray(0 if retired is None else retired, np.int64)
        if self._count == 0:
            d = x.shape[1]
            f = self._file
            f.create_dataset("t", shape=(0,), maxshape=(None,), dtype="f8")
            f.create_dataset("x", shape=(0, self._n, d), maxshape=(None, self._n, d), dtype=x.dtype, chunks=(1, self._n, d))
            f.create_dataset("v", shape=(0, self._n, d), maxshape=(None, self._n, d), dtype=v.dtype, chunks=(1, self._n, d))
            f.create_dataset("rho", shape=(0, self._n), maxshape=(None, self._n), dtype=rho.dtype, chunks=(1, self._n))
            f.create_dataset("p", shape=(0, self._n), maxshape=(None, self._n), dtype=p.dtype, chunks=(1, self._n))
            f.create_dataset("frame_kind", shape=(0, self._n), maxshape=(None, self._n), dtype=np.int8,
                             chunks=(1, self._n))
            f.create_dataset("retired", shape=(0,), maxshape=(None,), dtype=np.int64)
            for name in ("t", "x", "v", "rho", "p"):
                f[name].attrs["units"] = UNITS[name]
            f["frame_kind"].attrs["legend"] = json.dumps(KIND_LEGEND)
        k = self._count
        for name, value in (("t", np.asarray(t, float)), ("x", x), ("v", v), ("rho", rho), ("p", p),
                            ("frame_kind", kind), ("retired", retired)):
            ds = self._file[name]
            ds.resize(k + 1, axis=0)
            ds[k] = value
        self._count += 1
        self._file.flush()

    def close(self, status: int = 0, steps: int = 0, dt: float = 0.0, wall_time: float = 0.0, **extra):
        """Write the run's attributes (``extra``: more of them, e.g. a failure's ``message``,
        ``fail_step``, ``fail_time``, ``fail_particle``, ``stable_dt``) and publish the file."""
        if self._file is None:
            return
        self._file.attrs.update(status=int(status), steps=int(steps), dt=float(dt), wall_time=float(wall_time))
        self._file.attrs.update(extra)
        self._file.close()
        self._file = None
        self._ctx.__exit__(None, None, None)

    def abort(self):
        """Drop the temporary file; ``path`` is left as it was."""
        if self._file is not None:
            self._file.close()
            self._file = None
            with contextlib.suppress(FileNotFoundError):
                os.remove(self._tmp)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()


def save_result(path, result):
    """Write a `Result` (all frames, kinds, masses, Params, Model, status) to HDF5."""
    scene = result.scene
    name = scene.meta.get("name", "") if scene is not None else ""
    with TrajectoryWriter(path, result.kind, np.asarray(result.state.m), result.params, _model_of(result), name) as w:
        f = result.frames
        for k in range(len(f.t)):
            w.append(f.t[k], f.x[k], f.v[k], f.rho[k], f.p[k], kind=None if f.kind is None else f.kind[k],
                     retired=None if result.retired is None else result.retired[k])
        w.close(status=result.status.code, steps=result.steps, dt=result.dt, wall_time=result.wall_time)


def _model_of(result):
    if result.scene is not None:
        return result.scene.model
    raise ValueError("save_result: the result carries no scene, so its Model is unknown")


def load_result(path):
    """Read an HDF5 trajectory back as a `Result` (``scene`` is None; ``state`` the last frame)."""
    h5py = _h5py()
    try:
        with h5py.File(os.fspath(path), "r") as f:
            frame_kind = f["frame_kind"][()].astype(np.int32) if "frame_kind" in f else None
            frames = Frames(t=f["t"][()], x=f["x"][()], v=f["v"][()], rho=f["rho"][()], p=f["p"][()],
                            kind=frame_kind)
            retired = f["retired"][()] if "retired" in f else None
            kind, m = f["kind"][()], f["m"][()]
            params = _read_params(f["params"])
            attrs = dict(f.attrs)
    except (OSError, KeyError) as err:
        raise ConfigError(f"{os.fspath(path)!r} is not a readable jaxsph trajectory: {err}") from None
    state = None
    if len(frames.t):
        last = kind if frames.kind is None else frames.kind[-1]
        state = State(x=frames.x[-1], v=frames.v[-1], rho=frames.rho[-1], m=np.where(last != kind, 0, m), kind=last)
    return Result(
        frames=frames, kind=kind, status=Status(code=int(attrs.get("status", 0)), step=int(attrs.get("fail_step", -1)),
                                        time=float(attrs.get("fail_time", float("nan"))),
                                        particle=int(attrs.get("fail_particle", -1))),
        steps=int(attrs.get("steps", 0)), dt=float(attrs.get("dt", 0.0)), wall_time=float(attrs.get("wall_time", 0.0)),
        compile_time=0.0, compile_count=0, neighbor_regrowths=0, state=state, params=params, scene=None,
        retired=retired,
    )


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
