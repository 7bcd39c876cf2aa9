"""Dual numbers: a value and its derivative along one variable, carried through a pair function.

A conservative pair interaction states its energy ``U(d)`` once (see
:mod:`rdpe_torch.pairwise.potentials`); its force is ``-dU/dd``. Calling the energy function on
``Dual(d, 1)`` instead of ``d`` gives ``Dual(U(d), U'(d))`` in the same pass (forward-mode
differentiation). The parts of a dual may be torch tensors (the torch backend: exact, and
differentiable again by autograd) or traced :mod:`~rdpe_torch.expr.nodes` expressions (the fused
backend: the derivative becomes part of the generated kernel, a symbolic derivative over the
expression graph). The functions of :mod:`rdpe_torch.expr.ops` accept duals.

A slope that is the Python number 0 stands for "constant": arithmetic on it folds, so the
constants of a potential (its parameters, the cutoff) add no work.
"""

from __future__ import annotations

from typing import Any


def _zero(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and x == 0


def add(a: Any, b: Any) -> Any:
    """``a + b`` folding constant zeros."""
    if _zero(a):
        return b
    if _zero(b):
        return a
    return a + b


def mul(a: Any, b: Any) -> Any:
    """``a * b`` folding constant zeros (and ones)."""
    if _zero(a) or _zero(b):
        return 0
    if isinstance(a, (int, float)) and a == 1:
        return b
    if isinstance(b, (int, float)) and b == 1:
        return a
    return a * b


def sub(a: Any, b: Any) -> Any:
    """``a - b`` folding constant zeros."""
    if _zero(b):
        return a
    if _zero(a):
        return -b
    return a - b


def _power(x: Any, n: int) -> Any:
    """``x ** n`` for a small positive int ``n`` by binary powering (multiplications only: on
    tensors much cheaper than a general power, and what the kernel generator emits anyway)."""
    result, base = None, x
    while n:
        if n & 1:
            result = base if result is None else result * base
        n >>= 1
        if n:
            base = base * base
    return result


def div(a: Any, b: Any) -> Any:
    """``a / b`` folding a constant zero numerator."""
    return 0 if _zero(a) else a / b


def neg(a: Any) -> Any:
    return 0 if _zero(a) else -a


class Dual:
    """``value + slope * eps`` with ``eps^2 = 0``: ``slope`` is the derivative of ``value``.

    Comparisons compare values (a comparison's derivative is 0), so ``ops.where`` on duals
    selects the value and the slope of the same branch.
    """

    __slots__ = ("value", "slope")

    def __init__(self, value: Any, slope: Any = 0) -> None:
        self.value, self.slope = value, slope

    @staticmethod
    def parts(x: Any) -> tuple[Any, Any]:
        """``(value, slope)`` of a dual or of a constant (slope 0)."""
        return (x.value, x.slope) if isinstance(x, Dual) else (x, 0)

    def __add__(self, o: Any) -> "Dual":
        v, s = Dual.parts(o)
        return Dual(self.value + v, add(self.slope, s))

    __radd__ = __add__

    def __sub__(self, o: Any) -> "Dual":
        v, s = Dual.parts(o)
        return Dual(self.value - v, sub(self.slope, s))

    def __rsub__(self, o: Any) -> "Dual":
        v, s = Dual.parts(o)
        return Dual(v - self.value, sub(s, self.slope))

    def __mul__(self, o: Any) -> "Dual":
        v, s = Dual.parts(o)
        return Dual(self.value * v, add(mul(self.slope, v), mul(self.value, s)))

    __rmul__ = __mul__

    def __truediv__(self, o: Any) -> "Dual":
        v, s = Dual.parts(o)  # (u / v)' = u' / v - (u / v) v' / v
        q = self.value / v
        return Dual(q, sub(div(self.slope, v), mul(div(q, v), s)) if not _zero(s) else div(self.slope, v))

    def __rtruediv__(self, o: Any) -> "Dual":
        v, s = Dual.parts(o)  # o / self
        q = v / self.value
        return Dual(q, sub(div(s, self.value), mul(div(q, self.value), self.slope)))

    def __neg__(self) -> "Dual":
        return Dual(-self.value, neg(self.slope))

    def __pos__(self) -> "Dual":
        return self

    def __pow__(self, exponent: Any) -> "Dual":
        if isinstance(exponent, Dual):
            raise TypeError("a dual number raised to a dual power (write it with ops.exp and ops.log)")
        if exponent == 0:
            return Dual(1.0, 0)
        if exponent == 1:
            return self
        if isinstance(exponent, int) and not isinstance(exponent, bool) and 2 <= exponent <= 16:
            below = _power(self.value, exponent - 1)  # x^(n-1) by multiplications, then x^n = x^(n-1) x
            return Dual(below * self.value, mul(mul(exponent, below), self.slope))
        return Dual(self.value ** exponent, mul(mul(exponent, self.value ** (exponent - 1)), self.slope))

    def __abs__(self) -> "Dual":
        from . import ops  # noqa: PLC0415

        return ops.absolute(self)

    def __lt__(self, o): return self.value < Dual.parts(o)[0]
    def __le__(self, o): return self.value <= Dual.parts(o)[0]
    def __gt__(self, o): return self.value > Dual.parts(o)[0]
    def __ge__(self, o): return self.value >= Dual.parts(o)[0]

    def __bool__(self) -> bool:
        raise TypeError("a pair function branched on a dual number (use ops.where)")

    def __repr__(self) -> str:
        return f"Dual({self.value!r}, {self.slope!r})"
