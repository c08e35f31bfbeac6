"""The colour class of an object (seed 003's sorting by colour): mean colour of the eroded mask,
nearest palette class in chromaticity."""

import numpy as np
import pytest

from manipercept.estimate.color import mean_color, nearest_color_class

PALETTE = {"red": (0.80, 0.16, 0.12), "green": (0.16, 0.62, 0.22), "blue": (0.14, 0.30, 0.82)}


def cube_window(inner_rgb, border_rgb, size: int = 40, border: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """A window whose mask covers a square of ``inner_rgb`` and its ``border``-px rim of
    ``border_rgb`` (the pixels that blend with the belt), on a black background."""
    window = np.zeros((size, size, 3), np.uint8)
    mask = np.zeros((size, size), bool)
    mask[8:32, 8:32] = True
    window[mask] = border_rgb
    window[8 + border:32 - border, 8 + border:32 - border] = inner_rgb
    return window, mask


def test_the_masks_rim_does_not_count():
    window, mask = cube_window((200, 40, 30), (255, 255, 255))
    np.testing.assert_array_equal(mean_color(window, mask), [200.0, 40.0, 30.0])
    # Without a mask the background and the rim are averaged in.
    assert mean_color(window)[0] < 100.0


def test_a_mask_that_erodes_to_nothing_and_an_empty_window():
    window = np.full((3, 3, 3), (10, 20, 30), np.uint8)
    np.testing.assert_array_equal(mean_color(window, np.ones((3, 3), bool)), [10.0, 20.0, 30.0])  # all pixels
    np.testing.assert_array_equal(mean_color(np.zeros((0, 4, 3), np.uint8)), np.ones(3))


@pytest.mark.parametrize("name", list(PALETTE))
@pytest.mark.parametrize("brightness", [0.3, 1.0, 3.0])
def test_the_class_does_not_depend_on_brightness(name, brightness):
    color = np.array(PALETTE[name]) * brightness
    assert nearest_color_class(color, PALETTE) == name
    # A cube lit from one side, its colour shifted towards grey by a fifth, keeps its class.
    assert nearest_color_class(0.8 * color + 0.2 * color.mean(), PALETTE) == name


def test_an_empty_palette_is_refused():
    with pytest.raises(ValueError, match="palette"):
        nearest_color_class(np.ones(3), {})
