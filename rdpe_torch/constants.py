"""Small constant tensors made once per (value, dtype, device).

``torch.tensor(values, device="cuda")`` copies from pageable host memory and waits for the
stream, a hidden host synchronization; the step builds such constants (grid origins, cell
offsets, box corners, rule vectors) every time. This cache makes each of them once.

A CUDA graph reads its constants by address, so a constant looked up while a stream is being
captured is kept for the life of the process: the cache's clearing (past ``_LIMIT`` distinct values)
never frees memory that a captured graph still reads.

Inside ``torch.compile`` the cache is bypassed: the compiler bakes the values into its graph
(made once, when it compiles), and a traced read of the cache would guard the graph on the
cache's contents, recompiling whenever they change.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

_CACHE: dict[tuple, Tensor] = {}
_LIMIT = 4096  # distinct values kept; beyond, the cache starts afresh (values that change every step)
_CAPTURED: dict[tuple, Tensor] = {}  # looked up during a graph capture: never cleared


def _capturing() -> bool:
    return torch.cuda.is_available() and torch.cuda.is_current_stream_capturing()


def _freeze(values: Any) -> Any:
    if isinstance(values, (list, tuple)):
        return tuple(_freeze(v) for v in values)
    return values


def constant(values: Any, dtype: torch.dtype, device: torch.device | str | None) -> Tensor:
    """The tensor of ``values`` (numbers or nested sequences) in ``dtype`` on ``device``; do not modify it."""
    if torch.compiler.is_compiling():
        return torch.tensor(values, dtype=dtype, device=device)
    key = (_freeze(values), dtype, torch.device(device) if device is not None else torch.device("cpu"))
    tensor = _CACHE.get(key)
    if tensor is None:
        tensor = _CAPTURED.get(key)
    if tensor is None:
        if len(_CACHE) >= _LIMIT:
            _CACHE.clear()
        tensor = torch.tensor(values, dtype=dtype, device=device)
        _CACHE[key] = tensor
    if key not in _CAPTURED and _capturing():
        _CAPTURED[key] = tensor
    return tensor
