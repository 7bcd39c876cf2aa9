"""Where a captured env step's wall time goes: the host's work around the graph against the graph.

    python benchmarks/env_host_cost.py --worlds 4096 --tasks VmasNavigation VmasWheel [--compile-step]

For each task (the CUDA defaults: compiled, captured; uniform random actions, no resets):

- ``step``: milliseconds per ``EnvCore.step`` in a loop (the device synchronized at the end of
  each block; host and device overlap);
- ``replay``: per replay of the step's graph alone, in a loop (the device's time for the graph, or
  the launch's host time where that is longer);
- the host's microseconds for each part of a step outside the graph, timed without
  synchronization: the action's form check, the finiteness check that ran on the host before it
  moved into the graph (``check_action``), the statics' refresh (``_load``), the outputs' copies
  (``Outbox.copies``) and the per-tensor clones they replaced;
- ``A/B``: the step with the host path of before (finiteness checked on the host, one clone per
  output) against the present one, interleaved in one process, median of 5 blocks.

A step whose time is close to ``replay`` is bound by the device; one well above it, by the host.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
from gpu_suite import _import_envs_from_the_tree  # noqa: E402

_import_envs_from_the_tree()
from rdpe_envs import graphed as graphed_module  # noqa: E402
from rdpe_envs.core import EnvCore  # noqa: E402
from rdpe_envs.vmas_like import VMAS_TASKS  # noqa: E402


def _sync(device: str) -> None:
    if device == "cuda":
        torch.cuda.synchronize()


def _block_ms(fn, device: str, inner: int = 50) -> float:
    _sync(device)
    t = time.perf_counter()
    for _ in range(inner):
        fn()
    _sync(device)
    return (time.perf_counter() - t) / inner * 1e3


def _host_us(fn, n: int = 200) -> float:
    """Host microseconds per call, unsynchronized (the device may lag behind)."""
    for _ in range(10):
        fn()
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n * 1e6


def _per_tensor_clones(outbox):
    """What the step did before the outbox, as a callable giving the same (outputs, info): one
    clone per output and info entry, of tensors the graph writes (views of the outbox's parts)."""
    small: list = [None] * len(outbox.forms)
    for (_, members), sizes, packed in zip(outbox.groups, outbox.sizes, outbox.packed):
        for i, part in zip(members, torch.split_with_sizes(packed, sizes)):
            small[i] = part.view(outbox.forms[i][1])

    def copies(*_):
        outputs = (outbox.obs.clone(), *(t.clone() for t in small[:3]))
        return outputs, {k: v.clone() for k, v in zip(outbox.names, small[3:])}

    return copies


def measure(name: str, worlds: int, device: str, compile_step: bool = False) -> None:
    task = VMAS_TASKS[name](max_episode_steps=10 ** 9)
    core = EnvCore(task, worlds, device=device, seed=0, sync_every=32, cuda_graph=True,  # the CPU: the eager twin
                   compile_step=compile_step)
    gen = torch.Generator(device=device).manual_seed(0)
    actions = [torch.rand(worlds, *task.action_shape, generator=gen, device=device) * 2 - 1 for _ in range(8)]
    for a in actions:
        core.step(a)  # capture (both graphs: no restarts here, so the plain one) and warm-up
    g = core.graphed
    if g is None:
        print(f"## {name} x {worlds}: not captured", flush=True)
        return
    if g.graph is None:  # the CPU's eager twin: a pass stands for a replay
        outbox = g._outboxes[False]
        graph = type("Pass", (), {"replay": staticmethod(lambda: g._pass(with_restart=False))})
    else:
        graph, outbox = (g.plain, g._outboxes[False]) if g.plain else (g.graph, g._outboxes[True])
    a = actions[0]
    steps = iter(range(10 ** 9))

    def step() -> None:
        core.step(actions[next(steps) % len(actions)])

    step_ms = statistics.median(_block_ms(step, device) for _ in range(5))
    replay_ms = statistics.median(_block_ms(graph.replay, device) for _ in range(5))
    clones = _per_tensor_clones(outbox)
    host = {
        "check_form": _host_us(lambda: core.check_form(a)),
        "check_action (host finiteness, before)": _host_us(lambda: core._finite(core.check_form(a))),
        "_load": _host_us(g._load),
        "Outbox.copies": _host_us(outbox.copies),
        "per-tensor clones (before)": _host_us(clones),
        "graph.replay (launch)": _host_us(graph.replay),
        "step (host, unsynchronized)": _host_us(step),
    }
    _sync(device)

    def block(before: bool) -> float:
        """One block of steps; ``before``: the host path of before (the step's own results unchanged)."""
        if not before:
            return _block_ms(step, device)
        core.check_form = lambda x: core._finite(EnvCore.check_form(core, x))
        original = graphed_module.Outbox.copies
        graphed_module.Outbox.copies = clones
        try:
            return _block_ms(step, device)
        finally:
            del core.check_form
            graphed_module.Outbox.copies = original

    ab = {"before": [], "now": []}
    for _ in range(5):
        ab["before"].append(block(True))
        ab["now"].append(block(False))
    before, now = statistics.median(ab["before"]), statistics.median(ab["now"])
    print(f"## {name} x {worlds}: step {step_ms:.4f} ms ({worlds / step_ms * 1e3:,.0f} env-steps/s), "
          f"replay alone {replay_ms:.4f} ms", flush=True)
    for key, us in host.items():
        print(f"  host {us:8.1f} us  {key}", flush=True)
    print(f"  A/B host path: before {before:.4f} ms, now {now:.4f} ms ({before / now:.2f}x)", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--worlds", type=int, default=4096)
    parser.add_argument("--tasks", nargs="+", default=["VmasNavigation", "VmasWheel", "VmasDispersion",
                                                       "VmasTransport", "VmasBalance"])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--compile-step", action="store_true", help="EnvCore(compile_step=True)")
    args = parser.parse_args()
    print(f"device {torch.cuda.get_device_name() if args.device == 'cuda' else 'cpu'}, torch {torch.__version__}, "
          f"{torch.get_num_threads()} thread(s)", flush=True)
    for name in args.tasks:
        measure(name, args.worlds, args.device, args.compile_step)


if __name__ == "__main__":
    main()
