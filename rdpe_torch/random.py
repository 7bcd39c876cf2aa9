"""Counter-based randomness: every random number is a hash of (world seed, step, stream, index).

No ``torch.Generator`` state is carried: a world's numbers depend only on its own seed and
step counter, so a world resets reproducibly whatever the others do, B does not change any
world's stream, a re-run of a step gives the same numbers, and CPU and CUDA agree bit for bit
(integer arithmetic only). The mixer is a 32-bit two-round multiply-xorshift hash
("lowbias32"-style, multipliers below 2**31 so that int64 products never overflow).

Also here: seeded 2D/3D gradient (Perlin) noise with its analytic gradient, standing in for
rdpe's simplex noise.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .constants import constant

MASK32 = 0xFFFFFFFF
_GOLDEN = 0x9E3779B1 & 0x7FFFFFFF


def mix32(x: Tensor) -> Tensor:
    """Hash int64 values (taken modulo 2**32) to uniformly spread values in ``[0, 2**32)``."""
    x = x & MASK32
    x = x ^ (x >> 16)
    x = (x * 0x21F0AAAD) & MASK32
    x = x ^ (x >> 15)
    x = (x * 0x735A2D97) & MASK32
    x = x ^ (x >> 15)
    return x


def stream_id(name: str) -> int:
    """A stable 32-bit id for a named random stream (FNV-1a of the name's UTF-8 bytes).

    The bytes are made from the characters' code points, not by ``str.encode``: ``torch.compile``
    folds this to a constant, where before torch 2.13 it could not iterate over ``bytes`` (a graph
    break at every draw of a compiled spawn)."""
    h = 0x811C9DC5
    for char in name:
        for byte in _utf8(ord(char)):
            h = ((h ^ byte) * 0x01000193) & MASK32
    return h


def _utf8(code: int) -> tuple[int, ...]:
    if code < 0x80:
        return (code,)
    if code < 0x800:
        return (0xC0 | code >> 6, 0x80 | code & 0x3F)
    if code < 0x10000:
        return (0xE0 | code >> 12, 0x80 | code >> 6 & 0x3F, 0x80 | code & 0x3F)
    return (0xF0 | code >> 18, 0x80 | code >> 12 & 0x3F, 0x80 | code >> 6 & 0x3F, 0x80 | code & 0x3F)


def check_seed(seed: object, name: str = "seed") -> None:
    """Raise a clear error unless ``seed`` is a non-negative int."""
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise TypeError(f"{name}: expected a non-negative int, got {type(seed).__name__} {seed!r}")
    if seed < 0:
        raise ValueError(f"{name}: expected a non-negative int, got {seed}")


def fold_seed(seed: int) -> int:
    """A 32-bit key from every bit of ``seed``: the low 32 bits as they are, each higher 32-bit
    word mixed in, so ``2**32`` and ``0`` differ while seeds below ``2**32`` keep their streams."""
    key = seed & MASK32
    high = seed >> 32
    while high:
        key = mix32_int(key ^ mix32_int((high & MASK32) + 0x2545F491))
        high >>= 32
    return key


def derive_seeds(seed: int, num_worlds: int, device=None, world_offset: int = 0) -> Tensor:
    """``[B]`` int64 seeds of worlds ``world_offset .. world_offset + B - 1`` from one integer seed.

    World w's seed depends on ``seed`` (every bit of it) and w only, so a shard of worlds
    (``world_offset`` > 0) gets the seeds the same worlds have in one big batch.
    """
    check_seed(seed)
    worlds = torch.arange(world_offset, world_offset + num_worlds, dtype=torch.int64, device=device)
    return mix32(mix32(torch.full_like(worlds, fold_seed(seed))) + worlds * _GOLDEN)


def next_seeds(seed: Tensor) -> Tensor:
    """The seeds of the next episode of each world (a deterministic chain)."""
    return mix32(seed + 0x632BE5AB)


def _world_keys(seed: Tensor, counter: Tensor, stream: int) -> Tensor:
    return mix32(mix32(seed ^ stream) + mix32(counter + 0x5BD1E995))


def random_bits(seed: Tensor, counter: Tensor, stream: int, shape: tuple[int, ...]) -> Tensor:
    """``[B, *shape]`` int64 hashes in ``[0, 2**32)`` for each world (seed ``[B]``, counter ``[B]``)."""
    keys = _world_keys(seed, counter, stream)
    count = 1
    for s in shape:
        count *= s
    index = torch.arange(count, dtype=torch.int64, device=seed.device)
    bits = mix32(keys[:, None] ^ mix32(index * _GOLDEN))
    return bits.reshape(seed.shape[0], *shape)


def _working(dtype: torch.dtype) -> torch.dtype:
    """Random numbers are made in at least float32 (24 bits do not fit a half-precision mantissa)."""
    return torch.float32 if dtype in (torch.float16, torch.bfloat16) else dtype


def uniform(seed: Tensor, counter: Tensor, stream: int, shape: tuple[int, ...], dtype=torch.float32) -> Tensor:
    """``[B, *shape]`` uniform numbers in ``[0, 1)`` with 24 random bits each (drawn in float32
    or wider, then cast to ``dtype``)."""
    bits = random_bits(seed, counter, stream, shape)
    return ((bits >> 8).to(_working(dtype)) * (1.0 / (1 << 24))).to(dtype)


def normal(seed: Tensor, counter: Tensor, stream: int, shape: tuple[int, ...], dtype=torch.float32) -> Tensor:
    """``[B, *shape]`` standard normal numbers (Box-Muller on two uniform streams, in float32 or
    wider, then cast to ``dtype``)."""
    work = _working(dtype)
    u1 = uniform(seed, counter, stream, shape, work)
    u2 = uniform(seed, counter, mix32_int(stream + 1), shape, work)
    radius = torch.sqrt(-2.0 * torch.log1p(-u1))  # 1 - u1 in (0, 1]: finite
    return (radius * torch.cos(2.0 * torch.pi * u2)).to(dtype)


def mix32_int(value: int) -> int:
    """:func:`mix32` on a Python int (for deriving stream ids; no tensor, no host sync)."""
    x = value & MASK32
    x ^= x >> 16
    x = (x * 0x21F0AAAD) & MASK32
    x ^= x >> 15
    x = (x * 0x735A2D97) & MASK32
    x ^= x >> 15
    return x


# ----------------------------------------------------------------------------- gradient noise
def _fade(t: Tensor) -> tuple[Tensor, Tensor]:
    """Quintic fade 6t^5 - 15t^4 + 10t^3 and its derivative."""
    return t * t * t * (t * (t * 6 - 15) + 10), 30 * t * t * (t * (t - 2) + 1)


def gradient_noise(q: Tensor, seed: Tensor, with_gradient: bool = False):
    """Seeded Perlin gradient noise at points ``q [B, ..., D]`` (D = 2 or 3) for world seeds ``[B]``.

    Returns values in about ``[-1, 1]``, shape ``[B, ...]``, smooth in ``q`` (C2), zero on the
    integer lattice; with ``with_gradient`` also the analytic gradient ``[B, ..., D]``.
    """
    dim = q.shape[-1]
    lead = q.shape[:-1]
    cell = torch.floor(q)
    frac = q - cell
    cell = cell.to(torch.int64)
    fade, dfade = _fade(frac)
    wseed = seed.view(seed.shape[0], *([1] * (len(lead) - 1)))
    value = torch.zeros(lead, dtype=q.dtype, device=q.device)
    grad = torch.zeros_like(q) if with_gradient else None
    primes = (0x1B873593, 0x19660D, 0x2C1B3C6D)
    for corner in range(1 << dim):
        bits = [(corner >> a) & 1 for a in range(dim)]
        h = mix32(wseed)
        for a in range(dim):
            h = mix32(h ^ (((cell[..., a] + bits[a]) & MASK32) * primes[a]))
        # gradient: a random direction from the hash (uniform angle in 2D, 12 Perlin edges in 3D)
        if dim == 2:
            angle = (h & 0xFFFF).to(q.dtype) * (2 * torch.pi / 65536)
            g = torch.stack([torch.cos(angle), torch.sin(angle)], -1)
        else:
            g = constant(_PERLIN_EDGES, q.dtype, q.device)[h % 12]
        offset = frac - constant(bits, q.dtype, q.device)
        dot = (g * offset).sum(-1)
        weight = torch.ones(lead, dtype=q.dtype, device=q.device)
        for a in range(dim):
            weight = weight * (fade[..., a] if bits[a] else 1 - fade[..., a])
        value = value + weight * dot
        if with_gradient:
            for a in range(dim):
                dw = torch.ones(lead, dtype=q.dtype, device=q.device)
                for b in range(dim):
                    if b == a:
                        dw = dw * (dfade[..., b] if bits[b] else -dfade[..., b])
                    else:
                        dw = dw * (fade[..., b] if bits[b] else 1 - fade[..., b])
                grad[..., a] = grad[..., a] + dw * dot + weight * g[..., a]
    if with_gradient:
        return value, grad
    return value


_PERLIN_EDGES = (
    (1, 1, 0), (-1, 1, 0), (1, -1, 0), (-1, -1, 0),
    (1, 0, 1), (-1, 0, 1), (1, 0, -1), (-1, 0, -1),
    (0, 1, 1), (0, -1, 1), (0, 1, -1), (0, -1, -1),
)
