"""What the viewer draws behind and around the particles besides trails and bonds: the spatial
hash's occupied cells (on demand) and a field backdrop (a 2D field, or a slice of a 3D field),
as arrays and poses for viser. No viser here (tested directly).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .. import visuals


def grid_of(sim):
    """The simulation's spatial-hash grid (``sim.search.grid``), or None where it has no
    neighbor search (no rule reads neighbors)."""
    search = getattr(sim, "search", None)
    return None if search is None else search.grid


def hash_cells(sim, world: int) -> tuple[torch.Tensor, np.ndarray] | None:
    """``(cells [C, D] int64, segments [C * E, 2, 3] float32)``: the cells of the hash grid that
    hold a living particle of world ``world`` and their outlines (see
    :func:`rdpe_torch.visuals.cell_segments`); None without a spatial hash."""
    grid = grid_of(sim)
    if grid is None:
        return None
    state = sim.state
    cells = visuals.occupied_cells(grid, state.pos[world], state.alive_mask()[world])
    return cells, visuals.cell_segments(grid, cells).numpy()


def _quaternion(matrix: np.ndarray) -> tuple[float, float, float, float]:
    """wxyz of a proper rotation matrix (Shepperd's method)."""
    m = matrix
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = (0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s)
    else:
        i = int(np.argmax([m[0, 0], m[1, 1], m[2, 2]]))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        v = [0.0, 0.0, 0.0]
        v[i] = 0.25 * s
        v[j] = (m[j, i] + m[i, j]) / s
        v[k] = (m[k, i] + m[i, k]) / s
        q = ((m[k, j] - m[j, k]) / s, *v)
    return tuple(float(x) for x in q)  # type: ignore[return-value]


@dataclass
class Backdrop:
    """A field backdrop's settings: field ``name``, ``component``, for a 3D field the slice
    ``axis`` (0, 1, 2 = x, y, z) and ``index`` (a cell along it), the ``palette`` and the value
    range (None: each frame's min to max)."""

    name: str
    component: int = 0
    axis: int = 2
    index: int | None = None  # None: the middle cell
    palette: str = "viridis"
    value_range: tuple[float, float] | None = None


@dataclass(frozen=True)
class BackdropImage:
    """What viser draws: ``image`` ``[H, W, 3]`` uint8 (row 0 at the plane's highest ``b``) on a
    ``width x height`` rectangle (scene units) at ``position`` with orientation ``wxyz`` (viser's
    image plane: columns along its local +x, rows along its local +y)."""

    image: np.ndarray
    width: float
    height: float
    position: tuple[float, float, float]
    wxyz: tuple[float, float, float, float]
    axes: tuple[int, int]


def backdrop_image(sim, world: int, spec: Backdrop, behind: float = 0.0) -> BackdropImage:
    """The backdrop of ``spec`` for world ``world``: a 2D field lies in the x-y plane at
    z = ``-behind`` (under the particles, seen from the +z camera); a 3D field's slice lies at
    the centre of its cell ``index`` along ``axis``."""
    grid = sim.scene.fields.get(spec.name)
    if grid is None:
        raise ValueError(f"field: the scene has no field {spec.name!r}; it has {sorted(sim.scene.fields)}")
    values = sim.state.fields[spec.name]
    if not 0 <= spec.component < values.shape[1]:
        raise ValueError(f"component: expected 0 <= component < {values.shape[1]}, got {spec.component!r}")
    comp = values[world, spec.component]
    index = spec.index if spec.index is not None else (grid.shape[spec.axis] // 2 if grid.dim == 3 else 0)
    plane, (a, b) = visuals.field_plane(comp, spec.axis if grid.dim == 3 else None, index)
    image = visuals.field_image(plane, spec.value_range, spec.palette).cpu().numpy()
    lower, upper = np.asarray(grid.lower, dtype=np.float64), np.asarray(grid.upper, dtype=np.float64)
    center = np.zeros(3)
    center[: grid.dim] = (lower + upper) / 2
    if grid.dim == 2:
        center[2] = -behind
    else:
        axis = spec.axis
        center[axis] = lower[axis] + (index + 0.5) * (upper[axis] - lower[axis]) / grid.shape[axis]
    ea, eb = np.eye(3)[a], np.eye(3)[b]
    rot = np.stack([ea, -eb, np.cross(ea, -eb)], 1)  # local x -> a, local y (rows, downward) -> -b
    return BackdropImage(image, float(upper[a] - lower[a]), float(upper[b] - lower[b]),
                         tuple(float(v) for v in center), _quaternion(rot), (a, b))
