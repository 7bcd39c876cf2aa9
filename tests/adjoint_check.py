"""The adjoint kernel against the edge reference's autograd, input by input (used by the interpreter
run ``tests/interpret_adjoint.py`` and the CUDA tests).

:func:`adjoint_errors` takes a simulation on the fused backend, makes its positions, velocities,
float channels, tensor parameters and tables differentiable, draws random upstream gradients of the
kernel's columns and compares the gradients of the adjoint kernel with those of the edge lists.

In float32 both sides round: the adjoint sums a particle's pairs tile by tile, the edge reference
sums per-edge gradients with autograd's scatters, and a per-world parameter's gradient is a sum over
every pair of its world. :func:`rounding_errors` therefore measures both float32 gradients against
the float64 edge reference at the same values (the truth), and :meth:`RoundingErrors.ok` asks the
adjoint to be within :data:`FACTOR` times the reference's own error (or :data:`FLOOR`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from rdpe_torch.pairwise.backends import PairInputs, edge_geometry, evaluate_edges
from rdpe_torch.pairwise.fused import FusedProgram, fused_columns
from rdpe_torch.pairwise.terms import Table, resolve_terms


def fused_program(sim, only_sums: bool = False) -> FusedProgram:
    """The kernel of the step's terms (every term must fuse; ``only_sums``: without ``"nearest"`` terms)."""
    backend = sim.backend
    fused, rest = backend.split(sim.program.terms)
    assert not rest, f"terms that do not fuse: {[b.key for b in rest]}"
    if only_sums:
        fused = [b for b in fused if b.term.reduce == "sum"]
    options = {k: getattr(backend, k, None) for k in ("block", "tile", "shape")}
    return FusedProgram.build(fused, sim.state.pos.shape[-1], sim.state.pos.dtype, backend.channel_kinds,
                              **{k: v for k, v in options.items() if v is not None})


def input_gradients(sim, program: FusedProgram, state, grad: torch.Tensor, adjoint: bool) -> dict[str, torch.Tensor]:
    """Per differentiable input (``pos``, ``vel``, ``channel name``, ``param k``, ``table k``),
    ``d sum(columns * grad) / d input`` with the adjoint kernel or the edge reference."""
    plan = sim.program.neighbors
    table = sim.program.hashing.build(state.pos.detach(), state.alive)
    channels = {name: state.channels[name] for name in program.plan.channels}
    leaves = program.grad_inputs(state.pos, state.vel, channels, sim.inputs)
    names = ["pos", "vel", *program.plan.channels]
    names += [f"param {k}" for k in range(len(leaves) - len(names) - len(program.plan.tables))]
    names += [f"table {k}" for k in range(len(program.plan.tables))]

    def reference(terms, pos_, vel_, channels_):
        layout, disp, dist2 = edge_geometry(table, pos_, plan, state.alive)
        inputs = PairInputs(vel_, state.type, {**state.channels, **channels_})
        found = evaluate_edges(terms, layout, disp, dist2, inputs, plan.radius)
        return program.join(found, pos_.shape[0] * pos_.shape[1], pos_.dtype, pos_.device)

    program.use_adjoint = adjoint
    columns = fused_columns(program, reference, table, state.pos, state.vel, state.type, channels, sim.inputs)
    wanted = [(n, t) for n, t in zip(names, leaves) if t.requires_grad]
    grads = torch.autograd.grad((columns * grad).sum(), [t for _, t in wanted], allow_unused=True)
    return {n: (g if g is not None else torch.zeros_like(t)) for (n, t), g in zip(wanted, grads)}


def near_cutoffs(sim, program: FusedProgram, state, within: float) -> torch.Tensor:
    """``[B, N]`` bool: the particles with a live partner whose distance is within ``within`` (relative)
    of the radius of one of the program's terms (float64 distances, minimum image; all pairs).
    Whether such a pair counts is decided by the last bits of its distance, differently by the
    kernel and the edge search in float32."""
    pos = state.pos.detach().double()
    b, n, _ = pos.shape
    grid = sim.program.neighbors.grid
    alive = torch.ones(b, n, dtype=torch.bool, device=pos.device) if state.alive is None else state.alive
    types = state.type.reshape(b, n).long() if state.type is not None else torch.zeros_like(alive, dtype=torch.long)
    near = torch.zeros(b, n, dtype=torch.bool, device=pos.device)
    radii = [bound.term.radius for bound in resolve_terms(program.terms, sim.inputs)]
    for w in range(b):
        for first in range(0, n, 256):
            rows = slice(first, min(first + 256, n))
            dist = grid.minimum_image(pos[w][None, :] - pos[w, rows, None]).square().sum(-1).sqrt()  # [rows, N]
            pair = alive[w, rows, None] & alive[w][None, :]
            own = torch.arange(dist.shape[0], device=pos.device)
            pair[own, own + first] = False
            for radius in radii:
                if isinstance(radius, Table):
                    values = radius.values.detach().double()
                    r = (values[w] if radius.per_world else values)[types[w, rows, None], types[w][None, :]]
                elif isinstance(radius, torch.Tensor) and radius.numel() > 1:
                    r = radius.detach().double().reshape(b, -1)[w, 0]
                else:
                    r = float(radius)
                near[w, rows] |= (pair & ((dist - r).abs() <= within * r)).any(1)
    return near


def differentiable_state(sim, dead: float = 0.1, seed: int = 0):
    """The simulation's state with a fraction ``dead`` of particles inactive and every float input
    requiring gradients (the tensors of the terms made leaves that require gradients in place)."""
    gen = torch.Generator().manual_seed(seed)
    state = sim.state.detach()
    shape = state.pos.shape[:2]
    alive = (torch.rand(shape, generator=gen) >= dead).to(state.pos.device)
    if state.alive is not None:
        alive = alive & state.alive
    channels = {k: (v.clone().requires_grad_(True) if v.is_floating_point() else v) for k, v in state.channels.items()}
    state = state.replace(pos=state.pos.clone().requires_grad_(True), vel=state.vel.clone().requires_grad_(True),
                          alive=alive, channels=channels)
    return state


def parameters(sim, program: FusedProgram, state) -> list[torch.Tensor]:
    """The program's tensor parameters and table values (``grad_inputs`` after the channels)."""
    channels = {n: state.channels[n] for n in program.plan.channels}
    return program.grad_inputs(state.pos, state.vel, channels, sim.inputs)[2 + len(channels):]


def prepared(sim, seed: int, dead: float, only_sums: bool, clear: float = 0.0):
    """``(program, state, grad)``: the kernel, the differentiable state (parameters made leaves that
    require gradients, in place; with ``clear``, the particles :func:`near_cutoffs` finds within
    ``clear`` of a radius inactive too) and the upstream gradients ``[M, C]`` (drawn in float64, in
    the state's dtype)."""
    program = fused_program(sim, only_sums)
    state = differentiable_state(sim, dead, seed)
    if clear:
        state = state.replace(alive=state.alive & ~near_cutoffs(sim, program, state, clear))
    for t in parameters(sim, program, state):
        if t.is_floating_point() and t.is_leaf:
            t.requires_grad_(True)
    gen = torch.Generator().manual_seed(seed + 1)
    num = state.pos.shape[0] * state.pos.shape[1]
    grad = torch.randn(num, max(program.plan.num_columns, 1), generator=gen, dtype=torch.float64)
    return program, state, grad.to(device=state.pos.device, dtype=state.pos.dtype)


def _error(a: torch.Tensor, b: torch.Tensor, scale: float) -> float:
    return float((a.double() - b.double()).abs().max()) / max(scale, 1e-300) if b.numel() else 0.0


def _scale(t: torch.Tensor) -> float:
    return float(t.abs().max()) if t.numel() else 0.0


def _adjoint_and_reference(sim, seed: int, dead: float, only_sums: bool, expect: str, clear: float = 0.0):
    program, state, grad = prepared(sim, seed, dead, only_sums, clear)
    got = input_gradients(sim, program, state, grad, adjoint=True)
    assert program.last_backward.startswith(expect), program.last_backward
    ref = input_gradients(sim, program, state, grad, adjoint=False)
    return program, state, grad, got, ref


def adjoint_errors(sim, seed: int = 0, dead: float = 0.1, only_sums: bool = False,
                   expect: str = "adjoint") -> dict[str, tuple[float, float]]:
    """Per input, ``(max |adjoint - reference| / max |reference|, max |reference|)``; the backward
    must have run as ``expect`` says (``"adjoint"``, or ``"reference"`` for a fallback)."""
    *_, got, ref = _adjoint_and_reference(sim, seed, dead, only_sums, expect)
    return {key: (_error(got[key], r, _scale(r)), _scale(r)) for key, r in ref.items()}


FLOOR = 1e-4
"""Float32: a relative error the adjoint may always have (the tolerance before :func:`rounding_errors`)."""
FACTOR = 2.0
"""Float32: how many times the edge reference's own error (against float64) the adjoint's may be."""
CLEAR = 1e-5
"""Float32: pairs this close (relative) to a radius are left out (:func:`near_cutoffs`); the rounding of
a float32 distance is about 1e-7 of it, of a difference of positions in a box of 1 about 1e-7 / distance."""


@dataclass(frozen=True)
class RoundingErrors:
    """One input's gradient errors, each ``max |x - y| / scale`` with ``scale = max |truth|``
    (the truth: the float64 edge reference at the same values)."""

    adjoint: float
    """The adjoint kernel's (the simulation's dtype) against the truth."""
    reference: float
    """The edge reference's (the simulation's dtype) against the truth: its rounding alone."""
    between: float
    """The adjoint against the edge reference (what :func:`adjoint_errors` bounds, over this scale)."""
    scale: float
    left_out: int = 0
    """Particles made inactive for a pair near a cutoff (the same for every input)."""

    def ok(self, floor: float = FLOOR, factor: float = FACTOR) -> bool:
        """Whether the adjoint's error is at most ``max(floor, factor * reference)``."""
        return self.adjoint <= max(floor, factor * self.reference)


def rounding_errors(sim, truth, seed: int = 0, dead: float = 0.1, only_sums: bool = False,
                    expect: str = "adjoint", clear: float = CLEAR) -> dict[str, RoundingErrors]:
    """Per input, the adjoint's and the edge reference's gradients in ``sim``'s dtype against the
    float64 truth, the particles of pairs within ``clear`` of a radius left out (where float32
    decides a pair's inclusion by its last bits: a sum over a neighbor set, e.g. cohesion's offsets,
    jumps there; the float64 suite keeps them). ``truth``: a float64 simulation of the same rules,
    particle counts and device (the same scene built in float64); its state and tensor parameters
    are overwritten with ``sim``'s values (cast), so both sides differentiate the same function at
    the same point (up to the rules' float constants, each in its own precision)."""
    if truth.state.pos.dtype != torch.float64:
        raise ValueError(f"truth: expected a float64 simulation, got {truth.state.pos.dtype}")
    program, state, grad, got, ref = _adjoint_and_reference(sim, seed, dead, only_sums, expect, clear)
    truth.set_state(sim.state.detach().to(device=truth.state.pos.device, dtype=torch.float64))
    ours = parameters(sim, program, state)
    theirs = parameters(truth, fused_program(truth, only_sums), truth.state)
    if [tuple(t.shape) for t in ours] != [tuple(t.shape) for t in theirs]:
        raise ValueError(f"truth: its parameters {[tuple(t.shape) for t in theirs]} differ from sim's "
                         f"{[tuple(t.shape) for t in ours]} (expected the same rules in float64)")
    with torch.no_grad():
        for mine, other in zip(ours, theirs):
            if other.is_floating_point():
                other.copy_(mine)
    program64, state64, _ = prepared(truth, seed, dead, only_sums, clear)
    assert torch.equal(state64.alive.to(state.alive.device), state.alive), "the two sides left out other particles"
    true = input_gradients(truth, program64, state64, grad.double(), adjoint=False)
    left_out = int((differentiable_state(sim, dead, seed).alive & ~state.alive).sum())
    out = {}
    for key, t in true.items():
        scale = _scale(t)
        out[key] = RoundingErrors(_error(got[key], t, scale), _error(ref[key], t, scale), _error(got[key], ref[key], scale),
                                  scale, left_out)
    return out
