"""The viewer in a real browser: headless Chromium (Debian's chromium and chromium-driver, via
selenium; nothing is downloaded) opens the page; two screenshots show particles that moved; a
slider moved with the keyboard changes the simulation's parameter; a click on a particle shows
its channels. Skipped, with the reason, where chromium, selenium or viser is missing."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import torch

import rdpe_torch as rt

from browser import missing, open_browser, screenshot, wait_for

REASON = missing()
pytestmark = pytest.mark.skipif(REASON is not None, reason=f"browser test: {REASON}")


@pytest.mark.slow  # 35 s to start chromium and 200 s in all on this 2-core machine at load 10 (software WebGL)
def test_viewer_in_chromium_moves_slides_and_picks():
    from selenium.webdriver.common.action_chains import ActionChains  # noqa: PLC0415
    from selenium.webdriver.common.by import By  # noqa: PLC0415
    from selenium.webdriver.common.keys import Keys  # noqa: PLC0415

    from rdpe_torch.viewer import Viewer, panel  # noqa: PLC0415

    sim = rt.make("boids", 400, seed=2)
    viewer = Viewer(sim, port=8400, verbose=False, point_size=0.03, max_fps=10).start()
    driver = None
    t0 = time.monotonic()
    try:
        driver = open_browser(viewer.url, 1000, 700)
        print(f"browser open after {time.monotonic() - t0:.1f} s")
        assert wait_for(lambda: len(viewer.server.get_clients()) == 1 and viewer.frames_sent > 5)
        # 1. particles are drawn, and move between two screenshots
        time.sleep(1.5)
        first = screenshot(driver)
        time.sleep(1.5)
        second = screenshot(driver)
        scene = slice(None), slice(0, first.shape[1] * 2 // 3)  # the canvas left of the panel
        lit = (first[scene].max(-1) > 60).mean()
        assert lit > 0.002, f"no particles drawn ({lit:.4%} of the pixels lit)"
        changed = (np.abs(first[scene].astype(int) - second[scene].astype(int)).max(-1) > 30).mean()
        assert changed > 0.001, f"the particles did not move between screenshots ({changed:.4%} changed)"
        print(f"screenshots after {time.monotonic() - t0:.1f} s")
        # 2. a slider moved in the page changes the simulation's parameter (through set_params)
        before = sim.rules[1].strength  # Cohere.strength: 1.0, step 0.02
        thumb = driver.execute_script("""
            for (const t of document.querySelectorAll('[role=slider]')) {
                let row = t.parentElement;  // the slider's row: its nearest ancestor holding a label
                while (row && !row.querySelector('label, p')) row = row.parentElement;
                if (row && row.innerText.includes('Cohere.strength')) return t;
            }
            return null;""")
        assert thumb is not None, "no slider labelled Cohere.strength"
        driver.execute_script("arguments[0].scrollIntoView({block: 'center'})", thumb)
        thumb.click()
        for _ in range(5):
            thumb.send_keys(Keys.ARROW_RIGHT)
        slider = viewer.sliders["1:strength"]  # the server's copy of the page's slider
        assert wait_for(lambda: slider.value > before and sim.rules[1].strength == pytest.approx(slider.value),
                        timeout=15), f"the slider did not reach set_params: {before} -> {sim.rules[1].strength}"
        assert before < sim.rules[1].strength <= before + 5 * 0.02 + 1e-9  # keyboard steps of 0.02
        print(f"slider after {time.monotonic() - t0:.1f} s")
        # 3. a click on a particle shows its channels: pause, find a particle alone on screen, click it
        viewer.submit(viewer._toggle)
        assert wait_for(lambda: not viewer.running)
        # back to the spread-out start and one step shown: the viewer steps as fast as it can, so how far
        # the flock had gathered by now depended on the machine and the backend
        viewer.submit(lambda: viewer._reset(2))
        sent = viewer.frames_sent
        viewer.submit(viewer._one_step)
        assert wait_for(lambda: viewer.frames_sent > sent and int(sim.state.step[0]) <= 2)
        time.sleep(0.5)
        client = next(iter(viewer.server.get_clients().values()))
        cam = client.camera
        canvas = max(driver.find_elements(By.TAG_NAME, "canvas"), key=lambda c: c.size["width"] * c.size["height"])
        width, height = canvas.size["width"], canvas.size["height"]
        points = viewer._shown_points
        screen = panel.screen_position(points, cam.wxyz, cam.position, cam.fov, width / height)
        px = screen * torch.tensor([width, height], dtype=torch.float64)
        gap = torch.cdist(px, px) + torch.eye(len(px)) * 1e9
        inside = (px[:, 0] > 40) & (px[:, 0] < width * 0.6) & (px[:, 1] > 40) & (px[:, 1] < height - 40)
        # the most isolated particle on screen (a click lands within a pixel of its target: integer offsets)
        room = torch.where(inside, gap.min(1).values, -1.0)
        k = int(torch.argmax(room))
        assert room[k] > 15, f"no particle stands alone on the screen (the widest gap is {float(room[k]):.1f} px)"
        target = int(viewer.shown_slots()[k])
        x, y = float(px[k, 0]), float(px[k, 1])
        ActionChains(driver).move_to_element_with_offset(canvas, x - width / 2, y - height / 2).click().perform()
        assert wait_for(lambda: viewer.selected is not None, timeout=10), "the click picked nothing"
        assert viewer.selected == target
        body = driver.find_element(By.TAG_NAME, "body")
        assert wait_for(lambda: f"particle {target}" in body.text and "vel" in body.text, timeout=10)
    finally:
        if driver is not None:
            driver.quit()
        viewer.stop()
