"""Morton (Z-order) codes by bit interleaving, in int64.

Bit layout follows rdpe: axis 0 (x) takes the least significant bit of each group, so in 3D
bit ``3k`` is ``x_k``, ``3k+1`` is ``y_k`` and ``3k+2`` is ``z_k``. Up to 21 bits per axis in
3D (63 bits) and 31 bits per axis in 2D (62 bits) fit in a non-negative int64.
"""

from __future__ import annotations

import torch
from torch import Tensor

MAX_BITS = {2: 31, 3: 21}
"""Largest number of bits per axis that a non-negative int64 Morton code holds, by dimension."""


def _spread3(v: Tensor) -> Tensor:
    """Insert two zero bits between the low 21 bits of ``v``."""
    v = v & 0x1FFFFF
    v = (v | (v << 32)) & 0x1F00000000FFFF
    v = (v | (v << 16)) & 0x1F0000FF0000FF
    v = (v | (v << 8)) & 0x100F00F00F00F00F
    v = (v | (v << 4)) & 0x10C30C30C30C30C3
    v = (v | (v << 2)) & 0x1249249249249249
    return v


def _compact3(v: Tensor) -> Tensor:
    """Inverse of :func:`_spread3`."""
    v = v & 0x1249249249249249
    v = (v | (v >> 2)) & 0x10C30C30C30C30C3
    v = (v | (v >> 4)) & 0x100F00F00F00F00F
    v = (v | (v >> 8)) & 0x1F0000FF0000FF
    v = (v | (v >> 16)) & 0x1F00000000FFFF
    v = (v | (v >> 32)) & 0x1FFFFF
    return v


def _spread2(v: Tensor) -> Tensor:
    """Insert one zero bit between the low 31 bits of ``v``."""
    v = v & 0x7FFFFFFF
    v = (v | (v << 16)) & 0x0000FFFF0000FFFF
    v = (v | (v << 8)) & 0x00FF00FF00FF00FF
    v = (v | (v << 4)) & 0x0F0F0F0F0F0F0F0F
    v = (v | (v << 2)) & 0x3333333333333333
    v = (v | (v << 1)) & 0x5555555555555555
    return v


def _compact2(v: Tensor) -> Tensor:
    """Inverse of :func:`_spread2`."""
    v = v & 0x5555555555555555
    v = (v | (v >> 1)) & 0x3333333333333333
    v = (v | (v >> 2)) & 0x0F0F0F0F0F0F0F0F
    v = (v | (v >> 4)) & 0x00FF00FF00FF00FF
    v = (v | (v >> 8)) & 0x0000FFFF0000FFFF
    v = (v | (v >> 16)) & 0x7FFFFFFF
    return v


def morton_encode(cells: Tensor) -> Tensor:
    """Morton codes of integer cell coordinates.

    Args:
        cells: ``[..., D]`` int64 non-negative cell coordinates, D = 2 or 3, each below
            ``2**MAX_BITS[D]``.

    Returns:
        ``[...]`` int64 codes.
    """
    dim = cells.shape[-1]
    if dim == 3:
        return _spread3(cells[..., 0]) | (_spread3(cells[..., 1]) << 1) | (_spread3(cells[..., 2]) << 2)
    if dim == 2:
        return _spread2(cells[..., 0]) | (_spread2(cells[..., 1]) << 1)
    raise ValueError(f"cells: expected a last dimension of 2 or 3, got {dim}")


def morton_decode(codes: Tensor, dim: int) -> Tensor:
    """Cell coordinates ``[..., dim]`` of int64 Morton ``codes`` (inverse of :func:`morton_encode`)."""
    if dim == 3:
        return torch.stack([_compact3(codes), _compact3(codes >> 1), _compact3(codes >> 2)], dim=-1)
    if dim == 2:
        return torch.stack([_compact2(codes), _compact2(codes >> 1)], dim=-1)
    raise ValueError(f"dim: expected 2 or 3, got {dim}")
