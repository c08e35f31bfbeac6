"""Disturbance detection after a pick (seed 004, Section IV-C).

After each pick the camera takes an image from the pose of the previous one. Pixels whose
difference exceeds the sensor's noise threshold moved; the scan points that project into
them are deleted (back projection, Section II-B), so the next pick of the same scan does not
aim at a pellet that was pushed. The noise threshold comes from repeated images of an
unchanged scene (the paper's Fig. 9a): a high percentile of the absolute differences of
image pairs, over the whole image or per pixel.

Both images are smoothed (Gaussian, ``blur_sigma_px``) before they are differenced, the
threshold's frames as well: a black pellet that slides over black pellets changes the image by
a few grey levels over hundreds of pixels, below the per-pixel noise but well above the noise
of the smoothed image (sigma 2 px divides white noise by about 7). In the 125-pellet bin,
pellets pushed 2.5 mm were caught 68 % of the time without it.

:class:`DisturbanceMonitor` keeps this state for a cell: the threshold, the last photo and the
pixels disturbed since the last scan.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated

import cv2
import numpy as np

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.config import ConfigRule, Range
from manipercept.core.records import RGBDFrame
from manipercept.core.se3 import apply, invert


@dataclass(frozen=True)
class DisturbanceConfig:
    """Pixel sizes of the disturbance detection, in pixels of the camera that takes the photos.

    The defaults were chosen at 1224 px across (0.29 mm a pixel on the heap); :meth:`scaled`
    carries them to another camera width.

    Attributes:
        blur_sigma_px: Gaussian smoothing before differencing (threshold and mask alike).
        open_px: side of the square opening that removes noise blobs (odd; 0 or 1 = none).
        grow_px: dilation of the disturbed pixels, so a moved pellet's soft rim is covered.
    """

    blur_sigma_px: Annotated[float, Range(0.0, 100.0)] = 2.0
    open_px: Annotated[int, Range(0, 101)] = 5
    grow_px: Annotated[int, Range(0, 200)] = 6

    def __post_init__(self) -> None:
        if self.open_px > 1 and self.open_px % 2 == 0:
            raise ConfigRule(("open_px",), f"open_px must be odd (or 0: no opening), got {self.open_px}")


    def scaled(self, factor: float) -> DisturbanceConfig:
        """The same sizes on the heap for a camera ``factor`` times as many pixels across (the
        opening's half side is scaled and rounded, so its side stays odd)."""
        return DisturbanceConfig(blur_sigma_px=self.blur_sigma_px * factor,
                                 open_px=2 * round(self.open_px / 2 * factor) + 1,
                                 grow_px=round(self.grow_px * factor))


def smoothed_grey(image: np.ndarray, blur_sigma_px: float) -> np.ndarray:
    """(H, W) float32 intensities of an (H, W) grey or (H, W, 3) RGB image, Gaussian-smoothed
    (``blur_sigma_px`` 0: not smoothed)."""
    if image.ndim == 3:
        image = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    grey = image.astype(np.float32)
    return cv2.GaussianBlur(grey, (0, 0), blur_sigma_px) if blur_sigma_px > 0 else grey


def noise_threshold(frames: Sequence[np.ndarray], percentile: float = 99.9, per_pixel: bool = False,
                    blur_sigma_px: float = 2.0) -> np.ndarray:
    """Difference threshold from images of an unchanged scene from one pose.

    Args:
        frames: two or more (H, W) grey or (H, W, 3) RGB images of the same still scene.
        percentile: of |I_k+1 - I_k| over consecutive pairs that counts as noise.
        per_pixel: one threshold per pixel (over the pairs; needs many frames, e.g. where
            sensor noise grows with brightness) instead of one for the image.
        blur_sigma_px: smoothing before differencing; the same as :func:`disturbed_mask`'s.

    Returns:
        A 0-d float32 array, or (H, W) float32 with ``per_pixel``; it broadcasts against images.
    """
    if len(frames) < 2:
        raise ValueError("a noise threshold needs at least two frames")
    grey = [smoothed_grey(frame, blur_sigma_px) for frame in frames]
    differences = np.abs(np.diff(np.stack(grey), axis=0))  # (K - 1, H, W)
    if per_pixel:
        return np.percentile(differences, percentile, axis=0).astype(np.float32)
    return np.asarray(np.percentile(differences, percentile), dtype=np.float32)


def disturbed_mask(before: np.ndarray, after: np.ndarray, threshold: np.ndarray | float,
                   open_px: int = 5, grow_px: int = 6, blur_sigma_px: float = 2.0) -> np.ndarray:
    """Pixels that changed between two images of the scene from one pose.

    Args:
        before: (H, W) grey or (H, W, 3) RGB image taken before the pick.
        after: the same after the pick.
        threshold: from :func:`noise_threshold`, scalar or (H, W).
        open_px: side of the square opening that removes noise (smoothed noise comes in blobs of
            a few pixels; 0 = none).
        grow_px: dilation of what is left, so a moved pellet's soft rim is covered.
        blur_sigma_px: smoothing before differencing; the same as the threshold's.

    Returns:
        (H, W) bool mask of disturbed pixels.
    """
    changed = (np.abs(smoothed_grey(after, blur_sigma_px) - smoothed_grey(before, blur_sigma_px))
               > threshold).astype(np.uint8)
    if open_px > 1:
        changed = cv2.morphologyEx(changed, cv2.MORPH_OPEN, np.ones((open_px, open_px), np.uint8))
    if grow_px > 0:
        changed = cv2.dilate(changed, np.ones((2 * grow_px + 1, 2 * grow_px + 1), np.uint8))
    return changed.astype(bool)


def delete_disturbed_points(points_world: np.ndarray, mask: np.ndarray, intrinsics: CameraIntrinsics,
                            T_world_camera: np.ndarray) -> np.ndarray:
    """Which scan points to keep: those that do not project into a disturbed pixel.

    Every point along a disturbed pixel's ray goes, hidden or not: the camera cannot tell what
    moved behind the surface it sees, and a pellet resting on a moved one may have slid.

    Args:
        points_world: (N, 3) scan points, world frame.
        mask: (H, W) bool disturbed pixels of the camera at ``T_world_camera``.
        intrinsics: that camera's model (size equal to the mask's).
        T_world_camera: (4, 4) camera pose.

    Returns:
        (N,) bool, True = keep. Points behind the camera or outside the image are kept.
    """
    if mask.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(f"mask is {mask.shape[1]}x{mask.shape[0]}, camera {intrinsics.width}x{intrinsics.height}")
    points_camera = apply(invert(T_world_camera), points_world)
    keep = np.ones(len(points_camera), dtype=bool)
    front = np.flatnonzero(points_camera[:, 2] > 0)
    pixels = np.rint(intrinsics.project(points_camera[front])).astype(np.int64)
    inside = ((pixels[:, 0] >= 0) & (pixels[:, 0] < intrinsics.width)
              & (pixels[:, 1] >= 0) & (pixels[:, 1] < intrinsics.height))
    seen = front[inside]
    keep[seen] = ~mask[pixels[inside, 1], pixels[inside, 0]]
    return keep


class DisturbanceMonitor:
    """What the picks since the last scan disturbed, seen in photos from one camera pose.

    The threshold is learned once from photos of the unchanged bin. Each photo after a pick is
    compared with the one before; the disturbed pixels add up until the next scan, which sees
    the bin as it is. The photos' ``depth`` is not used (None for a colour camera).

    Attributes:
        config: the pixel sizes.
        threshold: from :func:`noise_threshold` (0-d float32).
        last_photo: the latest photo (the one the next scan's image refinement uses).
        disturbed: (H, W) bool pixels disturbed since the last scan.
    """

    def __init__(self, still_photos: Sequence[RGBDFrame], config: DisturbanceConfig = DisturbanceConfig()):
        """Args:
        still_photos: two or more photos of the unchanged bin from the photo pose, each with
            its ``intrinsics`` and ``T_world_camera``.
        config: the pixel sizes.
        """
        self.config = config
        self.threshold = noise_threshold([photo.color for photo in still_photos], blur_sigma_px=config.blur_sigma_px)
        self.last_photo = still_photos[-1]
        self._scan_photo = self.last_photo
        self.disturbed = np.zeros(self.last_photo.color.shape[:2], dtype=bool)

    def start_scan(self) -> None:
        """A scan was taken: nothing is disturbed yet, in the camera of the last photo."""
        self._scan_photo = self.last_photo
        self.disturbed = np.zeros(self.last_photo.color.shape[:2], dtype=bool)

    def observe(self, photo: RGBDFrame) -> None:
        """The photo after a pick: the pixels that changed since the last photo are disturbed."""
        config = self.config
        self.disturbed |= disturbed_mask(self.last_photo.color, photo.color, self.threshold, open_px=config.open_px,
                                         grow_px=config.grow_px, blur_sigma_px=config.blur_sigma_px)
        self.last_photo = photo

    def rebase(self, photo: RGBDFrame) -> None:
        """A new reference photo after the bin was changed on purpose (a shake): a scan follows."""
        self.last_photo = photo

    def moved(self, points_world: np.ndarray) -> bool:
        """Whether any of the points lies behind a disturbed pixel (its scan point is deleted).

        Args:
            points_world: (N, 3) points, world frame.
        """
        camera = self._scan_photo
        if camera.T_world_camera is None:
            raise ValueError("disturbance detection needs the photos' camera pose (T_world_camera)")
        return not delete_disturbed_points(points_world, self.disturbed, camera.intrinsics, camera.T_world_camera).all()
