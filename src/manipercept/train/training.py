"""Trains the built-in detector (``train/model.py``) on a COCO data set of ``dataset export``
and exports it to ONNX (``manipercept train-detector``; needs the ``train`` extra: torch).

Images (and, for an RGB-D model, their depth images) are letterboxed to the model's input
exactly as ``detect/learned.py`` does at inference. Targets (TTFNet): per class a heatmap with
an elliptical Gaussian at each box's centre (standard deviations ``GAUSSIAN_ALPHA`` x the box's
width and height / 6, peak 1 at the centre pixel); the box sides regressed with a GIoU loss on
every pixel where the object's Gaussian exceeds ``BOX_REGION`` (smaller objects win where two
overlap), weighted by the Gaussian and log(box area); masks by binary cross-entropy inside the
box on the prototype grid, from the coefficients at the centre pixel. Losses: CenterNet's
penalty-reduced focal loss + 5 GIoU + mask.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from pycocotools import mask as coco_mask
from torch.nn import functional
from torchvision.ops import generalized_box_iou_loss

from manipercept.detect.learned import depth_input
from manipercept.detect.onnx_model import Letterbox, letterbox
from manipercept.errors import InputError
from manipercept.io.images import read_depth
from manipercept.train.config import TrainConfig
from manipercept.train.model import HEAD_STRIDE, PROTO_STRIDE, CenterMaskNet, ExportGraph

GAUSSIAN_ALPHA = 0.54  # TTFNet's heatmap Gaussian, x box size / 6
BOX_REGION = 0.3  # pixels whose Gaussian exceeds this train the box sides
GIOU_WEIGHT = 5.0


@dataclass(frozen=True)
class Example:
    """One letterboxed training image: (h, w, 3) uint8, (n, 4) boxes in input pixels, (n,)
    class indices, (n, h/4, w/4) float32 masks on the prototype grid, and the (h, w) float16
    depth input (``depth_input``) or None for an RGB model."""

    image: np.ndarray
    boxes: np.ndarray
    classes: np.ndarray
    masks: np.ndarray
    depth: np.ndarray | None


def load_coco(folder: Path, split: str, input_hw: tuple[int, int],
              with_depth: bool) -> tuple[list[Example], list[str]]:
    """The images of ``folder/annotations/instances_SPLIT.json`` letterboxed to ``input_hw``
    (with their depth images ``folder/depth/SPLIT/`` if ``with_depth``), and the class names in
    category-id order.

    Raises:
        InputError: the annotation file is missing or not a COCO set of ``dataset export``, or
            an image or depth image cannot be read.
    """
    path = folder / "annotations" / f"instances_{split}.json"
    if not path.is_file():
        raise InputError(folder, f"no {path.relative_to(folder)}: expected a COCO set of "
                                 "'manipercept dataset export ... --format coco'")
    try:
        coco = json.loads(path.read_text())
        names = [c["name"] for c in sorted(coco["categories"], key=lambda c: c["id"])]
        ids = {c["id"]: k for k, c in enumerate(sorted(coco["categories"], key=lambda c: c["id"]))}
        by_image: dict[int, list[dict]] = {image["id"]: [] for image in coco["images"]}
        for item in coco["annotations"]:
            by_image[item["image_id"]].append(item)
    except (ValueError, KeyError, TypeError) as error:
        raise InputError(path, f"not a COCO annotation file ({type(error).__name__}: {error})") from None
    grid_hw = (input_hw[0] // PROTO_STRIDE, input_hw[1] // PROTO_STRIDE)
    examples = []
    for image in coco["images"]:
        color = cv2.imread(str(path.parent.parent / "images" / split / image["file_name"]), cv2.IMREAD_COLOR)
        if color is None:
            raise InputError(folder, f"cannot read image images/{split}/{image['file_name']}")
        tensor, place = letterbox(cv2.cvtColor(color, cv2.COLOR_BGR2RGB), input_hw)
        depth = None
        if with_depth:  # where dataset export writes it, millimetres
            depth = depth_input(read_depth(folder / "depth" / split / image["file_name"], 1000.0), place,
                                input_hw).astype(np.float16)
        items = by_image[image["id"]]
        boxes = np.array([[x, y, x + w, y + h] for x, y, w, h in (item["bbox"] for item in items)],
                         dtype=np.float32).reshape(-1, 4) * place.scale + [place.left, place.top] * 2
        masks = np.zeros((len(items), *grid_hw), dtype=np.float32)
        for k, item in enumerate(items):
            rle = coco_mask.frPyObjects(item["segmentation"], image["height"], image["width"])
            masks[k] = _grid_mask(coco_mask.decode(rle).astype(np.float32), place, input_hw)
        examples.append(Example((tensor[0].transpose(1, 2, 0) * 255).round().astype(np.uint8), boxes,
                                np.array([ids[item["category_id"]] for item in items], dtype=np.int64), masks,
                                depth))
    return examples, names


def _grid_mask(full: np.ndarray, place: Letterbox, input_hw: tuple[int, int]) -> np.ndarray:
    """A frame's (H, W) mask placed as the letterbox places the frame, averaged down to the
    prototype grid (input / PROTO_STRIDE): the fraction of each cell the object covers."""
    height, width = full.shape
    scaled_w, scaled_h = round(width * place.scale), round(height * place.scale)
    canvas = np.zeros(input_hw, dtype=np.float32)
    canvas[place.top:place.top + scaled_h, place.left:place.left + scaled_w] = cv2.resize(
        full, (scaled_w, scaled_h), interpolation=cv2.INTER_AREA)
    return cv2.resize(canvas, (input_hw[1] // PROTO_STRIDE, input_hw[0] // PROTO_STRIDE), interpolation=cv2.INTER_AREA)


def targets(example: Example, classes: int, flip: bool) -> dict[str, np.ndarray]:
    """The heatmap (C, h, w), box targets (4, h, w) and weights (h, w), and per object its
    centre pixel index, box and mask, of one example (mirrored left-right if ``flip``)."""
    grid_h, grid_w = example.image.shape[0] // HEAD_STRIDE, example.image.shape[1] // HEAD_STRIDE
    boxes, masks = example.boxes.copy(), example.masks
    if flip:
        width = example.image.shape[1]
        boxes[:, [0, 2]] = width - boxes[:, [2, 0]]
        masks = masks[:, :, ::-1]
    heat = np.zeros((classes, grid_h, grid_w), dtype=np.float32)
    box_target = np.zeros((4, grid_h, grid_w), dtype=np.float32)
    box_weight = np.zeros((grid_h, grid_w), dtype=np.float32)
    ys, xs = np.mgrid[0:grid_h, 0:grid_w].astype(np.float32)
    areas = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    centres = np.zeros(len(boxes), dtype=np.int64)
    for k in np.argsort(-areas):  # larger first: smaller objects overwrite them where they overlap
        x0, y0, x1, y1 = boxes[k] / HEAD_STRIDE
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        px, py = min(int(cx), grid_w - 1), min(int(cy), grid_h - 1)
        sx, sy = max(GAUSSIAN_ALPHA * (x1 - x0) / 6, 0.3), max(GAUSSIAN_ALPHA * (y1 - y0) / 6, 0.3)
        gauss = np.exp(-((xs - px) ** 2 / (2 * sx * sx) + (ys - py) ** 2 / (2 * sy * sy)))
        heat[example.classes[k]] = np.maximum(heat[example.classes[k]], gauss)
        region = gauss > BOX_REGION
        region[py, px] = True
        box_target[:, region] = boxes[k][:, None]
        box_weight[region] = gauss[region] / gauss[region].sum() * math.log(max(float(areas[k]), 2.0))
        centres[k] = py * grid_w + px
    return {"heat": heat, "box_target": box_target, "box_weight": box_weight, "centres": centres,
            "boxes": boxes, "masks": np.ascontiguousarray(masks)}


def focal_loss(logits: torch.Tensor, heat: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced pixel focal loss (alpha 2, beta 4), per object."""
    prob = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    peak = heat.eq(1).float()
    positive = -torch.log(prob) * (1 - prob) ** 2 * peak
    negative = -torch.log(1 - prob) * prob ** 2 * (1 - heat) ** 4 * (1 - peak)
    return (positive.sum() + negative.sum()) / peak.sum().clamp(min=1)


def losses(outputs: tuple[torch.Tensor, ...], batch: list[dict[str, np.ndarray]]) -> dict[str, torch.Tensor]:
    """The focal, GIoU and mask losses of a batch's outputs and targets."""
    logits, distances, coefficients, protos = outputs
    heat = torch.from_numpy(np.stack([item["heat"] for item in batch]))
    box_target = torch.from_numpy(np.stack([item["box_target"] for item in batch]))
    weight = torch.from_numpy(np.stack([item["box_weight"] for item in batch]))
    grid_h, grid_w = logits.shape[2:]
    proto_h, proto_w = protos.shape[2:]
    ys, xs = torch.meshgrid(torch.arange(grid_h, dtype=torch.float32), torch.arange(grid_w, dtype=torch.float32),
                            indexing="ij")
    centre_x, centre_y = (xs + 0.5) * HEAD_STRIDE, (ys + 0.5) * HEAD_STRIDE
    selected = weight > 0
    predicted = torch.stack([centre_x - distances[:, 0], centre_y - distances[:, 1],
                             centre_x + distances[:, 2], centre_y + distances[:, 3]], dim=1)
    giou = generalized_box_iou_loss(predicted.permute(0, 2, 3, 1)[selected],
                                    box_target.permute(0, 2, 3, 1)[selected], reduction="none")
    box_loss = (giou * weight[selected]).sum() / weight.sum().clamp(min=1e-6)
    mask_terms = []
    for k, item in enumerate(batch):
        if not len(item["centres"]):
            continue
        coef = coefficients[k].flatten(1)[:, torch.from_numpy(item["centres"])].T  # (n, K)
        mask_logits = (coef @ protos[k].flatten(1)).view(-1, proto_h, proto_w)
        inside = torch.from_numpy(_box_masks(item["boxes"] / PROTO_STRIDE, proto_h, proto_w))
        bce = functional.binary_cross_entropy_with_logits(mask_logits, torch.from_numpy(item["masks"]),
                                                          reduction="none")
        mask_terms.append((bce * inside).sum((1, 2)) / inside.sum((1, 2)).clamp(min=1))
    mask_loss = torch.cat(mask_terms).mean() if mask_terms else logits.sum() * 0
    return {"heatmap": focal_loss(logits, heat), "box": GIOU_WEIGHT * box_loss, "mask": mask_loss}


def _box_masks(boxes: np.ndarray, height: int, width: int) -> np.ndarray:
    """(n, height, width) float32: 1 on the grid cells whose centres lie in each box."""
    centres_x, centres_y = np.arange(width) + 0.5, np.arange(height) + 0.5
    inside_x = (centres_x >= boxes[:, :1]) & (centres_x <= boxes[:, 2:3])
    inside_y = (centres_y >= boxes[:, 1:2]) & (centres_y <= boxes[:, 3:4])
    return (inside_y[:, :, None] & inside_x[:, None, :]).astype(np.float32)


def augment(example: Example, rng: np.random.Generator, flip: bool) -> np.ndarray:
    """(3, h, w) float32 of an example's image, mirrored, with brightness and contrast jitter;
    (4, h, w) with its depth input (mirrored alike) as the fourth channel where it has one."""
    pixels = example.image[:, ::-1] if flip else example.image
    gain, offset = rng.uniform(0.75, 1.25), rng.uniform(-0.08, 0.08)
    mean = pixels.mean() / 255.0
    out = ((pixels.astype(np.float32) / 255.0 - mean) * gain + mean + offset).clip(0.0, 1.0).transpose(2, 0, 1)
    if example.depth is not None:
        out = np.concatenate([out, (example.depth[:, ::-1] if flip else example.depth)[None]])
    return np.ascontiguousarray(out, dtype=np.float32)


def train(data: list[Path], config: TrainConfig, log: Callable[[str], None] = print,
          max_steps: int | None = None,
          checkpoint: Callable[[CenterMaskNet, list[str], dict], None] | None = None,
          ) -> tuple[CenterMaskNet, list[str], dict]:
    """Trains a network on ``data`` (COCO sets of ``dataset export`` with the same classes, both
    splits of each: the scenes it is measured on are eval-detector's, from seeds no training set
    uses).

    Args:
        data: the data sets' folders.
        config: the recipe.
        log: receives a line per epoch.
        max_steps: stop after this many steps (a smoke test), else every epoch.
        checkpoint: called after each epoch with the network (eval mode), names and recipe so far.

    Returns:
        The trained network (eval mode), its class names and the recipe with the final losses.
    """
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    rng = np.random.default_rng(config.seed)
    input_hw = (config.input_height, config.input_width)
    examples: list[Example] = []
    names: list[str] = []
    for folder in data:
        for split in ("train", "val"):  # the unseen scenes are eval-detector's
            found, found_names = load_coco(folder, split, input_hw, config.inputs == "rgbd")
            if names and found_names != names:
                raise InputError(folder, f"its classes ({', '.join(found_names)}) are not those of "
                                         f"{data[0]} ({', '.join(names)})")
            examples, names = examples + found, found_names
    if not examples:
        raise InputError(data[0], "the data set has no images")
    # Channels-last runs the CPU's convolutions about twice as fast here (oneDNN's layout).
    net = CenterMaskNet(len(names), config.coefficients, config.width, 4 if config.inputs == "rgbd" else 3).to(
        memory_format=torch.channels_last)
    optimizer = torch.optim.AdamW(net.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    steps_per_epoch = math.ceil(len(examples) / config.batch)
    total = config.epochs * steps_per_epoch if max_steps is None else max_steps
    schedule = torch.optim.lr_scheduler.OneCycleLR(optimizer, config.learning_rate, total_steps=total,
                                                   pct_start=0.05, final_div_factor=100.0 / 25.0)
    started, step, sums = time.perf_counter(), 0, {}
    net.train()
    for epoch in range(config.epochs):
        order = rng.permutation(len(examples))
        sums = {"heatmap": 0.0, "box": 0.0, "mask": 0.0}
        for first in range(0, len(order), config.batch):
            chosen = [examples[k] for k in order[first:first + config.batch]]
            flips = rng.random(len(chosen)) < 0.5
            images = torch.from_numpy(np.stack([augment(e, rng, f) for e, f in zip(chosen, flips)])).to(
                memory_format=torch.channels_last)
            batch = [targets(e, len(names), bool(f)) for e, f in zip(chosen, flips)]
            parts = losses(net(images), batch)
            loss = torch.stack(list(parts.values())).sum()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            schedule.step()
            for key, value in parts.items():
                sums[key] += value.item() / steps_per_epoch
            step += 1
            if step == total:
                break
        log(f"epoch {epoch + 1}/{config.epochs}: " + ", ".join(f"{k} {v:.4f}" for k, v in sums.items())
            + f", {time.perf_counter() - started:.0f} s")
        recipe = {**asdict(config), "data": [str(folder) for folder in data], "train_images": len(examples),
                  "epochs_done": epoch + 1, "steps": step, "final_losses": {k: round(v, 4) for k, v in sums.items()},
                  "train_seconds": round(time.perf_counter() - started, 1)}
        if checkpoint is not None and step < total:
            checkpoint(net.eval(), names, recipe)
            net.train()
        if step == total:
            break
    return net.eval(), names, recipe


def export_onnx(net: CenterMaskNet, names: list[str], recipe: dict, out: Path) -> None:
    """Writes ``net`` with its peak filter to ``out`` (opset 17): inputs ``image`` (1, 3, H, W)
    and, for an RGB-D network, ``depth`` (1, 1, H, W); outputs ``peaks``, ``boxes``,
    ``coefficients``, ``prototypes``; metadata ``names`` (a list literal, as ``onnx:PATH``
    reads it), ``inputs`` (``image`` or ``image,depth``), ``recipe`` (JSON) and ``format``."""
    import onnx

    graph = ExportGraph(net).eval()
    hw = (recipe["input_height"], recipe["input_width"])
    inputs = ["image", "depth"] if net.channels == 4 else ["image"]
    dummies = (torch.zeros(1, 3, *hw), torch.zeros(1, 1, *hw))[:len(inputs)]
    out.parent.mkdir(parents=True, exist_ok=True)
    temporary = out.with_name(out.name + ".tmp")
    with torch.no_grad():
        torch.onnx.export(graph, dummies, str(temporary), input_names=inputs,
                          output_names=["peaks", "boxes", "coefficients", "prototypes"], opset_version=17,
                          dynamo=False)
    model = onnx.load(str(temporary))
    for key, value in (("names", repr(list(names))), ("inputs", ",".join(inputs)), ("recipe", json.dumps(recipe)),
                       ("format", "manipercept-centermask-1")):
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(model, str(temporary))
    temporary.replace(out)
