"""Brute-force references: every pair, chunked, in a chosen dtype. Slow and exact."""

from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor

from .grid import Grid


def _box_grid(dim: int, box: Sequence[float] | Tensor | None) -> Grid | None:
    if box is None:
        return None
    # a 1-cell grid carries the periodic lengths for minimum images
    lengths = [float(v) for v in (box.tolist() if isinstance(box, Tensor) else box)]
    lengths = lengths * dim if len(lengths) == 1 else lengths
    periodic = tuple(0 < length < float("inf") for length in lengths)
    sizes = tuple(length if p else 1.0 for length, p in zip(lengths, periodic))
    return Grid((0.0,) * dim, sizes, (1,) * dim, periodic)


def brute_force_pairs(
    pos: Tensor,
    radius: float,
    batch: Tensor | None = None,
    *,
    box: Sequence[float] | Tensor | None = None,
    dtype: torch.dtype = torch.float64,
    chunk: int = 1024,
) -> Tensor:
    """All ordered pairs ``(i, j)``, ``i != j``, of one batch within ``radius``: ``[2, E]`` sorted by (i, j).

    The criterion matches :func:`rdpe_torch.radius_graph`: the squared minimum-image distance,
    computed in ``dtype`` as ``sum((x_j - x_i)**2)``, is below ``radius**2``.
    """
    n, dim = pos.shape
    x = pos.to(dtype)
    grid = _box_grid(dim, box)
    rows, cols = [], []
    for a in range(0, n, chunk):
        disp = x[None, :, :] - x[a : a + chunk, None, :]
        if grid is not None:
            disp = grid.minimum_image(disp)
        within = (disp * disp).sum(-1) < radius * radius
        within[torch.arange(within.shape[0]), torch.arange(a, a + within.shape[0])] = False
        if batch is not None:
            within &= batch[a : a + chunk, None] == batch[None, :]
        i, j = within.nonzero(as_tuple=True)
        rows.append(i + a)
        cols.append(j)
    if not rows:
        return torch.zeros(2, 0, dtype=torch.int64, device=pos.device)
    return torch.stack([torch.cat(rows), torch.cat(cols)])
