"""Intrinsics files: Open3D JSON (column-major K) and PCL ImageGrabber XML."""

import json
import re

import numpy as np
import open3d as o3d
import pytest

from manipercept.core import CameraIntrinsics
from manipercept.errors import InputError
from manipercept.io import read_intrinsics_json, read_pcl_grabber_xml, write_intrinsics_json

# Non-symmetric on purpose: fx != fy and cx != cy, so a transposed K cannot pass.
K = np.array([[520.0, 0.0, 318.25], [0.0, 515.5, 241.75], [0.0, 0.0, 1.0]])


def test_json_round_trip_keeps_K_and_depth_scale(tmp_path):
    path = tmp_path / "intrinsics.json"
    write_intrinsics_json(path, CameraIntrinsics(K, 640, 480), depth_scale=5000.0)
    intrinsics, depth_scale = read_intrinsics_json(path)
    np.testing.assert_array_equal(intrinsics.K, K)
    assert (intrinsics.width, intrinsics.height, depth_scale) == (640, 480, 5000.0)
    assert not list(tmp_path.glob(".*")), "temporary file left behind"


def test_json_is_column_major_as_open3d_reads_it(tmp_path):
    path = tmp_path / "intrinsics.json"
    write_intrinsics_json(path, CameraIntrinsics(K, 640, 480))
    assert json.loads(path.read_text())["intrinsic_matrix"] == [520.0, 0, 0, 0, 515.5, 0, 318.25, 241.75, 1.0]
    np.testing.assert_array_equal(o3d.io.read_pinhole_camera_intrinsic(str(path)).intrinsic_matrix, K)


def test_json_written_by_open3d_reads_right_with_default_depth_scale(tmp_path):
    path = tmp_path / "o3d.json"
    camera = o3d.camera.PinholeCameraIntrinsic(640, 480, 520.0, 515.5, 318.25, 241.75)
    o3d.io.write_pinhole_camera_intrinsic(str(path), camera)
    intrinsics, depth_scale = read_intrinsics_json(path)
    assert (intrinsics.cx, intrinsics.cy, intrinsics.fx, intrinsics.fy) == (318.25, 241.75, 520.0, 515.5)
    assert depth_scale == 1000.0


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        ({"width": 640, "intrinsic_matrix": K.ravel("F").tolist()}, "missing key(s) height"),
        ({"width": 640, "height": 480, "intrinsic_matrix": ["a"] * 9}, "intrinsic_matrix must be a finite number"),
        ({"width": 640, "height": 480, "intrinsic_matrix": [1.0] * 8}, "list of 9 numbers"),
        ({"width": True, "height": 480, "intrinsic_matrix": K.ravel("F").tolist()}, "width must be a positive integer"),
        ({"width": 640, "height": 480, "intrinsic_matrix": K.ravel("F").tolist(), "depth_scale": "mm"}, "depth_scale"),
    ],
)
def test_json_bad_content_is_an_input_error(tmp_path, content, problem):
    path = tmp_path / "intrinsics.json"
    path.write_text(json.dumps(content))
    with pytest.raises(InputError, match=re.escape(problem)) as error:
        read_intrinsics_json(path)
    assert error.value.source == str(path)


def test_json_missing_or_not_json(tmp_path):
    with pytest.raises(InputError, match="file is missing"):
        read_intrinsics_json(tmp_path / "none.json")
    (tmp_path / "bad.json").write_text("{width: 3")
    with pytest.raises(InputError, match="not valid JSON"):
        read_intrinsics_json(tmp_path / "bad.json")


PCL_XML = """<?xml version="1.0" encoding="utf-8"?>
<rgb>
\t<focal_length_x>500</focal_length_x>
\t<focal_length_y>500</focal_length_y>
\t<principal_point_x>320</principal_point_x>
\t<principal_point_y>240</principal_point_y>
</rgb>
<depth>
\t<focal_length_x>525</focal_length_x>
\t<focal_length_y>526</focal_length_y>
\t<principal_point_x>319.5</principal_point_x>
\t<principal_point_y>239</principal_point_y>
\t<z_multiplication_factor>0.0002</z_multiplication_factor>
</depth>
"""


def test_pcl_xml_uses_the_depth_block(tmp_path):
    path = tmp_path / "frame.xml"
    path.write_text(PCL_XML)
    intrinsics, depth_scale = read_pcl_grabber_xml(path, 640, 480)
    assert (intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy) == (525, 526, 319.5, 239)
    assert depth_scale == pytest.approx(5000.0)


def test_pcl_xml_bad_value(tmp_path):
    path = tmp_path / "frame.xml"
    path.write_text(PCL_XML.replace("<focal_length_y>526", "<focal_length_y>abc"))
    with pytest.raises(InputError, match="focal_length_y> is not a number"):
        read_pcl_grabber_xml(path, 640, 480)
    path.write_text("<depth><focal_length_x>1</focal")
    with pytest.raises(InputError, match="not valid XML"):
        read_pcl_grabber_xml(path, 640, 480)
