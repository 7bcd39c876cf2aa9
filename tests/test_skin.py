"""The Verlet skin (``Simulation(skin=...)``, :mod:`rdpe_torch.spatial.skin`): a cell table kept
while no particle moved half the skin gives what a table built every step gives.

* trajectories with a skin equal those without (within rounding: a kept table visits a cell's
  particles in the order of its build, so sums round differently) over many steps: LJ, boids,
  2D/3D, periodic with seams crossed and open, with births and deaths, after set_state;
* a kept table read at moved positions (each under half the skin, across periodic seams) gives
  brute force's neighbors through every reader: the C kernel, compact and padded lists, edges;
* the rebuild counts: a uniform drift rebuilds exactly when it reaches half the skin (a seam
  crossing is not a move), a reset or a new state rebuilds, two particles closing in by just over
  half the skin each force a rebuild and find each other;
* the paths that may not synchronize (step_function, build_program) build every step.
"""

from __future__ import annotations

import math

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch import rules as R
from rdpe_torch.pairwise.terms import BoundTerm, PairTerm
from rdpe_torch.spatial import NeighborCapacity
from rdpe_torch.spatial.brute import brute_force_pairs
from rdpe_torch.spatial.neighbors import find_neighbors
from rdpe_torch.spatial.skin import check_skin
from rdpe_torch.spawn import Box, Spawn

F64 = torch.float64


def _fcc(cells: int, density: float = 0.8442):
    a = (4.0 / density) ** (1.0 / 3.0)
    basis = torch.tensor([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]], dtype=F64)
    grid = torch.stack(torch.meshgrid(*[torch.arange(cells, dtype=F64)] * 3, indexing="ij"), -1)
    return ((grid.reshape(-1, 1, 3) + basis) * a).reshape(-1, 3), cells * a


def _lj3d(skin):
    pos, side = _fcc(5)
    n = pos.shape[0]
    sim = rt.Simulation(n, [R.LennardJones(epsilon=1.0, sigma=1.0, cutoff=2.5), R.WrapWalls()], bounds=(0.0, side),
                        dt=0.005, integrator="verlet", dtype=F64, seed=0, skin=skin)
    gen = torch.Generator().manual_seed(0)
    vel = torch.randn(n, 3, generator=gen, dtype=F64) * 0.722 ** 0.5
    sim.set_state(sim.state.replace(pos=pos[None].clone(), vel=(vel - vel.mean(0))[None]))
    return sim


def _lj2d_open(skin):
    """A jittered square lattice (0.1 apart, sigma 0.05) in open walls."""
    axis = torch.arange(17, dtype=F64) * 0.1 - 0.8
    pos = torch.stack(torch.meshgrid(axis, axis, indexing="ij"), -1).reshape(1, -1, 2)
    gen = torch.Generator().manual_seed(1)
    pos = pos + (torch.rand(pos.shape, generator=gen, dtype=F64) - 0.5) * 0.02
    rules = [R.LennardJones(epsilon=1.0, sigma=0.05, cutoff=0.125), R.BounceWalls()]
    sim = rt.Simulation(pos.shape[1], rules, dim=2, bounds=1.0, dt=0.0005, integrator="verlet", dtype=F64, skin=skin)
    sim.set_state(sim.state.replace(pos=pos, vel=torch.randn(pos.shape, generator=gen, dtype=F64) * 0.5))
    return sim


def _boids(skin, dim, periodic, method="auto"):
    walls = R.WrapWalls() if periodic else R.BounceWalls()
    rules = [R.Separate(radius=0.05, strength=3.0), R.Cohere(radius=0.15, strength=1.0), R.Align(radius=0.1, strength=2.0),
             R.Drag(k=0.2), R.SpeedLimit(min=0.2, max=1.5), walls]
    n = 600 if dim == 2 else 1500
    return rt.Simulation(n, rules, dim=dim, bounds=0.8, dt=1 / 60, dtype=F64, seed=2, skin=skin,
                         spawn=Spawn(Box(), speed=(0.8, 1.2)), neighbor_method=method)


def _lifecycle(skin):
    rules = [R.Age(), R.Lifetime(seconds=0.4), R.Emitter(shape="box", rate=600.0, lower=(-1.0, -1.0), upper=(1.0, 1.0),
                                                         velocity=(0.6, -0.3)),
             R.Separate(radius=0.08, strength=2.0), R.WrapWalls()]
    return rt.Simulation(500, rules, dim=2, bounds=1.0, dt=1 / 60, dtype=F64, seed=3, skin=skin,
                         spawn=Spawn(Box(), speed=(0.5, 1.0)))


def _deaths(skin):
    """Boids that die where they cross x > 0.5 (deaths, no births: only the alive mask says the table changed)."""
    rules = [R.Die(condition=lambda c: c.state.pos[..., 0] > 0.5), R.Separate(radius=0.08, strength=2.0),
             R.Cohere(radius=0.15, strength=1.0), R.WrapWalls()]
    return rt.Simulation(500, rules, dim=2, bounds=1.0, dt=1 / 60, dtype=F64, seed=3, skin=skin,
                         spawn=Spawn(Box(), speed=(0.2, 0.4)))


SCENES = {
    "lj-3d-periodic": (_lj3d, 0.3, 200),
    "lj-2d-open": (_lj2d_open, 0.02, 300),
    "boids-2d-periodic": (lambda s: _boids(s, 2, True), 0.05, 150),
    "boids-3d-open": (lambda s: _boids(s, 3, False), 0.05, 100),
    # the torch backends: edge lists (their own pair list, on the skin's larger grid) and padded lists (the kept table)
    "boids-2d-periodic-edges": (lambda s: _boids(s, 2, True, "compact"), 0.05, 60),
    "boids-2d-open-padded": (lambda s: _boids(s, 2, False, "padded"), 0.05, 60),
    "lifecycle-2d-periodic": (_lifecycle, 0.05, 120),
    "deaths-2d-periodic": (_deaths, 0.1, 60),
}


def _wrapped(trajectory: torch.Tensor, lengths) -> bool:
    """Whether some particle jumped by more than half a period on some axis (a seam crossed)."""
    jumps = (trajectory[1:] - trajectory[:-1]).abs()
    return any(bool((jumps[..., a] > length / 2).any()) for a, length in enumerate(lengths))


@pytest.mark.parametrize("name", list(SCENES))
def test_trajectories_with_a_skin_match_rebuilding_every_step(name):
    make, skin, steps = SCENES[name]
    plain, kept = make(0.0), make(skin)
    assert kept.backend.name == plain.backend.name
    a = plain.trajectory(steps, fields=("pos", "vel"))
    b = kept.trajectory(steps, fields=("pos", "vel"))
    if plain.state.alive is not None:
        assert torch.equal(plain.state.alive, kept.state.alive)
        assert int(plain.state.alive.sum()) < plain.num_particles  # some died, some were born
    for field in ("pos", "vel"):
        mask = torch.isfinite(a[field])
        err = (a[field] - b[field]).abs()[mask].max()
        assert err < 1e-8, (name, field, float(err))
    tables = kept.search.tables
    assert tables.reuses > 0 and tables.builds > 1, (tables.builds, tables.reuses)
    assert plain.search.tables.builds == 0  # skin 0: no table kept, no check
    if any(kept.scene.periodic):
        assert _wrapped(b["pos"], kept.scene.lengths), "the scene should cross a periodic seam"


@pytest.mark.parametrize("dim,periodic", [(2, True), (3, True), (2, False), (3, False)])
def test_a_kept_table_at_moved_positions_finds_brute_force_neighbors(dim, periodic):
    radius, skin = 0.1, 0.08
    walls = R.WrapWalls() if periodic else R.BounceWalls()
    n = 900 if dim == 2 else 2500
    sim = rt.Simulation(n, [R.Separate(radius=radius, strength=1.0), walls], dim=dim, bounds=1.0, dtype=F64, seed=4,
                        skin=skin)
    gen = torch.Generator().manual_seed(5)
    pos0 = sim.state.pos.clone()
    # half of the particles sit within the skin of a cell face, so moves carry them across faces and seams
    cell = sim.search.grid.cell_size[0]
    near_face = torch.rand(1, n, dim, generator=gen, dtype=F64) < 0.5
    face = -1.0 + torch.round((pos0 + 1.0) / cell) * cell
    pos0 = torch.where(near_face, face + (torch.rand(1, n, dim, generator=gen, dtype=F64) - 0.5) * skin, pos0)
    pos0 = sim.search.grid.wrap(pos0)
    tables = sim.search.tables
    table = tables.table(pos0)
    direction = torch.randn(1, n, dim, generator=gen, dtype=F64)
    direction = direction / direction.norm(dim=-1, keepdim=True)
    moved = pos0 + direction * (torch.rand(1, n, 1, generator=gen, dtype=F64) * 0.999 * skin / 2)
    moved = sim.search.grid.wrap(moved)
    built = table
    table = tables.table(moved)  # under half the skin: kept, with the largest move as its margin
    assert tables.reuses == 1 and table.order is built.order and 0.99 * skin / 2 < table.margin < skin / 2
    state = sim.state.replace(pos=moved)
    box = sim.scene.lengths if periodic else None
    ref = brute_force_pairs(moved[0], radius, box=box)
    ref_count = torch.bincount(ref[0], minlength=n)
    half = brute_force_pairs(moved[0], radius / 2, box=box)

    # the C kernel: counts at two radii and a vector sum
    terms = (BoundTerm(((0,), "count"), PairTerm("count", 1.0, radius=radius)),
             BoundTerm(((0,), "half"), PairTerm("half", 1.0, radius=radius / 2)),
             BoundTerm(((0,), "near"), PairTerm("near", lambda p: p.disp * p.dist, radius=radius)))
    program = sim.program
    assert sim.backend.name == "c-fused"
    sums = sim.backend.evaluate(terms, table, state, None, program.neighbors).sums
    assert torch.equal(sums[terms[0].key][0].round().long(), ref_count)
    assert torch.equal(sums[terms[1].key][0].round().long(), torch.bincount(half[0], minlength=n))
    disp = sim.search.grid.minimum_image(moved[0][ref[1]] - moved[0][ref[0]])
    near = torch.zeros(n, dim, dtype=F64).index_add_(0, ref[0], disp * disp.norm(dim=-1, keepdim=True))
    assert torch.allclose(sums[terms[2].key][0], near, atol=1e-12)

    # lists: compact (the compiled loop) and padded, and the torch edge backend (builds its own pairs)
    expected = torch.sort(ref[0] * n + ref[1]).values
    for method in ("compact", "padded"):
        nbrs = find_neighbors(table, moved, radius, NeighborCapacity(128, 32), method=method)
        assert not bool(nbrs.overflow)
        row, slot = nbrs.mask.nonzero(as_tuple=True)
        assert torch.equal(torch.sort(row * n + nbrs.index[row, slot]).values, expected), method
    edges = rt.pairwise.backends.EdgeBackend().evaluate(terms[:1], table, state, None, program.neighbors).sums
    assert torch.equal(edges[terms[0].key][0].round().long(), ref_count)


def _drifting_lattice(skin, dt=1 / 60, speed=0.72):
    """64 particles 0.25 apart (no pair within the radius 0.1) all moving at ``speed`` along x, periodic."""
    axis = torch.arange(8, dtype=F64) * 0.25 - 0.875
    pos = torch.stack(torch.meshgrid(axis, axis, indexing="ij"), -1).reshape(1, 64, 2)
    sim = rt.Simulation(64, [R.Separate(radius=0.1, strength=1.0), R.WrapWalls()], dim=2, bounds=1.0, dt=dt,
                        dtype=F64, skin=skin)
    vel = torch.zeros_like(pos)
    vel[..., 0] = speed
    sim.set_state(sim.state.replace(pos=pos, vel=vel))
    return sim


def test_a_uniform_drift_rebuilds_when_it_reaches_half_the_skin_and_seams_are_no_move():
    sim = _drifting_lattice(skin=0.1)  # 0.012 a step: 4 steps under 0.05, the 5th over
    sim.run(50)
    assert _wrapped(torch.stack([sim.state.pos, sim.state.pos]), (2.0, 2.0)) is False
    assert (sim.search.tables.builds, sim.search.tables.reuses) == (10, 40)
    assert bool((sim.state.pos[..., 0] < -0.5).any())  # the right column wrapped around the seam
    plain = _drifting_lattice(skin=0.0)
    plain.run(50)
    assert torch.equal(plain.state.pos, sim.state.pos)


def _closing_pair(skin):
    """Two particles 0.2015 apart in cells two apart (cells 0.2 wide), each moving 0.051 toward the other
    in one step: 0.0995 apart after it, within Separate's radius 0.1."""
    sim = rt.Simulation(2, [R.Separate(radius=0.1, strength=5.0)], dim=2, bounds=1.0, dt=0.01, dtype=F64,
                        periodic=False, skin=skin)
    pos = torch.tensor([[[-0.601, 0.0], [-0.3995, 0.0]]], dtype=F64)
    vel = torch.tensor([[[5.1, 0.0], [-5.1, 0.0]]], dtype=F64)
    sim.set_state(sim.state.replace(pos=pos, vel=vel))
    return sim


def test_two_particles_closing_in_by_just_over_half_the_skin_each_force_a_rebuild_and_meet():
    kept, plain = _closing_pair(0.1), _closing_pair(0.0)
    cells = kept.search.grid.cell_coords(kept.state.pos[0])[:, 0].tolist()
    assert cells[1] - cells[0] == 2  # at the build they are not in neighboring cells
    for _ in range(2):
        kept.step()
        plain.step()
    assert kept.search.tables.builds == 2 and kept.search.tables.reuses == 0
    assert not torch.equal(plain.state.vel[0, 0], torch.tensor([5.1, 0.0], dtype=F64))  # they pushed each other
    assert torch.allclose(kept.state.vel, plain.state.vel, rtol=0, atol=1e-13)


def test_set_state_and_reset_rebuild_and_stay_exact():
    plain, kept = _boids(0.0, 2, True), _boids(0.05, 2, True)
    plain.run(20)
    kept.run(20)
    gen = torch.Generator().manual_seed(6)
    perm = torch.randperm(plain.num_particles, generator=gen)
    for sim in (plain, kept):  # every particle jumps: a new state
        sim.set_state(sim.state.replace(pos=sim.state.pos[:, perm].clone()))
    builds = kept.search.tables.builds
    kept.step()
    plain.step()
    assert kept.search.tables.builds == builds + 1
    plain.run(30)
    kept.run(30)
    assert (plain.state.pos - kept.state.pos).abs().max() < 1e-8

    # a reset to the very start (within half the skin of a table built there) still rebuilds
    sim = _boids(0.05, 2, True)
    sim.step()
    builds = sim.search.tables.builds
    sim.reset(seed=2)
    sim.step()
    assert sim.search.tables.builds == builds + 1


def test_a_new_box_a_new_device_or_a_larger_radius_start_from_a_new_table():
    sim = _boids(0.05, 2, True)
    sim.run(5)
    counts = (sim.search.tables.builds, sim.search.tables.reuses)
    for change in (lambda: sim.set_box(0.9), lambda: sim.to("cpu"), lambda: sim.set_params(1, radius=0.2)):
        old = sim.search.tables
        change()
        assert sim.search.tables is not old and sim.search.tables.kept is None
        assert (sim.search.tables.builds, sim.search.tables.reuses) == counts  # the counts carry on
        sim.step()
        assert sim.search.tables.builds == counts[0] + 1
        counts = (sim.search.tables.builds, sim.search.tables.reuses)
    assert sim.search.radius == 0.2 and min(sim.search.grid.cell_size) >= 0.25


def test_paths_that_may_not_synchronize_build_every_step():
    sim = _boids(0.05, 2, True)
    assert sim.program.tables is sim.search.tables
    assert sim.build_program().tables is None
    step = sim.step_function()
    assert step.program.tables is None
    step(sim.state)
    assert sim.search.tables.builds == 0  # the sync-free step kept nothing


def test_skin_is_checked_and_needs_room_in_the_grid():
    assert check_skin(0) == 0.0
    for bad in (-0.1, math.nan, math.inf, "0.1", True):
        with pytest.raises(ValueError, match="skin"):
            rt.Simulation(10, [R.Separate(radius=0.1)], dim=2, skin=bad)
    with pytest.raises(ValueError, match="skin"):  # radius + skin beyond half the periodic box
        rt.Simulation(10, [R.Separate(radius=0.4), R.WrapWalls()], dim=2, bounds=1.0, skin=0.7)
    with pytest.raises(ValueError, match="skin"):  # a given cell smaller than radius + skin
        rt.Simulation(10, [R.Separate(radius=0.1)], dim=2, cell_size=0.15, skin=0.1)
    sim = rt.Simulation(10, [R.Separate(radius=0.1)], dim=2, skin=0.05)
    assert sim.search.radius == 0.1 and min(sim.search.grid.cell_size) >= 0.15
    assert sim.replace(skin=0.0).search.skin == 0.0


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA (the fused Triton kernel)")
def test_cuda_eager_steps_keep_tables_and_graph_replays_build_every_step():
    def make(skin):
        return _boids(skin, 2, True).to("cuda")

    plain, kept = make(0.0), make(0.05)
    assert kept.backend.name == "fused"
    for _ in range(60):  # eager, checked steps: the table is kept
        plain.step()
        kept.step()
    assert kept.search.tables.reuses > 0
    assert (plain.state.pos - kept.state.pos).abs().max() < 1e-8
    counts = (kept.search.tables.builds, kept.search.tables.reuses)
    plain.run(32, check_every=16)  # CUDA graphs: every replay builds its table inside the graph
    kept.run(32, check_every=16)
    assert (kept.search.tables.builds, kept.search.tables.reuses) == counts
    assert (plain.state.pos - kept.state.pos).abs().max() < 1e-8
