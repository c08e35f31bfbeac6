"""``manipercept bin-scan``: pellet poses and approachability from a laser scan of a bin (seed 004).

Inputs (metres, world frame: z up, the scanner above the bin):

- ``--cloud SCAN.ply|.pcd``: the scan's points in the world frame. The NaN / infinite points
  of an organised cloud (a PCD grid, NaN where the sensor had no reading) are dropped and
  counted; an unorganised cloud with such points is refused. ``--cloud DIR``: every scan in the
  folder (of the same bin, without an image), each to ``--out DIR/SCAN.json``, on ``--jobs``
  processes or a Ray cluster (``--ray``).
- ``--image IMG --camera CAM.json --calib CALIB.json`` (optional, all three): the camera
  image for Algorithm 2. CAM.json is Open3D's ``PinholeCameraIntrinsic`` JSON (``width``,
  ``height``, ``intrinsic_matrix`` column-major, optional ``distortion``; see
  ``io/intrinsics.py``). CALIB.json holds the camera's pose in the scan's world frame,
  OpenCV camera axes (x right, y down, z forward)::

      {"T_world_camera": [[r00, r01, r02, tx], [r10, r11, r12, ty], [r20, r21, r22, tz], [0, 0, 0, 1]]}

- ``--radius R`` and ``--height MIN:MAX``: the pellets (default 0.006 and 0.014:0.017).
- ``--bin BIN.json``: ``{"inner_min": [x, y], "inner_max": [x, y], "floor_z": z,
  "wall_top_z": z}``, the bin's inner rectangle, floor and wall top. Without it the bin is
  the cloud's xy bounding box with its floor at the lowest point and no walls.

Output ``--out POSES.json``, pellets in the pipeline's order::

    {"pellets": [{"position": [x, y, z], "axis": [...], "approach_normal": [...],
                  "pick_point": [...], "surface": "flat" | "cylindrical",
                  "status": "qualified" | "occluded" | "merged", "confidence": c,
                  "graspable": bool, "approachable": bool, "adjusted_normal": [...],
                  "reason": "free" | "re-routed by X deg" | "skipped: ...",
                  "skip": null | "collision avoided" | "not graspable" | "low confidence"
                          | "merged" | "too steep"}],
     "pick_order": [i, ...],
     "patches": n, "points_used": n, "dropped_non_finite": n, "warnings": ["...", ...],
     "timings_ms": {stage: ms}, "config": {...}, "policy": {...}}

``position`` is the pellet's center, ``pick_point`` where the suction cup lands, and
``adjusted_normal`` the approach direction to use (re-routed away from a wall if needed).
``skip`` is why the pick policy (``manipulation/pick_policy.py``, its default thresholds in
``policy``) would not pick the pellet from this scan, null if it would; ``pick_order`` lists
the indices into ``pellets`` it would pick, in order. One scan has no picks yet, so the
policy's "disturbed" and "failed there" never show here.

Warnings (one line each on stderr, and in ``warnings``; the scan still runs) say that the
cloud does not look like a bin of these pellets (``segment.cloud_conditioning.scene_warnings``,
``pipelines.pellet_bin.pellet_warnings``):
few points inside the bin, a dominant plane that is not horizontal (a camera-frame scene,
not a z-up world frame), or few patches that fit the pellet's size.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

from manipercept.commands.worker_options import add_worker_options, workers_of


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Adds ``bin-scan`` to the CLI's subcommands."""
    scan = commands.add_parser(
        "bin-scan", help="pellet poses + approachability from a bin scan -> POSES.json",
        description="Pellet poses, approach directions and a pick order from a laser scan of a bin (seed 004), "
                    "refined with a camera image when one is given -> POSES.json, world frame, metres "
                    "(docs/inputs.md).",
        epilog="examples:\n  manipercept bin-scan --cloud scan.ply --bin bin.json --out POSES.json\n"
               "  manipercept bin-scan --cloud scan.pcd --image cam.png --camera cam.json --calib calib.json \\\n"
               "      --radius 0.006 --height 0.014:0.017 --out POSES.json\n"
               "  manipercept bin-scan --cloud scans/ --bin bin.json --out poses/ --ray")
    scan.add_argument("--cloud", required=True, type=Path, metavar="SCAN.ply|SCAN.pcd|DIR",
                      help="SCAN.ply or SCAN.pcd: the scan's points in the world frame (z up), metres; or a "
                           "folder of such scans (one bin), each to --out DIR/SCAN.json")
    scan.add_argument("--image", type=Path, metavar="IMAGE",
                      help="camera image for the image refinement (needs --camera, --calib)")
    scan.add_argument("--camera", type=Path, metavar="CAM.json",
                      help="CAM.json: Open3D intrinsics of the image's camera, pixels")
    scan.add_argument("--calib", type=Path, metavar="CALIB.json",
                      help='CALIB.json: {"T_world_camera": 4x4}, the camera pose in the world frame, metres')
    scan.add_argument("--radius", type=float, default=0.006, metavar="R", help="pellet radius, metres")
    scan.add_argument("--height", default="0.014:0.017", metavar="MIN:MAX", help="pellet height range, metres")
    scan.add_argument("--bin", type=Path, metavar="BIN.json",
                      help="BIN.json: inner_min, inner_max [x, y], floor_z, wall_top_z, metres (default: the "
                           "cloud's xy bounds, floor at its lowest point, no walls)")
    scan.add_argument("--out", required=True, type=Path, metavar="POSES.json|DIR",
                      help="POSES.json to write; with a folder of scans, the folder for their SCAN.json files")
    add_worker_options(scan, "scans")
    scan.set_defaults(command=cmd_bin_scan)


def cmd_bin_scan(args: argparse.Namespace) -> int:
    from manipercept.core.files import atomic_write_json, check_output_file, check_output_folder
    from manipercept.core.parallel import Pool, open_pool, ordered
    from manipercept.core.progress import Progress
    from manipercept.errors import InputError
    from manipercept.io.clouds import CLOUD_SUFFIXES

    if not 0 < args.radius <= MAX_PELLET_M:  # NaN fails too
        raise InputError("--radius", f"must be a positive number of metres up to {MAX_PELLET_M:g}, got {args.radius}")
    height = _height_range(args.height)
    batch = args.cloud.is_dir()
    if batch:
        check_output_folder(args.out, "--out")
        clouds = sorted(path for path in args.cloud.iterdir() if path.suffix.lower() in CLOUD_SUFFIXES)
        if not clouds:
            raise InputError(args.cloud, "holds no .ply or .pcd scan")
        twice = next((stem for stem, count in Counter(path.stem for path in clouds).items() if count > 1), None)
        if twice is not None:
            raise InputError(args.cloud, f"holds two scans named {twice!r} (their POSES would share {twice}.json)")
        if args.image is not None:
            raise InputError("--image", "refines one scan; it is not taken with a folder of scans")
    else:
        check_output_file(args.out, "--out")
        clouds = [args.cloud]
    bin_geometry = _read_bin(args.bin) if args.bin is not None else None
    image = _read_camera(args)
    workers = workers_of(args)
    outputs = [args.out / f"{path.stem}.json" if batch else args.out for path in clouds]
    calls = [(cloud, bin_geometry, args.bin, args.radius, height, image) for cloud in clouds]
    progress = Progress(len(calls), "bin-scan")

    def written(pool: Pool) -> Iterator[tuple[int, str]]:
        """Each scan's POSES.json written as it finishes: a bad scan later ends the command
        (exit 2, naming it) with the finished ones kept."""
        for index, (poses, line) in pool.imap_unordered(scan_bin, calls):
            atomic_write_json(outputs[index], poses)
            if batch:
                progress.step("scans")
            yield index, f"{line} -> {outputs[index]}"

    with open_pool(workers) as pool:
        for line in ordered(written(pool)):  # said in input order
            print(line)
    return 0


def scan_bin(cloud: Path, bin_geometry, bin_path: Path | None, radius: float, height: tuple[float, float],
             image) -> tuple[dict, str]:
    """One scan's POSES.json content and its summary line (a task of ``bin-scan``'s pool);
    its warnings go to stderr as they are found.

    Args:
        bin_geometry: the bin (``BIN.json``), or None: the cloud's bounds.
        image: the camera image for Algorithm 2 (``_read_camera``), or None.

    Raises:
        InputError: the cloud is unreadable, has non-finite points where it may not, or no
            points in the bin.
    """
    import numpy as np

    from manipercept.core.config import to_dict
    from manipercept.core.records import RangeScan
    from manipercept.errors import InputError
    from manipercept.estimate.pellets import PelletGeometry
    from manipercept.io.clouds import read_cloud, read_cloud_header
    from manipercept.manipulation.pick_policy import PickPolicy
    from manipercept.pipelines.pellet_bin import PelletBinPipeline, PelletBinPipelineConfig, pellet_warnings
    from manipercept.segment.cloud_conditioning import crop_to_bin, scene_warnings

    points, _ = read_cloud(cloud)
    header = read_cloud_header(cloud)
    dropped = header.num_points - len(points)
    if dropped and header.height == 1:
        raise InputError(cloud, f"{dropped} points have NaN or infinite coordinates (in an unorganised cloud, "
                                "where no grid needs them as place holders)")
    if dropped:
        print(f"{cloud.name}: dropped {dropped} non-finite points of the organised cloud "
              f"({header.width}x{header.height})", flush=True)
    if not len(points):
        raise InputError(cloud, "no finite points")
    if bin_geometry is None:
        bin_geometry = _bin_of_cloud(points)
    config = PelletBinPipelineConfig(bin_geometry=bin_geometry,
                                     pellet=PelletGeometry(radius=radius, height_min=height[0], height_max=height[1]))
    inside = crop_to_bin(points, bin_geometry, config.wall_margin, config.floor_margin)
    if not inside.any():
        raise InputError(cloud, f"no points inside the bin ({bin_path or 'the cloud bounds'})")
    warnings = scene_warnings(points, inside)
    _warn(cloud, warnings)  # before the run: on a scene that is no bin it can take a minute
    result = PelletBinPipeline(config).process(RangeScan(points, np.eye(4)), image)  # the cloud is in the world frame
    late_warnings = pellet_warnings(result, config.pellet.radius)
    _warn(cloud, late_warnings)
    warnings += late_warnings
    policy = PickPolicy(pellet_radius=radius)
    candidates = list(policy.candidates(result))
    pellets = [{"position": p.center, "axis": p.axis, "approach_normal": p.approach_normal,
                "pick_point": p.surface_point, "surface": p.surface, "status": p.status,
                "confidence": round(p.confidence, 4), "graspable": graspable, "approachable": a.approachable,
                "adjusted_normal": a.adjusted_normal, "reason": a.reason, "skip": candidate.skip}
               for p, a, graspable, candidate in zip(result.pellets, result.approach, result.graspable, candidates)]
    pick_order = [candidate.index for candidate in candidates if candidate.skip is None]
    poses = {"pellets": pellets, "pick_order": pick_order, "patches": result.patch_count,
             "points_used": result.points_used, "dropped_non_finite": dropped, "warnings": warnings,
             "timings_ms": result.timings_ms, "config": to_dict(config), "policy": to_dict(policy.config)}
    qualified = sum(p["status"] == "qualified" for p in pellets)
    reachable = sum(bool(p["approachable"] and p["graspable"]) for p in pellets)
    return poses, (f"{len(pellets)} pellets ({qualified} qualified, {reachable} pickable) from "
                   f"{result.patch_count} patches in {sum(result.timings_ms.values()):.0f} ms")


# No pellet is a metre long: a larger --radius or --height is millimetres given as metres.
MAX_PELLET_M = 1.0


def _warn(source: Path, warnings: list[str]) -> None:
    for warning in warnings:
        print(f"manipercept: warning: {source}: {warning}", file=sys.stderr, flush=True)


def _height_range(text: str) -> tuple[float, float]:
    from manipercept.errors import InputError

    parts = text.split(":")
    try:
        low, high = (float(part) for part in parts) if len(parts) == 2 else (math.nan, math.nan)
    except ValueError:
        low = high = math.nan
    if not 0 < low <= high <= MAX_PELLET_M:  # NaN fails too
        raise InputError("--height", f"expected MIN:MAX metres with 0 < MIN <= MAX <= {MAX_PELLET_M:g}, got {text!r}")
    return low, high


def _numbers(value: object, count: int) -> list[float] | None:
    """``value`` as ``count`` finite floats, or None."""
    if not isinstance(value, list) or len(value) != count:
        return None
    from manipercept.core.files import is_finite_number

    if not all(map(is_finite_number, value)):
        return None
    return [float(v) for v in value]


def _read_bin(path: Path):
    from manipercept.core.files import read_json_object
    from manipercept.errors import InputError
    from manipercept.manipulation.approachability import BinGeometry

    data = read_json_object(path, "a JSON object with inner_min, inner_max, floor_z and wall_top_z")
    missing = [key for key in ("inner_min", "inner_max", "floor_z", "wall_top_z") if key not in data]
    if missing:
        raise InputError(path, f"missing key(s) {', '.join(missing)}")
    low, high = _numbers(data["inner_min"], 2), _numbers(data["inner_max"], 2)
    floor, top = _numbers([data["floor_z"]], 1), _numbers([data["wall_top_z"]], 1)
    if low is None or high is None or floor is None or top is None:
        raise InputError(path, "inner_min and inner_max must be [x, y], floor_z and wall_top_z numbers (metres)")
    if not (low[0] < high[0] and low[1] < high[1]):
        raise InputError(path, f"inner_min {low} must be below inner_max {high} in x and y")
    if not floor[0] < top[0]:
        raise InputError(path, f"wall_top_z {top[0]} must be above floor_z {floor[0]}")
    return BinGeometry((low[0], low[1]), (high[0], high[1]), floor[0], top[0])


def _bin_of_cloud(points):
    """The cloud's xy bounding box, floor at its lowest point, walls of no height."""
    from manipercept.manipulation.approachability import BinGeometry

    low, high = points.min(axis=0), points.max(axis=0)
    return BinGeometry((float(low[0]), float(low[1])), (float(high[0]), float(high[1])), float(low[2]), float(low[2]))


def _read_camera(args: argparse.Namespace):
    """The image as an RGBDFrame without depth (a colour camera), None without --image."""
    import numpy as np

    from manipercept.core.files import read_json_object
    from manipercept.core.records import RGBDFrame
    from manipercept.errors import InputError
    from manipercept.io.images import read_color
    from manipercept.io.intrinsics import read_intrinsics_json

    if args.image is None:
        if args.camera is not None or args.calib is not None:
            raise InputError("--camera" if args.camera is not None else "--calib", "is used only with --image")
        return None
    if args.camera is None or args.calib is None:
        raise InputError("--image", "needs --camera CAM.json and --calib CALIB.json")
    image = read_color(args.image)
    intrinsics, _ = read_intrinsics_json(args.camera)
    if image.shape[:2] != (intrinsics.height, intrinsics.width):
        raise InputError(args.image, f"image is {image.shape[1]}x{image.shape[0]}, {args.camera.name} says "
                                     f"{intrinsics.width}x{intrinsics.height}")
    data = read_json_object(args.calib, 'a JSON object {"T_world_camera": 4x4}')
    rows = data.get("T_world_camera")
    matrix = [_numbers(row, 4) for row in rows] if isinstance(rows, list) and len(rows) == 4 else None
    if matrix is None or any(row is None for row in matrix):
        raise InputError(args.calib, "T_world_camera must be a 4x4 list of finite numbers")
    T_world_camera = np.array(matrix)
    R = T_world_camera[:3, :3]
    if not (np.allclose(T_world_camera[3], [0, 0, 0, 1]) and np.allclose(R.T @ R, np.eye(3), atol=1e-6)
            and np.linalg.det(R) > 0):
        raise InputError(args.calib, "T_world_camera is not a rigid transform (rotation, translation, "
                                     "last row 0 0 0 1)")
    return RGBDFrame(image, None, intrinsics, T_world_camera=T_world_camera)
