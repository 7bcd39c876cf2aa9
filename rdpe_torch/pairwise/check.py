"""Checking a simulation's pair backend against the exact reference: the float64 edge lists on the CPU.

:func:`compare_sums` evaluates every pair term of a scene with the simulation's own backend
(the fused kernel, padded lists, ...) and with :class:`~rdpe_torch.pairwise.backends.EdgeBackend`
on float64 copies of the same state and parameters on the CPU, and reports the error of each
term relative to its scale. It is how the GPU suite and the CI interpreter run check the
generated kernel, and how a new rule's terms can be checked on any backend.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from ..spatial.cells import SpatialHash
from .backends import EdgeBackend
from .fused import substitute
from .terms import Nearest, Table, resolve_terms


@dataclass
class TermError:
    """One term's disagreement: ``error`` is ``max |got - ref| / max(max |ref|, floor)``;
    ``outliers`` counts particles whose own error exceeds ``1e-4`` of the scale (in float32 a
    pair within rounding of the radius, or of a ``where`` guard such as ``d > 1e-4``, can fall on
    either side: a few such particles are float32, not a wrong formula); for ``"nearest"`` terms
    ``found_mismatches`` counts particles whose found flag differs; ``particles`` is the count."""

    key: tuple
    error: float
    scale: float
    found_mismatches: int = 0
    outliers: int = 0
    particles: int = 0


def _float64_copies(terms, device: torch.device) -> dict[int, Tensor]:
    swap: dict[int, Tensor] = {}
    for bound in terms:
        values = [bound.term.radius, *bound.term.params.values()]
        for v in values:
            t = v.values if isinstance(v, Table) else v
            if isinstance(t, Tensor) and id(t) not in swap:
                swap[id(t)] = t.detach().to(device=device, dtype=torch.float64)
    return swap


def reference_sums(sim, state=None, terms=None) -> dict[tuple, Any]:
    """The terms (default: the step's) on float64 CPU edge lists of ``state`` (default: the current)."""
    state = sim.state if state is None else state
    program = sim.program
    terms = program.terms if terms is None else terms
    cpu = torch.device("cpu")
    resolved = resolve_terms(terms, sim.inputs)
    ref_terms = substitute(resolved, _float64_copies(resolved, cpu))
    ref_state = state.detach().to(cpu, torch.float64)
    hashing = SpatialHash(program.neighbors.grid, sim.num_worlds)
    table = hashing.build(ref_state.pos, ref_state.alive)
    return EdgeBackend().evaluate(ref_terms, table, ref_state, None, program.neighbors).sums


def compare_sums(sim, state=None, floor: float = 1e-12) -> list[TermError]:
    """Every term of the step of ``sim`` on its own backend against :func:`reference_sums`."""
    state = sim.state if state is None else state
    program = sim.program
    table = program.hashing.build(state.pos, state.alive)
    with torch.no_grad():
        got = sim.backend.evaluate(program.terms, table, state, sim.inputs, program.neighbors).sums
    ref = reference_sums(sim, state)
    out = []
    for key, expected in ref.items():
        value = got[key]
        mismatches = 0
        if isinstance(expected, Nearest):
            found_ref, found = expected.found, value.found.cpu()
            mismatches = int((found_ref != found).sum())
            both = (found_ref & found)[..., None] if expected.value.dim() == 3 else found_ref & found
            expected = torch.where(both, expected.value, 0.0)
            value = torch.where(both.to(value.value.device), value.value, 0.0)
        diff = (value.detach().cpu().to(torch.float64) - expected).abs()
        scale = float(expected.abs().max()) if expected.numel() else 0.0
        error = float(diff.max()) / max(scale, floor) if diff.numel() else 0.0
        per_particle = diff.reshape(*diff.shape[:2], -1).amax(-1) if diff.numel() else diff
        outliers = int((per_particle > 1e-4 * max(scale, floor)).sum())
        out.append(TermError(key, error, scale, mismatches, outliers, int(per_particle.numel())))
    return out
