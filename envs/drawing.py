"""Task objects (goals, shepherds, landmarks) drawn over rendered frames, in torch.

A :class:`~rdpe_envs.core.Shape` is a disc or a ring in scene coordinates; it is projected with
the frame's :class:`rdpe_torch.render.Renderer`, so it lands where the particles are drawn.
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor

from rdpe_torch.render import Renderer

from .core import Shape

RING_WIDTH = 1.5  # pixels


def draw_shapes(frames: Tensor, renderer: Renderer, shapes: Sequence[Shape]) -> Tensor:
    """``frames`` ``[B, H, W, 3]`` uint8 with every shape drawn on top (in order); 2D scenes draw
    the true disc, 3D scenes a disc of the projected radius at the projected center."""
    if not shapes:
        return frames
    b, h, w, _ = frames.shape
    device = frames.device
    rows = torch.arange(h, device=device, dtype=torch.float32)[:, None] + 0.5
    cols = torch.arange(w, device=device, dtype=torch.float32)[None, :] + 0.5
    out = frames.clone()
    # pixels per scene unit (the renderer fits the box's largest side into the frame)
    lo, hi = torch.tensor(renderer.lower), torch.tensor(renderer.upper)
    per_unit = min(h, w) / 2 * 0.95 / float((hi - lo).max() / 2)
    for shape in shapes:
        center = shape.center.to(device)
        if center.shape[0] != b:
            raise ValueError(f"shape center: expected {b} worlds, got {tuple(center.shape)}")
        pix, _, scale = renderer.project(center)  # [B, 2], [B]
        radius = torch.as_tensor(shape.radius, dtype=torch.float32, device=device).expand(b)
        r = (radius * per_unit * scale.to(torch.float32)).clamp(min=1.0)
        cx = pix[:, 0].to(torch.float32)[:, None, None]
        cy = pix[:, 1].to(torch.float32)[:, None, None]
        d = ((cols[None] - cx) ** 2 + (rows[None] - cy) ** 2).sqrt()  # [B, H, W]
        rr = r[:, None, None]
        hit = d <= rr if shape.filled else (d <= rr) & (d >= rr - RING_WIDTH)
        color = torch.tensor(shape.color, dtype=torch.uint8, device=device)
        out[hit] = color
    return out
