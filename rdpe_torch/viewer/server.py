"""The live browser viewer: a viser server (three.js in the browser) showing a running
simulation, with a control panel generated from its rules.

One loop owns the simulation: it applies the panel's queued changes and, while running, steps
(``steps_per_frame`` at a time) until a frame is due (at most ``max_fps`` a second) and the
frame budget allows one (frames, and viser's sending of them, take at most ``max_overhead`` of
the time), then sends a frame: world ``world``'s living particles as float16 positions and
uint8 colours, plus trails, bond lines, the box and the overlays. It never idles while running.
viser drops a frame the browser has not taken yet when a newer one replaces it, so a slow
browser never holds the simulation back. GUI callbacks (viser's threads) only queue work for
the loop.

Mouse: a click picks the particle nearest the ray (its channels show in the Inspector);
shift-drag is the left button, ctrl-drag the right, at the pointer's position on a plane facing
the camera: the viewer sets the Inputs ``mouse_x/y/z`` (scene units) and ``mouse_left`` /
``mouse_right`` (0 or 1) when the scene declares them (the ``mouse_attractor`` preset).
"""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from torch import Tensor

from .. import visuals
from ..render import BLENDS, VIRIDIS, Renderer
from . import overlays, panel
from .wire import assign, to_host
from .recording import Recording, camera_angles

SHAPES = {"disc": "circle", "sphere": "rounded", "sprite": "sparkle", "square": "square"}
SCALE_LEVELS = 4  # point clouds of different point sizes stand for the scale channel


def _free_port(host: str, start: int) -> int:
    """``start`` if free, else the next free port (up to 100 further)."""
    for port in range(start, start + 100):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind((host, port))
                return port
            except OSError:
                continue
    raise OSError(f"port: no free port in {start}..{start + 99}")


def _viser():
    try:
        import viser  # noqa: PLC0415 (the view extra)
    except ImportError:
        raise ImportError("the live viewer needs viser: pip install 'rdpe-torch[view]'") from None
    return viser


class SimDriver:
    """How the viewer advances, resets and reseeds a plain simulation."""

    def __init__(self, sim) -> None:
        self.sim = sim

    def advance(self, steps: int) -> None:
        self.sim.run(steps)

    def reset(self, seed: int | None = None) -> None:
        self.sim.reset(seed=seed)

    def shapes(self) -> list:
        return []


class Viewer:
    """A live view of ``sim`` in the browser (see the module docstring).

    Args:
        sim: the :class:`~rdpe_torch.Simulation` (its driver steps it; ``driver`` replaces that).
        port, host: where to serve (the next free port is taken if ``port`` is busy); the
            default host serves this machine only: reach it from elsewhere through
            ``ssh -L PORT:localhost:PORT``.
        world: the world shown.
        steps_per_frame: simulation steps between frames.
        max_fps: frames sent per second at most (the loop sleeps for the rest).
        max_overhead: the share of the loop's time that frames may take (default 0.1): after a
            frame that cost ``c`` seconds the loop steps for at least ``c (1 - s) / s`` seconds
            before the next, so the simulation keeps ``1 - s`` of its speed however slow frames
            are (on a busy CPU frames then come less often). ``c`` is the frame's time in the loop
            plus the CPU time viser's threads spent serializing and sending since the previous
            frame (on a CPU they share the cores with the simulation). 1 sends every
            ``steps_per_frame``.
        color_by: as :class:`~rdpe_torch.render.Renderer` (default: the scene's colours, else type,
            else speed).
        trails: positions per trail (0: none); ``trail_limit`` particles get one.
        point_size: scene units (default 1/150 of the box's largest side).
        driver: an object with ``advance(steps)``, ``reset(seed)``, ``shapes()`` and ``sim``.
        presets: preset names offered in a "scene" dropdown, and ``make_preset(name) -> sim``.
        blend: ``"opaque"`` or ``"additive"`` (glow). viser 1.1 draws points opaque with a depth
            test and exposes no blend mode, so the viewer emulates it: each point shows the sum of
            the colours of the points sharing its cube of side ``point_size``
            (:func:`rdpe_torch.visuals.additive_colors`); recordings use the offline renderer's
            exact per-pixel sum.
        show_grid: draw the spatial hash's occupied cells (the panel toggles it).
        field: the field drawn as a backdrop (default: the scene's first field; ``""``: none);
            ``palette`` its colormap (a key of :data:`rdpe_torch.visuals.PALETTES`).
        record_dir: where the panel's Record button writes its files.
        verbose: print the URL.
    """

    def __init__(self, sim, *, port: int = 8080, host: str = "127.0.0.1", world: int = 0, steps_per_frame: int = 1,
                 max_fps: float = 30.0, color_by: str | None = None, trails: int = 0, trail_limit: int = 5000,
                 point_size: float | None = None, shape: str = "disc", driver: Any = None,
                 presets: tuple[str, ...] = (), make_preset: Callable[[str], Any] | None = None,
                 preset: str | None = None, max_overhead: float = 0.1, blend: str = "opaque",
                 show_grid: bool = False, field: str | None = None, palette: str = "viridis",
                 record_dir: str = "recordings", verbose: bool = True) -> None:
        viser = _viser()
        for name, value, low in (("steps_per_frame", steps_per_frame, 1), ("trails", trails, 0),
                                 ("trail_limit", trail_limit, 1), ("port", port, 0)):
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{name}: expected an int >= {low}, got {value!r}")
        if not (isinstance(world, int) and 0 <= world < sim.num_worlds):
            raise ValueError(f"world: expected 0 <= world < {sim.num_worlds}, got {world!r}")
        if not max_fps > 0:
            raise ValueError(f"max_fps: expected a positive number of frames per second, got {max_fps!r}")
        if shape not in SHAPES:
            raise ValueError(f"shape: expected one of {sorted(SHAPES)}, got {shape!r}")
        if blend not in BLENDS:
            raise ValueError(f"blend: expected one of {BLENDS}, got {blend!r}")
        if palette not in visuals.PALETTES:
            raise ValueError(f"palette: expected one of {sorted(visuals.PALETTES)}, got {palette!r}")
        if field and field not in sim.scene.fields:
            raise ValueError(f"field: the scene has no field {field!r}; it has {sorted(sim.scene.fields)}")
        self.blend, self.show_grid, self.palette = blend, bool(show_grid), palette
        self._field_choice = field
        self.record_dir = record_dir
        self.recording: Recording | None = None
        self.last_recording: Recording | None = None
        self.driver = driver or SimDriver(sim)
        self.world, self.steps_per_frame, self.max_fps = world, steps_per_frame, float(max_fps)
        self.trail_length, self.trail_limit, self.shape = trails, trail_limit, shape
        self.presets, self.make_preset, self.preset = tuple(presets), make_preset, preset
        self._color_by, self._point_size = color_by, point_size
        self.running = True
        self.show_bonds, self.show_box = True, True
        self.selected: int | None = None
        self.follow = False
        self.frames_sent = 0
        self.steps_done = 0
        self.frame_cost = 0.0
        self.color_every = 2
        self.stepping_seconds = 0.0  # wall time in driver.advance, in all
        self.frame_seconds = 0.0  # wall time building and queueing frames, in all
        self.sender_cpu_seconds = 0.0  # CPU time of the process's other threads (viser's sender), in all
        if not 0 < max_overhead <= 1:
            raise ValueError(f"max_overhead: expected a fraction in (0, 1], got {max_overhead!r}")
        self.max_overhead = float(max_overhead)
        self._commands: list[Callable[[], None]] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._step_once = 0
        self._shown_points = torch.zeros(0, 3)
        self._shown_index = torch.zeros(0, dtype=torch.long)
        self._rate_window: list[tuple[float, int, int]] = []
        port = _free_port(host, port) if port else _free_port(host, 8080)
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.host, self.port = host, port
        self.server.gui.configure_theme(dark_mode=True, control_width="large", show_logo=False)
        self._setup_scene()
        if verbose:
            print(self.describe_url(), flush=True)

    # ------------------------------------------------------------------ public
    @property
    def sim(self):
        return self.driver.sim

    @property
    def url(self) -> str:
        return f"http://{'localhost' if self.host in ('127.0.0.1', '0.0.0.0') else self.host}:{self.port}"

    def describe_url(self) -> str:
        return (f"rdpe-torch viewer: {self.url}\n"
                f"  from another machine: ssh -N -L {self.port}:localhost:{self.port} USER@THIS_MACHINE, "
                f"then open http://localhost:{self.port}\n  Ctrl-C stops it")

    def run(self) -> None:
        """Serve until :meth:`stop` (or Ctrl-C), stepping in this thread."""
        try:
            self._loop()
        except KeyboardInterrupt:
            pass
        finally:
            self.server.stop()

    def start(self) -> "Viewer":
        """Serve in a background thread (for notebooks and tests); :meth:`stop` ends it."""
        self._thread = threading.Thread(target=self._loop, name="rdpe-viewer", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop stepping and serving (a recording in progress is written first)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        if self.recording is not None:
            self.stop_recording()
        self.server.stop()

    def stop_loop(self) -> None:
        """Stop the background loop that :meth:`start` began, keeping the server up (``start``
        resumes it)."""
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join(timeout=10)
        self._thread = None
        self._stop.clear()

    def submit(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` in the loop's thread, between steps."""
        self._commands.append(fn)

    def wait(self, predicate: Callable[[], bool], timeout: float = 10.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate():
                return True
            time.sleep(0.02)
        return predicate()

    def iframe(self, height: int = 600):
        """The viewer as an inline frame for a Jupyter cell."""
        from IPython.display import IFrame  # noqa: PLC0415

        return IFrame(self.url, width="100%", height=height)

    # ------------------------------------------------------------------ scene setup
    def _setup_scene(self) -> None:
        sim = self.sim
        self.renderer = Renderer.for_scene(sim, fast_colors=True)
        self.renderer.field_grid = None
        if self._color_by is not None:
            self.renderer.color_by = self._color_by
        lo = np.array(sim.scene.lower, dtype=np.float64)
        hi = np.array(sim.scene.upper, dtype=np.float64)
        self.dim = sim.scene.dim
        self._lo3 = np.concatenate([lo, [0.0]]) if self.dim == 2 else lo
        self._hi3 = np.concatenate([hi, [0.0]]) if self.dim == 2 else hi
        extent = float((hi - lo).max())
        self.extent = extent
        self.point_size = self._point_size or extent / 150
        self.trails = visuals.Trails(self.trail_length, self.trail_limit) if self.trail_length >= 2 else None
        self._half_box = torch.as_tensor((hi - lo) / 2, dtype=torch.float32)
        scene = self.server.scene
        scene.reset()
        center = (self._lo3 + self._hi3) / 2
        if self.dim == 2:
            self.server.scene.set_up_direction("+y")
            cam = center + np.array([0.0, 0.0, 0.85 * extent])
        else:
            self.server.scene.set_up_direction("+y")
            cam = center + extent * np.array([0.9, 0.55, 1.3])
        self.server.initial_camera.position = tuple(cam)
        self.server.initial_camera.look_at = tuple(center)
        self.server.initial_camera.up = (0.0, 1.0, 0.0)
        self._clouds = [None] * SCALE_LEVELS
        self._lines: dict[str, Any] = {}
        self._backdrop_handle = None
        self.grid_cells: Tensor | None = None
        self._has_bonds = visuals.has_bonds(sim.rules)
        self._colors_cache = None
        names = list(sim.scene.fields)
        choice = self._field_choice if self._field_choice is not None else (names[0] if names else "")
        self.backdrop = overlays.Backdrop(choice, palette=self.palette) if choice else None
        self._box = self._add_lines("/box", *self._box_segments(), width=1.0)
        catcher = np.maximum(self._hi3 - self._lo3, extent * 1e-3) * 1.02
        self._catcher = scene.add_box("/mouse_plane", color=(0, 0, 0), dimensions=tuple(catcher), opacity=0.0,
                                      position=tuple(center), cast_shadow=False, receive_shadow=False)
        for button, modifier in (("mouse_left", "shift"), ("mouse_right", "cmd/ctrl")):
            self._catcher.on_drag("left", modifier=modifier)(self._drag_handler(button))
        scene.on_click()(self._on_click)
        self._build_gui()

    def _box_segments(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self._lo3, self._hi3
        dim = self.dim
        segs = []
        for c in range(1 << dim):
            for a in range(dim):
                if not (c >> a) & 1:
                    p = np.array([hi[k] if (c >> k) & 1 else lo[k] for k in range(3)])
                    q = p.copy()
                    q[a] = hi[a]
                    segs.append([p, q])
        pts = np.asarray(segs, dtype=np.float32)
        return pts, np.full(pts.shape, 110, dtype=np.uint8)

    def _add_lines(self, name: str, points: np.ndarray, colors: np.ndarray, width: float = 1.5):
        handle = self._lines.get(name)
        if handle is not None and getattr(handle, "_shape", None) == points.shape:
            assign(handle, "points", points)
            assign(handle, "colors", colors)
            return handle
        if handle is not None:
            handle.remove()
        handle = self.server.scene.add_line_segments(name, points, colors, thickness=width, thickness_units="screen")
        handle._shape = points.shape
        self._lines[name] = handle
        return handle

    # ------------------------------------------------------------------ panel
    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.reset()
        sim = self.sim
        with gui.add_folder("Simulation"):
            self.status = gui.add_markdown("starting")
            if self.presets:
                drop = gui.add_dropdown("scene", self.presets, initial_value=self.preset or self.presets[0])
                drop.on_update(lambda e: self.submit(lambda: self._switch(drop.value)))
            self.pause_button = gui.add_button("Pause" if self.running else "Run")
            self.pause_button.on_click(lambda e: self.submit(self._toggle))
            step = gui.add_button("Step")
            step.on_click(lambda e: self.submit(self._one_step))
            spf = gui.add_slider("steps per frame", 1, 100, 1, self.steps_per_frame)
            spf.on_update(lambda e: setattr(self, "steps_per_frame", int(spf.value)))
            fps = gui.add_slider("max frames/s", 1, 60, 1, int(min(60, self.max_fps)))
            fps.on_update(lambda e: setattr(self, "max_fps", float(fps.value)))
            share = gui.add_slider("viewer share of time", 0.05, 1.0, 0.05, self.max_overhead,
                                   hint="frames take at most this share of the time (the simulation keeps the rest)")
            share.on_update(lambda e: setattr(self, "max_overhead", float(share.value)))
            if sim.num_worlds > 1:
                worlds = tuple(str(w) for w in range(min(sim.num_worlds, 64)))
                wsel = gui.add_dropdown("world", worlds, initial_value=str(self.world))
                wsel.on_update(lambda e: self.submit(lambda: self._set_world(int(wsel.value))))
            reset = gui.add_button("Reset")
            reset.on_click(lambda e: self.submit(lambda: self._reset(None)))
            self.seed_box = gui.add_number("seed", 0, min=0, step=1)
            reseed = gui.add_button("Reseed")
            reseed.on_click(lambda e: self.submit(lambda: self._reset(int(self.seed_box.value))))
        with gui.add_folder("Look"):
            options = ["speed", "type"] + (["color"] if "color" in sim.state.channels else []) + sorted(
                k for k, v in sim.state.channels.items() if v.is_floating_point() and k != "color")
            current = self.renderer.color_by if self.renderer.color_by in options else "speed"
            self.renderer.color_by = current
            color = gui.add_dropdown("colour by", tuple(options), initial_value=current)
            color.on_update(lambda e: self._set_color(color.value))
            self.legend_html = gui.add_html("")
            size = gui.add_slider("point size", self.extent / 2000, self.extent / 20, self.extent / 2000,
                                  self.point_size)
            size.on_update(lambda e: setattr(self, "point_size", float(size.value)))
            shape = gui.add_dropdown("shape", tuple(SHAPES), initial_value=self.shape)
            shape.on_update(lambda e: self.submit(lambda: self._set_shape(shape.value)))
            trail = gui.add_slider("trail length", 0, 60, 1, self.trail_length)
            trail.on_update(lambda e: self.submit(lambda: self._set_trails(int(trail.value))))
            bonds = gui.add_checkbox("connection lines", self.show_bonds)
            bonds.on_update(lambda e: setattr(self, "show_bonds", bool(bonds.value)))
            box = gui.add_checkbox("box", self.show_box)
            box.on_update(lambda e: self.submit(lambda: self._set_box(bool(box.value))))
            blend = gui.add_dropdown("blend", BLENDS, initial_value=self.blend,
                                     hint="additive: glow (emulated in the browser, exact in recordings)")
            blend.on_update(lambda e: setattr(self, "blend", blend.value))
            has_hash = overlays.grid_of(sim) is not None
            grid = gui.add_checkbox("hash grid cells", self.show_grid and has_hash, disabled=not has_hash,
                                    hint="the spatial hash's occupied cells" if has_hash else "no rule reads neighbors: no hash")
            grid.on_update(lambda e: self.submit(lambda: self._set_grid(bool(grid.value))))
            if sim.scene.fields:
                self._build_field_gui(gui)
        with gui.add_folder("Record", expand_by_default=False):
            self.record_frames = gui.add_number("frames (0: until Stop)", 90, min=0, step=1)
            self.record_every = gui.add_number("every k steps", 1, min=1, step=1)
            self.record_traj = gui.add_checkbox("trajectory (.npz)", False)
            self.record_button = gui.add_button("Record")
            self.record_button.on_click(lambda e: self.submit(self._record_button))
            self.record_status = gui.add_markdown(f"GIF (and MP4 with imageio-ffmpeg) into `{self.record_dir}/`")
        self.sliders: dict[str, Any] = {}
        with gui.add_folder("Rules"):
            for p in panel.rule_params(sim, self.world):
                slider = gui.add_slider(p.label, p.low, p.high, p.step, p.value,
                                        hint=f"check: {p.check}" + (" (per world: this world only)" if p.per_world else ""))
                slider.on_update(self._slider_handler(p, slider))
                self.sliders[p.key] = slider
        with gui.add_folder("Python", expand_by_default=False):
            self.python = gui.add_markdown(self._python_text())
        with gui.add_folder("Inspector"):
            self.inspector = gui.add_markdown("click a particle")
            follow = gui.add_checkbox("camera follows it", self.follow)
            follow.on_update(lambda e: setattr(self, "follow", bool(follow.value)))
            clear = gui.add_button("Clear selection")
            clear.on_click(lambda e: self.submit(self._clear_selection))
            gui.add_markdown("Drag: orbit · right-drag: pan · wheel: zoom · click: inspect · "
                             "shift-drag / ctrl-drag: mouse left / right button (the scene's mouse inputs)")

    def _build_field_gui(self, gui) -> None:
        sim = self.sim
        names = ("",) + tuple(sim.scene.fields)
        current = self.backdrop.name if self.backdrop else ""
        drop = gui.add_dropdown("field backdrop", names, initial_value=current)
        drop.on_update(lambda e: self.submit(lambda: self._set_backdrop(name=drop.value)))
        pal = gui.add_dropdown("palette", tuple(visuals.PALETTES), initial_value=self.palette)
        pal.on_update(lambda e: self.submit(lambda: self._set_backdrop(palette=pal.value)))
        if any(g.dim == 3 for g in sim.scene.fields.values()):
            grid = sim.scene.fields[current] if current else next(iter(sim.scene.fields.values()))
            axis = gui.add_dropdown("slice axis", ("x", "y", "z"), initial_value="z")
            index = gui.add_slider("slice index", 0, max(max(grid.shape) - 1, 1), 1, grid.shape[-1] // 2)
            axis.on_update(lambda e: self.submit(lambda: self._set_backdrop(axis="xyz".index(axis.value))))
            index.on_update(lambda e: self.submit(lambda: self._set_backdrop(index=int(index.value))))

    def _set_backdrop(self, **changes: Any) -> None:
        """Change the field backdrop (``name`` "" removes it; ``palette``, ``axis``, ``index``)."""
        name = changes.pop("name", self.backdrop.name if self.backdrop else "")
        if "palette" in changes:
            self.palette = changes["palette"]
        if not name:
            self.backdrop = None
        else:
            old = self.backdrop if self.backdrop and self.backdrop.name == name else overlays.Backdrop(name)
            grid = self.sim.scene.fields[name]
            spec = overlays.Backdrop(name, old.component, changes.get("axis", old.axis), changes.get("index", old.index),
                                     self.palette, old.value_range)
            if grid.dim == 3 and spec.index is not None:
                spec.index = min(spec.index, grid.shape[spec.axis] - 1)
            self.backdrop = spec
        if self._backdrop_handle is not None:
            self._backdrop_handle.remove()
            self._backdrop_handle = None

    def _set_grid(self, on: bool) -> None:
        self.show_grid = on
        if not on and "/hash_grid" in self._lines:
            self._lines.pop("/hash_grid").remove()
            self.grid_cells = None

    # ------------------------------------------------------------------ recording
    def record(self, path: str, frames: int | None = 90, *, every: int = 1, trajectory: bool = False,
               video: bool = True, mp4: bool = True, size: tuple[int, int] = (360, 360), fps: int = 30) -> Recording:
        """Record what the viewer shows: ``frames`` frames (None: until :meth:`stop_recording`), one
        every ``every`` steps, drawn by the offline renderer with the viewer's current colouring,
        trails, connection lines, blend mode, field backdrop and camera direction, written to
        ``STEM.gif`` (and ``STEM.mp4`` where imageio-ffmpeg is installed: else the recording's
        ``notes`` say so) and, with ``trajectory``, ``STEM.npz`` (see
        :mod:`rdpe_torch.viewer.recording`). The viewer's loop captures the frames (start it with
        :meth:`start` or :meth:`run`); ``recording.wait()`` blocks until the files are written.
        ``size`` is ``(height, width)`` in pixels. A 3D field's slice is not drawn in the video
        (the offline renderer has no slices; the notes say so)."""
        if self.recording is not None and not self.recording.done.is_set():
            raise RuntimeError("record: a recording is already running; stop_recording() ends it")
        renderer = self.recording_renderer(size) if video or trajectory else None
        rec = Recording(path, frames=frames, every=every, world=self.world, renderer=renderer, video=video, mp4=mp4,
                        trajectory=trajectory, fps=fps)
        if video and self.backdrop is not None and renderer.field_grid is None:
            rec.notes.append(f"the 3D field {self.backdrop.name!r} is not drawn in the video (the offline renderer "
                             "has no slices)")
        Path(rec.stem).parent.mkdir(parents=True, exist_ok=True)
        self.recording = self.last_recording = rec
        return rec

    def stop_recording(self) -> list[str]:
        """End the recording in progress (if any) and write its files; returns their paths."""
        rec, self.recording = self.recording, None
        if rec is None:
            return []
        written = rec.finish()
        self._show_recording(rec)
        return written

    def recording_renderer(self, size: tuple[int, int] = (360, 360)) -> Renderer:
        """An offline renderer drawing what the viewer shows now (see :meth:`record`)."""
        sim = self.sim
        h, w = size
        field = self.backdrop.name if self.backdrop else None
        kw: dict[str, Any] = {"size": (int(h), int(w)), "color_by": self.renderer.color_by,
                              "trails": self.trail_length if self.trail_length >= 2 else 0,
                              "trail_limit": self.trail_limit, "bonds": self.show_bonds, "blend": self.blend,
                              "legend": True, "scale_by": self.renderer.scale_by, "value_range": self.renderer.value_range}
        if not self.show_box:
            kw["box_color"] = None
        if self.dim == 3:
            position, look_at = self.server.initial_camera.position, self.server.initial_camera.look_at
            clients = list(self.server.get_clients().values())
            if clients:
                position, look_at = clients[0].camera.position, clients[0].camera.look_at
            kw["azimuth"], kw["elevation"] = camera_angles(position, look_at)
            kw["projection"] = "perspective"
        fit = 0.95 if self.dim == 2 else 0.8
        kw["radius"] = max(1.0, 0.5 * self.point_size * min(h, w) * fit / self.extent)
        if field is not None and sim.scene.fields[field].dim == 3:
            field = None  # the offline renderer draws a 3D field only as its z-mean from the front
        renderer = Renderer.for_scene(sim, field=field, **kw)
        if field is None:
            renderer.field_grid = None
        else:
            renderer.field_component = self.backdrop.component
        return renderer

    def _record_button(self) -> None:
        if self.recording is not None and not self.recording.done.is_set():
            self.stop_recording()
            return
        frames = int(self.record_frames.value) or None
        stamp = time.strftime("%Y%m%d-%H%M%S")
        path = Path(self.record_dir) / f"{self.preset or 'scene'}-{stamp}.gif"
        try:
            self.record(str(path), frames, every=max(1, int(self.record_every.value)),
                        trajectory=bool(self.record_traj.value))
        except (ValueError, ImportError, RuntimeError) as err:
            self.record_status.content = f"**not recording**: {err}"
            return
        self.record_button.label = "Stop"
        self.record_status.content = "recording..."

    def _capture(self) -> None:
        """One frame of the recording in progress, when it is due (called after each advance)."""
        rec = self.recording
        if rec is None or not rec.due(self.steps_done):
            return
        rec.capture(self.sim, self.steps_done)
        if rec.done.is_set():
            self.recording = None
            self._show_recording(rec)
        elif rec.count % 10 == 1:
            self.record_status.content = rec.describe()

    def _show_recording(self, rec: Recording) -> None:
        self.record_status.content = rec.describe()
        self.record_button.label = "Record"

    # ------------------------------------------------------------------ notebooks
    def _repr_html_(self) -> str:
        """The viewer inline in a Jupyter cell: an iframe on its URL."""
        return self.iframe_html()

    def iframe_html(self, height: int = 600) -> str:
        """An ``<iframe>`` of the viewer (``height`` in pixels, the cell's full width)."""
        if isinstance(height, bool) or not isinstance(height, int) or height < 50:
            raise ValueError(f"height: expected an int of at least 50 pixels, got {height!r}")
        return (f'<iframe src="{self.url}" width="100%" height="{height}" frameborder="0" '
                f'allow="fullscreen" style="border:0"></iframe>'
                f'<div style="font-size:11px">rdpe-torch viewer at <a href="{self.url}" target="_blank">{self.url}</a>'
                f' (remote: ssh -N -L {self.port}:localhost:{self.port} USER@HOST)</div>')

    def show_in_notebook(self, height: int = 600):
        """Display the viewer in the current Jupyter cell (and return the HTML object)."""
        from IPython.display import HTML, display  # noqa: PLC0415

        html = HTML(self.iframe_html(height))
        display(html)
        return html

    def _python_text(self) -> str:
        return "```python\n" + (panel.python_snippet(self.sim, self.world) or "# no parameters") + "\n```"

    def _slider_handler(self, param: panel.Param, slider):
        def handler(_event) -> None:
            value = float(slider.value)
            self.submit(lambda: self._set_param(param, value))
        return handler

    def _set_param(self, param: panel.Param, value: float) -> None:
        try:
            panel.apply_param(self.sim, param, value, self.world if param.per_world else None)
        except (ValueError, TypeError) as err:
            self.status.content = f"**rejected**: {err}"
            return
        self.python.content = self._python_text()

    def _toggle(self) -> None:
        self.running = not self.running
        self.pause_button.label = "Pause" if self.running else "Run"

    def _one_step(self) -> None:
        self.running = False
        self.pause_button.label = "Run"
        self._step_once += 1

    def _set_world(self, world: int) -> None:
        self.world = world
        if self.trails:
            self.trails.clear()
        self._build_gui()

    def _reset(self, seed: int | None) -> None:
        self.driver.reset(seed)
        if self.trails:
            self.trails.clear()

    def _switch(self, name: str) -> None:
        if self.make_preset is None or name == self.preset:
            return
        sim = self.make_preset(name)
        self.driver = SimDriver(sim)
        self.preset, self.selected = name, None
        self._color_by, self._field_choice = None, None
        self._lines = {}
        self._setup_scene()

    def _set_color(self, by: str) -> None:
        self.renderer.color_by = by
        self.renderer._cache.pop("color_top", None)

    def _set_shape(self, shape: str) -> None:
        self.shape = shape
        for cloud in self._clouds:
            if cloud is not None:
                cloud.point_shape = SHAPES[shape]

    def _set_trails(self, length: int) -> None:
        self.trail_length = length
        self.trails = visuals.Trails(length, self.trail_limit) if length >= 2 else None
        if length < 2 and "/trails" in self._lines:
            self._lines.pop("/trails").remove()

    def _set_box(self, on: bool) -> None:
        self.show_box = on
        self._box.visible = on

    def _clear_selection(self) -> None:
        self.selected = None
        self.inspector.content = "click a particle"

    # ------------------------------------------------------------------ mouse
    def _on_click(self, event) -> None:
        index = panel.pick(self._shown_points, torch.tensor(event.ray_origin), torch.tensor(event.ray_direction))
        if index is not None:
            chosen = int(self.shown_slots()[index])
            self.submit(lambda: self._select(chosen))

    def shown_slots(self) -> Tensor:
        """The slot (particle index) of each point of the last frame, ``[M]`` int64 on the CPU
        (``arange(M)`` where every slot was shown)."""
        if self._shown_index is None:
            return torch.arange(len(self._shown_points))
        return self._shown_index

    def _select(self, index: int) -> None:
        self.selected = index
        self._update_inspector()

    def _drag_handler(self, button: str):
        def handler(event) -> None:
            if not all(k in self.sim.inputs for k in ("mouse_x", "mouse_y")):
                return
            x, y, z = (float(v) for v in event.end_position)
            down = 0.0 if event.phase == "end" else 1.0
            self.submit(lambda: self._set_mouse(button, (x, y, z), down))
        return handler

    def _set_mouse(self, button: str, where: tuple[float, float, float], down: float) -> None:
        values = {"mouse_x": where[0], "mouse_y": where[1], "mouse_z": where[2] if self.dim == 3 else 0.0, button: down}
        self.sim.set_inputs(**{k: v for k, v in values.items() if k in self.sim.inputs})

    # ------------------------------------------------------------------ the loop
    def _loop(self) -> None:
        next_frame = 0.0
        stepping = 0.0  # seconds spent stepping since the last frame
        other = _other_threads_cpu()
        while not self._stop.is_set():
            while self._commands:
                self._commands.pop(0)()
            stepped = bool(self.running or self._step_once)
            if stepped:
                steps = self.steps_per_frame if self.running else 1
                self._step_once = max(0, self._step_once - 1)
                t0 = time.perf_counter()
                self.driver.advance(steps)
                spent = time.perf_counter() - t0
                stepping += spent
                self.stepping_seconds += spent
                self.steps_done += steps
                if self.recording is not None:
                    self._capture()
                # the frame budget: frames take at most `max_overhead` of the time (a frame costs
                # `frame_cost`: its wall time here plus the CPU time viser's threads spent since the
                # previous frame), so the simulation runs at least (1 - max_overhead) of its bare speed;
                # while running, the loop steps until the next frame is due too (it never idles)
                if self.running and (stepping < self.frame_cost * (1 - self.max_overhead) / self.max_overhead
                                     or time.monotonic() < next_frame):
                    continue
            now = time.monotonic()
            period = 1.0 / self.max_fps if stepped else max(1.0 / self.max_fps, 0.25)
            if now < next_frame:  # paused, or one step: wait for the frame time
                self._stop.wait(next_frame - now) if stepped else time.sleep(min(next_frame - now, 0.01))
                if not stepped and time.monotonic() < next_frame:
                    continue
            t0 = time.perf_counter()
            self.send_frame()
            cost = time.perf_counter() - t0
            self.frame_seconds += cost
            now_other = _other_threads_cpu()
            sender = max(0.0, now_other - other)  # serializing and sending the previous frames
            other = now_other
            self.sender_cpu_seconds += sender
            cost += sender
            self.frame_cost = cost if self.frames_sent <= 2 else 0.8 * self.frame_cost + 0.2 * cost
            stepping = 0.0
            # on the clock of frame times (a frame sent late does not delay the next ones, so the
            # rate reaches max_fps), unless a whole period behind: then from now
            next_frame = next_frame + period if now - next_frame < period else now + period

    def send_frame(self) -> None:
        """Send the current state of the shown world (particles, lines, inspector, status).

        Per frame the particles cost one device-to-host copy: float16 positions and uint8 colours
        packed into one byte buffer, the ``M x 3`` positions then the ``M x 3`` colours (M = the
        particles shown; every slot where the scene has no ``alive`` or ``scale`` channel, so no
        mask and no sync is needed to choose them). Lines copy what they need only when they are
        drawn; viser skips arrays that did not change (type colours of a still scene)."""
        sim = self.sim
        w = self.world
        state = sim.state
        one = state if state.pos.shape[0] == 1 else state.select_worlds(torch.tensor([w], device=state.device))
        pos = one.pos[0].detach()
        colors = self._frame_colors(one)
        scale = one.get("scale") if self.renderer.scale_by == "scale" else None
        scaled = scale is not None and scale.dim() == 2
        pos3 = pos.to(torch.float32)
        if self.dim == 2:
            pos3 = torch.cat([pos3, torch.zeros_like(pos3[:, :1])], 1)
        index = None  # every slot is shown
        level_cpu = None
        top = 1.0
        if one.alive is not None or scaled:
            visible = one.alive_mask()[0].clone()
            if scaled:
                size = scale[0].detach().to(torch.float32)
                visible &= size > 0
                top = max(float(size.max()), 1e-12) if size.numel() else 1.0
            index = visible.nonzero().squeeze(1)
        shown_pos, shown_col = (pos3, colors) if index is None else (pos3[index], colors[index])
        m = shown_pos.shape[0]
        packed = to_host(torch.cat([shown_pos.to(torch.float16).reshape(-1).view(torch.uint8), shown_col.reshape(-1)]))
        pts16 = packed[:6 * m].view(torch.float16).view(m, 3)  # both parts contiguous: no copy on the host
        col_cpu = packed[6 * m:].view(m, 3)
        if scaled:
            size = scale[0].detach().to(torch.float32)[index]
            level_cpu = (size / top * SCALE_LEVELS).ceil().long().clamp(1, SCALE_LEVELS).cpu()
        if self.blend == "additive":
            col_cpu = visuals.additive_colors(pts16.to(torch.float32), col_cpu, self.point_size)
        self._shown_points, self._shown_index = pts16, (None if index is None else index.cpu())
        with self.server.atomic():
            if level_cpu is None:
                self._cloud(0, pts16.numpy(), col_cpu.numpy(), self.point_size)
                for k in range(1, SCALE_LEVELS):
                    self._cloud(k, pts16[:0].numpy(), col_cpu[:0].numpy(), self.point_size)
            else:
                for k in range(SCALE_LEVELS):
                    mask = level_cpu == k + 1
                    self._cloud(k, pts16[mask].numpy(), col_cpu[mask].numpy(), self.point_size * top * (k + 1) / SCALE_LEVELS)
            self._send_lines(pos3, colors, one)
            self._send_shapes()
            if self.show_grid:
                self._send_grid()
            if self.backdrop is not None and (self._backdrop_handle is None or self.frames_sent % 3 == 0):
                self._send_backdrop()
            if self.selected is not None:
                self._update_inspector()
        self.frames_sent += 1
        self._update_status()
        if self.frames_sent % 10 == 0:
            self._update_legend(one)

    def _frame_colors(self, one) -> Tensor:
        """``[N, 3]`` uint8 colours of the shown world; a colour scale's robust range (a quantile)
        is recomputed every 10th frame and kept in between, and the colours of a scale (speed or
        a channel) every ``color_every``-th frame (default 2: they lag the positions by at most one
        frame; unchanged colours are not sent again)."""
        r = self.renderer
        key = (r.color_by, self.world, one.pos.shape[1], id(self.sim))
        cached = self._colors_cache
        if (cached is not None and cached[0] == key and r.color_by not in (None, "color", "type", "index")
                and self.frames_sent - cached[1] < self.color_every):
            return cached[2]
        colors = self._compute_colors(one)
        self._colors_cache = (key, self.frames_sent, colors)
        return colors

    def _compute_colors(self, one) -> Tensor:
        r = self.renderer
        if self.frames_sent % 10 and r.value_range is None and "color_top" in r._cache:
            r.value_range = (r._cache.get("color_low", 0.0), r._cache["color_top"])
            try:
                return r.colors(one)[0]
            finally:
                r.value_range = None
        return r.colors(one)[0]

    def _cloud(self, k: int, pts: np.ndarray, cols: np.ndarray, size: float) -> None:
        cloud = self._clouds[k]
        if cloud is None:
            if len(pts) == 0:
                return
            self._clouds[k] = self.server.scene.add_point_cloud(
                f"/particles/{k}", pts, cols, point_size=size, point_shape=SHAPES[self.shape], precision="float16",
                point_shading="gradient" if self.shape == "sphere" else "flat")
            return
        assign(cloud, "points", pts)
        assign(cloud, "colors", cols)
        if cloud.point_size != size:
            cloud.point_size = size

    def _send_lines(self, pos3: Tensor, colors: Tensor, one) -> None:
        """Bond lines and trails (positions ``[N, 3]`` and colours ``[N, 3]`` on the sim's device)."""
        pairs = visuals.bond_pairs(self.sim.rules, one, 0) if self.show_bonds and self._has_bonds else None
        if pairs is not None and len(pairs):
            pairs = pairs.cpu()
            self._add_lines("/bonds", pos3.cpu()[pairs].numpy(), colors.cpu()[pairs].numpy(), width=1.5)
        elif "/bonds" in self._lines:
            self._lines.pop("/bonds").remove()
        if self.trails is not None:
            pos_cpu, col_cpu = pos3.cpu(), colors.cpu()
            if getattr(self, "_trail_step", None) != self.steps_done:  # paused: the trails stay as they are
                self.trails.push(pos_cpu, one.alive_mask()[0].cpu())
                self._trail_step = self.steps_done
            start, end, age = self.trails.segments(torch.cat([self._half_box, torch.tensor([1.0])])[:3])
            if len(start):
                fade = (1.0 - age / self.trail_length)[:, None]
                base = col_cpu[self.trails.last_index].to(torch.float32)
                c = (base * fade + 12.0 * (1 - fade)).round().clamp(0, 255).to(torch.uint8)
                pts = torch.stack([start, end], 1).numpy()
                self._add_lines("/trails", pts, torch.stack([c, c], 1).numpy(), width=1.0)

    def _send_grid(self) -> None:
        """The spatial hash's occupied cells of the shown world, as box outlines."""
        got = overlays.hash_cells(self.sim, self.world)
        if got is None:
            return
        self.grid_cells, segments = got
        if len(segments):
            self._add_lines("/hash_grid", segments, np.full(segments.shape, (70, 150, 90), dtype=np.uint8)[..., :3],
                            width=1.0)
        elif "/hash_grid" in self._lines:
            self._lines.pop("/hash_grid").remove()

    def _send_backdrop(self) -> None:
        """The field backdrop (a 2D field under the particles, or a 3D field's slice)."""
        spec = self.backdrop
        self.backdrop_image = img = overlays.backdrop_image(self.sim, self.world, spec, behind=self.extent * 1e-3)
        handle = self._backdrop_handle
        if handle is not None and getattr(handle, "_pose", None) == (img.position, img.wxyz, img.image.shape):
            handle.image = img.image
            return
        if handle is not None:
            handle.remove()
        handle = self.server.scene.add_image("/backdrop", img.image, img.width, img.height, format="png",
                                             position=img.position, wxyz=img.wxyz, cast_shadow=False,
                                             receive_shadow=False)
        handle._pose = (img.position, img.wxyz, img.image.shape)
        self._backdrop_handle = handle

    def _send_shapes(self) -> None:
        for k, shape in enumerate(self.driver.shapes()):
            center = shape.center[self.world].detach().to(torch.float32).cpu()
            if self.dim == 2:
                center = torch.cat([center, torch.zeros(1)])
            radius = shape.radius[self.world] if isinstance(shape.radius, Tensor) and shape.radius.dim() else shape.radius
            name = f"/shapes/{k}"
            handle = self._lines.get(name)
            pts = center[None].numpy().astype(np.float32)
            if handle is None:
                self._lines[name] = self.server.scene.add_point_cloud(
                    name, pts, np.asarray(shape.color, dtype=np.uint8)[None], point_size=2 * float(radius),
                    point_shape="circle", point_shading="flat")
            else:
                handle.points = pts

    def _update_inspector(self) -> None:
        if self.selected is None:
            return
        values = panel.particle_channels(self.sim.state, self.world, self.selected)
        rows = []
        for k, v in values.items():
            text = ", ".join(f"{x:.4g}" if isinstance(x, float) else str(x) for x in v) if isinstance(v, list) else (
                f"{v:.4g}" if isinstance(v, float) else str(v))
            rows.append(f"| {k} | {text} |")
        self.inspector.content = f"**particle {self.selected}** (world {self.world})\n\n| channel | value |\n|---|---|\n" + \
            "\n".join(rows)
        if self.follow and "pos" in values:
            p = list(values["pos"]) + ([0.0] if self.dim == 2 else [])
            for client in self.server.get_clients().values():
                client.camera.look_at = tuple(p)

    def _update_status(self) -> None:
        now = time.monotonic()
        self._rate_window.append((now, self.steps_done, self.frames_sent))
        while len(self._rate_window) > 2 and now - self._rate_window[0][0] > 2.0:
            self._rate_window.pop(0)
        t0, s0, f0 = self._rate_window[0]
        span = max(now - t0, 1e-9)
        self.steps_per_second = (self.steps_done - s0) / span
        self.frames_per_second = (self.frames_sent - f0) / span
        if self.frames_sent % 5 == 0:
            sim = self.sim
            self.status.content = (
                f"step {self.steps_done} · t = {float(sim.time[self.world]):.3f} s · "
                f"{self.steps_per_second:.0f} steps/s · {self.frames_per_second:.0f} frames/s · "
                f"{sim.num_particles} particles × {sim.num_worlds} world(s) on {sim.device}"
                + ("" if self.running else " · **paused**"))

    def _update_legend(self, one) -> None:
        lg = visuals.legend(self.renderer, one)
        if lg.kind == "types":
            items = "".join(f'<span style="display:inline-block;margin-right:8px"><span style="display:inline-block;'
                            f'width:10px;height:10px;background:rgb{rgb};margin-right:3px"></span>{label}</span>'
                            for label, rgb in lg.entries)
            html = f'<div style="font-size:12px">{items}</div>'
        elif lg.kind == "scale":
            stops = ", ".join(f"rgb({int(r)},{int(g)},{int(b)})" for r, g, b in VIRIDIS.tolist())
            html = (f'<div style="font-size:12px">{lg.title}<div style="height:10px;background:linear-gradient(to right, '
                    f'{stops})"></div><span>{lg.low:.3g}</span><span style="float:right">{lg.high:.3g}</span></div>')
        else:
            html = f'<div style="font-size:12px">{lg.title}</div>'
        if self.legend_html.content != html:
            self.legend_html.content = html


def _other_threads_cpu() -> float:
    """CPU seconds used so far by the process's Python threads other than this one and the main
    thread: viser's event loop (which serializes, compresses and sends the frames) and its
    callback workers. torch's own worker threads are not Python threads and are not counted."""
    total = 0.0
    skip = {threading.get_ident(), threading.main_thread().ident}
    for thread in threading.enumerate():
        if thread.ident is None or thread.ident in skip:
            continue
        try:
            total += time.clock_gettime(time.pthread_getcpuclockid(thread.ident))
        except (AttributeError, OSError, ValueError):  # not on this platform, or the thread ended
            continue
    return total


def view(sim, *, block: bool = True, **kw: Any) -> Viewer:
    """Show ``sim`` live in the browser (see :class:`Viewer` for the keywords). ``block=True``
    serves until Ctrl-C; ``block=False`` steps in a background thread and returns the viewer
    (``viewer.stop()`` ends it; ``viewer.iframe()`` embeds it in a notebook)."""
    viewer = Viewer(sim, **kw)
    if block:
        viewer.run()
        return viewer
    return viewer.start()


def cli_view(args) -> int:
    """``rdpe-torch view PRESET``: checks the arguments, builds the preset and serves it until Ctrl-C."""
    from ..presets import PRESETS, make  # noqa: PLC0415

    if args.preset not in PRESETS:
        raise ValueError(f"preset: unknown {args.preset!r}; choose from {', '.join(PRESETS)}")
    if args.n is not None and args.n < 1:
        raise ValueError(f"--n: expected at least 1 particle, got {args.n}")
    if not 0 <= args.port <= 65535:
        raise ValueError(f"--port: expected 0..65535, got {args.port}")
    if args.seed < 0 or args.trails < 0:
        raise ValueError(f"--seed/--trails: expected non-negative ints, got {args.seed}/{args.trails}")
    if PRESETS[args.preset].num_particles == 0:
        raise ValueError(f"preset: {args.preset} is a field scene with no particles; the viewer draws particles")
    _viser()  # the extra, before building anything

    def build(name: str):
        n = args.n if name == args.preset else None
        return make(name, n, seed=args.seed, device=args.device)

    names = tuple(k for k, p in PRESETS.items() if p.num_particles > 0)
    viewer = Viewer(build(args.preset), port=args.port or 8080, host=args.host, trails=args.trails, presets=names,
                    make_preset=build, preset=args.preset)
    viewer.run()
    return 0
