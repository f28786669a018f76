"""The blocked cell-list build (`jaxsph.cell_list`) against brute force and jax-md's build."""

import dataclasses
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsph as js
from jaxsph._jax_md import partition
from jaxsph.cell_grid import CellGrid, run_counts, stable_order
from jaxsph.cell_list import CellNeighborFns, host_build
from jaxsph.neighbors import far_reference, make_list_builder, make_space, to_box


def test_jaxsph_loads_only_jax_mds_space_and_partition_and_shares_them():
    """``import jaxsph`` leaves jax-md's other modules (rigid_body compiles programs when
    imported) unloaded; a later ``import jax_md`` is the full package and binds the same
    space and partition modules."""
    code = (
        "import sys, jaxsph\n"
        "loaded = sorted(m for m in sys.modules if m == 'jax_md' or m.startswith('jax_md.'))\n"
        "assert loaded == ['jax_md.dataclasses', 'jax_md.partition', 'jax_md.space', 'jax_md.util'], loaded\n"
        "import jax_md\n"
        "assert jax_md.space is jaxsph.neighbors.md_space and jax_md.partition is jaxsph.cell_list.partition\n"
        "assert hasattr(jax_md, 'energy') and hasattr(jax_md, 'rigid_body')\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def _pairs(idx, n):
    idx = np.asarray(idx)
    rows, slots = np.nonzero(idx < n)
    return set(zip(rows.tolist(), idx[rows, slots].tolist()))


def _brute_force(x, box, periodic, cutoff):
    """Pairs closer than ``cutoff`` (minimum image on periodic axes), and those within 1e-6
    of it (where float32 and float64 may disagree)."""
    d = x[:, None, :] - x[None, :, :]
    box = np.asarray(box)
    d = np.where(periodic, d - box * np.round(d / box), d)
    r = np.sqrt(np.sum(d * d, axis=-1))
    np.fill_diagonal(r, np.inf)
    close = set(zip(*np.nonzero(r < cutoff)))
    tie = set(zip(*np.nonzero(np.abs(r - cutoff) < 1e-6 * cutoff)))
    return {(int(a), int(b)) for a, b in close}, {(int(a), int(b)) for a, b in tie}


def _cloud(lower, upper, dx, seed, jitter=0.3):
    x = js.scenes.lattice(lower, upper, dx)
    return x + np.random.default_rng(seed).uniform(-jitter, jitter, x.shape) * dx


CASES = {
    "periodic 2D": (js.Domain((0.0, 0.0), (1.0, 1.0), (True, True)), 1 / 24),
    "walled 2D": (js.Domain((0.0, 0.0), (1.0, 0.6), (False, False)), 1 / 30),
    "channel 2D": (js.Domain((0.0, 0.0), (1.0, 0.5), (True, False)), 1 / 30),
    "thin periodic strip": (js.Domain((0.0, 0.0), (0.2, 1.0), (True, False)), 1 / 40),
    "periodic 3D": (js.Domain((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (True, True, True)), 1 / 10),
    "box 3D": (js.Domain((0.0, 0.0, 0.0), (1.0, 0.5, 0.5), (False, True, False)), 1 / 12),
}


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_cells_build_lists_the_pairs_brute_force_finds_as_jax_md_does(case, dtype):
    domain, dx = CASES[case]
    h = 2.0 * dx
    skin = 0.4 * h
    lower, upper = np.asarray(domain.lower), np.asarray(domain.upper)
    x = _cloud(lower, upper, dx, seed=len(case))
    x = np.where(domain.periodic, lower + np.mod(x - lower, upper - lower), x)
    space = make_space(domain, h + skin, dtype)
    xb = to_box(space, jnp.asarray(x, dtype))
    n = x.shape[0]
    ours = make_list_builder(space, h, skin, 1.25, "cells").allocate(xb)
    theirs = make_list_builder(space, h, skin, 1.25, "jax_md").allocate(xb)
    assert not bool(ours.did_buffer_overflow)
    assert ours.idx.shape[1] >= theirs.idx.shape[1]  # jax-md's capacity rule, or more room (see below)
    exact, tie = _brute_force(np.asarray(xb, float), space.box, np.asarray(domain.periodic), h + skin)
    assert _pairs(ours.idx, n) - tie == exact - tie
    assert _pairs(ours.idx, n) == _pairs(theirs.idx, n)
    rows = np.asarray(ours.idx)
    assert np.all(rows != np.arange(n)[:, None])
    assert all(len(set(r[r < n].tolist())) == np.sum(r < n) for r in rows)  # no pair twice


NARROW = {
    # Periodic axes too narrow for 2·split + 1 cells at every split tried: one cell wide.
    "narrow periodic axis 0": (js.Domain((0.0, 0.0), (0.14, 1.0), (True, False)), 1 / 40),
    "narrow periodic axis 1, 3D": (js.Domain((0.0, 0.0, 0.0), (0.6, 0.5, 0.6), (False, True, True)), 1 / 12),
}


@pytest.mark.slow
@pytest.mark.parametrize("split", [1, 2, 3])
def test_every_split_of_the_cells_lists_the_pairs_brute_force_finds(split):
    """Cells of side cut-off / ``split`` and their runs along axis 0 list the pairs brute
    force finds, on the host at allocation and compiled at a rebuild (the same list), in
    periodic, walled and mixed boxes and along periodic axes one cell wide."""
    for case, (domain, dx) in {**CASES, **NARROW}.items():
        h = 2.0 * dx
        skin = 0.3 * h
        lower, upper = np.asarray(domain.lower), np.asarray(domain.upper)
        x = _cloud(lower, upper, dx, seed=split)
        x = np.where(domain.periodic, lower + np.mod(x - lower, upper - lower), x)
        space = make_space(domain, h + skin, np.float32)
        xb = to_box(space, jnp.asarray(x, np.float32))
        grid = CellGrid.make(space.box, domain.periodic, h + skin, split)
        if case in NARROW:
            assert 0 in grid.reach(), case  # an axis one cell wide
        fns = CellNeighborFns(space.displacement, grid, skin, 1.25)
        allocated = fns.allocate(xb)
        far = dataclasses.replace(allocated, reference_position=far_reference(allocated.reference_position, 10.0))
        rebuilt = jax.jit(fns.update)(xb, far)
        assert not bool(allocated.did_buffer_overflow) and not bool(rebuilt.did_buffer_overflow), case
        np.testing.assert_array_equal(rebuilt.idx, allocated.idx, err_msg=case)
        exact, tie = _brute_force(np.asarray(xb, float), space.box, np.asarray(domain.periodic), h + skin)
        assert _pairs(allocated.idx, len(x)) - tie == exact - tie, case


@pytest.mark.parametrize("n, bound", [(1, 1), (7, 3), (5000, 40000), (70000, 1 << 20), (70000, 1 << 31)])
def test_the_radix_cell_order_is_the_stable_argsort(n, bound):
    """`stable_order` is numpy's stable argsort, ties in index order, for random keys, keys
    that are mostly equal and keys already sorted: one pass of a one-key sort (up to 16 key
    bits beside up to 13 position bits), two passes (20 key bits beside 17) and three (31
    beside 17)."""
    rng = np.random.default_rng(n)
    order = jax.jit(stable_order, static_argnums=1)
    for keys in (rng.integers(0, bound, n), rng.integers(0, 3, n) * (bound // 3), np.sort(rng.integers(0, bound, n))):
        keys = keys.astype(np.int32)
        got = np.asarray(order(jnp.asarray(keys), bound))
        assert got.dtype == np.int32
        np.testing.assert_array_equal(got, np.argsort(keys, kind="stable"))


def test_a_split_grid_too_large_falls_back_to_cells_of_the_cut_off():
    """The default 2D grid splits its cells (`cell_grid.SPLIT`) unless that would make more
    than `cell_grid.FINE_CELLS` cells; then its cells are of side cut-off, as a 3D grid's."""
    from jaxsph import cell_grid

    box, periodic, split = (1.0, 1.0), (True, True), cell_grid.SPLIT[2]
    assert split > 1 and cell_grid.SPLIT[3] == 1
    fine = CellGrid.make(box, periodic, 0.1)
    assert fine.split == split and fine.count == (10 * split) ** 2
    assert CellGrid.make((1.0, 1.0, 1.0), (True,) * 3, 0.1).cells == (10, 10, 10)
    cutoff = split / np.sqrt(cell_grid.FINE_CELLS) * 0.99
    large = CellGrid.make(box, periodic, cutoff)
    assert large.split == 1 and large.count <= cell_grid.FINE_CELLS
    assert CellGrid.make(box, periodic, cutoff, split).count > cell_grid.FINE_CELLS


def test_the_default_skin_is_the_dimensions_and_a_given_one_is_kept(tgv_small):
    """`NeighborConfig` with no skin takes `neighbors.SKIN` [dim] (0.2 in 2D, 0.3 in 3D) in
    the simulation, its list's cut-off and its rebuild threshold; a skin given is kept."""
    assert js.NeighborConfig().skin is None
    assert js.neighbors.SKIN[2] == 0.2 and js.neighbors.SKIN[3] == 0.3
    assert js.NeighborConfig().for_dim(3).skin == 0.3
    assert js.NeighborConfig(skin=0.45, build="jax_md").for_dim(2) == js.NeighborConfig(skin=0.45, build="jax_md")
    h = float(tgv_small.params.h)
    for neighbors, skin in ((None, 0.2), (js.NeighborConfig(skin=0.4), 0.4)):
        sim = js.make_simulation(tgv_small, neighbors)
        assert sim.neighbors.skin == skin
        assert sim.list_builder._fns.grid.cutoff == pytest.approx(h * (1 + skin))
        assert sim.list_builder._fns.skin == pytest.approx(skin * h)


@pytest.mark.parametrize("case", ["walled 2D", "thin periodic strip", "box 3D"])
def test_allocation_on_the_host_equals_measuring_then_building(case):
    """A list built on the host at its widest while it is measured, then cut to the capacity,
    is the list of a compiled count followed by a compiled build at that capacity (the path
    of lists too large for the host), pair for pair and in the same order."""
    domain, dx = CASES[case]
    h = 2.0 * dx
    skin = 0.3 * h
    lower, upper = np.asarray(domain.lower), np.asarray(domain.upper)
    x = _cloud(lower, upper, dx, seed=7)
    x = np.where(domain.periodic, lower + np.mod(x - lower, upper - lower), x)
    space = make_space(domain, h + skin, np.float32)
    xb = to_box(space, jnp.asarray(x, np.float32))
    grid = CellGrid.make(space.box, domain.periodic, h + skin)
    one, two = (CellNeighborFns(space.displacement, grid, skin, 1.25, host_entries=entries).allocate(xb, 3)
                for entries in (1 << 30, 0))
    assert (one.idx.shape, one.cell_list_capacity) == (two.idx.shape, two.cell_list_capacity)
    np.testing.assert_array_equal(one.idx, two.idx)
    assert int(one.error.code) == int(two.error.code) == 0


def test_the_host_build_gives_one_list_in_one_block_or_many_on_one_thread_or_two():
    """The host build's blocks of rows and its threads change nothing: one block, and blocks
    of about 64 rows on one thread and on two, give the same rows, largest count and density."""
    domain, dx = CASES["walled 2D"]
    h = 2.0 * dx
    space = make_space(domain, 1.3 * h, np.float32)
    xb = np.asarray(to_box(space, jnp.asarray(_cloud(np.asarray(domain.lower), np.asarray(domain.upper), dx, seed=3),
                                           np.float32)))
    grid = CellGrid.make(space.box, domain.periodic, 1.3 * h)
    run = run_counts(grid, xb)
    stencil = len(grid.offsets())
    runs = [host_build(grid, xb, run, candidates, workers=workers)
            for candidates, workers in ((1 << 30, 1), (64 * stencil * run, 1), (64 * stencil * run, 2))]
    (rows_of, most, density), others = runs[0], runs[1:]
    assert len(xb) > 4 * 64 and most > 0
    for other_rows_of, other_most, other_density in others:
        assert (other_most, other_density) == (most, density)
        np.testing.assert_array_equal(other_rows_of(most + 2), rows_of(most + 2))
    assert np.all(rows_of(most + 2)[:, most:] == len(xb))  # the slots beyond the fullest row are empty


def test_an_allocation_at_the_same_positions_hands_out_the_last_list_again():
    """Allocating again at equal positions with the same capacities asked for returns the
    last list itself; other positions or other capacities build a new one, equal to a fresh
    build."""
    domain, dx = CASES["periodic 2D"]
    h = 2.0 * dx
    skin = 0.3 * h
    space = make_space(domain, h + skin, np.float32)
    x = _cloud(np.asarray(domain.lower), np.asarray(domain.upper), dx, seed=5)
    x = np.mod(x, 1.0).astype(np.float32)
    grid = CellGrid.make(space.box, domain.periodic, h + skin)
    fns = CellNeighborFns(space.displacement, grid, skin, 1.25)
    first = fns.allocate(to_box(space, x))
    assert fns.allocate(to_box(space, x.copy())) is first
    moved = x.copy()
    moved[0, 0] = np.float32(moved[0, 0] + 0.1 * dx)
    other = fns.allocate(to_box(space, moved))
    assert other is not first
    fresh = CellNeighborFns(space.displacement, grid, skin, 1.25).allocate(to_box(space, moved))
    np.testing.assert_array_equal(other.idx, fresh.idx)
    wider = fns.allocate(to_box(space, moved), at_least=(other.idx.shape[1] + 4, 0))
    assert wider is not other and wider.idx.shape[1] == other.idx.shape[1] + 4
    assert fns.allocate(to_box(space, moved), at_least=(other.idx.shape[1] + 4, 0)) is wider


def test_allocation_on_the_host_compiles_nothing():
    """A list that fits the host build is allocated without compiling any program."""
    from jaxsph.run.timing import CompileTimer

    domain, dx = CASES["walled 2D"]
    h = 2.1 * dx  # a cut-off no other test allocates for
    space = make_space(domain, 1.3 * h, np.float32)
    x = _cloud(np.asarray(domain.lower), np.asarray(domain.upper), dx, seed=11).astype(np.float32)
    list_builder = make_list_builder(space, h, 0.3 * h, 1.25, "cells")
    with CompileTimer() as timer:
        nbrs = js.neighbors.allocate(list_builder, space, x)
    assert timer.count == 0
    assert nbrs.idx.shape[0] == len(x) and not bool(nbrs.did_buffer_overflow)


def test_a_first_simulate_compiles_its_chunk_loop_only():
    """The first run of a new scene compiles one program before and during its loop: the
    chunk loop (allocation, the first carry, its stability limit and the conversions compile
    none; the frames' EOS call comes after the run's timer)."""
    from jaxsph.compiler import compiler_options

    compiler_options()  # the option probe, once per process
    scene = js.scenes.taylor_green(nx=13)  # a size no other test runs
    res = js.simulate(scene, t_end=0.01, n_frames=3)
    assert res.status.ok
    assert res.compile_count == 1


def test_a_first_sweep_compiles_its_group_loop_and_the_frames_pressure_only():
    """A sweep's first call places its groups' `Params` and lists without eager conversions
    (each would compile a program of its own): it compiles the group's chunk loop and the
    frames' EOS call."""
    from jaxsph.compiler import compiler_options

    compiler_options()
    scene = js.scenes.taylor_green(nx=11)  # a size no other test runs
    res = js.sweep(scene, t_end=0.01, n_frames=2, nu=np.array([0.01, 0.02]))
    assert all(s.ok for s in res.status)
    assert res.compile_count == 2


@pytest.mark.slow
def test_a_list_allocated_on_a_lattice_holds_the_disordered_flow():
    """On a lattice with h = 2 dx and a 0.4 h skin the cut-off 2.8 dx lies just inside the
    shell at √8 dx, so the count at allocation (20) is below that of the same fluid out of
    order. jax-md's rule (1.25 × the count) overflows once the particles leave the lattice;
    the cells build also gives room for the count of the fluid's local density."""
    domain = js.Domain((0.0, 0.0), (1.0, 1.0), (True, True))
    dx = 1 / 40
    h, skin = 2 * dx, 0.8 * dx
    space = make_space(domain, h + skin, np.float64)
    lattice = js.scenes.lattice([0.0, 0.0], [1.0, 1.0], dx)
    disordered = np.mod(lattice + np.random.default_rng(0).uniform(-0.3, 0.3, lattice.shape) * dx, 1.0)
    far = 0.5  # every other reference half a box away: the update rebuilds
    for build, overflows in (("jax_md", True), ("cells", False)):
        list_builder = make_list_builder(space, h, skin, 1.25, build)
        nbrs = list_builder.allocate(to_box(space, jnp.asarray(lattice)))
        assert not bool(nbrs.did_buffer_overflow)
        moved = list_builder.update(to_box(space, jnp.asarray(disordered)),
                           dataclasses.replace(nbrs, reference_position=far_reference(nbrs.reference_position, far)))
        assert bool(moved.did_buffer_overflow) == overflows, build
    exact, _ = _brute_force(np.asarray(to_box(space, jnp.asarray(disordered))), space.box, np.ones(2, bool), h + skin)
    assert _pairs(moved.idx, lattice.shape[0]) == exact


def _tank_list(build="cells"):
    domain = js.Domain((0.0, 0.0), (1.0, 1.0), (False, False))
    dx = 1 / 30
    h, skin = 2 * dx, 0.8 * dx
    x = _cloud([0.2, 0.2], [0.8, 0.8], dx, seed=3, jitter=0.1)
    space = make_space(domain, h + skin, np.float64)
    list_builder = make_list_builder(space, h, skin, 1.25, build)
    return space, list_builder, jnp.asarray(x), list_builder.allocate(to_box(space, jnp.asarray(x)))


def test_update_keeps_the_list_until_two_particles_may_have_closed_in_by_the_skin():
    """One particle moved by 0.95 skin cannot have closed in on another by the skin: the list
    is kept, and it still holds every pair inside h. Moved by 1.05 skin, or two particles
    moved 0.55 skin each in opposite directions (jax-md's rule would rebuild at 0.5), the
    list is rebuilt: the pairs of the moved positions, as a brute-force search finds them."""
    space, list_builder, x, nbrs = _tank_list()
    update = jax.jit(lambda nb, x: list_builder.update(to_box(space, x), nb))
    h, skin = 2 / 30, 0.8 / 30

    def pairs_within(positions, cutoff):
        return _brute_force(np.asarray(to_box(space, positions)), space.box, np.zeros(2, bool), cutoff)[0]

    kept_x = x.at[0, 0].add(0.95 * skin)
    kept = update(nbrs, kept_x)
    np.testing.assert_array_equal(kept.idx, nbrs.idx)
    np.testing.assert_array_equal(kept.reference_position, nbrs.reference_position)
    assert pairs_within(kept_x, h) <= _pairs(kept.idx, x.shape[0])
    for moved in (x.at[0, 0].add(1.05 * skin), x.at[0, 0].add(0.55 * skin).at[1, 0].add(-0.55 * skin)):
        big = update(nbrs, moved)
        np.testing.assert_array_equal(big.reference_position, to_box(space, moved))
        assert _pairs(big.idx, x.shape[0]) == pairs_within(moved, h + skin) and not bool(big.did_buffer_overflow)


def test_the_rebuild_rule_bounds_every_pair_s_approach():
    """`may_have_closed_in` against the largest |d_i − d_j| of random displacements: it never
    keeps a list where a pair closed in by more than the skin, and where every particle moves
    the same way (a translation) it keeps it however far they move."""
    from jaxsph.cell_list import may_have_closed_in

    rng = np.random.default_rng(5)
    for _ in range(200):
        d = rng.normal(size=(rng.integers(2, 12), rng.integers(1, 4))) * rng.uniform(0.01, 1.0)
        closest = np.max(np.linalg.norm(d[:, None, :] - d[None, :, :], axis=-1))
        skin = rng.uniform(0.1, 2.0)
        if closest > skin:
            assert bool(may_have_closed_in(jnp.asarray(d), skin))
    assert not bool(may_have_closed_in(jnp.full((50, 2), 3.0), 0.1))


@pytest.mark.parametrize("squeeze,what", [(0.7, "rows"), (0.35, "cells")])
def test_a_crowded_update_says_it_overflowed_and_a_larger_allocation_holds(squeeze, what):
    space, list_builder, x, nbrs = _tank_list()
    centre = jnp.mean(x, axis=0)
    crowded = centre + squeeze * (x - centre)
    # Move the reference away, so that the update rebuilds.
    far = dataclasses.replace(nbrs, reference_position=far_reference(nbrs.reference_position, 0.5))
    out = list_builder.update(to_box(space, crowded), far)
    code = int(out.error.code)
    bit = {"rows": partition.PartitionErrorCode.NEIGHBOR_LIST_OVERFLOW,
           "cells": partition.PartitionErrorCode.CELL_LIST_OVERFLOW}[what]
    assert bool(out.did_buffer_overflow) and code & int(bit)
    grown = list_builder.allocate(to_box(space, crowded))
    assert not bool(grown.did_buffer_overflow)
    exact, _ = _brute_force(np.asarray(to_box(space, crowded)), space.box, np.zeros(2, bool), 2 / 30 + 0.8 / 30)
    assert _pairs(grown.idx, x.shape[0]) == exact


@pytest.mark.parametrize("scene", ["taylor_green", "dam_break"])
def test_a_run_on_the_cells_build_equals_one_on_jax_mds(scene):
    if scene == "taylor_green":
        sc = js.scenes.taylor_green(nx=16, dtype=np.float64)
        t_end = 0.05
    else:
        sc = js.scenes.dam_break(dx=1 / 10, dtype=np.float64)
        t_end = 0.3
    runs = [js.simulate(sc, t_end=t_end, n_frames=3, neighbors=js.NeighborConfig(build=b)) for b in js.neighbors.BUILDS]
    assert all(r.status.ok for r in runs) and runs[0].steps == runs[1].steps
    scale = float(np.max(np.abs(runs[1].frames.v)))
    assert float(np.max(np.abs(runs[0].frames.x - runs[1].frames.x))) < 1e-11
    assert float(np.max(np.abs(runs[0].frames.v - runs[1].frames.v))) < 1e-9 * scale
    assert runs[0].neighbor_regrowths == runs[1].neighbor_regrowths


@pytest.mark.parametrize("case", ["periodic 2D", "channel 2D", "box 3D"])
def test_pair_displacement_is_the_minimum_image_of_jax_mds_displacement(case):
    """`Space.pair_displacement` (d − L·round(d/L) on periodic axes) gives jax-md's
    displacement on the periodic axes, to float32 rounding, and on the others the plain
    difference (jax-md's wraps those too, by the padded box: no pair of a list is that far
    apart, but these random pairs are)."""
    domain, dx = CASES[case]
    space = make_space(domain, 2 * dx, np.float32)
    x = jnp.asarray(to_box(space, jnp.asarray(_cloud(domain.lower, domain.upper, dx, seed=3), jnp.float32)))
    n = x.shape[0]
    idx = jnp.asarray(np.random.default_rng(4).integers(0, n, (n, 7)), jnp.int32)
    ours = np.asarray(space.pair_displacement(x, idx).array())  # [n, d, k]
    theirs = np.asarray(jax.vmap(jax.vmap(space.displacement, (None, 0)), (0, 0))(x, x[idx]))  # [n, k, d]
    half = 0.5 * np.asarray(space.box)[None, :, None]
    periodic = np.asarray(domain.periodic)[None, :, None]
    np.testing.assert_allclose(np.where(periodic, ours, 0.0), np.where(periodic, np.swapaxes(theirs, 1, 2), 0.0),
                               rtol=0, atol=2e-7)
    assert np.all(np.where(periodic, np.abs(ours) <= half * (1 + 1e-6), True))
    plain = np.asarray(x)[:, :, None] - np.swapaxes(np.asarray(x)[np.asarray(idx)], 1, 2)
    np.testing.assert_array_equal(np.where(periodic, 0.0, ours), np.where(periodic, 0.0, plain))


@pytest.mark.parametrize("count", [1, 2, 3, 8])
def test_slot_sums_are_the_sums_over_the_slots_and_their_gradients(count):
    """`neighbors.slot_sums` gives each array's sum over axis 1 (one reduction for three or
    more, `VARIADIC_SUMS`), a [rows, 1] column beside [rows, k] arrays counted at every
    slot, and the gradient of
    the sums' total that summing each array apart gives, in float64."""
    rng = np.random.default_rng(count)
    arrays = [jnp.asarray(rng.standard_normal((7, 45))) for _ in range(max(1, count - 1))]
    if count > 1:  # with the others a column stands for the same value at all 45 slots
        arrays.append(jnp.asarray(rng.standard_normal((7, 1))))
    sums = js.neighbors.slot_sums(*arrays)
    assert len(sums) == count
    reductions = [e.primitive.name for e in jax.make_jaxpr(js.neighbors.slot_sums)(*arrays).eqns
                  if e.primitive.name.startswith("reduce")]
    assert reductions == (["reduce"] if count >= js.pairs.VARIADIC_SUMS else ["reduce_sum"] * count)
    for a, s in zip(arrays, sums):
        np.testing.assert_allclose(s, np.sum(np.broadcast_to(np.asarray(a), (7, 45)), axis=1), rtol=1e-13)

    def total(scale, summed):
        return sum(jnp.sum(jnp.sin(s) * (i + 1)) for i, s in enumerate(summed([a * scale for a in arrays])))

    def apart(arrays):
        return [jnp.sum(jnp.broadcast_to(a, (7, 45)), axis=1) for a in arrays]

    one_pass = jax.grad(lambda c: total(c, lambda arrs: js.neighbors.slot_sums(*arrs)))(1.3)
    np.testing.assert_allclose(one_pass, jax.grad(lambda c: total(c, apart))(1.3), rtol=1e-12)
    step = 1e-6
    fd = (total(1.3 + step, apart) - total(1.3 - step, apart)) / (2 * step)
    np.testing.assert_allclose(one_pass, fd, rtol=1e-7)
