"""Local neighborhoods for per-agent observations: the k nearest particles within a radius,
padded to a fixed shape with a mask.

Two paths with the same result (up to ties at equal distance):

- ``method="dense"``: all pairs of a world, ``[B, M, N]`` distances and one ``topk``; exact, no
  host synchronization, the right choice up to a few hundred particles per world;
- ``method="hash"``: the engine's spatial hash (:class:`rdpe_torch.spatial.NeighborSearch` with
  ``max_neighbors=k, strategy="nearest"``), for large worlds; it synchronizes once per call to
  check its list capacity.

Relative quantities use the box's minimum image on periodic axes (the hash path) and plain
differences otherwise; the dense path supports only non-periodic boxes (the tasks here use walls).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

from rdpe_torch.spatial import Grid, NeighborSearch


@dataclass
class Neighborhood:
    """The k nearest others of each of M observers, padded.

    Attributes:
        index: ``[B, M, k]`` int64 particle index of each neighbor (the observer's own index in
            padded slots, so gathers stay in bounds).
        mask: ``[B, M, k]`` bool, True where a slot holds a neighbor (nearest first).
        disp: ``[B, M, k, D]`` neighbor position minus observer position (0 in padded slots).
        dist: ``[B, M, k]`` distances (0 in padded slots).
    """

    index: Tensor
    mask: Tensor
    disp: Tensor
    dist: Tensor

    def gather(self, values: Tensor) -> Tensor:
        """``values`` ``[B, N, C]`` (or ``[B, N]``) of each neighbor: ``[B, M, k, C]`` (0 in padded slots)."""
        squeeze = values.dim() == 2
        v = values[..., None] if squeeze else values
        b, m, k = self.index.shape
        out = torch.gather(v, 1, self.index.reshape(b, m * k, 1).expand(b, m * k, v.shape[-1])).reshape(b, m, k, -1)
        out = torch.where(self.mask[..., None], out, torch.zeros((), dtype=out.dtype, device=out.device))
        return out[..., 0] if squeeze else out


def nearest(pos: Tensor, k: int, radius: float, *, observers: Tensor | None = None, alive: Tensor | None = None,
            candidates: Tensor | None = None, method: Literal["dense", "hash"] = "dense",
            search: NeighborSearch | None = None) -> Neighborhood:
    """The ``k`` nearest alive particles within ``radius`` of each observer (itself excluded).

    Args:
        pos: ``[B, N, D]`` positions.
        k: slots per observer (fewer neighbors leave masked slots).
        radius: scene units; a neighbor is strictly closer than ``radius``.
        observers: ``[M]`` int64 particle indices of the observers (default: all N).
        alive: ``[B, N]`` bool (default: all).
        candidates: ``[B, N]`` bool, which particles may be seen (default: all alive ones), e.g.
            one type.
        method: ``"dense"`` or ``"hash"`` (see the module docstring); the hash path needs
            ``search`` (a :class:`NeighborSearch` of at least ``radius``, ``max_neighbors`` >= k
            in ``"nearest"`` order) and does not take ``candidates``.
    """
    b, n, d = pos.shape
    device = pos.device
    if not (isinstance(k, int) and k >= 1):
        raise ValueError(f"k: expected a positive int, got {k!r}")
    obs_index = torch.arange(n, device=device) if observers is None else observers
    m = obs_index.shape[0]
    alive = torch.ones(b, n, dtype=torch.bool, device=device) if alive is None else alive
    seen = alive if candidates is None else alive & candidates
    if method == "dense":
        me = pos[:, obs_index]  # [B, M, D]
        disp_all = pos[:, None, :, :] - me[:, :, None, :]  # [B, M, N, D]
        d2 = (disp_all * disp_all).sum(-1)
        ok = seen[:, None, :] & alive[:, obs_index, None] & (d2 < radius * radius)
        ok = ok & (torch.arange(n, device=device)[None, None, :] != obs_index[None, :, None])
        d2 = torch.where(ok, d2, torch.full((), float("inf"), dtype=d2.dtype, device=device))
        kk = min(k, n)
        best, index = torch.topk(d2, kk, dim=-1, largest=False, sorted=True)
        mask = torch.isfinite(best)
        if kk < k:  # fewer particles than slots: pad
            pad = k - kk
            best = torch.cat([best, torch.full((b, m, pad), float("inf"), dtype=best.dtype, device=device)], -1)
            index = torch.cat([index, torch.zeros(b, m, pad, dtype=index.dtype, device=device)], -1)
            mask = torch.cat([mask, torch.zeros(b, m, pad, dtype=torch.bool, device=device)], -1)
        index = torch.where(mask, index, obs_index[None, :, None].expand(b, m, k))
    elif method == "hash":
        if search is None:
            raise ValueError("search: the hash method needs a NeighborSearch (see neighborhood_search)")
        if candidates is not None:
            raise ValueError("candidates: not supported by the hash method")
        if search.radius < radius or search.max_neighbors is None or search.max_neighbors < k:
            raise ValueError(f"search: expected radius >= {radius} and max_neighbors >= {k} (nearest), got "
                             f"radius {search.radius} and max_neighbors {search.max_neighbors}")
        nbrs = search(pos, alive)
        width = nbrs.index.shape[1]
        flat = nbrs.index.reshape(b, n, width) - (torch.arange(b, device=device) * n)[:, None, None]
        fmask = nbrs.mask.reshape(b, n, width)
        flat, fmask = flat[:, obs_index], fmask[:, obs_index]
        disp_all = torch.gather(pos, 1, flat.reshape(b, -1, 1).expand(b, m * width, d)).reshape(b, m, width, d)
        disp_all = disp_all - pos[:, obs_index, None, :]
        if any(search.grid.periodic):
            disp_all = search.grid.minimum_image(disp_all)
        d2 = torch.where(fmask & ((disp_all * disp_all).sum(-1) < radius * radius), (disp_all * disp_all).sum(-1),
                         torch.full((), float("inf"), dtype=pos.dtype, device=device))
        kk = min(k, width)
        best, order = torch.topk(d2, kk, dim=-1, largest=False, sorted=True)
        index = torch.gather(flat, 2, order)
        mask = torch.isfinite(best)
        if kk < k:
            pad = k - kk
            best = torch.cat([best, torch.full((b, m, pad), float("inf"), dtype=best.dtype, device=device)], -1)
            index = torch.cat([index, torch.zeros(b, m, pad, dtype=index.dtype, device=device)], -1)
            mask = torch.cat([mask, torch.zeros(b, m, pad, dtype=torch.bool, device=device)], -1)
        index = torch.where(mask, index, obs_index[None, :, None].expand(b, m, k))
    else:
        raise ValueError(f"method: expected 'dense' or 'hash', got {method!r}")
    disp = torch.gather(pos, 1, index.reshape(b, m * k, 1).expand(b, m * k, d)).reshape(b, m, k, d)
    disp = disp - pos[:, obs_index, None, :]
    if method == "hash" and any(search.grid.periodic):
        disp = search.grid.minimum_image(disp)
    disp = torch.where(mask[..., None], disp, torch.zeros((), dtype=disp.dtype, device=device))
    dist = torch.where(mask, torch.sqrt((disp * disp).sum(-1)), torch.zeros((), dtype=disp.dtype, device=device))
    return Neighborhood(index, mask, disp, dist)


def neighborhood_search(lower, upper, radius: float, k: int, num_worlds: int, periodic=None) -> NeighborSearch:
    """A :class:`NeighborSearch` for :func:`nearest`'s hash path over the box ``[lower, upper]``."""
    dim = len(lower)
    grid = Grid.covering(radius, lower, upper, periodic=periodic if periodic is not None else (False,) * dim)
    return NeighborSearch(grid, radius, num_worlds, max_neighbors=k, strategy="nearest")
