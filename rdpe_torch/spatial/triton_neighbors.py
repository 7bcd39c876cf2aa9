"""A fused Triton kernel for fixed-width neighbor lists (the CUDA fast path of the padded method).

Each program takes a block of particles in sorted (Morton) order and, for each of the 3^D cell
offsets, walks the neighbor cell's run of the sorted order a tile of candidates at a time
(``[BLOCK, TILE]`` distances in registers; slots of the hits from a running count and a
cumulative sum along the tile), writing hits straight into the ``[M, K]`` lists or one CSR
array: no ``[M, 3^D * cap]`` candidate tensor exists. The neighbor order is the torch padded method's (cell offset, then sorted order
within the cell), so both give the same lists; ``find_neighbors(method="padded")`` is the
reference the GPU check compares against (and what CPU runs use).

Supported: dense cell tables, float32/float64, open and periodic axes, no cap or rdpe's
``"first"`` cap. Anything else falls back to the torch padded method.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import torch
from torch import Tensor

try:  # Triton is optional: present on CUDA machines with torch, absent on CPU-only installs
    import triton
    import triton.language as tl
except ImportError:  # pragma: no cover - exercised where Triton is missing
    triton = None
    tl = None


def available(device: torch.device) -> bool:
    """Whether the list kernel can run on ``device`` (CUDA, or the CPU under ``TRITON_INTERPRET=1``)."""
    from ..expr.triton import interpreting  # noqa: PLC0415

    return triton is not None and (device.type == "cuda" or interpreting())


if triton is not None:

    @triton.jit
    def cell_run(o, off_ptr, cxq, cyq, czq, wq, live, start_ptr, end_ptr, nx, ny, nz, num_cells,
                 PX: tl.constexpr, PY: tl.constexpr, PZ: tl.constexpr, DIM: tl.constexpr):
        """``(start, length)`` of the sorted run of the cell at offset ``o`` from each query's cell
        (length 0 for dead queries and for cells beyond an open wall)."""
        cxn = cxq + tl.load(off_ptr + o * 3)
        cyn = cyq + tl.load(off_ptr + o * 3 + 1)
        inside = live
        if PX:
            cxn = (cxn + nx) % nx
        else:
            inside = inside & (cxn >= 0) & (cxn < nx)
        if PY:
            cyn = (cyn + ny) % ny
        else:
            inside = inside & (cyn >= 0) & (cyn < ny)
        lin = cxn + nx * cyn
        if DIM == 3:
            czn = czq + tl.load(off_ptr + o * 3 + 2)
            if PZ:
                czn = (czn + nz) % nz
            else:
                inside = inside & (czn >= 0) & (czn < nz)
            lin = lin + nx * ny * czn
        slot = wq * num_cells + lin
        s = tl.load(start_ptr + slot, mask=inside, other=0)
        e = tl.load(end_ptr + slot, mask=inside, other=0)
        return s, tl.where(inside, e - s, 0)


_NEIGHBOR_KERNEL = """
import triton
import triton.language as tl
from rdpe_torch.spatial.triton_neighbors import cell_run


@triton.jit
def neighbor_lists(
    x_ptr, y_ptr, z_ptr,  # sorted positions per axis (z unused in 2D)
    cx_ptr, cy_ptr, cz_ptr,  # sorted cell coordinates (int32)
    world_ptr, active_ptr, order_ptr,  # sorted world ids, alive flags, sorted -> flat index
    start_ptr, end_ptr,  # dense table (int32) over world * num_cells + linear cell
    off_ptr,  # [O, 3] int32 cell offsets
    out_index_ptr, out_mask_ptr, out_count_ptr,  # [M, K] int64, [M, K] bool, [M] int32 (CSR: [E] int64, -, [M])
    row_start_ptr,  # CSR only: [M] int64 first slot of each particle's neighbors in out_index
    num, width, cap_first, r2,
    nx, ny, nz, num_cells,
    lx, ly, lz,  # periodic lengths (0 on open axes)
    PX: tl.constexpr, PY: tl.constexpr, PZ: tl.constexpr, DIM: tl.constexpr, BLOCK: tl.constexpr,
    TILE: tl.constexpr, NUM_OFFSETS: tl.constexpr, CSR: tl.constexpr, HALF: tl.constexpr, MASK: tl.constexpr,
):
    pid = tl.program_id(0)
    q = pid * BLOCK + tl.arange(0, BLOCK)
    valid = q < num
    xq = tl.load(x_ptr + q, mask=valid, other=0.0)
    yq = tl.load(y_ptr + q, mask=valid, other=0.0)
    zq = tl.load(z_ptr + q, mask=valid, other=0.0)
    cxq = tl.load(cx_ptr + q, mask=valid, other=0)
    cyq = tl.load(cy_ptr + q, mask=valid, other=0)
    czq = tl.load(cz_ptr + q, mask=valid, other=0)  # zeros in 2D
    wq = tl.load(world_ptr + q, mask=valid, other=0)
    live = (tl.load(active_ptr + q, mask=valid, other=0) != 0) & valid
    row = tl.load(order_ptr + q, mask=valid, other=0)
    row_b = row[:, None]
    if CSR:
        base_b = tl.load(row_start_ptr + row, mask=valid, other=0)[:, None]
    count = tl.zeros([BLOCK], dtype=tl.int32)
    candidates = tl.zeros([BLOCK], dtype=tl.int32)
    lanes = tl.arange(0, TILE)
    q_b = q[:, None]
    xq_b = xq[:, None]
    yq_b = yq[:, None]
    zq_b = zq[:, None]
    for o in range(NUM_OFFSETS):
        s, length = cell_run(o, off_ptr, cxq, cyq, czq, wq, live, start_ptr, end_ptr, nx, ny, nz, num_cells,
                             PX, PY, PZ, DIM)
        longest = tl.max(length)
        s_b = s[:, None]
        length_b = length[:, None]
        t0 = longest * 0
        while t0 < longest:  # (a while loop: Triton's interpreter cannot take a tensor range bound)
            t = t0 + lanes[None, :]
            ok = t < length_b
            j = s_b + t
            rx = tl.load(x_ptr + j, mask=ok, other=0.0) - xq_b
            ry = tl.load(y_ptr + j, mask=ok, other=0.0) - yq_b
            rz = tl.load(z_ptr + j, mask=ok, other=0.0) - zq_b
            MIN_IMAGE
            d2 = dx * dx + dy * dy
            if DIM == 3:
                d2 = d2 + dz * dz
            candidate = ok & (j != q_b)
            rank = candidates[:, None] + tl.cumsum(candidate.to(tl.int32), axis=1)  # 1-based, in candidate order
            candidates += tl.sum(candidate.to(tl.int32), axis=1)
            hit = candidate & (d2 < r2)
            if cap_first > 0:
                hit = hit & (rank <= cap_first)
            neighbor = tl.load(order_ptr + j, mask=ok, other=0)
            if HALF:  # each unordered pair once: from the particle of smaller index
                hit = hit & (neighbor > row_b)
            slot = count[:, None] + tl.cumsum(hit.to(tl.int32), axis=1) - 1
            put = hit & (slot < width)
            if CSR:
                tl.store(out_index_ptr + base_b + slot, neighbor, mask=put)
            else:
                tl.store(out_index_ptr + row_b.to(tl.int64) * width + slot, neighbor, mask=put)
                if MASK:
                    tl.store(out_mask_ptr + row_b.to(tl.int64) * width + slot, 1, mask=put)
            count += tl.sum(hit.to(tl.int32), axis=1)
            t0 += TILE
    tl.store(out_count_ptr + row, count, mask=valid)


@triton.jit
def copy_rows(src_ptr, src_start_ptr, dst_ptr, dst_start_ptr, counts_ptr, num_rows, src_width,
              ROWS: tl.constexpr, K: tl.constexpr, STRIDED: tl.constexpr, SORT: tl.constexpr, BIG: tl.constexpr):
    # rows of counts[r] values from src (row r at r * src_width if STRIDED, else at src_start[r]) to
    # dst_start[r] in dst, each row sorted ascending with SORT; src may be dst (in place)
    r = tl.program_id(0) * ROWS + tl.arange(0, ROWS)
    ok = r < num_rows
    if STRIDED:
        start = r.to(tl.int64) * src_width
    else:
        start = tl.load(src_start_ptr + r, mask=ok, other=0)
    dst_start = tl.load(dst_start_ptr + r, mask=ok, other=0)
    count = tl.load(counts_ptr + r, mask=ok, other=0)
    k = tl.arange(0, K)
    inside = (k[None, :] < count[:, None]) & ok[:, None]
    v = tl.load(src_ptr + start[:, None] + k[None, :], mask=inside, other=BIG)
    if SORT:
        v = tl.sort(v, 1)
    tl.store(dst_ptr + dst_start[:, None] + k[None, :], v, mask=inside)
"""


def _list_kernels(function: str = "neighbor_lists"):
    """A kernel of the list module (``neighbor_lists`` or ``copy_rows``), its minimum image generated
    from :func:`~rdpe_torch.spatial.geometry.minimum_image`."""
    from ..expr.triton import compile_source  # noqa: PLC0415
    from .geometry import minimum_image_code  # noqa: PLC0415

    lines = []
    for a in "xyz":
        lines += [f"if P{a.upper()}:", "    " + minimum_image_code(f"r{a}", f"l{a}", f"d{a}"), "else:", f"    d{a} = r{a}"]
    text = _NEIGHBOR_KERNEL.replace("MIN_IMAGE", "\n            ".join(lines))
    key = "neighbor_lists_" + hashlib.sha1(text.encode()).hexdigest()[:16]
    return compile_source(text, key, function)


@dataclass(frozen=True)
class KernelInputs:
    """What both fused kernels read of a dense cell table, as 3-D columns (zeros for z in 2D).

    Attributes:
        cols: sorted positions per axis. cells: sorted int32 cell coordinates per axis.
        active: int8 alive flags in sorted order. offsets: ``[O, 3]`` int32 cell offsets.
        shape: cells per axis. lengths: periodic box lengths (0 on open axes). periodic: per axis.
    """

    cols: list[Tensor]
    cells: list[Tensor]
    active: Tensor
    offsets: Tensor
    shape: list[int]
    lengths: list[float]
    periodic: list[bool]


def sorted_columns(values: Tensor, order: Tensor, dim: int) -> list[Tensor]:
    """Per-axis contiguous columns of ``values [.., D]`` in sorted order, padded to 3 with zeros."""
    rows = values.reshape(-1, dim).index_select(0, order)
    cols = [rows[:, a].contiguous() for a in range(dim)]
    return cols + [torch.zeros_like(cols[0]) for _ in range(3 - dim)]


def kernel_inputs(table, pos: Tensor) -> KernelInputs:
    """The kernels' view of ``table`` and the positions it was built from."""
    from .cells import SENTINEL_KEY  # noqa: PLC0415

    grid = table.grid
    dim = grid.dim
    device = pos.device
    cells = table.cells.to(torch.int32)
    ccols = [cells[:, a].contiguous() for a in range(dim)]
    ccols += [torch.zeros_like(ccols[0]) for _ in range(3 - dim)]
    offsets = grid.offsets(device)
    if dim == 2:
        offsets = torch.cat([offsets, torch.zeros(offsets.shape[0], 1, dtype=offsets.dtype, device=device)], 1)
    return KernelInputs(
        cols=sorted_columns(pos, table.order, dim),
        cells=ccols,
        active=(table.keys != SENTINEL_KEY).to(torch.int8),
        offsets=offsets.to(torch.int32).contiguous(),
        shape=list(grid.shape) + [1] * (3 - dim),
        lengths=[length if wraps else 0.0 for length, wraps in zip(grid.lengths, grid.periodic)] + [0.0] * (3 - dim),
        periodic=list(grid.periodic) + [False] * (3 - dim),
    )


LIST_BLOCK, LIST_TILE = 64, 8
"""Particles per program and candidates per inner step of the list kernel."""
SORT_ROWS_LIMIT = 1024
"""The longest neighbor row sorted (or copied) in registers; longer rows take a global sort, and a
one-pass list whose rows may be longer takes the two-pass path."""
ONE_PASS_BYTES = 2**31
"""The largest padded ``[M, K]`` buffer of a one-pass list (bytes); a larger guess takes two passes."""
ONE_PASS_SLACK = 8, 2**24
"""A one-pass buffer holds at most ``8 x`` the expected pairs ``+ 2**24`` slots: rows of uneven
length (a dense clump among sparse points) would make ``M x longest`` many times the list itself."""
_last_rows: dict[tuple, tuple[int, int]] = {}
"""``(longest row, total pairs)`` of the last list of the same shape (the next call's width and size)."""


def _launch(table, pos: Tensor, k: KernelInputs, radius: float, outputs: tuple, row_start, width: int,
            max_first: int | None, csr: bool, half: bool, block: int | None, mask: bool = True) -> None:
    block = block or LIST_BLOCK
    grid = table.grid
    num = table.num_particles
    if not num:
        return
    _list_kernels()[(triton.cdiv(num, block),)](
        *k.cols, *k.cells,
        table.world.to(torch.int32), k.active, table.order,
        table.start.to(torch.int32), table.end.to(torch.int32),
        k.offsets,
        *outputs, row_start,
        num, width, max_first or 0, float(radius * radius),
        *k.shape, grid.num_cells,
        *(float(v) for v in k.lengths),
        PX=k.periodic[0], PY=k.periodic[1], PZ=k.periodic[2], DIM=grid.dim, BLOCK=block, TILE=LIST_TILE,
        NUM_OFFSETS=k.offsets.shape[0], CSR=csr, HALF=half, MASK=mask,
    )


def neighbors_triton(table, pos: Tensor, radius: float, width: int, max_first: int | None, block: int | None = None):
    """``(index [M, K], mask [M, K], found [M])`` from the fused kernel; ``found`` counts every
    neighbor within the radius (it exceeds K where a list overflowed)."""
    num = table.num_particles
    device = pos.device
    k = kernel_inputs(table, pos)
    index = torch.arange(num, device=device)[:, None].repeat(1, width)
    mask = torch.zeros(num, width, dtype=torch.bool, device=device)
    found = torch.zeros(num, dtype=torch.int32, device=device)
    _launch(table, pos, k, radius, (index, mask, found), found, width, max_first, False, False, block)
    return index, mask, found


def expected_degree(table, radius: float, half: bool) -> float:
    """The mean number of neighbors per particle if the particles filled the table's grid uniformly
    (particles per cell times the ball's volume in cells; half of it for a half list)."""
    grid = table.grid
    per_cell = table.num_particles / max(1, table.num_worlds * grid.num_cells)
    cell_volume = math.prod(grid.cell_size)
    ball = math.pi * radius**2 if grid.dim == 2 else 4.0 / 3.0 * math.pi * radius**3
    return per_cell * ball / cell_volume / (2 if half else 1)


def _row_width(table, radius: float, half: bool, key: tuple) -> tuple[int, float]:
    """``(width, expected pairs)`` of a one-pass list: the longest row and the total of the last list
    of this shape, else the uniform expectation with room for Poisson fluctuations; a multiple of 8."""
    if key in _last_rows:
        longest, total = _last_rows[key]
    else:
        mean = expected_degree(table, radius, half)
        longest, total = 1.25 * mean + 4.0 * math.sqrt(mean) + 8.0, mean * table.num_particles
    return max(8, -(-math.ceil(longest) // 8) * 8), float(total)


def _copy_rows(src: Tensor, src_start: Tensor | None, width: int, dst: Tensor, dst_start: Tensor, counts: Tensor,
               longest: int, sort: bool) -> None:
    """Rows of ``counts`` values from ``src`` (padded rows of ``width`` if ``src_start`` is None) to
    ``dst`` at ``dst_start``, each sorted with ``sort``; rows of at most ``SORT_ROWS_LIMIT``."""
    num = counts.shape[0]
    k = max(16, 1 << (max(1, longest) - 1).bit_length())
    rows = max(1, 2048 // k)
    big = torch.iinfo(dst.dtype).max
    _list_kernels("copy_rows")[(triton.cdiv(num, rows),)](
        src, dst_start if src_start is None else src_start, dst, dst_start, counts, num, width,
        ROWS=rows, K=k, STRIDED=src_start is None, SORT=sort, BIG=big)


def pairs_triton(table, pos: Tensor, radius: float, half: bool, sort: bool = False, block: int | None = None,
                 dtype: torch.dtype = torch.int64) -> tuple[Tensor, Tensor]:
    """Every pair within ``radius`` in CSR form: ``(counts [M] int64, second [E] dtype)``, the
    neighbors of particle 0 first, then of particle 1, ... (a half list keeps ``first < second``);
    with ``sort`` each particle's neighbors ascend, else they come in cell order.

    One pass of the list kernel writes each particle's neighbors into a padded ``[M, K]`` buffer
    (K: the longest row of the last list of this shape, else a guess from the density) and counts
    them all; one host synchronization reads the total and the longest row; a copy kernel compacts
    the rows (sorting them in registers). Where a row overflowed K, the counts are exact anyway, and
    a second pass writes every row straight into its CSR slots (the two-pass path, also taken where
    the padded buffer would be too large): both paths give the same lists."""
    num = table.num_particles
    device = pos.device
    k = kernel_inputs(table, pos)
    found = torch.zeros(num, dtype=torch.int32, device=device)
    nothing = torch.zeros(1, dtype=torch.int64, device=device)
    key = (num, table.num_worlds, tuple(table.grid.shape), float(radius), half, device)
    width, expected = _row_width(table, radius, half, key)
    factor, slack = ONE_PASS_SLACK
    one_pass = (width <= SORT_ROWS_LIMIT and num * width * dtype.itemsize <= ONE_PASS_BYTES
                and num * width <= factor * expected + slack)
    padded = torch.empty(num, width, dtype=dtype, device=device) if one_pass else nothing
    _launch(table, pos, k, radius, (padded, nothing, found), found, width if one_pass else 0, None, False, half,
            block, mask=False)
    counts = found.to(torch.int64)
    row_start = torch.cumsum(counts, 0) - counts
    total, longest = (torch.stack([counts.sum(), counts.max()]).tolist() if num else (0, 0))
    _last_rows.pop(key, None)  # re-inserted last: the oldest entry goes first
    _last_rows[key] = (int(longest), int(total))
    if len(_last_rows) > 64:
        _last_rows.pop(next(iter(_last_rows)))
    second = torch.empty(total, dtype=dtype, device=device)
    if not total:
        return counts, second
    if one_pass and longest <= width:
        _copy_rows(padded, None, width, second, row_start, found, longest, sort)
        return counts, second
    del padded
    again = torch.zeros(num, dtype=torch.int32, device=device)
    _launch(table, pos, k, radius, (second, nothing, again), row_start, 2**31 - 1, None, True, half, block,
            mask=False)
    if sort:
        if longest <= SORT_ROWS_LIMIT:
            _copy_rows(second, row_start, 0, second, row_start, found, longest, True)
        else:  # rows too long for registers: one global sort of (first, second)
            first = torch.repeat_interleave(torch.arange(num, device=device), counts, output_size=total)
            second = second[torch.sort(first * num + second.to(torch.int64)).indices]
    return counts, second
