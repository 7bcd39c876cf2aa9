"""The CPU twin of a CUDA-graph capture: run code on the CPU and list every operation that a
capture on the card would refuse.

A CUDA graph records kernels only. Inside a capture, an operation that reads a device tensor on
the host (``item``, ``bool``, ``tolist``, ``nonzero``, boolean-mask indexing, ...), that copies
host data to the device (``torch.tensor(list, device=...)``, indexing with a Python list, a
number put at tensor indices, a CPU tensor mixed into a device op), or that draws from a
generator of its own fails the capture ("operation failed due to a previous error during
capture"). On the CPU none of that fails, so :class:`CaptureAudit` watches for it instead, under
a :class:`~torch.overrides.TorchFunctionMode` (Python-level calls, with their arguments) and a
:class:`~torch.utils._python_dispatch.TorchDispatchMode` (aten operations, also those that
functions run in C++), and records each with the innermost stack frame in ``envs/`` or
``rdpe_torch/`` (``path:line in function``).

Every CPU tensor counts as a device tensor, except host tensors: those made from host data
without a device (``torch.tensor(data)``, ``torch.from_numpy``), by ``.cpu()``, and the results
of operations on host tensors alone. Enter the audit before the code under test builds its
constants, so that their provenance is known, then record only the part a graph captures::

    with CaptureAudit() as audit:
        env = build()              # provenance tracked, nothing recorded
        with audit.recording():
            env.captured_body()    # every capture-illegal operation recorded
    assert not audit.findings, audit.report()

:func:`audit_env_step` does this for what :class:`~rdpe_envs.graphed.GraphedEnvStep` captures.

Legal, so not reported: factories that fill on the device (``zeros``, ``empty``, ``full`` with a
number, ``arange``, ``linspace``), Python numbers as operands, a number put under one boolean mask
(a ``masked_fill``), draws from the default generator, ``one_hot`` with ``num_classes`` (its range
checks read the host on the CPU only), and host reads of host tensors. What the card's code skips
under capture is skipped here too (:meth:`CaptureAudit.recording`); the lines of :data:`CPU_ONLY`
(branches a CUDA step never takes) are kept apart. A 0-dim CPU tensor in a device op (``SCALAR``)
is reported unless ``strict_scalars=False``.

Also recorded, though a capture allows it: a floating-point accumulation that CUDA runs with
atomics (``index_add``, ``scatter_add``, ``scatter_reduce`` by sum, ...: ``ORDER``). Such a sum
adds its terms in the order they land, so the captured step and the eager one (which
``tests/test_cuda.py`` compares bitwise), or two runs of either, differ in the last bits.

Limits: a tensor made before the audit is entered counts as a device tensor; a branch on
``device.type`` runs the CPU's side only (a ``prepare`` step can steer a scene past a CPU-only
shortcut); kernels are not run on a card, so what fails only inside one (a Triton compile, the
allocator) is not seen.
"""

from __future__ import annotations

import contextlib
import linecache
import os
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

import torch
from torch.overrides import TorchFunctionMode
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils._pytree import tree_flatten

ROOT = Path(__file__).resolve().parents[1]
PROJECT = tuple(str(ROOT / d) + os.sep for d in ("envs", "rdpe_torch"))
_HOST = "_capture_audit_host"  # attribute marking a host tensor

SYNC = "host synchronization"
COPY = "host-to-device copy"
SHAPE = "data-dependent shape (host synchronization)"
GENERATOR = "a generator of its own (not the device's default, not registered with the graph)"
QUIET = "legal here, and what it runs in C++ is not looked at"  # not a finding
SCALAR = "a CPU scalar tensor in a device op (legal in elementwise kernels, its value baked into the graph)"
ORDER = ("a floating-point sum by atomics on CUDA (terms added in the order they land: a captured step and "
         "an eager one, or two runs, differ in the last bits)")

_T = torch.Tensor


def _both(*names: str) -> set:
    """``torch.<name>`` and ``Tensor.<name>`` for each name (where they exist)."""
    return {f for n in names for f in (getattr(torch, n, None), getattr(_T, n, None)) if f is not None}


_SYNC_METHODS = _both("is_nonzero", "equal", "allclose") | {
    _T.item, _T.__bool__, _T.__float__, _T.__int__, _T.__index__, _T.__complex__, _T.tolist, _T.numpy, _T.__array__,
    _T.__format__, _T.__repr__, _T.__str__, _T.__contains__}
_SHAPE_FUNCTIONS = _both("nonzero", "argwhere", "masked_select", "unique", "unique_consecutive", "bincount")
_FILLS = {torch.full, torch.full_like, _T.new_full}  # a tensor fill value is read on the host
_HOST_DATA = {torch.tensor, torch.as_tensor, torch.asarray, torch.from_numpy, torch.frombuffer, _T.new_tensor}
_DEVICE_MOVES = {_T.to, _T.cuda, _T.cpu, _T.copy_}
_CHECKED_ON_CPU = {torch.nn.functional.one_hot}  # value checks (host reads) on the CPU only, given num_classes
_NAMES = {getattr(torch, n): f"torch.{n}" for n in ("unique", "unique_consecutive")}  # Python wrappers
_SHAPE_ATEN = {"nonzero", "nonzero_numpy", "argwhere", "masked_select", "_unique", "_unique2", "unique_dim",
               "unique_consecutive", "unique_dim_consecutive", "bincount", "histc"}
_SYNC_ATEN = {"_local_scalar_dense", "is_nonzero", "equal", "item"}
# accumulations that CUDA runs with atomics (torch.use_deterministic_algorithms' list); index_put
# with accumulate=True sorts its indices on CUDA, and is deterministic there
_ATOMIC_ATEN = {"index_add", "index_add_", "scatter_add", "scatter_add_", "scatter_reduce", "scatter_reduce_",
                "index_reduce", "index_reduce_", "put", "put_", "_embedding_bag", "embedding_dense_backward"}


@dataclass(frozen=True)
class Finding:
    """One capture-illegal operation: ``op`` (``Tensor.item``, ``aten.nonzero``, ...), ``why``
    (one of this module's kinds), ``where`` (``path:line in function``, the innermost project
    frame, path relative to the repository) and ``stack`` (the project frames, outermost first)."""

    op: str
    why: str
    where: str
    stack: tuple[str, ...]

    def __str__(self) -> str:
        return f"{self.where}: {self.op} ({self.why})"


def is_host(t: Any) -> bool:
    """Whether ``t`` is a tensor the audit counts as host data (see the module docstring)."""
    return isinstance(t, torch.Tensor) and getattr(t, _HOST, False)


def _mark_host(out: Any) -> None:
    for leaf in tree_flatten(out)[0]:
        if isinstance(leaf, torch.Tensor):
            try:
                setattr(leaf, _HOST, True)
            except (AttributeError, RuntimeError):  # a tensor that takes no attributes
                pass


def _name(func: Any) -> str:
    if func in _NAMES:
        return _NAMES[func]
    qual = getattr(func, "__qualname__", None) or getattr(func, "__name__", None) or str(func)
    for prefix, to in (("TensorBase.", "Tensor."), ("_VariableFunctionsClass.", "torch.")):
        if qual.startswith(prefix):
            qual = to + qual[len(prefix):]
    if "." not in qual:
        qual = f"torch.{qual}"
    return qual


CPU_ONLY = {
    ("rdpe_torch/spatial/recent.py", "_same", "torch.equal(copy, _bits(t))"):
        "the reuse of recent cell tables applies to CPU tensors only (Recent.applies)",
    ("rdpe_torch/spatial/cells.py", "_dense_runs", "torch.bincount(linear, minlength=num + 1)"):
        "the CPU's count-and-prefix-sum branch; other devices return searchsorted's table before it",
    ("envs/vmas_like/discovery.py", "respawn",
     'covered.device.type == "cpu" and not torch.compiler.is_compiling() and not bool(covered.any())'):
        "a shortcut guarded by the device type on the same line",
}
"""CPU-only branches, which a CUDA step never takes: (``path``, function, the source line's text)
of each. A finding on such a line is kept apart (:attr:`CaptureAudit.cpu_only`), not reported;
the line's text must match, so that an edit of the guard shows up again."""


def _cpu_only(where: str) -> bool:
    place, _, function = where.partition(" in ")
    path, _, line = place.rpartition(":")
    text = linecache.getline(str(ROOT / path), int(line)) if line.isdigit() else ""
    return any(p == path and f == function and snippet in text for p, f, snippet in CPU_ONLY)


_REAL: dict[str, str] = {}


def _project_frames() -> list[str]:
    """``path:line in function`` of the project's frames on the stack, outermost first."""
    frames, f = [], sys._getframe(2)
    while f is not None:
        filename = f.f_code.co_filename
        real = _REAL.get(filename)
        if real is None:
            real = _REAL[filename] = os.path.realpath(filename)
        if real.startswith(PROJECT):
            frames.append(f"{os.path.relpath(real, ROOT)}:{f.f_lineno} in {f.f_code.co_name}")
        f = f.f_back
    return frames[::-1]


def _list_index(index: Any) -> bool:
    """Whether a ``__getitem__``/``__setitem__`` index holds a Python sequence or an array (copied to the device)."""
    parts = index if isinstance(index, tuple) else (index,)
    return any(isinstance(p, (list, tuple, range)) or type(p).__module__ == "numpy" and hasattr(p, "shape")
               for p in parts)


def _advanced(index: Any) -> bool:
    parts = index if isinstance(index, tuple) else (index,)
    return any(isinstance(p, torch.Tensor) for p in parts)


def _tensor_repeats(args: tuple, kwargs: dict) -> bool:
    """Whether a ``repeat_interleave`` call has tensor repeats and no ``output_size`` (its length read on the host)."""
    if kwargs.get("output_size") is not None or len(args) >= 4:
        return False
    if len(args) == 1 and "repeats" not in kwargs:  # repeat_interleave(repeats)
        return True
    return isinstance(args[1] if len(args) > 1 else kwargs.get("repeats"), torch.Tensor)


def _bool_index(index: Any) -> bool:
    parts = index if isinstance(index, tuple) else (index,)
    return any(isinstance(p, torch.Tensor) and p.dtype in (torch.bool, torch.uint8) for p in parts)


def _classify(func: Any, args: tuple, kwargs: dict, leaves: list) -> tuple[str | None, bool]:
    """The finding's kind of one call (None: legal under capture) and whether its result is host data."""
    tensors = [t for t in leaves if isinstance(t, torch.Tensor)]
    host = any(is_host(t) for t in tensors)
    device = any(not is_host(t) for t in tensors)
    kind, out_host = None, bool(tensors) and not device
    if func in _HOST_DATA:
        data = args[1] if func is _T.new_tensor else (args[0] if args else kwargs.get("data", kwargs.get("obj")))
        on_device = func is _T.new_tensor or kwargs.get("device") is not None
        if not isinstance(data, torch.Tensor) or is_host(data):
            return (COPY if on_device else None), not on_device
        return None, False
    if func in _DEVICE_MOVES:
        src = args[0]
        if func is _T.copy_:
            dst, other = args[0], args[1]
            kind = COPY if is_host(other) and not is_host(dst) else SYNC if is_host(dst) and not is_host(other) else None
            return kind, is_host(dst)
        named = [*args[1:], *kwargs.values()]
        if func is _T.cpu or any(isinstance(a, str) and a == "cpu" for a in named):
            return (None if is_host(src) else SYNC), True
        if func is _T.cuda or any(isinstance(a, (torch.device, str, torch.Tensor)) for a in named):
            return (COPY if is_host(src) else None), False
        return None, is_host(src)  # a dtype conversion
    if func in _CHECKED_ON_CPU:
        classes = args[1] if len(args) > 1 else kwargs.get("num_classes", -1)
        return (SYNC if classes == -1 and device else QUIET), out_host
    if func in _SYNC_METHODS:
        kind = SYNC if device else None
    elif func in _FILLS:
        fill = args[1] if len(args) > 1 else kwargs.get("fill_value")
        kind = SYNC if isinstance(fill, torch.Tensor) and not is_host(fill) else None
    elif func in _SHAPE_FUNCTIONS or func in (torch.where, _T.where) and len(args) + len(kwargs) == 1:
        kind = SHAPE if device else None
    elif func in (torch.repeat_interleave, _T.repeat_interleave):
        kind = SHAPE if device and _tensor_repeats(args, kwargs) else None
    elif func in (_T.__getitem__, _T.__setitem__) and not is_host(args[0]):
        kind = _index_kind(func is _T.__setitem__, args)
    if kind is None and host and device:  # a CPU tensor mixed into a device op: copied over, or a CPU scalar
        kind = SCALAR if all(t.dim() == 0 for t in tensors if is_host(t)) else COPY
    if kind is None and any(isinstance(g, torch.Generator) and g is not torch.default_generator for g in leaves):
        kind = GENERATOR
    return kind, out_host


def _index_kind(setting: bool, args: tuple) -> str | None:
    """The finding's kind of ``device_tensor[index]`` (or ``device_tensor[index] = value``)."""
    index = args[1]
    if _list_index(index) or any(is_host(p) for p in tree_flatten(index)[0]):
        return COPY
    if _bool_index(index):  # but a number put under one bool mask is a masked_fill: legal
        return SHAPE if not setting or isinstance(args[2], torch.Tensor) else None
    if setting and (is_host(args[2]) or _advanced(index) and not isinstance(args[2], torch.Tensor)):
        return COPY  # a number put at tensor indices: index_put_ copies it over as a CPU tensor
    return None


def _atomic_sum(name: str, args: tuple, kwargs: dict) -> bool:
    """Whether the aten operation ``name`` adds floating-point terms by atomics on CUDA."""
    if name not in _ATOMIC_ATEN or not (args and isinstance(args[0], torch.Tensor) and args[0].is_floating_point()):
        return False
    if name in ("put", "put_"):  # put(self, index, source, accumulate)
        return bool(kwargs.get("accumulate", len(args) > 3 and args[3]))
    if name.startswith(("scatter_reduce", "index_reduce")):  # (self, dim, index, src, reduce, ...)
        return kwargs.get("reduce", args[4] if len(args) > 4 else "sum") not in ("amax", "amin")
    return True


def _aten_kind(func: Any, args: tuple, kwargs: dict) -> str | None:
    """The finding's kind of an aten operation (what functions run in C++ included)."""
    name = func._schema.name.split("::")[-1]
    if all(is_host(t) for t in tree_flatten((args, kwargs))[0] if isinstance(t, torch.Tensor)):
        return None
    if name in _SYNC_ATEN:
        return SYNC
    if _atomic_sum(name, args, kwargs):
        return ORDER
    if name in _SHAPE_ATEN or name == "repeat_interleave" and func._overloadname != "self_int" \
            and kwargs.get("output_size") is None:
        return SHAPE
    if name == "index" and any(isinstance(t, torch.Tensor) and t.dtype in (torch.bool, torch.uint8)
                               for t in (args[1] if len(args) > 1 else ())):
        return SHAPE
    return None


class _Functions(TorchFunctionMode):
    def __init__(self, audit: CaptureAudit) -> None:
        super().__init__()
        self.audit = audit

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        kind, out_host = _classify(func, args, kwargs, tree_flatten((args, kwargs))[0])
        if kind is None:
            out = func(*args, **kwargs)
        else:
            audit = self.audit
            if kind is not QUIET:
                audit._record(_name(func), kind)
            audit._quiet += 1  # what the function runs in C++ is this finding, not another
            try:
                out = func(*args, **kwargs)
            finally:
                audit._quiet -= 1
        if out_host:
            _mark_host(out)
        return out


class _Aten(TorchDispatchMode):
    def __init__(self, audit: CaptureAudit) -> None:
        super().__init__()
        self.audit = audit

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        if not self.audit._quiet and self.audit._on:
            kind = _aten_kind(func, args, kwargs)
            if kind is not None:
                self.audit._record(f"aten.{func._schema.name.split('::')[-1]}", kind)
        return func(*args, **kwargs)


class CaptureAudit:
    """A context that tracks which tensors are host data and, inside :meth:`recording`, records
    every capture-illegal operation as a :class:`Finding` (``findings``, first occurrence per
    operation and place; ``counts``: how often each was hit).

    Args:
        strict_scalars: a 0-dim CPU tensor mixed into a device op (``SCALAR``) is a finding (the
            default). The card accepts it in elementwise kernels, reading its value on the host
            at capture, so the graph replays that value; with False such uses go to ``notes``.

    Attributes:
        cpu_only: place -> operation of what ran on the lines of :data:`CPU_ONLY`.
        notes: the ``SCALAR`` uses, when not strict.
    """

    def __init__(self, strict_scalars: bool = True) -> None:
        self.strict_scalars = strict_scalars
        self.findings: list[Finding] = []
        self.counts: dict[tuple[str, str], int] = {}
        self.cpu_only: dict[str, str] = {}
        self.notes: list[Finding] = []
        self._on = False
        self._quiet = 0
        self._stack: contextlib.ExitStack | None = None

    def __enter__(self) -> Self:
        self._stack = contextlib.ExitStack()
        self._stack.enter_context(_Functions(self))
        self._stack.enter_context(_Aten(self))
        return self

    def __exit__(self, *exc) -> None:
        stack, self._stack = self._stack, None
        stack.__exit__(*exc)

    @contextlib.contextmanager
    def recording(self) -> Iterator[CaptureAudit]:
        """Record the capture-illegal operations of the block (the part a graph would capture).
        Inside, the block sees a capture as the card's code does: device tensors say ``is_cuda``
        and ``torch.cuda.is_current_stream_capturing()`` is True (the checks that code skips
        under capture are skipped)."""
        capturing = torch.cuda.is_current_stream_capturing
        torch.Tensor.is_cuda = property(lambda t: not is_host(t))
        torch.cuda.is_current_stream_capturing = lambda: True
        self._on = True
        try:
            yield self
        finally:
            self._on = False
            del torch.Tensor.is_cuda  # TensorBase's own again
            torch.cuda.is_current_stream_capturing = capturing

    def _record(self, op: str, why: str) -> None:
        if not self._on:
            return
        stack = _project_frames()
        where = stack[-1] if stack else "<outside envs/ and rdpe_torch/>"
        if _cpu_only(where):
            self.cpu_only.setdefault(where, op)
            return
        key = (op, where)
        if key not in self.counts:
            found = Finding(op, why, where, tuple(stack))
            (self.notes if why == SCALAR and not self.strict_scalars else self.findings).append(found)
        self.counts[key] = self.counts.get(key, 0) + 1

    def report(self, frames: int = 3) -> str:
        """The findings, one a line, each with its callers (up to ``frames`` project frames)."""
        if not self.findings:
            return "no capture-illegal operation"
        lines = []
        for f in self.findings:
            callers = " <- ".join(reversed(f.stack[-frames - 1:-1]))
            lines.append(f"{f} x{self.counts[(f.op, f.where)]}" + (f"  [called from {callers}]" if callers else ""))
        return "\n".join(lines)


def audit_env_step(make_task: Callable[[], Any], num_worlds: int = 8, warmup: int = 3, seed: int = 0,
                   prepare: Callable[[Any], None] | None = None, strict_scalars: bool = True) -> CaptureAudit:
    """The audit of what :class:`~rdpe_envs.graphed.GraphedEnvStep` captures for ``task``
    (``GraphedEnvStep._pass``: act, simulate, restart the worlds in the static ``restart`` mask,
    observe, reward, copy back), as the card runs it: deferred checks, ``sync_free`` (the reset
    inside the step always taken), uniform random actions. The core is built under the audit
    (its constants' provenance tracked), stepped ``warmup`` times through the graphed core, then
    two passes are recorded: one restarting some worlds and one restarting none. ``make_task()``
    (the task, also built under the audit) is called once; ``prepare(core)``, if given, sets the
    scene up for the recorded passes (e.g. where a CPU-only shortcut would skip the device path)."""
    from rdpe_envs.core import EnvCore

    gen = torch.Generator().manual_seed(seed)
    some = torch.arange(num_worlds) % 3 == 0
    with CaptureAudit(strict_scalars) as audit:
        task = make_task()
        actions = [torch.rand(num_worlds, *task.action_shape, generator=gen) * 2 - 1 for _ in range(warmup + 2)]
        core = EnvCore(task, num_worlds, seed=seed, sync_every=10 ** 6, cuda_graph=True)
        core.sync_free = True  # every accelerator path, on the CPU
        for k in range(warmup):
            core.step(actions[k], restart=some if k == 1 else None)
        graphed = core.graphed
        if graphed is None:
            raise RuntimeError(f"{type(task).__name__}: the core made no graphed step")
        if prepare is not None:
            prepare(core)
        for k, restart in enumerate((some, torch.zeros_like(some))):
            graphed._load()
            graphed.action.copy_(actions[warmup + k])
            graphed.restart.copy_(restart)
            graphed._point_core_at_statics()
            with audit.recording():
                graphed._pass()
    return audit
