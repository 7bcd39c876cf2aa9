"""The adjoint kernel against the edge reference's autograd, input by input (used by the interpreter
run ``tests/interpret_fused.py`` and the CUDA tests).

:func:`adjoint_errors` takes a simulation on the fused backend, makes its positions, velocities,
float channels, tensor parameters and tables differentiable, draws random upstream gradients of the
kernel's columns and compares the gradients of the adjoint kernel with those of the edge lists.
"""

from __future__ import annotations

import torch

from rdpe_torch.pairwise.backends import PairInputs, edge_geometry, evaluate_edges
from rdpe_torch.pairwise.fused import FusedProgram, fused_columns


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


def adjoint_errors(sim, seed: int = 0, dead: float = 0.1, only_sums: bool = False,
                   expect: str = "adjoint") -> dict[str, tuple[float, float]]:
    """Per input, ``(max |adjoint - reference| / max |reference|, max |reference|)``; the backward
    must have run as ``expect`` says (``"adjoint"``, or ``"reference"`` for a fallback)."""
    program = fused_program(sim, only_sums)
    state = differentiable_state(sim, dead, seed)
    for t in program.grad_inputs(state.pos, state.vel, {n: state.channels[n] for n in program.plan.channels},
                                 sim.inputs)[2:]:
        if t.is_floating_point() and t.is_leaf:
            t.requires_grad_(True)
    gen = torch.Generator().manual_seed(seed + 1)
    num = state.pos.shape[0] * state.pos.shape[1]
    grad = torch.randn(num, max(program.plan.num_columns, 1), generator=gen, dtype=state.pos.dtype).to(state.pos.device)
    got = input_gradients(sim, program, state, grad, adjoint=True)
    assert program.last_backward.startswith(expect), program.last_backward
    ref = input_gradients(sim, program, state, grad, adjoint=False)
    out = {}
    for key, r in ref.items():
        scale = float(r.abs().max()) if r.numel() else 0.0
        out[key] = (float((got[key] - r).abs().max()) / max(scale, 1e-300) if r.numel() else 0.0, scale)
    return out
