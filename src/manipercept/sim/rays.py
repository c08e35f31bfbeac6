"""Ray casting on a :class:`~manipercept.sim.world.World`: PyBullet's batch test, and an exact
caster for boxes and cylinders.

PyBullet's ray test on a convex shape stops when GJK comes within 1 mm of it, so on a 6 mm
cylinder its hits lie 0-1 mm off the surface depending on the angle. :class:`ExactRays`
intersects the cylinders analytically (and static axis-aligned boxes and the floor as planes)
for sensors whose noise is far below that. Both casters return :class:`RayHits`, and any
``cast(ray_from, ray_to) -> RayHits`` (:data:`RayCaster`) can drive a simulated sensor.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pybullet as p

from manipercept.sim.world import World

MAX_RAYS_PER_BATCH = 16383  # PyBullet's limit per rayTestBatch call
EXACT_GROUP = 8
"""Collision group bit of the cylinders :class:`ExactRays` intersects itself, so that
PyBullet's part of :meth:`ExactRays.ray_test` can skip them."""


@dataclass(frozen=True)
class RayHits:
    """First hits of a batch of rays.

    Attributes:
        body: (N,) int64 body id hit, -1 for none.
        link: (N,) int64 link index hit (-1 = base).
        fraction: (N,) float64 hit distance over ray length (1 for none).
        point: (N, 3) float64 world hit point (meaningless for none).
        normal: (N, 3) float64 world surface normal at the hit.
    """

    body: np.ndarray
    link: np.ndarray
    fraction: np.ndarray
    point: np.ndarray
    normal: np.ndarray


RayCaster = Callable[[np.ndarray, np.ndarray], RayHits]
"""``cast(ray_from (N, 3), ray_to (N, 3))`` -> the first hit of each straight world ray."""


def cast_rays(world: World, ray_from: np.ndarray, ray_to: np.ndarray) -> RayHits:
    """First hits of straight rays (N, 3) -> (N, 3) on the world's collision shapes, PyBullet's
    ``rayTestBatch`` in batches it accepts."""
    n = len(ray_from)
    body = np.full(n, -1, dtype=np.int64)
    link = np.full(n, -1, dtype=np.int64)
    fraction = np.ones(n)
    point, normal = np.zeros((n, 3)), np.zeros((n, 3))
    for start in range(0, n, MAX_RAYS_PER_BATCH):
        stop = min(start + MAX_RAYS_PER_BATCH, n)
        results = p.rayTestBatch(ray_from[start:stop].tolist(), ray_to[start:stop].tolist(),
                                 physicsClientId=world.client)
        body[start:stop] = [r[0] for r in results]
        link[start:stop] = [r[1] for r in results]
        fraction[start:stop] = [r[2] for r in results]
        point[start:stop] = [r[3] for r in results]
        normal[start:stop] = [r[4] for r in results]
    return RayHits(body=body, link=link, fraction=fraction, point=point, normal=normal)


def cylinder_entry(origins: np.ndarray, directions: np.ndarray, radius: np.ndarray | float,
                   half_height: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where rays enter closed cylinders, each given in its cylinder's frame (axis z, center at 0).

    Args:
        origins: (N, 3) ray origins, outside the cylinders.
        directions: (N, 3) unit directions.
        radius, half_height: (N,) or scalars.

    Returns:
        t (N,) distance along the ray (inf: a miss), normal (N, 3) outward at the entry (in the
        cylinder's frame), on_cap (N,) bool: entered through a flat end.
    """
    o, d = origins, directions
    r = np.broadcast_to(np.asarray(radius, dtype=np.float64), (len(o),))
    h = np.broadcast_to(np.asarray(half_height, dtype=np.float64), (len(o),))
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1]
    c = o[:, 0] ** 2 + o[:, 1] ** 2 - r**2
    disc = b**2 - a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        # The side's nearer root, or the cap facing the origin: z = -sign(d_z) h.
        t_side = (-b - np.sqrt(disc)) / a
        t_cap = (-np.sign(d[:, 2]) * h - o[:, 2]) / d[:, 2]
        xy = o[:, :2] + t_cap[:, None] * d[:, :2]
        side_ok = (disc >= 0) & (a > 1e-12) & (t_side >= 0) & (np.abs(o[:, 2] + t_side * d[:, 2]) <= h)
        cap_ok = np.isfinite(t_cap) & (t_cap >= 0) & (np.einsum("nk,nk->n", xy, xy) <= r**2)
    t_side = np.where(side_ok, t_side, np.inf)
    on_cap = cap_ok & (t_cap < t_side)
    t = np.where(on_cap, t_cap, t_side)
    local = o + np.where(np.isfinite(t), t, 0.0)[:, None] * d
    normal = np.where(on_cap[:, None], np.column_stack([np.zeros((len(t), 2)), -np.sign(d[:, 2])]),
                      np.column_stack([local[:, :2] / r[:, None], np.zeros(len(t))]))
    return t, normal, on_cap


class ExactRays:
    """Exact ray casts on a world's cylinders (analytic), static axis-aligned boxes and the
    floor (planes); PyBullet in :meth:`ray_test` only for the rest (an arm, a tool).

    Args:
        world: the scene; every cylinder's pose and size (``world.objects[id].size``'s
            "radius" and "height", axis along its z) are read from it at each cast.
        cylinder_ids: the cylinders (the list may grow); they carry collision group
            :data:`EXACT_GROUP` so that PyBullet's part of :meth:`ray_test` can drop them.
        floor_id: the ground plane (z = 0).
        boxes: (body id, center (3,), half extents (3,)) of each static, axis-aligned box.
    """

    def __init__(self, world: World, cylinder_ids: list[int], floor_id: int,
                 boxes: list[tuple[int, np.ndarray, np.ndarray]]) -> None:
        self.world = world
        self.cylinder_ids = cylinder_ids
        self.floor_id = floor_id
        self._box_ids = np.array([b for b, _, _ in boxes], dtype=np.int64)
        self._box_low = np.array([c - h for _, c, h in boxes])
        self._box_high = np.array([c + h for _, c, h in boxes])

    def cast(self, ray_from: np.ndarray, ray_to: np.ndarray) -> RayHits:
        """First hits of straight rays (N, 3) -> (N, 3) on the cylinders, boxes and floor
        (nothing else in the world is in the way: a :data:`RayCaster`)."""
        ray_from, ray_to = np.asarray(ray_from, dtype=np.float64), np.asarray(ray_to, dtype=np.float64)
        n = len(ray_from)
        offsets = ray_to - ray_from
        length = np.linalg.norm(offsets, axis=1)
        u = offsets / length[:, None]
        body, t, normal = np.full(n, -1, dtype=np.int64), np.full(n, np.inf), np.zeros((n, 3))
        with np.errstate(divide="ignore", invalid="ignore"):
            t_floor = np.where(u[:, 2] < 0.0, -ray_from[:, 2] / u[:, 2], np.inf)
        floor = (t_floor >= 0.0) & (t_floor <= length)
        body[floor], t[floor], normal[floor] = self.floor_id, t_floor[floor], [0.0, 0.0, 1.0]
        for ray, hit_body, hit_t, hit_normal in (self._boxes(ray_from, u, length),
                                                 self._cylinders(ray_from, u, length)):
            closer = hit_t < t[ray]
            ray = ray[closer]
            body[ray], t[ray], normal[ray] = hit_body[closer], hit_t[closer], hit_normal[closer]
        hit = body >= 0
        return RayHits(body=body, link=np.full(n, -1, dtype=np.int64), fraction=np.where(hit, t / length, 1.0),
                       point=np.where(hit[:, None], ray_from + np.where(hit, t, 0.0)[:, None] * u, 0.0), normal=normal)

    def ray_test(self, starts: np.ndarray, ends: np.ndarray, mask: int) -> list[tuple]:
        """PyBullet's ``rayTestBatch`` with exact cylinder hits: for a few rays that may meet
        anything, an arm included (a :data:`~manipercept.sim.grippers.RayTest`)."""
        starts, ends = np.asarray(starts, dtype=np.float64), np.asarray(ends, dtype=np.float64)
        results = [list(r) for r in p.rayTestBatch(starts.tolist(), ends.tolist(),
                                                   collisionFilterMask=mask & ~EXACT_GROUP,
                                                   physicsClientId=self.world.client)]
        if mask & EXACT_GROUP:
            offsets = ends - starts
            length = np.linalg.norm(offsets, axis=1)
            rays, bodies, ts, normals = self._cylinders(starts, offsets / length[:, None], length)
            for i, body, t, normal in zip(rays, bodies, ts, normals):
                if results[i][0] < 0 or t / length[i] < results[i][2]:
                    point = starts[i] + t * offsets[i] / length[i]
                    results[i] = [int(body), -1, float(t / length[i]), point.tolist(), normal.tolist()]
        return [tuple(r) for r in results]

    def _boxes(self, o: np.ndarray, u: np.ndarray, length: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Nearest box entry of each ray (slab method): (ray index, body, distance, normal), hits only."""
        with np.errstate(divide="ignore", invalid="ignore"):
            inverse = 1.0 / u
            t_low = (self._box_low[None] - o[:, None]) * inverse[:, None]  # (N, boxes, 3)
            t_high = (self._box_high[None] - o[:, None]) * inverse[:, None]
        t_near, t_far = np.minimum(t_low, t_high), np.maximum(t_low, t_high)
        t_enter, t_exit = t_near.max(axis=2), t_far.min(axis=2)
        t = np.where((t_enter <= t_exit) & (t_enter >= 0.0) & (t_enter <= length[:, None]), t_enter, np.inf)
        box = t.argmin(axis=1)
        ray = np.nonzero(np.isfinite(t[np.arange(len(o)), box]))[0]
        box = box[ray]
        face_axis = t_near[ray, box].argmax(axis=1)
        normal = np.zeros((len(ray), 3))
        normal[np.arange(len(ray)), face_axis] = -np.sign(u[ray, face_axis])
        return ray, self._box_ids[box], t[ray, box], normal

    def _cylinders(self, o: np.ndarray, u: np.ndarray, length: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Nearest cylinder entry of each ray: (ray index, body, distance, normal), hits only."""
        world = self.world
        if not self.cylinder_ids:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3))
        poses = np.array([world.pose(b) for b in self.cylinder_ids])
        radius = np.array([world.objects[b].size["radius"] for b in self.cylinder_ids])
        half = np.array([world.objects[b].size["height"] / 2 for b in self.cylinder_ids])
        centers, R = poses[:, :3, 3], poses[:, :3, :3]
        bound = np.hypot(radius, half)
        # Candidate pairs: the cylinder's bounding sphere meets the ray segment. Chunks of
        # neighbouring rays (a sensor's rays come in fans) look only at the cylinders near them.
        rays, cylinders = [], []
        for start in range(0, len(o), 1024):
            chunk = slice(start, start + 1024)
            ends = o[chunk] + u[chunk] * length[chunk, None]
            low, high = np.minimum(o[chunk], ends).min(axis=0), np.maximum(o[chunk], ends).max(axis=0)
            nearby = np.nonzero(np.all((centers > low - bound[:, None]) & (centers < high + bound[:, None]), axis=1))[0]
            w = centers[nearby][None] - o[chunk][:, None]  # (rays, cylinders, 3)
            along = np.einsum("nmk,nk->nm", w, u[chunk])
            reach = bound[nearby]
            near = ((np.einsum("nmk,nmk->nm", w, w) - along**2 < reach**2) & (along > -reach)
                    & (along < length[chunk, None] + reach))
            i, k = np.nonzero(near)
            rays.append(i + start)
            cylinders.append(nearby[k])
        i, j = np.concatenate(rays), np.concatenate(cylinders)
        # Exact entry in each candidate's frame (axis z).
        o_local = np.einsum("nkl,nk->nl", R[j], o[i] - centers[j])
        d = np.einsum("nkl,nk->nl", R[j], u[i])
        t, normal_local, _ = cylinder_entry(o_local, d, radius[j], half[j])
        hit = t <= length[i]
        i, j, t, normal_local = i[hit], j[hit], t[hit], normal_local[hit]
        normal = np.einsum("nkl,nl->nk", R[j], normal_local)
        # Keep each ray's nearest cylinder.
        order = np.lexsort((t, i))
        first = order[np.unique(i[order], return_index=True)[1]]
        return i[first], np.asarray(self.cylinder_ids)[j[first]], t[first], normal[first]
