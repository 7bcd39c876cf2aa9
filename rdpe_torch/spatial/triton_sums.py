"""A fused Triton kernel for the neighbor sums of the boids rules (the CUDA fast path of the step).

Per particle, one pass over the 3^D cell runs around it accumulates, in registers, only the
sums the scene's rules need, each within its own radius (a number or one per world):

* ``separation``: ``sum(u_ij (R - d) / R)`` over ``1e-4 < d < R`` (Separate; the rule negates it);
* ``cohesion``: ``sum(x_j - x_i)`` and the count, over ``d < R`` (Cohere);
* ``alignment``: ``sum(v_j)`` and the count, over ``d < R`` (Align);
* ``collision``: ``sum(-u_ij max(0, (v_j - v_i) . -u_ij))`` and ``sum(-u_ij (R - d))`` over ``1e-4 < d < R`` (Collide);
* ``count``: neighbors within R.

No neighbor list and no candidate tensor exist. The rules apply the same formulas to these sums
as their torch path applies to the padded lists (:mod:`rdpe_torch.rules.flocking`,
:mod:`rdpe_torch.rules.interactions`), which is the reference the GPU checks compare against.
Sums run in a different order than the padded reduction, so results agree to float rounding.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .triton_neighbors import kernel_inputs, sorted_columns, tl, triton

KINDS = ("separation", "cohesion", "alignment", "collision", "count")


if triton is not None:
    from .triton_neighbors import cell_run, min_image

    @triton.jit
    def _sums_kernel(
        x_ptr, y_ptr, z_ptr, vx_ptr, vy_ptr, vz_ptr,  # sorted positions and velocities per axis
        cx_ptr, cy_ptr, cz_ptr, world_ptr, active_ptr, order_ptr,
        start_ptr, end_ptr, off_ptr,
        r2_ptr,  # [5, B] squared radius of each kind, per world (0 where unused)
        out_ptr,  # [M, 16] float32: sep(3) coh(3) cnt_coh ali(3) cnt_ali imp(3) ... see OUT_* below
        num, num_worlds,
        nx, ny, nz, num_cells, lx, ly, lz,
        PX: tl.constexpr, PY: tl.constexpr, PZ: tl.constexpr, DIM: tl.constexpr, BLOCK: tl.constexpr,
        NUM_OFFSETS: tl.constexpr, SEP: tl.constexpr, COH: tl.constexpr, ALI: tl.constexpr, COL: tl.constexpr,
        CNT: tl.constexpr,
    ):
        pid = tl.program_id(0)
        q = pid * BLOCK + tl.arange(0, BLOCK)
        valid = q < num
        xq = tl.load(x_ptr + q, mask=valid, other=0.0)
        yq = tl.load(y_ptr + q, mask=valid, other=0.0)
        zq = tl.load(z_ptr + q, mask=valid, other=0.0)
        vxq = tl.load(vx_ptr + q, mask=valid, other=0.0)
        vyq = tl.load(vy_ptr + q, mask=valid, other=0.0)
        vzq = tl.load(vz_ptr + q, mask=valid, other=0.0)
        cxq = tl.load(cx_ptr + q, mask=valid, other=0)
        cyq = tl.load(cy_ptr + q, mask=valid, other=0)
        czq = tl.load(cz_ptr + q, mask=valid, other=0)
        wq = tl.load(world_ptr + q, mask=valid, other=0)
        live = (tl.load(active_ptr + q, mask=valid, other=0) != 0) & valid
        rs2 = tl.load(r2_ptr + 0 * num_worlds + wq, mask=valid, other=0.0)
        rc2 = tl.load(r2_ptr + 1 * num_worlds + wq, mask=valid, other=0.0)
        ra2 = tl.load(r2_ptr + 2 * num_worlds + wq, mask=valid, other=0.0)
        rk2 = tl.load(r2_ptr + 3 * num_worlds + wq, mask=valid, other=0.0)
        rn2 = tl.load(r2_ptr + 4 * num_worlds + wq, mask=valid, other=0.0)
        rs = tl.sqrt(rs2)
        rk = tl.sqrt(rk2)
        zero = tl.zeros([BLOCK], dtype=tl.float32)
        sx, sy, sz = zero, zero, zero
        hx, hy, hz, hn = zero, zero, zero, zero
        ax, ay, az, an = zero, zero, zero, zero
        ix, iy, iz, ox, oy, oz = zero, zero, zero, zero, zero, zero
        nn = zero
        for o in range(NUM_OFFSETS):
            s, length = cell_run(o, off_ptr, cxq, cyq, czq, wq, live, start_ptr, end_ptr, nx, ny, nz, num_cells,
                                 PX, PY, PZ, DIM)
            longest = tl.max(length)
            for t in range(0, longest):
                ok = (t < length)
                j = s + t
                ok = ok & (j != q)
                dx = min_image(tl.load(x_ptr + j, mask=ok, other=0.0) - xq, lx, PX)
                dy = min_image(tl.load(y_ptr + j, mask=ok, other=0.0) - yq, ly, PY)
                d2 = dx * dx + dy * dy
                if DIM == 3:
                    dz = min_image(tl.load(z_ptr + j, mask=ok, other=0.0) - zq, lz, PZ)
                    d2 = d2 + dz * dz
                else:
                    dz = zero
                apart = d2 > 1e-24
                d = tl.sqrt(tl.where(apart, d2, 1.0))
                ux = tl.where(apart, dx / d, 0.0)
                uy = tl.where(apart, dy / d, 0.0)
                uz = tl.where(apart, dz / d, 0.0)
                d = tl.where(apart, d, 0.0)
                if SEP:
                    w = tl.where(ok & (d2 < rs2) & (d > 1e-4), (rs - d) / rs, 0.0)
                    sx += ux * w
                    sy += uy * w
                    sz += uz * w
                if COH:
                    m = tl.where(ok & (d2 < rc2), 1.0, 0.0)
                    hx += dx * m
                    hy += dy * m
                    hz += dz * m
                    hn += m
                if ALI | COL:
                    vxj = tl.load(vx_ptr + j, mask=ok, other=0.0)
                    vyj = tl.load(vy_ptr + j, mask=ok, other=0.0)
                    vzj = tl.load(vz_ptr + j, mask=ok, other=0.0)
                if ALI:
                    m = tl.where(ok & (d2 < ra2), 1.0, 0.0)
                    ax += vxj * m
                    ay += vyj * m
                    az += vzj * m
                    an += m
                if COL:
                    m = tl.where(ok & (d2 < rk2) & (d > 1e-4), 1.0, 0.0)
                    approach = -((vxj - vxq) * ux + (vyj - vyq) * uy + (vzj - vzq) * uz)
                    push = tl.maximum(approach, 0.0) * m
                    ix -= ux * push
                    iy -= uy * push
                    iz -= uz * push
                    gap = (rk - d) * m
                    ox -= ux * gap
                    oy -= uy * gap
                    oz -= uz * gap
                if CNT:
                    nn += tl.where(ok & (d2 < rn2), 1.0, 0.0)
        row = tl.load(order_ptr + q, mask=valid, other=0).to(tl.int64) * 18
        tl.store(out_ptr + row + 0, sx, mask=valid)
        tl.store(out_ptr + row + 1, sy, mask=valid)
        tl.store(out_ptr + row + 2, sz, mask=valid)
        tl.store(out_ptr + row + 3, hx, mask=valid)
        tl.store(out_ptr + row + 4, hy, mask=valid)
        tl.store(out_ptr + row + 5, hz, mask=valid)
        tl.store(out_ptr + row + 6, hn, mask=valid)
        tl.store(out_ptr + row + 7, ax, mask=valid)
        tl.store(out_ptr + row + 8, ay, mask=valid)
        tl.store(out_ptr + row + 9, az, mask=valid)
        tl.store(out_ptr + row + 10, an, mask=valid)
        tl.store(out_ptr + row + 11, ix, mask=valid)
        tl.store(out_ptr + row + 12, iy, mask=valid)
        tl.store(out_ptr + row + 13, iz, mask=valid)
        tl.store(out_ptr + row + 14, ox, mask=valid)
        tl.store(out_ptr + row + 15, oy, mask=valid)
        tl.store(out_ptr + row + 16, oz, mask=valid)
        tl.store(out_ptr + row + 17, nn, mask=valid)


def neighbor_sums(table, pos: Tensor, vel: Tensor, radii: dict[str, Tensor], block: int = 64) -> dict[str, Tensor]:
    """The per-particle sums ``{kind: [B, N, ...]}`` for the kinds in ``radii`` (``[B]`` each).

    Vector sums are ``[B, N, D]``, counts ``[B, N]``; ``"collision"`` gives
    ``(impulse_direction_sum, overlap_sum)``.
    """
    grid = table.grid
    b, n, dim = pos.shape
    num = b * n
    device = pos.device
    k = kernel_inputs(table, pos)
    vcols = sorted_columns(vel, table.order, dim)
    r2 = torch.zeros(len(KINDS), b, dtype=torch.float32, device=device)
    for i, kind in enumerate(KINDS):
        if kind in radii:
            r2[i] = (radii[kind].to(torch.float32) ** 2).expand(b)
    out = torch.zeros(num, 18, dtype=torch.float32, device=device)
    if num:
        _sums_kernel[(triton.cdiv(num, block),)](
            *k.cols, *vcols,
            *k.cells, table.world.to(torch.int32), k.active,
            table.order, table.start.to(torch.int32), table.end.to(torch.int32), k.offsets,
            r2, out, num, b,
            *k.shape, grid.num_cells,
            *(float(v) for v in k.lengths),
            PX=k.periodic[0], PY=k.periodic[1], PZ=k.periodic[2], DIM=dim, BLOCK=block, NUM_OFFSETS=k.offsets.shape[0],
            SEP="separation" in radii, COH="cohesion" in radii, ALI="alignment" in radii,
            COL="collision" in radii, CNT="count" in radii,
        )
    out = out.reshape(b, n, 18).to(pos.dtype)
    result: dict[str, Tensor] = {}
    if "separation" in radii:
        result["separation"] = out[..., 0:dim]
    if "cohesion" in radii:
        result["cohesion"] = (out[..., 3:3 + dim], out[..., 6])
    if "alignment" in radii:
        result["alignment"] = (out[..., 7:7 + dim], out[..., 10])
    if "collision" in radii:
        result["collision"] = (out[..., 11:11 + dim], out[..., 14:14 + dim])
    if "count" in radii:
        result["count"] = out[..., 17]
    return result
