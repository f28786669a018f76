"""`jaxsph.compiler.jit`: jaxsph's compiler options on the CPU backend, their fallback and their results."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsph as js
from jaxsph import compiler


def _row_sum_program(jit, **kwargs):
    return jit(lambda x: jnp.sum(x * x, axis=1), **kwargs).lower(jnp.ones((1000, 55))).compile().as_text()


@pytest.fixture(scope="module")
def ynn_by_default():
    if "ynn_fusion" not in _row_sum_program(jax.jit):
        pytest.skip("this jaxlib makes no YNNPACK fusions by default: there is nothing to switch off")


def test_cpu_backend_gets_the_options_and_jit_passes_them(ynn_by_default):
    assert jax.default_backend() == "cpu"
    assert compiler.compiler_options() == compiler.CPU_COMPILER_OPTIONS
    assert "ynn_fusion" not in _row_sum_program(js.compiler.jit)


def test_explicit_options_win_and_decorator_form_works(ynn_by_default):
    @js.compiler.jit
    def square(x):
        return x * x

    assert float(square(3.0)) == 9.0
    assert "ynn_fusion" in _row_sum_program(js.compiler.jit, compiler_options={})


def test_an_option_this_jaxlib_does_not_know_is_dropped(monkeypatch):
    monkeypatch.setattr(compiler, "CPU_COMPILER_OPTIONS", {"xla_cpu_no_such_option_in_any_jaxlib": "1"})
    assert compiler.compiler_options() is None
    assert float(js.compiler.jit(lambda x: x + 1.0)(1.0)) == 2.0
    monkeypatch.setattr(compiler, "CPU_COMPILER_OPTIONS", {})
    assert compiler.compiler_options() is None


def test_dam_break_right_hand_side_is_the_same_with_and_without_the_options():
    scene = js.scenes.dam_break(dx=1 / 10, dtype=np.float32)
    sim = js.make_simulation(scene)
    s, _ = sim.prepare(scene.state, scene.params)
    nbrs = sim.allocate(s.x)
    rhs = dataclasses.replace(sim, blocks=None).rhs

    def acc(x):
        der = rhs(x, s.v + 0.1, s.rho, s.m, s.kind, nbrs.idx, scene.params.astype(np.float32), 1e-4)
        return der.acc, der.drho

    a1, d1 = js.compiler.jit(acc)(s.x)
    a0, d0 = jax.jit(acc)(s.x)
    scale = float(jnp.max(jnp.abs(a0)))
    np.testing.assert_allclose(np.asarray(a1), np.asarray(a0), rtol=0, atol=1e-5 * scale)
    np.testing.assert_allclose(np.asarray(d1), np.asarray(d0), rtol=0, atol=1e-5 * float(jnp.max(jnp.abs(d0))))
