"""Simulated RGB-D camera: PyBullet TinyRenderer images as OpenCV-convention frames with truth.

The OpenCV camera (x right, y down, z forward, K with any fx, fy, cx, cy) is turned into
PyBullet's OpenGL view and projection matrices here and nowhere else. TinyRenderer samples
column u at NDC x = 2u/W - 1 and row v at NDC y = 1 - 2(v + 1)/H (measured: the rasterizer
samples at integer viewport coordinates and flips rows with H - 1 - y), so the projection
matrix carries cx and cy + 1 rather than the usual pixel-center half offsets; with it a point
projects by ``CameraIntrinsics.project`` to the pixel that renders it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import numpy as np
import pybullet as p

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.config import Range
from manipercept.core.records import RGBDFrame
from manipercept.core.se3 import invert
from manipercept.sim.noise import DepthNoiseConfig, ImageNoiseConfig, apply_depth_noise, apply_image_noise
from manipercept.sim.world import World, pose_to_T

# OpenCV camera axes (x right, y down, z forward) -> OpenGL camera axes (x right, y up, z back).
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])
_RENDERERS = {"tiny": p.ER_TINY_RENDERER}


@dataclass(frozen=True)
class LightingConfig:
    """TinyRenderer lighting of a scene.

    Attributes:
        direction: world-frame direction from the scene towards the light.
        color: light colour, RGB in [0, 1].
        distance: distance of the light from the origin, metres (matters for shadows).
        ambient: ambient coefficient of the material response.
        diffuse: diffuse coefficient.
        specular: specular coefficient.
        shadows: render shadows (about 10-20 % slower).
    """

    direction: tuple[float, float, float] = (0.4, -0.3, 1.0)
    color: Annotated[tuple[float, float, float], Range(0.0, 1.0)] = (1.0, 1.0, 1.0)
    distance: Annotated[float, Range(0.01)] = 4.0
    ambient: Annotated[float, Range(0.0, 1.0)] = 0.6
    diffuse: Annotated[float, Range(0.0, 1.0)] = 0.35
    specular: Annotated[float, Range(0.0, 1.0)] = 0.05
    shadows: bool = False


@dataclass(frozen=True)
class LinkMount:
    """A camera fixed to a link of a body: T_world_camera = T_world_link @ T_link_camera.

    Attributes:
        body_id: PyBullet body the camera rides on.
        link_index: link index, -1 for the base; the link's URDF frame is used.
        T_link_camera: fixed pose of the (OpenCV) camera in the link frame.
    """

    body_id: int
    link_index: int
    T_link_camera: np.ndarray


@dataclass(frozen=True)
class RenderedImages:
    """Noise-free output of one render.

    Attributes:
        color: (H, W, 3) uint8 RGB.
        depth: (H, W) float32 z in metres, 0 where nothing was hit within [near, far].
        instance_mask: (H, W) int32 body id per pixel, -1 for nothing; None without segmentation.
        link_mask: (H, W) int32 link index per pixel (-1 = base link, -2 = nothing); None
            without segmentation.
    """

    color: np.ndarray
    depth: np.ndarray
    instance_mask: np.ndarray | None
    link_mask: np.ndarray | None


@dataclass(frozen=True)
class SimCapture:
    """One simulated RGB-D capture with the ground truth of the moment.

    Attributes:
        frame: what the sensor reports: noisy colour and depth, intrinsics, stamp = world time,
            T_world_camera.
        depth_true: (H, W) float32 noise-free depth in metres, 0 = nothing within range.
        instance_mask: (H, W) int32 PyBullet body id per pixel, -1 for nothing; None when
            captured without segmentation.
        link_mask: (H, W) int32 link index per pixel (-1 = base link, -2 = nothing), or None.
        T_world_object: T_world_body of every labelled object (``world.objects``) at capture.
        color_true: (H, W, 3) uint8 noise-free colour.
    """

    frame: RGBDFrame
    depth_true: np.ndarray
    instance_mask: np.ndarray | None
    link_mask: np.ndarray | None
    T_world_object: dict[int, np.ndarray]
    color_true: np.ndarray


def opengl_projection(intrinsics: CameraIntrinsics, near: float, far: float) -> np.ndarray:
    """4x4 OpenGL projection (row-major) that TinyRenderer maps onto the OpenCV pixel grid of K."""
    if intrinsics.has_distortion:
        raise ValueError("simulated cameras are ideal pinholes: give intrinsics without distortion")
    if not 0 < near < far:
        raise ValueError(f"need 0 < near < far, got near={near}, far={far}")
    W, H = intrinsics.width, intrinsics.height
    fx, fy, cx, cy = intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy
    return np.array([
        [2.0 * fx / W, 0.0, 1.0 - 2.0 * cx / W, 0.0],
        [0.0, 2.0 * fy / H, 2.0 * (cy + 1.0) / H - 1.0, 0.0],
        [0.0, 0.0, -(far + near) / (far - near), -2.0 * far * near / (far - near)],
        [0.0, 0.0, -1.0, 0.0],
    ])


def opengl_view(T_world_camera: np.ndarray) -> np.ndarray:
    """4x4 OpenGL view matrix (world -> OpenGL eye, row-major) of an OpenCV camera pose."""
    return _CV_TO_GL @ invert(np.asarray(T_world_camera, dtype=np.float64))


def linearize_depth(depth_buffer: np.ndarray, near: float, far: float) -> np.ndarray:
    """float32 metres from PyBullet's non-linear depth buffer; 0 where the far plane was hit."""
    d = np.asarray(depth_buffer, dtype=np.float64)
    z = (far * near / (far - (far - near) * d)).astype(np.float32)
    z[d >= 1.0] = 0.0
    return z


def link_frame_pose(world: World, body_id: int, link_index: int) -> np.ndarray:
    """T_world_link of a link's URDF frame (link_index -1 = the base)."""
    if link_index < 0:
        # PyBullet reports the base's inertial frame; undo the base's local inertial offset.
        position, quat = p.getBasePositionAndOrientation(body_id, physicsClientId=world.client)
        local_position, local_quat = p.getDynamicsInfo(body_id, -1, physicsClientId=world.client)[3:5]
        return pose_to_T(position, quat) @ invert(pose_to_T(local_position, local_quat))
    state = p.getLinkState(body_id, link_index, computeForwardKinematics=True, physicsClientId=world.client)
    return pose_to_T(state[4], state[5])


class RGBDCamera:
    """A pinhole RGB-D camera rendered with TinyRenderer.

    Args:
        intrinsics: ideal pinhole (no distortion); any fx, fy, cx, cy.
        T_world_camera: (4, 4) pose of the OpenCV camera frame.
        near: near clipping plane in metres (nothing nearer is seen).
        far: far clipping plane in metres; beyond it depth reads 0.
        noise: depth noise model; None = perfect depth.
        renderer: "tiny" (TinyRenderer, the one that works headless in DIRECT mode).
        image_noise: colour noise model; None = perfect colour.
        lighting: light direction, colour, coefficients and shadows; a scenario may replace
            ``camera.lighting`` at any time.
    """

    def __init__(
        self,
        intrinsics: CameraIntrinsics,
        T_world_camera: np.ndarray,
        near: float = 0.05,
        far: float = 5.0,
        noise: DepthNoiseConfig | None = None,
        renderer: str = "tiny",
        image_noise: ImageNoiseConfig | None = None,
        lighting: LightingConfig = LightingConfig(),
    ) -> None:
        if renderer not in _RENDERERS:
            raise ValueError(f"unknown renderer {renderer!r}; choose one of {', '.join(_RENDERERS)}")
        self.intrinsics = intrinsics
        self.near = float(near)
        self.far = float(far)
        self.noise = noise
        self.image_noise = image_noise
        self.renderer = renderer
        self.lighting = lighting
        self.mount: LinkMount | None = None
        self._projection_gl = opengl_projection(intrinsics, self.near, self.far).T.ravel().tolist()
        self._captures = 0
        self.set_pose(T_world_camera)

    # -- pose ------------------------------------------------------------------------------
    @property
    def T_world_camera(self) -> np.ndarray:
        return self._T_world_camera.copy()

    def set_pose(self, T_world_camera: np.ndarray) -> None:
        """Moves the camera (OpenCV frame) to ``T_world_camera``."""
        T = np.asarray(T_world_camera, dtype=np.float64)
        if T.shape != (4, 4):
            raise ValueError(f"T_world_camera must be 4x4, got {T.shape}")
        self._T_world_camera = T.copy()
        self._view_gl = opengl_view(T).T.ravel().tolist()

    def attach(self, body_id: int, link_index: int, T_link_camera: np.ndarray) -> None:
        """Mounts the camera on a link (a wrist camera): each capture first follows the link."""
        self.mount = LinkMount(int(body_id), int(link_index), np.asarray(T_link_camera, dtype=np.float64).copy())

    def detach(self) -> None:
        """Leaves the camera where it is, no longer following a link."""
        self.mount = None

    def follow_mount(self, world: World) -> None:
        """Sets the pose from the mount's link state (no-op for a fixed camera)."""
        if self.mount is not None:
            self.set_pose(link_frame_pose(world, self.mount.body_id, self.mount.link_index) @ self.mount.T_link_camera)

    # -- images ----------------------------------------------------------------------------
    def render(self, world: World, segmentation: bool = True) -> RenderedImages:
        """Noise-free colour, depth and (optionally) body / link masks at the current pose."""
        W, H = self.intrinsics.width, self.intrinsics.height
        light = self.lighting
        flags = p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX if segmentation else p.ER_NO_SEGMENTATION_MASK
        _, _, rgba, depth_buffer, seg = p.getCameraImage(
            W, H,
            viewMatrix=self._view_gl,
            projectionMatrix=self._projection_gl,
            lightDirection=list(light.direction),
            lightColor=list(light.color),
            lightDistance=light.distance,
            lightAmbientCoeff=light.ambient,
            lightDiffuseCoeff=light.diffuse,
            lightSpecularCoeff=light.specular,
            shadow=int(light.shadows),
            renderer=_RENDERERS[self.renderer],
            flags=flags,
            physicsClientId=world.client,
        )
        color = np.asarray(rgba, dtype=np.uint8).reshape(H, W, 4)[..., :3].copy()
        depth = linearize_depth(np.asarray(depth_buffer, dtype=np.float32).reshape(H, W), self.near, self.far)
        instance_mask = link_mask = None
        if segmentation:
            # Object-and-link encoding: body + ((link + 1) << 24); -1 where nothing was drawn.
            seg = np.asarray(seg, dtype=np.int32).reshape(H, W)
            nothing = seg < 0
            instance_mask = np.where(nothing, np.int32(-1), seg & np.int32((1 << 24) - 1)).astype(np.int32)
            link_mask = np.where(nothing, np.int32(-2), (seg >> 24) - 1).astype(np.int32)
        return RenderedImages(color, depth, instance_mask, link_mask)

    def capture(self, world: World, rng: np.random.Generator, segmentation: bool = True) -> SimCapture:
        """Renders, adds the configured noise, and records the truth of this instant.

        Args:
            world: the scene.
            rng: source of every noise draw.
            segmentation: also return body and link masks (specular dropouts render them
                internally whenever a specular object exists).
        """
        self.follow_mount(world)
        specular_ids = [b for b, obj in world.objects.items() if obj.specular]
        need_specular = (self.noise is not None and self.noise.enabled and self.noise.specular_dropout
                         and bool(specular_ids))
        images = self.render(world, segmentation=segmentation or need_specular)

        depth = images.depth
        if self.noise is not None:
            specular_mask = None
            if need_specular:
                assert images.instance_mask is not None  # rendered with segmentation above
                specular_mask = np.isin(images.instance_mask, specular_ids)
            depth = apply_depth_noise(images.depth, images.color, self.intrinsics.K, rng, self.noise, specular_mask)
        color = images.color
        if self.image_noise is not None:
            color = apply_image_noise(images.color, rng, self.image_noise)

        frame = RGBDFrame(color=color, depth=depth, intrinsics=self.intrinsics, stamp=world.time,
                          name=f"{self._captures:06d}", T_world_camera=self.T_world_camera)
        self._captures += 1
        return SimCapture(
            frame=frame,
            depth_true=images.depth,
            instance_mask=images.instance_mask if segmentation else None,
            link_mask=images.link_mask if segmentation else None,
            T_world_object=object_poses(world),
            color_true=images.color,
        )


def object_poses(world: World) -> dict[int, np.ndarray]:
    """T_world_body of every labelled object of the world, now."""
    return {body_id: world.pose(body_id) for body_id in world.objects}
