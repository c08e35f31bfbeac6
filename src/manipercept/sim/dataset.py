"""Training data for a detector of one's own: domain-randomised renders of a scenario's scenes
with boxes and instance masks, written as a YOLO or COCO data set (``manipercept dataset export``).

Every image is a scene of its own, built by the scenario's builder in ``sim/scenarios/`` and
seen by one camera whose pose, field of view and principal point, lighting, colour noise and
depth noise are drawn per image (:class:`DatasetConfig` gives the ranges). Image ``i`` of seed
``S`` is drawn from ``SeedSequence([S, i])`` alone: the same seed writes the same bytes, and an
image does not depend on how many others are made. Objects showing fewer than
``DatasetConfig.min_pixels`` pixels (fully occluded, out of view, or a sliver) are not
annotated. The layout is in ``docs/detectors.md`` ("Training data: dataset export").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from manipercept.core.camera import CameraIntrinsics
from manipercept.core.files import atomic_write_text, json_text
from manipercept.core.se3 import look_at
from manipercept.io.images import write_color, write_depth
from manipercept.sim.camera import LightingConfig, RGBDCamera
from manipercept.sim.noise import DepthNoiseConfig, ImageNoiseConfig
from manipercept.sim.textures import apply_texture, texture_image
from manipercept.sim.world import World

# The classes of each scenario, in the order of their YOLO indices (COCO ids are these + 1).
CLASSES: dict[str, tuple[str, ...]] = {
    "tabletop": ("box", "cylinder", "sphere", "irregular"),
    "rail-block": ("block", "bearing", "rod"),
    "conveyor-stereo": ("cube",),
}
FORMATS = ("yolo", "coco")
SPLITS = ("train", "val")
OUTPUTS = ("images", "depth", "labels", "annotations", "data.yaml")  # what an export writes in its folder
LINKS = 4096  # (body, link) -> body * LINKS + link + 2, one integer per part


@dataclass(frozen=True)
class DatasetConfig:
    """What is drawn per image, and how the set is split.

    Attributes:
        width / height: image size, pixels.
        fov_y_deg: (min, max) vertical field of view, degrees.
        principal_jitter_px: the principal point lies within +- this of the image center, pixels.
        brightness: (min, max) light intensity.
        ambient: (min, max) ambient coefficient of the light.
        read_sigma: (min, max) colour read noise, DN.
        depth_noise: depth noise of the camera (the default model of ``sim/noise.py``).
        min_pixels: an object showing fewer pixels than this is not annotated.
        val_every: one image in ``val_every`` goes to ``val``: images 1, 1 + val_every, ... (so a
            set of two or more always has one).
    """

    width: int = 640
    height: int = 480
    fov_y_deg: tuple[float, float] = (38.0, 60.0)
    principal_jitter_px: float = 8.0
    brightness: tuple[float, float] = (0.6, 1.1)
    ambient: tuple[float, float] = (0.3, 0.7)
    read_sigma: tuple[float, float] = (0.5, 4.0)
    depth_noise: DepthNoiseConfig = DepthNoiseConfig()
    min_pixels: int = 20
    val_every: int = 5

    def __post_init__(self) -> None:
        if self.val_every < 2:
            raise ValueError(f"val_every must be at least 2, got {self.val_every}")


@dataclass(frozen=True)
class Sample:
    """One rendered image and its truth.

    Attributes:
        color: (H, W, 3) uint8 RGB with colour noise.
        depth: (H, W) float32 metres with depth noise, 0 = no reading.
        instance_mask: (H, W) int32 instance id per pixel (0, 1, ...), -1 on scenery.
        classes: class of every instance id shown.
        intrinsics: the camera's pinhole (drawn per image).
    """

    color: np.ndarray
    depth: np.ndarray
    instance_mask: np.ndarray
    classes: dict[int, str]
    intrinsics: CameraIntrinsics


@dataclass(frozen=True)
class Annotation:
    """One object of an image: class index, tight box [x0, y0, x1, y1) in pixels, mask."""

    class_index: int
    box: tuple[int, int, int, int]
    mask: np.ndarray


# -- scenes -------------------------------------------------------------------------------------

def _tabletop(world: World, rng: np.random.Generator) -> tuple[dict[tuple[int, int], str], np.ndarray]:
    """A tabletop scene (random primitives and meshes of random colours, walls and shelves as
    distractors) and a camera pose from the scenario's own ranges."""
    from manipercept.sim.scenarios.tabletop import TabletopSceneConfig, build_tabletop, sample_camera_pose

    config = TabletopSceneConfig(standoff_min=0.45, standoff_max=1.0)
    bodies = build_tabletop(world, config).objects
    return {(body, -1): world.objects[body].label for body in bodies}, sample_camera_pose(rng, config)


def _rail_block(world: World, rng: np.random.Generator) -> tuple[dict[tuple[int, int], str], np.ndarray]:
    """A rail-block scene (one or two assemblies, the arm, unlabelled distractor primitives, walls)
    seen from a random standoff, elevation and azimuth around the first block."""
    from manipercept.sim.scenarios.rail_block import RailBlockSceneConfig, build_rail_block_scene

    config = RailBlockSceneConfig(num_assemblies=int(rng.integers(1, 3)), num_distractors=int(rng.integers(0, 5)),
                                  label_distractors=False, background_walls=True)
    scene = build_rail_block_scene(world, config)
    labels = {(part.body_id, part.link_index): part.label for part in scene.parts.values()}  # parts are links
    target = np.mean([c for part_id, c in scene.centroids_world().items() if scene.parts[part_id].assembly == 0],
                     axis=0)
    standoff = rng.uniform(0.35, 0.75)
    elevation, azimuth = np.radians(rng.uniform(30.0, 80.0)), rng.uniform(-np.pi, np.pi)
    eye = target + standoff * np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                                        np.sin(elevation)])
    return labels, look_at(eye, target + rng.uniform(-0.03, 0.03, 3))


def _conveyor(world: World, rng: np.random.Generator) -> tuple[dict[tuple[int, int], str], np.ndarray]:
    """The conveyor cell (belt of a random texture, arm at home) with one to three cubes of
    random class, edge and yaw near the stop, seen from above at a random height and tilt."""
    from manipercept.sim.scenarios.conveyor_stereo import ConveyorCell, ConveyorStereoSceneConfig

    config = ConveyorStereoSceneConfig()
    cell = ConveyorCell(world, config)
    labels: dict[tuple[int, int], str] = {}
    for _ in range(int(rng.integers(1, 4))):
        cube = cell.spawn_cube(rng)
        T = world.pose(cube.body_id)
        T[:2, 3] = [config.belt_x + rng.uniform(-0.06, 0.06), rng.uniform(-0.08, 0.08)]
        world.set_pose(cube.body_id, T)
        labels[cube.body_id, -1] = "cube"
    world.settle(0.2)
    target = np.array([config.belt_x, 0.0, config.belt_z]) + [*rng.uniform(-0.03, 0.03, 2), 0.0]
    eye = target + [*rng.uniform(-0.12, 0.12, 2), rng.uniform(0.3, 0.6)]
    return labels, look_at(eye, target, up=(1.0, 0.0, 0.0))


SCENES: dict[str, Callable[[World, np.random.Generator], tuple[dict[tuple[int, int], str], np.ndarray]]] = {
    "tabletop": _tabletop, "rail-block": _rail_block, "conveyor-stereo": _conveyor}


def render_sample(scenario: str, seed: int, index: int, config: DatasetConfig) -> Sample:
    """Builds image ``index``'s scene of ``scenario`` and renders it with a randomised camera.

    The world (scene, camera pose) draws from the first child of ``SeedSequence([seed, index])``,
    the camera, the lighting, the floor's texture and the sensor noise from the second.
    """
    world_seed, sensor_seed = np.random.SeedSequence([seed, index]).spawn(2)
    rng = np.random.default_rng(sensor_seed)
    with World(int(world_seed.generate_state(1)[0])) as world:
        labels, T_world_camera = SCENES[scenario](world, world.rng)
        floor = 0  # the ground plane is always PyBullet's first body
        apply_texture(world, floor, texture_image(rng, tuple(rng.uniform(0.2, 0.8, 3)), size=256,
                                                  grain_px=float(rng.uniform(1.0, 4.0)), contrast=0.5))
        camera = RGBDCamera(_intrinsics(rng, config), T_world_camera, near=0.05, far=5.0, noise=config.depth_noise,
                            image_noise=ImageNoiseConfig(read_sigma=float(rng.uniform(*config.read_sigma))),
                            lighting=_lighting(rng, config))
        capture = camera.capture(world, rng)
        assert capture.instance_mask is not None and capture.link_mask is not None  # captured with segmentation
        ids, classes = _instance_ids(capture.instance_mask, capture.link_mask, labels)
        assert capture.frame.depth is not None  # an RGB-D camera's frame
        return Sample(capture.frame.color, capture.frame.depth, ids, classes, capture.frame.intrinsics)


def _instance_ids(instance_mask: np.ndarray, link_mask: np.ndarray,
                  labels: dict[tuple[int, int], str]) -> tuple[np.ndarray, dict[int, str]]:
    """(H, W) int32 instance id per pixel (0, 1, ... in the order of their (body, link); -1 on
    scenery) and the class of each id shown."""
    codes = instance_mask.astype(np.int64) * LINKS + (link_mask + 2)
    wanted = np.array([body * LINKS + link + 2 for body, link in labels], dtype=np.int64)
    shown, inverse = np.unique(np.where(np.isin(codes, wanted), codes, -1), return_inverse=True)
    ids = (inverse.reshape(instance_mask.shape) - int(shown[0] == -1)).astype(np.int32)
    classes = {index: labels[divmod(int(code), LINKS)[0], int(code) % LINKS - 2]
               for index, code in enumerate(shown[shown >= 0])}
    return ids, classes


def _intrinsics(rng: np.random.Generator, config: DatasetConfig) -> CameraIntrinsics:
    """A pinhole of random vertical field of view and principal point near the center."""
    base = CameraIntrinsics.from_fov(config.width, config.height, np.radians(rng.uniform(*config.fov_y_deg)))
    K = base.K.copy()
    K[:2, 2] += rng.uniform(-config.principal_jitter_px, config.principal_jitter_px, 2)
    return CameraIntrinsics(K, config.width, config.height)


def _lighting(rng: np.random.Generator, config: DatasetConfig) -> LightingConfig:
    """A light from a random direction above, of random intensity and ambient share."""
    elevation, azimuth = np.radians(rng.uniform(30.0, 88.0)), rng.uniform(-np.pi, np.pi)
    level, ambient = rng.uniform(*config.brightness), rng.uniform(*config.ambient)
    return LightingConfig(direction=(np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                                     np.sin(elevation)), color=(level, level, level), ambient=ambient,
                          diffuse=1.0 - ambient, specular=float(rng.uniform(0.0, 0.3)))


# -- annotations and files ----------------------------------------------------------------------

def find_objects(sample: Sample, classes: tuple[str, ...], min_pixels: int) -> list[Annotation]:
    """Every instance of ``sample`` showing at least ``min_pixels`` pixels, with its tight box."""
    found = []
    for instance, label in sorted(sample.classes.items()):
        mask = sample.instance_mask == instance
        if np.count_nonzero(mask) < min_pixels:
            continue
        rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
        box = (int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)
        found.append(Annotation(classes.index(label), box, mask))
    return found


def yolo_lines(found: list[Annotation], width: int, height: int) -> str:
    """YOLO detection labels: one ``class cx cy w h`` line per object, normalised to [0, 1]."""
    lines = []
    for item in found:
        x0, y0, x1, y1 = item.box
        lines.append(f"{item.class_index} {(x0 + x1) / 2 / width:.6f} {(y0 + y1) / 2 / height:.6f} "
                     f"{(x1 - x0) / width:.6f} {(y1 - y0) / height:.6f}\n")
    return "".join(lines)


def coco_rle(mask: np.ndarray) -> dict:
    """COCO's uncompressed run-length encoding of a (H, W) bool mask: run lengths in column-major
    order, starting with a run of background (0 long when the first pixel is set)."""
    flat = mask.ravel(order="F")
    edges = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    runs = np.diff(np.concatenate([[0], edges, [flat.size]]))
    counts = ([0] if flat[0] else []) + runs.tolist()
    return {"counts": counts, "size": [int(mask.shape[0]), int(mask.shape[1])]}


def export_dataset(scenario: str, images: int, fmt: str, out: Path, seed: int = 0,
                   config: DatasetConfig = DatasetConfig(),
                   step: Callable[[str], None] | None = None) -> dict[str, int]:
    """Renders ``images`` images of ``scenario`` into ``out`` as a YOLO or COCO data set.

    Both formats write ``images/{train,val}/NNNNNN.png`` (RGB) and ``depth/{train,val}/NNNNNN.png``
    (16-bit millimetres, 0 = no reading); YOLO adds ``labels/{train,val}/NNNNNN.txt`` and
    ``data.yaml``, COCO ``annotations/instances_{train,val}.json`` (masks as uncompressed RLE).

    Args:
        scenario: one of :data:`CLASSES`.
        images: how many images (one in ``config.val_every`` goes to ``val``).
        fmt: "yolo" or "coco".
        out: the folder (created; files of the same names are replaced).
        seed: draws every image (see the module docstring).
        config: image size and randomisation ranges.
        step: called after each image with its file name (progress).

    Returns:
        Images and annotations written per split ({"train": ..., "train_objects": ..., ...}).
    """
    classes = CLASSES[scenario]
    coco: dict[str, dict] = {split: {"images": [], "annotations": [], "categories": [
        {"id": k + 1, "name": name, "supercategory": scenario} for k, name in enumerate(classes)]} for split in SPLITS}
    counts = {key: 0 for split in SPLITS for key in (split, f"{split}_objects")}
    for folder in ("images", "depth", "labels" if fmt == "yolo" else "annotations"):
        for split in SPLITS:  # every folder data.yaml names exists, even one left empty
            (out / folder / split).mkdir(parents=True, exist_ok=True)
    for index in range(images):
        split = SPLITS[int(index % config.val_every == 1)]
        name = f"{index:06d}"
        sample = render_sample(scenario, seed, index, config)
        found = find_objects(sample, classes, config.min_pixels)
        write_color(out / "images" / split / f"{name}.png", sample.color)
        write_depth(out / "depth" / split / f"{name}.png", sample.depth, 1000.0)  # millimetres
        if fmt == "yolo":
            atomic_write_text(out / "labels" / split / f"{name}.txt", yolo_lines(found, config.width, config.height))
        else:
            image_id = index + 1
            coco[split]["images"].append({"id": image_id, "file_name": f"{name}.png", "width": config.width,
                                          "height": config.height, "depth_file": f"depth/{split}/{name}.png"})
            for item in found:
                x0, y0, x1, y1 = item.box
                coco[split]["annotations"].append({
                    "id": sum(len(coco[name]["annotations"]) for name in SPLITS) + 1, "image_id": image_id,
                    "category_id": item.class_index + 1, "bbox": [x0, y0, x1 - x0, y1 - y0],
                    "area": int(np.count_nonzero(item.mask)), "iscrowd": 0, "segmentation": coco_rle(item.mask)})
        counts[split] += 1
        counts[f"{split}_objects"] += len(found)
        if step is not None:
            step(f"{split}/{name}.png")
    if fmt == "yolo":
        names = "".join(f"  {k}: {name}\n" for k, name in enumerate(classes))
        atomic_write_text(out / "data.yaml", f"# manipercept dataset export {scenario} --seed {seed}; paths relative "
                                       f"to this file's folder\ntrain: images/train\nval: images/val\n"
                                       f"nc: {len(classes)}\nnames:\n{names}")
    else:
        for split in SPLITS:
            atomic_write_text(out / "annotations" / f"instances_{split}.json", json_text(coco[split], indent=None))
    return counts
