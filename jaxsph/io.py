"""Files: HDF5 trajectories and sweep files, ParaView VTU series, CSV tables (`simulate`'s
and `sweep`'s checkpoints are `jaxsph.run.checkpoint` and `jaxsph.run.sweep_checkpoint`).

The VTU series is `jaxsph.vtu` (re-exported here). Every file is written through
`jaxsph.files.atomic_path` (re-exported here), so a crash never
leaves a truncated file. HDF5 uses h5py and VTU uses meshio (the ``io`` extra:
``pip install -e ".[io]"``). A sweep's file (`SweepWriter`) holds the same datasets with a
leading member axis, and per member its status, steps and time steps.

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

import numpy as np

from jaxsph import term_names
from jaxsph.errors import ConfigError
from jaxsph.files import _temporary_file, atomic_path, check_writable, remove_stale_temporaries  # noqa: F401
from jaxsph.model import Model, Params, State
from jaxsph.results import Frames, Result, SweepResult, solver_attrs
from jaxsph.status import Status
from jaxsph.vtu import read_vtu, write_vtu_series  # noqa: F401 (re-exported)

__all__ = [
    "SweepWriter",
    "TrajectoryWriter",
    "atomic_path",
    "check_writable",
    "load_result",
    "load_sweep",
    "model_from_json",
    "model_to_json",
    "read_vtu",
    "remove_stale_temporaries",
    "save_result",
    "write_rows",
    "write_vtu_series",
]


def write_rows(path, rows, digits: int = 6):
    """Write ``rows`` (dicts with the same keys) as a CSV table through `atomic_path`; floats
    are written with ``digits`` significant digits."""
    import csv

    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.{digits}g}" if isinstance(v, float) else v) for k, v in r.items()})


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
    """The `Model` back from `model_to_json`.

    A Model holds the names of its terms, not their code: a term a script registered
    (`jaxsph.terms`) must be registered in this process too; a `ConfigError` names each one
    that is not."""
    fields = json.loads(text)
    missing = term_names.unregistered(fields)
    if missing:
        words = ", ".join(f"Model.{field} = {name!r} (terms.{term_names.FAMILIES.get(field, 'SHIFTING')})"
                          for field, name in missing)
        raise ConfigError(f"model_from_json: the model names terms not registered in this process: {words}; "
                          f"register them (e.g. js.terms.VISCOSITY.register(name, entry)) before reading it back")
    return Model(**fields)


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

    def append(self, t, x, v, rho, p, kind=None, retired=None, zone_mass=None, m=None):
        """Add one frame (NumPy or device arrays); ``kind``: the frame's particle kinds ``[n]``
        (dataset ``frame_kind``, default the file's ``kind``), ``retired``: the fluid
        particles retired by then (dataset ``retired``, default 0); ``zone_mass``: the mass
        through each open-boundary zone's face by then ``[Z]`` (dataset ``zone_mass``, written
        where the first frame gives one of Z > 0); ``m``: the frame's masses ``[n]`` (dataset
        ``frame_m``, likewise; open boundaries move masses between slots)."""
        x, v, rho, p = (np.asarray(a) for a in (x, v, rho, p))
        kind = np.asarray(self._file["kind"] if kind is None else kind).astype(np.int8)
        retired = np.asarray(0 if retired is None else retired, np.int64)
        extra = [(name, np.asarray(value)) for name, value in (("zone_mass", zone_mass), ("frame_m", m))
                 if value is not None and np.size(value)]
        if self._count == 0:
            for name, value in extra:
                self._file.create_dataset(name, shape=(0,) + value.shape, maxshape=(None,) + value.shape,
                                          dtype=value.dtype)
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
                            ("frame_kind", kind), ("retired", retired),
                            *[(name, value) for name, value in extra if name in self._file]):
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
                     retired=None if result.retired is None else result.retired[k],
                     zone_mass=None if result.zone_mass is None else result.zone_mass[k],
                     m=None if f.m is None else f.m[k])
        w.close(status=result.status.code, steps=result.steps, dt=result.dt, wall_time=result.wall_time,
                **solver_attrs(result.solver))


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
                            kind=frame_kind, m=f["frame_m"][()] if "frame_m" in f else None)
            retired = f["retired"][()] if "retired" in f else None
            zone_mass = f["zone_mass"][()] if "zone_mass" in f else None
            kind, m = f["kind"][()], f["m"][()]
            params = _read_params(f["params"])
            attrs = dict(f.attrs)
    except (OSError, KeyError) as err:
        raise ConfigError(f"{os.fspath(path)!r} is not a readable jaxsph trajectory: {err}") from None
    state = None
    if len(frames.t):
        last = kind if frames.kind is None else frames.kind[-1]
        m_last = np.where(last != kind, 0, m) if frames.m is None else frames.m[-1]
        state = State(x=frames.x[-1], v=frames.v[-1], rho=frames.rho[-1], m=m_last, kind=last)
    return Result(
        frames=frames, kind=kind, status=Status(code=int(attrs.get("status", 0)), step=int(attrs.get("fail_step", -1)),
                                        time=float(attrs.get("fail_time", float("nan"))),
                                        particle=int(attrs.get("fail_particle", -1))),
        steps=int(attrs.get("steps", 0)), dt=float(attrs.get("dt", 0.0)), wall_time=float(attrs.get("wall_time", 0.0)),
        compile_time=0.0, compile_count=0, neighbor_regrowths=0, state=state, params=params, scene=None,
        retired=retired, zone_mass=zone_mass, solver=_solver_of(attrs),
    )


def _solver_of(attrs) -> dict | None:
    """`Result.solver` from a file's ``solver_<name>`` attributes (None where it has none)."""
    solver = {name[len("solver_"):]: value for name, value in attrs.items() if name.startswith("solver_")}
    return solver or None


# Per-member datasets of a sweep file beside its frames (`SweepWriter`), with their dtypes.
SWEEP_MEMBER_FIELDS = {"valid": bool, "retired": np.int64, "status": np.int64, "fail_step": np.int64,
                       "fail_time": np.float64, "fail_particle": np.int64, "steps": np.int64, "dt": np.float64,
                       "dt_min": np.float64, "dt_max": np.float64}


class SweepWriter:
    """A sweep's frames with a leading member axis, in one HDF5 file published atomically.

    The file is made under a temporary name beside ``path`` with every dataset at its full
    size (``x, v [B, F, n, d]``, ``rho, p, frame_kind [B, F, n]``, ``valid, retired [B, F]``
    and per member ``status``, ``fail_step``, ``fail_time``, ``fail_particle``, ``steps``,
    ``dt``, ``dt_min``, ``dt_max``; with ``zones`` > 0 also ``frame_m [B, F, n]`` and
    ``zone_mass [B, F, Z]``; for a scheme with solver counts ``solver_<name> [B]``), and `write` fills the rows of a batch of members as the
    sweep finishes it (flushed each time), so the sweep holds no more than one batch in memory.
    `close` writes the run's attributes and renames the file onto ``path``; a crash leaves
    ``path`` as it was. `load_sweep` reads it back as a `SweepResult`.
    """

    def __init__(self, path, count, t, n, dim, dtype, kind, m, params, model, scene_name: str = "", zones: int = 0):
        h5py = _h5py()
        self._path = os.fspath(path)
        self._ctx = atomic_path(self._path)
        self._tmp = self._ctx.__enter__()
        self._count = int(count)
        f = self._file = h5py.File(self._tmp, "w")
        t = np.asarray(t, float)
        frames = len(t)
        f.create_dataset("t", data=t).attrs["units"] = UNITS["t"]
        f.create_dataset("kind", data=np.asarray(kind)).attrs["legend"] = json.dumps(KIND_LEGEND)
        f.create_dataset("m", data=np.asarray(m)).attrs["units"] = UNITS["m"]
        for name, shape, of in (("x", (count, frames, n, dim), dtype), ("v", (count, frames, n, dim), dtype),
                                ("rho", (count, frames, n), dtype), ("p", (count, frames, n), dtype),
                                ("frame_kind", (count, frames, n), np.int8)):
            f.create_dataset(name, shape=shape, dtype=of, chunks=(1, 1) + shape[2:])
            if name in UNITS:
                f[name].attrs["units"] = UNITS[name]
        f["frame_kind"].attrs["legend"] = json.dumps(KIND_LEGEND)
        for name, of in SWEEP_MEMBER_FIELDS.items():
            f.create_dataset(name, shape=(count, frames) if name in ("valid", "retired") else (count,), dtype=of)
        if zones:  # open boundaries: each frame's masses and the mass through each zone's face
            f.create_dataset("frame_m", shape=(count, frames, n), dtype=dtype, chunks=(1, 1, n))
            f.create_dataset("zone_mass", shape=(count, frames, zones), dtype=np.float64)
        _write_params(f.create_group("params"), params)
        f.attrs.update(model=model_to_json(model), scene=scene_name, jaxsph_version=_version(),
                       kind_legend=json.dumps(KIND_LEGEND), units=json.dumps(UNITS), members=int(count))

    def write(self, start: int, part: dict) -> None:
        """Fill members ``start`` .. ``start + len`` from ``part`` (host arrays keyed like the
        datasets, ``kind`` for ``frame_kind``)."""
        f = self._file
        rows = slice(start, start + len(part["x"]))
        for name in ("x", "v", "rho", "p", *SWEEP_MEMBER_FIELDS):
            f[name][rows] = part[name]
        f["frame_kind"][rows] = np.asarray(part["kind"]).astype(np.int8)
        if "zone_mass" in f:
            f["frame_m"][rows] = part["m"]
            f["zone_mass"][rows] = part["zone_mass"]
        for name in (key for key in part if key.startswith("solver_")):  # a scheme's solver counts [B]
            if name not in f:
                f.create_dataset(name, shape=(self._count,), dtype=np.float64, fillvalue=np.nan)
            f[name][rows] = part[name]
        f.flush()

    def close(self, **attrs) -> None:
        """Write ``attrs`` (e.g. ``wall_time``) and publish the file."""
        if self._file is None:
            return
        self._file.attrs.update(attrs)
        self._file.close()
        self._file = None
        self._ctx.__exit__(None, None, None)

    def abort(self) -> None:
        """Drop the temporary file; ``path`` is left as it was."""
        if self._file is not None:
            self._file.close()
            self._file = None
            with contextlib.suppress(FileNotFoundError):
                os.remove(self._tmp)


def load_sweep(path) -> SweepResult:
    """Read a sweep file (`SweepWriter`, `sweep(output=...)`) back as a `SweepResult`."""
    h5py = _h5py()
    try:
        with h5py.File(os.fspath(path), "r") as f:
            frames = Frames(t=f["t"][()], x=f["x"][()], v=f["v"][()], rho=f["rho"][()], p=f["p"][()],
                            kind=f["frame_kind"][()].astype(np.int32),
                            m=f["frame_m"][()] if "frame_m" in f else None)
            members = {name: f[name][()] for name in SWEEP_MEMBER_FIELDS}
            zone_mass = f["zone_mass"][()] if "zone_mass" in f else None
            solver = {name[len("solver_"):]: f[name][()] for name in f if name.startswith("solver_")} or None
            params, kind, attrs = _read_params(f["params"]), f["kind"][()], dict(f.attrs)
    except (OSError, KeyError) as err:
        raise ConfigError(f"{os.fspath(path)!r} is not a readable jaxsph sweep file: {err}") from None
    status = [Status(code=int(c), step=int(s), time=float(t), particle=int(q)) for c, s, t, q in
              zip(members["status"], members["fail_step"], members["fail_time"], members["fail_particle"])]
    return SweepResult(
        frames=frames, valid=members["valid"], params=params, status=status, steps=members["steps"],
        dt=members["dt"], wall_time=float(attrs.get("wall_time", 0.0)), compile_time=0.0, compile_count=0,
        neighbor_regrowths=int(attrs.get("neighbor_regrowths", 0)), kind=kind, dt_min=members["dt_min"],
        dt_max=members["dt_max"], retired=members["retired"], zone_mass=zone_mass, solver=solver,
    )
