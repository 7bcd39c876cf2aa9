"""The fused kernel's two shapes: how the cell shape cuts the cell table into programs, and which
shape a scene gets. (Both shapes' columns and adjoints against the reference: the interpreter
checks in ``test_backends.py`` and ``test_adjoint.py``, and ``test_cuda.py`` on the card.)"""

from __future__ import annotations

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch.pairwise.fused import CELL_DENSITY, FusedProgram, cell_chunks
from rdpe_torch.spatial import Grid, SpatialHash

pytestmark = pytest.mark.fast


@pytest.mark.parametrize("block", [1, 3, 16, 64])
@pytest.mark.parametrize("dead", [0.0, 0.3])
def test_the_chunks_cover_each_live_particle_once_within_its_cell(block, dead):
    gen = torch.Generator().manual_seed(block)
    pos = torch.rand(3, 200, 2, generator=gen) ** 2  # crowded corner cells and empty ones
    alive = torch.rand(3, 200, generator=gen) >= dead
    grid = Grid.covering(0.15, 0.0, 1.0, dim=2)
    table = SpatialHash(grid, 3, table="dense").build(pos, alive)
    num = table.num_particles
    chunks = cell_chunks(table.start, table.end, num, block)
    slots = table.start.shape[0]
    assert chunks.dtype == torch.int32 and chunks.shape == (-(-num // block) + min(num, slots), 2)
    first, stop = chunks[:, 0].long(), chunks[:, 1].long()
    assert bool((stop >= first).all()) and bool((stop - first <= block).all())
    covered = torch.zeros(num, dtype=torch.long)
    for a, b in zip(first.tolist(), stop.tolist()):
        covered[a:b] += 1
        if b > a:  # one cell (and world) per chunk
            key = table.keys[a:b]
            assert bool((key == key[0]).all())
    live = int(alive.sum())
    assert torch.equal(covered[:live], torch.ones(live, dtype=torch.long))  # the live ones come first, once each
    assert int(covered[live:].sum()) == 0  # dead particles are no program's queries


def test_an_empty_table_gives_empty_programs():
    grid = Grid.covering(0.2, 0.0, 1.0, dim=3)
    table = SpatialHash(grid, 1, table="dense").build(torch.rand(1, 5, 3), torch.zeros(1, 5, dtype=torch.bool))
    chunks = cell_chunks(table.start, table.end, 5, 4)
    assert bool((chunks[:, 0] == chunks[:, 1]).all())


def test_the_shape_follows_the_particles_per_cell_or_the_choice():
    program = FusedProgram((), None, None, 2)
    assert program.shape_for(int(CELL_DENSITY * 10), 10) == "cell"
    assert program.shape_for(int(CELL_DENSITY * 10) - 1, 10) == "query"
    program.shape = "query"
    assert program.shape_for(10**6, 1) == "query"
    program.shape = "cells"
    with pytest.raises(ValueError, match="shape: expected one of"):
        program.shape_for(10, 1)
    assert program.tile_for("cell") != program.tile_for("query")


def test_the_backend_hands_its_shape_to_the_kernel():
    pytest.importorskip("triton", reason="Triton is not installed (the dev extra has it)")
    from rdpe_torch.pairwise.backends import FusedBackend  # noqa: PLC0415

    terms = rt.make("particle_life", 200, seed=0).program.terms
    for shape in ("cell", None):
        program, rest = FusedBackend(2, torch.float32, shape=shape)._program(terms)
        assert program.shape == shape and not rest
