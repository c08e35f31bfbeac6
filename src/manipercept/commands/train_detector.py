"""``manipercept train-detector``: trains the built-in detector on a data set of ``dataset export``."""

from __future__ import annotations

import argparse
from pathlib import Path

from manipercept.commands.run import seed

EXAMPLE = ("example:\n  manipercept dataset export tabletop --images 1400 --format coco --out data/tabletop\n"
           "  manipercept train-detector --data data/tabletop --out tabletop.onnx --epochs 30\n"
           "  manipercept eval-detector tabletop --model tabletop.onnx --images 50 --out runs/learned")


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Adds ``train-detector`` to the CLI's subcommands."""
    parser = commands.add_parser(
        "train-detector", help="train the built-in detector (boxes, classes, masks) on exported scenes",
        description="Trains the built-in learned detector (a CenterNet-style network with instance masks, from "
                    "scratch, on the CPU) on a COCO data set of 'manipercept dataset export', and writes it as "
                    "ONNX with its class names and recipe in the metadata; run it with --detector learned:PATH. "
                    "Needs the train extra: pip install manipercept[train] (docs/detectors.md).",
        epilog=EXAMPLE)
    parser.add_argument("--data", type=Path, nargs="+", required=True, metavar="DIR",
                        help="COCO data sets of dataset export (annotations/instances_{train,val}.json), one or "
                             "more with the same classes; every image of both splits trains")
    parser.add_argument("--out", type=Path, required=True, metavar="MODEL.onnx", help="the model file to write")
    # Defaults are the built-in recipe's (train/config.py TrainConfig), applied in the command
    # so that building the CLI imports nothing heavy.
    parser.add_argument("--epochs", type=int, metavar="N", help="passes over the images (default: the recipe's)")
    parser.add_argument("--batch", type=int, metavar="N", help="images per step (default: the recipe's)")
    parser.add_argument("--lr", type=float, metavar="RATE",
                        help="AdamW's peak learning rate (one cycle), dimensionless (default: the recipe's)")
    parser.add_argument("--inputs", choices=("rgbd", "rgb"),
                        help="what the model sees: rgbd the colour and depth images (the default), rgb colour "
                             "alone, for frames without depth")
    parser.add_argument("--threads", type=int, metavar="N", help="torch CPU threads (default: the recipe's)")
    parser.add_argument("--seed", type=seed, default=0, metavar="S", help="initial weights, batch order, augmentation")
    parser.set_defaults(command=cmd_train_detector)


def cmd_train_detector(args: argparse.Namespace) -> int:
    from manipercept.core.files import check_output_file
    from manipercept.errors import InputError
    from manipercept.train.config import TrainConfig

    check_output_file(args.out, "--out")
    for name, value in (("--epochs", args.epochs), ("--batch", args.batch), ("--threads", args.threads)):
        if value is not None and value < 1:
            raise InputError(name, f"must be at least 1, got {value}")
    if args.lr is not None and not args.lr > 0:
        raise InputError("--lr", f"must be above 0, got {args.lr}")
    try:
        from manipercept.train.training import export_onnx, train
    except ImportError as error:
        raise InputError("train-detector", f"needs the train extra (pip install manipercept[train]): {error}") from None
    given = {"epochs": args.epochs, "batch": args.batch, "learning_rate": args.lr, "threads": args.threads,
             "inputs": args.inputs}
    config = TrainConfig(seed=args.seed, **{key: value for key, value in given.items() if value is not None})
    # The model so far is written after every epoch: a long run stopped early leaves one.
    net, names, recipe = train(args.data, config, log=lambda line: print(f"[train-detector] {line}", flush=True),
                               checkpoint=lambda net, names, recipe: export_onnx(net, names, recipe, args.out))
    export_onnx(net, names, recipe, args.out)
    print(f"{len(names)} classes ({', '.join(names)}), {recipe['train_images']} images, {recipe['steps']} steps "
          f"in {recipe['train_seconds']:.0f} s; {args.out}")
    return 0
