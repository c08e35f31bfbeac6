"""PLY and PCD clouds: round trips, organised PCD, and files Open3D would half-read."""

import numpy as np
import open3d as o3d
import pytest

from manipercept.errors import InputError
from manipercept.io import read_cloud, read_cloud_header, read_organized_pcd, write_cloud
from manipercept.io.inspect import info_lines

RNG = np.random.default_rng(0)
POINTS = RNG.normal(size=(200, 3))
COLORS = RNG.integers(0, 256, (200, 3), dtype=np.uint8)


@pytest.mark.parametrize(("suffix", "atol"), [(".ply", 0.0), (".pcd", 1e-6)])  # PCD stores float32
def test_round_trip(tmp_path, suffix, atol):
    path = tmp_path / f"cloud{suffix}"
    write_cloud(path, POINTS, COLORS)
    points, colors = read_cloud(path)
    np.testing.assert_allclose(points, POINTS, atol=atol, rtol=0)
    np.testing.assert_array_equal(colors, COLORS)
    write_cloud(path, POINTS)  # replaces the file
    assert read_cloud(path)[1] is None
    assert [p.name for p in tmp_path.iterdir()] == [path.name], "temporary file left behind"


def organized_pcd(path, height=3, width=4):
    """An organised XYZRGB PCD as PCL writes it: NaN points kept in place."""
    points = RNG.normal(size=(height, width, 3)).astype(np.float32)
    points[0, 1] = np.nan
    colors = RNG.integers(0, 256, (height, width, 3), dtype=np.uint8)
    rgb = (colors[..., 0].astype(np.uint32) << 16) | (colors[..., 1].astype(np.uint32) << 8) | colors[..., 2]
    lines = [f"{x:.9g} {y:.9g} {z:.9g} {c}" for (x, y, z), c in zip(points.reshape(-1, 3), rgb.reshape(-1))]
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F U\n"
        f"COUNT 1 1 1 1\nWIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {width * height}\nDATA ascii\n"
    )
    path.write_text(header + "\n".join(lines) + "\n")
    return points, colors


def test_organized_pcd_keeps_shape_and_nans(tmp_path):
    path = tmp_path / "organised.pcd"
    points, colors = organized_pcd(path)
    point_map, color_map = read_organized_pcd(path)
    assert point_map.shape == (3, 4, 3) and point_map.dtype == np.float32
    np.testing.assert_array_equal(point_map, points)  # NaN where PCL had no reading
    np.testing.assert_array_equal(color_map, colors)
    assert len(read_cloud(path)[0]) == 11
    assert "organised: 4x3" in info_lines(path)


def test_info_lines_on_a_ply(tmp_path):
    path = tmp_path / "cloud.ply"
    write_cloud(path, POINTS, COLORS)
    lines = info_lines(path)
    assert "kind: point cloud (ply, binary_little_endian)" in lines
    assert "points: 200 (200 finite)" in lines and "colours: yes" in lines


def test_empty_cloud_files(tmp_path):
    (tmp_path / "zero.ply").write_bytes(b"")
    with pytest.raises(InputError, match="not a PLY file"):
        read_cloud(tmp_path / "zero.ply")
    (tmp_path / "none.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    )
    with pytest.raises(InputError, match="holds no points"):
        read_cloud(tmp_path / "none.ply")
    with pytest.raises(ValueError, match="without points"):
        write_cloud(tmp_path / "out.ply", np.zeros((0, 3)))


def test_unparsable_files(tmp_path):
    (tmp_path / "bad.pcd").write_text("hello\nworld\n")
    with pytest.raises(InputError, match="no 'DATA' line"):
        read_cloud(tmp_path / "bad.pcd")
    (tmp_path / "bad2.pcd").write_text(
        "FIELDS x y z\nSIZE 4 4\nTYPE F F F\nWIDTH 2\nHEIGHT 1\nDATA ascii\n1 2 3\n4 5 6\n"
    )
    with pytest.raises(InputError, match="inconsistent"):
        read_cloud(tmp_path / "bad2.pcd")
    (tmp_path / "cloud.xyz").write_text("1 2 3\n")
    with pytest.raises(InputError, match="unsupported point cloud type"):
        read_cloud(tmp_path / "cloud.xyz")


@pytest.mark.parametrize(("suffix", "ascii"), [(".ply", False), (".ply", True), (".pcd", False), (".pcd", True)])
def test_truncated_clouds_are_rejected(tmp_path, suffix, ascii):
    """Open3D itself returns all 200 points (the missing ones garbage) for most of these."""
    path = tmp_path / f"cloud{suffix}"
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(POINTS))
    o3d.io.write_point_cloud(str(path), cloud, write_ascii=ascii)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(InputError, match="truncated"):
        read_cloud(path)


def test_header_without_reading_points(tmp_path):
    path = tmp_path / "cloud.pcd"
    write_cloud(path, POINTS, COLORS)
    header = read_cloud_header(path)
    assert (header.format, header.encoding, header.num_points) == ("pcd", "binary", 200)
    assert header.fields == ("x", "y", "z", "rgb")
