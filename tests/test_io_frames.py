"""Frame folders (Open3D reconstruction layout) and single image files."""

import cv2
import numpy as np
import pytest

from manipercept.core import CameraIntrinsics, RGBDFrame
from manipercept.errors import InputError
from manipercept.io import open_frames, read_frame_folder, write_frame_folder
from manipercept.io.inspect import info_lines

INTRINSICS = CameraIntrinsics(np.array([[60.0, 0.0, 30.5], [0.0, 62.0, 22.25], [0.0, 0.0, 1.0]]), 64, 48)


def make_frames(count=3, seed=0):
    """Random colour and mm-quantised depth in 0.3-3 m with a block of missing readings."""
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(count):
        color = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
        depth = (rng.integers(300, 3000, (48, 64)) / 1000.0).astype(np.float32)
        depth[:5, :7] = 0.0
        frames.append(RGBDFrame(color, depth, INTRINSICS, name=f"{i:06d}"))
    return frames


@pytest.fixture
def folder(tmp_path):
    write_frame_folder(tmp_path / "frames", make_frames())
    return tmp_path / "frames"


@pytest.mark.parametrize("depth_format", ["png", "npy"])
def test_round_trip(tmp_path, depth_format):
    frames = make_frames()
    write_frame_folder(tmp_path, frames, depth_format=depth_format)
    sequence = open_frames(tmp_path)
    assert sequence.kind == "frame-folder" and len(sequence) == 3
    np.testing.assert_array_equal(sequence.intrinsics.K, INTRINSICS.K)
    for written, read in zip(frames, sequence, strict=True):
        assert read.name == written.name
        np.testing.assert_array_equal(read.color, written.color)
        assert read.depth.dtype == np.float32
        np.testing.assert_allclose(read.depth, written.depth, atol=1e-6)
    assert not list(tmp_path.rglob(".*")), "temporary file left behind"


def test_depth_png_is_16_bit_millimetres(folder):
    raw = cv2.imread(str(folder / "depth" / "000000.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16
    np.testing.assert_array_equal(raw, np.round(make_frames()[0].depth * 1000).astype(np.uint16))


def test_describe_and_info(folder):
    description = open_frames(folder).describe()
    assert description["frames"] == 3 and description["resolution"] == [64, 48]
    assert description["intrinsics"] == {"fx": 60.0, "fy": 62.0, "cx": 30.5, "cy": 22.25}
    lines = info_lines(folder, check=True)
    assert "kind: frame-folder" in lines and "intrinsics: fx=60 fy=62 cx=30.5 cy=22.25" in lines
    assert lines[-1].startswith("check: all 3 frames")


def test_truncated_png_is_rejected_by_name(folder):
    path = folder / "depth" / "000001.png"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    frames = iter(open_frames(folder))
    next(frames)
    with pytest.raises(InputError, match="truncated or corrupt") as error:
        next(frames)
    assert error.value.source == str(path)
    with pytest.raises(InputError, match="000001.png"):
        info_lines(folder, check=True)


def test_truncated_jpeg_is_rejected(folder):
    # OpenCV decodes a truncated JPEG without an error, so the reader must notice.
    path = folder / "color" / "000002.jpg"
    (folder / "color" / "000002.png").unlink()
    cv2.imwrite(str(path), make_frames()[2].color)
    path.write_bytes(path.read_bytes()[:-200])
    with pytest.raises(InputError, match="JPEG is truncated") as error:
        list(open_frames(folder))
    assert error.value.source == str(path)


def test_depth_of_another_size(folder):
    path = folder / "depth" / "000000.png"
    cv2.imwrite(str(path), np.zeros((24, 32), np.uint16))
    with pytest.raises(InputError, match="depth is 32x24, colour is 64x48") as error:
        next(iter(open_frames(folder)))
    assert error.value.source == str(path)


def test_colour_of_another_size_than_the_intrinsics(folder):
    path = folder / "color" / "000000.png"
    cv2.imwrite(str(path), np.zeros((48, 60, 3), np.uint8))
    with pytest.raises(InputError, match="colour is 60x48, intrinsics say 64x48"):
        next(iter(open_frames(folder)))


def test_8_bit_depth_png(folder):
    cv2.imwrite(str(folder / "depth" / "000000.png"), np.ones((48, 64), np.uint8))
    with pytest.raises(InputError, match="depth image must be 16-bit, got uint8"):
        next(iter(open_frames(folder)))


def test_float64_depth_npy(folder):
    (folder / "depth" / "000000.png").unlink()
    np.save(folder / "depth" / "000000.npy", np.ones((48, 64)))
    with pytest.raises(InputError, match="float32 metres, got float64"):
        next(iter(open_frames(folder)))


def test_missing_intrinsics(folder):
    (folder / "intrinsics.json").unlink()
    with pytest.raises(InputError, match="file is missing") as error:
        open_frames(folder)
    assert error.value.source.endswith("intrinsics.json")


def test_colour_without_depth_names_the_stem(folder):
    (folder / "depth" / "000001.png").unlink()
    with pytest.raises(InputError, match="frame '000001' has no depth image"):
        read_frame_folder(folder)


def test_depth_without_colour_names_the_stem(folder):
    (folder / "color" / "000002.png").unlink()
    with pytest.raises(InputError, match="frame '000002' has no color image"):
        read_frame_folder(folder)


def test_unknown_layout_says_what_was_expected(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(InputError, match="unknown layout, expected a TUM RGB-D folder"):
        open_frames(tmp_path)
    with pytest.raises(InputError, match="no such file or folder"):
        open_frames(tmp_path / "absent")


def test_writer_rejects_mixed_intrinsics(tmp_path):
    frames = make_frames(2)
    other = RGBDFrame(frames[1].color, frames[1].depth, CameraIntrinsics(np.eye(3), 64, 48), name="x")
    with pytest.raises(ValueError, match="other intrinsics"):
        write_frame_folder(tmp_path, [frames[0], other])
    assert not (tmp_path / "intrinsics.json").exists()
