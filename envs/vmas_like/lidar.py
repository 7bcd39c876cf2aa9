"""VMAS's LIDAR (``vmas/simulator/sensors.py`` ``Lidar`` and ``World.cast_rays``): rays from an
agent's center against spheres, boxes and lines, restated and batched over observers, targets
and rays."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from .geometry import _unit, cross
from .physics import BOX, SPHERE, BodyState, Physics


def _to_frame(v: Tensor, rot: Tensor) -> Tensor:
    """``v`` rotated by ``-rot`` (into a body's frame)."""
    c, sn = rot.cos(), rot.sin()
    return torch.stack([v[..., 0] * c + v[..., 1] * sn, -v[..., 0] * sn + v[..., 1] * c], -1)


def ray_angles(n_rays: int, device=None, dtype=torch.float32, start: float = 0.0) -> Tensor:
    """VMAS's ``Lidar`` angles over a full turn: ``n_rays`` evenly from ``start`` (rad; the end excluded)."""
    return torch.linspace(start, start + 2 * torch.pi, n_rays + 1, device=device, dtype=dtype)[:n_rays]


def cast_rays(physics: Physics, s: BodyState, observers: Sequence[int], targets: Sequence[int], n_rays: int,
              max_range: float, start: float = 0.0) -> Tensor:
    """``[B, M, n_rays]`` distance along each ray (angles :func:`ray_angles` plus the observer's
    rotation) from each observer's center to the first sphere, box or line of ``targets`` it hits
    (an observer never sees itself), ``max_range`` where none is hit (VMAS's ``World.cast_rays``:
    spheres in front of the ray's origin, boxes by the slab method with the hit point in front,
    lines within their segment and in front)."""
    obs = physics.index(observers)
    origin = s.pos[:, obs]  # [B, M, 2]
    angles = ray_angles(n_rays, s.pos.device, s.pos.dtype, start)[None, None] + s.rot[:, obs, None]  # [B, M, R]
    dirs = _unit(angles)  # [B, M, R, 2]
    b, m = origin.shape[:2]
    best = torch.full((b, m, n_rays), float(max_range), dtype=s.pos.dtype, device=s.pos.device)
    by_kind: dict[str, list[int]] = {}
    for t in targets:
        by_kind.setdefault(physics.bodies[t].shape, []).append(t)
    for kind, idx in by_kind.items():
        it = physics.index(idx)
        center = s.pos[:, it][:, None, :, None]  # [B, 1, T, 1, 2]
        o, d = origin[:, :, None, None], dirs[:, :, None]  # [B, M, 1, 1, 2], [B, M, 1, R, 2]
        rel = center - o  # [B, M, T, 1, 2]
        if kind == SPHERE:
            # the foot of the center on the ray's line, reached from the ray's midpoint (VMAS's
            # order of operations: a tangent ray's hit is decided at rounding level)
            radius = physics.radius[it][None, None, :, None]
            mid = o + d * (max_range / 2)
            along = ((mid - center) * d).sum(-1, keepdim=True)
            foot = mid - along.sign() * along.abs() * d  # [B, M, T, R, 2]
            off = (center - foot).norm(dim=-1)
            chord2 = radius ** 2 - off ** 2
            half_chord = torch.sqrt(torch.where(chord2 > 0, chord2, 1e-8))
            ahead = (rel * d).sum(-1) > 0
            dist = (foot - o).norm(dim=-1) - half_chord
            dist = torch.where((off < radius) & ahead, dist, max_range)
        elif kind == BOX:
            rot = s.rot[:, it][:, None, :, None]  # [B, 1, T, 1]
            p, q = _to_frame(-rel, rot), _to_frame(d, rot)  # origin and direction in the box's frame
            hl = (physics.length[it] / 2)[None, None, :, None]
            hw = (physics.width[it] / 2)[None, None, :, None]
            tx1, tx2 = (-hl - p[..., 0]) / q[..., 0], (hl - p[..., 0]) / q[..., 0]
            ty1, ty2 = (-hw - p[..., 1]) / q[..., 1], (hw - p[..., 1]) / q[..., 1]
            tmin = torch.maximum(torch.minimum(tx1, tx2), torch.minimum(ty1, ty2))
            tmax = torch.minimum(torch.maximum(tx1, tx2), torch.maximum(ty1, ty2))
            dist = torch.where((tmax >= tmin) & (tmin > 0), tmin, max_range)
        else:  # LINE
            rot = s.rot[:, it][:, None, :, None]
            r = _unit(rot) * physics.length[it][None, None, :, None, None]
            rxs = cross(r, d)
            qp = -rel
            t = cross(qp, d / rxs[..., None])
            u = cross(qp, r / rxs[..., None])
            dist = (u[..., None] * d).norm(dim=-1)
            dist = torch.where((rxs == 0) | (t > 0.5) | (t < -0.5) | (u < 0), max_range, dist)
        own = (it[None, :] == obs[:, None])[None, :, :, None]  # [1, M, T, 1]
        dist = torch.where(own, max_range, dist)
        best = torch.minimum(best, dist.min(2).values)
    return best
