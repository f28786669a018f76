"""Compile time of a run: XLA backend compilations counted while a `CompileTimer` is active.

The listener is registered with `jax.monitoring` on first use (not at import) and stays
registered; it adds to the timers that are active, and does nothing while none is.
"""

from __future__ import annotations

import functools

import jax

__all__ = ["CompileTimer"]

_ACTIVE: list = []


def _on_duration(event, duration, **kwargs):
    if event == "/jax/core/compile/backend_compile_duration":
        for timer in _ACTIVE:
            timer.total += duration
            timer.count += 1


@functools.cache
def _listen():
    jax.monitoring.register_event_duration_secs_listener(_on_duration)


class CompileTimer:
    """Sums XLA backend compile time and counts compilations while active (``with`` block).

    Attributes:
      total: seconds spent compiling; count: number of compilations.
    """

    def __init__(self):
        self.total = 0.0
        self.count = 0

    def __enter__(self):
        _listen()
        _ACTIVE.append(self)
        return self

    def __exit__(self, *exc):
        _ACTIVE.remove(self)

