"""Recording from the live viewer: what it shows as a GIF (and an MP4 where imageio-ffmpeg is
installed), drawn by the offline renderer with the viewer's current settings (colouring, trails,
connection lines, blend mode, field backdrop, camera direction), and optionally a trajectory
file (``.npz``).

No viser here: a :class:`Recording` is fed states by the viewer's loop (:meth:`Recording.capture`)
and writes its files when it has its frames or is stopped (:meth:`Recording.finish`).

The trajectory file holds ``pos`` ``[T, B, N, D]`` float32 (every world), ``alive`` ``[T, B, N]``,
``colors`` ``[T, B, N, 3]`` uint8 (the colours shown), ``step`` ``[T]`` (the viewer's step count
at each frame), ``time`` ``[T, B]`` (simulated seconds), ``color_by`` (what the colours show) and,
where the colouring reads a channel, that channel as ``values`` ``[T, B, N, ...]``.
"""

from __future__ import annotations

import math
import threading
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from ..render import Renderer, write_video, writer_modules


def camera_angles(position: Sequence[float], look_at: Sequence[float]) -> tuple[float, float]:
    """``(azimuth, elevation)`` in degrees of the offline renderer's 3D view that looks from
    ``position`` toward ``look_at`` (scene units; +y up): the renderer's camera sits in the
    direction ``(sin a cos e, sin e, cos a cos e)`` from the box center."""
    d = np.asarray(position, dtype=np.float64) - np.asarray(look_at, dtype=np.float64)
    norm = float(np.linalg.norm(d))
    if norm == 0:
        return 30.0, 20.0
    d = d / norm
    return math.degrees(math.atan2(d[0], d[2])), math.degrees(math.asin(max(-1.0, min(1.0, d[1]))))


class Recording:
    """One recording: ``frames`` frames (None: until :meth:`finish`), one every ``every``
    simulation steps, of world ``world``.

    Args:
        path: the output path; its stem names every file: ``STEM.gif``, ``STEM.mp4`` (``mp4``)
            and ``STEM.npz`` (``trajectory``). A suffix other than .gif/.mp4/.npz is refused.
        renderer: the offline renderer that draws the frames (the viewer builds it from its
            settings); None with ``video=False`` (a trajectory only).
        fps: frames per second of the video files.

    After :meth:`finish`, :attr:`written` lists the files and :attr:`notes` says what was not
    written and why (an MP4 without imageio-ffmpeg).
    """

    def __init__(self, path: str | Path, *, frames: int | None, every: int = 1, world: int = 0,
                 renderer: Renderer | None = None, video: bool = True, mp4: bool = True,
                 trajectory: bool = False, fps: int = 30) -> None:
        path = Path(path)
        if path.suffix.lower() not in ("", ".gif", ".mp4", ".npz"):
            raise ValueError(f"path: expected a .gif, .mp4 or .npz file (or a stem), got {str(path)!r}")
        if frames is not None and (isinstance(frames, bool) or not isinstance(frames, int) or frames < 1):
            raise ValueError(f"frames: expected a positive int or None (until stopped), got {frames!r}")
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ValueError(f"every: expected a positive int of steps, got {every!r}")
        if isinstance(fps, bool) or not isinstance(fps, int) or fps < 1:
            raise ValueError(f"fps: expected a positive int, got {fps!r}")
        if not (video or trajectory):
            raise ValueError("video/trajectory: a recording needs at least one of them")
        if video and renderer is None:
            raise ValueError("renderer: a video recording needs the renderer that draws its frames")
        if path.suffix.lower() == ".npz":
            video, trajectory = False, True
        self.stem = path.with_suffix("")
        self.frames, self.every, self.world, self.fps = frames, every, world, fps
        self.renderer, self.video, self.mp4, self.trajectory = renderer, video, mp4, trajectory
        if video:
            writer_modules(".gif")  # fail now, not after the frames, when imageio is missing
        self.images: list[torch.Tensor] = []
        self._traj: dict[str, list[Any]] = {"pos": [], "alive": [], "colors": [], "step": [], "time": [], "values": []}
        self.written: list[str] = []
        self.notes: list[str] = []
        self.done = threading.Event()
        self.next_step: int | None = None

    @property
    def count(self) -> int:
        """Frames captured so far."""
        return len(self._traj["step"]) if self.trajectory else len(self.images)

    @property
    def full(self) -> bool:
        return self.frames is not None and self.count >= self.frames

    def due(self, step: int) -> bool:
        """Whether the viewer's loop should capture at step count ``step``."""
        return not self.done.is_set() and (self.next_step is None or step >= self.next_step)

    def capture(self, sim, step: int, colors: torch.Tensor | None = None) -> None:
        """Capture ``sim``'s current state as the next frame (at the viewer's step count ``step``)."""
        state = sim.state
        self.next_step = step + self.every
        if self.video:
            self.images.append(self.renderer(state, [self.world])[0].cpu())
        if self.trajectory:
            t = self._traj
            t["pos"].append(state.pos.detach().to(torch.float32).cpu().numpy())
            t["alive"].append(state.alive_mask().cpu().numpy())
            shown = colors if colors is not None else (self.renderer or Renderer.for_scene(sim)).colors(state)
            t["colors"].append(shown.cpu().numpy().astype(np.uint8))
            t["step"].append(step)
            t["time"].append(sim.time.detach().to(torch.float64).cpu().numpy())
            by = self.renderer.color_by if self.renderer is not None else None
            channel = state.get(by) if by not in (None, "speed", "type", "index") else None
            if channel is not None:
                t["values"].append(channel.detach().cpu().numpy())
        if self.full:
            self.finish()

    def finish(self) -> list[str]:
        """Write the files (once) and return their paths; later calls return the same list."""
        if self.done.is_set():
            return self.written
        try:
            if self.video and self.images:
                gif = f"{self.stem}.gif"
                write_video(gif, self.images, self.fps)
                self.written.append(gif)
                if self.mp4:
                    try:
                        writer_modules(".mp4")
                    except ImportError as err:
                        self.notes.append(f"no MP4: {err}")
                    else:
                        mp4 = f"{self.stem}.mp4"
                        write_video(mp4, [_even(im) for im in self.images], self.fps)
                        self.written.append(mp4)
            if self.trajectory and self._traj["step"]:
                t = self._traj
                arrays = {"pos": np.stack(t["pos"]), "alive": np.stack(t["alive"]), "colors": np.stack(t["colors"]),
                          "step": np.asarray(t["step"], dtype=np.int64), "time": np.stack(t["time"]),
                          "color_by": np.asarray(str(self.renderer.color_by if self.renderer else None))}
                if t["values"]:
                    arrays["values"] = np.stack(t["values"])
                npz = f"{self.stem}.npz"
                np.savez_compressed(npz, **arrays)
                self.written.append(npz)
            if not self.written:
                self.notes.append("nothing written: no frame was captured")
        finally:
            self.done.set()
        return self.written

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the files are written (or ``timeout`` seconds pass); True when written."""
        return self.done.wait(timeout)

    def describe(self) -> str:
        """One line for the viewer's panel."""
        if not self.done.is_set():
            total = f"/{self.frames}" if self.frames is not None else ""
            return f"recording: {self.count}{total} frames"
        return "wrote " + ", ".join(self.written) + ("" if not self.notes else " · " + " · ".join(self.notes))


def _even(image: torch.Tensor) -> torch.Tensor:
    """An image cropped to even height and width (H.264's yuv420p needs both even)."""
    h, w = image.shape[:2]
    return image[: h - h % 2, : w - w % 2]
