"""TUM RGB-D folders and the stamp association rule."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from manipercept.errors import InputError
from manipercept.io import associate, open_frames, write_color, write_depth
from manipercept.io.inspect import info_lines

RGB_STAMPS = [100.000, 100.033, 100.066, 100.100, 100.300]
# Depth runs 5-12 ms off; nothing is near 100.300, and 100.120 lies between two colour images.
DEPTH_STAMPS = [100.005, 100.040, 100.054, 100.112, 100.120]


def write_tum_folder(root, size=(640, 480)):
    rng = np.random.default_rng(1)
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    depths = {}
    lines_rgb = ["# color images", "# timestamp filename"]
    lines_depth = ["# depth maps", "# timestamp filename"]
    for stamp in RGB_STAMPS:
        write_color(root / "rgb" / f"{stamp:.6f}.png", rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8))
        lines_rgb.append(f"{stamp:.6f} rgb/{stamp:.6f}.png")
    for stamp in DEPTH_STAMPS:
        depths[stamp] = np.full((size[1], size[0]), 1.0 + stamp - 100.0, np.float32)
        write_depth(root / "depth" / f"{stamp:.6f}.png", depths[stamp], depth_scale=5000.0)
        lines_depth.append(f"{stamp:.6f} depth/{stamp:.6f}.png")
    (root / "rgb.txt").write_text("\n".join(lines_rgb) + "\n")
    (root / "depth.txt").write_text("\n".join(lines_depth) + "\n")
    return depths


def tum_reference_associate(first, second, max_difference):
    """TUM's associate.py (offset 0), on plain lists: every close pair, closest first."""
    candidates = sorted(
        (abs(a - b), i, j) for i, a in enumerate(first) for j, b in enumerate(second) if abs(a - b) < max_difference
    )
    used_first, used_second, matches = set(), set(), []
    for _, i, j in candidates:
        if i not in used_first and j not in used_second:
            used_first.add(i)
            used_second.add(j)
            matches.append((i, j))
    return sorted(matches)


def test_association_follows_tum_rule():
    assert associate(RGB_STAMPS, DEPTH_STAMPS) == [(0, 0), (1, 1), (2, 2), (3, 3)]


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(0, 2, allow_nan=False), max_size=25),
    st.lists(st.floats(0, 2, allow_nan=False), max_size=25),
    st.floats(0.001, 0.5),
)
def test_association_equals_reference(first, second, max_difference):
    assert associate(first, second, max_difference) == tum_reference_associate(first, second, max_difference)


def test_tum_folder_pairs_by_nearest_stamp(tmp_path):
    depths = write_tum_folder(tmp_path)
    sequence = open_frames(tmp_path)
    assert sequence.kind == "tum" and len(sequence) == 4
    np.testing.assert_array_equal(sequence.intrinsics.K, [[525, 0, 319.5], [0, 525, 239.5], [0, 0, 1]])
    frames = list(sequence)
    assert [f.stamp for f in frames] == RGB_STAMPS[:4]
    for frame, depth_stamp in zip(frames, DEPTH_STAMPS[:4], strict=True):
        np.testing.assert_allclose(frame.depth, depths[depth_stamp], atol=1 / 5000)


def test_intrinsics_json_overrides_the_default(tmp_path):
    write_tum_folder(tmp_path, size=(64, 48))
    K = [50.0, 0, 0, 0, 51.0, 0, 31.0, 23.0, 1.0]
    (tmp_path / "intrinsics.json").write_text(json.dumps({"width": 64, "height": 48, "intrinsic_matrix": K}))
    sequence = open_frames(tmp_path)
    assert (sequence.intrinsics.fx, sequence.intrinsics.cy, sequence.depth_scale) == (50.0, 23.0, 5000.0)
    assert len(list(sequence)) == 4


def test_default_intrinsics_reject_other_image_sizes(tmp_path):
    write_tum_folder(tmp_path, size=(64, 48))
    with pytest.raises(InputError, match="intrinsics say 640x480"):
        next(iter(open_frames(tmp_path)))


def test_malformed_list_line(tmp_path):
    write_tum_folder(tmp_path, size=(64, 48))
    (tmp_path / "depth.txt").write_text("# comment\nnot-a-stamp depth/x.png\n")
    with pytest.raises(InputError, match="line 2: expected 'timestamp filename'"):
        open_frames(tmp_path)


def test_info_lines_on_tum_folder(tmp_path):
    write_tum_folder(tmp_path)
    lines = info_lines(tmp_path)
    assert "kind: tum" in lines
    assert "frames: 4" in lines
    assert "resolution: 640x480" in lines
    assert "intrinsics: fx=525 fy=525 cx=319.5 cy=239.5" in lines
    assert "depth scale: 5000 units per metre" in lines
    assert "time span: 100.000000 .. 100.100000 s (0.100 s)" in lines
    assert any(line.split() == ["rgb.txt", "colour", "images", "5"] for line in lines)
