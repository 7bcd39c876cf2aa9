"""How much the live viewer slows the simulation it shows, and the frame rate it reaches.

For a preset at N particles on one device, alternating segments of ``--seconds`` each,
``--repeats`` times:

- **bare**: ``sim.run(1)`` in a loop (the viewer's server is up, its loop is not running);
- **viewed**: the viewer's own loop (free-running: ``max_fps`` frames/s at most, frames within
  its ``max_overhead`` budget, steps_per_frame 1), with a client receiving every frame.

The client (``--client``): ``ws`` (default) is a separate process that connects to viser's
websocket like a browser and reads every message (a remote browser: the frames are serialized,
compressed and sent, but nothing is drawn on this machine); ``browser`` is headless Chromium
(Debian's chromium + chromium-driver) on this machine, whose software WebGL then competes with
the simulation for the CPU; ``none`` connects nothing (viser still builds every message).

The slowdown is ``1 - viewed / bare`` steps per second per pair of neighbouring segments; the
report gives the median over the pairs (and the medians of each). On a shared machine the
wall-clock rates swing with the other jobs, so the report also gives the CPU overhead: the
process's CPU time per step viewed over bare, minus 1 (every thread of the process, viser's
included; the ws client's own process is not counted), and splits the viewed loop's time:
the share spent building frames, the CPU share of viser's sending thread, and how much slower
each step ran while viewed (``step_inflation``). Run it with one torch thread on a CPU:

    python benchmarks/viewer_fps.py --preset bouncing --n 10000 --seconds 4 --repeats 5
    python benchmarks/viewer_fps.py --device cuda --n 100000 --out DIR
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

import rdpe_torch as rt
from rdpe_torch.viewer import Viewer

WS_CLIENT = r"""
import sys, time
from websockets.sync.client import connect
url, proto = sys.argv[1], sys.argv[2]
frames = nbytes = 0
import msgspec
camera = {"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.0, 0.0, 3.0], "fov": 1.0,
          "near": 0.01, "far": 100.0, "image_height": 700, "image_width": 1000, "look_at": [0.0, 0.0, 0.0],
          "up_direction": [0.0, 1.0, 0.0]}
with connect(url, subprotocols=[proto], max_size=None, open_timeout=30) as ws:
    ws.send(msgspec.msgpack.encode(camera))  # viser counts a client once it reports its camera
    print("connected", flush=True)
    try:
        while True:
            msg = ws.recv()
            frames += 1
            nbytes += len(msg)
    except Exception:
        pass
print(f"received {frames} messages, {nbytes} bytes", flush=True)
"""


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def bare(sim, seconds: float) -> dict:
    """Steps per second of ``sim.run(1)``, and process CPU milliseconds per step."""
    sim.run(2)
    _sync(sim.device)
    t0, c0, steps = time.perf_counter(), time.process_time(), 0
    while time.perf_counter() - t0 < seconds:
        sim.run(1)
        steps += 1
    _sync(sim.device)
    return {"steps_per_s": steps / (time.perf_counter() - t0), "cpu_ms_per_step": (time.process_time() - c0) / steps * 1e3}


def _proc_cpu(pid: int | None) -> float:
    """CPU seconds (user + system) of process ``pid`` so far, from /proc (0 where unreadable)."""
    if pid is None:
        return 0.0
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def viewed(viewer: Viewer, seconds: float, warmup: float = 0.2, client_pid: int | None = None) -> dict:
    """Steps and frames per second of the viewer's loop over ``seconds`` (after ``warmup``)."""
    viewer.start()
    time.sleep(warmup)

    def mark():
        return (viewer.steps_done, viewer.frames_sent, time.perf_counter(), time.process_time(),
                *(getattr(viewer, k, 0.0) for k in ("stepping_seconds", "frame_seconds", "sender_cpu_seconds")))

    s0, f0, t0, c0, st0, fr0, se0 = mark()
    k0 = _proc_cpu(client_pid)
    time.sleep(seconds)
    s1, f1, t1, c1, st1, fr1, se1 = mark()
    k1 = _proc_cpu(client_pid)
    viewer.stop_loop()
    wall = t1 - t0
    return {"steps_per_s": (s1 - s0) / wall, "frames_per_s": (f1 - f0) / wall,
            "cpu_ms_per_step": (c1 - c0) / max(s1 - s0, 1) * 1e3,
            # the loop's own split of its time: stepping, frames, and viser's sender (CPU)
            "loop_share_frames": (fr1 - fr0) / wall, "sender_cpu_share": (se1 - se0) / wall,
            "step_ms": (st1 - st0) / max(s1 - s0, 1) * 1e3,
            "frame_ms": (fr1 - fr0) / max(f1 - f0, 1) * 1e3, "sender_cpu_ms_per_frame": (se1 - se0) / max(f1 - f0, 1) * 1e3,
            # the ws client's own CPU (it receives on this machine; a remote browser would not)
            "client_cpu_share": (k1 - k0) / wall}


def connect(viewer: Viewer, kind: str):
    """Connect a client of ``kind`` (see the module docstring); returns ``(close, pid)``: a
    closer and the client process's id where it is a process of this machine's (else None)."""
    if kind == "none":
        return (lambda: None), None
    if kind == "ws":
        import viser  # noqa: PLC0415

        proc = subprocess.Popen([sys.executable, "-c", WS_CLIENT, f"ws://127.0.0.1:{viewer.port}",
                                 f"viser-v{viser.__version__}"], stdout=subprocess.PIPE, text=True,
                                env={**os.environ, "OMP_NUM_THREADS": "1"})
        assert proc.stdout.readline().strip() == "connected"
        _wait(lambda: len(viewer.server.get_clients()) == 1)

        def close() -> None:
            proc.terminate()
            proc.wait(timeout=10)
        return close, proc.pid
    if kind == "browser":
        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
        from browser import open_browser  # noqa: PLC0415

        driver = open_browser(viewer.url, 1000, 700)
        _wait(lambda: len(viewer.server.get_clients()) == 1, 60)
        return driver.quit, None
    raise ValueError(f"--client: expected none, ws or browser, got {kind!r}")


def _wait(predicate, timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end:
            raise TimeoutError("the client did not connect")
        time.sleep(0.05)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="bouncing")
    parser.add_argument("--n", type=int, default=10000)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seconds", type=float, default=4.0)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--client", default="ws", choices=("none", "ws", "browser"))
    parser.add_argument("--max-fps", type=float, default=30.0)
    parser.add_argument("--max-overhead", type=float, default=0.1)
    parser.add_argument("--color-by", default=None)
    parser.add_argument("--port", type=int, default=8700)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    sim = rt.make(args.preset, args.n, seed=0, device=args.device)
    viewer = Viewer(sim, port=args.port, verbose=False, max_fps=args.max_fps, max_overhead=args.max_overhead,
                    color_by=args.color_by)
    close, client_pid = connect(viewer, args.client)
    rows = []
    try:
        bare(sim, 1.0)  # warm up
        for _ in range(args.repeats):
            b = bare(sim, args.seconds)
            v = viewed(viewer, args.seconds, client_pid=client_pid)
            rows.append({"bare_steps_per_s": b["steps_per_s"], "bare_cpu_ms_per_step": b["cpu_ms_per_step"], **v,
                         "slowdown": 1 - v["steps_per_s"] / b["steps_per_s"],
                         "cpu_overhead": v["cpu_ms_per_step"] / b["cpu_ms_per_step"] - 1,
                         # how much slower one step ran while viewed (GIL and cores shared with viser)
                         "step_inflation": v["step_ms"] / (1e3 / b["steps_per_s"]) - 1})
            print(json.dumps(rows[-1]), flush=True)
    finally:
        close()
        viewer.stop()
    result = {
        "preset": args.preset, "n": args.n, "device": str(sim.device), "threads": args.threads,
        "gpu": torch.cuda.get_device_name() if sim.device.type == "cuda" else None,
        "cpu_count": os.cpu_count(), "load_before_after": os.getloadavg(), "client": args.client,
        "max_fps": args.max_fps, "max_overhead": args.max_overhead, "color_by": viewer.renderer.color_by,
        "seconds": args.seconds, "repeats": args.repeats,
        "median_bare_steps_per_s": statistics.median(r["bare_steps_per_s"] for r in rows),
        "median_viewed_steps_per_s": statistics.median(r["steps_per_s"] for r in rows),
        "median_frames_per_s": statistics.median(r["frames_per_s"] for r in rows),
        "median_slowdown": statistics.median(r["slowdown"] for r in rows),
        "median_cpu_overhead": statistics.median(r["cpu_overhead"] for r in rows),
        "median_loop_share_frames": statistics.median(r["loop_share_frames"] for r in rows),
        "median_sender_cpu_share": statistics.median(r["sender_cpu_share"] for r in rows),
        "median_frame_ms": statistics.median(r["frame_ms"] for r in rows),
        "median_sender_cpu_ms_per_frame": statistics.median(r["sender_cpu_ms_per_frame"] for r in rows),
        "median_client_cpu_share": statistics.median(r["client_cpu_share"] for r in rows),
        "median_step_inflation": statistics.median(r["step_inflation"] for r in rows),
        "rows": rows,
    }
    print(json.dumps({k: v for k, v in result.items() if k != "rows"}, indent=1))
    if args.out:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        (Path(args.out) / f"viewer_fps_{sim.device.type}_{args.preset}_{args.n}_{args.client}.json").write_text(
            json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
