"""Real Kinect recording (PCL grabber test sequence): frames agree with PCL's own clouds."""

from pathlib import Path

import numpy as np
import pytest

from manipercept.core import depth_to_point_map
from manipercept.io import open_frames, read_organized_pcd

SEQUENCE = Path(__file__).parents[1] / ".." / "shared" / "realdata" / "pcl_grabber_rgbd_sequence"


@pytest.fixture(scope="module")
def sequence():
    if not SEQUENCE.is_dir():
        pytest.skip(f"real data not found at {SEQUENCE.resolve()}")
    return open_frames(SEQUENCE)


def test_three_kinect_frames_with_xml_intrinsics(sequence):
    assert sequence.kind == "pcl-grabber" and len(sequence) == 3
    intrinsics = sequence.intrinsics
    assert (intrinsics.width, intrinsics.height) == (640, 480)
    assert (intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy) == (525, 525, 320, 240)
    assert sequence.depth_scale == pytest.approx(1000.0)
    stamps = [frame.stamp for frame in sequence]
    assert np.diff(stamps) == pytest.approx([0.254471, 0.263712], abs=1e-6)


def test_back_projected_depth_matches_pcl_clouds(sequence):
    for frame in sequence:
        point_map, colors = read_organized_pcd(SEQUENCE / "pcd" / f"{frame.name}.pcd")
        ours = depth_to_point_map(frame.depth, frame.intrinsics)
        valid = np.isfinite(point_map[..., 2])
        np.testing.assert_array_equal(np.isfinite(ours[..., 2]), valid)  # same valid pixels
        assert valid.sum() > 0.8 * valid.size
        assert np.abs(ours[valid] - point_map[valid]).max() < 1e-5
        np.testing.assert_array_equal(frame.color, colors)
