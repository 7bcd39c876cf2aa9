"""The compiled CPU neighbor loop: pairs from a Morton-sorted :class:`CellTable`, in C.

The torch paths (:func:`~.neighbors.compact_pairs`, :func:`~.pairs.pair_list`) spend their time
on per-candidate tensor temporaries: gathers of both ends, a compaction, ``repeat_interleave``.
The same loop in C visits each candidate once with no temporaries (``radius_graph`` 100k at one
thread: 2.0x vesin's full list before, 0.92-0.97x with it). It walks the engine's own hash (Morton
keys, one stable sort, the dense or sparse cell table) in the compact method's candidate order,
so its lists are the torch path's lists, bit for bit; :func:`run_pairs` does the candidate test
of :func:`~.pairs.pair_list` on its row-sorted runs.

**How it is built.** ``cpu_loop.c`` (beside this file, about 400 lines of C with no Python or
torch headers) is compiled by the system C compiler (``$CC``, else ``cc``, ``gcc`` or ``clang``)
on first use into a shared library cached under ``$RDPE_TORCH_CACHE`` (default
``~/.cache/rdpe_torch``), keyed by the source, the compiler, its flags and the CPU, and loaded
with :mod:`ctypes`. One build takes about a second; later processes load the cached library.
Why this and not the alternatives (a torch C++ extension built at install, numba, Inductor):
``docs/spatial_hash.md``, section 6.

**When it is used.** On the CPU, for float32 and float64 positions, wherever it is available;
otherwise (no compiler, a failed build, ``RDPE_TORCH_CPU_LOOP=0``, or :func:`disabled`) the
pure-torch path runs, with the same pairs. :func:`status` says which and why.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import os
import shutil  # noqa: F401  (tests replace shutil.which through this module)
import threading
from pathlib import Path
from typing import Iterator

import torch
from torch import Tensor

from ..expr.c_compile import build_library, cache_dir, compiler  # noqa: F401  (cache_dir: re-exported)

_SOURCE = Path(__file__).with_name("cpu_loop.c")
_VERSION = 3
_compiler = compiler  # the compiler the loop is built with (None: none found)

_lock = threading.Lock()
_library: ctypes.CDLL | None = None
_failure: str | None = None  # why the library is unavailable, once a build was tried
_forced_off = 0  # depth of disabled() contexts
build_seconds: float | None = None
"""Seconds the last build in this process took (None: loaded from the cache, or not built)."""


class _Query(ctypes.Structure):
    _fields_ = [(name, ctypes.c_int64) if kind == "i" else (name, ctypes.c_void_p) for name, kind in (
        ("dim", "i"), ("num", "i"), ("cells", "p"), ("world", "p"), ("shape", "p"), ("periodic", "p"),
        ("lengths", "p"), ("offsets", "p"), ("num_offsets", "i"), ("self_slot", "i"), ("tstart", "p"),
        ("tend", "p"), ("num_cells", "i"), ("keys", "p"), ("key_shift", "i"), ("half", "i"), ("visit", "p"),
        ("num_visit", "i"), ("order", "p"), ("original", "i"), ("upper_only", "i"),
        ("self_loops", "i"), ("orient", "i"), ("fused", "i"), ("cull", "i"), ("origin", "p"), ("cell_size", "p"),
    )]


class _Output(ctypes.Structure):
    _fields_ = [(name, ctypes.c_int64) if kind == "i" else (name, ctypes.c_void_p) for name, kind in (
        ("capacity", "i"), ("center", "p"), ("other", "p"), ("dist2", "p"), ("rank", "p"), ("next", "i"),
        ("written", "i"), ("occupancy", "i"), ("most", "i"), ("row_count", "p"),
    )]


def _bind(library: ctypes.CDLL) -> str | None:
    """Checks the interface version and sets the functions' signatures (an error, or None)."""
    library.rdpe_cpu_loop_version.restype = ctypes.c_int64
    if library.rdpe_cpu_loop_version() != _VERSION:
        return f"interface version {library.rdpe_cpu_loop_version()}, expected {_VERSION}"
    for name in ("rdpe_pairs_f32", "rdpe_pairs_f64"):
        fn = getattr(library, name)
        fn.restype = ctypes.c_int64
        fn.argtypes = [ctypes.POINTER(_Query), ctypes.c_void_p, ctypes.c_double, ctypes.POINTER(_Output)]
    for name in ("rdpe_run_pairs_f32", "rdpe_run_pairs_f64"):
        fn = getattr(library, name)
        fn.restype = ctypes.c_int64
        fn.argtypes = ([ctypes.c_int64] * 2 + [ctypes.c_void_p] * 3 + [ctypes.c_int64] + [ctypes.c_void_p] * 3
                       + [ctypes.c_double, ctypes.c_int64, ctypes.c_int64, ctypes.c_void_p, ctypes.c_int64]
                       + [ctypes.c_void_p] * 4)
    library.rdpe_place_rows.restype = ctypes.c_int64
    library.rdpe_place_rows.argtypes = [ctypes.c_int64] + [ctypes.c_void_p] * 5
    return None


def _load() -> ctypes.CDLL:
    global build_seconds
    library, seconds = build_library(_SOURCE.read_bytes(), "cpu_loop", check=_bind)
    if seconds is not None:
        build_seconds = seconds
    return library


def library() -> ctypes.CDLL | None:
    """The loaded library, building it on first use; None where it is unavailable or disabled."""
    global _library, _failure
    if _forced_off or os.environ.get("RDPE_TORCH_CPU_LOOP", "1").strip().lower() in ("0", "false", "off", "no"):
        return None
    if _library is None and _failure is None:
        with _lock:
            if _library is None and _failure is None:
                try:
                    _library = _load()
                except Exception as error:  # noqa: BLE001  (any failure means: use the torch path)
                    _failure = str(error)
    return _library


def available() -> bool:
    """Whether the compiled loop serves CPU queries now (builds it on first use)."""
    return library() is not None


def status() -> str:
    """One line: whether the compiled loop is in use, and if not, why."""
    if _forced_off:
        return "off: disabled() in force"
    if os.environ.get("RDPE_TORCH_CPU_LOOP", "1").strip().lower() in ("0", "false", "off", "no"):
        return "off: RDPE_TORCH_CPU_LOOP=0"
    if library() is None:
        return f"off: {_failure}"
    return "on" + (f" (built in {build_seconds:.2f} s)" if build_seconds is not None else " (cached build)")


@contextlib.contextmanager
def disabled() -> Iterator[None]:
    """Use the pure-torch path inside the block (for tests and comparisons)."""
    global _forced_off
    _forced_off += 1
    try:
        yield
    finally:
        _forced_off -= 1


def applies(pos: Tensor) -> bool:
    """Whether the compiled loop serves positions ``pos`` (CPU, float32 or float64, available)."""
    return pos.device.type == "cpu" and pos.dtype in (torch.float32, torch.float64) and available()


@functools.lru_cache(maxsize=None)
def torch_fuses() -> bool:
    """Whether torch's CPU ``addcmul`` (the torch path's ``d^2`` accumulation) rounds once per
    multiply-add here: its AVX2 and AVX-512 kernels are built with FMA; the loop does the same, so
    its squared distances equal the torch path's bit for bit."""
    return torch.backends.cpu.get_cpu_capability() in ("AVX2", "AVX512")


def _ptr(t: Tensor | None) -> int | None:
    return None if t is None else t.data_ptr()


class TablePairs:
    """Pairs of the alive particles of a table, as written by the loop.

    Attributes:
        center, other: ``[E]`` int64 (sorted positions, or original indices where asked).
        dist2: ``[E]`` squared distances in the dtype of the positions (None where not asked).
        rank: ``[E]`` int64 candidate rank of each pair among its center's non-self candidates
            (None where not asked).
        num_alive: A, the particles in a cell.
        occupancy: particles in the fullest cell.
        most: the longest row.
    """

    def __init__(self, center, other, dist2, rank, num_alive, occupancy, most) -> None:
        self.center, self.other, self.dist2, self.rank = center, other, dist2, rank
        self.row_count: Tensor | None = None
        self.num_alive, self.occupancy, self.most = num_alive, occupancy, most


def table_pairs(table, pos: Tensor, radius: float, *, half: bool = False, visit: Tensor | None = None,
                original: bool = False, upper_only: bool = False, self_loops: bool = False, orient: bool = False,
                with_center: bool = True, with_dist2: bool = True, with_rank: bool = False,
                with_row_count: bool = False, num_alive: int | None = None) -> TablePairs:
    """Every pair of ``table``'s particles within ``radius`` (see ``cpu_loop.c`` for the order).

    Args:
        table: a :class:`~.cells.CellTable` built on ``pos``.
        pos: ``[M, D]`` flat positions (CPU, float32 or float64).
        radius: the search radius (at most ``table.grid.max_radius``).
        half: each unordered pair once (the grid must be ``half_shell_ok``).
        visit: ``[V]`` int64 sorted positions of the centers in the order to visit them (default
            every alive particle in sorted order).
        original: write original indices instead of sorted positions.
        upper_only: keep the neighbors of larger original index than the center only.
        self_loops: each center is its own neighbor.
        orient: with ``half`` and original indices, write each pair as (smaller, larger).
        with_center, with_dist2, with_rank, with_row_count: which outputs to fill (``row_count``:
            ``[V]`` int64 neighbors of each visited center).
        num_alive: the particles in a cell, if known (else one searchsorted).
    """
    from .cells import SENTINEL_KEY  # noqa: PLC0415

    lib = library()
    if lib is None:
        raise RuntimeError("the compiled CPU loop is unavailable: " + status())
    grid = table.grid
    device = pos.device
    if num_alive is None:
        num_alive = int(torch.searchsorted(table.keys, torch.tensor(SENTINEL_KEY, device=device)))
    order = table.order[:num_alive]
    pos_sorted = pos.index_select(0, order).contiguous()
    cells = table.cells[:num_alive].contiguous()
    world = table.world[:num_alive].contiguous()
    keys = table.keys[:num_alive].contiguous()
    offsets = grid.offsets(device).contiguous()
    self_slot = int((offsets == 0).all(-1).nonzero())
    shape = torch.tensor(grid.shape, dtype=torch.int64)
    periodic = torch.tensor([int(p) for p in grid.periodic], dtype=torch.int64)
    lengths = torch.tensor(grid.lengths, dtype=torch.float64)
    origin = torch.tensor(grid.origin, dtype=torch.float64)
    cell_size = torch.tensor(grid.cell_size, dtype=torch.float64)
    num_visit = num_alive if visit is None else visit.shape[0]
    if visit is not None:
        visit = visit.to(torch.int64).contiguous()
    needs_order = original or upper_only or orient
    order_c = order.contiguous() if needs_order else None
    query = _Query(
        grid.dim, num_alive, _ptr(cells), _ptr(world), _ptr(shape), _ptr(periodic), _ptr(lengths), _ptr(offsets),
        offsets.shape[0], self_slot, _ptr(table.start), _ptr(table.end), grid.num_cells, _ptr(keys),
        table.key_shift, int(half), _ptr(visit), num_visit, _ptr(order_c), int(original), int(upper_only),
        int(self_loops), int(orient), int(torch_fuses()),
        # cells out of reach are skipped, except where candidate ranks count every candidate or the
        # table is older than the positions (its cells' boxes no longer bound their particles)
        int(not with_rank and not table.margin), _ptr(origin), _ptr(cell_size),
    )
    fn = lib.rdpe_pairs_f32 if pos.dtype == torch.float32 else lib.rdpe_pairs_f64
    dtype = pos.dtype
    # first guess of the pairs per center from the mean occupancy of the cells (grown as measured)
    filled_cells = max(1, int(torch.count_nonzero(table.end - table.start))) if table.start is not None else None
    mean_occ = num_alive / filled_cells if filled_cells else 8.0
    per_center = mean_occ * (4.2 if grid.dim == 3 else 3.2) * (0.5 if half else 1.0) + 2.0
    chunks: list[tuple[Tensor | None, Tensor, Tensor | None, Tensor | None]] = []
    row_count = torch.empty(num_visit, dtype=torch.int64) if with_row_count else None
    out = _Output(0, None, None, None, None, 0, 0, 0, 0, _ptr(row_count))
    capacity = int(num_visit * per_center * 1.15) + 1024
    total = 0
    while out.next < num_visit:
        begun = out.next
        c_buf = torch.empty(capacity, dtype=torch.int64) if with_center else None
        o_buf = torch.empty(capacity, dtype=torch.int64)
        d_buf = torch.empty(capacity, dtype=dtype) if with_dist2 else None
        r_buf = torch.empty(capacity, dtype=torch.int64) if with_rank else None
        out.capacity, out.center, out.other, out.dist2, out.rank = (capacity, _ptr(c_buf), _ptr(o_buf), _ptr(d_buf),
                                                                    _ptr(r_buf))
        written = fn(ctypes.byref(query), pos_sorted.data_ptr(), float(radius) * float(radius), ctypes.byref(out))
        if written < 0:
            raise MemoryError("the compiled CPU loop could not allocate its row buffer")
        if written:
            chunks.append(tuple(None if b is None else b[:written] for b in (c_buf, o_buf, d_buf, r_buf)))
            total += written
        done = out.next - begun
        if out.next < num_visit:
            if done == 0:  # one row larger than the buffer
                capacity *= 2
            else:
                capacity = int((num_visit - out.next) * (total / max(out.next, 1)) * 1.15) + 1024
    del pos_sorted
    if len(chunks) == 1:
        center, other, dist2, rank = chunks[0]
    elif not chunks:
        empty = torch.zeros(0, dtype=torch.int64)
        center = empty if with_center else None
        other, dist2 = empty, pos.new_zeros(0) if with_dist2 else None
        rank = empty if with_rank else None
    else:
        center, other, dist2, rank = (None if parts[0] is None else torch.cat(parts) for parts in zip(*chunks))
    found = TablePairs(center, other, dist2, rank, num_alive, out.occupancy, out.most)
    found.row_count = row_count
    return found


def sorted_edges(table, pos: Tensor, radius: float, *, upper_only: bool = False, self_loops: bool = False,
                 center_row: int = 0) -> Tensor:
    """``[2, E]`` int64: every ordered pair ``(i, j)`` of ``table``'s particles within ``radius``
    (original indices), sorted by ``i``, then ``j``; ``i`` in row ``center_row`` of the result.

    The loop runs in cell order (cache-friendly), then each center's row is moved to its place
    and sorted there (no global sort). ``upper_only`` keeps ``j > i``; ``self_loops`` adds ``(i, i)``.
    """
    lib = library()
    found = table_pairs(table, pos, radius, original=True, upper_only=upper_only, self_loops=self_loops,
                        with_center=False, with_dist2=False, with_row_count=True, num_alive=pos.shape[0])
    edges = torch.empty(2, found.other.shape[0], dtype=torch.int64)
    order = table.order[: found.num_alive].contiguous()
    other = found.other.contiguous()
    if lib.rdpe_place_rows(found.num_alive, found.row_count.data_ptr(), order.data_ptr(), other.data_ptr(),
                           edges[center_row].data_ptr(), edges[1 - center_row].data_ptr()) != 0:
        raise MemoryError("the compiled CPU loop could not allocate its row offsets")
    return edges


def run_pairs(pos_sorted: Tensor, start: Tensor, count: Tensor, visit: Tensor | None, order: Tensor, grid,
              radius: float, half: bool) -> tuple[Tensor, Tensor, Tensor]:
    """``(first, second, dist2)``: :func:`~.pairs.pair_list`'s candidate test in C, the same pairs in
    the same order with the same squared distances as its torch code.

    Args:
        pos_sorted: ``[M, D]`` positions in sorted order (contiguous).
        start, count: ``[M, R]`` int32 runs of sorted positions per sorted center.
        visit: ``[M]`` int64 sorted positions of the centers in visit order, or None (sorted order).
        order: ``[M]`` int64 original index of each sorted position.
    """
    lib = library()
    num, dim = pos_sorted.shape
    runs = start.shape[1]
    start, count, order = start.to(torch.int32).contiguous(), count.to(torch.int32).contiguous(), order.contiguous()
    visit = None if visit is None else visit.to(torch.int64).contiguous()
    periodic = torch.tensor([int(p) for p in grid.periodic], dtype=torch.int64)
    lengths = torch.tensor(grid.lengths, dtype=torch.float64)
    fn = lib.rdpe_run_pairs_f32 if pos_sorted.dtype == torch.float32 else lib.rdpe_run_pairs_f64
    total_candidates = int(count.sum())
    capacity = max(1024, int(total_candidates * (1.0 if half else 0.6)) + 1024)
    nxt = ctypes.c_int64(0)
    chunks = []
    while nxt.value < num:
        begun = nxt.value
        first = torch.empty(capacity, dtype=torch.int64)
        second = torch.empty(capacity, dtype=torch.int64)
        dist2 = torch.empty(capacity, dtype=pos_sorted.dtype)
        written = fn(dim, num, pos_sorted.data_ptr(), start.data_ptr(), count.data_ptr(), runs, _ptr(visit),
                     periodic.data_ptr(), lengths.data_ptr(), float(radius) * float(radius), int(half),
                     int(torch_fuses()), order.data_ptr(), capacity, first.data_ptr(), second.data_ptr(),
                     dist2.data_ptr(), ctypes.byref(nxt))
        if written:
            chunks.append((first[:written], second[:written], dist2[:written]))
        if nxt.value == begun and nxt.value < num:
            capacity *= 2  # one row larger than the buffer
    if not chunks:
        empty = torch.zeros(0, dtype=torch.int64)
        return empty, empty, pos_sorted.new_zeros(0)
    if len(chunks) == 1:
        return chunks[0]
    return tuple(torch.cat(parts) for parts in zip(*chunks))
