"""``rdpe-torch`` (also ``python -m rdpe_torch``): list presets, run one, run the benchmarks.

Every argument is checked before any work starts; a bad one answers with one line on stderr
and exit status 2. A run interrupted with Ctrl-C keeps what it made (the frames so far, or the
trajectory so far) and says so in one line (exit status 130).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .presets import PRESETS, make
from .threads import count_for, set_threads

BENCH_SUITES = ("neighbors", "step", "speed_error", "validate", "envs", "scaling")
OUTPUTS = (".gif", ".mp4", ".npz")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, no usage dump
        self.exit(2, f"{self.prog}: error: {message}\n")


class _Help(argparse.ArgumentDefaultsHelpFormatter):
    """Help that shows every option's default."""


def _version() -> str:
    from . import __version__  # noqa: PLC0415

    return __version__


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="rdpe-torch", description="A tensor-backed particle engine for ML pipelines.",
                     formatter_class=_Help)
    parser.add_argument("--version", action="version", version=f"rdpe-torch {_version()}")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser, metavar="{list,run,view,bench}")
    sub.add_parser("list", help="list the preset scenes", formatter_class=_Help)
    run = sub.add_parser("run", help="run a preset scene, optionally writing a .gif, .mp4 or .npz", formatter_class=_Help)
    run.add_argument("preset", nargs="?", default="boids", help="preset name (rdpe-torch list shows them)")
    run.add_argument("--n", type=int, default=None, help="particles per world (default: the preset's)")
    run.add_argument("--worlds", type=int, default=1, help="worlds stepped together")
    run.add_argument("--steps", type=int, default=300, help="steps to take")
    run.add_argument("--dt", type=float, default=None, help="seconds per step (default: the preset's)")
    run.add_argument("--dim", type=int, default=None, choices=(2, 3), help="dimension (default: the preset's)")
    run.add_argument("--seed", type=int, default=0, help="base seed (a non-negative int)")
    run.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda")
    run.add_argument("--dtype", default="float32", choices=("float32", "float64"), help="precision of the state")
    run.add_argument("--threads", default="auto",
                     help="CPU threads: auto (one per 250k particles), torch (torch's default) or a number")
    run.add_argument("--out", default=None, help="output file: .gif or .mp4 (frames of world 0) or .npz (trajectory)")
    run.add_argument("--every", type=int, default=None, help="steps between frames (default: 3 for video, 10 for .npz)")
    run.add_argument("--size", type=int, default=256, help="frame size in pixels")
    run.add_argument("--fps", type=int, default=30, help="frames per second of a video")
    run.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    # ---- view: the live browser viewer (the view extra)
    view = sub.add_parser("view", help="show a preset live in the browser (needs the view extra)", formatter_class=_Help)
    view.add_argument("preset", nargs="?", default="boids", help="preset name (rdpe-torch list shows them)")
    view.add_argument("--n", type=int, default=None, help="particles per world (default: the preset's)")
    view.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda")
    view.add_argument("--port", type=int, default=8080, help="HTTP port (the next free one if taken)")
    view.add_argument("--host", default="127.0.0.1", help="address to serve on (default: this machine only; use ssh -L)")
    view.add_argument("--seed", type=int, default=0, help="base seed (a non-negative int)")
    view.add_argument("--trails", type=int, default=0, help="positions per trail (0: none)")
    bench = sub.add_parser("bench", help="run benchmark suites (needs the bench extra)", formatter_class=_Help)
    bench.add_argument("suites", nargs="*", default=["neighbors", "step"], help=f"any of {', '.join(BENCH_SUITES)}")
    bench.add_argument("--quick", action="store_true", help="small sizes, for a smoke run")
    bench.add_argument("--threads", default="auto", help="CPU threads: auto, torch or a number")
    bench.add_argument("--out", default="benchmarks/results", help="folder for the JSON and markdown results")
    return parser


def _list() -> int:
    width = max(len(name) for name in PRESETS)
    for name, preset in PRESETS.items():
        count = f"{preset.num_particles:>6} particles" if preset.num_particles else "  (no particles)"
        print(f"{name:<{width}}  {preset.dim}D, {count}  {preset.description}")
    return 0


def _threads(value: str) -> None:
    if value == "auto":
        set_threads("auto")
    elif value == "torch":
        set_threads(None)
    else:
        try:
            count = int(value)
        except ValueError:
            count = 0
        if count < 1:
            raise ValueError(f"--threads: expected auto, torch or a positive int, got {value!r}")
        set_threads(count)


def _check_output(out: Path | None) -> None:
    if out is None:
        return
    if out.suffix.lower() not in OUTPUTS:
        raise ValueError(f"--out: expected a .gif, .mp4 or .npz file, got {str(out)!r}")
    if out.is_dir():
        raise ValueError(f"--out: {str(out)!r} is a folder; give a file name")
    folder = out.parent if str(out.parent) else Path(".")
    if not folder.is_dir():
        raise ValueError(f"--out: the folder {str(folder)!r} does not exist")
    if not os.access(folder, os.W_OK):
        raise ValueError(f"--out: the folder {str(folder)!r} is not writable")
    if out.suffix.lower() in (".gif", ".mp4"):
        from .render import writer_modules  # noqa: PLC0415

        writer_modules(out.suffix.lower())  # the viz extra, before any work


def _check_run(args) -> None:
    """Every argument of ``run``, before any work."""
    if args.preset not in PRESETS:
        raise ValueError(f"preset: unknown {args.preset!r}; choose from {', '.join(PRESETS)}")
    for name, low in (("steps", 0), ("worlds", 1), ("seed", 0), ("size", 8), ("fps", 1)):
        if getattr(args, name) < low:
            raise ValueError(f"--{name}: expected at least {low}, got {getattr(args, name)}")
    if args.n is not None:
        if args.n < 0:
            raise ValueError(f"--n: expected a non-negative number, got {args.n}")
        if PRESETS[args.preset].num_particles == 0 and args.n > 0:
            raise ValueError(f"--n: {args.preset} is a field scene with no particles")
    if args.every is not None and args.every < 1:
        raise ValueError(f"--every: expected at least 1 step between frames, got {args.every}")
    if args.dt is not None and not (math.isfinite(args.dt) and 0 < args.dt <= 1e6):
        raise ValueError(f"--dt: expected a positive number of seconds up to 1e6, got {args.dt}")
    _threads(args.threads)
    _check_output(Path(args.out) if args.out else None)


@dataclass
class _Outcome:
    steps: int = 0
    simulate: float = 0.0
    render: float = 0.0
    encode: float = 0.0
    frames: list = field(default_factory=list)
    interrupted: bool = False


def _simulate(sim, args, kind: str | None, renderer) -> _Outcome:
    """Step ``args.steps`` times, keeping frames (rendered or positions) every ``every`` steps;
    Ctrl-C stops early and keeps what was made."""
    from .progress import progress_bar  # noqa: PLC0415

    done = _Outcome()
    every = args.every or (3 if kind == "video" else 10)
    keep = (lambda: renderer(sim.state, [0])[0].cpu()) if kind == "video" else (lambda: sim.state.pos.cpu().numpy())
    if kind:
        done.frames.append(keep())
    bar = progress_bar(args.steps, not args.no_progress)
    try:
        while done.steps < args.steps:
            block = every if kind else min(args.steps - done.steps, 16)
            block = min(block, args.steps - done.steps)
            t0 = time.perf_counter()
            sim.run(block)
            if sim.device.type == "cuda":
                torch.cuda.synchronize()
            done.simulate += time.perf_counter() - t0
            done.steps += block
            bar.update(block)
            if kind and done.steps % every == 0:
                t0 = time.perf_counter()
                done.frames.append(keep())
                done.render += time.perf_counter() - t0
    except KeyboardInterrupt:
        done.interrupted = True
    finally:
        bar.close()
    return done


def _write(sim, args, out: Path, done: _Outcome) -> str:
    t0 = time.perf_counter()
    if out.suffix.lower() == ".npz":
        every = args.every or 10
        with open(out, "wb") as handle:  # exactly the path given (np.savez would append .npz)
            np.savez_compressed(handle, trajectory=np.stack(done.frames), every=every, dt=sim.dt, steps=done.steps,
                                **{k.replace(".", "_"): v for k, v in sim.numpy().items()})
        what = f"positions every {every} steps, {len(done.frames)} frames, and the final state"
    else:
        from .render import write_video  # noqa: PLC0415

        write_video(str(out), done.frames, args.fps)
        what = f"{len(done.frames)} frames of world 0"
    done.encode = time.perf_counter() - t0
    return f"wrote {out} ({what})"


def _run(args) -> int:
    _check_run(args)
    out = Path(args.out) if args.out else None
    kw = {"num_worlds": args.worlds, "seed": args.seed, "device": args.device, "dtype": getattr(torch, args.dtype)}
    if args.dt is not None:
        kw["dt"] = args.dt
    sim = make(args.preset, args.n, args.dim, **kw)
    kind = None if out is None else ("video" if out.suffix.lower() in (".gif", ".mp4") else "positions")
    renderer = None
    if kind == "video":
        from .render import Renderer  # noqa: PLC0415

        renderer = Renderer.for_scene(sim, size=(args.size, args.size))
    done = _simulate(sim, args, kind, renderer)
    wrote = _write(sim, args, out, done) if out is not None and done.frames else ""
    rate = done.steps / done.simulate if done.simulate > 0 else float("inf")
    where = "on the GPU" if sim.device.type == "cuda" else (
        f"{count_for(sim.num_worlds * sim.num_particles) or torch.get_num_threads()} CPU thread(s)")
    parts = [f"{args.preset}: {done.steps} steps x {sim.num_worlds} world(s) x {sim.num_particles} particles, "
             f"simulated in {done.simulate:.2f} s ({rate:.1f} steps/s, {rate * sim.num_worlds * sim.num_particles:,.0f} "
             f"particle-steps/s, {where})"]
    if kind == "video":
        parts.append(f"rendered in {done.render:.2f} s, encoded in {done.encode:.2f} s")
    if wrote:
        parts.append(wrote)
    print("; ".join(parts))
    if done.interrupted:
        print(f"rdpe-torch: interrupted after {done.steps} of {args.steps} steps; kept what was made", file=sys.stderr)
        return 130
    return 0


def _plugin_suite(name: str):
    """A benchmark suite another package registers (entry point group ``rdpe_torch.bench``):
    the environments' suites live in ``rdpe_envs``, which this package does not import."""
    from importlib.metadata import entry_points  # noqa: PLC0415

    for point in entry_points(group="rdpe_torch.bench"):
        if point.name == name:
            try:
                return point.load()
            except ImportError as err:
                raise ImportError(f"the {name!r} benchmark needs the environments: pip install 'rdpe-torch[envs,bench]' "
                                  f"({err})") from None
    raise ImportError(f"the {name!r} benchmark comes with the environments: pip install 'rdpe-torch[envs,bench]'")


def _bench_module(name: str):
    import importlib  # noqa: PLC0415

    try:
        return importlib.import_module(f".bench.{name}", __package__)
    except ImportError as err:
        raise ImportError(f"the {name!r} benchmark needs its peers: pip install 'rdpe-torch[bench]' ({err})") from None


def _check_folder(out: Path) -> None:
    """``bench --out``: a folder, or a path whose nearest existing ancestor is a writable folder
    (checked before any benchmark runs)."""
    if out.exists():
        if not out.is_dir():
            raise ValueError(f"--out: {str(out)!r} is a file; give a folder for the results")
        if not os.access(out, os.W_OK):
            raise ValueError(f"--out: the folder {str(out)!r} is not writable")
        return
    parent = out.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"--out: cannot make the folder {str(out)!r}: {str(parent)!r} is not a folder")
    if not os.access(parent, os.W_OK):
        raise ValueError(f"--out: cannot make the folder {str(out)!r}: {str(parent)!r} is not writable")


def _bench(args) -> int:
    unknown = [s for s in args.suites if s not in BENCH_SUITES]
    if unknown:
        raise ValueError(f"suites: unknown {unknown}; choose from {', '.join(BENCH_SUITES)}")
    _threads(args.threads)
    _check_folder(Path(args.out))
    quick = ["--quick"] if args.quick else []
    for suite in args.suites:
        if suite == "neighbors":
            sizes = ["--sizes", "2000", "10000", "--repeats", "3"] if args.quick else []
            _bench_module("neighbors").main(sizes + ["--out", args.out])
        elif suite in ("step", "speed_error", "validate"):
            _bench_module(suite).main(quick + ["--out", args.out])
        else:
            _plugin_suite(suite)(quick + ["--out", args.out])
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_usage(sys.stderr)
        print("rdpe-torch: error: a command is required (list, run or bench); rdpe-torch --help tells more", file=sys.stderr)
        return 2
    from .simulation import NonFiniteStateError  # noqa: PLC0415

    try:
        if args.command == "list":
            return _list()
        if args.command == "run":
            return _run(args)
        if args.command == "view":
            from .viewer.server import cli_view  # noqa: PLC0415

            return cli_view(args)
        return _bench(args)
    except ImportError as err:
        print(f"rdpe-torch: error: {err}", file=sys.stderr)
        return 2
    except NonFiniteStateError as err:
        print(f"rdpe-torch: error: the simulation became unstable ({str(err).splitlines()[0]}); try a smaller --dt",
              file=sys.stderr)
        return 1
    except (ValueError, TypeError, RuntimeError) as err:
        print(f"rdpe-torch: error: {str(err).splitlines()[0] if str(err) else type(err).__name__}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
