"""Whole-dataset operations that need no Blender: merging shards and validating a dataset."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
from pycocotools import mask as mask_utils

from generator.config import validate
from generator.errors import ConfigError, DatasetError
from generator.grasps import validate as grasp_files
from generator.io import dataset_files
from generator.io.images import read_depth_exr, read_instance_png, read_rgb_png
from generator.library import resolve
from generator.reader import DatasetReader, is_deformable

BLANK_RGB_SPREAD = 2  # an RGB view whose pixel values span at most this is blank (a failed render)


def _run(shard_dir: Path) -> dict:
    run = dataset_files.read_run(shard_dir)
    if run is None:
        raise DatasetError(f"{shard_dir}: not a binsynth dataset ({dataset_files.RUN} missing or unreadable)")
    return run


def _link_or_copy(files: list[Path], target: Path) -> None:
    """Hard links where the filesystem allows (shards are often on the same disk), else copies."""
    target.mkdir(parents=True)
    for path in files:
        try:
            os.link(path, target / path.name)
        except OSError:
            shutil.copy2(path, target / path.name)


def merge(out: Path, shard_dirs: list[Path]) -> dict:
    """Merge shard outputs of one config into the new directory ``out``; returns {scenes, missing}.
    The merged dataset is staged beside ``out`` and moved into place only when complete."""
    if not shard_dirs:
        raise DatasetError("merge needs at least one shard directory")
    with dataset_files.new_output_dir(out, shard_dirs, what="a shard") as staging:
        return _merge_into(staging, shard_dirs)


def _merge_into(staging: Path, shard_dirs: list[Path]) -> dict:
    from generator import pipeline

    runs = [_run(d) for d in shard_dirs]
    first = runs[0]
    for shard_dir, run in zip(shard_dirs[1:], runs[1:]):
        if run["config"] != first["config"]:
            raise DatasetError(f"{shard_dir}: made with a different config than {shard_dirs[0]}")
        if run["binsynth_version"] != first["binsynth_version"]:
            raise DatasetError(f"{shard_dir}: made by binsynth {run['binsynth_version']}, "
                               f"{shard_dirs[0]} by {first['binsynth_version']}")
    shards = [DatasetReader(d) for d in shard_dirs]
    owner: dict[int, DatasetReader] = {}
    duplicates = []
    for shard in shards:
        for scene_dir in sorted((shard.root / dataset_files.SCENES).glob("[0-9]" * 6)):
            if not (scene_dir / dataset_files.SCENE_RECORD).is_file():
                continue
            scene_id = int(scene_dir.name)
            if scene_id in owner:
                duplicates.append(scene_id)
            owner.setdefault(scene_id, shard)
    if duplicates:
        raise DatasetError(f"scenes {sorted(set(duplicates))[:10]} appear in more than one shard")
    try:
        config = validate(first["config"], str(shard_dirs[0] / dataset_files.RUN))
        library = resolve(config, str(shard_dirs[0] / dataset_files.RUN))
    except ConfigError as exc:
        raise DatasetError(str(exc)) from None
    missing = sorted(set(range(config.dataset.scenes)) - set(owner))
    records = [owner[i].scene(i) for i in sorted(owner)]
    for image in (im for record in records for im in record["images"]):
        owner[image["scene_id"]].image_files(image)  # a record naming a file outside its shard is not merged
    files = {scene_id: owner[scene_id].scene_files(scene_id) for scene_id in sorted(owner)}  # all checked first

    merged_shard = dataset_files.Shard(0, 1)
    # shards may render on different machines (render.device auto): the device when they agree, else
    # each distinct one (images[] says which rendered each view)
    devices = []
    for run in runs:
        if run.get("render_device") is not None and run["render_device"] not in devices:
            devices.append(run["render_device"])
    dataset_files.init_dataset_dir(staging, dataset_files.run_record(
        first["config"], merged_shard, first["binsynth_version"], devices[0] if len(devices) == 1 else devices or None))
    for scene_id, scene_files in files.items():
        _link_or_copy(scene_files, staging / dataset_files.SCENES / dataset_files.scene_dir_name(scene_id))
    shutil.copy2(shards[0].file(dataset_files.CONFIG), staging / dataset_files.CONFIG)
    blender = shards[0].manifest.get("blender_version", "unknown") \
        if shards[0].file(dataset_files.MANIFEST).is_file() else "unknown"
    pipeline.finalize(staging, config, library, records, blender, pipeline.StageTimes(), merged_shard,
                      extra={"merged_from": [str(d) for d in shard_dirs], "missing_scenes": missing})
    return {"scenes": len(owner), "missing": missing}


def validate_dataset(root: Path) -> list[str]:
    """Every problem found (files present and decodable, ids consistent, records agreeing, label
    invariants of docs/labels.md); [] if none. A damaged dataset gives problems, never an exception."""
    aside = dataset_files.set_aside(root)
    if aside is not None and not root.exists():
        return [f"missing: an interrupted --overwrite set it aside as {aside.name}, whole; the next binsynth "
                f"command writing to {root.name} puts it back"]
    dataset = DatasetReader(root)
    problems: list[str] = []
    for name in (dataset_files.MARKER, dataset_files.RUN, dataset_files.CONFIG, dataset_files.MANIFEST, dataset_files.ANNOTATIONS):
        if not (root / name).is_file():
            problems.append(f"{name}: missing")
    try:
        coco = dataset.coco
        images = {im["id"]: im for im in coco["images"]}
        annotations = list(coco["annotations"])
        categories = {c["id"] for c in coco["categories"]}
    except DatasetError as exc:
        return problems + [str(exc)]
    except (KeyError, TypeError) as exc:
        return problems + [f"{dataset_files.ANNOTATIONS}: not a COCO dataset ({type(exc).__name__}: {exc})"]
    for stray in dataset_files.stray_files(root):
        what = "unfinished scene" if stray.name.endswith(dataset_files.PARTIAL_SUFFIX) else "temp file of a writer"
        problems.append(f"{stray.relative_to(root)}: {what} left behind (resume the run, or remove it)")
    if len(images) != len(coco["images"]):
        problems.append("images: duplicate ids")
    ann_ids = [a.get("id") if isinstance(a, dict) else None for a in annotations]
    if not all(type(i) is int for i in ann_ids) or len(set(ann_ids)) != len(ann_ids):  # a dict is unhashable
        problems.append("annotations: duplicate, missing or non-integer ids")
    by_image: dict[int, list] = {}
    for ann in annotations:
        try:
            if ann["image_id"] not in images:
                problems.append(f"annotation {ann['id']}: unknown image_id {ann['image_id']}")
                continue
            if ann["category_id"] not in categories:
                problems.append(f"annotation {ann['id']}: unknown category_id {ann['category_id']}")
            by_image.setdefault(ann["image_id"], []).append(ann)
        except (KeyError, TypeError) as exc:
            problems.append(f"annotation {ann.get('id') if isinstance(ann, dict) else ann!r}: malformed ({exc})")

    scene_ids = set()
    for image in images.values():
        try:
            scene_ids.add(image["scene_id"])
            problems += _check_image(dataset, image, by_image.get(image["id"], []))
        except DatasetError as exc:
            problems.append(f"image {image.get('id')}: {exc}")
        except (KeyError, TypeError, ValueError) as exc:
            problems.append(f"image {image.get('id')}: malformed record ({type(exc).__name__}: {exc})")
    for scene_id in sorted(scene_ids, key=str):
        try:
            problems += _check_scene_record(dataset, scene_id, images, by_image)
            if dataset.deformable_ids(scene_id):  # their settled sheets, checked once: the grasp check reads them
                dataset.object_meshes(scene_id)
            problems += grasp_files.check_scene(dataset, scene_id)
        except DatasetError as exc:
            problems.append(f"scene {scene_id}: {exc}")
        except (KeyError, TypeError, ValueError) as exc:
            problems.append(f"scene {scene_id}: malformed {dataset_files.SCENE_RECORD} ({type(exc).__name__}: {exc})")
    return problems


def _check_scene_record(dataset: DatasetReader, scene_id: int, images: dict, by_image: dict) -> list[str]:
    """The scene record agrees with annotations.json, its poses are finite rigid transforms."""
    record = dataset.scene(scene_id)
    problems = []
    listed = {im["id"]: im for im in record["images"]}
    if listed != {i: im for i, im in images.items() if im["scene_id"] == scene_id}:
        problems.append(f"scene {scene_id}: images differ between {dataset_files.SCENE_RECORD} and {dataset_files.ANNOTATIONS}")
    in_coco = {a["id"]: a for i in listed for a in by_image.get(i, [])}
    if {a["id"]: a for a in record["annotations"]} != in_coco:
        problems.append(f"scene {scene_id}: annotations differ between {dataset_files.SCENE_RECORD} and {dataset_files.ANNOTATIONS}")
    for obj in record["objects"]:
        if is_deformable(obj):
            if obj["T_world_from_object"] is not None:
                problems.append(f"scene {scene_id}: deformable object {obj['instance_id']} has a rigid pose")
            continue
        T = np.asarray(obj["T_world_from_object"], dtype=float)
        if T.shape != (4, 4) or not np.isfinite(T).all() or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-5):
            problems.append(f"scene {scene_id}: object {obj['instance_id']} has no finite rigid pose")
    return problems


def _check_sensor_files(dataset: DatasetReader, image: dict, label: str, shape: tuple[int, int]) -> list[str]:
    """The depth sensor's measurement and infrared views (sensor.depth), where the record names them."""
    problems = []
    try:
        if "sensor_depth_file" in image:
            measured = read_depth_exr(dataset.file(image["sensor_depth_file"]))
            if measured.shape != shape:
                problems.append(f"{label}: sensor depth is not {shape[1]}x{shape[0]}")
            elif not np.isfinite(measured).all() or (measured < 0).any():
                problems.append(f"{label}: sensor depth has negative or non-finite values")
        infrared = image.get("sensor", {}).get("infrared")  # the pair's own (pinhole) camera
        pair_shape = (infrared["height"], infrared["width"]) if infrared else shape
        for name in image.get("infrared_files", []):
            if read_rgb_png(dataset.file(name)).shape[:2] != pair_shape:
                problems.append(f"{label}: infrared view {name} is not {pair_shape[1]}x{pair_shape[0]}")
    except DatasetError as exc:
        problems.append(f"{label}: {exc}")
    return problems


def _check_image(dataset: DatasetReader, image: dict, annotations: list[dict]) -> list[str]:
    label = f"image {image['id']}"
    shape = (image["height"], image["width"])
    rgb_file, depth_file, instance_file = dataset.image_files(image)
    try:
        rgb, depth, instance = read_rgb_png(rgb_file), read_depth_exr(depth_file), read_instance_png(instance_file)
    except DatasetError as exc:
        return [f"{label}: {exc}"]
    problems = []
    if rgb.shape[:2] != shape or depth.shape != shape or instance.shape != shape:
        return [f"{label}: image files are not {shape[1]}x{shape[0]}"]
    if int(rgb.max()) - int(rgb.min()) <= BLANK_RGB_SPREAD:
        problems.append(f"{label}: the RGB image is blank (one colour everywhere)")
    if not np.isfinite(depth).all() or (depth < 0).any():
        problems.append(f"{label}: depth has negative or non-finite values")
    problems += _check_sensor_files(dataset, image, label, shape)
    for ann in annotations:
        where = f"{label} annotation {ann['id']}"
        try:
            visible = mask_utils.decode(ann["segmentation"]).astype(bool)
        except Exception:
            problems.append(f"{where}: segmentation does not decode")
            continue
        if visible.shape != shape or not np.array_equal(visible, instance == ann["instance_id"]):
            problems.append(f"{where}: mask differs from the instance map")
            continue
        if ann["area"] != int(visible.sum()):
            problems.append(f"{where}: area differs from the mask")
        if "amodal_segmentation" in ann:
            amodal = mask_utils.decode(ann["amodal_segmentation"]).astype(bool)
            if (visible & ~amodal).any():
                problems.append(f"{where}: visible mask is not inside the amodal mask")
        if not 0.0 <= ann.get("occlusion", 0.0) <= 1.0:
            problems.append(f"{where}: occlusion outside [0, 1]")
    n = len(image.get("annotation_ids", []))
    matrix = np.asarray(image.get("relation_matrix", []), dtype=int).reshape(n, n) if n else np.zeros((0, 0), int)
    if not np.array_equal(matrix, -matrix.T):
        problems.append(f"{label}: relation matrix is not antisymmetric")
    if sorted(image.get("annotation_ids", [])) != sorted(a["id"] for a in annotations):
        problems.append(f"{label}: annotation_ids differ from its annotations")
    return problems


def deepest_penetration(meshes: list) -> tuple[float, int, int]:
    """(depth in m, i, j): the deepest vertex of mesh i inside mesh j, over every pair whose bounding
    boxes overlap (0, -1, -1 when none do). Measured on the meshes, not on the collision shapes
    Bullet used, so a pile that looks interpenetrated in a render shows here."""
    deepest = (0.0, -1, -1)
    for i, a in enumerate(meshes):
        for j, other in enumerate(meshes):
            if i != j and (a.bounds[0] < other.bounds[1]).all() and (other.bounds[0] < a.bounds[1]).all():
                depth = float(other.nearest.signed_distance(a.vertices).max())  # > 0 inside ``other``
                if depth > deepest[0]:
                    deepest = (depth, i, j)
    return deepest
