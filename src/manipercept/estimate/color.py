"""An object's class from its colour: seed 003 sorts cubes into bins by colour.

The mean colour of the object's pixels is compared in chromaticity, (r, g, b) / (r + g + b),
with a palette of class colours: brightness varies with the light and the viewing angle, the
hue much less. The mask's border is eroded away first, since pixels there blend with the belt.
"""

from __future__ import annotations

from collections.abc import Mapping

import cv2
import numpy as np

BORDER_ERODE_PX = 5  # side of the square that erodes the mask's border


def mean_color(window_rgb: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """(3,) float64 mean colour of an image window's object pixels.

    Args:
        window_rgb: (h, w, 3) RGB pixels (any numeric dtype; the mean is in its units).
        mask: (h, w) bool object pixels of the window, eroded by ``BORDER_ERODE_PX`` before
            use; all pixels count when it is None or nothing is left after erosion.

    Returns:
        The mean, or (1, 1, 1) (neutral grey, no hue) for an empty window.
    """
    pixels = window_rgb.reshape(-1, 3).astype(np.float64)
    if mask is not None:
        kernel = np.ones((BORDER_ERODE_PX, BORDER_ERODE_PX), np.uint8)
        inner = cv2.erode(mask.astype(np.uint8), kernel).reshape(-1).astype(bool)
        pixels = pixels[inner] if inner.any() else pixels
    return pixels.mean(axis=0) if len(pixels) else np.ones(3)


def nearest_color_class(color: np.ndarray, palette: Mapping[str, tuple[float, float, float]]) -> str:
    """The palette class nearest to ``color`` in chromaticity (Euclidean).

    Args:
        color: (3,) RGB, any scale (only its chromaticity counts).
        palette: class -> RGB of its objects, any scale; at least one class.

    Raises:
        ValueError: the palette is empty.
    """
    if not palette:
        raise ValueError("the palette has no classes")
    names = list(palette)
    colors = np.array([palette[name] for name in names], dtype=np.float64)
    chroma = color / max(color.sum(), 1e-9)
    distances = np.linalg.norm(colors / colors.sum(axis=1, keepdims=True) - chroma, axis=1)
    return names[int(np.argmin(distances))]
