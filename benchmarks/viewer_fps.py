"""How much the live viewer costs the simulation it shows, and the frame rate it reaches.

For a preset at N particles on one device: (1) bare ``sim.run(1)`` steps per second; (2) the
viewer's loop with a frame sent after every step (no frame cap): steps = frames per second;
(3) the viewer at its default cap (30 frames/s) with the steps per frame that the bare rate
allows. With ``--browser`` a headless Chromium (Debian's chromium + chromium-driver) is
connected, so the frames are really serialized and sent; without one viser still builds and
buffers every message.

    python benchmarks/viewer_fps.py --device cpu --n 10000 --seconds 10 [--browser]
    python benchmarks/viewer_fps.py --device cuda --n 100000 --out DIR
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path

import torch

import rdpe_torch as rt
from rdpe_torch.viewer import Viewer


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def bare(sim, seconds: float) -> float:
    sim.run(5)
    _sync(sim.device)
    t0, steps = time.perf_counter(), 0
    while time.perf_counter() - t0 < seconds:
        sim.run(1)
        steps += 1
    _sync(sim.device)
    return steps / (time.perf_counter() - t0)


def viewed(sim, seconds: float, max_fps: float, steps_per_frame: int, browser: bool, port: int) -> dict:
    viewer = Viewer(sim, port=port, verbose=False, max_fps=max_fps, steps_per_frame=steps_per_frame)
    driver = None
    if browser:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
        from browser import open_browser, wait_for  # noqa: PLC0415

        driver = open_browser(viewer.url, 1000, 700)
        viewer.start()
        wait_for(lambda: len(viewer.server.get_clients()) == 1, timeout=60)
        time.sleep(2)
        s0, f0, t0 = viewer.steps_done, viewer.frames_sent, time.perf_counter()
        time.sleep(seconds)
        s1, f1, t1 = viewer.steps_done, viewer.frames_sent, time.perf_counter()
    else:
        viewer.start()
        time.sleep(1)
        s0, f0, t0 = viewer.steps_done, viewer.frames_sent, time.perf_counter()
        time.sleep(seconds)
        s1, f1, t1 = viewer.steps_done, viewer.frames_sent, time.perf_counter()
    if driver is not None:
        driver.quit()
    viewer.stop()
    return {"steps_per_s": (s1 - s0) / (t1 - t0), "frames_per_s": (f1 - f0) / (t1 - t0)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="boids")
    parser.add_argument("--n", type=int, default=10000)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--browser", action="store_true")
    parser.add_argument("--port", type=int, default=8700)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    sim = rt.make(args.preset, args.n, seed=0, device=args.device)
    base = bare(sim, args.seconds)
    every = viewed(sim, args.seconds, 1e6, 1, args.browser, args.port)
    k = max(1, round(base / 30))
    capped = viewed(sim, args.seconds, 30.0, k, args.browser, args.port)
    result = {
        "preset": args.preset, "n": args.n, "device": str(sim.device), "threads": args.threads,
        "gpu": torch.cuda.get_device_name() if sim.device.type == "cuda" else None,
        "load": os.getloadavg(), "browser": args.browser,
        "bare_steps_per_s": base,
        "frame_every_step": every, "frame_every_step_slowdown": 1 - every["steps_per_s"] / base,
        "capped_30fps": {**capped, "steps_per_frame": k}, "capped_slowdown": 1 - capped["steps_per_s"] / base,
    }
    print(json.dumps(result, indent=1))
    if args.out:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        (Path(args.out) / f"viewer_fps_{sim.device.type}_{args.n}.json").write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
