"""Simulated stereo pair, optionally with an active random-dot projector.

By default the two cameras share intrinsics and orientation and the right camera sits at
+baseline along the left camera's x axis (T_left_right = translation (baseline, 0, 0)), so the
pair is rectified by construction and a point at depth Z has disparity
u_left - u_right = fx * baseline / Z. A real rig is never that exact: give the right camera its
own intrinsics and a small rotation, and the pair has to be calibrated and rectified first.

The projector emulates an IR dot projector (RealSense-style): a seeded dot image fixed in the
projector's frame, midway between the cameras, lights the scene. Each camera's true depth gives
a 3-D point per pixel, which is projected into the projector image to look up the dot there; the
texture therefore sits on the surfaces and is the same in both views, as stereo matching needs.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Annotated

import cv2
import numpy as np

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.config import SEED, Range
from manipercept.core.records import StereoFrame
from manipercept.core.se3 import invert, make_T
from manipercept.sim.camera import (
    LightingConfig,
    LinkMount,
    RenderedImages,
    RGBDCamera,
    link_frame_pose,
    object_poses,
)
from manipercept.sim.noise import ImageNoiseConfig, apply_image_noise
from manipercept.sim.world import World


@dataclass(frozen=True)
class ProjectorConfig:
    """Random-dot projector of an active stereo rig.

    Attributes:
        position: where the projector sits on the baseline, as a fraction (0 = left camera,
            1 = right camera).
        fov_margin: the projector's field of view over the cameras' (linear factor), so the
            dots cover both views.
        pattern_scale: projector pixels per camera pixel at the same viewing angle; dots are
            about ``dot_sigma_px / pattern_scale`` camera pixels wide at any depth.
        dot_density: fraction of projector pixels that carry a dot.
        dot_sigma_px: Gaussian blur of the dots, projector pixels.
        strength: fraction of the light on the scene that comes from the projector; colour is
            scaled by (1 - strength + strength * pattern), pattern in [0, 1].
        seed: the dot pattern's seed (fixed hardware: the same pattern every frame).
        shadows: leave surfaces the projector cannot see unlit (one extra depth render from
            the projector at its resolution, at ``shadow_scale`` of it).
        shadow_scale: resolution of the projector depth render relative to the pattern.
        shadow_tolerance_m: depth tolerance of that visibility test, metres.
    """

    position: Annotated[float, Range(0.0, 1.0)] = 0.5
    fov_margin: Annotated[float, Range(1.0, 10.0)] = 1.2
    pattern_scale: Annotated[float, Range(0.01, 100.0)] = 1.0
    dot_density: Annotated[float, Range(0.0, 1.0)] = 0.1
    dot_sigma_px: Annotated[float, Range(0.0, 100.0)] = 0.8
    strength: Annotated[float, Range(0.0, 1.0)] = 0.6
    seed: Annotated[int, SEED] = 7
    shadows: bool = False
    shadow_scale: Annotated[float, Range(0.01, 10.0)] = 0.5
    shadow_tolerance_m: Annotated[float, Range(0.0, 1.0)] = 0.01


@dataclass(frozen=True)
class SimStereoCapture:
    """One simulated stereo capture with the ground truth of the moment.

    Attributes:
        frame: the rectified pair as the sensor reports it (noisy colour), with intrinsics,
            T_left_right and stamp = world time.
        depth_true_left, depth_true_right: (H, W) float32 noise-free depth, 0 = nothing.
        instance_mask_left, instance_mask_right: (H, W) int32 body ids, -1 = nothing; None
            without segmentation.
        T_world_left: pose of the left camera (OpenCV frame).
        T_world_object: T_world_body of every labelled object at capture.
    """

    frame: StereoFrame
    depth_true_left: np.ndarray
    depth_true_right: np.ndarray
    instance_mask_left: np.ndarray | None
    instance_mask_right: np.ndarray | None
    T_world_left: np.ndarray
    T_world_object: dict[int, np.ndarray]

    def disparity_true(self) -> np.ndarray:
        """(H, W) float32 true left-image disparity fx * baseline / Z, 0 where no depth
        (for a rig rectified by construction: no ``intrinsics_right`` or ``R_left_right``)."""
        fb = np.float32(self.frame.intrinsics_left.fx * self.frame.baseline)
        z = self.depth_true_left
        return np.where(z > 0, fb / np.where(z > 0, z, np.float32(1.0)), np.float32(0.0)).astype(np.float32)


class StereoRig:
    """Two pinhole cameras rendered with TinyRenderer.

    Args:
        intrinsics: the left camera's (ideal pinhole), and the right one's unless given.
        T_world_left: pose of the left camera (OpenCV frame).
        baseline: distance to the right camera along the left camera's x axis, metres.
        near, far: clipping planes in metres.
        image_noise: colour noise of both imagers; None = perfect images.
        projector: light the scene with a random-dot pattern.
        projector_config: the pattern and its strength.
        lighting: scene lighting of both renders.
        intrinsics_right: the right camera's own model (a real pair's lenses differ).
        R_left_right: the right camera's rotation in the left camera's frame (a real pair is
            mounted a fraction of a degree off parallel); identity when None.
    """

    def __init__(
        self,
        intrinsics: CameraIntrinsics,
        T_world_left: np.ndarray,
        baseline: float,
        near: float = 0.05,
        far: float = 5.0,
        image_noise: ImageNoiseConfig | None = None,
        projector: bool = False,
        projector_config: ProjectorConfig = ProjectorConfig(),
        lighting: LightingConfig = LightingConfig(),
        intrinsics_right: CameraIntrinsics | None = None,
        R_left_right: np.ndarray | None = None,
    ) -> None:
        if baseline <= 0:
            raise ValueError(f"baseline must be positive, got {baseline}")
        self.intrinsics = intrinsics
        self.intrinsics_right = intrinsics if intrinsics_right is None else intrinsics_right
        self.baseline = float(baseline)
        self.T_left_right = make_T(R_left_right, [self.baseline, 0.0, 0.0])
        self.image_noise = image_noise
        self.projector = projector
        self.projector_config = projector_config
        self.left = RGBDCamera(intrinsics, T_world_left, near, far, lighting=lighting)
        self.right = RGBDCamera(self.intrinsics_right, T_world_left @ self.T_left_right, near, far, lighting=lighting)
        self.mount: LinkMount | None = None
        self._captures = 0

    @property
    def T_world_left(self) -> np.ndarray:
        return self.left.T_world_camera

    @property
    def lighting(self) -> LightingConfig:
        return self.left.lighting

    @lighting.setter
    def lighting(self, lighting: LightingConfig) -> None:
        self.left.lighting = self.right.lighting = lighting

    def set_pose(self, T_world_left: np.ndarray) -> None:
        """Moves the rig; the right camera follows at T_left_right."""
        T_world_left = np.asarray(T_world_left, dtype=np.float64)
        self.left.set_pose(T_world_left)
        self.right.set_pose(T_world_left @ self.T_left_right)

    def attach(self, body_id: int, link_index: int, T_link_left: np.ndarray) -> None:
        """Mounts the rig on a link (T_world_left = T_world_link @ T_link_left); captures follow it."""
        self.mount = LinkMount(int(body_id), int(link_index), np.asarray(T_link_left, dtype=np.float64).copy())

    def detach(self) -> None:
        self.mount = None

    @property
    def T_left_projector(self) -> np.ndarray:
        return make_T(t=[self.projector_config.position * self.baseline, 0.0, 0.0])

    def capture(self, world: World, rng: np.random.Generator, segmentation: bool = True) -> SimStereoCapture:
        """Renders both views (with the dot pattern if enabled), adds image noise, records truth."""
        if self.mount is not None:
            mount = self.mount
            self.set_pose(link_frame_pose(world, mount.body_id, mount.link_index) @ mount.T_link_camera)
        left = self.left.render(world, segmentation)
        right = self.right.render(world, segmentation)
        colors = [left.color, right.color]
        if self.projector:
            colors = self._project_dots(world, [(left, self.left), (right, self.right)])
        if self.image_noise is not None:
            colors = [apply_image_noise(c, rng, self.image_noise) for c in colors]
        frame = StereoFrame(left=colors[0], right=colors[1], intrinsics_left=self.intrinsics,
                            intrinsics_right=self.intrinsics_right, T_left_right=self.T_left_right.copy(),
                            stamp=world.time, name=f"{self._captures:06d}")
        self._captures += 1
        return SimStereoCapture(
            frame=frame,
            depth_true_left=left.depth,
            depth_true_right=right.depth,
            instance_mask_left=left.instance_mask,
            instance_mask_right=right.instance_mask,
            T_world_left=self.T_world_left,
            T_world_object=object_poses(world),
        )

    # -- projector -------------------------------------------------------------------------
    def projector_intrinsics(self) -> CameraIntrinsics:
        """Pinhole model of the projector (principal point at its image center)."""
        cfg = self.projector_config
        scale = cfg.pattern_scale
        width = int(np.ceil(self.intrinsics.width * cfg.fov_margin * scale))
        height = int(np.ceil(self.intrinsics.height * cfg.fov_margin * scale))
        K = np.array([[self.intrinsics.fx * scale, 0.0, (width - 1) / 2.0],
                      [0.0, self.intrinsics.fy * scale, (height - 1) / 2.0],
                      [0.0, 0.0, 1.0]])
        return CameraIntrinsics(K, width, height)

    def _project_dots(self, world: World, views: list[tuple[RenderedImages, RGBDCamera]]) -> list[np.ndarray]:
        cfg = self.projector_config
        intrinsics_p = self.projector_intrinsics()
        pattern = dot_pattern(intrinsics_p.width, intrinsics_p.height, cfg.dot_density, cfg.dot_sigma_px, cfg.seed)
        T_world_projector = self.T_world_left @ self.T_left_projector
        visible_depth = None
        if cfg.shadows:
            shadow_intrinsics = intrinsics_p.scaled(cfg.shadow_scale)
            projector_view = RGBDCamera(shadow_intrinsics, T_world_projector, self.left.near, self.left.far,
                                        lighting=self.lighting)
            visible_depth = (shadow_intrinsics, projector_view.render(world, segmentation=False).depth)
        colors = []
        for images, camera in views:
            T_projector_camera = invert(T_world_projector) @ camera.T_world_camera
            light = projector_light(images.depth, camera.intrinsics, T_projector_camera, intrinsics_p, pattern,
                                    visible_depth, cfg.shadow_tolerance_m)
            gain = np.float32(1.0 - cfg.strength) + np.float32(cfg.strength) * light
            colors.append(np.clip(images.color * gain[..., None] + 0.5, 0, 255).astype(np.uint8))
        return colors


def projector_light(
    depth: np.ndarray,
    intrinsics: CameraIntrinsics,
    T_projector_camera: np.ndarray,
    intrinsics_projector: CameraIntrinsics,
    pattern: np.ndarray,
    visible_depth: tuple[CameraIntrinsics, np.ndarray] | None = None,
    tolerance_m: float = 0.01,
) -> np.ndarray:
    """(H, W) float32 projector pattern value on the surface seen by each camera pixel.

    Args:
        depth: (H, W) camera depth in metres, 0 = nothing (gets no light).
        intrinsics: the camera's model.
        T_projector_camera: camera pose in the projector frame (both OpenCV axes).
        intrinsics_projector: the projector's pinhole model (size of ``pattern``).
        pattern: (h, w) float32 dot image in [0, 1].
        visible_depth: optional (intrinsics, depth) rendered from the projector; points farther
            than that depth by more than ``tolerance_m`` are in the projector's shadow.
    """
    H, W = depth.shape
    x = ((np.arange(W, dtype=np.float32) - np.float32(intrinsics.cx)) / np.float32(intrinsics.fx))[None, :]
    y = ((np.arange(H, dtype=np.float32) - np.float32(intrinsics.cy)) / np.float32(intrinsics.fy))[:, None]
    R = T_projector_camera[:3, :3].astype(np.float32)
    t = T_projector_camera[:3, 3].astype(np.float32)
    # Points in the projector frame, P = R (z x, z y, z) + t, one coordinate at a time.
    p = [depth * (R[i, 0] * x + R[i, 1] * y + R[i, 2]) + t[i] for i in range(3)]
    in_front = (depth > 0) & (p[2] > 1e-6)
    z_p = np.where(in_front, p[2], np.float32(1.0))
    map_x = (np.float32(intrinsics_projector.fx) * p[0] / z_p + np.float32(intrinsics_projector.cx)).astype(np.float32)
    map_y = (np.float32(intrinsics_projector.fy) * p[1] / z_p + np.float32(intrinsics_projector.cy)).astype(np.float32)
    light = cv2.remap(pattern, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    if visible_depth is not None:
        shadow_intrinsics, projector_depth = visible_depth
        scale_x = shadow_intrinsics.fx / intrinsics_projector.fx
        scale_y = shadow_intrinsics.fy / intrinsics_projector.fy
        sx = (map_x - np.float32(intrinsics_projector.cx)) * np.float32(scale_x) + np.float32(shadow_intrinsics.cx)
        sy = (map_y - np.float32(intrinsics_projector.cy)) * np.float32(scale_y) + np.float32(shadow_intrinsics.cy)
        first_surface = cv2.remap(projector_depth, sx, sy, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                                  borderValue=0.0)
        lit = (first_surface > 0) & (p[2] <= first_surface + np.float32(tolerance_m))
        light = np.where(lit, light, np.float32(0.0))
    return np.where(in_front, light, np.float32(0.0)).astype(np.float32)


@functools.lru_cache(maxsize=4)
def dot_pattern(width: int, height: int, density: float, sigma_px: float, seed: int) -> np.ndarray:
    """(height, width) float32 random-dot image in [0, 1], the same for the same arguments."""
    rng = np.random.default_rng(seed)
    dots: np.ndarray = (rng.random((height, width)) < density).astype(np.float32)
    if sigma_px > 0:
        dots = cv2.GaussianBlur(dots, (0, 0), sigma_px)
        dots = dots / max(float(dots.max()), 1e-6)
    dots.flags.writeable = False
    return dots
