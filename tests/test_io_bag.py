"""rosbag2 / MCAP: writing, reading RGB-D frames, message decoding and bad bags."""

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from manipercept.core import CameraIntrinsics, RGBDFrame
from manipercept.errors import InputError
from manipercept.io import (
    decode_camera_info,
    decode_color,
    decode_depth,
    decode_point_cloud2,
    open_frames,
    read_point_clouds,
    write_bag,
)
from manipercept.io.bag import CAMERA_INFO_TOPIC, COLOR_TOPIC, DEPTH_TOPIC
from manipercept.io.inspect import info_lines

STORE = get_typestore(Stores.ROS2_HUMBLE)
T = STORE.types
INTRINSICS = CameraIntrinsics(
    np.array([[60.0, 0.0, 30.5], [0.0, 62.0, 22.25], [0.0, 0.0, 1.0]]),
    64,
    48,
    np.array([0.1, -0.05, 0.001, 0.002, 0.0]),
)


def make_frames(count=4):
    rng = np.random.default_rng(0)
    frames = []
    for i in range(count):
        color = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
        depth = rng.uniform(0.3, 3.0, (48, 64)).astype(np.float32)
        depth[0, :4] = 0.0
        frames.append(RGBDFrame(color, depth, INTRINSICS, stamp=1700000000.0 + 0.1 * i, name=f"{i:06d}"))
    return frames


def header(sec=5, nanosec=250):
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id="cam")


@pytest.mark.parametrize(("storage", "name"), [("mcap", "rec"), ("mcap", "rec.mcap"), ("sqlite3", "rec.db3")])
def test_round_trip_16uc1(tmp_path, storage, name):
    frames = make_frames()
    write_bag(tmp_path / name, frames, INTRINSICS, storage=storage)
    assert [p.name for p in tmp_path.iterdir()] == [name], "temporary folder left behind"
    sequence = open_frames(tmp_path / name)
    assert sequence.kind == "rosbag2" and len(sequence) == 4
    np.testing.assert_array_equal(sequence.intrinsics.K, INTRINSICS.K)
    np.testing.assert_array_equal(sequence.intrinsics.distortion, INTRINSICS.distortion)
    for written, read in zip(frames, sequence, strict=True):
        np.testing.assert_array_equal(read.color, written.color)
        assert np.abs(read.depth - written.depth).max() <= 0.0005 + 1e-6
        assert read.stamp == pytest.approx(written.stamp, abs=1e-6)


def test_round_trip_32fc1_is_exact(tmp_path):
    frames = make_frames(2)
    frames[0].depth[1, 1] = np.nan
    write_bag(tmp_path / "rec.mcap", frames, INTRINSICS, depth_encoding="32FC1")
    read = list(open_frames(tmp_path / "rec.mcap"))
    np.testing.assert_array_equal(read[0].depth, frames[0].depth)  # NaN kept in place


def camera_info(intrinsics=INTRINSICS, stamp_header=None):
    return T["sensor_msgs/msg/CameraInfo"](
        header=stamp_header or header(), height=intrinsics.height, width=intrinsics.width, distortion_model="plumb_bob",
        d=intrinsics.distortion.copy(), k=intrinsics.K.ravel(),  # row-major
        r=np.eye(3).ravel(), p=np.zeros(12), binning_x=0, binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )


def write_message(writer, connection, log_time, msg):
    writer.write(connection, round(log_time * 1e9), STORE.serialize_cdr(msg, msg.__msgtype__))


def test_pairs_by_header_stamp_and_yields_in_order(tmp_path):
    """Header stamps 0.1 s apart, depth 8 ms after colour, no depth for frame 2; frame 0's
    colour is recorded last, so frames 1 and 3 complete before frame 0."""
    path = tmp_path / "delayed"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        color = writer.add_connection("/rgb", "sensor_msgs/msg/Image", typestore=STORE)
        depth = writer.add_connection("/depth", "sensor_msgs/msg/Image", typestore=STORE)
        info = writer.add_connection("/camera_info", "sensor_msgs/msg/CameraInfo", typestore=STORE)
        write_message(writer, info, 0.5, camera_info())
        for i, stamp in enumerate([1.0, 1.1, 1.2, 1.3]):
            h = header(*divmod(round(stamp * 1e9), 10**9))
            color_image = image("bgr8", np.full((48, 64, 3), i, np.uint8), stamp_header=h)
            write_message(writer, color, 2.0 if i == 0 else stamp + 0.05, color_image)
            if i != 2:
                h = header(*divmod(round((stamp + 0.008) * 1e9), 10**9))
                depth_image = image("16UC1", np.full((48, 64), 1000 + i, "<u2"), stamp_header=h)
                write_message(writer, depth, stamp + 0.03, depth_image)
    frames = list(open_frames(path))
    assert [f.stamp for f in frames] == pytest.approx([1.0, 1.1, 1.3])
    assert [int(f.color[0, 0, 0]) for f in frames] == [0, 1, 3]
    assert [f.depth[0, 0] for f in frames] == pytest.approx([1.000, 1.001, 1.003])


def test_decode_camera_info():
    K = np.array([[525.0, 0.0, 319.5], [0.0, 520.0, 241.0], [0.0, 0.0, 1.0]])
    msg = camera_info(CameraIntrinsics(K, 640, 480, np.array([0.1, -0.2, 0.001, 0.002, 0.05])))
    assert list(msg.k) == [525, 0, 319.5, 0, 520, 241, 0, 0, 1]  # ROS stores K row-major
    intrinsics = decode_camera_info(msg)
    assert (intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy) == (525.0, 520.0, 319.5, 241.0)
    assert (intrinsics.width, intrinsics.height) == (640, 480)
    np.testing.assert_array_equal(intrinsics.distortion, [0.1, -0.2, 0.001, 0.002, 0.05])
    msg.k[:] = 0
    with pytest.raises(ValueError, match="not calibrated"):
        decode_camera_info(msg)


def image(encoding, pixels, step=None, bigendian=0, stamp_header=None):
    height, width = pixels.shape[:2]
    row = pixels.reshape(height, -1).view(np.uint8)
    step = step or row.shape[1]
    data = np.zeros((height, step), np.uint8)
    data[:, : row.shape[1]] = row
    return T["sensor_msgs/msg/Image"](
        header=stamp_header or header(),
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=bigendian,
        step=step,
        data=data.reshape(-1),
    )


def test_decode_image_encodings_with_row_padding():
    rgb = np.random.default_rng(0).integers(0, 256, (4, 5, 3), dtype=np.uint8)
    np.testing.assert_array_equal(decode_color(image("rgb8", rgb, step=20)), rgb)
    np.testing.assert_array_equal(decode_color(image("bgr8", rgb[..., ::-1].copy())), rgb)
    np.testing.assert_array_equal(decode_color(image("mono8", rgb[..., 0].copy())), np.repeat(rgb[..., :1], 3, axis=2))
    mm = np.array([[0, 1500], [65535, 7]], np.uint16)
    np.testing.assert_allclose(decode_depth(image("16UC1", mm.astype("<u2"), step=6)), mm / 1000.0, rtol=1e-7)
    np.testing.assert_array_equal(
        decode_depth(image("16UC1", mm.astype(">u2"), bigendian=1)), (mm / 1000.0).astype(np.float32)
    )
    metres = np.array([[0.5, np.nan]], np.float32)
    np.testing.assert_array_equal(decode_depth(image("32FC1", metres.astype("<f4"))), metres)
    with pytest.raises(ValueError, match="'yuv422' not supported"):
        decode_color(image("yuv422", rgb[..., :2].copy()))
    short = image("rgb8", rgb)
    short.height = 5
    with pytest.raises(ValueError, match="expected 5 rows"):
        decode_color(short)


def point_cloud(points, point_step=32, rows=1, row_padding=8, bigendian=False):
    """x, y, z float32 at offsets 0, 4, 8 and an intensity float at 16; padded records and rows."""
    width = len(points) // rows
    row_step = width * point_step + row_padding
    data = np.zeros((rows, row_step), np.uint8)
    order = ">" if bigendian else "<"
    for r in range(rows):
        record = np.zeros((width, point_step), np.uint8)
        record[:, 0:12] = points[r * width : (r + 1) * width].astype(order + "f4").view(np.uint8).reshape(width, 12)
        record[:, 16:20] = np.full(width, 7.0, order + "f4").view(np.uint8).reshape(width, 4)
        data[r, : width * point_step] = record.reshape(-1)
    field = T["sensor_msgs/msg/PointField"]
    offsets = (("x", 0), ("y", 4), ("z", 8), ("intensity", 16))
    fields = [field(name=n, offset=o, datatype=7, count=1) for n, o in offsets]
    return T["sensor_msgs/msg/PointCloud2"](
        header=header(), height=rows, width=width, fields=fields, is_bigendian=bigendian,
        point_step=point_step, row_step=row_step, data=data.reshape(-1), is_dense=False,
    )


def test_decode_point_cloud2():
    points = np.array([[1, 2, 3], [np.nan, np.nan, np.nan], [-1.5, 0.25, 4], [0, 0, 9]], np.float64)
    msg = point_cloud(points, rows=2)
    np.testing.assert_array_equal(decode_point_cloud2(msg, remove_nan=False), points)
    np.testing.assert_array_equal(decode_point_cloud2(msg), points[[0, 2, 3]])
    big_endian = point_cloud(points, point_step=20, row_padding=0, bigendian=True)
    np.testing.assert_array_equal(decode_point_cloud2(big_endian), points[[0, 2, 3]])
    msg.fields = msg.fields[:2]
    with pytest.raises(ValueError, match="no z field"):
        decode_point_cloud2(msg)


def test_read_point_clouds_from_a_bag(tmp_path):
    points = np.array([[1, 2, 3], [np.nan, 0, 0]], np.float64)
    with Writer(tmp_path / "scan", version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection("/scan", "sensor_msgs/msg/PointCloud2", typestore=STORE)
        writer.write(connection, 5, STORE.serialize_cdr(point_cloud(points), "sensor_msgs/msg/PointCloud2"))
    ((stamp, cloud),) = list(read_point_clouds(tmp_path / "scan"))
    assert stamp == pytest.approx(5.00000025)
    np.testing.assert_array_equal(cloud, points[:1])
    # A bag without images still shows its topics.
    lines = info_lines(tmp_path / "scan")
    assert any(line.split() == ["/scan", "sensor_msgs/msg/PointCloud2", "1"] for line in lines)
    assert lines[-1].startswith("frames: none (no colour image topic")


def test_empty_bag(tmp_path):
    with Writer(tmp_path / "empty", version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        writer.add_connection("/rgb", "sensor_msgs/msg/Image", typestore=STORE)
    with pytest.raises(InputError, match="bag holds no messages"):
        open_frames(tmp_path / "empty")


def test_unknown_topic_lists_the_available_ones(tmp_path):
    write_bag(tmp_path / "rec.mcap", make_frames(2), INTRINSICS)
    with pytest.raises(InputError, match="no topic '/kinect/rgb'; available: ") as error:
        open_frames(tmp_path / "rec.mcap", color_topic="/kinect/rgb")
    for topic in (COLOR_TOPIC, DEPTH_TOPIC, CAMERA_INFO_TOPIC):
        assert topic in error.value.problem
    with pytest.raises(InputError, match="is not a depth image topic"):
        open_frames(tmp_path / "rec.mcap", depth_topic=COLOR_TOPIC)


def test_truncated_mcap(tmp_path):
    path = tmp_path / "rec.mcap"
    write_bag(path, make_frames(), INTRINSICS)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(InputError, match="cannot read bag") as error:
        open_frames(path)
    assert error.value.source == str(path)
    with pytest.raises(InputError):
        info_lines(path)


def test_info_lines_on_mcap(tmp_path):
    path = tmp_path / "rec.mcap"
    write_bag(path, make_frames(), INTRINSICS)
    lines = info_lines(path, check=True)
    assert lines[0] == "kind: rosbag2 (mcap)"
    expected = [
        "frames: 4",
        "resolution: 64x48",
        "intrinsics: fx=60 fy=62 cx=30.5 cy=22.25",
        "depth encoding: 16UC1",
        f"color topic: {COLOR_TOPIC}",
        f"camera info topic: {CAMERA_INFO_TOPIC}",
    ]
    assert set(expected) <= set(lines)
    assert any(line.split() == [COLOR_TOPIC, "sensor_msgs/msg/Image", "4"] for line in lines)
    assert any(line.startswith("time span: 1700000000.000000 .. 1700000000.300000") for line in lines)
    assert lines[-1] == "check: all 4 frames decode and match the intrinsics"


def test_ambiguous_topics_need_an_argument(tmp_path):
    path = tmp_path / "two_cameras"
    gray = np.full((48, 64), 9, np.uint8)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        topics = ["/left/image_raw", "/right/image_raw", "/left/depth", "/left/camera_info", "/right/camera_info"]
        types = ["sensor_msgs/msg/Image"] * 3 + ["sensor_msgs/msg/CameraInfo"] * 2
        connections = [writer.add_connection(t, m, typestore=STORE) for t, m in zip(topics, types, strict=True)]
        messages = [
            image("rgb8", np.zeros((48, 64, 3), np.uint8)),
            image("mono8", gray),
            image("32FC1", np.ones((48, 64), "<f4")),
            camera_info(),
            camera_info(),
        ]
        for connection, msg in zip(connections, messages, strict=True):
            write_message(writer, connection, 5.0, msg)
    with pytest.raises(InputError, match=r"several colour image topics \(/left/image_raw, /right/image_raw\)"):
        open_frames(path)
    # The camera info beside the chosen image topic is taken.
    sequence = open_frames(path, color_topic="/right/image_raw")
    assert sequence.describe()["camera_info_topic"] == "/right/camera_info"
    (frame,) = list(sequence)
    np.testing.assert_array_equal(frame.color, np.full((48, 64, 3), 9, np.uint8))
    # The CLI chooses the same way; the error names the option.
    from manipercept.cli import main

    with pytest.raises(InputError, match="choose one with --color-topic"):
        open_frames(path)
    assert main(["info", str(path), "--color-topic", "/right/image_raw"]) == 0


def test_topic_options_are_for_bags_only(tmp_path, capsys):
    from manipercept.cli import main

    assert main(["info", "tests/data/example_frames", "--color-topic", "/rgb"]) == 2
    assert capsys.readouterr().err.splitlines() == [
        "manipercept: error: tests/data/example_frames: is not a bag: color_topic only apply to bags"]


def test_bag_metadata_that_is_not_text(tmp_path):
    (tmp_path / "bag").mkdir()
    (tmp_path / "bag" / "metadata.yaml").write_bytes(b"\xe9\x00\xff" * 20)
    with pytest.raises(InputError, match="cannot read bag"):
        open_frames(tmp_path / "bag")
