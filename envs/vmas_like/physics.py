"""VMAS's 2D rigid-body physics, batched over worlds and vectorized over entities (torch only).

The definitions are VMAS 1.5.2's (``vmas/simulator/core.py``, ``physics.py``), restated here from
their equations (VMAS is GPLv3; nothing is copied): every entity is a sphere, a box or a line with
a position ``[B, E, 2]``, a velocity, a rotation ``[B, E]`` (rad) and an angular velocity. One
environment step of ``dt`` seconds is ``substeps`` sub-steps of ``dt / substeps``; each sub-step:

1. forces: the agents' action forces (``u * u_multiplier``, newtons), gravity ``mass * g`` on
   movable entities, and for every colliding pair a contact force
   ``F = collision_force * n * k * log(1 + exp((d_min - d) / k))`` along the unit vector ``n``
   from the other body's contact point, ``k = contact_margin``, applied while ``1e-6 <= d <= d_min``
   (VMAS's "softmax penetration"), equal and opposite on the two bodies, with the torque
   ``r x F`` about each rotatable body's center;
2. semi-implicit Euler: on the first sub-step only ``v *= 1 - drag`` (and ``w *= 1 - drag``), then
   ``v += F / m * dt_sub``, the speed clamped to ``max_speed``, ``x += v * dt_sub`` clamped to the
   world's half-extents ``x_semidim`` / ``y_semidim`` where set; ``w += tau / I * dt_sub``,
   ``theta += w * dt_sub`` (I: VMAS's moments of inertia, e.g. ``m L^2 / 12`` for a line).

Contact geometry (VMAS's): sphere-sphere ``d_min = r_a + r_b``; sphere-line, ``d`` to the closest
point of the segment, ``d_min = r + LINE_MIN_DIST``; sphere-box, to the closest point of the
box's outline, moved inward for a solid box (``d_min`` grows by that depth); line-box, between the
closest points of the line and the box's four edges, ``d_min = LINE_MIN_DIST`` (+ the depth).

Pair culling: VMAS skips a pair in every world when no world of its batch has the two centers
within the sum of their circumscribed radii. That cull is not neutral: a sphere within
``LINE_MIN_DIST`` of a box's corner or a line's end lies beyond that sum and yet inside the contact
formula's ``d_min``, so VMAS's step of a world depends on the other worlds of its batch. By default
the cull is made per world here, which is VMAS's step with ``num_envs=1`` for every world (a world's
step depends on it alone); ``WorldConfig(batch_cull=True)`` culls across the batch as VMAS does
(bitwise VMAS's step for the same batch). For two spheres the cull changes nothing.

The geometry is in :mod:`.geometry`, the LIDAR in :mod:`.lidar`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

from rdpe_torch.compiled import compiled_once

from .geometry import (
    LINE_MIN_DIST,
    closest_point_on_box,
    closest_point_on_line,
    closest_points_box_box,
    closest_points_box_line,
    contact_force,
    cross,
    inner_point_of_box,
)

SPHERE, BOX, LINE = "sphere", "box", "line"


@dataclass(frozen=True)
class Body:
    """One VMAS entity (an agent or a landmark), its shape and physical constants.

    Attributes:
        name: unique in its world.
        shape: ``"sphere"`` (``radius``), ``"box"`` (``length`` along its rotation's x axis,
            ``width`` across; solid unless ``hollow``) or ``"line"`` (``length``).
        mass: kg. movable, rotatable: integrated in translation / rotation.
        collide: takes part in contacts (and may be hit by rays).
        agent: a VMAS ``Agent`` (VMAS orders its entities landmarks first, then agents).
        scripted: an agent driven by a script (VMAS's ``action_script``), not by the policy;
            the policy agents (``agent and not scripted``) take the actions ``[B, M, 2]``.
        u_multiplier: action scale (VMAS: action in ``[-u_range, u_range]`` times this).
        u_range: the action's bound per component (clamped).
        max_speed: the speed clamp (units/s), None: none. v_range: a clamp of each velocity
            component, after ``max_speed``. f_range: a clamp of each action-force component.
        drag: None: the world's. linear_friction: None: the world's (a force opposing the
            velocity, ``coeff * mass`` per component at most, never reversing it in a sub-step).
    """

    name: str
    shape: Literal["sphere", "box", "line"] = SPHERE
    radius: float = 0.05
    length: float = 0.0
    width: float = 0.0
    hollow: bool = False
    mass: float = 1.0
    movable: bool = False
    rotatable: bool = False
    collide: bool = True
    agent: bool = False
    scripted: bool = False
    u_multiplier: float = 1.0
    u_range: float = 1.0
    max_speed: float | None = None
    v_range: float | None = None
    f_range: float | None = None
    drag: float | None = None
    linear_friction: float | None = None

    @property
    def circumscribed_radius(self) -> float:
        if self.shape == SPHERE:
            return self.radius
        if self.shape == LINE:
            return self.length / 2
        return math.sqrt((self.length / 2) ** 2 + (self.width / 2) ** 2)

    @property
    def moment_of_inertia(self) -> float:
        if self.shape == SPHERE:
            return 0.5 * self.mass * self.radius ** 2
        if self.shape == LINE:
            return self.mass * self.length ** 2 / 12
        return self.mass * (self.length ** 2 + self.width ** 2) / 12


def agent(name: str, radius: float = 0.05, **kw) -> Body:
    """A VMAS ``Agent`` with a sphere shape (movable and rotatable, as VMAS's default)."""
    return Body(name, SPHERE, radius=radius, **{"movable": True, "rotatable": True, "agent": True, **kw})


def landmark(name: str, shape: str = SPHERE, **kw) -> Body:
    """A VMAS ``Landmark`` (immovable, not rotatable and colliding unless told)."""
    return Body(name, shape, **kw)


@dataclass(frozen=True)
class WorldConfig:
    """VMAS ``World`` constants: ``dt`` (s), ``substeps``, ``drag`` (fraction of the velocity
    removed per step), ``collision_force`` (N per unit penetration), ``contact_margin`` (k, scene
    units), ``gravity`` (m/s^2), ``linear_friction`` (N per kg, for bodies without their own),
    ``x_semidim``/``y_semidim`` (half-extents, None: unbounded), ``batch_cull`` (VMAS's batch-wide
    pair cull instead of the per-world one: see the module docstring)."""

    dt: float = 0.1
    substeps: int = 1
    drag: float = 0.25
    collision_force: float = 100.0
    contact_margin: float = 1e-3
    gravity: tuple[float, float] = (0.0, 0.0)
    linear_friction: float = 0.0
    x_semidim: float | None = None
    y_semidim: float | None = None
    batch_cull: bool = False


@dataclass
class BodyState:
    """The dynamic state of every entity: ``pos``/``vel`` ``[B, E, 2]``, ``rot``/``ang_vel`` ``[B, E]``."""

    pos: Tensor
    vel: Tensor
    rot: Tensor
    ang_vel: Tensor


@dataclass
class _Pairs:
    a: Tensor  # [P] entity index (for sphere-line: the line; sphere-box: the box; box-line: the box)
    b: Tensor  # [P] (the sphere or the line)
    reach: Tensor  # [P] the circumscribed radii's sum (the cull)
    both: Tensor  # [2P] a0, b0, a1, b1, ...: VMAS's order of adding the pairs' forces
    slots: Tensor  # [E, K] each entity's positions in ``both``, ascending, padded with 2P (a zero row)

    def add_in_order(self, total: Tensor, contributions: Tensor) -> Tensor:
        """``total`` ``[B, E, ...]`` plus ``contributions`` ``[B, 2P, ...]`` (in ``both``'s order) summed
        per entity. On the CPU by ``index_add``, which adds them one at a time in that order, as VMAS
        does (bitwise). On CUDA, whose ``index_add`` adds in the order its atomics land (a captured
        step and an eager one then differ in the last bits), by :meth:`gathered_sum`: deterministic,
        and equal to the CPU's up to rounding."""
        if not total.is_cuda:
            return total.index_add(1, self.both, contributions)
        return total + self.gathered_sum(contributions)

    def gathered_sum(self, contributions: Tensor) -> Tensor:
        """``[B, E, ...]``: each entity's terms of ``contributions`` gathered through ``slots`` and
        summed by one reduction (no atomics)."""
        pad = contributions.new_zeros((contributions.shape[0], 1, *contributions.shape[2:]))
        return torch.cat([contributions, pad], 1)[:, self.slots].sum(2)


def _slots(both: list[int], num_bodies: int, device: torch.device) -> Tensor:
    """[E, K]: entity e's positions in ``both``, ascending, padded with ``len(both)``."""
    rows = [[j for j, i in enumerate(both) if i == e] for e in range(num_bodies)]
    width = max(len(r) for r in rows)
    return torch.tensor([r + [len(both)] * (width - len(r)) for r in rows], dtype=torch.long, device=device)


_GROUP_ORDER = ((SPHERE, SPHERE), (LINE, SPHERE), (BOX, SPHERE), (BOX, LINE), (BOX, BOX))
"""VMAS's order of the contact kinds in a sub-step (its line-line contacts, not implemented here,
come after line-sphere)."""


class Physics:
    """VMAS's world step for a fixed list of bodies (see the module docstring).

    Args:
        bodies: the entities; their order is the entity axis (agents need not come first).
        config: the world's constants.
        no_contact: name pairs that never collide (VMAS's per-entity collision filters).
        device, dtype: of the constant tensors.
        compile: run :meth:`step` (and the functions given to :meth:`compiled`) through
            ``torch.compile`` (static shapes, compiled on the first call): each sub-step's many small
            operations fused into a few kernels; equal to the eager step up to float32 rounding.
    """

    def __init__(self, bodies: Sequence[Body], config: WorldConfig, no_contact: Sequence[tuple[str, str]] = (),
                 device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32, compile: bool = False) -> None:
        names = [b.name for b in bodies]
        if len(set(names)) != len(names):
            raise ValueError(f"bodies: names must be unique, got {names}")
        if config.substeps < 1:
            raise ValueError(f"config.substeps: expected >= 1, got {config.substeps}")
        self.bodies, self.config = list(bodies), config
        self.device, self.dtype = torch.device(device), dtype
        self.compile = bool(compile)
        self._compiled: dict[str, Callable] = {}
        t = lambda v, d=dtype: torch.tensor(v, dtype=d, device=self.device)  # noqa: E731
        self.mass = t([b.mass for b in bodies])
        self.inertia = t([b.moment_of_inertia for b in bodies])
        self.movable = t([b.movable for b in bodies], torch.bool)
        self.rotatable = t([b.rotatable for b in bodies], torch.bool)
        self.drag = t([config.drag if b.drag is None else b.drag for b in bodies])
        self.radius = t([b.radius for b in bodies])
        self.length = t([b.length for b in bodies])
        self.width = t([b.width for b in bodies])
        self.hollow = t([b.hollow for b in bodies], torch.bool)
        speeds = [b.max_speed for b in bodies]
        self.max_speed = None if all(s is None for s in speeds) else t([math.inf if s is None else s for s in speeds])
        self.agents = [i for i, b in enumerate(bodies) if b.agent and not b.scripted]
        self.agent_index = t(self.agents, torch.long)
        self.u_multiplier = t([bodies[i].u_multiplier for i in self.agents])
        self.u_range = t([bodies[i].u_range for i in self.agents])
        self.gravity = t(list(config.gravity))
        self.has_gravity = any(g != 0 for g in config.gravity)  # known here: no host sync in the step
        self._index_cache: dict[tuple, Tensor | tuple[str, str]] = {}  # see index() and _indices()
        limit = lambda vals: None if all(v is None for v in vals) else t([math.inf if v is None else v for v in vals])  # noqa: E731
        self.v_range = limit([b.v_range for b in bodies])
        self.f_range = limit([b.f_range if b.agent else None for b in bodies])
        friction = [config.linear_friction if b.linear_friction is None else b.linear_friction for b in bodies]
        # VMAS applies the world's friction only where it is > 0; a body's own always
        self.friction = None if all(f == 0 for f in friction) else t(friction)
        banned = {frozenset(p) for p in no_contact}
        # VMAS's entity order (landmarks, then agents) sets the order of the pairs, and so the
        # order in which contact forces are summed: kept, so that the sums round as VMAS's do
        order = [i for i, b in enumerate(bodies) if not b.agent] + [i for i, b in enumerate(bodies) if b.agent]
        groups: dict[tuple[str, str], list[tuple[int, int]]] = {k: [] for k in _GROUP_ORDER}
        rank = {SPHERE: 2, LINE: 1, BOX: 0}  # the pair's first body: box before line before sphere
        for x, i in enumerate(order):
            for j in order[x + 1:]:
                a, b = bodies[i], bodies[j]
                if not (a.collide and b.collide) or frozenset((a.name, b.name)) in banned:
                    continue
                if not (a.movable or a.rotatable or b.movable or b.rotatable):
                    continue
                first, second = (i, j) if rank[a.shape] <= rank[b.shape] else (j, i)
                kinds = (bodies[first].shape, bodies[second].shape)
                if kinds not in groups:
                    raise NotImplementedError(f"bodies: {kinds[0]}-{kinds[1]} contacts are not implemented")
                groups[kinds].append((first, second))
        circ = [b.circumscribed_radius for b in bodies]
        def make_pairs(ps: list[tuple[int, int]]) -> _Pairs:
            both = [i for p in ps for i in p]
            return _Pairs(t([p[0] for p in ps], torch.long), t([p[1] for p in ps], torch.long),
                          t([circ[p[0]] + circ[p[1]] for p in ps]), t(both, torch.long),
                          _slots(both, len(bodies), self.device))

        self.pairs = {kinds: make_pairs(ps) for kinds, ps in groups.items() if ps}

    @property
    def num_bodies(self) -> int:
        return len(self.bodies)

    def action_force(self, action: Tensor) -> Tensor:
        """``[B, M, 2]`` actions (M policy agents, in their order among the bodies) -> ``[B, E, 2]`` forces:
        clamped to ``u_range`` and scaled by ``u_multiplier`` (VMAS's ``_set_action``)."""
        rng = self.u_range[None, :, None]
        u = torch.maximum(torch.minimum(action.to(self.dtype), rng), -rng) * self.u_multiplier[None, :, None]
        force = torch.zeros(action.shape[0], self.num_bodies, 2, dtype=self.dtype, device=self.device)
        return force.index_copy(1, self.agent_index, u)

    def _contacts(self, s: BodyState, force: Tensor) -> tuple[Tensor, Tensor]:
        """``force`` plus the contact forces, and the contact torques (summed in VMAS's order)."""
        cfg = self.config
        torque = torch.zeros_like(s.rot)

        def gather(idx: Tensor):
            return s.pos[:, idx], s.rot[:, idx]

        def add(p: _Pairs, fa: Tensor, fb: Tensor, ta: Tensor | None = None, tb: Tensor | None = None) -> None:
            nonlocal force, torque  # pair by pair, a then b, as VMAS adds them
            near = (s.pos[:, p.a] - s.pos[:, p.b]).norm(dim=-1) <= p.reach  # the cull, [B, P]
            if cfg.batch_cull:
                near = near.any(0, keepdim=True)
            fa, fb = torch.where(near[..., None], fa, 0.0), torch.where(near[..., None], fb, 0.0)
            ta = None if ta is None else torch.where(near, ta, 0.0)
            tb = None if tb is None else torch.where(near, tb, 0.0)
            force = p.add_in_order(force, torch.stack([fa, fb], 2).flatten(1, 2))
            if ta is not None or tb is not None:
                ta = torch.zeros_like(fa[..., 0]) if ta is None else ta
                tb = torch.zeros_like(fb[..., 0]) if tb is None else tb
                torque = p.add_in_order(torque, torch.stack([ta, tb], 2).flatten(1, 2))

        for kinds, p in self.pairs.items():
            pa, ra = gather(p.a)
            pb, rb = gather(p.b)
            if kinds == (SPHERE, SPHERE):
                fa = contact_force(pa, pb, self.radius[p.a] + self.radius[p.b], cfg.collision_force, cfg.contact_margin)
                add(p, fa, -fa)
            elif kinds == (LINE, SPHERE):
                point = closest_point_on_line(pa, ra, self.length[p.a], pb)
                fs = contact_force(pb, point, self.radius[p.b] + LINE_MIN_DIST, cfg.collision_force, cfg.contact_margin)
                add(p, -fs, fs, cross(point - pa, -fs))
            elif kinds == (BOX, SPHERE):
                surface = closest_point_on_box(pa, ra, self.length[p.a], self.width[p.a], pb)
                inner, depth = inner_point_of_box(pb, surface, pa)
                solid = ~self.hollow[p.a]
                inner = torch.where(solid[:, None], inner, surface)
                depth = torch.where(solid, depth, 0.0)
                fs = contact_force(pb, inner, self.radius[p.b] + LINE_MIN_DIST + depth, cfg.collision_force,
                                   cfg.contact_margin)
                add(p, -fs, fs, cross(surface - pa, -fs))
            elif kinds == (BOX, BOX):
                la, wa, lb, wb = self.length[p.a], self.width[p.a], self.length[p.b], self.width[p.b]
                on_a, on_b = closest_points_box_box(pa, ra, la, wa, pb, rb, lb, wb)
                inner_a, depth_a = inner_point_of_box(on_b, on_a, pa)
                inner_b, depth_b = inner_point_of_box(on_a, on_b, pb)
                solid_a, solid_b = ~self.hollow[p.a], ~self.hollow[p.b]
                inner_a = torch.where(solid_a[:, None], inner_a, on_a)
                inner_b = torch.where(solid_b[:, None], inner_b, on_b)
                reach = torch.where(solid_a, depth_a, 0.0) + torch.where(solid_b, depth_b, 0.0) + LINE_MIN_DIST
                fa = contact_force(inner_a, inner_b, reach, cfg.collision_force, cfg.contact_margin)
                add(p, fa, -fa, cross(on_a - pa, fa), cross(on_b - pb, -fa))
            else:  # (BOX, LINE)
                on_box, on_line = closest_points_box_line(pa, ra, self.length[p.a], self.width[p.a], pb, rb,
                                                          self.length[p.b])
                inner, depth = inner_point_of_box(on_line, on_box, pa)
                solid = ~self.hollow[p.a]
                inner = torch.where(solid[:, None], inner, on_box)
                depth = torch.where(solid, depth, 0.0)
                fb = contact_force(inner, on_line, LINE_MIN_DIST + depth, cfg.collision_force, cfg.contact_margin)
                add(p, fb, -fb, cross(on_box - pa, fb), cross(on_line - pb, -fb))
        return force, torque

    def _friction(self, vel: Tensor, dt: float) -> Tensor:
        """VMAS's linear friction force ``[B, E, 2]`` (zero at rest)."""
        speed = vel.norm(dim=-1)
        mass = self.mass[None, :, None]
        most = (self.friction[None, :, None] * mass).expand_as(vel)
        f = -(vel / torch.where(speed == 0, 1e-8, speed)[..., None]) * torch.minimum(most, vel.abs() / dt * mass)
        return torch.where((speed == 0)[..., None], 0.0, f)

    def compiled(self, name: str, method: Callable) -> Callable:
        """``method`` (a bound method), compiled for this physics alone where it was made with
        ``compile=True`` (:func:`rdpe_torch.compiled.compiled_once`, cached under ``name``), else itself;
        itself too while an enclosing function is being compiled (the simulation's compiled step
        program): inlined into that graph, where a nested compiled call would break it."""
        return compiled_once(self._compiled, name, method, self.compile)

    def step(self, s: BodyState, force: Tensor) -> BodyState:
        """One environment step: ``force`` ``[B, E, 2]`` (action forces, zero for non-agents), held
        over the sub-steps. Returns the new state."""
        return self.compiled("step", self._step)(s, force)

    def _step(self, s: BodyState, force: Tensor) -> BodyState:
        cfg = self.config
        dt = cfg.dt / cfg.substeps
        movable, rotatable = self.movable[None, :, None], self.rotatable[None, :]
        mass, inertia = self.mass[None, :, None], self.inertia[None, :]
        gravity = torch.where(movable, mass * self.gravity, 0.0) if self.has_gravity else None
        if self.f_range is not None:
            cap = self.f_range[None, :, None]
            force = torch.maximum(torch.minimum(force, cap), -cap)
        for sub in range(cfg.substeps):
            total = force
            if self.friction is not None:
                total = total + self._friction(s.vel, dt)
            if gravity is not None:
                total = total + gravity
            total, torque = self._contacts(s, total)
            vel, ang = s.vel, s.ang_vel
            if sub == 0:
                vel = vel * (1 - self.drag[None, :, None])
                ang = ang * (1 - self.drag[None, :])
            vel = vel + total / mass * dt
            if self.max_speed is not None:
                speed = vel.norm(dim=-1, keepdim=True)
                cap = self.max_speed[None, :, None]
                over = speed > cap  # the unused branch scales by 1, not by an infinite cap (a NaN gradient)
                vel = torch.where(over, vel / torch.where(over, speed, 1.0) * torch.where(over, cap, 1.0), vel)
            if self.v_range is not None:
                cap = self.v_range[None, :, None]
                vel = torch.maximum(torch.minimum(vel, cap), -cap)
            pos = s.pos + vel * dt
            if cfg.x_semidim is not None or cfg.y_semidim is not None:
                x, y = pos.unbind(-1)
                if cfg.x_semidim is not None:
                    x = x.clamp(-cfg.x_semidim, cfg.x_semidim)
                if cfg.y_semidim is not None:
                    y = y.clamp(-cfg.y_semidim, cfg.y_semidim)
                pos = torch.stack([x, y], -1)
            ang = ang + torque / inertia * dt
            rot = s.rot + ang * dt
            s = BodyState(torch.where(movable, pos, s.pos), torch.where(movable, vel, s.vel),
                          torch.where(rotatable, rot, s.rot), torch.where(rotatable, ang, s.ang_vel))
        return s

    # ------------------------------------------------------------------ queries
    def index(self, bodies: Sequence[int]) -> Tensor:
        """``[K]`` long tensor of body indices on the physics' device, made once per list (a copy to
        the device in every step would also keep the step out of a CUDA graph)."""
        key = ("index", tuple(bodies))
        if key not in self._index_cache:
            self._index_cache[key] = torch.as_tensor(list(bodies), dtype=torch.long, device=self.device)
        return self._index_cache[key]

    def _indices(self, i, j) -> tuple[Tensor, Tensor, str, str, bool]:
        """Index tensors of bodies ``i`` and ``j`` (ints or lists of ints; :meth:`index`), the pairs'
        shapes (checked once per pair of lists), and whether both were ints."""
        one = isinstance(i, int) and isinstance(j, int)
        ii, jj = ([i], [j]) if one else (list(i), list(j))
        key = ("kinds", tuple(ii), tuple(jj))
        if key not in self._index_cache:
            if len(ii) != len(jj):
                raise ValueError(f"j: expected as many bodies as i ({len(ii)}), got {len(jj)}")
            kinds = {(self.bodies[a].shape, self.bodies[b].shape) for a, b in zip(ii, jj)}
            if len(kinds) != 1:
                raise ValueError(f"i, j: expected pairs of one kind of shapes, got {sorted(kinds)}")
            self._index_cache[key] = kinds.pop()
        ka, kb = self._index_cache[key]
        return self.index(ii), self.index(jj), ka, kb, one

    def distance(self, s: BodyState, i, j) -> Tensor:
        """VMAS's ``World.get_distance`` for spheres: center distance minus radii, ``[B]`` for two
        bodies ``i``, ``j``, ``[B, K]`` for two equally long index lists."""
        ii, jj, ka, kb, one = self._indices(i, j)
        if (ka, kb) != (SPHERE, SPHERE):
            raise NotImplementedError("distance: implemented for two spheres")
        d = (s.pos[:, ii] - s.pos[:, jj]).norm(dim=-1) - self.radius[ii] - self.radius[jj]
        return d[:, 0] if one else d

    def overlapping(self, s: BodyState, i, j) -> Tensor:
        """VMAS's ``World.is_overlapping``: ``[B]`` bool for two bodies, ``[B, K]`` for two equally
        long index lists of one kind of pair (sphere-sphere, sphere-line, box-sphere, box-line)."""
        ii, jj, ka, kb, one = self._indices(i, j)
        if {ka, kb} == {SPHERE}:
            out = self.distance(s, [i] if one else i, [j] if one else j) < 0
        elif {ka, kb} == {SPHERE, BOX}:
            box, sph = (ii, jj) if ka == BOX else (jj, ii)
            bp, sp = s.pos[:, box], s.pos[:, sph]
            point = closest_point_on_box(bp, s.rot[:, box], self.length[box], self.width[box], sp)
            to_point, to_center = (sp - point).norm(dim=-1), (sp - bp).norm(dim=-1)
            out = (to_center < (bp - point).norm(dim=-1)) | (to_point < self.radius[sph] + LINE_MIN_DIST)
        elif {ka, kb} == {SPHERE, LINE}:
            line, sph = (ii, jj) if ka == LINE else (jj, ii)
            point = closest_point_on_line(s.pos[:, line], s.rot[:, line], self.length[line], s.pos[:, sph])
            out = (s.pos[:, sph] - point).norm(dim=-1) - LINE_MIN_DIST - self.radius[sph] < 0
        elif {ka, kb} == {BOX, LINE}:
            box, line = (ii, jj) if ka == BOX else (jj, ii)
            pb, pl = closest_points_box_line(s.pos[:, box], s.rot[:, box], self.length[box], self.width[box],
                                             s.pos[:, line], s.rot[:, line], self.length[line].expand(s.rot[:, line].shape))
            out = (pb - pl).norm(dim=-1) - LINE_MIN_DIST < 0
        else:
            raise NotImplementedError(f"overlapping: {ka}-{kb}")
        return out[:, 0] if one else out
