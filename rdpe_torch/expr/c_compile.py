"""Building C source into a shared library loaded with :mod:`ctypes`, cached on disk.

Used by the compiled CPU neighbor loop (:mod:`rdpe_torch.spatial.cpu_loop`, fixed source) and by
the generated CPU pair kernel (:mod:`rdpe_torch.pairwise.c_kernel`, source generated per scene).
The system C compiler (``$CC``, else ``cc``, ``gcc`` or ``clang``) builds the source with
``-O3 -march=native -ffp-contract=off -fno-fast-math`` (IEEE arithmetic, no contraction of
``a * b + c`` into a fused multiply-add the source did not write), then without
``-march=native`` if that fails. The library is kept under :func:`cache_dir`, named by a hash
of the source, the compiler, its flags, the CPU's feature flags and the platform, so later
processes load it without compiling.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

FLAGS = ["-O3", "-march=native", "-ffp-contract=off", "-fno-fast-math", "-fPIC", "-shared", "-std=c99"]
PORTABLE_FLAGS = [f for f in FLAGS if f != "-march=native"]


def compiler() -> str | None:
    """The C compiler to use: ``$CC``, else the first of ``cc``, ``gcc``, ``clang`` on the path."""
    for name in ([os.environ["CC"]] if os.environ.get("CC") else []) + ["cc", "gcc", "clang"]:
        path = shutil.which(name)
        if path:
            return path
    return None


def cpu_signature() -> str:
    """What -march=native depends on: the CPU's feature flags (Linux), else the machine name."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("flags", "Features")):
                return line
    except OSError:
        pass
    return platform.machine() + platform.processor()


def cache_dir() -> Path:
    """Where built libraries are kept: ``$RDPE_TORCH_CACHE``, else ``$XDG_CACHE_HOME/rdpe_torch``,
    else ``~/.cache/rdpe_torch``."""
    if os.environ.get("RDPE_TORCH_CACHE"):
        return Path(os.environ["RDPE_TORCH_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "rdpe_torch"


def _compile(cc: str, source: bytes, target: Path, flags: Sequence[str]) -> float:
    """Compiles ``source`` into ``target`` (atomically); returns the seconds it took."""
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=target.parent)
    os.close(fd)
    src = tmp[:-3] + ".c"
    try:
        Path(src).write_bytes(source)
        began = time.perf_counter()
        done = subprocess.run([cc, *flags, src, "-o", tmp, "-lm"], check=False, capture_output=True, text=True,
                              timeout=120)
        if done.returncode != 0:
            raise RuntimeError(f"{cc} failed: {done.stderr.strip()[-800:]}")
        seconds = time.perf_counter() - began
        os.replace(tmp, target)  # atomic: concurrent builders leave one complete library
        return seconds
    finally:
        for path in (tmp, src):
            if os.path.exists(path):
                os.remove(path)


def build_library(source: str | bytes, name: str, extra_flags: Sequence[str] = (),
                  check: Callable[[ctypes.CDLL], str | None] | None = None) -> tuple[ctypes.CDLL, float | None]:
    """``(library, build seconds)`` of C ``source`` (seconds None: loaded from the cache).

    Args:
        source: the C source text.
        name: the prefix of the cached library's file name.
        extra_flags: added to the compiler flags (e.g. ``-fopenmp``); part of the cache key.
        check: ``check(library) -> error or None``, run on a loaded library (an error tries the
            next flag set).

    Raises:
        RuntimeError: no compiler, or every flag set failed (the reasons joined).
    """
    cc = compiler()
    if cc is None:
        raise RuntimeError("no C compiler found ($CC, cc, gcc or clang)")
    data = source.encode() if isinstance(source, str) else source
    errors = []
    for base in (FLAGS, PORTABLE_FLAGS):
        flags = [*base, *extra_flags]
        tag = hashlib.sha256(b"\0".join([data, cc.encode(), " ".join(flags).encode(), cpu_signature().encode(),
                                         sys.platform.encode()])).hexdigest()[:16]
        target = cache_dir() / f"{name}_{tag}.so"
        seconds = None
        try:
            if not target.exists():
                seconds = _compile(cc, data, target, flags)
            library = ctypes.CDLL(str(target))
        except (OSError, RuntimeError, subprocess.SubprocessError) as error:
            errors.append(str(error))
            continue
        problem = check(library) if check is not None else None
        if problem:
            errors.append(f"{target}: {problem}")
            continue
        return library, seconds
    raise RuntimeError("; ".join(errors))
