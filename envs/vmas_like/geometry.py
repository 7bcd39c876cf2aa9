"""VMAS's contact geometry and contact force (``vmas/simulator/physics.py`` and ``World``'s
constraint forces), restated from their definitions and vectorized: segments (a center, a
rotation in rad, a length), boxes (a center, a rotation, ``length`` along the rotation's x axis,
``width`` across; their outline is their four edges), points ``[..., 2]``. Used by
:class:`~rdpe_envs.vmas_like.physics.Physics` and :mod:`~rdpe_envs.vmas_like.lidar`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

LINE_MIN_DIST = 4 / 6e2
"""VMAS's thickness of lines and box outlines in contacts (scene units)."""


def _unit(angle: Tensor) -> Tensor:
    return torch.stack([angle.cos(), angle.sin()], -1)


def cross(a: Tensor, b: Tensor) -> Tensor:
    """z of the 2D cross product, ``[...]``."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def closest_point_on_line(center: Tensor, rot: Tensor, length: Tensor | float, point: Tensor) -> Tensor:
    """The point of the segment (``center``, direction ``rot``, ``length``) nearest ``point``."""
    axis = _unit(rot)
    along = ((center - point) * axis).sum(-1, keepdim=True)
    half = torch.as_tensor(length, dtype=center.dtype, device=center.device).expand(rot.shape)[..., None] / 2
    return center - along.sign() * torch.minimum(along.abs(), half) * axis


def box_edges(center: Tensor, rot: Tensor, length, width) -> tuple[Tensor, Tensor, Tensor]:
    """The box's four edges as lines ``[4, ...]``: centers, rotations, lengths (VMAS's order:
    the two ends of the length axis, then the two of the width axis)."""
    length = torch.as_tensor(length, dtype=center.dtype, device=center.device).expand(rot.shape)
    width = torch.as_tensor(width, dtype=center.dtype, device=center.device).expand(rot.shape)
    along, across = _unit(rot), _unit(rot + torch.pi / 2)
    centers = torch.stack([center + along * (length / 2)[..., None], center - along * (length / 2)[..., None],
                           center + across * (width / 2)[..., None], center - across * (width / 2)[..., None]])
    rots = torch.stack([rot + torch.pi / 2, rot + torch.pi / 2, rot, rot])
    lengths = torch.stack([width, width, length, length])
    return centers, rots, lengths


def _pick_nearest(pairs: Sequence[tuple[Tensor, Tensor]]) -> tuple[Tensor, Tensor]:
    """Of candidate point pairs, the one at the smallest distance (the first on ties)."""
    best_a, best_b = pairs[0]
    best = (best_a - best_b).norm(dim=-1)
    for a, b in pairs[1:]:
        d = (a - b).norm(dim=-1)
        closer = (d < best)[..., None]
        best_a, best_b, best = torch.where(closer, a, best_a), torch.where(closer, b, best_b), torch.minimum(d, best)
    return best_a, best_b


def closest_point_on_box(center: Tensor, rot: Tensor, length, width, point: Tensor) -> Tensor:
    """The point of the box's outline nearest ``point``."""
    centers, rots, lengths = box_edges(center, rot, length, width)
    candidates = closest_point_on_line(centers, rots, lengths, point.expand_as(centers))
    return _pick_nearest([(point.expand_as(c), c) for c in candidates.unbind(0)])[1]


def inner_point_of_box(outside: Tensor, surface: Tensor, center: Tensor) -> tuple[Tensor, Tensor]:
    """VMAS's contact point inside a solid box: ``surface`` moved along ``surface - outside`` by
    the projection of ``center - surface`` on it; returns the point and that depth ``|x|``."""
    v = surface - outside
    norm = v.norm(dim=-1, keepdim=True)
    flat = norm == 0
    norm = torch.where(flat, 1.0, norm)  # unused there: no NaN gradient
    depth = (v * (center - surface)).sum(-1, keepdim=True) / norm
    step = v / norm * depth
    step = torch.where(flat, surface, step)  # VMAS's value where the point lies on the outline
    depth = torch.where(flat, 0.0, depth)
    return surface + step, depth[..., 0].abs()


def closest_points_line_line(pos_a, rot_a, len_a, pos_b, rot_b, len_b) -> tuple[Tensor, Tensor]:
    """The closest points of two segments (on a, on b); the crossing point when they cross."""
    ua, ub = _unit(rot_a) * (len_a / 2)[..., None], _unit(rot_b) * (len_b / 2)[..., None]
    a1, a2, b1, b2 = pos_a + ua, pos_a - ua, pos_b + ub, pos_b - ub
    r, s = a2 - a1, b2 - b1
    rxs = cross(r, s)
    parallel = rxs == 0
    rxs = torch.where(parallel, 1.0, rxs)  # parallel segments never cross: no inf (nor NaN gradient)
    u, t = cross(b1 - a1, r) / rxs, cross(b1 - a1, s) / rxs
    crosses = ~parallel & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    point = a1 + t[..., None] * r
    on_b1 = closest_point_on_line(pos_b, rot_b, len_b, a1)
    on_b2 = closest_point_on_line(pos_b, rot_b, len_b, a2)
    on_a1 = closest_point_on_line(pos_a, rot_a, len_a, b1)
    on_a2 = closest_point_on_line(pos_a, rot_a, len_a, b2)
    pa, pb = _pick_nearest([(a1, on_b1), (a2, on_b2), (on_a1, b1), (on_a2, b2)])
    crosses = crosses[..., None]
    return torch.where(crosses, point, pa), torch.where(crosses, point, pb)


def closest_points_box_line(box_pos, box_rot, length, width, line_pos, line_rot, line_len) -> tuple[Tensor, Tensor]:
    """The closest points of a box's outline and a segment (on the box, on the line)."""
    centers, rots, lengths = box_edges(box_pos, box_rot, length, width)
    pb, pl = closest_points_line_line(centers, rots, lengths, line_pos.expand_as(centers), line_rot.expand_as(rots),
                                      torch.as_tensor(line_len, dtype=box_pos.dtype).expand_as(lengths))
    return _pick_nearest(list(zip(pb.unbind(0), pl.unbind(0))))


def closest_points_box_box(pos_a, rot_a, len_a, wid_a, pos_b, rot_b, len_b, wid_b) -> tuple[Tensor, Tensor]:
    """The closest points of two boxes' outlines (on a, on b): VMAS's candidates, each edge of a
    against b's outline, then each edge of b against a's, the nearest pair (the first on ties)."""
    edges_a, edges_b = box_edges(pos_a, rot_a, len_a, wid_a), box_edges(pos_b, rot_b, len_b, wid_b)
    pairs = []
    for c, r, n in zip(*edges_a):
        on_b, on_a = closest_points_box_line(pos_b, rot_b, len_b, wid_b, c, r, n)
        pairs.append((on_a, on_b))
    for c, r, n in zip(*edges_b):
        on_a, on_b = closest_points_box_line(pos_a, rot_a, len_a, wid_a, c, r, n)
        pairs.append((on_a, on_b))
    return _pick_nearest(pairs)


def contact_force(pos_a: Tensor, pos_b: Tensor, dist_min: Tensor, strength: float, margin: float,
                  attractive: bool = False) -> Tensor:
    """VMAS's penetration force on a (``-F`` on b), ``[..., 2]``: ``strength * n * k *
    softplus((d_min - d) / k)`` for ``1e-6 <= d <= d_min`` (repulsive), else 0."""
    delta = pos_a - pos_b
    dist = delta.norm(dim=-1)
    sign = -1.0 if attractive else 1.0
    penetration = torch.logaddexp(torch.zeros((), dtype=delta.dtype, device=delta.device),
                                  (dist_min - dist) * sign / margin) * margin
    force = sign * strength * delta / torch.where(dist > 0, dist, 1e-8)[..., None] * penetration[..., None]
    off = (dist < 1e-6) | ((dist < dist_min) if attractive else (dist > dist_min))
    return torch.where(off[..., None], 0.0, force)
