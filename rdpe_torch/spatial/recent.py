"""A small cache of recent results keyed by the exact values of their input tensors.

A query repeated on unchanged inputs (a step's neighbor lists and, on the same state, a reward's
neighbor count or an energy; the cell table that the step and the edge lists both build) returns
the result made the first time. Each entry keeps *copies* of its inputs, so a hit depends on the
values alone (bitwise equal, compared as integers: -0.0 and 0.0 differ, NaN equals itself): no
version counters, no tensor identity. Results are shared between the callers that hit them:
treat them as read-only.
"""

from __future__ import annotations

from typing import Any, Hashable, Sequence

import torch
from torch import Tensor

_BITS = {torch.float16: torch.int16, torch.bfloat16: torch.int16, torch.float32: torch.int32,
         torch.float64: torch.int64}


def _bits(t: Tensor) -> Tensor:
    t = t.detach()
    return t.contiguous().view(_BITS[t.dtype]) if t.dtype in _BITS else t


class Recent:
    """The last ``size`` results, each under hashable ``options`` and a tuple of CPU tensors
    (None allowed).

    Args:
        size: entries kept (least recently stored dropped first).
        max_elements: a result of more elements than this (as ``weigh`` counts) is not kept.
    """

    def __init__(self, size: int = 2, max_elements: int = 1 << 23) -> None:
        self.size, self.max_elements = size, max_elements
        self.entries: list[tuple[Hashable, tuple, Any]] = []
        self.hits = 0

    @staticmethod
    def applies(tensors: Sequence[Tensor | None]) -> bool:
        """CPU tensors outside autograd and compilation only: a reused result would change what
        autograd saves (a checkpoint's recomputation must save the same tensors) or what a
        compiled graph traces (the comparison is data-dependent)."""
        if torch.compiler.is_compiling():
            return False
        return all(t is None or (t.device.type == "cpu" and not t.is_sparse and not t.requires_grad) for t in tensors)

    def get(self, options: Hashable, tensors: Sequence[Tensor | None]) -> Any:
        if not self.applies(tensors):
            return None
        for key, copies, result in self.entries:
            if key != options or len(copies) != len(tensors):
                continue
            if all(self._same(c, t) for c, t in zip(copies, tensors)):
                self.hits += 1
                return result
        return None

    @staticmethod
    def _same(copy: Tensor | None, t: Tensor | None) -> bool:
        if copy is None or t is None:
            return copy is None and t is None
        if copy.shape != t.shape or copy.dtype != (_BITS.get(t.dtype, t.dtype)):
            return False
        return torch.equal(copy, _bits(t))

    def put(self, options: Hashable, tensors: Sequence[Tensor | None], result: Any, elements: int = 0) -> None:
        if not self.applies(tensors) or elements > self.max_elements:
            return
        copies = tuple(None if t is None else _bits(t).clone() for t in tensors)
        self.entries.insert(0, (options, copies, result))
        del self.entries[self.size:]

    def clear(self) -> None:
        self.entries.clear()
