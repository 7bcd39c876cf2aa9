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

import torch
from torch import Tensor

try:  # Triton is optional: present on CUDA machines with torch, absent on CPU-only installs
    import triton
    import triton.language as tl
except ImportError:  # pragma: no cover - exercised where Triton is missing
    triton = None
    tl = None


def available(device: torch.device) -> bool:
    """Whether the fused kernel can run on ``device``."""
    return triton is not None and device.type == "cuda"


if triton is not None:

    @triton.jit
    def _neighbor_kernel(
        x_ptr, y_ptr, z_ptr,  # sorted positions per axis (z unused in 2D)
        cx_ptr, cy_ptr, cz_ptr,  # sorted cell coordinates (int32)
        world_ptr, active_ptr, order_ptr,  # sorted world ids, alive flags, sorted -> flat index
        start_ptr, end_ptr,  # dense table (int32) over world * num_cells + linear cell
        off_ptr,  # [O, 3] int32 cell offsets
        out_index_ptr, out_mask_ptr, out_count_ptr,  # [M, K] int64, [M, K] bool, [M] int32
        num, width, cap_first, r2,
        nx, ny, nz, num_cells,
        lx, ly, lz,  # periodic lengths (0 on open axes)
        PX: tl.constexpr, PY: tl.constexpr, PZ: tl.constexpr, DIM: tl.constexpr, BLOCK: tl.constexpr,
        NUM_OFFSETS: tl.constexpr,
    ):
        pid = tl.program_id(0)
        q = pid * BLOCK + tl.arange(0, BLOCK)
        valid = q < num
        xq = tl.load(x_ptr + q, mask=valid, other=0.0)
        yq = tl.load(y_ptr + q, mask=valid, other=0.0)
        cxq = tl.load(cx_ptr + q, mask=valid, other=0)
        cyq = tl.load(cy_ptr + q, mask=valid, other=0)
        if DIM == 3:
            zq = tl.load(z_ptr + q, mask=valid, other=0.0)
            czq = tl.load(cz_ptr + q, mask=valid, other=0)
        wq = tl.load(world_ptr + q, mask=valid, other=0)
        live = (tl.load(active_ptr + q, mask=valid, other=0) != 0) & valid
        row = tl.load(order_ptr + q, mask=valid, other=0)
        count = tl.zeros([BLOCK], dtype=tl.int32)
        candidates = tl.zeros([BLOCK], dtype=tl.int32)
        for o in range(NUM_OFFSETS):
            ox = tl.load(off_ptr + o * 3)
            oy = tl.load(off_ptr + o * 3 + 1)
            cxn = cxq + ox
            cyn = cyq + oy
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
                oz = tl.load(off_ptr + o * 3 + 2)
                czn = czq + oz
                if PZ:
                    czn = (czn + nz) % nz
                else:
                    inside = inside & (czn >= 0) & (czn < nz)
                lin = lin + nx * ny * czn
            slot = wq * num_cells + lin
            s = tl.load(start_ptr + slot, mask=inside, other=0)
            e = tl.load(end_ptr + slot, mask=inside, other=0)
            length = tl.where(inside, e - s, 0)
            longest = tl.max(length)
            for t in range(0, longest):
                ok = t < length
                j = s + t
                xj = tl.load(x_ptr + j, mask=ok, other=0.0)
                yj = tl.load(y_ptr + j, mask=ok, other=0.0)
                dx = xj - xq
                dy = yj - yq
                if PX:
                    dx = dx - lx * tl.floor(dx / lx + 0.5)
                if PY:
                    dy = dy - ly * tl.floor(dy / ly + 0.5)
                d2 = dx * dx + dy * dy
                if DIM == 3:
                    zj = tl.load(z_ptr + j, mask=ok, other=0.0)
                    dz = zj - zq
                    if PZ:
                        dz = dz - lz * tl.floor(dz / lz + 0.5)
                    d2 = d2 + dz * dz
                candidate = ok & (j != q)
                candidates += candidate.to(tl.int32)
                hit = candidate & (d2 < r2)
                if cap_first > 0:
                    hit = hit & (candidates <= cap_first)
                put = hit & (count < width)
                target = order_ptr + j
                neighbor = tl.load(target, mask=put, other=0)
                tl.store(out_index_ptr + row.to(tl.int64) * width + count, neighbor, mask=put)
                tl.store(out_mask_ptr + row.to(tl.int64) * width + count, 1, mask=put)
                count += hit.to(tl.int32)
        tl.store(out_count_ptr + row, count, mask=valid)


def neighbors_triton(table, pos: Tensor, radius: float, width: int, max_first: int | None, block: int = 64):
    """``(index [M, K], mask [M, K], found [M])`` from the fused kernel; ``found`` counts every
    neighbor within the radius (it exceeds K where a list overflowed)."""
    grid = table.grid
    num = table.num_particles
    device = pos.device
    dim = grid.dim
    order = table.order
    flat = pos.reshape(-1, dim)
    sorted_pos = flat.index_select(0, order)
    cols = [sorted_pos[:, a].contiguous() for a in range(dim)]
    cells = table.cells.to(torch.int32)
    ccols = [cells[:, a].contiguous() for a in range(dim)]
    if dim == 2:
        cols.append(cols[0])
        ccols.append(ccols[0])
    from .cells import SENTINEL_KEY  # noqa: PLC0415

    active = (table.keys != SENTINEL_KEY).to(torch.int8)
    offsets = grid.offsets(device)
    if dim == 2:
        offsets = torch.cat([offsets, torch.zeros(offsets.shape[0], 1, dtype=offsets.dtype, device=device)], 1)
    offsets = offsets.to(torch.int32).contiguous()
    index = torch.arange(num, device=device)[:, None].repeat(1, width)
    mask = torch.zeros(num, width, dtype=torch.bool, device=device)
    found = torch.zeros(num, dtype=torch.int32, device=device)
    shape = list(grid.shape) + [1] * (3 - dim)
    lengths = [length if wraps else 0.0 for length, wraps in zip(grid.lengths, grid.periodic)] + [0.0] * (3 - dim)
    periodic = list(grid.periodic) + [False] * (3 - dim)
    if num:
        _neighbor_kernel[(triton.cdiv(num, block),)](
            cols[0], cols[1], cols[2], ccols[0], ccols[1], ccols[2],
            table.world.to(torch.int32), active, order,
            table.start.to(torch.int32), table.end.to(torch.int32),
            offsets,
            index, mask, found,
            num, width, max_first or 0, float(radius * radius),
            shape[0], shape[1], shape[2], grid.num_cells,
            float(lengths[0]), float(lengths[1]), float(lengths[2]),
            PX=periodic[0], PY=periodic[1], PZ=periodic[2], DIM=dim, BLOCK=block, NUM_OFFSETS=offsets.shape[0],
        )
    return index, mask, found
