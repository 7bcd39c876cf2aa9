"""The torch backend's evaluation of pair terms on neighbor lists: the reference and the gradient path.

Two layouts of the same pairs:

* :class:`EdgeLayout`: E flat edges (particle, neighbor), the pairs within each term's radius
  compacted out of the step's list (data-dependent sizes: one host sync; what the CPU uses).
  Sums scatter with ``index_add`` in edge order, which is fixed, so results are bitwise
  reproducible on the CPU.
* :class:`DenseLayout`: the padded ``[B, N, K]`` lists, masked (fixed shapes, no host sync: for
  ``torch.compile``, CUDA graphs and GPU fallbacks). Masked-out slots are given the geometry of
  a pair at the radius before a term's function sees them, so functions singular at ``d = 0``
  stay finite there in value and gradient.

A pair scalar is a tensor ``[..., 1]``, a pair vector ``[..., D]``.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import torch
from torch import Tensor

from ..spatial.geometry import pair_distance, pair_unit
from .terms import BoundTerm, Nearest, PairTerm, Table, term_mask, term_value


class PairInputs:
    """Per-particle values the pair terms may read: the snapshot's ``vel [B, N, D]``, ``type
    [B, N]`` and scalar channels ``[B, N]`` (looked up by name)."""

    def __init__(self, vel: Tensor, type: Tensor | None, channels: dict[str, Tensor]) -> None:
        self.vel, self.type, self.channels = vel, type, channels

    def channel(self, name: str) -> Tensor:
        value = self.channels.get(name)
        if value is None:
            raise KeyError(f"a pair term reads the channel {name!r}, which the scene does not have")
        return value


class EdgeLayout:
    """Edges ``row -> col`` (flat particle indices into B * N); the world of each edge on first use."""

    def __init__(self, row: Tensor, col: Tensor, shape: tuple[int, int]) -> None:
        self.row, self.col, self.shape = row, col, shape
        self._world: Tensor | None = None

    @property
    def world(self) -> Tensor:
        if self._world is None:
            self._world = torch.div(self.row, self.shape[1], rounding_mode="floor") if self.shape[0] > 1 \
                else torch.zeros_like(self.row)
        return self._world

    def own(self, values: Tensor) -> Tensor:
        return _flat(values).index_select(0, self.row)

    def other(self, values: Tensor) -> Tensor:
        return _flat(values).index_select(0, self.col)

    def per_world(self, value: Any) -> Any:
        if not isinstance(value, Tensor) or value.numel() == 1:
            return value
        return value.reshape(value.shape[0], -1)[:, :1].index_select(0, self.world)

    def world_index(self) -> Tensor:
        return self.world[:, None]

    def subset(self, keep: Tensor) -> tuple["EdgeLayout", Tensor]:
        picked = keep.reshape(-1).nonzero().squeeze(1)
        return EdgeLayout(self.row.index_select(0, picked), self.col.index_select(0, picked), self.shape), picked


class DenseLayout:
    """Padded lists: ``index [B, N, K]`` flat neighbor indices."""

    def __init__(self, index: Tensor) -> None:
        self.index = index
        self.shape = tuple(index.shape[:2])

    def own(self, values: Tensor) -> Tensor:
        v = values if values.dim() == 3 else values[..., None]
        return v[:, :, None, :]

    def other(self, values: Tensor) -> Tensor:
        b, n, k = self.index.shape
        flat = _flat(values).index_select(0, self.index.reshape(-1))
        return flat.reshape(b, n, k, flat.shape[-1])

    def per_world(self, value: Any) -> Any:
        if not isinstance(value, Tensor) or value.numel() == 1:
            return value
        return value.reshape(value.shape[0], 1, 1, 1)

    def world_index(self) -> Tensor:
        b = self.index.shape[0]
        return torch.arange(b, device=self.index.device).reshape(b, 1, 1, 1)


def _flat(values: Tensor) -> Tensor:
    """``[B, N]`` or ``[B, N, C]`` as ``[B * N, C]`` (scalar channels get C = 1)."""
    b, n = values.shape[:2]
    return values.reshape(b * n, values.shape[2] if values.dim() == 3 else 1)


class TableView:
    """A :class:`Table` bound to a layout: ``view[type_i, type_j]`` is a pair scalar."""

    def __init__(self, table: Table, layout) -> None:
        self.table, self.layout = table, layout

    def __getitem__(self, types: tuple[Tensor, Tensor]) -> Tensor:
        ti, tj = types
        t = self.table.num_types
        index = ti * t + tj
        values = self.table.values
        if self.table.per_world:
            index = index + self.layout.world_index() * (t * t)
        return values.reshape(-1)[index]


class TorchPair:
    """The pairs of one term, as torch tensors (see :mod:`rdpe_torch.pairwise.terms` for the attributes)."""

    def __init__(self, layout, disp: Tensor, dist2: Tensor, radius: Any, inputs: PairInputs) -> None:
        self.layout, self.disp, self.dist2, self.radius, self.inputs = layout, disp, dist2, radius, inputs
        self._cache: dict[str, Tensor] = {}

    def _lazy(self, name: str, make: Callable[[], Tensor]) -> Tensor:
        if name not in self._cache:
            self._cache[name] = make()
        return self._cache[name]

    @property
    def dist(self) -> Tensor:
        return self._lazy("dist", lambda: pair_distance(self.dist2))

    @property
    def unit(self) -> Tensor:
        return self._lazy("unit", lambda: pair_unit(self.disp, self.dist2, self.dist))

    @property
    def vel_i(self) -> Tensor:
        return self._lazy("vel_i", lambda: self.layout.own(self.inputs.vel))

    @property
    def vel_j(self) -> Tensor:
        return self._lazy("vel_j", lambda: self.layout.other(self.inputs.vel))

    @property
    def type_i(self) -> Tensor:
        return self._lazy("type_i", lambda: self.layout.own(_types(self.inputs)))

    @property
    def type_j(self) -> Tensor:
        return self._lazy("type_j", lambda: self.layout.other(_types(self.inputs)))

    def own(self, name: str) -> Tensor:
        return self._lazy("own." + name, lambda: self.layout.own(self.inputs.channel(name)))

    def other(self, name: str) -> Tensor:
        return self._lazy("other." + name, lambda: self.layout.other(self.inputs.channel(name)))


def _types(inputs: PairInputs) -> Tensor:
    if inputs.type is None:
        raise KeyError("a pair term reads particle types, which the scene does not have")
    return inputs.type


def bind(value: Any, layout) -> Any:
    """A term parameter as its pair form: numbers stay, ``[B]`` tensors broadcast per world, tables become views."""
    if isinstance(value, Table):
        return TableView(value, layout)
    return layout.per_world(value)


def pair_radius(term: PairTerm, pair: TorchPair) -> Any:
    if isinstance(term.radius, Table):
        return TableView(term.radius, pair.layout)[pair.type_i, pair.type_j]
    return pair.layout.per_world(term.radius)


# ----------------------------------------------------------------------------- edges
def evaluate_edges(terms: Sequence[BoundTerm], layout: EdgeLayout, disp: Tensor, dist2: Tensor,
                   inputs: PairInputs, list_radius: float = float("inf")) -> dict[tuple, Any]:
    """Every term over the edges (``disp [E, D]`` differentiable, ``dist2 [E, 1]`` the list's own
    squared distances, used for the radius tests so that they match the list exactly). A term
    whose radius is the list's and that filters nothing else takes every edge as it is."""
    out: dict[tuple, Any] = {}
    subsets: dict[tuple, tuple] = {}
    for bound in terms:
        term = bound.term
        key = _subset_key(term)
        if key not in subsets:
            if _takes_every_edge(term, list_radius):
                subsets[key] = (layout, disp, (disp * disp).sum(-1, keepdim=True), dist2)
            else:  # compact by radius and types first, then by ``where`` on the (usually far fewer) pairs left
                sub, sub_disp, sub_dist2 = _compacted(term, layout, disp, dist2, inputs, where=False)
                if term.where is not None:
                    sub, sub_disp, sub_dist2 = _compacted(term, sub, sub_disp, sub_dist2, inputs, where=True)
                subsets[key] = (sub, sub_disp, (sub_disp * sub_disp).sum(-1, keepdim=True), sub_dist2)
        sub, sub_disp, sub_dist2, list_dist2 = subsets[key]
        pair = TorchPair(sub, sub_disp, sub_dist2, None, inputs)
        pair.radius = pair_radius(term, pair)
        params = {k: bind(v, sub) for k, v in term.params.items()}
        value = term_value(term, pair, params)
        if term.reduce == "nearest":
            out[bound.key] = _nearest_edges(sub, list_dist2, value, disp.dtype)
        else:
            out[bound.key] = _sum_edges(sub, value, disp.dtype)
    return out


def _compacted(term: PairTerm, layout: EdgeLayout, disp: Tensor, dist2: Tensor, inputs: PairInputs, where: bool):
    pair = TorchPair(layout, disp, dist2, None, inputs)
    pair.radius = pair_radius(term, pair)
    keep = term_mask(term, pair, {k: bind(v, layout) for k, v in term.params.items()}, dist2, where=where)
    sub, picked = layout.subset(keep)
    return sub, disp.index_select(0, picked), dist2.index_select(0, picked)


def _takes_every_edge(term: PairTerm, list_radius: float) -> bool:
    return (isinstance(term.radius, (int, float)) and term.radius >= list_radius and term.where is None
            and term.own_type is None and term.neighbor_type is None)


def _subset_key(term: PairTerm) -> tuple:
    radius = term.radius
    rkey = id(radius) if isinstance(radius, (Tensor, Table)) else float(radius)
    pkey = tuple(sorted((k, id(v)) for k, v in term.params.items())) if term.where is not None else ()
    return rkey, term.own_type, term.neighbor_type, term.where, pkey


def _sum_edges(layout: EdgeLayout, value: Any, dtype: torch.dtype) -> Tensor:
    b, n = layout.shape
    if not isinstance(value, Tensor):  # a constant per pair: value * count
        count = torch.bincount(layout.row, minlength=b * n).to(dtype)
        return (count * value).reshape(b, n)
    width = value.shape[-1]
    total = value.new_zeros(b * n, width).index_add(0, layout.row, value.expand(layout.row.shape[0], width))
    return total.reshape(b, n, width) if width > 1 else total.reshape(b, n)


def _nearest_edges(layout: EdgeLayout, dist2: Tensor, value: Any, dtype: torch.dtype) -> Nearest:
    """Per particle, the value of its nearest edge (ties: the neighbor of smallest index)."""
    b, n = layout.shape
    row, col = layout.row, layout.col
    d2 = dist2.reshape(-1)
    if not isinstance(value, Tensor):
        value = torch.full((row.shape[0], 1), float(value), dtype=dtype, device=row.device)
    width = value.shape[-1]
    best = torch.full((b * n,), float("inf"), dtype=d2.dtype, device=row.device).scatter_reduce(
        0, row, d2, "amin", include_self=True)
    at_best = d2 == best.index_select(0, row)
    none = b * n
    best_col = torch.full((b * n,), none, dtype=torch.int64, device=row.device).scatter_reduce(
        0, row, torch.where(at_best, col, none), "amin", include_self=True)
    picked_edges = (at_best & (col == best_col.index_select(0, row))).nonzero().squeeze(1)
    found = best_col < none
    picked = value.new_zeros(b * n, width).index_copy(0, row.index_select(0, picked_edges),
                                                      value.index_select(0, picked_edges))
    picked = picked.reshape(b, n, width) if width > 1 else picked.reshape(b, n)
    return Nearest(picked, found.reshape(b, n))


# ----------------------------------------------------------------------------- dense
def evaluate_dense(terms: Sequence[BoundTerm], layout: DenseLayout, valid: Tensor, disp: Tensor, dist2: Tensor,
                   inputs: PairInputs) -> dict[tuple, Any]:
    """Every term over the padded lists (``valid [B, N, K, 1]``, ``disp [B, N, K, D]``, ``dist2 [B, N, K, 1]``)."""
    out: dict[tuple, Any] = {}
    for bound in terms:
        term = bound.term
        raw = TorchPair(layout, disp, dist2, None, inputs)
        radius = raw.radius = pair_radius(term, raw)
        params = {k: bind(v, layout) for k, v in term.params.items()}
        keep = valid & term_mask(term, raw, params)
        # masked-out slots: the geometry of a pair at the radius, so that no function sees d = 0 there
        at_radius = torch.zeros_like(disp)
        at_radius[..., :1] = at_radius[..., :1] + radius
        safe_disp = torch.where(keep, disp, at_radius)
        pair = TorchPair(layout, safe_disp, (safe_disp * safe_disp).sum(-1, keepdim=True), radius, inputs)
        value = term_value(term, pair, params)
        if term.reduce == "nearest":
            out[bound.key] = _nearest_dense(keep, dist2, layout.index, value, disp.dtype)
        else:
            out[bound.key] = _sum_dense(keep, value, disp.dtype)
    return out


def _sum_dense(keep: Tensor, value: Any, dtype: torch.dtype) -> Tensor:
    if not isinstance(value, Tensor):
        return keep.squeeze(-1).sum(2).to(dtype) * value
    total = torch.where(keep, value, 0.0).sum(2)
    return total if total.shape[-1] > 1 else total.squeeze(-1)


def _nearest_dense(keep: Tensor, dist2: Tensor, index: Tensor, value: Any, dtype: torch.dtype) -> Nearest:
    """Per particle, the value of its nearest slot (ties: the neighbor of smallest index)."""
    key = torch.where(keep, dist2, float("inf")).squeeze(-1)
    at_best = keep.squeeze(-1) & (key == key.amin(2, keepdim=True))
    nearest = torch.where(at_best, index, index.numel()).argmin(2, keepdim=True)
    found = keep.squeeze(-1).any(2)
    if not isinstance(value, Tensor):
        value = torch.full_like(dist2, float(value))
    value = value.expand(*keep.shape[:3], value.shape[-1])
    picked = torch.gather(value, 2, nearest[..., None].expand(-1, -1, -1, value.shape[-1])).squeeze(2)
    picked = torch.where(found[..., None], picked, 0.0)
    return Nearest(picked if picked.shape[-1] > 1 else picked.squeeze(-1), found)
