"""``rdpe-torch`` (also ``python -m rdpe_torch``): list presets, run one, run the benchmarks.

Errors in arguments answer with one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

from .presets import PRESETS, make

BENCH_SUITES = ("neighbors", "step", "speed_error", "envs", "scaling")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, no usage dump
        self.exit(2, f"{self.prog}: error: {message}\n")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="rdpe-torch", description="A tensor-backed particle engine for ML pipelines.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sub.add_parser("list", help="list the preset scenes")
    run = sub.add_parser("run", help="run a preset scene, optionally writing a .gif, .mp4 or .npz")
    run.add_argument("preset", nargs="?", default="boids", help="preset name (default: boids)")
    run.add_argument("--n", type=int, default=None, help="particles per world (default: the preset's)")
    run.add_argument("--worlds", type=int, default=1, help="worlds stepped together")
    run.add_argument("--steps", type=int, default=300)
    run.add_argument("--dt", type=float, default=None, help="seconds per step (default 1/60)")
    run.add_argument("--dim", type=int, default=None, choices=(2, 3))
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("--device", default="cpu")
    run.add_argument("--dtype", default="float32", choices=("float32", "float64"))
    run.add_argument("--out", default=None, help="output file: .gif, .mp4 (world 0) or .npz (trajectory)")
    run.add_argument("--every", type=int, default=None, help="steps between frames (default: 3 for video, 10 for .npz)")
    run.add_argument("--size", type=int, default=256, help="image size in pixels")
    run.add_argument("--fps", type=int, default=30)
    run.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    bench = sub.add_parser("bench", help="run benchmark suites (needs the bench extra)")
    bench.add_argument("suites", nargs="*", default=["neighbors", "step"], help=f"any of {', '.join(BENCH_SUITES)}")
    bench.add_argument("--quick", action="store_true", help="small sizes, for a smoke run")
    bench.add_argument("--out", default="benchmarks/results", help="folder for the JSON and markdown results")
    return parser


def _list() -> int:
    width = max(len(name) for name in PRESETS)
    for name, preset in PRESETS.items():
        print(f"{name:<{width}}  {preset.dim}D, {preset.num_particles:>5} particles  {preset.description}")
    return 0


def _run(args) -> int:
    if args.steps < 0:
        raise ValueError(f"--steps: expected a non-negative number, got {args.steps}")
    if args.worlds < 1:
        raise ValueError(f"--worlds: expected a positive number, got {args.worlds}")
    if args.n is not None and args.n < 0:
        raise ValueError(f"--n: expected a non-negative number, got {args.n}")
    out = Path(args.out) if args.out else None
    if out is not None and out.suffix.lower() not in (".gif", ".mp4", ".npz"):
        raise ValueError(f"--out: expected a .gif, .mp4 or .npz file, got {args.out!r}")
    kw = {"num_worlds": args.worlds, "seed": args.seed, "device": args.device, "dtype": getattr(torch, args.dtype)}
    if args.dt is not None:
        kw["dt"] = args.dt
    sim = make(args.preset, args.n, args.dim, **kw)
    progress = not args.no_progress
    start = time.perf_counter()
    wrote = ""
    if out is not None and out.suffix.lower() in (".gif", ".mp4"):
        from .render import Renderer, record  # noqa: PLC0415

        renderer = Renderer.for_scene(sim, size=(args.size, args.size))
        frames = record(sim, str(out), args.steps, every=args.every or 3, fps=args.fps, renderer=renderer,
                        progress=progress)
        wrote = f"; wrote {out} ({frames} frames of world 0)"
    elif out is not None:
        every = args.every or 10
        frames = [sim.state.pos.cpu().numpy()]
        for i in range(args.steps):
            sim.step()
            if (i + 1) % every == 0:
                frames.append(sim.state.pos.cpu().numpy())
        np.savez_compressed(out, trajectory=np.stack(frames), every=every, dt=sim.dt,
                            **{k.replace(".", "_"): v for k, v in sim.numpy().items()})
        wrote = f"; wrote {out} (positions every {every} steps, {len(frames)} frames, and the final state)"
    else:
        sim.run(args.steps, progress=progress)
    seconds = time.perf_counter() - start
    rate = args.steps / seconds if seconds > 0 else float("inf")
    print(f"{args.preset}: {args.steps} steps x {sim.num_worlds} world(s) x {sim.num_particles} particles "
          f"in {seconds:.2f} s: {rate:.1f} steps/s, {rate * sim.num_worlds * sim.num_particles:,.0f} particle-steps/s"
          f"{wrote}")
    return 0


def _plugin_suite(name: str):
    """A benchmark suite another package registers (entry point group ``rdpe_torch.bench``):
    the environments' suite lives in ``rdpe_envs``, which this package does not import."""
    from importlib.metadata import entry_points  # noqa: PLC0415

    for point in entry_points(group="rdpe_torch.bench"):
        if point.name == name:
            return point.load()
    raise ImportError(f"the {name!r} benchmark comes with the environments: pip install 'rdpe-torch[envs]'")


def _bench(args) -> int:
    unknown = [s for s in args.suites if s not in BENCH_SUITES]
    if unknown:
        raise ValueError(f"suites: unknown {unknown}; choose from {', '.join(BENCH_SUITES)}")
    for suite in args.suites:
        if suite == "neighbors":
            from .bench import neighbors  # noqa: PLC0415

            sizes = ["--sizes", "2000", "10000"] if args.quick else []
            neighbors.main(sizes + ["--out", args.out] + (["--repeats", "3"] if args.quick else []))
        elif suite == "step":
            from .bench import step  # noqa: PLC0415

            step.main((["--quick"] if args.quick else []) + ["--out", args.out])
        elif suite == "speed_error":
            from .bench import speed_error  # noqa: PLC0415

            speed_error.main((["--quick"] if args.quick else []) + ["--out", args.out])
        elif suite == "envs":
            _plugin_suite("envs")((["--quick"] if args.quick else []) + ["--out", args.out])
        elif suite == "scaling":
            _plugin_suite("scaling")((["--quick"] if args.quick else []) + ["--out", args.out])
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "list":
            return _list()
        if args.command == "run":
            return _run(args)
        return _bench(args)
    except ImportError as err:
        print(f"rdpe-torch: error: {err}", file=sys.stderr)
        return 2
    except (ValueError, TypeError, RuntimeError) as err:
        print(f"rdpe-torch: error: {str(err).splitlines()[0] if str(err) else type(err).__name__}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
