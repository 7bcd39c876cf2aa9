"""A pure-torch renderer: particles splatted as discs into ``[B, H, W, 3]`` uint8 images.

No display and no GL: screen positions come from an orthographic view (2D) or a rotated
orthographic or perspective view (3D); every particle covers the pixels of a disc; a z-buffer
(one deterministic ``scatter_reduce(amax)`` over packed depth-and-index keys) keeps the nearest
particle of each pixel, so the image does not depend on write order. Runs on CPU and CUDA,
batched over worlds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, Sequence

import torch
from torch import Tensor

from .constants import constant

from .progress import progress_bar
from .state import ParticleState

# A qualitative palette for types (tab10) and control points of a perceptual colormap (viridis).
TYPE_PALETTE = torch.tensor(
    [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189],
     [140, 86, 75], [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207]],
    dtype=torch.uint8,
)
VIRIDIS = torch.tensor(
    [[68, 1, 84], [72, 40, 120], [62, 74, 137], [49, 104, 142], [38, 130, 142],
     [31, 158, 137], [53, 183, 121], [109, 205, 89], [180, 222, 44], [253, 231, 37]],
    dtype=torch.float32,
)


BLENDS = ("opaque", "additive")
"""The renderer's blend modes (see :class:`Renderer`)."""


def colormap(values: Tensor) -> Tensor:
    """Viridis colors ``[..., 3]`` uint8 of values in [0, 1] (clamped)."""
    t = values.clamp(0, 1) * (len(VIRIDIS) - 1)
    lo = t.floor().long().clamp(max=len(VIRIDIS) - 2)
    frac = (t - lo)[..., None]
    cmap = VIRIDIS.to(values.device)
    return (cmap[lo] * (1 - frac) + cmap[lo + 1] * frac).round().to(torch.uint8)


_TABLES: dict[str, Tensor] = {}


def colormap_table(values: Tensor) -> Tensor:
    """:func:`colormap` through a 256-entry table: each value is rounded to the nearest of 256
    levels (colours within one table step, at most 3 of 255 per channel, of the interpolated
    ones; NaN reads as 0), about twice as fast."""
    key = str(values.device)
    table = _TABLES.get(key)
    if table is None:
        table = _TABLES[key] = colormap(torch.linspace(0, 1, 256, device=values.device))
    index = (values * 255).nan_to_num_(nan=0.0).clamp_(0, 255).round_().long()
    return table[index]


def _rotation(azimuth: float, elevation: float) -> Tensor:
    """World -> camera rotation (float64 [3, 3]): turn about +y by azimuth, then tilt by elevation."""
    a, e = math.radians(azimuth), math.radians(elevation)
    yaw = torch.tensor([[math.cos(a), 0, -math.sin(a)], [0, 1, 0], [math.sin(a), 0, math.cos(a)]], dtype=torch.float64)
    pitch = torch.tensor([[1, 0, 0], [0, math.cos(e), -math.sin(e)], [0, math.sin(e), math.cos(e)]], dtype=torch.float64)
    return pitch @ yaw


@dataclass
class Renderer:
    """Draw particles of a box ``[lower, upper]`` into images.

    Args:
        lower, upper: the box corners (scene units), per axis.
        size: ``(height, width)`` in pixels.
        radius: disc radius in pixels (at the box center's depth in perspective).
        color_by: ``"type"`` (palette), ``"speed"`` (colormap over ``[0, value_range[1]]``),
            ``"color"`` (the scene's RGBA ``color`` channel, values in [0, 1], alpha blended
            over the background: see :mod:`rdpe_torch.rules.looks`), a user channel name
            (colormap over ``value_range``), or ``None`` (``color``).
        scale_by: a float channel that multiplies each particle's disc radius (default
            ``"scale"`` where the state has one; 0 or less: not drawn), or None.
        value_range: ``(low, high)`` for the colormap; None = a robust range: the 1st to 99th
            percentile of the frame, its top smoothed over the frames of a recording.
        color: RGB of every particle when ``color_by`` is None.
        background, box_color: RGB; ``box_color=None`` draws no outline.
        projection: 3D only, ``"orthographic"`` or ``"perspective"``.
        azimuth, elevation: 3D view angles in degrees.
        field_grid: a :class:`~rdpe_torch.fields.FieldGrid` to draw under the particles (use
            :meth:`for_scene` with ``field=name``). 2D: the field itself. 3D: its mean along z,
            drawn as an x-y backdrop (meant for the front view, ``azimuth = elevation = 0``).
        field_component, field_range: which component, and the colormap range (None: each frame's).
        trails: positions per trail (0: none): each call is taken as the next frame of a sequence
            (as :func:`record` makes), and the last ``trails`` positions of each of the first
            ``trail_limit`` particles are drawn as fading lines under the particles;
            :meth:`reset_trails` forgets them.
        bonds: draw the scene's bonds as lines (the rules in ``bond_rules``, which
            :meth:`for_scene` fills with the simulation's rules; see
            :func:`rdpe_torch.visuals.bond_pairs`), in the mean colour of their two ends.
        legend: draw the colouring's legend in the top-left corner (type swatches with their
            numbers, or the colormap bar with its low and high values).
        fast_colors: colour scales through :func:`colormap_table` (256 levels; the live viewer).
        blend: ``"opaque"`` (the z-buffer: the nearest particle's colour wins each pixel) or
            ``"additive"`` (glow: each pixel is the background, lines included, plus the sum of the
            colours of every particle covering it, clipped to 255 per channel; integer sums, so
            deterministic on every device and independent of the drawing order).

    ``color_by="index"`` colours particle ``i`` with palette entry ``i mod 10`` (agents).
    """

    lower: Sequence[float]
    upper: Sequence[float]
    size: tuple[int, int] = (256, 256)
    radius: float = 1.5
    color_by: str | None = "speed"
    scale_by: str | None = "scale"
    value_range: tuple[float, float] | None = None
    color: tuple[int, int, int] = (230, 230, 230)
    background: tuple[int, int, int] = (12, 12, 20)
    box_color: tuple[int, int, int] | None = (90, 90, 110)
    projection: Literal["orthographic", "perspective"] = "perspective"
    azimuth: float = 30.0
    elevation: float = 20.0
    field_grid: object = None
    field_component: int = 0
    field_range: tuple[float, float] | None = None
    trails: int = 0
    trail_limit: int = 5000
    bonds: bool = True
    bond_rules: tuple = ()
    legend: bool = False
    blend: Literal["opaque", "additive"] = "opaque"
    fast_colors: bool = False
    _cache: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self.lower = tuple(float(v) for v in self.lower)
        self.upper = tuple(float(v) for v in self.upper)
        if len(self.lower) not in (2, 3) or len(self.upper) != len(self.lower):
            raise ValueError(f"lower/upper: expected 2 or 3 values each, got {self.lower} and {self.upper}")
        if not all(h > l for l, h in zip(self.lower, self.upper)):
            raise ValueError(f"upper: expected upper > lower on every axis, got {self.lower} and {self.upper}")
        h, w = self.size
        if not (isinstance(h, int) and isinstance(w, int) and h >= 8 and w >= 8):
            raise ValueError(f"size: expected (height, width) of at least 8 pixels, got {self.size}")
        if not self.radius > 0:
            raise ValueError(f"radius: expected a positive number of pixels, got {self.radius}")
        if isinstance(self.trails, bool) or not (isinstance(self.trails, int) and (self.trails == 0 or self.trails >= 2)):
            raise ValueError(f"trails: expected 0 (none) or an int >= 2 positions per trail, got {self.trails!r}")
        self.bond_rules = tuple(self.bond_rules)
        if self.blend not in BLENDS:
            raise ValueError(f"blend: expected one of {BLENDS}, got {self.blend!r}")
        if self.projection not in ("orthographic", "perspective"):
            raise ValueError(f"projection: expected 'orthographic' or 'perspective', got {self.projection!r}")

    @property
    def dim(self) -> int:
        return len(self.lower)

    # ------------------------------------------------------------------ geometry
    def project(self, pos: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Pixel coordinates ``(col, row)`` ``[..., 2]``, depth ``[...]`` (larger = nearer) and a
        per-point scale of the disc radius, for positions ``[..., D]``."""
        h, w = self.size
        lo = constant(self.lower, torch.float64, pos.device)
        hi = constant(self.upper, torch.float64, pos.device)
        p = (pos.to(torch.float64) - (lo + hi) / 2) / ((hi - lo).max() / 2)  # the box in [-1, 1]
        if self.dim == 2:
            extent = (hi - lo) / (hi - lo).max()
            u, v = p[..., 0] / extent[0], p[..., 1] / extent[1]
            depth = torch.zeros_like(u)
            scale = torch.ones_like(u)
            fit = 0.95
        else:
            cam = p @ _rotation(self.azimuth, self.elevation).to(pos.device).T
            u, v, depth = cam[..., 0], cam[..., 1], cam[..., 2]
            if self.projection == "perspective":
                distance = 4.0
                scale = distance / (distance - depth).clamp(min=1e-3)
                fit = 0.8
            else:
                scale = torch.ones_like(u)
                fit = 0.55  # a rotated cube spans up to sqrt(3) of its half-side
            u, v = u * scale, v * scale
        side = min(h, w) / 2 * fit
        col = w / 2 + u * side
        row = h / 2 - v * side
        return torch.stack([col, row], -1), depth, scale

    def _disc(self, radius: float, device) -> Tensor:
        key = (radius, str(device))
        if key not in self._cache:
            r = int(math.ceil(radius))
            offs = torch.stack(torch.meshgrid(torch.arange(-r, r + 1), torch.arange(-r, r + 1), indexing="ij"), -1)
            offs = offs.reshape(-1, 2)
            self._cache[key] = offs[(offs * offs).sum(-1) <= radius * radius + 1e-9].to(device)
        return self._cache[key]

    def _box_points(self, device) -> Tensor:
        """Points along the box edges ``[P, D]`` (scene units)."""
        lo, hi = self.lower, self.upper
        dim = self.dim
        corners = torch.tensor([[hi[a] if (c >> a) & 1 else lo[a] for a in range(dim)] for c in range(1 << dim)],
                               dtype=torch.float64)
        t = torch.linspace(0, 1, 2 * max(self.size))[:, None].to(torch.float64)
        edges = []
        for c in range(1 << dim):
            for a in range(dim):
                if not (c >> a) & 1:
                    edges.append(corners[c] + t * (corners[c | (1 << a)] - corners[c]))
        return torch.cat(edges).to(device)

    # ------------------------------------------------------------------ colors
    def colors(self, state: ParticleState) -> Tensor:
        """``[B, N, 3]`` uint8 particle colors."""
        b, n = state.pos.shape[:2]
        device = state.device
        if self.color_by == "color":
            rgba = state.get("color")
            if rgba is None or rgba.dim() != 3 or rgba.shape[-1] not in (3, 4):
                raise ValueError("color_by='color': the state has no RGB/RGBA 'color' channel")
            rgba = rgba.to(torch.float32).clamp(0, 1)
            rgb = rgba[..., :3]
            if rgba.shape[-1] == 4:  # alpha over the background
                alpha = rgba[..., 3:]
                back = constant(self.background, torch.float32, device) / 255.0
                rgb = rgb * alpha + back * (1 - alpha)
            return (rgb * 255.0).round().to(torch.uint8)
        if self.color_by is None:
            return constant(self.color, torch.uint8, device).expand(b, n, 3)
        if self.color_by == "index":
            return TYPE_PALETTE.to(device)[torch.arange(n, device=device) % len(TYPE_PALETTE)].expand(b, n, 3)
        if self.color_by == "type":
            if state.type is None:
                return TYPE_PALETTE[0].to(device).expand(b, n, 3)
            return TYPE_PALETTE.to(device)[state.type % len(TYPE_PALETTE)]
        if self.color_by == "speed":
            values = state.vel.norm(dim=-1)
            low = 0.0
        else:
            values = state.get(self.color_by)
            if values is None or self.color_by in ("pos", "vel"):
                raise ValueError(f"color_by: the state has no scalar channel {self.color_by!r}")
            if values.dim() == 3:
                values = values.norm(dim=-1)
            low = None
        values = values.to(torch.float32)
        if self.value_range is not None:
            low, high = self.value_range
        else:
            low, high = self._robust_range(values, low)
        return (colormap_table if self.fast_colors else colormap)((values - low) / max(high - low, 1e-12))

    def _robust_range(self, values: Tensor, low: float | None) -> tuple[float, float]:
        """A colour scale that one outlier cannot set and that does not flicker: the 1st and 99th
        percentiles of this frame, the top smoothed over frames (it decays by 10% a frame at most)."""
        if not values.numel():
            return (low or 0.0), 1.0
        flat = values.reshape(-1)
        sample = flat[:: max(1, flat.numel() // 100_000)]  # quantile on a bounded sample
        q = torch.quantile(sample, torch.tensor([0.01, 0.99], device=sample.device)).tolist()
        low = q[0] if low is None else low
        self._cache["color_low"] = low
        top = max(q[1], low + 1e-12)
        previous = self._cache.get("color_top")
        if previous is not None:
            top = max(top, 0.9 * previous)
        self._cache["color_top"] = top
        return low, top

    # ------------------------------------------------------------------ drawing
    def __call__(self, state: ParticleState, worlds: Tensor | Sequence[int] | None = None) -> Tensor:
        """Images ``[B', H, W, 3]`` uint8 of the chosen worlds (all if None), on the state's device."""
        if state.dim != self.dim:
            raise ValueError(f"state: {state.dim}D particles, but the renderer draws {self.dim}D")
        if worlds is not None:
            state = state.select_worlds(torch.as_tensor(worlds, device=state.device))
        b, n = state.pos.shape[:2]
        h, w = self.size
        device = state.device
        image = constant(self.background, torch.uint8, device).repeat(b, h * w, 1)
        if self.field_grid is not None:
            self._draw_field(state, image)
        if self.box_color is not None:
            pix, _, _ = self.project(self._box_points(device))
            col, row = pix[:, 0].round().long(), pix[:, 1].round().long()
            ok = (col >= 0) & (col < w) & (row >= 0) & (row < h)
            image[:, (row * w + col)[ok]] = constant(self.box_color, torch.uint8, device)
        if n == 0:
            return image.reshape(b, h, w, 3)
        alive = state.alive_mask()
        pix, depth, scale = self.project(state.pos)
        colors = self.colors(state)
        self._draw_connections(state, colors, alive, image)
        image = self._draw_particles(state, image, alive, pix, depth, scale, colors)
        if self.legend:
            self._draw_legend(state, image.reshape(b, h * w, 3))
        return image

    def _draw_particles(self, state, image, alive, pix, depth, scale, colors) -> Tensor:
        b, n = state.pos.shape[:2]
        h, w = self.size
        device = state.device
        sizes = state.get(self.scale_by) if self.scale_by is not None else None
        growth = 1.0
        if sizes is not None:
            if sizes.dim() != 2:
                raise ValueError(f"scale_by: {self.scale_by!r} must be a scalar channel [B, N]")
            sizes = sizes.to(torch.float64)
            alive = alive & (sizes > 0)  # a particle shrunk to nothing is not drawn
            scale = scale * sizes.clamp(min=0)
            growth = max(1.0, float(sizes.max())) if sizes.numel() else 1.0
        # depth rank per world (nearest = largest), packed with the particle index: the z-buffer key
        order = torch.argsort(depth, dim=1, stable=True)
        rank = torch.empty_like(order)
        rank.scatter_(1, order, torch.arange(n, device=device).expand(b, n))
        key = rank * n + torch.arange(n, device=device)
        # a disc as large as the nearest particle's; each particle keeps the offsets within its own radius
        disc = self._disc(max(self.radius * 1.8 * growth, 0.5), device)  # [S, 2] (row, col) offsets
        reach = (self.radius * scale).clamp(min=0.5)
        inside = (disc * disc).sum(-1).to(torch.float64) <= reach[..., None] ** 2 + 1e-9
        center = pix.round().long()
        row = center[..., 1, None] + disc[:, 0]
        col = center[..., 0, None] + disc[:, 1]
        ok = (row >= 0) & (row < h) & (col >= 0) & (col < w) & alive[..., None] & inside
        world = torch.arange(b, device=device)[:, None, None].expand_as(row)
        slot = (world * (h * w) + row * w + col)[ok]
        flat = image.reshape(b * h * w, 3)
        if self.blend == "additive":
            glow = torch.zeros(b * h * w, 3, dtype=torch.int32, device=device)
            glow.index_add_(0, slot, colors[..., None, :].expand(*row.shape, 3)[ok].to(torch.int32))
            flat = (flat.to(torch.int32) + glow).clamp_(max=255).to(torch.uint8)
            return flat.reshape(b, h, w, 3)
        zbuf = torch.full((b * h * w,), -1, dtype=torch.int64, device=device)
        zbuf.scatter_reduce_(0, slot, key[..., None].expand_as(row)[ok], reduce="amax")
        hit = zbuf >= 0
        winner = torch.remainder(zbuf[hit], n)
        hit_world = torch.div(hit.nonzero().squeeze(1), h * w, rounding_mode="floor")
        flat[hit] = colors[hit_world, winner]
        return flat.reshape(b, h, w, 3)

    # ------------------------------------------------------------------ lines and legends
    def reset_trails(self) -> None:
        """Forget the trails' positions (a new sequence starts)."""
        self._cache.pop("trails", None)

    def _draw_connections(self, state: ParticleState, colors: Tensor, alive: Tensor, image: Tensor) -> None:
        """Trails (fading to the background) and bond lines, painted before the particles."""
        from . import visuals  # noqa: PLC0415

        b = state.pos.shape[0]
        back = constant(self.background, torch.float32, state.device)
        if self.trails:
            buffers = self._cache.setdefault("trails", {})
            half = (constant(self.upper, torch.float32, state.device) - constant(self.lower, torch.float32, state.device)) / 2
            for w in range(b):
                trail = buffers.setdefault(w, visuals.Trails(self.trails, self.trail_limit))
                trail.push(state.pos[w], alive[w])
                start, end, age = trail.segments(half)
                if len(start):
                    fade = (1 - age.to(torch.float32) / self.trails)[:, None]
                    c = (colors[w, trail.last_index].to(torch.float32) * fade + back * (1 - fade)).round().to(torch.uint8)
                    self._draw_segments(image, w, start, end, c)
        if self.bonds and self.bond_rules:
            for w in range(b):
                pairs = visuals.bond_pairs(self.bond_rules, state, w)
                if len(pairs):
                    c = colors[w, pairs].to(torch.float32).mean(1).round().to(torch.uint8)
                    self._draw_segments(image, w, state.pos[w, pairs[:, 0]], state.pos[w, pairs[:, 1]], c)

    def _draw_segments(self, image: Tensor, world: int, start: Tensor, end: Tensor, colors: Tensor) -> None:
        """Lines from ``start`` to ``end`` (``[S, D]`` scene units) in ``colors`` ``[S, 3]``: one
        pixel wide, sampled at one point per pixel of length (at most 256 per line)."""
        h, w = self.size
        p0, _, _ = self.project(start)
        p1, _, _ = self.project(end)
        length = (p1 - p0).abs().max(-1).values.ceil().clamp(1, 256)
        steps = int(length.max())
        t = torch.linspace(0, 1, steps + 1, dtype=torch.float64, device=start.device)
        pts = p0[:, None] + (p1 - p0)[:, None] * t[None, :, None]  # [S, T, 2]
        keep = (t[None] * steps <= length[:, None] + 1e-9)
        col, row = pts[..., 0].round().long(), pts[..., 1].round().long()
        ok = keep & (col >= 0) & (col < w) & (row >= 0) & (row < h)
        slot = (row * w + col)[ok]
        image[world, slot] = colors[:, None].expand(-1, steps + 1, 3)[ok]

    def _draw_legend(self, state: ParticleState, image: Tensor) -> None:
        """Type swatches with their numbers, or the colormap bar with its range, at the top left."""
        from . import visuals  # noqa: PLC0415

        lg = visuals.legend(self, state)
        h, w = self.size
        device = image.device
        ink = constant((235, 235, 235), torch.uint8, device)
        if lg.kind == "types":
            for k, (label, rgb) in enumerate(lg.entries):
                y = 4 + k * 9
                if y + 7 > h:
                    break
                _fill(image, h, w, y, 4, 7, 7, constant(rgb, torch.uint8, device))
                _text(image, h, w, y + 1, 14, label.split()[-1], ink)
        elif lg.kind == "scale":
            width = max(8, min(64, w // 3))
            ramp = colormap(torch.linspace(0, 1, width, device=device))  # [width, 3]
            for x in range(width):
                _fill(image, h, w, 4, 4 + x, 6, 1, ramp[x])
            _text(image, h, w, 12, 4, f"{lg.low:.3g}", ink)
            high = f"{lg.high:.3g}"
            _text(image, h, w, 12, max(4, 4 + width - 4 * len(high)), high, ink)

    def _draw_field(self, state: ParticleState, image: Tensor) -> None:
        """Paint the field (colormapped) on the pixels inside the box."""
        from . import fields as F  # noqa: PLC0415

        grid = self.field_grid
        values = state.fields[grid.spec.name][:, self.field_component].to(torch.float32)
        if grid.dim == 3:
            values = values.mean(-1)  # project along z
            grid = F.FieldGrid(grid.spec, grid.lower[:2], grid.upper[:2], grid.shape[:2], grid.periodic)
        h, w = self.size
        b = values.shape[0]
        lo = torch.tensor(self.lower[:2], dtype=torch.float64)
        hi = torch.tensor(self.upper[:2], dtype=torch.float64)
        extent = (hi - lo) / (hi - lo).max()
        side = min(h, w) / 2 * 0.95
        cols = (torch.arange(w, dtype=torch.float64) + 0.5 - w / 2) / side
        rows = (h / 2 - torch.arange(h, dtype=torch.float64) - 0.5) / side
        v, u = torch.meshgrid(rows, cols, indexing="ij")
        inside = (u.abs() <= extent[0]) & (v.abs() <= extent[1])
        mid, half = (lo + hi) / 2, (hi - lo).max() / 2
        x = mid[0] + u * half
        y = mid[1] + v * half
        pixels = torch.stack([x, y], -1).reshape(1, h * w, 2).expand(b, -1, -1).to(values.device, torch.float32)
        sampled = F.sample(grid, values[:, None], pixels, "linear")[..., 0]
        low, high = self.field_range if self.field_range is not None else (float(values.min()), float(values.max()))
        colors = colormap((sampled - low) / max(high - low, 1e-12))
        keep = inside.reshape(-1).to(values.device)
        image[:, keep] = colors[:, keep]

    @classmethod
    def for_scene(cls, sim, field: str | None = None, **kw) -> "Renderer":
        """A renderer of a simulation's bounds; ``field`` names a field to draw (default: the
        scene's only field, if it has exactly one)."""
        scene = sim.scene
        color = sim.state.get("color")
        has_color = color is not None and color.dim() == 3 and color.shape[-1] in (3, 4)
        kw.setdefault("color_by", "color" if has_color else "type" if sim.state.type is not None else "speed")
        if field is None and len(scene.fields) == 1:
            field = next(iter(scene.fields))
        kw.setdefault("bond_rules", tuple(sim.rules))
        if field is not None:
            if field not in scene.fields:
                raise ValueError(f"field: the scene has no field {field!r}")
            kw["field_grid"] = scene.fields[field]
            kw.setdefault("color", (255, 255, 255))
            kw.setdefault("box_color", None)
            if scene.fields[field].dim == 3:
                kw.setdefault("azimuth", 0.0)
                kw.setdefault("elevation", 0.0)
                kw.setdefault("projection", "orthographic")
        return cls(scene.lower, scene.upper, **kw)


# A 3x5 pixel font for the legend's numbers (rows top to bottom, 3 bits each, high bit left).
_GLYPHS = {
    "0": (7, 5, 5, 5, 7), "1": (2, 6, 2, 2, 7), "2": (7, 1, 7, 4, 7), "3": (7, 1, 7, 1, 7), "4": (5, 5, 7, 1, 1),
    "5": (7, 4, 7, 1, 7), "6": (7, 4, 7, 5, 7), "7": (7, 1, 1, 2, 2), "8": (7, 5, 7, 5, 7), "9": (7, 5, 7, 1, 7),
    ".": (0, 0, 0, 0, 2), "-": (0, 0, 7, 0, 0), "+": (0, 2, 7, 2, 0), "e": (0, 7, 7, 4, 7),
}


def _fill(image: Tensor, h: int, w: int, y: int, x: int, height: int, width: int, color: Tensor) -> None:
    """Paint a rectangle (clipped) of every world's flat image ``[B, H*W, 3]``."""
    rows = torch.arange(max(0, y), min(h, y + height), device=image.device)
    cols = torch.arange(max(0, x), min(w, x + width), device=image.device)
    if len(rows) and len(cols):
        image[:, (rows[:, None] * w + cols[None]).reshape(-1)] = color


def _text(image: Tensor, h: int, w: int, y: int, x: int, text: str, color: Tensor) -> None:
    """Digits (and ``.-+e``) in the 3x5 font, 4 pixels a character; other characters are skipped."""
    for k, ch in enumerate(text):
        glyph = _GLYPHS.get(ch)
        if glyph is None:
            continue
        for r, bits in enumerate(glyph):
            for c in range(3):
                if bits >> (2 - c) & 1:
                    _fill(image, h, w, y + r, x + 4 * k + c, 1, 1, color)


def writer_modules(suffix: str = ".gif"):
    """The video writer (imageio, and imageio-ffmpeg for .mp4), or an install hint."""
    try:
        import imageio.v2 as imageio  # noqa: PLC0415 (the viz extra)
    except ImportError:
        raise ImportError("recording needs imageio: pip install 'rdpe-torch[viz]'") from None
    if suffix.lower().lstrip(".") == "mp4":
        try:
            import imageio_ffmpeg  # noqa: F401, PLC0415
        except ImportError:
            raise ImportError("MP4 output needs imageio-ffmpeg: pip install 'rdpe-torch[viz]'") from None
    return imageio


def write_video(path: str, frames: list, fps: int = 30) -> None:
    """Write ``[H, W, 3]`` uint8 frames (tensors or arrays) to a .gif or .mp4 file at ``fps`` (>= 1)."""
    if not (isinstance(fps, int) and fps >= 1):
        raise ValueError(f"fps: expected a positive int, got {fps!r}")
    suffix = str(path).lower().rsplit(".", 1)[-1]
    if suffix not in ("gif", "mp4"):
        raise ValueError(f"path: expected a .gif or .mp4 file, got {path!r}")
    imageio = writer_modules(suffix)
    frames = [f.cpu().numpy() if isinstance(f, Tensor) else f for f in frames]
    if suffix == "gif":
        imageio.mimsave(path, frames, duration=1000.0 / fps, loop=0)
    else:
        imageio.mimsave(path, frames, fps=fps, macro_block_size=1)


def record(sim, path: str, steps: int, *, every: int = 1, world: int = 0, fps: int = 30,
           renderer: Renderer | None = None, progress: bool = False) -> int:
    """Run ``sim`` for ``steps`` steps and write every ``every``-th frame of ``world`` to ``path``
    (.gif or .mp4). Returns the number of frames written."""
    renderer = renderer or Renderer.for_scene(sim)
    writer_modules(str(path).rsplit(".", 1)[-1])  # fail before simulating if the extra is missing
    frames = [renderer(sim.state, [world])[0].cpu()]
    bar = progress_bar(steps, progress)
    for i in range(steps):
        sim.step()
        if (i + 1) % every == 0:
            frames.append(renderer(sim.state, [world])[0].cpu())
        bar.update(1)
    bar.close()
    write_video(path, frames, fps)
    return len(frames)
