"""Background behind a scene, as real frames see past the table: walls and shelves with boxes.

A real table-top frame rarely ends at the table: walls, shelves and what stands on them are
1-3 m from the camera and show inside the boxes of the objects in front (past their
silhouettes, above the table's far edge). Everything here is static scenery: never a labelled
object, so never in a detector's truth.
"""

from __future__ import annotations

import numpy as np

from manipercept.core.se3 import make_T, rotation_from_axis_angle
from manipercept.sim.world import World

WALL_HEIGHT = 2.5
WALL_THICKNESS = 0.05
SHELF_DEPTH = 0.3
_SIDES = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])  # outward normals of the four walls


def add_background(world: World, rng: np.random.Generator, center_xy, clear_half, distance_min: float,
                   distance_max: float, shelves: int) -> list[int]:
    """Four walls around a scene (so every view sees one behind it) and shelves against some.

    Each wall's distance from ``center_xy`` is drawn in [distance_min, distance_max], but never
    nearer than the cleared area plus a shelf's depth. Shelves stand against distinct walls,
    their boards holding boxes of random size and colour.

    Args:
        world: the world to build in; the bodies are static and unlabelled.
        rng: every draw (distances, shelf places and sizes, boxes, colours).
        center_xy: (2,) world x, y the walls surround (the table's center).
        clear_half: (2,) half extents in x, y of the area kept clear (the table).
        distance_min / distance_max: horizontal distance range of the walls, metres.
        shelves: shelves to stand against the walls (0-4).

    Returns:
        The body ids added (walls, shelf boards, boxes).
    """
    center_xy = np.asarray(center_xy, dtype=np.float64)
    clear_half = np.asarray(clear_half, dtype=np.float64)
    distances = rng.uniform(distance_min, distance_max, 4)
    distances = np.maximum(distances, np.abs(_SIDES) @ clear_half + SHELF_DEPTH + 0.05)
    length = 2 * float(distances.max()) + 0.5  # walls overlap at the corners: no gaps to the floor beyond
    bodies = []
    for normal, distance in zip(_SIDES, distances):
        along = np.array([-normal[1], normal[0]])
        half = np.abs(normal) * WALL_THICKNESS / 2 + np.abs(along) * length / 2
        xy = center_xy + (distance + WALL_THICKNESS / 2) * normal
        grey = float(rng.uniform(0.55, 0.9))
        bodies.append(_static_box(world, [*half, WALL_HEIGHT / 2], make_T(None, [*xy, WALL_HEIGHT / 2]),
                                  (grey, grey * 0.97, grey * 0.92, 1.0)))
    for side in rng.permutation(4)[:shelves]:
        bodies += _add_shelf(world, rng, center_xy, _SIDES[side], float(distances[side]))
    return bodies


def _add_shelf(world: World, rng: np.random.Generator, center_xy: np.ndarray, normal: np.ndarray,
               distance: float) -> list[int]:
    """A bookcase with its back against the wall of outward ``normal``, facing the scene."""
    width, height = rng.uniform(0.6, 1.0), rng.uniform(1.2, 1.8)
    boards = int(rng.integers(3, 6))
    along = np.array([-normal[1], normal[0]])
    xy = center_xy + (distance - SHELF_DEPTH / 2) * normal + rng.uniform(-0.5, 0.5) * along
    # Shelf frame: x along the wall, y toward the scene, z up.
    R = rotation_from_axis_angle([0.0, 0.0, 1.0], float(np.arctan2(normal[0], -normal[1])))
    T_world_shelf = make_T(R, [*xy, 0.0])
    wood = (*(np.array([0.55, 0.4, 0.25]) * rng.uniform(0.7, 1.2)).clip(0, 1), 1.0)
    panels = [([0.01, SHELF_DEPTH / 2, height / 2], [side * width / 2, 0.0, height / 2]) for side in (-1, 1)]
    panels.append(([width / 2, 0.005, height / 2], [0.0, -SHELF_DEPTH / 2, height / 2]))
    spacing = height / boards
    panels += [([width / 2, SHELF_DEPTH / 2, 0.01], [0.0, 0.0, k * spacing + 0.01]) for k in range(boards + 1)]
    bodies = [_static_box(world, half, T_world_shelf @ make_T(None, t), wood) for half, t in panels]
    for k in range(boards):
        x = -width / 2 + 0.02
        while True:
            dims = rng.uniform([0.06, 0.08, 0.06], [0.22, SHELF_DEPTH - 0.04, min(0.3, spacing - 0.04)])
            if x + dims[0] > width / 2 - 0.02:
                break
            t = [x + dims[0] / 2, rng.uniform(-0.01, 0.01), k * spacing + 0.02 + dims[2] / 2]
            color = (*rng.uniform(0.1, 0.95, 3), 1.0)
            bodies.append(_static_box(world, dims / 2, T_world_shelf @ make_T(None, t), color))
            x += dims[0] + rng.uniform(0.0, 0.1)
    return bodies


def _static_box(world: World, half_extents, T_world_body: np.ndarray, color) -> int:
    body = world.add_box(half_extents, T_world_body, mass=0.0, color=tuple(color), label="background")
    del world.objects[body]  # scenery, not an object to detect
    return body
