"""Checkpoints of `sweep`: one HDF5 file per finished batch of members, in a folder.

A batch's file (``batch_<first member>.h5``) holds what the sweep keeps of its members —
frames, kinds, retired counts, validity, status, steps and time steps — and is written
atomically once the batch has run, so a sweep killed at any point leaves whole files only; a
rerun with the same arguments loads the batches it finds and runs the rest. Members of a batch
do not depend on other batches, so a resumed sweep is bitwise that of an uninterrupted one.
Each file records a fingerprint of the sweep (initial state, every member's Params, Model,
times, domain, batch layout) and is only used by the same sweep.
"""

from __future__ import annotations

import hashlib
import os

import jax
import numpy as np

from jaxsph.errors import ConfigError
from jaxsph.io import _h5py, atomic_path, model_to_json, remove_stale_temporaries

__all__ = ["PART_FIELDS", "batch_path", "fingerprint", "load_batch", "save_batch"]

PART_FIELDS = ("x", "v", "rho", "p", "kind", "valid", "retired", "status", "fail_step", "fail_time",
               "fail_particle", "steps", "dt", "dt_min", "dt_max")
"""What a batch part holds, each with a leading member axis."""


def fingerprint(scene, batch, t_end, n_frames, size) -> str:
    """A digest of what a batch file must match: the initial state, every member's Params,
    the Model, the times, the domain and the batch size."""
    digest = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves((scene.state, batch)):
        a = np.ascontiguousarray(np.asarray(leaf))
        digest.update(str((a.dtype, a.shape)).encode())
        digest.update(a.tobytes())
    digest.update(model_to_json(scene.model).encode())
    digest.update(repr((float(t_end), int(n_frames), int(size), scene.domain)).encode())
    return digest.hexdigest()


def batch_path(folder, first: int) -> str:
    return os.path.join(os.fspath(folder), f"batch_{first:06d}.h5")


def save_batch(folder, digest: str, first: int, part: dict, regrowths: int) -> None:
    """Write the batch of members from ``first`` (``part``: host arrays, `PART_FIELDS`), after
    removing the temporary files of this batch that a killed sweep left (one process writes a
    sweep's checkpoint)."""
    h5py = _h5py()
    path = batch_path(folder, first)
    remove_stale_temporaries(path)
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs.update(fingerprint=digest, first=int(first), regrowths=int(regrowths))
            for name, value in part.items():  # PART_FIELDS, and a scene with zones' m and zone_mass
                f.create_dataset(name, data=np.asarray(value))


def load_batch(folder, digest: str, first: int) -> tuple[dict, int] | None:
    """The part and regrowth count of the batch from ``first``, or None if no file holds
    it; a `ConfigError` for a file of another sweep or one that cannot be read."""
    path = batch_path(folder, first)
    if not os.path.exists(path):
        return None
    try:
        with _h5py().File(path, "r") as f:
            if f.attrs.get("fingerprint", "") != digest:
                raise ConfigError(
                    f"checkpoint: {path!r} belongs to another sweep (scene, Params, Model, t_end, n_frames or "
                    "batch_size differ); delete the folder or pass another one")
            part = {name: f[name][()] for name in f}
            missing = [name for name in PART_FIELDS if name not in part]
            if missing:
                raise KeyError(f"no {missing}")
            return part, int(f.attrs["regrowths"])
    except (OSError, KeyError) as err:
        raise ConfigError(f"checkpoint: {path!r} is not a readable sweep checkpoint ({err}); delete it to run "
                          "that batch afresh") from None
