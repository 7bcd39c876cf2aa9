"""A fused Triton kernel for fixed-width neighbor lists (the CUDA fast path of the padded method).

Each program takes a block of particles in sorted (Morton) order and, for each of the 3^D cell
offsets, loops over the neighbor cell's run of the sorted order, testing distances in
registers and writing hits straight into the ``[M, K]`` lists: no ``[M, 3^D * cap]`` candidate
tensor exists. The neighbor order is the torch padded method's (cell offset, then sorted order
within the cell), so both give the same lists; ``find_neighbors(method="padded")`` is the
reference the GPU check compares against (and what CPU runs use).

Supported: dense cell tables, float32/float64, open and periodic axes, no cap or rdpe's
``"first"`` cap. Anything else falls back to the torch padded method.
"""

from __future__ import annotations

import hashlib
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
    NUM_OFFSETS: tl.constexpr, CSR: tl.constexpr, HALF: tl.constexpr,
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
    if CSR:
        base = tl.load(row_start_ptr + row, mask=valid, other=0)
    count = tl.zeros([BLOCK], dtype=tl.int32)
    candidates = tl.zeros([BLOCK], dtype=tl.int32)
    for o in range(NUM_OFFSETS):
        s, length = cell_run(o, off_ptr, cxq, cyq, czq, wq, live, start_ptr, end_ptr, nx, ny, nz, num_cells,
                             PX, PY, PZ, DIM)
        longest = tl.max(length)
        t = longest * 0
        while t < longest:  # (a while loop: Triton's interpreter cannot take a tensor range bound)
            ok = t < length
            j = s + t
            rx = tl.load(x_ptr + j, mask=ok, other=0.0) - xq
            ry = tl.load(y_ptr + j, mask=ok, other=0.0) - yq
            rz = tl.load(z_ptr + j, mask=ok, other=0.0) - zq
            MIN_IMAGE
            d2 = dx * dx + dy * dy
            if DIM == 3:
                d2 = d2 + dz * dz
            candidate = ok & (j != q)
            candidates += candidate.to(tl.int32)
            hit = candidate & (d2 < r2)
            if cap_first > 0:
                hit = hit & (candidates <= cap_first)
            if HALF:  # each unordered pair once: from the particle of smaller index
                hit = hit & (tl.load(order_ptr + j, mask=ok, other=0) > row)
            put = hit & (count < width)
            neighbor = tl.load(order_ptr + j, mask=put, other=0)
            if CSR:
                tl.store(out_index_ptr + base + count, neighbor, mask=put)
            else:
                tl.store(out_index_ptr + row.to(tl.int64) * width + count, neighbor, mask=put)
                tl.store(out_mask_ptr + row.to(tl.int64) * width + count, 1, mask=put)
            count += hit.to(tl.int32)
            t += 1
    tl.store(out_count_ptr + row, count, mask=valid)
"""


def _neighbor_kernel():
    """The list kernel, its minimum image generated from :func:`~rdpe_torch.spatial.geometry.minimum_image`."""
    from ..expr.triton import compile_source  # noqa: PLC0415
    from .geometry import minimum_image_code  # noqa: PLC0415

    lines = []
    for a in "xyz":
        lines += [f"if P{a.upper()}:", "    " + minimum_image_code(f"r{a}", f"l{a}", f"d{a}"), "else:", f"    d{a} = r{a}"]
    text = _NEIGHBOR_KERNEL.replace("MIN_IMAGE", "\n            ".join(lines))
    key = "neighbor_lists_" + hashlib.sha1(text.encode()).hexdigest()[:16]
    return compile_source(text, key, "neighbor_lists")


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


def _launch(table, pos: Tensor, k: KernelInputs, radius: float, outputs: tuple, row_start, width: int,
            max_first: int | None, csr: bool, half: bool, block: int) -> None:
    grid = table.grid
    num = table.num_particles
    if not num:
        return
    _neighbor_kernel()[(triton.cdiv(num, block),)](
        *k.cols, *k.cells,
        table.world.to(torch.int32), k.active, table.order,
        table.start.to(torch.int32), table.end.to(torch.int32),
        k.offsets,
        *outputs, row_start,
        num, width, max_first or 0, float(radius * radius),
        *k.shape, grid.num_cells,
        *(float(v) for v in k.lengths),
        PX=k.periodic[0], PY=k.periodic[1], PZ=k.periodic[2], DIM=grid.dim, BLOCK=block,
        NUM_OFFSETS=k.offsets.shape[0], CSR=csr, HALF=half,
    )


def neighbors_triton(table, pos: Tensor, radius: float, width: int, max_first: int | None, block: int = 64):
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


def pairs_triton(table, pos: Tensor, radius: float, half: bool, block: int = 64) -> tuple[Tensor, Tensor]:
    """Every pair within ``radius`` as flat ``(first, second)`` indices, grouped by ``first``
    ascending (CSR order; a half list keeps ``first < second``). Two passes of the list kernel: one
    counts each particle's neighbors, the other writes them straight into their slots of one
    ``[E]`` array (one host synchronization, for E)."""
    num = table.num_particles
    device = pos.device
    k = kernel_inputs(table, pos)
    found = torch.zeros(num, dtype=torch.int32, device=device)
    nothing = torch.zeros(1, dtype=torch.int64, device=device)
    _launch(table, pos, k, radius, (nothing, nothing, found), found, 0, None, False, half, block)
    counts = found.to(torch.int64)
    row_start = torch.cumsum(counts, 0) - counts
    total = int(counts.sum()) if num else 0
    second = torch.empty(total, dtype=torch.int64, device=device)
    again = torch.zeros(num, dtype=torch.int32, device=device)
    if total:
        _launch(table, pos, k, radius, (second, nothing, again), row_start, 2**31 - 1, None, True, half, block)
    first = torch.repeat_interleave(torch.arange(num, device=device), counts, output_size=total)
    return first, second
