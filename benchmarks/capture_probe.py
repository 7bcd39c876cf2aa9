"""Where an env step's CUDA-graph capture fails, on the card: every aten operation of the captured
pass is logged with the innermost project frame that ran it, and after each one the stream's
capture status is read; the first operation after which the stream no longer captures is printed,
with the operations before it.

    python benchmarks/capture_probe.py VmasPassage --worlds 64    (on a CUDA machine)

(``tests/capture_audit.py`` is the CPU twin that CI runs; this is for what only the card sees.)
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback

import torch
from torch.utils._python_dispatch import TorchDispatchMode

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))

import rdpe_envs  # noqa: E402
from capture_audit import _project_frames  # noqa: E402
from rdpe_envs import graphed  # noqa: E402
from rdpe_envs.core import EnvCore  # noqa: E402
from rdpe_envs.vmas_like import VMAS_TASKS  # noqa: E402


class _Log(TorchDispatchMode):
    def __init__(self) -> None:
        super().__init__()
        self.ops: list[str] = []
        self.broken: str | None = None

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        frames = _project_frames()
        self.ops.append(f"{func._schema.name} at {frames[-1] if frames else '?'}")
        if self.broken is None and not torch.cuda.is_current_stream_capturing():
            self.broken = self.ops[-1]
        return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("task")
    parser.add_argument("--worlds", type=int, default=64)
    parser.add_argument("--steps", type=int, default=12)
    args = parser.parse_args()
    cls = {**rdpe_envs.TASKS, **rdpe_envs.AGENT_TASKS, **VMAS_TASKS}[args.task]
    log = _Log()
    capture = graphed.capture

    def logged(body):
        def run():
            with log:
                body()
        return capture(run)

    graphed.capture = logged
    core = EnvCore(cls(max_episode_steps=7), args.worlds, device="cuda", seed=3, cuda_graph=True, sync_every=8)
    gen = torch.Generator(device="cuda").manual_seed(0)
    done = torch.zeros(args.worlds, dtype=torch.bool, device="cuda")
    try:
        for _ in range(args.steps):
            action = torch.rand(args.worlds, *core.task.action_shape, generator=gen, device="cuda") * 2 - 1
            out = core.step(action, restart=done)
            done = out[2] | out[3]
    except Exception:
        traceback.print_exc()
    print(f"{args.task} x {args.worlds}: captured {core.graphed is not None and core.graphed.graph is not None}; "
          f"{len(log.ops)} operations logged in the capture")
    if log.broken is not None:
        at = log.ops.index(log.broken)
        print(f"the stream stopped capturing after operation {at}: {log.broken}")
        print("\n".join(f"  {k}: {op}" for k, op in enumerate(log.ops[max(0, at - 25):at + 1], max(0, at - 25))))
    elif log.ops:
        print("the stream captured after every operation; the last ones:")
        print("\n".join(f"  {op}" for op in log.ops[-25:]))


if __name__ == "__main__":
    main()
