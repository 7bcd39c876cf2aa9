"""The compiled CPU neighbor loop (rdpe_torch.spatial.cpu_loop) against the torch path and brute force.

Every query is run twice, compiled and inside ``cpu_loop.disabled()`` (the pure-torch path), and
the results compared bit for bit where both promise one order (compact pairs, capped lists,
sorted ``radius_graph``), as pair sets otherwise; brute force checks the pair sets.
"""

from __future__ import annotations

import pytest
import torch

from rdpe_torch.spatial import Grid, NeighborCapacity, SpatialHash, brute_force_pairs, cpu_loop, find_neighbors, radius_graph
from rdpe_torch.spatial import cells as cells_module
from rdpe_torch.spatial import pairs as pairs_module
from rdpe_torch.spatial.neighbors import compact_pairs
from rdpe_torch.spatial.pairs import pair_list
from rdpe_torch.spatial.recent import Recent
from point_clouds import make_points

KINDS = ("uniform", "clustered", "coincident", "lattice", "cell_boundary")

needs_loop = pytest.mark.skipif(cpu_loop._compiler() is None, reason="no C compiler on this machine")


@pytest.fixture(autouse=True)
def _fresh_caches():
    pairs_module._recent.clear()
    cells_module._recent_tables.clear()
    yield
    pairs_module._recent.clear()
    cells_module._recent_tables.clear()


def both(fn):
    """``fn()`` through the compiled loop and through the torch path (caches cleared between)."""
    compiled = fn()
    pairs_module._recent.clear()
    cells_module._recent_tables.clear()
    with cpu_loop.disabled():
        reference = fn()
    return compiled, reference


def scene(kind: str, dim: int, periodic: bool, dtype=torch.float32, n: int = 400, seed: int = 0):
    radius = 0.1
    if kind == "coincident":
        n = min(n, 120)  # every pair is a neighbor: keep the torch reference quick
    pos = make_points(kind, n, dim, radius, seed, dtype)
    if periodic:
        side = float(pos.max()) + radius
        grid = Grid.covering(radius, 0.0, side, periodic=True, dim=dim)
        pos = grid.wrap(pos)
    else:
        grid = Grid.around(pos, radius)
    return pos, grid, radius


@needs_loop
def test_the_compiled_loop_builds_here():
    """Where a C compiler exists the loop must build and load: else every test below would
    compare the torch path with itself."""
    assert cpu_loop.available(), cpu_loop.status()
    assert cpu_loop.status().startswith("on")


@needs_loop
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("periodic", [False, True])
def test_compact_pairs_equal_the_torch_path_bitwise(kind, dim, periodic):
    pos, grid, radius = scene(kind, dim, periodic)
    alive = torch.rand(pos.shape[0], generator=torch.Generator().manual_seed(1)) > 0.2
    for table_kind in ("dense", "sparse"):
        table = SpatialHash(grid, 1, table_kind).build(pos, alive)
        for half in (False, True):
            got, ref = both(lambda: compact_pairs(table, pos, radius, half=half, with_rank=not half))
            assert torch.equal(got.center, ref.center) and torch.equal(got.other, ref.other)
            assert torch.equal(got.dist2, ref.dist2)  # the same arithmetic, bit for bit
            assert got.num_alive == ref.num_alive and got.occupancy == ref.occupancy
            if not half:
                assert torch.equal(got.rank, ref.rank)


@needs_loop
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_batched_worlds_float64_and_dead_particles(dtype):
    gen = torch.Generator().manual_seed(2)
    pos = torch.rand(3, 300, 3, generator=gen, dtype=dtype) * 0.8
    alive = torch.rand(3, 300, generator=gen) > 0.3
    grid = Grid.covering(0.1, 0.0, 0.8, periodic=[True, False, True], dim=3)
    pos = grid.wrap(pos)
    table = SpatialHash(grid, 3).build(pos, alive)
    flat = pos.reshape(-1, 3)
    got, ref = both(lambda: compact_pairs(table, flat, 0.1, with_rank=True))
    for a, b in ((got.center, ref.center), (got.other, ref.other), (got.dist2, ref.dist2), (got.rank, ref.rank)):
        assert torch.equal(a, b)
    world = table.world
    assert bool((world[got.center] == world[got.other]).all())  # never across worlds


@needs_loop
@pytest.mark.parametrize("kind", ["uniform", "clustered", "coincident"])
@pytest.mark.parametrize("strategy", ["first", "nearest"])
def test_capped_lists_and_overflow_exactly_as_the_torch_path(kind, strategy):
    pos, grid, radius = scene(kind, 3, False)
    table = SpatialHash(grid).build(pos)
    for cap, capacity in ((None, NeighborCapacity(4, 8)), (5, NeighborCapacity(64, 8)), (0, NeighborCapacity(8, 8))):
        got, ref = both(lambda: find_neighbors(table, pos, radius, capacity, max_neighbors=cap, strategy=strategy,
                                               method="compact"))
        for name in ("index", "mask", "count", "overflow", "needed"):
            assert torch.equal(getattr(got, name), getattr(ref, name)), (cap, name)
    # too narrow a list overflows and says what would have held it, on both paths
    narrow, _ = both(lambda: find_neighbors(table, pos, radius, NeighborCapacity(1, 8), method="compact"))
    if int(narrow.needed[0]) > 1:
        assert bool(narrow.overflow)


# a spread of cases in the default suite; every combination with -m slow
GRAPH_CASES = [("uniform", 3, False), ("clustered", 3, True), ("coincident", 2, False), ("cell_boundary", 2, True),
               ("lattice", 3, False)]
ALL_GRAPH_CASES = [(k, d, p) for k in KINDS for d in (2, 3) for p in (False, True) if (k, d, p) not in GRAPH_CASES]


@needs_loop
@pytest.mark.parametrize("kind, dim, periodic", GRAPH_CASES + [pytest.param(*c, marks=pytest.mark.slow) for c in ALL_GRAPH_CASES])
def test_radius_graph_equals_the_torch_path_and_brute_force(kind, dim, periodic):
    pos, grid, radius = scene(kind, dim, periodic, n=300)
    box = list(grid.lengths) if periodic else None
    batch = torch.randint(0, 2, (pos.shape[0],), generator=torch.Generator().manual_seed(3))
    reference = brute_force_pairs(pos, radius, batch, box=box, dtype=pos.dtype)  # (center, neighbor) sorted
    for kwargs in ({}, {"flow": "target_to_source"}, {"half": True}, {"loop": True}, {"sort": False},
                   {"half": True, "sort": False}, {"loop": True, "sort": False}, {"max_num_neighbors": 3},
                   {"max_num_neighbors": 3, "strategy": "first"}):
        got, ref = both(lambda: radius_graph(pos, radius, batch, box=box, **kwargs))
        if kwargs.get("sort", True):
            assert torch.equal(got, ref), kwargs  # the sorted lists, identical
        else:
            assert got.shape == ref.shape and set(map(tuple, got.t().tolist())) == set(map(tuple, ref.t().tolist()))
    full = radius_graph(pos, radius, batch, box=box, flow="target_to_source")
    assert torch.equal(full, reference)


@needs_loop
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("periodic", [False, True])
@pytest.mark.parametrize("by_first", [False, True])
def test_pair_list_equals_the_torch_path_bitwise(dim, periodic, by_first):
    """The edge backend's lists: the same pairs in the same order with the same distances, so
    that the sums over them (index_add in edge order) are bitwise the same on both paths."""
    pos, grid, radius = scene("clustered", dim, periodic, dtype=torch.float64, n=500)
    world = torch.randint(0, 3, (pos.shape[0],), generator=torch.Generator().manual_seed(4))
    got, ref = both(lambda: pair_list(pos, radius, grid, world, 3, half=grid.half_shell_ok, by_first=by_first))
    assert torch.equal(got.first, ref.first) and torch.equal(got.second, ref.second) and torch.equal(got.dist2, ref.dist2)
    n = pos.shape[0]

    def keyed(p):
        lo, hi = torch.minimum(p.first, p.second), torch.maximum(p.first, p.second)
        order = torch.argsort(lo * n + hi)
        return (lo * n + hi)[order], p.dist2[order]

    (gk, gd), (rk, rd) = keyed(got), keyed(ref)
    assert torch.equal(gk, rk) and torch.equal(gd, rd)
    if by_first:
        assert bool((got.first[1:] >= got.first[:-1]).all())  # grouped by first, as promised


@needs_loop
def test_disabled_forces_the_torch_path_and_enabled_the_compiled_one(monkeypatch):
    pos, grid, radius = scene("uniform", 3, False)
    calls = []
    real = cpu_loop.table_pairs
    monkeypatch.setattr(cpu_loop, "table_pairs", lambda *a, **k: calls.append(1) or real(*a, **k))
    radius_graph(pos, radius)
    assert calls, "the compiled loop was not used"
    calls.clear()
    with cpu_loop.disabled():
        assert not cpu_loop.available() and "disabled" in cpu_loop.status()
        radius_graph(pos, radius, half=True)
        compact_pairs(SpatialHash(grid).build(pos), pos, radius)
    assert not calls, "disabled() let the compiled loop run"
    monkeypatch.setenv("RDPE_TORCH_CPU_LOOP", "0")
    assert not cpu_loop.available() and "RDPE_TORCH_CPU_LOOP" in cpu_loop.status()


def test_a_failed_build_falls_back_to_torch(monkeypatch, tmp_path):
    """No compiler (or a broken one): the loop reports why and every query still answers."""
    monkeypatch.setattr(cpu_loop, "_library", None)
    monkeypatch.setattr(cpu_loop, "_failure", None)
    monkeypatch.setenv("RDPE_TORCH_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    monkeypatch.setattr(cpu_loop.shutil, "which", lambda name: str(tmp_path / "false-cc") if name == str(tmp_path / "no-such-compiler") else None)
    (tmp_path / "false-cc").write_text("#!/bin/sh\necho broken >&2\nexit 1\n")
    (tmp_path / "false-cc").chmod(0o755)
    assert not cpu_loop.available()
    assert "failed" in cpu_loop.status()
    pos, grid, radius = scene("clustered", 3, False, n=200)
    assert torch.equal(radius_graph(pos, radius, flow="target_to_source"), brute_force_pairs(pos, radius, dtype=pos.dtype))


@needs_loop
def test_the_build_is_cached_on_disk(monkeypatch, tmp_path):
    monkeypatch.setattr(cpu_loop, "_library", None)
    monkeypatch.setattr(cpu_loop, "_failure", None)
    monkeypatch.setattr(cpu_loop, "build_seconds", None)
    monkeypatch.setenv("RDPE_TORCH_CACHE", str(tmp_path))
    assert cpu_loop.available(), cpu_loop.status()
    assert cpu_loop.build_seconds is not None and list(tmp_path.glob("cpu_loop_*.so"))
    monkeypatch.setattr(cpu_loop, "_library", None)
    monkeypatch.setattr(cpu_loop, "build_seconds", None)
    assert cpu_loop.available() and cpu_loop.build_seconds is None  # loaded, not rebuilt
    assert "cached" in cpu_loop.status()


def test_recent_results_are_reused_only_for_bitwise_equal_inputs():
    recent = Recent(size=2)
    pos = torch.rand(50, 3, generator=torch.Generator().manual_seed(5))
    world = torch.zeros(50, dtype=torch.int64)
    recent.put("q", (pos, world, None), "first")
    assert recent.get("q", (pos.clone(), world.clone(), None)) == "first"
    assert recent.get("other options", (pos, world, None)) is None
    nudged = pos.clone()
    nudged[7, 1] = torch.nextafter(nudged[7, 1], torch.tensor(2.0))  # one ulp
    assert recent.get("q", (nudged, world, None)) is None
    moved = world.clone()
    moved[3] = 1
    assert recent.get("q", (pos, moved, None)) is None
    assert recent.get("q", (pos, world, torch.ones(50, dtype=torch.bool))) is None
    pos.add_(1.0)  # the entry holds a copy: changing the caller's tensor in place is a miss
    assert recent.get("q", (pos, world, None)) is None


def test_a_repeated_query_reuses_the_lists_and_a_changed_one_does_not():
    pos, grid, radius = scene("uniform", 3, False)
    first = pair_list(pos, radius, grid)
    assert pair_list(pos.clone(), radius, grid) is first
    moved = pos.clone()
    moved[0] += 0.05
    fresh = pair_list(moved, radius, grid)
    pairs_module._recent.clear()
    assert fresh is not first and torch.equal(fresh.first, pair_list(moved, radius, grid).first)
    table = SpatialHash(grid).build(pos)
    assert SpatialHash(grid).build(pos.clone()) is table  # another instance, the same state: one sort
    assert SpatialHash(grid).build(moved) is not table


@needs_loop
@pytest.mark.parametrize("dim", [2, 3])
def test_pairs_exactly_at_the_cutoff_are_excluded(dim):
    """Spacing 0.25 and radius 0.5 are exact in binary: pairs two steps apart have d^2 == r^2
    exactly and are not neighbors (the test is strict), on both paths."""
    per_axis = 6
    axes = [torch.arange(per_axis, dtype=torch.float32) * 0.25] * dim
    pos = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, dim)
    grid = Grid.around(pos, 0.5)
    table = SpatialHash(grid).build(pos)
    got, ref = both(lambda: compact_pairs(table, pos, 0.5))
    assert torch.equal(got.other, ref.other) and torch.equal(got.center, ref.center)
    assert bool((got.dist2 < 0.25).all())
    edges = radius_graph(pos, 0.5, flow="target_to_source")
    assert torch.equal(edges, brute_force_pairs(pos, 0.5, dtype=torch.float32))


@needs_loop
@pytest.mark.parametrize("dim", [2, 3])
def test_pairs_just_inside_the_radius_across_cell_faces_edges_and_corners(dim):
    """Isolated pairs at 0.999 r in random directions from random places in their cells: the
    skipping of out-of-reach cells must never drop one (it may only skip cells beyond r)."""
    gen = torch.Generator().manual_seed(6)
    radius, per_axis = 0.1, 12 if dim == 3 else 40
    axes = [torch.arange(per_axis, dtype=torch.float64) * 0.5] * dim  # 5 r apart: no pair between sites
    sites = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, dim)
    sites = sites + torch.rand(sites.shape, generator=gen, dtype=torch.float64) * 0.1
    direction = torch.randn(sites.shape, generator=gen, dtype=torch.float64)
    partner = sites + 0.999 * radius * direction / direction.norm(dim=1, keepdim=True)
    pos = torch.cat([sites, partner])
    m = sites.shape[0]
    expected = torch.stack([torch.arange(m), torch.arange(m) + m])
    assert torch.equal(radius_graph(pos, radius, half=True), expected)


@needs_loop
@pytest.mark.parametrize("dim", [2, 3])
def test_periodic_positions_outside_the_box_are_served_as_their_images(dim):
    """``box`` positions need not be wrapped: shifted by whole periods, the same graph."""
    gen = torch.Generator().manual_seed(7)
    side, radius = 1.0, 0.1
    pos = torch.rand(400, dim, generator=gen, dtype=torch.float64) * side
    shifted = pos + torch.randint(-3, 4, pos.shape, generator=gen).to(torch.float64) * side
    reference = brute_force_pairs(pos, radius, box=[side] * dim)
    got, ref = both(lambda: radius_graph(shifted, radius, box=side, flow="target_to_source"))
    assert torch.equal(got, ref)
    assert set(map(tuple, got.t().tolist())) == set(map(tuple, reference.t().tolist()))


@needs_loop
@pytest.mark.parametrize("box", [[0.14, 0.18, 0.5], [0.18, 0.5, 0.18], [0.5, 0.14], [0.18, 0.4]])
def test_small_periodic_boxes_of_one_and_two_cells(box):
    """Periodic axes of one or two cells: the one other cell lies on both sides of a particle
    (the half shell does not apply, the cell boxes are unbounded there)."""
    dim, radius = len(box), 0.07
    gen = torch.Generator().manual_seed(8)
    pos = torch.rand(300, dim, generator=gen, dtype=torch.float64) * torch.tensor(box, dtype=torch.float64)
    reference = brute_force_pairs(pos, radius, box=box)
    for half in (False, True):
        got, ref = both(lambda: radius_graph(pos, radius, box=box, half=half, flow="target_to_source"))
        assert torch.equal(got, ref)
    assert torch.equal(radius_graph(pos, radius, box=box, flow="target_to_source"), reference)
