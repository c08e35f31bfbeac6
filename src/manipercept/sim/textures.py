"""Generated surface textures for PyBullet bodies, and the textured cube-on-belt scene.

Stereo matching needs texture on the surfaces themselves (the same in both views): a uniform
colour gives a matcher nothing to hold on to. TinyRenderer shows one sixteenth of a loaded
texture on each face of a ``GEOM_BOX`` visual shape (measured: the top face spans u, v in
[0.75, 1]), multiplied by the shape's rgba colour; ``apply_texture`` therefore tiles the image
4 x 4, so that every face shows the whole image once.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import cv2
import numpy as np
import pybullet as p

from manipercept.core.se3 import make_T, rotation_from_axis_angle
from manipercept.sim.world import World

_FACE_TILES = 4  # a box face shows 1/4 of the texture's width and of its height


def texture_image(
    rng: np.random.Generator,
    base_rgb: tuple[float, float, float],
    size: int = 128,
    grain_px: float = 1.5,
    contrast: float = 0.35,
) -> np.ndarray:
    """(size, size, 3) uint8 RGB: ``base_rgb`` (in [0, 1]) modulated by blurred grey noise.

    Args:
        rng: source of the noise.
        base_rgb: mean colour.
        size: side of the square image in texels (what one box face shows).
        grain_px: Gaussian blur of the noise in texels (the grain's size).
        contrast: standard deviation of the brightness factor around 1.
    """
    noise: np.ndarray = rng.standard_normal((size, size)).astype(np.float32)
    if grain_px > 0:
        noise = cv2.GaussianBlur(noise, (0, 0), grain_px)
    noise /= max(float(noise.std()), 1e-6)
    gain = np.clip(1.0 + contrast * noise, 0.0, None)
    rgb = gain[..., None] * (255.0 * np.asarray(base_rgb, dtype=np.float32))
    return np.clip(rgb + 0.5, 0, 255).astype(np.uint8)


def apply_texture(world: World, body_id: int, image: np.ndarray, link_index: int = -1) -> int:
    """Shows the (h, w, 3) uint8 RGB ``image`` whole on every face of the box visual of the
    body's link (-1 = base); returns the texture id. The colour is set to white so the texture
    shows as made."""
    tiled = np.tile(image, (_FACE_TILES, _FACE_TILES, 1))
    with tempfile.TemporaryDirectory() as folder:  # PyBullet reads textures from files only
        path = Path(folder) / "texture.png"
        cv2.imwrite(str(path), cv2.cvtColor(tiled, cv2.COLOR_RGB2BGR))
        texture_id = p.loadTexture(str(path), physicsClientId=world.client)
    p.changeVisualShape(body_id, link_index, textureUniqueId=texture_id, rgbaColor=[1, 1, 1, 1],
                        physicsClientId=world.client)
    return texture_id


def textured_cube_on_belt(
    world: World,
    rng: np.random.Generator,
    edge: float,
    position_xy: tuple[float, float] = (0.0, 0.0),
    yaw: float = 0.0,
    belt_size: float = 0.45,
    belt_texture_px: int = 512,
) -> tuple[int, int]:
    """A textured belt (top face at z = 0) and a textured cube resting on it.

    Args:
        world: the scene to add to.
        rng: draws both textures.
        edge: cube edge in metres.
        position_xy: cube center in world x, y.
        yaw: cube rotation about world z, radians.
        belt_size: side of the square belt surface, metres (0.45 m fills the view of the
            2048 px, f = 2472 px camera from 0.5 m).
        belt_texture_px: belt texture side in texels; the belt spans it. Both textures have a
            grain of about 0.5-1 mm, over a pixel at 1024 x 1024 from 0.5 m (0.4 mm): finer
            grain aliases differently in the two views.

    Returns:
        (belt body id, cube body id); the cube is a labelled object "cube".
    """
    belt = world.add_box([belt_size / 2, belt_size / 2, 0.01], make_T(t=[0, 0, -0.01]), mass=0.0, label="belt")
    world.objects.pop(belt)  # the belt is scenery, not a workpiece
    apply_texture(world, belt, texture_image(rng, (0.35, 0.37, 0.4), size=belt_texture_px, grain_px=1.0))
    T_world_cube = make_T(rotation_from_axis_angle([0, 0, 1], yaw), [*position_xy, edge / 2])
    cube = world.add_box([edge / 2] * 3, T_world_cube, mass=0.0, label="cube")
    apply_texture(world, cube, texture_image(rng, (0.85, 0.6, 0.3), size=128, grain_px=1.5))
    return belt, cube
