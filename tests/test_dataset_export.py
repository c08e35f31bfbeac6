"""``manipercept dataset export``: the files of a YOLO and a COCO set, boxes against masks, the
COCO set through pycocotools, reproducibility from the seed, and the one-line input errors."""

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from manipercept.cli import main
from manipercept.sim.dataset import CLASSES, coco_rle

# pycocotools' mask decoding under numpy 2 (its own code, not ours)
pytestmark = pytest.mark.filterwarnings("ignore:__array__ implementation doesn't accept a copy:DeprecationWarning")
SIZE = (160, 120)
IMAGES = 5  # image 1 is the val image


def export(out: Path, scenario: str = "tabletop", images: int = IMAGES, fmt: str = "coco", seed: int = 3,
           extra: tuple[str, ...] = ()) -> int:
    return main(["dataset", "export", scenario, "--images", str(images), "--format", fmt, "--out", str(out),
                 "--seed", str(seed), "--size", f"{SIZE[0]}x{SIZE[1]}", *extra])


@pytest.fixture(scope="module")
def sets(tmp_path_factory) -> dict[str, Path]:
    """Tabletop seed 3 as YOLO and COCO, and seed 4 as COCO."""
    root = tmp_path_factory.mktemp("sets")
    for name, fmt, seed in (("yolo", "yolo", 3), ("coco", "coco", 3), ("coco4", "coco", 4)):
        assert export(root / name, fmt=fmt, seed=seed) == 0
    return {name: root / name for name in ("yolo", "coco", "coco4")}


def files(folder: Path) -> dict[str, bytes]:
    return {str(path.relative_to(folder)): path.read_bytes() for path in sorted(folder.rglob("*")) if path.is_file()}


def test_yolo_files_and_counts(sets):
    out = sets["yolo"]
    names = {"train": ["000000", "000002", "000003", "000004"], "val": ["000001"]}
    for split, stems in names.items():
        assert sorted(p.stem for p in (out / "images" / split).iterdir()) == stems
        assert sorted(p.stem for p in (out / "depth" / split).iterdir()) == stems
        assert sorted(p.name for p in (out / "labels" / split).iterdir()) == [f"{s}.txt" for s in stems]
        for stem in stems:
            color = cv2.imread(str(out / "images" / split / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
            depth = cv2.imread(str(out / "depth" / split / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
            assert color.shape == (SIZE[1], SIZE[0], 3) and color.dtype == np.uint8
            assert depth.shape == (SIZE[1], SIZE[0]) and depth.dtype == np.uint16
            # millimetres: the table is 0.3-3 m from the camera
            assert 300 < np.median(depth[depth > 0]) < 3000
    yaml = (out / "data.yaml").read_text()
    assert "train: images/train\nval: images/val\nnc: 4\n" in yaml
    assert "names:\n  0: box\n  1: cylinder\n  2: sphere\n  3: irregular\n" in yaml


def yolo_boxes(path: Path) -> list[tuple[int, list[int]]]:
    """(class, [x, y, w, h] px) of each line, checked to parse and lie in [0, 1]."""
    boxes = []
    for line in path.read_text().splitlines():
        fields = line.split()
        assert len(fields) == 5
        cls, cx, cy, w, h = int(fields[0]), *map(float, fields[1:])
        assert 0 <= cls < len(CLASSES["tabletop"])
        assert 0 < w <= 1 and 0 < h <= 1 and 0 <= cx - w / 2 and cx + w / 2 <= 1 + 1e-6
        assert 0 <= cy - h / 2 and cy + h / 2 <= 1 + 1e-6
        W, H = SIZE
        boxes.append((cls, [round((cx - w / 2) * W), round((cy - h / 2) * H), round(w * W), round(h * H)]))
    return boxes


def test_yolo_labels_are_the_coco_boxes_of_the_same_images(sets):
    yolo, coco = sets["yolo"], sets["coco"]
    assert files(yolo / "images") == files(coco / "images")  # same seed, same renders in either format
    total = 0
    for split in ("train", "val"):
        data = json.loads((coco / "annotations" / f"instances_{split}.json").read_text())
        for image in data["images"]:
            expected = [(a["category_id"] - 1, a["bbox"]) for a in data["annotations"] if a["image_id"] == image["id"]]
            assert yolo_boxes(yolo / "labels" / split / image["file_name"].replace(".png", ".txt")) == expected
            total += len(expected)
    assert total >= IMAGES  # tabletop scenes hold 2-5 objects


def test_coco_loads_boxes_are_the_masks_tight_boxes_and_self_eval_is_perfect(sets, capsys):
    for split in ("train", "val"):
        gt = COCO(str(sets["coco"] / "annotations" / f"instances_{split}.json"))
        assert [c["name"] for c in gt.loadCats(gt.getCatIds())] == list(CLASSES["tabletop"])
        assert len(gt.getImgIds()) == (4 if split == "train" else 1)
        anns = gt.loadAnns(gt.getAnnIds())
        written = json.loads((sets["coco"] / "annotations" / f"instances_{split}.json").read_text())["annotations"]
        assert anns and len(anns) == len(written)  # unique ids: pycocotools keeps one annotation per id
        for ann in anns:
            mask = gt.annToMask(ann).astype(bool)
            rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
            assert ann["bbox"] == [cols[0], rows[0], cols[-1] - cols[0] + 1, rows[-1] - rows[0] + 1]
            assert ann["area"] == mask.sum() >= 20 and ann["iscrowd"] == 0
            x, y, w, h = ann["bbox"]
            assert 0 <= x and x + w <= SIZE[0] and 0 <= y and y + h <= SIZE[1]
        for kind in ("bbox", "segm"):
            results = [{"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"],
                        "segmentation": gt.annToRLE(a), "score": 1.0} for a in anns]
            if kind == "bbox":
                for result in results:
                    del result["segmentation"]
            evaluation = COCOeval(gt, gt.loadRes(results), kind)
            evaluation.evaluate()
            evaluation.accumulate()
            evaluation.summarize()
            assert evaluation.stats[0] == pytest.approx(1.0)
    capsys.readouterr()


def test_coco_rle_decodes_to_the_mask():
    rng = np.random.default_rng(0)
    for mask in (rng.random((7, 5)) < 0.5, np.ones((3, 4), bool), np.zeros((4, 3), bool)):
        rle = mask_utils.frPyObjects(coco_rle(mask), *mask.shape)
        np.testing.assert_array_equal(mask_utils.decode(rle).astype(bool), mask)


def test_same_seed_same_bytes_other_seed_other_images(sets, tmp_path):
    assert export(tmp_path / "again", fmt="coco", seed=3) == 0
    assert files(tmp_path / "again") == files(sets["coco"])
    other = files(sets["coco4"] / "images")
    assert other.keys() == files(sets["coco"] / "images").keys()
    assert all(other[name] != data for name, data in files(sets["coco"] / "images").items())


@pytest.mark.parametrize("scenario", ["rail-block", "conveyor-stereo"])
def test_other_scenarios_annotate_their_classes(scenario, tmp_path):
    assert export(tmp_path, scenario=scenario, images=2) == 0
    gt = COCO(str(tmp_path / "annotations" / "instances_train.json"))
    anns = gt.loadAnns(gt.getAnnIds())
    assert [c["name"] for c in gt.loadCats(gt.getCatIds())] == list(CLASSES[scenario])
    assert anns and {a["category_id"] for a in anns} <= set(gt.getCatIds())
    if scenario == "rail-block":  # a block, its bearings and rods are links of one body, told apart
        assert {gt.cats[a["category_id"]]["name"] for a in anns} == {"block", "bearing", "rod"}


def test_overwrite_replaces_the_earlier_set(sets, tmp_path):
    out = tmp_path / "set"
    shutil.copytree(sets["yolo"], out)
    (out / "notes.txt").write_text("mine")
    assert export(out, images=2, fmt="yolo", seed=3, extra=("--overwrite",)) == 0
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*.png")) == [
        "depth/train/000000.png", "depth/val/000001.png", "images/train/000000.png", "images/val/000001.png"]
    assert (out / "notes.txt").read_text() == "mine"


@pytest.mark.parametrize("args, line", [
    (["pellets", "--images", "2", "--format", "yolo"],
     "SCENARIO: unknown scenario 'pellets'; choose one of tabletop, rail-block, conveyor-stereo"),
    (["tabletop", "--images", "0", "--format", "yolo"], "--images: must be at least 1, got 0"),
    (["tabletop", "--images", "2", "--format", "voc"], "--format: unknown format 'voc'; choose one of yolo, coco"),
    (["tabletop", "--images", "2", "--format", "coco", "--size", "160"],
     "--size: expected WxH pixels, 16 to 8192 each, e.g. 640x480; got '160'"),
])
def test_bad_input_is_one_line_before_any_rendering(args, line, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["dataset", "export", *args, "--out", str(out)]) == 2
    assert capsys.readouterr().err == f"manipercept: error: {line}\n"
    assert not out.exists()


def test_out_not_empty_or_a_file_is_refused(tmp_path, capsys):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x.txt").write_text("x")
    (tmp_path / "file").write_text("x")
    assert export(tmp_path / "full", images=1) == 2
    assert capsys.readouterr().err == (f"manipercept: error: --out: '{tmp_path / 'full'}' is not empty; give "
                                       "--overwrite to replace the data set in it\n")
    assert export(tmp_path / "file", images=1) == 2
    assert capsys.readouterr().err == f"manipercept: error: --out: '{tmp_path / 'file'}' is a file; expected a folder\n"
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["file", "full", "x.txt"]
