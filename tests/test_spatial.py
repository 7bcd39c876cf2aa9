"""The spatial hash and the neighbor queries against brute force (float64 and same-dtype)."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from rdpe_torch.spatial import (
    Grid,
    NeighborCapacity,
    NeighborSearch,
    SpatialHash,
    brute_force_pairs,
    estimate_capacity,
    find_neighbors,
    morton_decode,
    morton_encode,
    radius_graph,
)
from point_clouds import KINDS, make_points


def edge_set(edge_index: torch.Tensor) -> set[tuple[int, int]]:
    return set(map(tuple, edge_index.t().tolist()))


# ----------------------------------------------------------------------------- Morton codes
@pytest.mark.parametrize("dim", [2, 3])
def test_morton_roundtrip_and_bit_layout(dim):
    gen = torch.Generator().manual_seed(0)
    bits = {2: 31, 3: 21}[dim]
    cells = torch.randint(0, 2**bits, (1000, dim), generator=gen)
    codes = morton_encode(cells)
    assert (codes >= 0).all()
    assert torch.equal(morton_decode(codes, dim), cells)
    # x is the least significant bit of each group (rdpe's layout)
    unit = torch.eye(dim, dtype=torch.int64)
    assert morton_encode(unit).tolist() == [1 << a for a in range(dim)]
    assert int(morton_encode(torch.tensor([[1] * dim]))) == 2**dim - 1


def test_morton_preserves_octant_order():
    a = morton_encode(torch.tensor([[1, 1, 1]]))
    b = morton_encode(torch.tensor([[2, 0, 0]]))
    assert a < b  # every cell of the first 2x2x2 block precedes the next block


# ----------------------------------------------------------------------------- Grid
def test_grid_rejects_cell_smaller_than_radius():
    with pytest.raises(ValueError, match="cell_size.*smaller than the search radius"):
        Grid.covering(0.2, 0.0, 1.0, dim=3, cell_size=0.1)


def test_grid_rejects_radius_over_half_period():
    with pytest.raises(ValueError, match="radius.*half the periodic length"):
        Grid.covering(0.6, 0.0, 1.0, dim=2, periodic=True)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.inf, math.nan])
def test_grid_rejects_bad_radius(bad):
    with pytest.raises(ValueError, match="radius"):
        Grid.covering(bad, 0.0, 1.0, dim=3)


def test_grid_rejects_bad_dimension_and_bounds():
    with pytest.raises(ValueError, match="origin"):
        Grid((0.0,), (1.0,), (1,), (False,))
    with pytest.raises(ValueError, match="upper"):
        Grid.covering(0.1, [0.0, 0.0], [1.0, -1.0])


@pytest.mark.parametrize("periodic", [False, True])
def test_a_grid_serves_the_radius_it_was_built_for_whatever_the_rounding(periodic):
    """``max_radius`` (a cell over 1 + CELL_MARGIN) never rounds below the radius asked for; the
    hypothesis search found 0.49999999999999994 in a box of 2, whose open cells served 0.4999999999999999."""
    radii = [0.49999999999999994, 0.5, 1 / 3, 0.1, 0.7 / 3, 0.3 - 1e-17]
    radii += [math.nextafter(r, 0.0) for r in radii] + [math.nextafter(r, 1.0) for r in radii]
    for r in radii:
        for lo, hi in ((-1.0, 1.0), (0.0, 1.0), (-0.37, 0.91)):
            if periodic and r > (hi - lo) / 2:
                continue
            grid = Grid.covering(r, lo, hi, dim=2, periodic=periodic)
            assert grid.max_radius >= r, (r, lo, hi, grid)
            grid.check_radius(r)


def test_grid_cells_are_slightly_larger_than_radius_and_cover_box():
    grid = Grid.covering(0.1, -0.8, 0.8, dim=3)
    assert all(c > 0.1 for c in grid.cell_size)
    assert all(n * c >= 1.6 for n, c in zip(grid.shape, grid.cell_size))
    periodic = Grid.covering(0.1, 0.0, 1.0, dim=2, periodic=True)
    assert periodic.shape == (9, 9)  # 1.0 / (0.1 * (1 + 1e-6)) cells, rounded down
    assert periodic.lengths == pytest.approx((1.0, 1.0))


def test_cell_coords_clamp_open_axes_and_wrap_periodic_ones():
    grid = Grid((0.0, 0.0), (1.0, 1.0), (4, 4), (False, True))
    pos = torch.tensor([[-5.0, -0.5], [10.0, 4.5], [2.5, 3.999999]])
    assert grid.cell_coords(pos).tolist() == [[0, 3], [3, 0], [2, 3]]


def test_offsets_order_and_dedup():
    grid3 = Grid.covering(0.1, 0.0, 1.0, dim=3)
    off = grid3.offsets()
    assert off.shape == (27, 3)
    assert off[0].tolist() == [-1, -1, -1] and off[1].tolist() == [0, -1, -1] and off[13].tolist() == [0, 0, 0]
    grid2 = Grid.covering(0.1, 0.0, 1.0, dim=2)
    assert grid2.offsets().shape == (9, 2)
    tiny = Grid((0.0, 0.0), (1.0, 1.0), (1, 2), (True, True))
    assert tiny.offsets().tolist() == [[0, -1], [0, 0]]
    assert not tiny.half_shell_ok


def test_spatial_hash_rejects_too_many_key_bits():
    grid = Grid((0.0,) * 3, (1.0,) * 3, (2**20,) * 3, (False,) * 3)
    with pytest.raises(ValueError, match="key bits"):
        SpatialHash(grid, num_worlds=8)


def test_cell_table_runs_are_contiguous_and_sorted():
    gen = torch.Generator().manual_seed(1)
    pos = torch.rand(2, 500, 3, generator=gen)
    grid = Grid.covering(0.1, 0.0, 1.0, dim=3)
    for table_kind in ("dense", "sparse"):
        table = SpatialHash(grid, num_worlds=2, table=table_kind).build(pos)
        assert torch.all(table.keys[1:] >= table.keys[:-1])
        flat_cells = grid.cell_coords(pos.reshape(-1, 3))
        assert torch.equal(table.cells, flat_cells[table.order])
        # stable: inside one cell, ascending particle index
        same = table.keys[1:] == table.keys[:-1]
        assert torch.all(table.order[1:][same] > table.order[:-1][same])


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("periodic", [False, True])
@pytest.mark.parametrize("num_worlds", [1, 3])
def test_dense_table_counted_on_the_cpu_equals_searchsorted(dim, periodic, num_worlds):
    """The CPU builds the dense table by counting; every cell's run must be where searchsorted
    finds it (dead particles, particles outside an open box, several worlds)."""
    gen = torch.Generator().manual_seed(dim * 10 + num_worlds + periodic)
    pos = torch.rand(num_worlds, 500, dim, generator=gen) * 1.3 - 0.15
    alive = torch.rand(num_worlds, 500, generator=gen) > 0.2
    hashing = SpatialHash(Grid.covering(0.1, 0.0, 1.0, periodic=periodic, dim=dim), num_worlds, table="dense")
    table = hashing.build(pos, alive)
    cell_keys = hashing._cell_keys(pos.device)
    assert torch.equal(table.start, torch.searchsorted(table.keys, cell_keys))
    assert torch.equal(table.end, torch.searchsorted(table.keys, cell_keys, right=True))
    assert int((table.end - table.start).sum()) == int(alive.sum())


# ----------------------------------------------------------------------------- radius_graph
cloud = st.fixed_dictionaries(
    {
        "kind": st.sampled_from(KINDS),
        "n": st.sampled_from([0, 1, 2, 3, 17, 120, 300]),
        "dim": st.sampled_from([2, 3]),
        "seed": st.integers(0, 2**16),
        "dtype": st.sampled_from([torch.float32, torch.float64]),
        "periodic": st.sampled_from(["none", "all", "mixed"]),
        "worlds": st.sampled_from([1, 3]),
    }
)


def _setup(c, radius=0.5):
    pos = make_points(c["kind"], c["n"], c["dim"], radius, c["seed"], c["dtype"])
    box = None
    if c["periodic"] != "none" and c["n"] > 0:
        extent = float((pos.max() - pos.min()).abs()) if c["n"] else 1.0
        side = max(2.5 * radius, extent * 0.8 + 1e-3)
        box = [side] * c["dim"]
        if c["periodic"] == "mixed":
            box[-1] = math.inf
        pos = pos - pos.min()  # partly outside the box on purpose when extent > side
    gen = torch.Generator().manual_seed(c["seed"])
    batch = torch.randint(0, c["worlds"], (c["n"],), generator=gen) if c["worlds"] > 1 else None
    return pos, box, batch


@given(cloud)
def test_radius_graph_equals_brute_force(c):
    radius = 0.5
    pos, box, batch = _setup(c, radius)
    ref = brute_force_pairs(pos, radius, batch, box=box, dtype=pos.dtype)
    full = radius_graph(pos, radius, batch, box=box, flow="target_to_source")
    assert torch.equal(full, ref)
    pyg = radius_graph(pos, radius, batch, box=box)
    assert torch.equal(pyg, ref.flip(0))  # rows (neighbor, center), sorted by center like torch-cluster
    half = radius_graph(pos, radius, batch, box=box, half=True)
    assert torch.equal(half, ref[:, ref[0] < ref[1]])
    unsorted = radius_graph(pos, radius, batch, box=box, half=True, sort=False)
    assert edge_set(unsorted) == edge_set(half)
    assert torch.equal(unsorted, radius_graph(pos, radius, batch, box=box, half=True, sort=False))
    csr = radius_graph(pos, radius, batch, box=box, format="csr")
    assert csr.rowptr.shape == (c["n"] + 1,) and csr.col.dtype == torch.int64
    assert torch.equal(csr.to_edge_index("target_to_source"), ref)
    half32 = radius_graph(pos, radius, batch, box=box, half=True, format="csr", index_dtype=torch.int32)
    assert half32.rowptr.dtype == half32.col.dtype == torch.int32
    assert torch.equal(half32.to_edge_index("target_to_source").long(), ref[:, ref[0] < ref[1]])
    assert torch.equal(radius_graph(pos, radius, batch, box=box, index_dtype=torch.int32).long(), pyg)


@given(cloud)
def test_radius_graph_float32_matches_float64_reference_off_the_cutoff(c):
    """float32 inputs against a float64 reference: only pairs within rounding of the cutoff may differ."""
    radius = 0.5
    pos, box, batch = _setup(c, radius)
    pos = pos.float()
    ours = edge_set(radius_graph(pos, radius, batch, box=box, flow="target_to_source"))
    ref = edge_set(brute_force_pairs(pos, radius, batch, box=box, dtype=torch.float64))
    grid = Grid((0.0,) * c["dim"], tuple(b if math.isfinite(b) else 1.0 for b in box) if box else (1.0,) * c["dim"],
                (1,) * c["dim"], tuple(math.isfinite(b) for b in box) if box else (False,) * c["dim"])
    x = pos.double()
    for i, j in ours ^ ref:
        d = grid.minimum_image(x[j] - x[i]).norm()
        assert abs(float(d) - radius) < 1e-5 * radius


def test_radius_graph_lattice_excludes_pairs_exactly_at_cutoff():
    pos = torch.stack(torch.meshgrid(torch.arange(4.0), torch.arange(4.0), indexing="ij"), -1).reshape(-1, 2) * 0.5
    edges = radius_graph(pos, 0.5)
    assert edges.shape[1] == 0
    edges = radius_graph(pos, 0.5 + 1e-6, half=True)
    assert edges.shape[1] == 2 * 4 * 3  # the lattice bonds


def test_radius_graph_coincident_points_are_all_connected():
    pos = torch.zeros(50, 3)
    assert radius_graph(pos, 0.1, half=True).shape[1] == 50 * 49 // 2


def test_radius_graph_loop_and_cap():
    gen = torch.Generator().manual_seed(3)
    pos = torch.rand(200, 3, generator=gen)
    with_loops = radius_graph(pos, 0.3, loop=True, flow="target_to_source")
    without = radius_graph(pos, 0.3, flow="target_to_source")
    assert with_loops.shape[1] == without.shape[1] + 200
    capped = radius_graph(pos, 0.3, max_num_neighbors=4, flow="target_to_source")
    assert torch.bincount(capped[0], minlength=200).max() <= 4
    assert edge_set(capped) <= edge_set(without)


def test_radius_graph_bad_input_errors_name_the_argument():
    pos = torch.rand(10, 3)
    with pytest.raises(ValueError, match="x: expected shape"):
        radius_graph(torch.rand(10, 4), 0.1)
    with pytest.raises(TypeError, match="x: expected a floating-point"):
        radius_graph(torch.ones(10, 3, dtype=torch.int64), 0.1)
    bad = pos.clone()
    bad[3, 1] = math.nan
    with pytest.raises(ValueError, match=r"x: non-finite coordinates at points \[3\]"):
        radius_graph(bad, 0.1)
    with pytest.raises(ValueError, match="r: expected a positive"):
        radius_graph(pos, -1.0)
    with pytest.raises(ValueError, match="batch: expected shape"):
        radius_graph(pos, 0.1, torch.zeros(3, dtype=torch.int64))
    with pytest.raises(ValueError, match="half"):
        radius_graph(pos, 0.1, half=True, max_num_neighbors=3)
    with pytest.raises(ValueError, match="strategy"):
        radius_graph(pos, 0.1, max_num_neighbors=3, strategy="random")
    with pytest.raises(ValueError, match="box"):
        radius_graph(pos, 0.1, box=[1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match="radius.*half the periodic"):
        radius_graph(pos, 0.6, box=[1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="format: expected 'coo'"):
        radius_graph(pos, 0.1, format="dense")
    with pytest.raises(ValueError, match="index_dtype: expected torch.int32 or torch.int64"):
        radius_graph(pos, 0.1, index_dtype=torch.int16)
    with pytest.raises(ValueError, match="flow: expected"):
        radius_graph(pos, 0.1, format="csr").to_edge_index("source_to_targt")


# ----------------------------------------------------------------------------- fixed-width lists
def rows_as_sets(nbrs) -> list[set[int]]:
    return [set(nbrs.index[m][nbrs.mask[m]].tolist()) for m in range(nbrs.index.shape[0])]


def brute_rows(pos_flat, radius, world, alive, box=None):
    ref = brute_force_pairs(pos_flat, radius, world, box=box, dtype=pos_flat.dtype)
    keep = alive[ref[0]] & alive[ref[1]]
    rows = [set() for _ in range(pos_flat.shape[0])]
    for i, j in ref[:, keep].t().tolist():
        rows[i].add(j)
    return rows


def _world_cloud(c, radius=0.5):
    n_per = max(c["n"], 1)
    pos = torch.stack([make_points(c["kind"], n_per, c["dim"], radius, c["seed"] + w, c["dtype"]) for w in range(c["worlds"])])
    lo, hi = float(pos.min()), float(pos.max())
    periodic = c["periodic"] != "none"
    if periodic:
        side = max(2.5 * radius, hi - lo + 1e-3)
        grid = Grid.covering(radius, lo, lo + side, dim=c["dim"],
                             periodic=[True] * (c["dim"] - 1) + [c["periodic"] == "all"])
    else:
        # a grid smaller than the points: the outer ones are clamped into edge cells
        grid = Grid.covering(radius, lo + 0.2 * (hi - lo), hi - 0.2 * (hi - lo) + 1e-9, dim=c["dim"])
    gen = torch.Generator().manual_seed(c["seed"])
    alive = torch.rand(c["worlds"], n_per, generator=gen) > 0.2
    return pos, grid, alive


@given(cloud)
def test_find_neighbors_compact_and_padded_equal_brute_force(c):
    radius = 0.5
    pos, grid, alive = _world_cloud(c, radius)
    B, N, D = pos.shape
    flat = pos.reshape(-1, D)
    world = torch.arange(B).repeat_interleave(N)
    box = [length if p else math.inf for length, p in zip(grid.lengths, grid.periodic)] if any(grid.periodic) else None
    expected = brute_rows(flat, radius, world, alive.reshape(-1), box)
    hashing = SpatialHash(grid, num_worlds=B, table="sparse" if c["seed"] % 2 else "dense")
    table = hashing.build(pos, alive)
    cap = estimate_capacity(table, pos, radius)
    compact = find_neighbors(table, pos, radius, cap, method="compact")
    padded = find_neighbors(table, pos, radius, cap, method="padded", padded_budget=997)
    assert not bool(compact.overflow) and not bool(padded.overflow)
    assert rows_as_sets(compact) == expected
    assert torch.equal(compact.index, padded.index) and torch.equal(compact.mask, padded.mask)
    assert torch.equal(compact.count, compact.mask.sum(1))
    own = torch.arange(B * N)[:, None].expand_as(compact.index)
    assert torch.equal(compact.index[~compact.mask], own[~compact.mask])
    assert not compact.mask[~alive.reshape(-1)].any()


def test_overflow_is_reported_and_search_reallocates_to_exact():
    gen = torch.Generator().manual_seed(5)
    pos = torch.rand(1, 400, 3, generator=gen) * 2.0
    grid = Grid.covering(0.4, 0.0, 2.0, dim=3)
    table = SpatialHash(grid).build(pos)
    exact = estimate_capacity(table, pos, 0.4, slack=1.0, multiple=1)
    for method in ("compact", "padded"):
        small = NeighborCapacity(neighbors=exact.neighbors - 1, cell=exact.cell)
        nbrs = find_neighbors(table, pos, 0.4, small, method=method)
        assert bool(nbrs.overflow) and int(nbrs.needed[0]) == exact.neighbors
    tiny_cells = NeighborCapacity(neighbors=exact.neighbors, cell=max(1, exact.cell - 2))
    nbrs = find_neighbors(table, pos, 0.4, tiny_cells, method="padded")
    assert bool(nbrs.overflow) and int(nbrs.needed[1]) == exact.cell
    expected = brute_rows(pos[0], 0.4, torch.zeros(400, dtype=torch.int64), torch.ones(400, dtype=torch.bool))
    for method in ("compact", "padded"):
        search = NeighborSearch(grid, 0.4, method=method)
        search.capacity = NeighborCapacity(2, 1)  # far too small: must grow, never truncate
        nbrs = search(pos)
        assert search.reallocations >= 1 and not bool(nbrs.overflow)
        assert rows_as_sets(nbrs) == expected


def _first_reference(flat, world, alive, grid, radius, k):
    """rdpe's cap, written out: the first k alive non-self candidates in cell order, then the radius."""
    cells = grid.cell_coords(flat)
    shape = torch.tensor(grid.shape)
    periodic = torch.tensor(grid.periodic)
    rows = []
    for i in range(flat.shape[0]):
        if not alive[i]:
            rows.append([])
            continue
        cand = []
        for off in grid.offsets():
            target = cells[i] + off
            target = torch.where(periodic, torch.remainder(target, shape), target)
            if ((target < 0) | (target >= shape)).any():
                continue
            js = ((cells == target).all(1) & alive & (world == world[i])).nonzero().squeeze(1).tolist()
            cand += [j for j in js if j != i]
        chosen = cand[:k]
        d = grid.minimum_image(flat[chosen] - flat[i])
        rows.append([j for j, dd in zip(chosen, (d * d).sum(-1).tolist()) if dd < radius * radius])
    return rows


@pytest.mark.parametrize("method", ["compact", "padded"])
@pytest.mark.parametrize("periodic", [False, True])
def test_first_cap_reproduces_rdpe_candidate_order(method, periodic):
    gen = torch.Generator().manual_seed(7)
    pos = torch.rand(2, 150, 3, generator=gen) * 1.5
    alive = torch.rand(2, 150, generator=gen) > 0.1
    grid = Grid.covering(0.3, 0.0, 1.5, dim=3, periodic=periodic)
    table = SpatialHash(grid, num_worlds=2).build(pos, alive)
    cap = estimate_capacity(table, pos, 0.3)
    nbrs = find_neighbors(table, pos, 0.3, cap, max_neighbors=6, strategy="first", method=method)
    flat = pos.reshape(-1, 3)
    world = torch.arange(2).repeat_interleave(150)
    expected = _first_reference(flat, world, alive.reshape(-1), grid, 0.3, 6)
    got = [nbrs.index[m][nbrs.mask[m]].tolist() for m in range(300)]
    assert got == expected
    assert not bool(nbrs.overflow)


@pytest.mark.parametrize("method", ["compact", "padded"])
def test_nearest_cap_keeps_the_closest(method):
    gen = torch.Generator().manual_seed(8)
    pos = torch.rand(1, 300, 2, generator=gen)
    grid = Grid.covering(0.2, 0.0, 1.0, dim=2)
    table = SpatialHash(grid).build(pos)
    cap = estimate_capacity(table, pos, 0.2)
    k = 5
    nbrs = find_neighbors(table, pos, 0.2, cap, max_neighbors=k, strategy="nearest", method=method)
    flat = pos[0].double()
    d2 = ((flat[:, None] - flat[None]) ** 2).sum(-1)
    d2.fill_diagonal_(math.inf)
    for i in range(300):
        within = d2[i][d2[i] < 0.04]
        want = torch.sort(within).values[:k]
        got = torch.sort(d2[i][nbrs.index[i][nbrs.mask[i]]]).values
        assert torch.allclose(got, want)
        # rows are ordered by distance
        row = d2[i][nbrs.index[i][nbrs.mask[i]]]
        assert torch.all(row[1:] >= row[:-1])


def test_displacement_points_from_particle_to_neighbor_with_minimum_image():
    pos = torch.tensor([[[0.05, 0.5], [0.95, 0.5]]])
    grid = Grid.covering(0.2, 0.0, 1.0, dim=2, periodic=True)
    nbrs = NeighborSearch(grid, 0.2)(pos)
    disp = nbrs.displacement(pos)
    assert nbrs.mask[0].sum() == 1
    assert torch.allclose(disp[0][nbrs.mask[0]], torch.tensor([[-0.1, 0.0]]), atol=1e-6)


def test_neighbor_order_is_deterministic():
    gen = torch.Generator().manual_seed(9)
    pos = torch.rand(3, 200, 3, generator=gen)
    grid = Grid.covering(0.2, 0.0, 1.0, dim=3)
    a = NeighborSearch(grid, 0.2, num_worlds=3)(pos)
    b = NeighborSearch(grid, 0.2, num_worlds=3)(pos.clone())
    assert torch.equal(a.index, b.index) and torch.equal(a.mask, b.mask)


def test_empty_and_single_particle():
    grid = Grid.covering(0.2, 0.0, 1.0, dim=3)
    for n in (0, 1):
        pos = torch.rand(1, n, 3)
        nbrs = NeighborSearch(grid, 0.2, method="padded")(pos)
        assert nbrs.index.shape == (n, nbrs.width) and not nbrs.mask.any()
        assert radius_graph(pos[0], 0.2).shape == (2, 0)
