"""Every pair backend against the exact reference (float64 edge lists on the CPU), forward and gradient.

The fused kernel runs here too, in Triton's interpreter (``tests/interpret_fused.py`` in a
subprocess with ``TRITON_INTERPRET=1``), where Triton is installed; the GPU suite runs the same
checks compiled on a GPU.
"""

from __future__ import annotations


import interpreter_runs
import pytest
import torch

import rdpe_torch as rt
from rdpe_torch.pairwise.check import compare_sums
from rule_catalog import CASES, catalog_scene


@pytest.mark.parametrize("name", CASES)
@pytest.mark.parametrize("dim,periodic,layout", [(2, True, "clustered"), (3, False, "uniform"), (2, False, "uniform")])
def test_padded_lists_match_the_edge_reference(name, dim, periodic, layout):
    sim = catalog_scene(name, dim, periodic, layout, dtype=torch.float64, neighbor_method="padded")
    assert sim.backend.name == "torch-dense"
    errors = compare_sums(sim)
    assert errors and all(e.scale > 0 for e in errors), [(e.key, e.scale) for e in errors]  # every term saw pairs
    for e in errors:
        assert e.error < 1e-12 and e.found_mismatches == 0, e


def test_float32_edges_are_within_float32_rounding_of_the_float64_reference():
    for name in CASES:
        sim = catalog_scene(name, 3, True, "clustered", dtype=torch.float32)
        for e in compare_sums(sim):
            assert e.error < 2e-5 and e.found_mismatches == 0, (name, e)


def _lattice(sim, spacing: float = 0.0318) -> torch.Tensor:
    """Jittered square lattice positions ``[B, N, 2]``: Lennard-Jones pairs near its minimum, none overlapping."""
    b, n = sim.state.pos.shape[:2]
    side = int(n ** 0.5) + 1
    k = torch.arange(n, dtype=torch.float64)
    grid = torch.stack([k % side, k // side], -1) * spacing + spacing / 2
    jitter = 0.002 * torch.randn(b, n, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    return grid + jitter


def _gradients(method: str, name: str = "boids"):
    # Lennard-Jones in the blobs at 1/60 s reaches forces of ~1e30 in a step (chaos, not a test of
    # gradients): from rest on a lattice, at a step its time scale (sigma / sqrt(epsilon) = 0.03) resolves
    dt = 2e-4 if name == "molecular" else 1.0 / 60.0
    sim = catalog_scene(name, 2, True, "clustered", dtype=torch.float64, neighbor_method=method, dt=dt)
    if name == "molecular":
        sim.state = sim.state.replace(pos=_lattice(sim), vel=torch.zeros_like(sim.state.vel))
    learn = {"boids": ["Separate.strength", "Cohere.strength", "Collide.radius"],
             "molecular": ["0.epsilon", "0.sigma", "2.strength"],
             "types": ["Magnetism.strength", "1.core_strength", "Chase.strength"]}[name]
    module = rt.SimModule(sim, learn, per_world=True)
    start = sim.state.replace(pos=sim.state.pos.clone().requires_grad_(True))
    final = module(start, steps=6)
    loss = (final.pos ** 2).mean() + (final.vel ** 2).mean()
    loss.backward()
    return loss.detach(), {k: p.grad.clone() for k, p in module.params.items()}, start.pos.grad.clone()


@pytest.mark.parametrize("name", ["boids", "molecular", "types"])
def test_gradients_of_the_dense_lists_equal_the_edge_lists(name):
    loss_e, grads_e, pos_e = _gradients("compact", name)
    loss_d, grads_d, pos_d = _gradients("padded", name)
    torch.testing.assert_close(loss_d, loss_e, rtol=1e-12, atol=0)
    for key in grads_e:
        assert 0 < grads_e[key].abs().max() < 1e6, key  # the parameter matters, and the scene is not exploding
        torch.testing.assert_close(grads_d[key], grads_e[key], rtol=1e-9, atol=1e-14)
    torch.testing.assert_close(pos_d, pos_e, rtol=1e-9, atol=1e-14)


INTERPRETED = ([f"forward {name}" for name in CASES] + [f"lists {d}D periodic={p}" for d in (2, 3) for p in (False, True)]
               + ["nearest ties", "unfused energy"]
               + [f"radius_graph {k} limit={n}" for k, n in (([], 1024), (["half"], 1024), (["box"], 1024),
                                                             (["box", "half"], 1024), (["loop"], 1024), (["sort"], 1024),
                                                             ([], 8))]
               + [f"radius_graph paths {sorted(k)}" for k in (["format"], ["format", "half", "index_dtype", "loop"],
                                                              ["index_dtype"])]
               + ["radius_graph unsorted one pass = two passes"]
               + [f"block invariance {name}" for name in CASES]
               + [f"forward cell {name}" for name in CASES]
               + [f"gradient {k}{c}" for k in ("Separate__strength", "Cohere__strength", "Collide__radius")
                  for c in ("", " cell")])


@pytest.fixture(scope="module")
def interpreted():
    """One run of tests/interpret_fused.py under TRITON_INTERPRET=1: each check's result by name."""
    if not interpreter_runs.available():
        pytest.skip("Triton is not installed (the dev extra has it)")
    results, log = interpreter_runs.results("interpret_fused.py")
    assert results is not None, log[-8000:]
    return results, log


@pytest.mark.interpreter
@pytest.mark.parametrize("check", INTERPRETED)
def test_generated_kernel_in_the_triton_interpreter(interpreted, check):
    """The fused kernel, generated from the same declarations, run by Triton's CPU interpreter:
    forward against the float64 reference on the catalog, the list kernel, ties, an unfused
    energy term, radius_graph through the kernel, gradients against the edge lists."""
    results, log = interpreted
    assert check in results, f"the interpreter run made no check {check!r}; it made {sorted(results)}"
    assert results[check], "\n".join(line for line in log.splitlines() if check.split()[0] in line)[-4000:]


def test_nearest_ties_go_to_the_smallest_index_on_every_backend():
    """On a lattice every chaser has several equidistant targets: the nearest reduction must pick
    the same one (the smallest particle index) whatever the list order of the backend."""
    from rdpe_torch import rules as R

    xs = torch.arange(6, dtype=torch.float64) * 0.1 - 0.25
    grid = torch.stack(torch.meshgrid(xs, xs, indexing="ij"), -1).reshape(-1, 2)
    types = (torch.arange(36) % 2).reshape(1, -1)  # a checkerboard along the rows

    def step(method):
        sim = rt.Simulation(36, [R.Chase(self_type=0, target_type=1, radius=0.15, strength=1.0)], dim=2, bounds=1.0,
                            spawn=lambda ctx: {"pos": grid[None], "type": types}, dtype=torch.float64,
                            neighbor_method=method, dt=0.1)
        sim.step()
        return sim.state.vel

    edges, dense = step("compact"), step("padded")
    assert torch.equal(edges, dense)
    chasers = types[0] == 0
    assert bool((edges[0, chasers].norm(dim=-1) > 0).all())  # every chaser found a target
