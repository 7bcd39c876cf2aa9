"""Shard the B worlds of a batched simulation across processes with ``torch.distributed``.

Worlds never interact, so the way past one GPU is more worlds, not a bigger world: rank r of W
owns the contiguous worlds ``[start, stop)`` of the global batch (:func:`shard_bounds`), holds
their state on its own device and steps them with no communication at all. A shard is built
with ``world_offset=start`` (:class:`~rdpe_torch.Simulation`, the environments), which gives
each world the seed it has in one big batch, so a sharded run reproduces the single-process
run world by world, whatever W is. Only what crosses worlds talks: gathering per-world results
(:meth:`WorldShard.gather`, exact) and reducing observables or episode statistics
(:meth:`WorldShard.sum`, :meth:`WorldShard.mean`, :meth:`WorldShard.max`).

Start one process per GPU with ``torchrun --nproc_per_node=N script.py`` and call
:func:`init_shard` in each: NCCL on GPUs (rank r on ``cuda:LOCAL_RANK``), gloo on CPUs. Without
torchrun's environment it returns a one-rank shard whose collectives are identities, so the same
script runs unchanged in one process.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import Tensor


def shard_bounds(num_worlds: int, world_size: int, rank: int) -> tuple[int, int]:
    """The worlds ``[start, stop)`` that ``rank`` of ``world_size`` owns out of ``num_worlds``.

    Contiguous blocks, as even as possible (the first ``num_worlds % world_size`` ranks take
    one world more); every rank gets at least one world.
    """
    if not (isinstance(world_size, int) and world_size >= 1):
        raise ValueError(f"world_size: expected a positive int, got {world_size!r}")
    if not (isinstance(rank, int) and 0 <= rank < world_size):
        raise ValueError(f"rank: expected an int in [0, {world_size}), got {rank!r}")
    if not (isinstance(num_worlds, int) and num_worlds >= world_size):
        raise ValueError(f"num_worlds: expected an int >= the number of ranks ({world_size}), got {num_worlds!r}")
    base, extra = divmod(num_worlds, world_size)
    start = rank * base + min(rank, extra)
    return start, start + base + (1 if rank < extra else 0)


@dataclass(frozen=True)
class WorldShard:
    """This process's share of a global batch of ``num_worlds`` worlds.

    Attributes:
        num_worlds: B, the global number of worlds.
        rank, world_size: this process and the number of processes.
        device: where this rank's worlds live.
        start, stop: the global indices ``[start, stop)`` of this rank's worlds.
    """

    num_worlds: int
    rank: int
    world_size: int
    device: torch.device
    start: int
    stop: int

    @property
    def num_local(self) -> int:
        """The number of worlds on this rank (``stop - start``)."""
        return self.stop - self.start

    @property
    def distributed(self) -> bool:
        """Whether collectives go through the process group (also a one-rank group); a shard built
        by hand for another world size (e.g. a one-process reference inside a job) never talks."""
        return dist.is_available() and dist.is_initialized() and dist.get_world_size() == self.world_size

    def local(self, values: Tensor) -> Tensor:
        """This rank's rows ``[num_local, ...]`` of a global per-world tensor ``[B, ...]``."""
        self._check_rows(values, self.num_worlds, "values")
        return values[self.start:self.stop]

    def gather(self, values: Tensor) -> Tensor:
        """All ranks' per-world rows, in global world order: ``[num_local, ...]`` -> ``[B, ...]``
        on every rank (exact: no arithmetic, so bitwise what one process would hold)."""
        self._check_rows(values, self.num_local, "values")
        if not self.distributed:
            return values
        widest = -(-self.num_worlds // self.world_size)
        comm = self._to_comm(values)
        padded = comm.new_zeros((widest, *comm.shape[1:]))
        padded[: self.num_local] = comm
        parts = [torch.empty_like(padded) for _ in range(self.world_size)]
        dist.all_gather(parts, padded)
        rows = [parts[r][: b - a] for r, (a, b) in enumerate(self._all_bounds())]
        return self._from_comm(torch.cat(rows), values)

    def per_rank(self, value: Tensor) -> Tensor:
        """Every rank's ``value`` (same shape on each), stacked: ``[...]`` -> ``[world_size, ...]``
        (per-rank timings, capacities)."""
        if not isinstance(value, Tensor):
            raise TypeError(f"value: expected a tensor, got {type(value).__name__}")
        if not self.distributed:
            return value[None]
        comm = self._to_comm(value).contiguous()
        parts = [torch.empty_like(comm) for _ in range(self.world_size)]
        dist.all_gather(parts, comm)
        return self._from_comm(torch.stack(parts), value)

    def sum(self, values: Tensor) -> Tensor:
        """The sum over all worlds of per-world values ``[num_local, ...]`` -> ``[...]``.

        Each rank sums its worlds, then the partial sums are all-reduced: equal to the
        single-process sum up to floating-point reassociation (use :meth:`gather` for exact
        per-world values).
        """
        self._check_rows(values, self.num_local, "values")
        return self._reduce(values.sum(0), dist.ReduceOp.SUM)

    def mean(self, values: Tensor) -> Tensor:
        """The mean over all worlds of per-world values ``[num_local, ...]`` -> ``[...]``."""
        return self.sum(values) / self.num_worlds

    def max(self, values: Tensor) -> Tensor:
        """The maximum over all worlds of per-world values ``[num_local, ...]`` -> ``[...]`` (exact)."""
        self._check_rows(values, self.num_local, "values")
        return self._reduce(values.amax(0), dist.ReduceOp.MAX)

    def min(self, values: Tensor) -> Tensor:
        """The minimum over all worlds of per-world values ``[num_local, ...]`` -> ``[...]`` (exact)."""
        self._check_rows(values, self.num_local, "values")
        return self._reduce(values.amin(0), dist.ReduceOp.MIN)

    def barrier(self) -> None:
        if self.distributed:
            dist.barrier()

    # ------------------------------------------------------------------ internals
    def _all_bounds(self) -> list[tuple[int, int]]:
        return [shard_bounds(self.num_worlds, self.world_size, r) for r in range(self.world_size)]

    def _check_rows(self, values: Tensor, rows: int, name: str) -> None:
        if not isinstance(values, Tensor):
            raise TypeError(f"{name}: expected a tensor, got {type(values).__name__}")
        if values.dim() == 0 or values.shape[0] != rows:
            raise ValueError(f"{name}: expected a per-world tensor with {rows} rows, got shape {tuple(values.shape)}")

    def _reduce(self, partial: Tensor, op) -> Tensor:
        if not self.distributed:
            return partial
        comm = self._to_comm(partial).clone()
        dist.all_reduce(comm, op=op)
        return self._from_comm(comm, partial)

    def _comm_device(self) -> torch.device:
        return self.device if dist.get_backend() == "nccl" else torch.device("cpu")

    def _to_comm(self, values: Tensor) -> Tensor:
        values = values.detach().to(self._comm_device())
        return values.to(torch.uint8) if values.dtype == torch.bool else values

    @staticmethod
    def _from_comm(values: Tensor, like: Tensor) -> Tensor:
        return values.to(device=like.device, dtype=like.dtype)


def init_shard(num_worlds: int, *, backend: str | None = None, device: torch.device | str | None = None) -> WorldShard:
    """Join the process group that ``torchrun`` describes and return this rank's shard.

    Args:
        num_worlds: B, the global number of worlds (at least one per rank).
        backend: ``"nccl"`` or ``"gloo"``; default NCCL when CUDA is available, else gloo.
        device: this rank's device; default ``cuda:LOCAL_RANK`` with NCCL, else the CPU.

    Without ``WORLD_SIZE`` in the environment (a plain ``python script.py``) and no initialized
    process group, this is one rank owning every world, with no process group. Under torchrun with
    one process a group is joined only when ``backend`` is named (to exercise the collectives).
    """
    if not dist.is_available():
        raise RuntimeError("torch.distributed is not available in this torch build")
    launched = "WORLD_SIZE" in os.environ and (int(os.environ["WORLD_SIZE"]) > 1 or backend is not None)
    if not dist.is_initialized() and launched:
        if backend is None:
            backend = "nccl" if torch.cuda.is_available() else "gloo"
        if backend == "nccl" and device is None:
            device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
        if device is not None and torch.device(device).type == "cuda":
            torch.cuda.set_device(torch.device(device))
        dist.init_process_group(backend, device_id=torch.device(device) if backend == "nccl" else None)
    if dist.is_initialized():
        rank, world_size = dist.get_rank(), dist.get_world_size()
        if device is None:
            device = (torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
                      if dist.get_backend() == "nccl" else torch.device("cpu"))
    else:
        rank, world_size = 0, 1
        if device is None:
            device = torch.device("cuda") if backend == "nccl" else torch.device("cpu")
    start, stop = shard_bounds(num_worlds, world_size, rank)
    return WorldShard(num_worlds, rank, world_size, torch.device(device), start, stop)


def close_shard() -> None:
    """Leave the process group (if one was joined)."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()
