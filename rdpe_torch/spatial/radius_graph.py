"""``radius_graph``: the standalone neighbor query, a drop-in for ``torch_cluster.radius_graph``.

Differences from torch-cluster, all on purpose: no silent 32-neighbor default (no cap unless
asked, and then with a named strategy), periodic boxes, an unsorted ``batch`` is fine, the
output is sorted and deterministic, and it is a pure-torch function (nothing to compile).
"""

from __future__ import annotations

import math
from typing import Literal, Sequence

import torch
from torch import Tensor

from .cells import SpatialHash
from .grid import Grid
from .neighbors import DEFAULT_CHUNK, Strategy, _check_cap, _neighbors_compact
from .pairs import pair_list


def _check_points(pos: Tensor, batch: Tensor | None) -> int:
    if not isinstance(pos, Tensor):
        raise TypeError(f"pos: expected a torch.Tensor, got {type(pos).__name__}")
    if pos.dim() != 2 or pos.shape[1] not in (2, 3):
        raise ValueError(f"pos: expected shape [N, 2] or [N, 3], got {tuple(pos.shape)}")
    if not pos.is_floating_point():
        raise TypeError(f"pos: expected a floating-point tensor, got {pos.dtype}")
    if pos.numel() and not bool(torch.isfinite(pos).all()):
        bad = (~torch.isfinite(pos)).any(1).nonzero().squeeze(1)[:5].tolist()
        raise ValueError(f"pos: non-finite coordinates at points {bad}")
    if batch is None:
        return 1
    if not isinstance(batch, Tensor) or batch.dtype.is_floating_point or batch.dtype == torch.bool:
        raise TypeError("batch: expected an integer tensor of batch ids")
    if batch.shape != (pos.shape[0],):
        raise ValueError(f"batch: expected shape ({pos.shape[0]},), got {tuple(batch.shape)}")
    if batch.device != pos.device:
        raise ValueError(f"batch: on {batch.device}, but pos is on {pos.device}")
    if batch.numel() == 0:
        return 1
    if int(batch.min()) < 0:
        raise ValueError("batch: ids must be non-negative")
    return int(batch.max()) + 1


def radius_graph(
    pos: Tensor,
    r: float,
    batch: Tensor | None = None,
    *,
    box: Sequence[float] | Tensor | None = None,
    loop: bool = False,
    max_num_neighbors: int | None = None,
    strategy: Strategy = "nearest",
    flow: Literal["source_to_target", "target_to_source"] = "source_to_target",
    half: bool = False,
    sort: bool = True,
    chunk_size: int = DEFAULT_CHUNK,
) -> Tensor:
    """Edges between points closer than ``r``, as a PyG ``edge_index``.

    Args:
        pos: ``[N, D]`` points, D = 2 or 3, any float dtype.
        r: cutoff radius; a pair is an edge when its squared distance, computed in the dtype of
            ``pos``, is below ``r**2`` (the same test as :func:`brute_force_pairs`).
        batch: ``[N]`` integer example ids (any order, non-negative); edges never cross examples.
        box: per-axis lengths of a periodic box spanning ``[0, L)`` on each axis, with ``inf``
            for open axes; None for open space. Distances use the minimum image; ``r`` must not
            exceed half of any periodic length.
        loop: add a self loop ``(i, i)`` to every point.
        max_num_neighbors: None (default) keeps every neighbor. An int caps each point's
            neighbors, chosen by ``strategy``: ``"nearest"`` keeps the closest, ``"first"``
            keeps those within ``r`` among the first candidates in rdpe's cell order.
        flow: ``"source_to_target"`` gives rows (neighbor j, center i), like torch-cluster;
            ``"target_to_source"`` gives (center i, neighbor j).
        half: each unordered pair once as ``(i, j)`` with ``i < j`` (no cap, no flow).
        sort: sort edges by center, then neighbor (by ``i`` then ``j`` when ``half``). Without it
            the order is still deterministic (cell order).
        chunk_size: candidates processed at a time (bounds temporary memory).

    Returns:
        ``[2, E]`` int64 ``edge_index`` on the device of ``pos``.
    """
    num_worlds = _check_points(pos, batch)
    if not (isinstance(r, (int, float)) and math.isfinite(r) and r > 0):
        raise ValueError(f"r: expected a positive finite number, got {r!r}")
    _check_cap(max_num_neighbors, strategy)
    if flow not in ("source_to_target", "target_to_source"):
        raise ValueError(f"flow: expected 'source_to_target' or 'target_to_source', got {flow!r}")
    if half and max_num_neighbors is not None:
        raise ValueError("half: a per-point cap (max_num_neighbors) has no meaning for a half list")
    n = pos.shape[0]
    device = pos.device
    grid = Grid.around(pos, float(r), box=box)
    world = None if batch is None else batch.to(torch.int64)
    if max_num_neighbors is not None:
        table = SpatialHash(grid, num_worlds).build(pos, world=world)
        nbrs = _neighbors_compact(table, pos, float(r), 0, max_num_neighbors, strategy, chunk_size)
        j, i = nbrs.to_edge_index()
    else:
        use_half = half and grid.half_shell_ok
        pairs = pair_list(pos, float(r), grid, world, num_worlds, half=use_half, chunk_size=chunk_size)
        i, j = pairs.first, pairs.second
        if use_half:
            i, j = torch.minimum(i, j), torch.maximum(i, j)
        elif half:
            keep = i < j
            i, j = i[keep], j[keep]
    if loop:
        self_loops = torch.arange(n, device=device)
        i, j = torch.cat([i, self_loops]), torch.cat([j, self_loops])
    if sort and i.numel():
        perm = torch.sort(i * n + j).indices
        i, j = i[perm], j[perm]
    if half or flow == "target_to_source":
        return torch.stack([i, j])
    return torch.stack([j, i])
