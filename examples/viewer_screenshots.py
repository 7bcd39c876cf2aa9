"""Screenshots of the live viewer in headless Chromium (Debian's chromium + chromium-driver, via
selenium), for docs/media: the panel on a particle-life scene, a 3D scene with trails, a bonded
cloth with its connection lines, a slime mold over its trail field (the field backdrop), the
spatial hash's occupied cells.

    python examples/viewer_screenshots.py --out docs/media
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import imageio.v2 as imageio  # noqa: E402

import rdpe_torch as rt  # noqa: E402
from browser import missing, open_browser, screenshot  # noqa: E402
from rdpe_torch.viewer import Viewer  # noqa: E402

SHOTS = {
    "viewer_panel.png": dict(preset="particle_life", n=3000, kw={"point_size": 0.012}, settle=6.0),
    "viewer_trails_3d.png": dict(preset="bouncing", n=150, kw={"trails": 30, "point_size": 0.04, "max_overhead": 0.5},
                                 settle=7.0),
    "viewer_bonds.png": dict(preset="cloth", n=400, kw={"point_size": 0.02}, settle=5.0),
    "viewer_field_backdrop.png": dict(preset="slime_mold", n=3000, kw={"point_size": 0.008, "palette": "magma",
                                                                       "max_overhead": 0.5}, settle=2.5),
    "viewer_hash_grid.png": dict(preset="particle_life", n=150, kw={"point_size": 0.02, "show_grid": True}, settle=4.0),
}


def dismiss_notifications(driver) -> None:
    driver.execute_script(
        "document.querySelectorAll('.mantine-Notification-closeButton, [class*=Notification] button')"
        ".forEach(b => b.click());")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/media")
    parser.add_argument("--only", nargs="*", default=None)
    parser.add_argument("--smoke", action="store_true", help="check the set-up only (the examples' smoke test)")
    args = parser.parse_args(argv)
    reason = missing()
    if args.smoke:
        print(f"viewer screenshots: {'cannot run here: ' + reason if reason else 'ready'}")
        return 0
    if reason:
        print(f"cannot take screenshots: {reason}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name, spec in SHOTS.items():
        if args.only and name not in args.only:
            continue
        sim = rt.make(spec["preset"], spec["n"], seed=1)
        viewer = Viewer(sim, port=8600, verbose=False, max_fps=10, **spec["kw"])
        viewer.running = False  # paused until the page is up (a busy machine takes long to open it)
        viewer.start()
        driver = open_browser(viewer.url, 1280, 800)
        try:
            time.sleep(3)
            dismiss_notifications(driver)
            viewer.submit(lambda: viewer._reset(None))
            viewer.submit(viewer._toggle)
            time.sleep(spec["settle"])
            viewer.submit(viewer._toggle)  # pause: an idle browser answers the screenshot in time
            time.sleep(3)
            dismiss_notifications(driver)
            imageio.imwrite(out / name, screenshot(driver))
            print(f"wrote {out / name} ({spec['preset']}, {viewer.steps_done} steps)")
        finally:
            driver.quit()
            viewer.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
