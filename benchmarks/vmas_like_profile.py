"""Where the time of a VMAS-like env step goes, on the card.

    python benchmarks/vmas_like_profile.py --worlds 4096 [--tasks VmasTag ...] [--compile VmasTag ...]

For each task (uniform random actions, no resets): the eager env step's milliseconds (the task's
default: compiled on CUDA), the captured one's (the core's CUDA graph), the captured one's with
``compile=False``, the kernels one eager env step launches
and the sum of their device times (GPU-busy), the part of both inside ``Physics.step``, and the
kernels with the most device time. A captured step close to its GPU-busy time is bound by its
kernels; one well above it, by the per-node cost of the graph's many small kernels.

``--compile`` tasks: ``Physics.step`` alone, eager then ``torch.compile(fullgraph=True,
dynamic=False)``, each captured in a CUDA graph: milliseconds per call, the compile's seconds and
the largest difference of positions and velocities from eager after one step (Inductor may round
differently).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import torch
from torch.autograd import DeviceType
from torch.profiler import ProfilerActivity, profile, record_function

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
from gpu_suite import _import_envs_from_the_tree  # noqa: E402

_import_envs_from_the_tree()
from rdpe_envs.core import EnvCore  # noqa: E402
from rdpe_envs.vmas_like import VMAS_TASKS  # noqa: E402
from rdpe_envs.vmas_like.task import body_state  # noqa: E402


DEVICE = "cuda"


def _sync() -> None:
    if DEVICE == "cuda":
        torch.cuda.synchronize()


def _ms(fn, repeats: int = 7, inner: int = 10) -> float:
    for _ in range(3):
        fn()
    _sync()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(inner):
            fn()
        _sync()
        times.append((time.perf_counter() - t) / inner * 1e3)
    return statistics.median(times)


def _kernels(prof) -> tuple[int, float, list[tuple[str, int, float]]]:
    """(kernel launches, device microseconds, top kernels) of a profile's CUDA events."""
    rows = [e for e in prof.key_averages() if e.device_type == DeviceType.CUDA and e.key != "physics.step"]
    count = sum(e.count for e in rows)
    busy = sum(e.self_device_time_total for e in rows)
    top = sorted(rows, key=lambda e: -e.self_device_time_total)[:8]
    return count, busy, [(e.key[:90], e.count, e.self_device_time_total) for e in top]


def profile_task(name: str, worlds: int) -> None:
    task = VMAS_TASKS[name](max_episode_steps=10 ** 9)
    gen = torch.Generator(device=DEVICE).manual_seed(0)
    m = task.num_agents
    action = torch.rand(worlds, m, 2, generator=gen, device=DEVICE) * 2 - 1
    eager = EnvCore(task, worlds, device=DEVICE, seed=0, cuda_graph=False)
    captured = EnvCore(VMAS_TASKS[name](max_episode_steps=10 ** 9), worlds, device=DEVICE, seed=0)
    uncompiled = EnvCore(VMAS_TASKS[name](max_episode_steps=10 ** 9, compile=False), worlds, device=DEVICE, seed=0)
    eager_ms = _ms(lambda: eager.step(action))
    captured_ms = _ms(lambda: captured.step(action)) if DEVICE == "cuda" else float("nan")
    uncompiled_ms = _ms(lambda: uncompiled.step(action)) if DEVICE == "cuda" else float("nan")
    physics = task.physics(eager.sim)
    step = physics.step
    physics.step = lambda s, f: _recorded(step, s, f)
    with profile(activities=[ProfilerActivity.CPU, ProfilerActivity.CUDA]) as prof:
        eager.step(action)
        _sync()
    physics.step = step
    count, busy, top = _kernels(prof)
    phys = [e for e in prof.key_averages() if e.key == "physics.step"]
    phys_cpu = phys[0].cpu_time_total if phys else float("nan")
    with profile(activities=[ProfilerActivity.CPU, ProfilerActivity.CUDA]) as pprof:
        physics.step(body_state(eager.sim), torch.zeros(worlds, physics.num_bodies, 2, device=DEVICE))
        _sync()
    pcount, pbusy, _ = _kernels(pprof)
    print(f"## {name} x {worlds}: {physics.num_bodies} bodies, {physics.config.substeps} substeps, "
          f"{sum(len(p.a) for p in physics.pairs.values())} contact pairs", flush=True)
    print(f"eager {eager_ms:.3f} ms, captured {captured_ms:.3f} ms (graph: {captured.graphed is not None}; "
          f"compiled: {task.physics(captured.sim).compile}), captured uncompiled {uncompiled_ms:.3f} ms; "
          f"one eager step: {count} kernels, {busy:.0f} us GPU-busy; Physics.step {pcount} kernels, "
          f"{pbusy:.0f} us GPU-busy, {phys_cpu:.0f} us CPU", flush=True)
    for key, n, us in top:
        print(f"  {us:8.1f} us {n:5d} x {key}", flush=True)


def _recorded(step, s, f):
    with record_function("physics.step"):
        return step(s, f)


def compile_physics(name: str, worlds: int) -> None:
    task = VMAS_TASKS[name](max_episode_steps=10 ** 9)
    core = EnvCore(task, worlds, device=DEVICE, seed=0, cuda_graph=False)
    physics = task.physics(core.sim)
    gen = torch.Generator(device=DEVICE).manual_seed(1)
    force = torch.rand(worlds, physics.num_bodies, 2, generator=gen, device=DEVICE) * 2 - 1
    s0 = body_state(core.sim)
    ref = physics._step(s0, force)
    t = time.perf_counter()
    compiled = torch.compile(physics._step, fullgraph=True, dynamic=False)
    out = compiled(s0, force)
    _sync()
    seconds = time.perf_counter() - t
    diff = max(float((out.pos - ref.pos).abs().max()), float((out.vel - ref.vel).abs().max()))
    rows = {}
    for label, fn in (("eager", physics._step), ("compiled", compiled)):
        if DEVICE != "cuda":
            rows[label] = (_ms(lambda: fn(s0, force)), float("nan"))
            continue
        side = torch.cuda.Stream()
        side.wait_stream(torch.cuda.current_stream())
        with torch.cuda.stream(side):
            for _ in range(3):
                fn(s0, force)
        torch.cuda.current_stream().wait_stream(side)
        graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(graph):
            fn(s0, force)
        rows[label] = (_ms(lambda: fn(s0, force)), _ms(graph.replay))
    print(f"## Physics.step of {name} x {worlds}: compile {seconds:.1f} s, max |compiled - eager| {diff:.3g}",
          flush=True)
    for label, (plain, graphed) in rows.items():
        print(f"  {label}: {plain:.3f} ms per call, {graphed:.3f} ms captured", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worlds", type=int, default=4096)
    parser.add_argument("--tasks", nargs="*", default=list(VMAS_TASKS))
    parser.add_argument("--compile", nargs="*", default=[])
    parser.add_argument("--device", default="cuda", help="cpu: a dry run of the script (no graphs)")
    args = parser.parse_args()
    global DEVICE
    DEVICE = args.device
    print(torch.cuda.get_device_name() if DEVICE == "cuda" else "cpu", torch.__version__, flush=True)
    for name in args.tasks:
        try:
            profile_task(name, args.worlds)
        except Exception as err:  # one task's failure must not lose the others
            print(f"## {name}: {type(err).__name__}: {err}", flush=True)
    for name in args.compile:
        try:
            compile_physics(name, args.worlds)
        except Exception as err:
            print(f"## compile {name}: {type(err).__name__}: {str(err)[:400]}", flush=True)


if __name__ == "__main__":
    main()
