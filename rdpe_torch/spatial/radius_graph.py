"""``radius_graph``: the standalone neighbor query, with ``torch_cluster.radius_graph``'s signature.

The positional order and names are torch-cluster's (``x, r, batch, loop, max_num_neighbors,
flow, num_workers, batch_size``), so calls written for torch-cluster run unchanged. One default
differs on purpose: ``max_num_neighbors=None`` keeps every neighbor (exact), where torch-cluster
silently keeps at most 32; for its behaviour take :func:`rdpe_torch.compat.radius_graph`, whose
default cap is 32. A cap here keeps a named choice (``strategy``: the nearest, or rdpe's first
candidates), not an implementation-defined subset. Further keyword-only options: periodic
boxes, half lists, unsorted output, int32 indices and a CSR form (:class:`CSRGraph`); an unsorted
``batch`` is fine; the output is deterministic.
"""

from __future__ import annotations

import math
import numbers
from typing import Literal, NamedTuple, Sequence

import torch
from torch import Tensor

from .cells import SpatialHash
from .grid import Grid
from .neighbors import DEFAULT_CHUNK, Strategy, capped_pairs, check_cap
from .pairs import cell_table, pair_list


class CSRGraph(NamedTuple):
    """A neighbor graph in compressed sparse rows: the neighbors of point ``i`` are
    ``col[rowptr[i]:rowptr[i + 1]]`` (PyG's and torch-sparse's ``rowptr``/``col`` naming).

    Attributes:
        rowptr: ``[N + 1]`` offsets into ``col``, ``rowptr[0] = 0``, ``rowptr[N] = E``.
        col: ``[E]`` neighbor indices, row by row (ascending within a row where sorted).
    """

    rowptr: Tensor
    col: Tensor

    def degree(self) -> Tensor:
        """``[N]`` neighbors per point."""
        return self.rowptr[1:] - self.rowptr[:-1]

    def to_edge_index(self, flow: Literal["source_to_target", "target_to_source"] = "source_to_target") -> Tensor:
        """The ``[2, E]`` edge index of the same graph (row 1 the centers for ``"source_to_target"``,
        as :func:`radius_graph` gives it), in the dtype of ``col``."""
        if flow not in ("source_to_target", "target_to_source"):
            raise ValueError(f"flow: expected 'source_to_target' or 'target_to_source', got {flow!r}")
        centers = torch.repeat_interleave(torch.arange(self.rowptr.shape[0] - 1, device=self.col.device,
                                                       dtype=self.col.dtype), self.degree(),
                                          output_size=self.col.shape[0])
        return torch.stack([self.col, centers] if flow == "source_to_target" else [centers, self.col])


def lexicographic_order(first: Tensor, second: Tensor, n: int) -> Tensor:
    """The permutation that sorts pairs by ``first``, then ``second`` (both in ``[0, n)``): two stable
    sorts of int32 keys, least significant first, instead of one sort of ``first * n + second``
    (which needs int64 keys of up to 2 log2(n) bits)."""
    if n >= 2**31:
        return torch.sort(first * n + second).indices
    by_second = torch.sort(second.to(torch.int32), stable=True).indices
    by_first = torch.sort(first.index_select(0, by_second).to(torch.int32), stable=True).indices
    return by_second.index_select(0, by_first)


def _kernel_applies(x: Tensor, grid: Grid, num_worlds: int) -> bool:
    """Whether the Triton list kernel serves this query (CUDA, float32, a dense cell table)."""
    from ..expr.triton import interpreting  # noqa: PLC0415
    from .triton_neighbors import available  # noqa: PLC0415

    if (x.device.type != "cuda" and not interpreting()) or x.dtype != torch.float32 or not available(x.device):
        return False
    try:
        hashing = SpatialHash(grid, num_worlds)
    except ValueError:
        return False
    return hashing.uses_dense(x.shape[0])


def _check_points(pos: Tensor, batch: Tensor | None, batch_size: int | None) -> int:
    if not isinstance(pos, Tensor):
        raise TypeError(f"x: expected a torch.Tensor, got {type(pos).__name__}")
    if pos.dim() != 2 or pos.shape[1] not in (2, 3):
        raise ValueError(f"x: expected shape [N, 2] or [N, 3], got {tuple(pos.shape)}")
    if not pos.is_floating_point():
        raise TypeError(f"x: expected a floating-point tensor, got {pos.dtype}")
    if pos.numel() and not bool(torch.isfinite(pos).all()):
        bad = (~torch.isfinite(pos)).any(1).nonzero().squeeze(1)[:5].tolist()
        raise ValueError(f"x: non-finite coordinates at points {bad}")
    if batch is None:
        return 1 if batch_size is None else batch_size
    if not isinstance(batch, Tensor) or batch.dtype.is_floating_point or batch.dtype == torch.bool:
        raise TypeError("batch: expected an integer tensor of batch ids")
    if batch.shape != (pos.shape[0],):
        raise ValueError(f"batch: expected shape ({pos.shape[0]},), got {tuple(batch.shape)}")
    if batch.device != pos.device:
        raise ValueError(f"batch: on {batch.device}, but x is on {pos.device}")
    if batch.numel() == 0:
        return 1
    if int(batch.min()) < 0:
        raise ValueError("batch: ids must be non-negative")
    found = int(batch.max()) + 1
    if batch_size is not None and found > batch_size:
        raise ValueError(f"batch_size: {batch_size}, but batch holds ids up to {found - 1}")
    return found if batch_size is None else batch_size


def _check_format(format: str, index_dtype: torch.dtype) -> None:
    if format not in ("coo", "csr"):
        raise ValueError(f"format: expected 'coo' (a [2, E] edge index) or 'csr' (a CSRGraph), got {format!r}")
    if index_dtype not in (torch.int32, torch.int64):
        raise ValueError(f"index_dtype: expected torch.int32 or torch.int64, got {index_dtype!r}")


def _check_options(r, loop, max_num_neighbors, flow, num_workers, batch_size, strategy, half, chunk_size) -> float:
    if isinstance(r, Tensor) and r.numel() == 1:
        r = float(r)
    if isinstance(r, bool) or not isinstance(r, numbers.Real) or not (math.isfinite(r) and r > 0):
        raise ValueError(f"r: expected a positive finite number, got {r!r}")
    if not isinstance(loop, bool):
        raise TypeError(f"loop: expected a bool, got {loop!r}")
    check_cap(max_num_neighbors, strategy)
    if flow not in ("source_to_target", "target_to_source"):
        raise ValueError(f"flow: expected 'source_to_target' or 'target_to_source', got {flow!r}")
    if not (isinstance(num_workers, int) and num_workers >= 1):
        raise ValueError(f"num_workers: expected a positive int, got {num_workers!r}")
    if batch_size is not None and not (isinstance(batch_size, int) and batch_size >= 1):
        raise ValueError(f"batch_size: expected None or a positive int, got {batch_size!r}")
    if half and max_num_neighbors is not None:
        raise ValueError("half: a per-point cap (max_num_neighbors) has no meaning for a half list")
    if not (isinstance(chunk_size, int) and not isinstance(chunk_size, bool) and chunk_size >= 1):
        raise ValueError(f"chunk_size: expected a positive int (candidates per chunk), got {chunk_size!r}")
    return float(r)


def radius_graph(
    x: Tensor,
    r: float,
    batch: Tensor | None = None,
    loop: bool = False,
    max_num_neighbors: int | None = None,
    flow: Literal["source_to_target", "target_to_source"] = "source_to_target",
    num_workers: int = 1,
    batch_size: int | None = None,
    *,
    box: Sequence[float] | Tensor | float | None = None,
    strategy: Strategy = "nearest",
    half: bool = False,
    sort: bool = True,
    chunk_size: int = DEFAULT_CHUNK,
    format: Literal["coo", "csr"] = "coo",
    index_dtype: torch.dtype = torch.int64,
) -> Tensor | CSRGraph:
    """Edges between points closer than ``r``, as a PyG ``edge_index``.

    Args:
        x: ``[N, D]`` points, D = 2 or 3, any float dtype.
        r: cutoff radius; a pair is an edge when its squared distance, computed in the dtype of
            ``x``, is below ``r**2`` (the same test as :func:`brute_force_pairs`).
        batch: ``[N]`` integer example ids (any order, non-negative); edges never cross examples.
        loop: add a self loop ``(i, i)`` to every point.
        max_num_neighbors: None (default) keeps every neighbor. An int caps each point's
            neighbors, chosen by ``strategy``: ``"nearest"`` keeps the closest, ``"first"``
            keeps those within ``r`` among the first candidates in rdpe's cell order. No
            ``[N, max_num_neighbors]`` buffer is made: memory follows the true degree.
        flow: ``"source_to_target"`` gives rows (neighbor j, center i), like torch-cluster;
            ``"target_to_source"`` gives (center i, neighbor j).
        num_workers: accepted for torch-cluster compatibility; torch's own threads are used
            (``rdpe_torch.threads``).
        batch_size: the number of examples, if known (checked against ``batch``).
        box: per-axis lengths of a periodic box spanning ``[0, L)`` on each axis (a number for
            all axes); ``inf`` or ``0`` marks an open axis; None for open space. Distances use
            the minimum image; ``r`` must not exceed half of any periodic length.
        strategy: how a cap chooses (see ``max_num_neighbors``).
        half: each unordered pair once as ``(i, j)`` with ``i < j`` (no cap, no flow).
        sort: sort edges by center, then neighbor (by ``i`` then ``j`` when ``half``). Without it
            the order is still deterministic (cell order).
        chunk_size: candidates processed at a time (bounds temporary memory).
        format: ``"coo"`` (default) the ``[2, E]`` edge index; ``"csr"`` a :class:`CSRGraph`,
            row ``i`` holding the neighbors of center ``i`` (``flow`` then has no meaning; with
            ``half`` row ``i`` holds the ``j > i``), sorted within rows with ``sort``. On CUDA the
            list kernel writes CSR directly, so this form skips building the centers' row.
        index_dtype: ``torch.int64`` (default) or ``torch.int32`` (half the bytes written; for
            consumers that take it). int32 needs ``N`` below ``2**31`` (and ``E``, for CSR's ``rowptr``).

    Returns:
        ``[2, E]`` ``edge_index`` of ``index_dtype`` on the device of ``x``, or a :class:`CSRGraph`.
    """
    from ..threads import applied  # noqa: PLC0415  (the thread policy, for the CPU)

    with applied(x.shape[0] if isinstance(x, Tensor) and x.dim() >= 1 else 0, x.device if isinstance(x, Tensor) else "cpu"):
        _check_format(format, index_dtype)
        out = _radius_graph(x, r, batch, loop, max_num_neighbors, flow, num_workers, batch_size, box, strategy, half,
                            sort, chunk_size, format, index_dtype)
        if isinstance(out, CSRGraph):
            return out
        return out.to(index_dtype)  # point indices: below N, which was checked against int32


def _compiled_lists(table, x: Tensor, r: float, half: bool, loop: bool, sort: bool,
                    center_row: int) -> tuple[Tensor | None, Tensor | None, Tensor | None, bool]:
    """``(edges, i, j, loops_left)`` by the compiled CPU loop. With ``sort``: ``edges [2, E]``
    sorted, center in row ``center_row``, self loops in place (rows placed and sorted in C, no
    global sort); else ``i, j`` in cell order, half lists oriented ``i < j``, and ``loops_left``
    says whether self loops still have to be appended."""
    from . import cpu_loop  # noqa: PLC0415

    if sort:
        return cpu_loop.sorted_edges(table, x, r, upper_only=half, self_loops=loop, center_row=center_row), None, None, False
    if half and table.grid.half_shell_ok:
        found = cpu_loop.table_pairs(table, x, r, half=True, original=True, orient=True, with_dist2=False,
                                     num_alive=x.shape[0])
    else:
        found = cpu_loop.table_pairs(table, x, r, original=True, upper_only=half, with_dist2=False,
                                     num_alive=x.shape[0])
    return None, found.center, found.other, loop


def _csr(centers: Tensor, neighbors: Tensor, n: int, grouped: bool, index_dtype: torch.dtype) -> CSRGraph:
    """The CSR form of pairs ``(centers, neighbors)``; ``grouped``: already grouped by center ascending."""
    if not grouped:
        by = torch.sort(centers.to(torch.int32) if n < 2**31 else centers, stable=True).indices
        centers, neighbors = centers.index_select(0, by), neighbors.index_select(0, by)
    return _typed_csr(_rowptr(torch.bincount(centers, minlength=n)), neighbors, index_dtype)


def _rowptr(counts: Tensor) -> Tensor:
    """``[N + 1]`` int64 offsets of rows of ``counts [N]`` neighbors."""
    rowptr = torch.zeros(counts.shape[0] + 1, dtype=torch.int64, device=counts.device)
    torch.cumsum(counts, 0, out=rowptr[1:])
    return rowptr


def _typed_csr(rowptr: Tensor, col: Tensor, index_dtype: torch.dtype) -> CSRGraph:
    if index_dtype == torch.int32 and col.shape[0] >= 2**31:
        raise ValueError(f"index_dtype: {col.shape[0]:,} edges do not fit int32 offsets; take torch.int64")
    return CSRGraph(rowptr.to(index_dtype), col.to(index_dtype))


def _radius_graph(x, r, batch, loop, max_num_neighbors, flow, num_workers, batch_size, box, strategy, half, sort,
                  chunk_size, format, index_dtype) -> Tensor | CSRGraph:
    num_worlds = _check_points(x, batch, batch_size)
    if index_dtype == torch.int32 and x.shape[0] >= 2**31:
        raise ValueError(f"index_dtype: {x.shape[0]:,} points do not fit int32; take torch.int64")
    r = _check_options(r, loop, max_num_neighbors, flow, num_workers, batch_size, strategy, half, chunk_size)
    if isinstance(box, (int, float)) and not isinstance(box, bool):
        box = [float(box)] * x.shape[1]
    n = x.shape[0]
    device = x.device
    grid = Grid.around(x, r, box=box)
    world = None if batch is None else batch.to(torch.int64)
    grouped = False  # pairs already grouped by center ascending (before any self loops)
    if max_num_neighbors is not None:
        table = SpatialHash(grid, num_worlds).build(x, world=world)
        pairs, _, _, _ = capped_pairs(table, x, r, max_num_neighbors, strategy, chunk_size)
        i, j = table.order.index_select(0, pairs.center), table.order.index_select(0, pairs.other)
    elif _kernel_applies(x, grid, num_worlds):
        # the list kernel: pairs written straight into a CSR array (grouped by center already)
        from .triton_neighbors import pairs_triton  # noqa: PLC0415

        table = SpatialHash(grid, num_worlds).build(x, world=world)
        kernel_half = half and grid.half_shell_ok
        counts, j = pairs_triton(table, x, r, half=kernel_half, sort=sort,
                                 dtype=index_dtype if not half or kernel_half else torch.int64)
        if format == "csr" and not loop and (kernel_half or not half):
            return _typed_csr(_rowptr(counts), j, index_dtype)
        i = torch.repeat_interleave(torch.arange(n, device=device, dtype=j.dtype), counts, output_size=j.shape[0])
        if half and not kernel_half:
            keep = i < j
            i, j = i[keep], j[keep]
        sort = sort and loop  # rows come sorted from the kernel; only self loops still need placing
        grouped = True
    elif (table := cell_table(x, grid, world, num_worlds)) is not None:
        # the compiled CPU loop over the Morton cell table: rows come sorted, self loops in place
        center_row = 0 if half or flow == "target_to_source" or format == "csr" else 1
        edges, i, j, loop = _compiled_lists(table, x, r, half, loop, sort or format == "csr", center_row)
        if edges is not None:
            return _csr(edges[0], edges[1], n, True, index_dtype) if format == "csr" else edges
    else:
        use_half = half and grid.half_shell_ok
        symmetric = sort and not use_half and not loop and n < 2**31
        pairs = pair_list(x, r, grid, world, num_worlds, half=use_half, by_first=symmetric, chunk_size=chunk_size)
        i, j = pairs.first, pairs.second
        del pairs
        if symmetric:
            # grouped by i ascending; the full list holds (j, i) for every (i, j), so one stable sort
            # of the swapped pairs by their first element orders them by (j, i): lexicographic
            j, by = torch.sort(j.to(torch.int32), stable=True)
            i, j = j.to(torch.int64), i.index_select(0, by)
            if half:
                keep = i < j
                i, j = i[keep], j[keep]
            sort, grouped = False, True
        elif use_half:
            i, j = torch.minimum(i, j), torch.maximum(i, j)
        elif half:
            keep = i < j
            i, j = i[keep], j[keep]
    if loop:
        self_loops = torch.arange(n, device=device, dtype=i.dtype)
        i, j = torch.cat([i, self_loops]), torch.cat([j, self_loops])
    if format == "csr" and not sort:
        return _csr(i.to(torch.int64), j, n, grouped and not loop, index_dtype)
    if sort and i.numel():
        perm = lexicographic_order(i, j, n)
        i, j = i.index_select(0, perm), j.index_select(0, perm)
    if format == "csr":
        return _csr(i.to(torch.int64), j, n, True, index_dtype)
    if half or flow == "target_to_source":
        return torch.stack([i, j])
    return torch.stack([j, i])
