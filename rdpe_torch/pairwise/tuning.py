"""The fused kernels' block (queries per program), timed once per kernel on the card, where asked
for (``FusedProgram.block = "tune"``, e.g. ``sim.backend.block = "tune"``).

Only the block is tuned, never the tile: the tile sets how many candidates are summed at a time and
so the summation order. Under Triton's interpreter the block changes no bit (each query's
candidates are summed tile by tile whatever the other queries of its program; a longer block adds
exact zeros); compiled for the card, the block also sets the register layout in which a tile's
partial sums are reduced, so the order of those few additions may differ between blocks (on an
H200 the test that compared blocks bitwise failed for particle life; its message was lost to the
call's time limit). So tuning is opt-in and the default block is fixed: same seed, same card,
same bits.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Sequence

import torch

BLOCK_CHOICES = (16, 32, 64, 128)
"""Blocks a kernel is timed at, once, on its first eager CUDA launch; the fastest is kept."""
TUNE_REPEATS = 3


def tune_block(run: Callable[[int], None], choices: Sequence[int] = BLOCK_CHOICES) -> tuple[int, dict[int, float]]:
    """``(block, ms per block)``: ``run(block)`` launches the kernel once at that block; each choice
    is launched once (compiling it) and then timed over ``TUNE_REPEATS`` launches between CUDA events."""
    times = {}
    for block in choices:
        run(block)
        start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
        start.record()
        for _ in range(TUNE_REPEATS):
            run(block)
        end.record()
        end.synchronize()
        times[block] = start.elapsed_time(end) / TUNE_REPEATS
    return min(times, key=lambda b: (times[b], b)), times


def _tunable(device: torch.device) -> bool:
    """Whether a launch on ``device`` may time blocks now (eager CUDA: not under graph capture, not
    traced by torch.compile)."""
    from ..expr.triton import interpreting  # noqa: PLC0415

    return (device.type == "cuda" and not interpreting() and not torch.cuda.is_current_stream_capturing()
            and not torch.compiler.is_compiling())


_tuned: dict[tuple, tuple[int, dict[int, float]]] = {}
"""Tuned blocks by (kernel source key, which kernel, tile, device, bit length of the query count):
a program rebuilt for the same kernel (a new ``SimModule`` parameter set, a box change) is not
timed again."""


def tuned_block(key: Hashable, run: Callable[[int], None], device: torch.device) -> tuple[int, dict[int, float]] | None:
    """``(block, ms per block)`` for the kernel named by ``key``: from an earlier tuning, or tuned
    now by ``run(block)`` launches where ``device`` allows timing; None where it does not yet."""
    if key not in _tuned:
        if not _tunable(device):
            return None
        _tuned[key] = tune_block(run)
    return _tuned[key]
