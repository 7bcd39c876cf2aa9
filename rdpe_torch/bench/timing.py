"""Timing and reporting helpers shared by the benchmark suites."""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import torch

from ..threads import describe as describe_threads


@dataclass(frozen=True)
class Timing:
    """Seconds per call over ``repeats`` timed calls (warm-up calls excluded)."""

    median: float
    minimum: float
    maximum: float
    repeats: int


def synchronize(device: torch.device | str | None) -> None:
    if device is not None and torch.device(device).type == "cuda":
        torch.cuda.synchronize(device)


def time_call(fn: Callable[[], Any], *, repeats: int = 5, warmup: int = 1, device=None) -> tuple[Timing, Any]:
    """Median wall time of ``fn()``, the device synchronized around each call; returns the last result."""
    result = None
    for _ in range(warmup):
        result = fn()
    synchronize(device)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        synchronize(device)
        times.append(time.perf_counter() - start)
    return Timing(statistics.median(times), min(times), max(times), repeats), result


def time_interleaved(
    fns: dict[str, Callable[[], Any]], *, repeats: int = 5, warmup: int = 1, device=None
) -> tuple[dict[str, Timing], dict[str, Any]]:
    """Time several callables in rounds (each round calls every one), so that a slow spell of a
    shared machine hits all of them alike. Within a round each callable gets an untimed call
    first: switching libraries (thread pools, caches) penalizes the next call, and that penalty
    would otherwise fall on whichever callable follows another. Returns timings and last results."""
    results: dict[str, Any] = {}
    for name, fn in fns.items():
        for _ in range(warmup):
            results[name] = fn()
    synchronize(device)
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            fn()
            synchronize(device)
            start = time.perf_counter()
            results[name] = fn()
            synchronize(device)
            times[name].append(time.perf_counter() - start)
    timings = {name: Timing(statistics.median(t), min(t), max(t), repeats) for name, t in times.items()}
    return timings, results


def machine_description(device: torch.device | str = "cpu") -> dict[str, Any]:
    """What ran the benchmark: CPU model and threads, or the GPU, and the software versions."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    info = {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "torch_threads": describe_threads(),  # "auto": one per 250k particles, chosen per call
        "torch": torch.__version__,
        "python": platform.python_version(),
        "device": str(device),
    }
    if torch.device(device).type == "cuda":
        info["gpu"] = torch.cuda.get_device_name(device)
    return info


def write_report(out_dir: str | os.PathLike, name: str, machine: dict, rows: list[dict], markdown: str) -> Path:
    """Write ``<name>.json`` and ``<name>.md`` under ``out_dir``; returns the JSON path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.json"
    path.write_text(json.dumps({"machine": machine, "rows": rows}, indent=2, default=_jsonable))
    (out / f"{name}.md").write_text(markdown)
    return path


def _jsonable(value: Any) -> Any:
    if isinstance(value, Timing):
        return asdict(value)
    raise TypeError(f"not JSON serializable: {type(value).__name__}")


def markdown_table(header: list[str], rows: list[list[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(v) for v in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"
