"""Checkpoints of `simulate`: the loop carry and the frames so far, in one HDF5 file.

The carry is written leaf by leaf under its own pytree paths (``carry/state/x``,
``carry/nbrs/idx``, ...), so every field of the carry is saved, whatever fields it gains;
the neighbour list's static sizes go to attributes. A run split over devices keeps no list
between frames; its checkpoint records the capacities of its layout instead (the slab width
sets the cell grid, and so the order of the sums), so the resumed run is the uninterrupted
one. A checkpoint records a fingerprint of the run (initial state, Params, Model, times,
domain) and is only resumed by the same run.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json

import jax
import numpy as np

from jaxsph.errors import ConfigError
from jaxsph.io import _h5py, atomic_path, model_to_json
from jaxsph.run.driver import FrameStore, stack_kept

__all__ = ["Checkpoint", "fingerprint", "load", "save", "split_layout"]

_NEIGHBOR_SIZES = ("max_occupancy", "cell_list_capacity")


def fingerprint(scene, t_end, n_frames) -> str:
    """A digest of what a checkpoint must match: initial state, Params, Model, times, domain."""
    digest = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves((scene.state, scene.params)):
        a = np.ascontiguousarray(np.asarray(leaf))
        digest.update(str((a.dtype, a.shape)).encode())
        digest.update(a.tobytes())
    digest.update(model_to_json(scene.model).encode())
    digest.update(repr((float(t_end), int(n_frames), scene.domain)).encode())
    return digest.hexdigest()


def _leaf_names(carry):
    paths, _ = jax.tree_util.tree_flatten_with_path(carry)
    return ["carry" + "".join(f"/{getattr(k, 'name', k)}" for k in path) for path, _ in paths]


def save(path, digest: str, carry, store: FrameStore, layout: dict | None = None) -> None:
    """Write ``carry`` and the frames of ``store`` (one run's), atomically; ``layout``: the
    capacities of a run split over devices (`slabs.SplitRun.capacities`), whose carry has
    no neighbour list."""
    h5py = _h5py()
    carry_h, states = jax.device_get((carry, [s[0] for s in store.states]))
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["fingerprint"] = digest
            for name, leaf in zip(_leaf_names(carry_h), jax.tree_util.tree_leaves(carry_h)):
                f.create_dataset(name, data=np.asarray(leaf))
            if carry_h.nbrs is not None:
                for size in _NEIGHBOR_SIZES:
                    value = getattr(carry_h.nbrs, size)
                    f.attrs[f"nbrs_{size}"] = -1 if value is None else int(value)
            if layout is not None:
                f.attrs["split_layout"] = json.dumps(layout)
            f.create_dataset("frames/t", data=np.asarray(store.t, float))
            for name in ("x", "v", "rho", "kind", "m"):
                f.create_dataset(f"frames/{name}", data=np.stack([np.asarray(getattr(s, name)) for s in states]))
            f.create_dataset("frames/retired", data=np.asarray([int(np.asarray(r[0])) for r in
                                                                jax.device_get(store.retired)], np.int64))
            crossed = [np.asarray(c[0], float) for c in jax.device_get(store.crossed)]
            f.create_dataset("frames/crossed", data=np.stack(crossed) if crossed else np.zeros((0, 0)))
            kept = stack_kept([k[0] for k in store.kept])
            if kept is not None:
                f.create_dataset("frames/kept", data=kept)


def load(path, digest: str, template, keep=None) -> tuple[object, FrameStore]:
    """The carry (shaped like ``template``, a fresh first carry of the same run) and the
    frames of a checkpoint; ``keep`` is the frame store's `Simulation.kept`."""
    try:
        return _load(path, digest, template, keep)
    except (OSError, KeyError) as err:
        raise ConfigError(f"checkpoint: {path!r} is not a readable checkpoint ({err}); delete it to start "
                          "the run afresh") from None


def _load(path, digest, template, keep):
    h5py = _h5py()
    with h5py.File(path, "r") as f:
        if f.attrs.get("fingerprint", "") != digest:
            raise ConfigError(
                f"checkpoint: {path!r} belongs to another run (scene, Params, Model, t_end or n_frames differ); "
                "delete it or pass another path"
            )
        names = _leaf_names(template)
        missing = [n for n in names if n not in f]
        if missing:
            raise ConfigError(f"checkpoint: {path!r} lacks {missing}; it was written by another version")
        leaves = [jax.device_put(np.asarray(f[n][()])) for n in names]
        sizes = {s: int(f.attrs[f"nbrs_{s}"]) for s in _NEIGHBOR_SIZES} if template.nbrs is not None else {}
        t = list(f["frames/t"][()])
        frames = {name: f[f"frames/{name}"][()] for name in ("x", "v", "rho", "kind", "m")}
        retired = f["frames/retired"][()]
        crossed = f["frames/crossed"][()]
        kept = f["frames/kept"][()] if "frames/kept" in f else None
    carry = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(template), leaves)
    if carry.nbrs is not None:
        nbrs = dataclasses.replace(carry.nbrs, **{s: (None if v < 0 else v) for s, v in sizes.items()})
        carry = dataclasses.replace(carry, nbrs=nbrs)
    start = template.state
    states = [[start.replace(**jax.device_put({name: frames[name][k] for name in ("x", "v", "rho", "kind", "m")}))]
              for k in range(len(t))]
    kept = [[None if kept is None else kept[k]] for k in range(len(t))]
    return carry, FrameStore(t=[float(a) for a in t], states=states, ok=[np.ones(1, bool)] * len(t), kept=kept,
                             keep=keep, retired=[[jax.device_put(np.int32(r))] for r in retired],
                             crossed=[[jax.device_put(np.asarray(c, template.crossed.dtype))] for c in crossed])


def split_layout(path) -> dict | None:
    """The capacities a split run's checkpoint recorded (`save`'s ``layout``), or None for
    a checkpoint of a run on one device."""
    try:
        with _h5py().File(path, "r") as f:
            text = f.attrs.get("split_layout")
    except OSError as err:
        raise ConfigError(f"checkpoint: {path!r} is not a readable checkpoint ({err}); delete it to start "
                          "the run afresh") from None
    return None if text is None else json.loads(text)


class Checkpoint:
    """Observer that rewrites the checkpoint after every frame; ``layout()`` gives a split
    run's capacities at that frame (None on one device)."""

    def __init__(self, path, digest: str, store: FrameStore, layout=None):
        self.path, self.digest, self.store, self.layout = path, digest, store, layout

    def frame(self, t, carries, ok):
        save(self.path, self.digest, carries[0], self.store, None if self.layout is None else self.layout())

    def close(self):
        pass
