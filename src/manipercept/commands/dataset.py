"""``manipercept dataset export``: training data for a detector of one's own, made by the simulator."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from manipercept.commands.run import seed

EXAMPLE = "example:\n  manipercept dataset export tabletop --images 500 --format yolo --out data/tabletop --seed 1"


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Adds ``dataset`` (with subcommand ``export``) to the CLI's subcommands."""
    dataset = commands.add_parser("dataset", help="make training data for a detector from simulated scenes",
                                  description="Makes training data for a detector from simulated scenes.",
                                  epilog=EXAMPLE)
    actions = dataset.add_subparsers(metavar="ACTION", required=True)
    export = actions.add_parser(
        "export", help="domain-randomised images with boxes and masks -> a YOLO or COCO data set",
        description="Renders domain-randomised images of a scenario's scenes (object colours, floor texture, "
                    "lighting, camera pose, field of view and principal point, distractors, colour and depth "
                    "noise drawn per image) with each object's box and mask, and writes them as a YOLO or COCO "
                    "data set: images/{train,val}/*.png, depth/{train,val}/*.png (16-bit millimetres), then "
                    "labels/ and data.yaml (yolo) or annotations/instances_{train,val}.json (coco). One image "
                    "in 5 (images 1, 6, 11, ...) is a val image; objects under 20 pixels are not annotated "
                    "(docs/detectors.md).",
        epilog=EXAMPLE)
    export.add_argument("scenario", metavar="SCENARIO",
                        help="tabletop (classes box, cylinder, sphere, irregular), rail-block (block, bearing, "
                             "rod) or conveyor-stereo (cube)")
    export.add_argument("--images", type=int, required=True, metavar="N", help="images to render, at least 1")
    export.add_argument("--format", required=True, metavar="FORMAT",
                        help="yolo (class cx cy w h per line, normalised) or coco (boxes, areas, RLE masks)")
    export.add_argument("--out", type=Path, required=True, metavar="DIR",
                        help="folder to write, which must be empty unless --overwrite")
    export.add_argument("--overwrite", action="store_true",
                        help="replace an earlier data set in --out (its images, depth, labels, annotations, "
                             "data.yaml)")
    export.add_argument("--seed", type=seed, default=0, metavar="S",
                        help="random seed; the same seed writes the same files, byte for byte")
    export.add_argument("--size", default="640x480", metavar="WxH", help="image width x height, pixels")
    export.set_defaults(command=cmd_dataset_export)


def check_render_options(scenario: str, images: int) -> None:
    """Raises InputError for a scenario without dataset scenes or fewer than one image."""
    from manipercept.errors import InputError
    from manipercept.sim.dataset import CLASSES

    if scenario not in CLASSES:
        raise InputError("SCENARIO", f"unknown scenario '{scenario}'; choose one of {', '.join(CLASSES)}")
    if images < 1:
        raise InputError("--images", f"must be at least 1, got {images}")


def image_size(text: str) -> tuple[int, int]:
    """``--size WxH``: (width, height) pixels, 16 to 8192 each; InputError otherwise."""
    from manipercept.errors import InputError

    match = re.fullmatch(r"(\d+)x(\d+)", text)
    if not match or not (16 <= int(match[1]) <= 8192 and 16 <= int(match[2]) <= 8192):
        raise InputError("--size", f"expected WxH pixels, 16 to 8192 each, e.g. 640x480; got '{text}'")
    return int(match[1]), int(match[2])


def cmd_dataset_export(args: argparse.Namespace) -> int:
    import shutil

    from manipercept.core.files import check_output_folder
    from manipercept.core.progress import Progress
    from manipercept.errors import InputError
    from manipercept.sim.dataset import FORMATS, OUTPUTS, DatasetConfig, export_dataset

    check_render_options(args.scenario, args.images)
    if args.format not in FORMATS:
        raise InputError("--format", f"unknown format '{args.format}'; choose one of {', '.join(FORMATS)}")
    width, height = image_size(args.size)
    out = check_output_folder(args.out, "--out")
    if out.is_dir() and any(out.iterdir()):
        if not args.overwrite:
            raise InputError("--out", f"'{out}' is not empty; give --overwrite to replace the data set in it")
        for path in (out / name for name in OUTPUTS):  # an earlier, larger set leaves no stale images
            if path.is_dir():
                shutil.rmtree(path)
            elif path.exists():
                path.unlink()
    config = DatasetConfig(width=width, height=height)
    progress = Progress(args.images, "dataset export")
    counts = export_dataset(args.scenario, args.images, args.format, out, args.seed, config, progress.step)
    print(f"{args.format} data set of {args.scenario} in {out}: " + ", ".join(
        f"{split} {counts[split]} images, {counts[split + '_objects']} objects" for split in ("train", "val")))
    return 0
