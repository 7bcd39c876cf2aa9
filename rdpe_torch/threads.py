"""How many CPU threads the engine's torch work uses.

On a machine shared with other work, torch's default (one intra-op thread per core, spinning
OpenMP workers) is many times slower than one thread for the small tensors of a typical scene,
with bitwise-identical results (measured on this project's 2-core machine under load: boids
50k 1.7 s per step on 1 thread against 10.7 s on 2; on a quiet machine 2 threads gain at most
~1.3x; numbers in ``benchmarks/NOTES.md``). So the engine chooses, per call, by the size of
the work:

* ``"auto"`` (the default): one thread per 250,000 particles (all worlds), at least one, at
  most the CPU count — one thread for anything but very large scenes;
* an int: that many threads for every call;
* ``None``: torch's own setting, untouched.

The choice applies to ``Simulation.step``/``run``/``trajectory``/``advance`` and
:func:`~rdpe_torch.radius_graph` on the CPU, and is restored after each call. Set it with
:func:`set_threads` (process-wide), the :func:`threads` context manager, ``--threads`` on the
CLI, or the environment variable ``RDPE_TORCH_THREADS`` (``auto``, ``torch`` or a number). A
program that calls ``torch.set_num_threads`` itself, or sets ``OMP_NUM_THREADS``, keeps its
choice under ``"auto"``.
"""

from __future__ import annotations

import contextlib
import os
from typing import Iterator, Union

import torch

Policy = Union[int, str, None]
PARTICLES_PER_THREAD = 250_000
_TORCH_DEFAULT = torch.get_num_threads()


def _from_environment() -> Policy:
    value = os.environ.get("RDPE_TORCH_THREADS")
    if value is None:
        return None if "OMP_NUM_THREADS" in os.environ else "auto"
    if value in ("auto", "torch"):
        return "auto" if value == "auto" else None
    try:
        return _checked(int(value))
    except ValueError:
        raise ValueError(f"RDPE_TORCH_THREADS: expected 'auto', 'torch' or a positive int, got {value!r}") from None


def _checked(policy: Policy) -> Policy:
    if policy is None or policy == "auto":
        return policy
    if isinstance(policy, bool) or not isinstance(policy, int) or policy < 1:
        raise ValueError(f"threads: expected 'auto', None or a positive int, got {policy!r}")
    return policy


_policy: Policy = _from_environment()


def set_threads(policy: Policy) -> None:
    """Set the process-wide policy: ``"auto"``, a positive int, or None (torch's own setting)."""
    global _policy
    _policy = _checked(policy)


def get_threads() -> Policy:
    """The process-wide policy."""
    return _policy


@contextlib.contextmanager
def threads(policy: Policy) -> Iterator[None]:
    """Use ``policy`` inside the block (``with rdpe_torch.threads(1): sim.run(100)``)."""
    global _policy
    saved, _policy = _policy, _checked(policy)
    try:
        yield
    finally:
        _policy = saved


def count_for(num_particles: int, policy: Policy | None = "current") -> int | None:
    """The thread count ``policy`` (default: the current one) gives work on ``num_particles``
    particles; None means "leave torch's setting"."""
    policy = _policy if policy == "current" else policy
    if policy is None:
        return None
    if policy == "auto":
        if torch.get_num_threads() != _TORCH_DEFAULT:
            return None  # the program chose its own thread count
        return max(1, min(os.cpu_count() or 1, num_particles // PARTICLES_PER_THREAD))
    return policy


def describe() -> int | str:
    """What the current policy does, for reports: a thread count, or ``"auto"`` where the count
    depends on the size of the work."""
    if _policy == "auto" and torch.get_num_threads() == _TORCH_DEFAULT:
        return "auto"
    return _policy if isinstance(_policy, int) else torch.get_num_threads()


@contextlib.contextmanager
def applied(num_particles: int, device: torch.device | str = "cpu") -> Iterator[None]:
    """Run the block with the thread count the policy gives ``num_particles`` (CPU work only; not
    while being compiled: the thread count is not traceable, and a compiled caller was run under it)."""
    if torch.device(device).type != "cpu" or torch.compiler.is_compiling():
        yield
        return
    count = count_for(num_particles)
    before = torch.get_num_threads()
    if count is None or count == before:
        yield
        return
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(before)
