"""The CPU pair kernel (:mod:`.c_kernel`) built, cached and launched: :class:`CProgram`.

:class:`CProgram` has :class:`~.fused.FusedProgram`'s interface (``plan``, ``terms``,
``launch``, ``split``, ``join``, ``grad_inputs``), so :class:`~.fused.FusedSums` wraps it
unchanged: the forward runs the C kernel, the backward recomputes through the torch edge
reference, and gradients are the torch backend's.

**How it is built.** The generated source goes through
:func:`~rdpe_torch.expr.c_compile.build_library` (the system compiler at first use, ``-O3
-march=native -ffp-contract=off -fno-trapping-math``, no fast-math; with ``-fopenmp`` where the
compiler has it),
cached on disk by a hash of the source, loaded with :mod:`ctypes`. A scene's first step pays
one compile (about a second); later processes load the cached library.

**When it is used.** On the CPU with ``neighbor_method="auto"``, float32 or float64, a dense cell
table and no neighbor cap, unless ``RDPE_TORCH_C_KERNEL=0`` or inside :func:`disabled`;
:func:`status` says why not. A failed build leaves the terms to the edge backend, the reason
kept (:attr:`CProgram` ``build`` raises; the backend records it).
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import os
import threading
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import torch
from torch import Tensor

from ..expr.c_compile import build_library, compiler
from ..params import resolve
from ..spatial.cells import SENTINEL_KEY
from ..spatial.cpu_loop import torch_fuses
from .c_kernel import INTS, PTRS, c_kernel_source
from .codegen import Source
from .fused import FusedProgram
from .terms import BoundTerm

_FLAGS = ["-fno-trapping-math"]
"""Beyond the shared flags: lets the first pass's ``floor`` vectorize (values unchanged: IEEE
arithmetic with default exception handling, nothing reassociated or contracted)."""
_lock = threading.Lock()
_libraries: dict[str, ctypes.CDLL] = {}
_openmp: bool | None = None  # whether -fopenmp builds here (tried once)
_forced_off = 0
last_failure: str | None = None
"""Why the last build failed (None: none did)."""
build_seconds: float | None = None
"""Seconds the last compile in this process took (None: the last kernel came from the disk cache)."""


def _env_off() -> bool:
    return os.environ.get("RDPE_TORCH_C_KERNEL", "1").strip().lower() in ("0", "false", "off", "no")


def available() -> tuple[bool, str]:
    """Whether the C kernel may be used here (a compiler exists, not switched off), and if not, why."""
    if _forced_off:
        return False, "the C kernel is off: disabled() in force"
    if _env_off():
        return False, "the C kernel is off: RDPE_TORCH_C_KERNEL=0"
    if compiler() is None:
        return False, "no C compiler found ($CC, cc, gcc or clang)"
    return True, ""


@contextlib.contextmanager
def disabled() -> Iterator[None]:
    """Backends chosen inside the block do not use the C kernel (for tests and comparisons)."""
    global _forced_off
    _forced_off += 1
    try:
        yield
    finally:
        _forced_off -= 1


def _load(source: Source) -> Any:
    """The kernel function of ``source`` (built or loaded once per process)."""
    global _openmp, last_failure, build_seconds
    name = f"rdpe_pair_sums_{source.key}"
    with _lock:
        library = _libraries.get(source.key)
        if library is None:
            attempts = ([["-fopenmp", *_FLAGS]] if _openmp is not False else []) + [_FLAGS]
            errors = []
            for extra in attempts:
                try:
                    library, build_seconds = build_library(source.text, "pair_sums", extra)
                except RuntimeError as error:
                    errors.append(str(error))
                    if "-fopenmp" in extra:
                        _openmp = False
                    continue
                if "-fopenmp" in extra:
                    _openmp = True
                break
            if library is None:
                last_failure = "; ".join(errors)
                raise RuntimeError(f"the C pair kernel failed to build: {last_failure}")
            _libraries[source.key] = library
    fn = getattr(library, name)
    fn.restype = ctypes.c_int64
    fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    return fn


@dataclasses.dataclass
class CProgram(FusedProgram):
    """The C kernel for one set of terms (see :class:`~.fused.FusedProgram` for the interface)."""

    use_adjoint: bool = False
    """The backward recomputes through the torch edge reference (there is no C adjoint kernel; a
    Triton adjoint cannot run on the CPU outside Triton's interpreter)."""

    @classmethod
    def build(cls, terms: Sequence[BoundTerm], dim: int, dtype: torch.dtype,
              channel_kinds: Mapping[str, str] | None = None, **kw: Any) -> CProgram:
        source = c_kernel_source(terms, dim, "float64" if dtype == torch.float64 else "float32", channel_kinds,
                                 fuse_d2=torch_fuses())
        return cls(tuple(terms), source, _load(source), dim)

    def launch(self, table, pos: Tensor, vel: Tensor, types: Tensor | None, channels: dict[str, Tensor],
               inputs: dict | None) -> Tensor:
        """The ``[M, C]`` columns at ``pos`` (no autograd)."""
        plan = self.plan
        b, n, dim = pos.shape
        num = b * n
        dtype = pos.dtype
        grid = table.grid
        if table.start is None:
            raise ValueError("the C pair kernel needs a dense cell table (table.start is None)")
        out = torch.zeros(num, max(plan.num_columns, 1), dtype=dtype)
        alive = int(torch.searchsorted(table.keys, torch.tensor(SENTINEL_KEY)))
        if not alive:
            return out
        order = table.order
        keep: list[Tensor] = []  # every tensor whose pointer the kernel reads, alive until it returns

        def sorted_rows(values: Tensor, width: int | None) -> Tensor:
            flat = values.detach().reshape(num, -1) if width else values.detach().reshape(num)
            return flat.index_select(0, order).contiguous()

        ptr = [sorted_rows(pos, dim).to(dtype).t().contiguous()]
        ptr.append(sorted_rows(vel, dim).to(dtype) if plan.reads_vel else None)
        ptr.append(sorted_rows(types, None).to(torch.int64) if plan.reads_type else None)
        offsets, box, geometry = _grid_arrays(grid, dtype)
        if table.margin:  # a table kept by a Verlet skin: the kernel's cell test widens by the margin
            geometry = geometry.clone()
            geometry[9] = float(table.margin)
        ptr += [order.contiguous(), table.cells.contiguous(), table.world.contiguous(), table.start.contiguous(),
                table.end.contiguous(), offsets]
        ptr.append(_param_rows([resolve(p, inputs) for p in plan.params], b, dtype))
        ptr += [box, out, geometry]
        ptr += [sorted_rows(channels[name], None).to(dtype).contiguous() for name in plan.channels]
        ptr += [t.values.detach().to(dtype).contiguous().reshape(-1) for t in plan.tables]
        assert len(ptr) == len(PTRS) + len(plan.channels) + len(plan.tables)
        keep += [t for t in ptr if t is not None]
        shape = list(grid.shape) + [1] * (3 - dim)
        periodic = [int(p) for p in grid.periodic] + [0] * (3 - dim)
        ints = [alive, num, b, *shape, grid.num_cells, ptr[8].shape[0], *periodic, torch.get_num_threads()]
        assert len(ints) == len(INTS)
        int_array = (ctypes.c_int64 * len(ints))(*ints)
        ptr_array = (ctypes.c_void_p * len(ptr))(*[None if t is None else t.data_ptr() for t in ptr])
        self.kernel(int_array, ptr_array)
        return out


_GRID_ARRAYS: dict[tuple, tuple] = {}


def _grid_arrays(grid, dtype: torch.dtype) -> tuple[Tensor, Tensor, Tensor]:
    """``(offsets [O, D] int64, box [3] periodic lengths, geometry [10] float64, margin 0)`` of ``grid``
    (cached: a grid is immutable, and one scene keeps its grid)."""
    key = (grid, dtype)
    found = _GRID_ARRAYS.get(key)
    if found is None:
        dim = grid.dim
        lengths = [length if wraps else 1.0 for length, wraps in zip(grid.lengths, grid.periodic)]
        pad = [0.0] * (3 - dim)
        found = (grid.offsets("cpu").contiguous(), torch.tensor(lengths + [1.0] * (3 - dim), dtype=dtype),
                 torch.tensor([*grid.origin, *pad, *grid.cell_size, *pad, *lengths, *pad, 0.0], dtype=torch.float64))
        if len(_GRID_ARRAYS) > 64:
            _GRID_ARRAYS.clear()
        _GRID_ARRAYS[key] = found
    return found


def _param_rows(params: list[Any], b: int, dtype: torch.dtype) -> Tensor:
    """The ``[P, B]`` parameter table (one row per plan parameter, one column per world)."""
    if not params:
        return torch.zeros(1, b, dtype=dtype)
    rows = []
    for value in params:
        if isinstance(value, Tensor):
            rows.append(value.detach().to(dtype).reshape(-1).expand(b))
        else:
            rows.append(torch.full((b,), float(value), dtype=dtype))
    return torch.stack(rows).contiguous()
