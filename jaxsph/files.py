"""Atomic files: every file jaxsph writes goes to a temporary name beside its target and is
renamed onto it when complete (`atomic_path`), so a crash never leaves a truncated file:
readers see the old file or the new one. `check_writable` probes a path before a run, and
`remove_stale_temporaries` clears what a killed process left. Re-exported by `jaxsph.io`.
"""

from __future__ import annotations

import contextlib
import os
import tempfile

from jaxsph.errors import ConfigError

__all__ = ["atomic_path", "check_writable", "remove_stale_temporaries"]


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
