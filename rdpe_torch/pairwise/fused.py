"""The fused backend: the generated kernel (:mod:`.codegen`), compiled once per kernel structure,
launched on the step's cell table, and differentiable through the torch backend.

The kernel writes every term of the scene into one ``[M, C]`` buffer (named columns, see
:class:`~rdpe_torch.pairwise.codegen.Plan`). :class:`FusedSums` wraps the launch in an
``autograd.Function`` whose backward recomputes the same columns with the torch edge backend
and differentiates them: gradients are the torch backend's, on any device.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Mapping, Sequence

import torch
from torch import Tensor

from ..expr.triton import compile_source, interpreting
from ..params import resolve
from .codegen import Plan, Source, kernel_source
from .terms import BoundTerm, Nearest, PairTerm, Table, resolve_terms

# Kernel shape: queries per program x candidates per tile. 64 x 4 was fastest or within 12 % of
# the fastest of six shapes on boids 50k and 1M, particle life 100k and LJ 100k (H200, run 2).
DEFAULT_BLOCK = 64
DEFAULT_TILE = 4


def triton_available() -> bool:
    try:
        import triton  # noqa: F401, PLC0415
    except ImportError:
        return False
    return True


def compile_kernel(source: Source) -> Any:
    """The jitted kernel of ``source``."""
    return compile_source(source.text, f"pair_sums_{source.key}", f"pair_sums_{source.key}")


@dataclasses.dataclass
class FusedProgram:
    """The kernel for one set of terms, with how to feed it and read it back."""

    terms: tuple[BoundTerm, ...]
    source: Source
    kernel: Any
    dim: int
    block: int = DEFAULT_BLOCK
    tile: int = DEFAULT_TILE

    @property
    def plan(self) -> Plan:
        return self.source.plan

    @classmethod
    def build(cls, terms: Sequence[BoundTerm], dim: int, dtype: torch.dtype,
              channel_kinds: Mapping[str, str] | None = None, **kw: Any) -> "FusedProgram":
        source = kernel_source(terms, dim, "float64" if dtype == torch.float64 else "float32", channel_kinds)
        return cls(tuple(terms), source, compile_kernel(source), dim, **kw)

    def grad_inputs(self, pos: Tensor, vel: Tensor, channels: dict[str, Tensor], inputs: dict | None) -> list[Tensor]:
        """The float tensors the columns depend on, in a fixed order (the autograd inputs):
        positions, velocities, the channels read, tensor parameters, table values."""
        plan = self.plan
        params = [resolve(p, inputs) for p in plan.params]
        return [pos, vel, *[channels[name] for name in plan.channels], *[p for p in params if isinstance(p, Tensor)],
                *[t.values for t in plan.tables]]

    def launch(self, table, pos: Tensor, vel: Tensor, types: Tensor | None, channels: dict[str, Tensor],
               inputs: dict | None) -> Tensor:
        """The ``[M, C]`` columns at ``pos`` (no autograd; no host synchronization)."""
        from ..spatial.triton_neighbors import kernel_inputs, sorted_columns  # noqa: PLC0415

        plan = self.plan
        b, n, dim = pos.shape
        num = b * n
        dtype = pos.dtype
        device = pos.device
        k = kernel_inputs(table, pos)
        args: list[Any] = k.cols[:dim]
        if plan.reads_vel:
            args += sorted_columns(vel, table.order, dim)[:dim]
        if plan.reads_type:
            args.append(types.reshape(-1).index_select(0, table.order).to(torch.int32))
        for name in plan.channels:
            args.append(channels[name].reshape(-1).index_select(0, table.order).to(dtype).contiguous())
        args += [t.values.detach().to(dtype).contiguous().reshape(-1) for t in plan.tables]
        params = _param_table([resolve(p, inputs) for p in plan.params], b, dtype, device)
        out = torch.zeros(num, max(plan.num_columns, 1), dtype=dtype, device=device)
        if num:
            self.kernel[(-(-num // self.block),)](
                *args, *k.cells, table.world.to(torch.int32), k.active, table.order,
                table.start.to(torch.int32), table.end.to(torch.int32), k.offsets,
                params, _box(k.lengths, dtype, device), out, num, b, *k.shape, table.grid.num_cells,
                PX=k.periodic[0], PY=k.periodic[1], PZ=k.periodic[2], DIM=dim,
                BLOCK=self.block, TILE=self.tile, NUM_OFFSETS=k.offsets.shape[0],
            )
        return out

    def split(self, columns: Tensor, shape: tuple[int, int]) -> dict[tuple, Any]:
        """Per term key, its result from the ``[M, C]`` columns (``[B, N]``, ``[B, N, D]`` or :class:`Nearest`)."""
        b, n = shape
        out: dict[tuple, Any] = {}
        for key, (start, width, reduce) in self.plan.columns.items():
            block = columns[:, start:start + width].reshape(b, n, width)
            value = block if width > 1 else block[..., 0]
            if reduce == "nearest":
                found = columns[:, start + width].reshape(b, n) > 0.5
                out[key] = Nearest(value, found)
            else:
                out[key] = value
        return out

    def join(self, results: dict[tuple, Any], num: int, dtype: torch.dtype, device: torch.device) -> Tensor:
        """The inverse of :meth:`split`: torch-backend results as ``[M, C]`` columns."""
        parts = []
        for key, (_, width, reduce) in self.plan.columns.items():
            value = results[key]
            if reduce == "nearest":
                found = value.found.reshape(num, 1).to(dtype)
                parts += [value.value.reshape(num, width), found]
            else:
                parts.append(value.reshape(num, width).to(dtype))
        return torch.cat(parts, 1) if parts else torch.zeros(num, 1, dtype=dtype, device=device)


def _box(lengths: list[float], dtype: torch.dtype, device: torch.device) -> Tensor:
    """The periodic lengths as a ``[3]`` tensor of the kernel's dtype (cached: no copy per step)."""
    from ..constants import constant  # noqa: PLC0415

    return constant([float(v) for v in lengths], dtype, device)


def _param_table(params: list[Any], b: int, dtype: torch.dtype, device: torch.device) -> Tensor:
    if not params:
        return torch.zeros(1, b, dtype=dtype, device=device)
    rows = []
    for value in params:
        if isinstance(value, Tensor):
            rows.append(value.detach().to(dtype).reshape(-1).expand(b))
        else:
            rows.append(torch.full((b,), float(value), dtype=dtype, device=device))
    return torch.stack(rows).contiguous()


def substitute(terms: Sequence[BoundTerm], swap: dict[int, Tensor]) -> list[BoundTerm]:
    """``terms`` with the tensors whose ids are in ``swap`` replaced (for recomputation)."""

    def sub(value: Any) -> Any:
        if isinstance(value, Tensor) and id(value) in swap:
            return swap[id(value)]
        if isinstance(value, Table) and id(value.values) in swap:
            return Table(swap[id(value.values)])
        return value

    out = []
    for bound in terms:
        term: PairTerm = bound.term
        new = dataclasses.replace(term, radius=sub(term.radius), params={k: sub(v) for k, v in term.params.items()})
        out.append(BoundTerm(bound.key, new))
    return out


class FusedSums(torch.autograd.Function):
    """The kernel's ``[M, C]`` columns; backward recomputes them with
    ``reference(terms, pos, vel, channels) -> [M, C]`` (the torch backend) and differentiates that."""

    @staticmethod
    def forward(ctx, program: FusedProgram, reference: Callable, table, types, named: tuple, *tensors: Tensor) -> Tensor:
        ids, inputs = named
        pos, vel = tensors[0], tensors[1]
        names = program.plan.channels
        channels = dict(zip(names, tensors[2:2 + len(names)]))
        ctx.program, ctx.reference, ctx.ids, ctx.inputs = program, reference, ids, inputs
        ctx.save_for_backward(*tensors)
        return program.launch(table, pos, vel, types, channels, inputs)

    @staticmethod
    def backward(ctx, grad: Tensor):
        saved = ctx.saved_tensors
        program: FusedProgram = ctx.program
        names = program.plan.channels
        needed = [i for i in range(len(saved)) if ctx.needs_input_grad[5 + i]]
        with torch.enable_grad():
            copies = [t.detach().requires_grad_(i in needed) for i, t in enumerate(saved)]
            terms = substitute(resolve_terms(program.terms, ctx.inputs), dict(zip(ctx.ids, copies)))
            columns = ctx.reference(terms, copies[0], copies[1], dict(zip(names, copies[2:2 + len(names)])))
            grads = torch.autograd.grad(columns, [copies[i] for i in needed], grad, allow_unused=True) if needed else ()
        out: list[Tensor | None] = [None] * (5 + len(saved))
        for i, g in zip(needed, grads):
            out[5 + i] = g
        return tuple(out)


def fused_columns(program: FusedProgram, reference: Callable, table, pos: Tensor, vel: Tensor, types: Tensor | None,
                  channels: dict[str, Tensor], inputs: dict | None) -> Tensor:
    """The columns of ``program`` at ``pos``, differentiable in every float input."""
    tensors = program.grad_inputs(pos, vel, channels, inputs)
    return FusedSums.apply(program, reference, table, types, (tuple(id(t) for t in tensors), inputs), *tensors)
