"""Argument checks shared by the scene factories: each factory declares its numeric
arguments, and a bad one raises `ConfigError` naming the factory, the argument and the value
before any particle is made."""

from __future__ import annotations

import functools
import inspect
import math
import numbers

import numpy as np

from jaxsph.errors import ConfigError

__all__ = ["checked"]


def _is_number(value) -> bool:
    return isinstance(value, (numbers.Real, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def checked(*, counts=None, positive=(), nonnegative=(), fractions=()):
    """Decorate a scene factory with checks of its arguments.

    Args:
      counts: argument -> smallest allowed integer (particles per side).
      positive: arguments that must be finite numbers > 0 (None passes where it is the default).
      nonnegative: arguments that must be finite numbers >= 0.
      fractions: arguments that must be finite numbers in [0, 1).
    A ``dtype`` argument must be float32 or float64.
    """
    counts = dict(counts or {})

    def wrap(factory):
        signature = inspect.signature(factory)
        name = factory.__name__

        @functools.wraps(factory)
        def checked_factory(*args, **kwargs):
            bound = signature.bind(*args, **kwargs)
            bound.apply_defaults()
            given = bound.arguments
            for arg, minimum in counts.items():
                value = given[arg]
                ok = _is_number(value) and math.isfinite(value) and int(value) == value and value >= minimum
                if not ok:
                    raise ConfigError(f"{name}: {arg} must be an integer >= {minimum}, got {value!r}")
            for group, test, words in ((positive, lambda v: v > 0, "> 0"), (nonnegative, lambda v: v >= 0, ">= 0"),
                                       (fractions, lambda v: 0 <= v < 1, "in [0, 1)")):
                for arg in group:
                    value = given[arg]
                    if value is None and signature.parameters[arg].default is None:
                        continue
                    if not (_is_number(value) and math.isfinite(value) and test(value)):
                        raise ConfigError(f"{name}: {arg} must be {words} and finite, got {value!r}")
            if "dtype" in given:
                try:
                    dtype = np.dtype(given["dtype"])
                except TypeError:
                    dtype = None
                if dtype not in (np.dtype(np.float32), np.dtype(np.float64)):
                    raise ConfigError(f"{name}: dtype must be float32 or float64, got {given['dtype']!r}")
            return factory(*bound.args, **bound.kwargs)

        return checked_factory

    return wrap
