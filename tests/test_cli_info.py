"""`manipercept info` end to end: what a recording holds, and the one-line error with exit code 2."""

import numpy as np

from manipercept.cli import main
from manipercept.core import CameraIntrinsics, RGBDFrame
from manipercept.io import write_bag, write_frame_folder

INTRINSICS = CameraIntrinsics(np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]]), 64, 48)


def frames(count=3):
    rng = np.random.default_rng(0)
    return [RGBDFrame(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8),
                      rng.uniform(0.5, 2.0, (48, 64)).astype(np.float32), INTRINSICS, stamp=10.0 + 0.1 * i,
                      name=f"{i:06d}") for i in range(count)]


def test_info_on_an_mcap_file(tmp_path, capsys):
    bag = tmp_path / "take.mcap"
    write_bag(bag, frames(), INTRINSICS)
    assert main(["info", str(bag), "--check"]) == 0
    out = capsys.readouterr().out
    assert "64x48" in out and "frames: 3" in out and "sensor_msgs/msg/Image" in out


def test_info_check_names_the_corrupt_file(tmp_path, capsys):
    folder = tmp_path / "frames"
    write_frame_folder(folder, frames())
    broken = folder / "color" / "000001.png"
    broken.write_bytes(broken.read_bytes()[: broken.stat().st_size // 2])
    assert main(["info", str(folder)]) == 0  # listing reads no pixels
    capsys.readouterr()
    assert main(["info", str(folder), "--check"]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "000001.png" in error


def test_info_on_a_missing_path(tmp_path, capsys):
    assert main(["info", str(tmp_path / "nothing")]) == 2
    assert "nothing" in capsys.readouterr().err
