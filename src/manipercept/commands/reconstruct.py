"""``manipercept reconstruct``: seed 001's online modelling on a recorded stereo sequence."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Adds ``reconstruct`` to the CLI's subcommands."""
    parser = commands.add_parser(
        "reconstruct", help="segment, track and model the rigid bodies of a stereo sequence (seed 001) -> DIR",
        description="Seed 001 on a recorded stereo sequence: each frame's keypoints, motion segmentation "
                    "(Algorithm 1), per-body tracking with local bundle adjustment, loop closure after a full "
                    "turn, and the fused model of every body -> DIR/model_<body>.ply (the body's frame: the "
                    "rectified left camera at its first frame, metres), DIR/poses.json (per frame, "
                    "T_camera_object of every body in the rectified left camera, and T_left_rectified to take "
                    "it to the original left camera), DIR/recording.rrd (rerun).",
        epilog="example:\n  manipercept reconstruct --left 'seq/L*.png' --right 'seq/R*.png' "
               "--calib CALIB.json --out models")
    parser.add_argument("--left", required=True, metavar="'L*.png'",
                        help="glob of the left images (quote it); sorted by name, the frame order")
    parser.add_argument("--right", required=True, metavar="'R*.png'",
                        help="glob of the right images, as many as the left ones, the same order")
    parser.add_argument("--calib", required=True, type=Path, metavar="CALIB.json",
                        help="CALIB.json of `manipercept calibrate stereo`")
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="folder to write (made if missing)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a pipeline config field, e.g. --set segmentation.resegment_points=50")
    parser.set_defaults(command=cmd_reconstruct)


def cmd_reconstruct(args: argparse.Namespace) -> int:
    import numpy as np

    from manipercept.calibrate import StereoCalibration
    from manipercept.commands.calibrate import image_pairs
    from manipercept.core.camera import CameraIntrinsics
    from manipercept.core.config import apply_overrides
    from manipercept.core.files import atomic_write_json, check_output_folder
    from manipercept.core.progress import Progress
    from manipercept.core.records import StereoFrame
    from manipercept.core.se3 import apply, make_T
    from manipercept.io.images import read_gray
    from manipercept.pipelines.turntable import TurntableConfig, TurntablePipeline
    from manipercept.reconstruct.model import write_model
    from manipercept.viz.recording import Recorder

    out = check_output_folder(args.out, "--out")
    lefts, rights = image_pairs(args.left, args.right)
    calibration = StereoCalibration.from_json(args.calib)
    pipeline = TurntablePipeline(calibration, apply_overrides(TurntableConfig(), args.set))
    width, height = calibration.image_size
    T_left_right = np.linalg.inv(make_T(calibration.R, calibration.T))
    left_camera = CameraIntrinsics(calibration.K_left, width, height)
    right_camera = CameraIntrinsics(calibration.K_right, width, height)
    # Every image is checked before anything is written (a read costs little beside a frame's work).
    for path in (*lefts, *rights):
        image = read_gray(path)
        pipeline.rectifier.check_size((image.shape[1], image.shape[0]), path)
    out.mkdir(parents=True, exist_ok=True)
    recorder = Recorder(out / "recording.rrd", "manipercept-reconstruct")
    recorder.camera("camera", pipeline.intrinsics, np.eye(4))
    progress = Progress(len(lefts), "reconstruct")
    frames = []
    for index, (left_path, right_path) in enumerate(zip(lefts, rights)):
        left, right = read_gray(left_path), read_gray(right_path)
        frame = StereoFrame(left, right, left_camera, right_camera, T_left_right, float(index), Path(left_path).stem)
        result = pipeline.process(frame)
        frames.append({"name": frame.name, "segmented": result.segmented, "bodies_found": result.bodies_found})
        recorder.set_time(float(index), index)
        recorder.image("camera/image", pipeline.rectifier.rectify(left, right)[0])
        for body_id in np.unique(result.track_labels[result.track_labels >= 0]):
            recorder.points(f"camera/points/body_{body_id}", result.track_points[result.track_labels == body_id])
        progress.step("frames")
    bodies = {}
    for body_id in pipeline.bodies:
        poses = pipeline.poses(body_id)
        model = pipeline.model(body_id)
        write_model(out / f"model_{body_id}.ply", model)
        first = min(poses)
        recorder.points(f"camera/model/body_{body_id}", apply(poses[first], model), radius=0.0005)
        tracker = pipeline.bodies[body_id].tracker
        bodies[str(body_id)] = {"model": f"model_{body_id}.ply", "model_points": len(model),
                                "loops": len(tracker.loops),
                                "T_camera_object": {frames[k]["name"]: T for k, T in poses.items()}}
    recorder.close()
    atomic_write_json(out / "poses.json", {"frames": frames, "bodies": bodies,
                                           "T_left_rectified": pipeline.rectifier.T_left_rectleft})
    print(f"{len(lefts)} frames, {len(bodies)} bodies found -> {out}")
    return 0
