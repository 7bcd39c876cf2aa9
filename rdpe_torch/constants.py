"""Small constant tensors made once per (value, dtype, device).

``torch.tensor(values, device="cuda")`` copies from pageable host memory and waits for the
stream, a hidden host synchronization; the step builds such constants (grid origins, cell
offsets, box corners, rule vectors) every time. This cache makes each of them once.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

_CACHE: dict[tuple, Tensor] = {}
_LIMIT = 4096  # distinct values kept; beyond, the cache starts afresh (values that change every step)


def _freeze(values: Any) -> Any:
    if isinstance(values, (list, tuple)):
        return tuple(_freeze(v) for v in values)
    return values


def constant(values: Any, dtype: torch.dtype, device: torch.device | str | None) -> Tensor:
    """The tensor of ``values`` (numbers or nested sequences) in ``dtype`` on ``device``; do not modify it."""
    key = (_freeze(values), dtype, torch.device(device) if device is not None else torch.device("cpu"))
    tensor = _CACHE.get(key)
    if tensor is None:
        if len(_CACHE) >= _LIMIT:
            _CACHE.clear()
        tensor = torch.tensor(values, dtype=dtype, device=device)
        _CACHE[key] = tensor
    return tensor
