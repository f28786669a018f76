"""XLA compiler options for jaxsph's compiled programs, and `jit` that applies them.

On the CPU backend, jaxlib 0.10 hands reductions and elementwise fusions to the YNNPACK
library by default. SPH sums over neighbour rows of 20–400 slots, where those library
fusions run slower than XLA's own loops (docs/architecture.md, Compilation; measured in docs/benchmarks.md, "Compilation, measured").
`jit` compiles with them off on the CPU backend and leaves other backends alone.
`simulate`, `sweep` and the experiments compile through it; wrap a `rollout` in ``jaxsph.compiler.jit`` (rather than ``jax.jit``) to
get the same code.

`CPU_COMPILER_OPTIONS` is the option set; clear it (before the first run) to compile with
XLA's defaults. A jaxlib that no longer knows an option is detected once and compiled
without the set, so an upgrade can make jaxsph slower but not break it.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

__all__ = ["CPU_COMPILER_OPTIONS", "compiler_options", "jit"]

CPU_COMPILER_OPTIONS: dict[str, str] = {"xla_cpu_experimental_ynn_fusion_type": ""}


@functools.lru_cache(maxsize=8)
def _accepted(items: tuple) -> bool:
    """Whether this jaxlib compiles a trivial program with the options ``items``."""
    try:
        jax.jit(lambda x: x + 1, compiler_options=dict(items)).lower(jax.ShapeDtypeStruct((2,), jnp.float32)).compile()
    except Exception:  # an option this jaxlib does not know (the message names it)
        return False
    return True


def compiler_options() -> dict[str, str] | None:
    """The options `jit` passes for the default backend (None off the CPU or when rejected)."""
    if not CPU_COMPILER_OPTIONS or jax.default_backend() != "cpu":
        return None
    items = tuple(sorted(CPU_COMPILER_OPTIONS.items()))
    return dict(items) if _accepted(items) else None


def jit(fun=None, **kwargs):
    """`jax.jit` with `compiler_options` added (explicit ``compiler_options`` win).

    Usable as ``jit(f, static_argnums=...)`` or as a decorator ``@jit``.
    """
    if fun is None:
        return functools.partial(jit, **kwargs)
    options = compiler_options()
    if options and "compiler_options" not in kwargs:
        kwargs["compiler_options"] = options
    return jax.jit(fun, **kwargs)
