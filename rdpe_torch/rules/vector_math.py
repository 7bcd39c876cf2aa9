"""Gradient-safe vector helpers: norms and directions that stay finite at zero."""

from __future__ import annotations

import torch
from torch import Tensor


def safe_norm(v: Tensor, eps2: float = 1e-24) -> Tensor:
    """``|v|`` over the last axis; 0 (with a zero gradient) where ``|v|^2 <= eps2``."""
    n2 = (v * v).sum(-1)
    ok = n2 > eps2
    return torch.where(ok, torch.sqrt(torch.where(ok, n2, 1.0)), 0.0)


def safe_unit(v: Tensor, min_norm: float = 0.0) -> tuple[Tensor, Tensor, Tensor]:
    """``(v / |v|, |v|, |v| > min_norm)``; the direction is 0 where the norm is not above ``min_norm``."""
    norm = safe_norm(v)
    ok = norm > max(min_norm, 1e-12)
    unit = torch.where(ok[..., None], v / torch.where(ok, norm, 1.0)[..., None], 0.0)
    return unit, norm, ok


def perpendicular_2d(v: Tensor) -> Tensor:
    """``v`` turned by +90 degrees in the plane: ``(-v_y, v_x)``."""
    return torch.stack([-v[..., 1], v[..., 0]], -1)
