"""The term registries: a viscosity form added from outside the library runs through
`simulate` (the contract of `jaxsph.terms`), the Model's options are the registries' keys,
and a registry refuses a silent overwrite."""

import jax
import numpy as np
import pytest

import jaxsph as js
from jaxsph import model as model_module
from jaxsph import term_names


def _morris_again(ctx):
    """Morris et al.'s viscosity, written against the term contract in a few lines."""
    b = ctx.block
    return js.forces.morris_pairs(b.pairs, b.f_ab, ctx.m, ctx.rho, ctx.v_viscous, ctx.params)


def _damping(ctx):
    """A toy form: −ν/h² Σ_b (m_b/ρ_b) W_ab v_ab (relaxes velocity differences)."""
    b = ctx.block
    weight = js.neighbors.gather(ctx.m / ctx.rho, b.pairs.idx) * b.w
    v_ab = js.neighbors.pair_difference(ctx.v_viscous, b.pairs)
    return v_ab * (-(ctx.params.nu / ctx.params.h**2) * weight)


def test_a_viscosity_registered_outside_the_library_runs_through_simulate(monkeypatch, tgv_small):
    monkeypatch.setitem(js.terms.VISCOSITY, "morris_again",
                        js.terms.Viscosity(_morris_again, physical=True, row_block=True))
    sc = tgv_small.replace(model=tgv_small.model.replace(viscosity="morris"))
    reference = js.simulate(sc, t_end=0.02, n_frames=3)
    again = js.simulate(sc.replace(model=sc.model.replace(viscosity="morris_again")), t_end=0.02, n_frames=3)
    assert again.status.ok and again.steps == reference.steps and again.dt == reference.dt
    np.testing.assert_array_equal(again.frames.v, reference.frames.v)
    np.testing.assert_array_equal(again.frames.x, reference.frames.x)


def test_a_toy_viscosity_term_changes_the_run_and_keeps_the_momentum(monkeypatch, tgv_small):
    """A new form (W-weighted velocity relaxation, needs W) is one function and one entry;
    it is antisymmetric in a and b, so it conserves momentum, and it damps the flow."""
    monkeypatch.setitem(js.terms.VISCOSITY, "damping", js.terms.Viscosity(_damping, needs_w=True))
    sc = tgv_small.replace(model=tgv_small.model.replace(viscosity="damping"))
    res = js.simulate(sc, t_end=0.02, n_frames=3)
    plain = js.simulate(sc.replace(model=sc.model.replace(viscosity="none")), t_end=0.02, n_frames=3)
    assert res.status.ok
    m = np.asarray(sc.state.m)[:, None]
    momentum = np.sum(m * res.frames.v[-1], axis=0)
    assert np.all(np.abs(momentum) <= 1e-10 * np.sum(m * np.abs(res.frames.v[-1]), axis=0))
    energy = [0.5 * np.sum(m * r.frames.v[-1] ** 2) for r in (res, plain)]
    assert energy[0] < energy[1]


def test_model_options_are_the_registry_keys(monkeypatch):
    with pytest.raises(js.ConfigError, match=r"Model.viscosity: unknown option 'mine'; valid options are \["):
        js.Model(viscosity="mine")
    monkeypatch.setitem(js.terms.VISCOSITY, "mine", js.terms.Viscosity(_morris_again))
    assert js.Model(viscosity="mine").viscosity == "mine"
    for family, option in ((js.terms.DENSITY, "density"), (js.terms.VISCOSITY, "viscosity"),
                           (js.terms.SURFACE_TENSION, "surface_tension"), (js.terms.WALLS, "walls")):
        for name in family:
            assert getattr(js.Model(**{option: name}), option) == name


def test_the_viscous_time_step_limit_belongs_to_the_physical_forms(tgv_small):
    sc = tgv_small.replace(params=tgv_small.params.replace(nu=10.0))
    physical = js.make_simulation(sc.replace(model=sc.model.replace(viscosity="morris")))
    artificial = js.make_simulation(sc.replace(model=sc.model.replace(viscosity="monaghan")))
    limits = []
    for sim in (physical, artificial):
        state, params = sim.prepare(sc.state, sc.params)
        limits.append(float(sim.init(state, params).dt_stable))
    h = float(sc.params.h)
    assert limits[0] == pytest.approx(float(sc.params.cfl_viscous) * h * h / 10.0, rel=1e-12)
    assert limits[1] > 10 * limits[0]


def test_a_registry_refuses_a_silent_overwrite(monkeypatch):
    monkeypatch.setitem(js.terms.VISCOSITY, "mine", js.terms.Viscosity(_morris_again))
    with pytest.raises(js.ConfigError, match="'mine' is registered already"):
        js.terms.VISCOSITY.register("mine", js.terms.Viscosity(_damping))
    js.terms.VISCOSITY.register("mine", js.terms.Viscosity(_damping), replace=True)
    assert js.terms.VISCOSITY["mine"].pairs is _damping
    with pytest.raises(js.ConfigError, match="non-empty string"):
        js.terms.VISCOSITY.register("", js.terms.Viscosity(_damping))
    with pytest.raises(js.ConfigError, match="the entry for 'other' must be a terms.Viscosity, got DensityMethod"):
        js.terms.VISCOSITY.register("other", js.terms.DensityMethod(rate=_continuity_by_rows))
    assert "other" not in js.terms.VISCOSITY


def test_every_registered_term_keeps_the_term_contract():
    """Each entry of each family satisfies `terms.Term`: its flags are booleans and its own
    time-step limit is None or a positive scalar at the dam break's Params."""
    scene = js.scenes.dam_break(dx=1.0 / 8)
    rho = jax.numpy.full(4, float(scene.params.rho0), jax.numpy.float32)
    families = (js.terms.DENSITY, js.terms.VISCOSITY, js.terms.SURFACE_TENSION, js.terms.WALLS, js.terms.SHIFTING)
    for family in families:
        for name, entry in family.items():
            if entry is None:
                continue
            assert isinstance(entry, js.terms.Term), (family.family, name)
            assert isinstance(entry, family.entry_type), (family.family, name)
            assert all(isinstance(getattr(entry, f), bool) for f in ("needs_w", "row_block", "row_local")), name
            limit = entry.dt_limit(scene.params.replace(nu=1e-6, sigma=0.07), rho)
            assert limit is None or float(limit) > 0.0, (family.family, name, limit)


def _continuity_by_rows(ctx):
    """The continuity rate as a whole-row sum only (no ``rate_pairs``)."""
    b = ctx.block
    return js.density.continuity_rate(b.pairs, b.grad_w, ctx.m, ctx.v)


def test_the_density_rate_summed_once_with_the_diffusion_equals_the_two_sums(monkeypatch):
    """With δ-SPH diffusion the built-in continuity method's pair terms and the diffusion's
    are summed once over the slots; a method that gives only the row sums takes the two
    sums apart. The density rates of a dam break agree to rounding (float64)."""
    monkeypatch.setitem(js.terms.DENSITY, "continuity_rows",
                        js.terms.DensityMethod(rate=_continuity_by_rows, row_block=True, row_local=True))
    scene = js.scenes.dam_break(dx=1 / 10, dtype=np.float64)
    assert scene.model.density == "continuity" and scene.model.density_diffusion
    x = np.asarray(scene.state.x)
    v = 0.3 * np.stack([np.sin(3.0 * x[:, 1]), np.cos(2.0 * x[:, 0])], axis=1)
    rho = np.asarray(scene.state.rho) * (1.0 + 0.002 * np.sin(5.0 * x[:, 0] + x[:, 1]))
    rates = []
    for density in ("continuity", "continuity_rows"):
        sim = js.make_simulation(scene.replace(model=scene.model.replace(density=density)))
        state, params = sim.prepare(scene.state.replace(v=v, rho=rho), scene.params)
        rates.append(np.asarray(sim.derivatives(state, params).drho))
    fluid = np.asarray(scene.state.kind) == js.FLUID
    scale = np.max(np.abs(rates[1][fluid]))
    assert scale > 0 and np.all(rates[1][~fluid] == 0) and np.all(rates[0][~fluid] == 0)
    np.testing.assert_allclose(rates[0], rates[1], rtol=0, atol=1e-12 * scale)


def test_each_term_is_traced_under_a_named_scope_of_its_family_and_option():
    """A profile reads by term: the compiled right-hand side's metadata names each term the
    model has, and none it leaves out."""
    scene = js.scenes.dam_break(dx=1 / 8)
    sim = js.make_simulation(scene)
    state, params = sim.prepare(scene.state, scene.params)
    nbrs = sim.allocate(state.x)
    text = jax.jit(sim.rhs).lower(state.x, state.v, state.rho, state.m, state.kind, nbrs.idx,
                                  params).as_text(debug_info=True)
    for scope in ("density_continuity", "walls_no_slip", "pressure", "artificial_viscosity_monaghan"):
        assert scope in text, scope
    for absent in ("viscosity_none", "surface_tension_", "shifting_"):
        assert absent not in text, absent


def test_the_names_index_follows_the_registries_and_the_model_reads_only_it(monkeypatch):
    """A `Model` validates against `jaxsph.term_names`; registering (or deleting) an entry
    adds (or removes) its name, with the physical-viscosity trait the Model's rule reads."""
    for registry in (js.terms.DENSITY, js.terms.VISCOSITY, js.terms.SURFACE_TENSION, js.terms.WALLS,
                     js.terms.SHIFTING):
        assert term_names.names(registry.family) == tuple(registry)
    monkeypatch.setitem(js.terms.VISCOSITY, "mine_nu", js.terms.Viscosity(_morris_again, physical=True))
    monkeypatch.setitem(js.terms.VISCOSITY, "mine_art", js.terms.Viscosity(_morris_again))
    assert js.Model(viscosity="mine_nu", artificial_viscosity="mine_art").artificial_viscosity == "mine_art"
    with pytest.raises(js.ConfigError, match=r"Model.artificial_viscosity: unknown option 'mine_nu'"):
        js.Model(viscosity="morris", artificial_viscosity="mine_nu")
    with pytest.raises(js.ConfigError, match=r"is added to a physical viscosity, but viscosity='mine_art'"):
        js.Model(viscosity="mine_art", artificial_viscosity="monaghan")
    del js.terms.VISCOSITY["mine_art"]
    assert "mine_art" not in term_names.names("VISCOSITY")
    with pytest.raises(js.ConfigError, match=r"Model.viscosity: unknown option 'mine_art'"):
        js.Model(viscosity="mine_art")
    with pytest.raises(TypeError, match="cannot be cleared"):
        js.terms.VISCOSITY.clear()
    # The model module validates names without importing a physics module.
    import ast
    import pathlib
    tree = ast.parse(pathlib.Path(model_module.__file__).read_text())
    imported = {alias.name for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.module == "jaxsph"
                for alias in node.names}
    imported |= {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    assert "terms" not in imported and "jaxsph.terms" not in imported and "term_names" in imported


def test_a_model_with_a_user_term_reads_back_where_the_term_is_registered(monkeypatch):
    monkeypatch.setitem(js.terms.VISCOSITY, "mine", js.terms.Viscosity(_morris_again, physical=True))
    model = js.Model(viscosity="mine", walls="no_slip", particle_shifting="delta_plus", density="continuity")
    text = js.io.model_to_json(model)
    assert js.io.model_from_json(text) == model
    monkeypatch.delitem(js.terms.VISCOSITY, "mine")
    with pytest.raises(js.ConfigError, match=r"model_from_json: the model names terms not registered in this "
                                             r"process: Model.viscosity = 'mine' \(terms.VISCOSITY\); register"):
        js.io.model_from_json(text)
