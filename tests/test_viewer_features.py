"""The viewer's recording, additive blending, hash-grid view, field backdrops and notebook form,
without a browser (viser's server runs; nothing connects)."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch

import rdpe_torch as rt
from rdpe_torch import visuals
from rdpe_torch.render import Renderer
from rdpe_torch.viewer import overlays
from rdpe_torch.viewer.recording import Recording, camera_angles


def _viewer(sim, port, **kw):
    pytest.importorskip("viser", reason="the view extra is not installed (pip install 'rdpe-torch[view]')")
    from rdpe_torch.viewer import Viewer  # noqa: PLC0415

    return Viewer(sim, port=port, verbose=False, **kw)


# ----------------------------------------------------------------------------- recording
def test_record_from_the_viewer_writes_gif_mp4_and_a_trajectory(tmp_path):
    imageio = pytest.importorskip("imageio.v2")
    sim = rt.make("bouncing", 40, seed=1)
    viewer = _viewer(sim, 8330, trails=4, color_by="type")
    try:
        viewer.start()
        viewer.show_bonds = False
        rec = viewer.record(str(tmp_path / "clip.gif"), frames=6, every=2, trajectory=True, size=(48, 64))
        assert rec.wait(120), "the recording did not finish"
    finally:
        viewer.stop()
    assert rec.renderer.trails == 4 and rec.renderer.size == (48, 64)  # the viewer's settings
    assert not rec.renderer.bonds and rec.renderer.color_by == "type" and rec.renderer.blend == "opaque"
    viewer.blend = "additive"
    assert viewer.recording_renderer().blend == "additive"
    gif = imageio.mimread(str(tmp_path / "clip.gif"))
    assert len(gif) == 6 and gif[0].shape[:2] == (48, 64)
    assert any(not np.array_equal(gif[0], g) for g in gif[1:])  # the balls move
    mp4_ok = (tmp_path / "clip.mp4").exists()
    assert mp4_ok or any("imageio-ffmpeg" in n for n in rec.notes)
    traj = np.load(tmp_path / "clip.npz")
    b, n, d = sim.state.pos.shape
    assert traj["pos"].shape == (6, b, n, d) and traj["alive"].shape == (6, b, n)
    assert traj["colors"].shape == (6, b, n, 3) and traj["colors"].dtype == np.uint8
    assert np.all(np.diff(traj["step"]) == 2)
    assert not np.allclose(traj["pos"][0], traj["pos"][-1])
    # the video frames are the offline renderer's drawing of the recorded positions
    plain = Renderer.for_scene(sim, size=(48, 64), color_by=rec.renderer.color_by, azimuth=rec.renderer.azimuth,
                               elevation=rec.renderer.elevation, radius=rec.renderer.radius, legend=True,
                               value_range=rec.renderer.value_range)
    state = sim.state.replace(pos=torch.as_tensor(traj["pos"][0]), vel=sim.state.vel)
    first = plain(state, [0])[0]
    assert torch.equal(first, rec.images[0])  # the first frame has no trail yet


def test_a_recording_says_when_mp4_cannot_be_written(tmp_path, monkeypatch):
    pytest.importorskip("imageio.v2")
    from rdpe_torch.viewer import recording  # noqa: PLC0415

    real = recording.writer_modules

    def no_ffmpeg(suffix=".gif"):
        if suffix.lstrip(".") == "mp4":
            raise ImportError("MP4 output needs imageio-ffmpeg: pip install 'rdpe-torch[viz]'")
        return real(suffix)

    monkeypatch.setattr(recording, "writer_modules", no_ffmpeg)
    sim = rt.make("boids", 30, seed=0)
    rec = Recording(tmp_path / "x.gif", frames=3, renderer=Renderer.for_scene(sim, size=(32, 32)))
    for step in range(3):
        sim.step()
        rec.capture(sim, step)
    assert rec.done.is_set() and rec.written == [f"{tmp_path / 'x'}.gif"]
    assert not (tmp_path / "x.mp4").exists() and "imageio-ffmpeg" in rec.describe()
    with pytest.raises(ValueError, match="path"):
        Recording(tmp_path / "x.avi", frames=3, renderer=Renderer.for_scene(sim))
    with pytest.raises(ValueError, match="frames"):
        Recording(tmp_path / "x.gif", frames=0, renderer=Renderer.for_scene(sim))


def test_camera_angles_invert_the_renderers_view_direction():
    for az, el in ((30.0, 20.0), (-120.0, 45.0), (0.0, -10.0)):
        a, e = np.radians(az), np.radians(el)
        direction = (np.sin(a) * np.cos(e), np.sin(e), np.cos(a) * np.cos(e))
        got = camera_angles(tuple(2 + 5 * np.asarray(direction)), (2.0, 2.0, 2.0))
        assert got == pytest.approx((az, el))


# ----------------------------------------------------------------------------- additive blending in the viewer
def test_additive_emulation_sums_colours_of_points_in_one_cube():
    pos = torch.tensor([[0.01, 0.01, 0.0], [0.02, 0.015, 0.0], [0.5, 0.5, 0.0]])
    colors = torch.tensor([[100, 20, 200], [100, 20, 200], [100, 20, 200]], dtype=torch.uint8)
    out = visuals.additive_colors(pos, colors, cell=0.05)
    assert out.tolist() == [[200, 40, 255], [200, 40, 255], [100, 20, 200]]


def test_viewer_sends_additive_colours_when_blend_is_additive():
    sim = rt.Simulation(3, [], dim=2, bounds=1.0)
    sim.set_state(sim.state.replace(pos=torch.tensor([[[0.0, 0.0], [0.001, 0.0], [0.6, 0.6]]])))
    viewer = _viewer(sim, 8331, color_by="type", point_size=0.05)
    try:
        viewer.send_frame()
        opaque = viewer._clouds[0].colors.copy()
        viewer.blend = "additive"
        viewer.send_frame()
        glow = viewer._clouds[0].colors
    finally:
        viewer.stop()
    assert (glow[:2].astype(int) > opaque[:2].astype(int)).any(-1).all()  # the overlapping pair is brighter
    assert np.array_equal(glow[2], opaque[2])


# ----------------------------------------------------------------------------- the hash grid's cells
def _drawn_cells(viewer, grid):
    edges = 4 if grid.dim == 2 else 12
    pts = np.asarray(viewer._lines["/hash_grid"].points, dtype=np.float64).reshape(-1, edges * 2, 3)[..., : grid.dim]
    low = pts.min(1)
    return {tuple(c) for c in np.round((low - np.asarray(grid.origin)) / np.asarray(grid.cell_size)).astype(int).tolist()}


@pytest.mark.parametrize("preset, dim", [("boids", 3), ("particle_life", 2)])
def test_hash_grid_view_draws_exactly_the_occupied_cells(preset, dim):
    sim = rt.make(preset, 300, seed=4, dim=dim)
    sim.run(3)
    grid = sim.search.grid
    viewer = _viewer(sim, 8332)
    try:
        viewer.send_frame()
        assert "/hash_grid" not in viewer._lines  # off by default
        viewer._set_grid(True)
        viewer.send_frame()
        drawn = _drawn_cells(viewer, grid)
    finally:
        viewer.stop()
    # independently: floor((x - origin) / cell), wrapped on periodic axes, clamped on open ones
    pos = sim.state.pos[0][sim.state.alive_mask()[0]].to(torch.float64).numpy()
    u = np.floor((pos - np.asarray(grid.origin)) / np.asarray(grid.cell_size))
    shape = np.asarray(grid.shape)
    u = np.where(np.asarray(grid.periodic), np.mod(u, shape), u)
    u = np.clip(u, 0, shape - 1).astype(int)
    expected = {tuple(c) for c in u.tolist()}
    assert drawn == expected and len(expected) > 5


def test_occupied_cells_skip_the_dead():
    grid = rt.spatial.Grid.covering(0.25, -1.0, 1.0, dim=2)
    pos = torch.tensor([[-0.9, -0.9], [0.1, 0.1], [0.12, 0.13], [0.9, 0.9]])
    alive = torch.tensor([True, True, True, False])
    cells = visuals.occupied_cells(grid, pos, alive)
    assert [tuple(c) for c in cells.tolist()] == sorted({tuple(c) for c in grid.cell_coords(pos[:3]).tolist()})
    assert len(cells) == 2


def test_hash_grid_of_a_scene_without_neighbor_rules_is_none():
    assert overlays.hash_cells(rt.Simulation(10, [], dim=2), 0) is None


# ----------------------------------------------------------------------------- field backdrops
def test_field_image_is_oriented_and_coloured_by_the_palette():
    plane = torch.arange(12, dtype=torch.float32).reshape(4, 3)  # [x 4, y 3]: value = 3 x + y
    image = visuals.field_image(plane, (0.0, 11.0), "gray")
    assert image.shape == (3, 4, 3)
    # columns along x, row 0 the highest y
    expected = np.round(255 * (3 * np.arange(4)[None, :] + np.arange(3)[::-1, None]) / 11).astype(np.uint8)
    assert np.array_equal(image[..., 0].numpy(), expected)
    with pytest.raises(ValueError, match="palette"):
        visuals.palette(torch.zeros(2), "rainbow")


def test_backdrop_of_a_2d_field_lies_under_the_particles():
    sim = rt.make("slime_mold", 50, seed=0)
    grid = sim.scene.fields["trail"]
    nx, ny = grid.shape
    ramp = torch.linspace(0, 1, nx)[:, None].expand(nx, ny)  # grows along x
    fields = {"trail": ramp[None, None].clone()}
    sim.set_state(sim.state.replace(fields=fields))
    viewer = _viewer(sim, 8333)
    try:
        viewer.send_frame()
        img = viewer.backdrop_image
        sent = viewer._backdrop_handle._image
    finally:
        viewer.stop()
    assert np.array_equal(sent, img.image) and img.image.shape == (ny, nx, 3)
    viridis = visuals.palette(torch.tensor([0.0, 1.0])).numpy()
    assert np.array_equal(img.image[0, 0], viridis[0]) and np.array_equal(img.image[0, -1], viridis[1])
    assert img.position[2] < 0 and (img.width, img.height) == (2.0, 2.0)
    # viser's image plane: local x (columns) -> world +x, local y (rows, downward) -> world -y
    rot = _matrix(img.wxyz)
    assert np.allclose(rot[:, 0], [1, 0, 0]) and np.allclose(rot[:, 1], [0, -1, 0])


def test_backdrop_of_a_3d_field_is_the_chosen_slice():
    sim = rt.make("pheromone_trails", 40, seed=0, dim=3)
    grid = sim.scene.fields["pheromone"]
    n = grid.shape
    x, y, z = torch.meshgrid(*(torch.arange(k, dtype=torch.float32) for k in n), indexing="ij")
    sim.set_state(sim.state.replace(fields={"pheromone": (x + 1000 * y + 1e6 * z)[None, None]}))
    spec = overlays.Backdrop("pheromone", axis=1, index=7, palette="gray", value_range=(0.0, 1e6 * n[2]))
    img = overlays.backdrop_image(sim, 0, spec)
    assert img.axes == (0, 2) and img.image.shape == (n[2], n[0], 3)
    expected = visuals.field_image((x + 1000 * y + 1e6 * z)[:, 7, :], spec.value_range, "gray").numpy()
    assert np.array_equal(img.image, expected)
    assert img.image[0, 0, 0] > img.image[-1, 0, 0]  # row 0 is the highest z
    cell = (grid.upper[1] - grid.lower[1]) / n[1]
    assert img.position[1] == pytest.approx(grid.lower[1] + 7.5 * cell)
    rot = _matrix(img.wxyz)
    assert np.allclose(rot[:, 0], [1, 0, 0]) and np.allclose(rot[:, 1], [0, 0, -1])
    with pytest.raises(ValueError, match="index"):
        overlays.backdrop_image(sim, 0, overlays.Backdrop("pheromone", axis=0, index=n[0]))


def _matrix(wxyz):
    w, x, y, z = wxyz
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


# ----------------------------------------------------------------------------- notebooks
def test_notebook_form_is_an_iframe_on_the_viewer_url():
    viewer = _viewer(rt.make("boids", 20), 8334)
    try:
        html = viewer._repr_html_()
        assert f'<iframe src="{viewer.url}"' in html and 'width="100%"' in html and 'height="600"' in html
        assert f"ssh -N -L {viewer.port}:localhost:{viewer.port}" in html
        assert 'height="300"' in viewer.iframe_html(300)
        with pytest.raises(ValueError, match="height"):
            viewer.iframe_html(0)
    finally:
        viewer.stop()


def test_show_in_notebook_displays_the_iframe(monkeypatch):
    import sys  # noqa: PLC0415
    import types  # noqa: PLC0415

    shown = []
    display = types.ModuleType("IPython.display")
    display.HTML = type("HTML", (), {"__init__": lambda self, data: setattr(self, "data", data)})
    display.display = shown.append
    ipython = types.ModuleType("IPython")
    ipython.display = display
    if "IPython" not in sys.modules:  # a stand-in where IPython is not installed
        monkeypatch.setitem(sys.modules, "IPython", ipython)
        monkeypatch.setitem(sys.modules, "IPython.display", display)
    viewer = _viewer(rt.make("boids", 20), 8343)
    try:
        html = viewer.show_in_notebook(400)
        assert html.data == viewer.iframe_html(400) and 'height="400"' in html.data
        if shown:
            assert shown == [html]
    finally:
        viewer.stop()


# ----------------------------------------------------------------------------- frames and their cost
def test_frames_show_only_living_scaled_particles_and_clicks_map_back():
    sim = rt.make("fire", 300, seed=1)
    sim.run(5)
    alive = sim.state.alive_mask().clone()
    alive[0, ::3] = False  # a third of the slots dead
    sim.set_state(sim.state.replace(alive=alive))
    viewer = _viewer(sim, 8335)
    try:
        viewer.send_frame()
        shown = alive[0] & (sim.state.get("scale")[0] > 0)
        sent = sum(len(c.points) for c in viewer._clouds if c is not None)
        assert sent == int(shown.sum()) and viewer.shown_slots().tolist() == shown.nonzero().squeeze(1).tolist()
        target = int(shown.nonzero()[5])
        p = sim.state.pos[0, target].tolist()
        click = type("Click", (), {"ray_origin": (p[0], p[1], p[2] + 3.0), "ray_direction": (0.0, 0.0, -1.0)})()
        viewer._on_click(click)
        viewer._commands.pop(0)()
        assert viewer.selected is not None and bool(shown[viewer.selected])
        got = sim.state.pos[0, viewer.selected]
        assert float((got[:2] - sim.state.pos[0, target, :2]).norm()) < 0.02  # the particle on that ray
    finally:
        viewer.stop()


def test_other_threads_cpu_sees_a_busy_thread():
    import threading  # noqa: PLC0415

    from rdpe_torch.viewer.server import _other_threads_cpu  # noqa: PLC0415

    stop = threading.Event()

    def busy():
        while not stop.is_set():
            pass

    t0 = _other_threads_cpu()
    worker = threading.Thread(target=busy, daemon=True)
    worker.start()
    time.sleep(0.4)
    t1 = _other_threads_cpu()
    stop.set()
    worker.join(timeout=5)
    assert t1 - t0 > 0.1  # the busy thread's CPU time (it shares the GIL with this one)


def test_the_frame_budget_counts_the_cpu_of_the_sending_threads():
    import threading  # noqa: PLC0415

    sim = rt.make("boids", 50, seed=0)
    viewer = _viewer(sim, 8336)
    stop = threading.Event()

    def sender():  # stands for viser's thread serializing and sending frames
        while not stop.is_set():
            pass

    worker = threading.Thread(target=sender, daemon=True)
    try:
        viewer.start()
        time.sleep(0.3)
        worker.start()
        time.sleep(0.8)
        viewer.stop_loop()
    finally:
        stop.set()
        worker.join(timeout=5)
        viewer.stop()
    assert viewer.sender_cpu_seconds > 0.1
    wall_per_frame = viewer.frame_seconds / viewer.frames_sent
    assert viewer.frame_cost > 2 * wall_per_frame  # the budget charges the sender's CPU to the frames


def test_scale_colours_are_recomputed_every_color_every_frames():
    sim = rt.make("bouncing", 100, seed=0)
    viewer = _viewer(sim, 8337, color_by="speed")
    calls = []
    real = viewer.renderer.colors
    viewer.renderer.colors = lambda state: calls.append(1) or real(state)
    try:
        for _ in range(6):
            sim.step()
            viewer.send_frame()
        assert len(calls) == 3  # frames 0, 2, 4
        viewer.color_every = 1
        viewer._set_color("type")
        for _ in range(2):
            viewer.send_frame()
        assert len(calls) == 5  # type colours (and color_every 1) every frame
    finally:
        viewer.stop()


def test_the_running_loop_never_idles_between_frames():
    sim = rt.make("boids", 50, seed=0)  # cheap steps and cheap frames: the frame rate cap binds
    viewer = _viewer(sim, 8338, max_fps=10)
    try:
        viewer.start()
        time.sleep(0.3)
        s0, f0, t0 = viewer.stepping_seconds, viewer.frame_seconds, time.perf_counter()
        time.sleep(1.0)
        busy = (viewer.stepping_seconds - s0 + viewer.frame_seconds - f0) / (time.perf_counter() - t0)
        frames = viewer.frames_sent
    finally:
        viewer.stop()
    assert busy > 0.8, busy  # stepping or drawing, not waiting for the frame time
    assert frames <= 10 * 1.6 + 3  # still at most max_fps frames a second


def test_a_recording_of_a_3d_field_says_its_slice_is_not_drawn(tmp_path):
    pytest.importorskip("imageio.v2")
    sim = rt.make("pheromone_trails", 30, seed=0, dim=3)
    viewer = _viewer(sim, 8339)
    try:
        assert viewer.backdrop is not None and viewer.backdrop.name == "pheromone"
        rec = viewer.record(str(tmp_path / "p.gif"), frames=2)
        assert rec.renderer.field_grid is None and any("not drawn" in n for n in rec.notes)
        viewer.send_frame()
        assert viewer.backdrop_image.image.shape[:2] == sim.scene.fields["pheromone"].shape[:2][::-1]
    finally:
        viewer.stop()


def test_panel_backdrop_controls_change_the_slice_and_remove_it():
    sim = rt.make("pheromone_trails", 30, seed=0, dim=3)
    n = sim.scene.fields["pheromone"].shape
    viewer = _viewer(sim, 8340)
    try:
        viewer.send_frame()
        assert viewer.backdrop_image.axes == (0, 1)  # default: the middle z slice
        viewer._set_backdrop(axis=0, index=3, palette="gray")
        viewer.send_frame()
        img = viewer.backdrop_image
        assert img.axes == (1, 2) and img.image.shape[:2] == (n[2], n[1])
        plane = sim.state.fields["pheromone"][0, 0, 3]
        assert np.array_equal(img.image, visuals.field_image(plane, None, "gray").numpy())
        assert np.array_equal(viewer._backdrop_handle._image, img.image)
        viewer._set_backdrop(name="")
        viewer.send_frame()
        assert viewer.backdrop is None and viewer._backdrop_handle is None
    finally:
        viewer.stop()


def test_the_record_button_records_into_record_dir_and_stops(tmp_path):
    pytest.importorskip("imageio.v2")
    sim = rt.make("boids", 40, seed=0)
    viewer = _viewer(sim, 8341, record_dir=str(tmp_path / "rec"))
    try:
        viewer.record_frames.value = 0  # until Stop
        viewer.record_traj.value = True
        viewer._record_button()
        assert viewer.record_button.label == "Stop" and viewer.recording is not None
        viewer.start()
        assert viewer.wait(lambda: viewer.recording.count >= 3, timeout=60)
        viewer.submit(viewer._record_button)  # Stop, from the loop's thread as the panel does
        assert viewer.wait(lambda: viewer.last_recording.done.is_set(), timeout=60)
    finally:
        viewer.stop()
    written = sorted(p.suffix for p in (tmp_path / "rec").iterdir())
    assert ".gif" in written and ".npz" in written
    assert viewer.record_button.label == "Record" and "wrote" in viewer.record_status.content


@pytest.mark.parametrize("task", ["Navigation", "MultiNavigation"])
def test_view_env_steps_single_and_multi_agent_tasks(task):
    pytest.importorskip("viser", reason="the view extra is not installed (pip install 'rdpe-torch[view]')")
    import rdpe_envs  # noqa: PLC0415

    from rdpe_torch.viewer import view_env  # noqa: PLC0415

    tasks = {**rdpe_envs.TASKS, **rdpe_envs.AGENT_TASKS}
    core = rdpe_envs.EnvCore(tasks[task](), 2, seed=0)
    viewer = view_env(core, block=False, port=8342, verbose=False)
    try:
        assert viewer.wait(lambda: viewer.frames_sent >= 3 and viewer.steps_done >= 3, timeout=60)
    finally:
        viewer.stop()
    assert viewer.driver.episode_return.shape[0] == 2
    assert any(k.startswith("/shapes/") for k in viewer._lines) == bool(core.task.shapes(core.sim, core.task_state))


# ----------------------------------------------------------------------------- what a frame sends
def test_assign_queues_what_viser_would_and_skips_unchanged_bytes():
    pytest.importorskip("viser", reason="the view extra is not installed (pip install 'rdpe-torch[view]')")
    import viser  # noqa: PLC0415

    from rdpe_torch.viewer.wire import assign  # noqa: PLC0415

    server = viser.ViserServer(port=8340, verbose=False)
    try:
        pts = np.arange(30, dtype=np.float16).reshape(10, 3)
        cols = np.zeros((10, 3), np.uint8)
        ours = server.scene.add_point_cloud("/ours", pts, cols, precision="float16")
        theirs = server.scene.add_point_cloud("/theirs", pts, cols, precision="float16")
        queued = {"ours": [], "theirs": []}
        for key, handle in (("ours", ours), ("theirs", theirs)):
            handle._queue_update = lambda name, value, key=key: queued[key].append((name, np.array(value)))
        frames = [pts + 1, pts + 1, pts[:4] * 2, -pts[:4] * 2]  # a change, none, a new count, a sign
        for frame in frames:
            assign(ours, "points", frame.copy())
            theirs.points = frame.copy()
        assert [n for n, _ in queued["ours"]] == [n for n, _ in queued["theirs"]] == ["points"] * 3
        for (_, a), (_, b) in zip(queued["ours"], queued["theirs"]):
            assert a.dtype == b.dtype and np.array_equal(a, b)
        assert np.array_equal(ours.points, theirs.points)
    finally:
        server.stop()


def test_a_frame_sends_the_shown_positions_and_colours():
    sim = rt.make("bouncing", 300, seed=2)
    viewer = _viewer(sim, 8341, color_by="type")
    try:
        sim.run(3)
        viewer.send_frame()
        cloud = viewer._clouds[0]
        pos = sim.state.pos[0].to(torch.float16).numpy()
        assert np.array_equal(cloud.points, pos)
        assert np.array_equal(cloud.colors, viewer.renderer.colors(sim.state)[0].numpy())
        sim.run(2)
        viewer.send_frame()
        assert np.array_equal(cloud.points, sim.state.pos[0].to(torch.float16).numpy())
    finally:
        viewer.stop()
