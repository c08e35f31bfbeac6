"""``manipercept eval-detector``: a detector's COCO mAP per class on freshly rendered scenes."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from manipercept.commands.run import seed

if TYPE_CHECKING:
    from manipercept.detect.base import Detector
    from manipercept.eval.detection import ImageResult
    from manipercept.sim.dataset import DatasetConfig

SEED_OFFSET = 1000
"""eval-detector ``--seed S`` renders with the data set seed ``SEED_OFFSET + S``: training sets
made with ``dataset export --seed`` below 1000 never share a scene with it."""
OUTPUTS = ("metrics.json", "report.md")
EXAMPLE = ("example:\n  manipercept eval-detector tabletop --detector geometric --images 20 --out runs/geometric\n"
           "  manipercept eval-detector tabletop --images 50 --out runs/learned\n"
           "  manipercept eval-detector tabletop --detector onnx:models/tabletop.onnx --images 200 --out runs/yolo")


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Adds ``eval-detector`` to the CLI's subcommands."""
    parser = commands.add_parser(
        "eval-detector", help="a detector's mAP per class on freshly rendered scenes",
        description="Renders fresh domain-randomised scenes of a scenario (the renderer of dataset export), runs "
                    "a detector (the built-in learned model unless --detector or --model) on each image and "
                    "writes DIR/metrics.json (map50_<class> and map75_<class> by pycocotools, also "
                    "map50_segm_<class> when the detector gives masks; their means map50, map75; "
                    "detections_per_image_mean, inference_ms_median on one thread, images) and DIR/report.md. "
                    "Seeds never used in training: --seed S renders the data set seed 1000 + S, so a training "
                    "set made with dataset export --seed 0 to 999 never shares a scene with it. The geometric "
                    "detector labels everything 'object': it is scored class-agnostically (map50_object); an "
                    "ONNX or learned model's class names must be the scenario's (docs/detectors.md).",
        epilog=EXAMPLE)
    parser.add_argument("scenario", metavar="SCENARIO",
                        help="tabletop (classes box, cylinder, sphere, irregular), rail-block (block, bearing, "
                             "rod) or conveyor-stereo (cube)")
    parser.add_argument("--detector", default="learned", metavar="NAME",
                        help="learned (the built-in model, the default), learned:PATH (a train-detector model), "
                             "geometric (objects on the support, from depth) or onnx:PATH (a YOLO model "
                             "exported to ONNX)")
    parser.add_argument("--model", type=Path, metavar="PATH",
                        help="a train-detector model instead of the built-in one (the same as --detector "
                             "learned:PATH)")
    parser.add_argument("--classes", type=Path, metavar="FILE",
                        help="class names, one per line, for an ONNX model without names in its metadata")
    parser.add_argument("--images", type=int, required=True, metavar="N", help="images to render, at least 1")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR",
                        help="folder for metrics.json and report.md, which must be empty unless --overwrite")
    parser.add_argument("--overwrite", action="store_true", help="replace metrics.json and report.md in --out")
    parser.add_argument("--seed", type=seed, default=0, metavar="S",
                        help="random seed; images are the data set seed 1000 + S, never a training seed below "
                             "1000")
    parser.add_argument("--size", default="640x480", metavar="WxH", help="image width x height, pixels")
    parser.set_defaults(command=cmd_eval_detector)


def cmd_eval_detector(args: argparse.Namespace) -> int:
    from manipercept.commands.dataset import check_render_options, image_size
    from manipercept.core.files import atomic_write_json, atomic_write_text, check_output_folder
    from manipercept.core.progress import Progress
    from manipercept.detect.choice import make_detector
    from manipercept.detect.geometric import LABEL, GeometricDetector
    from manipercept.errors import InputError
    from manipercept.eval.detection import detection_metrics, detection_report
    from manipercept.sim.dataset import CLASSES, DatasetConfig

    check_render_options(args.scenario, args.images)
    width, height = image_size(args.size)
    out = check_output_folder(args.out, "--out")
    if out.is_dir() and any(out.iterdir()) and not args.overwrite:
        raise InputError("--out", f"'{out}' is not empty; give --overwrite to replace the results in it")
    if args.model is not None:
        if args.detector != "learned":
            raise InputError("--model", f"is a learned model; it cannot go with --detector {args.detector}")
        args.detector = f"learned:{args.model}"
    detector = make_detector(args.detector, args.classes)
    scenario_classes = CLASSES[args.scenario]
    if isinstance(detector, GeometricDetector):
        classes: tuple[str, ...] = (LABEL,)
        truth_label: str | None = LABEL
        notes = [f"Class-agnostic: the geometric detector labels everything '{LABEL}', so every truth class "
                 f"({', '.join(scenario_classes)}) is counted as '{LABEL}'."]
    else:
        from manipercept.detect.learned import LearnedDetector
        from manipercept.detect.onnx_model import OnnxDetector

        assert isinstance(detector, OnnxDetector | LearnedDetector)  # make_detector's other kinds
        classes, truth_label, notes = scenario_classes, None, []
        if sorted(detector.names) != sorted(scenario_classes):
            raise InputError("--detector", f"the classes of {args.detector} ({', '.join(detector.names)}) are not "
                                           f"those of {args.scenario} ({', '.join(scenario_classes)})")
    config = DatasetConfig(width=width, height=height)
    progress = Progress(args.images, "eval-detector")
    results = evaluate_images(detector, args.scenario, SEED_OFFSET + args.seed, args.images, config, truth_label,
                              progress.step)
    metrics = detection_metrics(results, classes)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "metrics.json", metrics)
    title = f"eval-detector {args.scenario} --detector {args.detector}"
    notes = [*notes, f"{args.images} images of {width}x{height} pixels, data set seed {SEED_OFFSET + args.seed}."]
    atomic_write_text(out / "report.md", detection_report(metrics, classes, title, notes))
    print(f"{args.detector} on {args.images} {args.scenario} images: map50 {_figure(metrics['map50'])}, "
          f"map75 {_figure(metrics['map75'])}, {metrics['inference_ms_median']:.1f} ms median; {out}")
    return 0


def evaluate_images(detector: Detector, scenario: str, dataset_seed: int, images: int, config: DatasetConfig,
                    truth_label: str | None, step: Callable[[str], None]) -> list[ImageResult]:
    """Renders images 0 .. ``images - 1`` of ``dataset_seed`` (``sim/dataset.py``) with their truth
    and times ``detector`` on each, with OpenCV and numba on one thread.

    Args:
        detector: what is evaluated.
        scenario: one of ``sim.dataset.CLASSES``.
        dataset_seed: the seed of ``render_sample``.
        images: how many.
        config: image size and randomisation.
        truth_label: every truth object's label for a class-agnostic detector, else None (its class).
        step: called after each image with its name (progress).
    """
    import time

    import cv2
    import numba
    import numpy as np

    from manipercept.core.records import Detection, RGBDFrame
    from manipercept.eval.detection import ImageResult
    from manipercept.sim.dataset import CLASSES, find_objects, render_sample

    classes = CLASSES[scenario]
    results = []
    threads = cv2.getNumThreads(), numba.get_num_threads()
    cv2.setNumThreads(1)
    numba.set_num_threads(1)
    try:
        for index in range(images):
            sample = render_sample(scenario, dataset_seed, index, config)
            truth = [Detection(np.array(item.box, dtype=np.float64), truth_label or classes[item.class_index],
                               1.0, item.mask) for item in find_objects(sample, classes, config.min_pixels)]
            frame = RGBDFrame(sample.color, sample.depth, sample.intrinsics, name=f"{index:06d}")
            started = time.perf_counter()
            detections = detector.detect(frame)
            elapsed_ms = (time.perf_counter() - started) * 1000.0
            results.append(ImageResult(config.width, config.height, truth, detections, elapsed_ms))
            step(frame.name)
    finally:
        cv2.setNumThreads(threads[0])
        numba.set_num_threads(threads[1])
    return results


def _figure(value: float | int | None) -> str:
    return "-" if value is None else f"{value:.3f}"
