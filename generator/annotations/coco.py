"""COCO records (docs/labels.md, "Where the labels are stored"): images with camera, visible-mask annotations, categories."""

from __future__ import annotations

from pathlib import Path

from generator.library import object_geometry
from generator.config import MAX_OBJECTS, SensorConfig
from generator.labels.annotate import ViewLabels
from generator.geometry.superquadrics import canonical, fit_quality
from generator.library import Library
from generator.recipe import SceneRecipe, View
from generator.io.jsonfile import rounded
from generator.sensors import DEPTH_SENSORS
from generator.sensors.measurement import INFRARED_FILES

MAX_VIEWS_PER_SCENE = 1000
MAX_INSTANCES_PER_VIEW = MAX_OBJECTS + 1  # instance ids run from 1 to MAX_OBJECTS


def image_id(scene_id: int, view_id: int) -> int:
    """Globally unique from the scene index alone (so shards merge without renumbering); never 0."""
    return scene_id * MAX_VIEWS_PER_SCENE + view_id + 1


def annotation_id(image: int, instance_id: int) -> int:
    return image * MAX_INSTANCES_PER_VIEW + instance_id


def image_record(recipe: SceneRecipe, view: View, files: dict[str, str], labels: ViewLabels,
                 exposure_ev: float, view_transform: str, sensor: SensorConfig,
                 infrared_camera: tuple | None = None, render_device: dict | None = None) -> dict:
    """``files``: the view's (``dataset_files.view_files``); ``infrared_camera``: (K, width, height) of
    the rectified infrared pair of a depth sensor that needs one; ``render_device``: what rendered
    it (``RenderDevice.record()``, None for a backend without Cycles)."""
    intr = view.intrinsics
    depth_sensor = DEPTH_SENSORS[sensor.depth.model]
    img = image_id(recipe.scene_id, view.view_id)
    ann_ids = [annotation_id(img, o.visible.instance_id) for o in labels.objects]
    return {
        "id": image_id(recipe.scene_id, view.view_id),
        "file_name": files["rgb"],
        "depth_file": files["depth"],
        "instance_file": files["instance"],
        **({"sensor_depth_file": files["sensor_depth"]} if depth_sensor.measure else {}),
        **({"infrared_files": [files[name] for name in INFRARED_FILES]} if depth_sensor.needs_infrared else {}),
        **({"sensor": _sensor_record(sensor, infrared_camera)} if depth_sensor.measure else {}),
        "width": intr.width,
        "height": intr.height,
        "scene_id": recipe.scene_id,
        "view_id": view.view_id,
        "render_device": render_device,
        "camera": {
            "K": rounded(intr.K),
            "dist": rounded(sensor.rgb.distortion),  # k1 k2 p1 p2 k3 (OpenCV): the image and every label went through it
            "T_cam_from_world": rounded(view.T_cam_from_world),
            "width": intr.width,
            "height": intr.height,
            "exposure_ev": exposure_ev,  # applied to the RGB image only (camera.exposure)
            "view_transform": view_transform,
            # only for a camera read from a calibration file, so other records stay as they were
            **({"calibration": {"file": intr.calibration.file, "model": intr.calibration.model}}
               if getattr(intr, "calibration", None) is not None else {}),
        },
        "difficulty": labels.difficulty,
        "annotation_ids": ann_ids,
        "relation_matrix": labels.relation_matrix.tolist(),
        "occlusion_edges": [
            {"occluder": ann_ids[e.occluder], "occluded": ann_ids[e.occluded], "pixels": e.pixels,
             "depth_diff": round(e.depth_diff, 6)}
            for e in labels.edges
        ],
    }


def _sensor_record(sensor: SensorConfig, infrared_camera: tuple | None) -> dict:
    """The depth sensor of an image: its model, and the camera of its rectified infrared pair if it has one."""
    record = {"depth_model": sensor.depth.model}
    if infrared_camera is not None:
        K, width, height = infrared_camera
        record["infrared"] = {"K": rounded(K), "width": width, "height": height,
                              "baseline_m": sensor.depth.stereo_baseline_m}
    return record


def annotation_records(recipe: SceneRecipe, view: View, labels: ViewLabels, fields: dict[int, dict]) -> list[dict]:
    """The COCO core of each annotated object, then ``fields`` (instance_id -> what the labels of
    ``generator.annotations.ANNOTATION_LABELS`` give it)."""
    category = {inst.instance_id: inst.category_id for inst in recipe.objects}
    img = image_id(recipe.scene_id, view.view_id)
    return [
        {
            "id": annotation_id(img, o.visible.instance_id),
            "image_id": img,
            "category_id": category[o.visible.instance_id],
            "instance_id": o.visible.instance_id,
            "bbox": list(o.visible.bbox),
            "segmentation": o.visible.rle,
            "area": o.visible.area,
            "iscrowd": 0,
            **fields[o.visible.instance_id],
        }
        for o in labels.objects
    ]


def keypoint_schema(library: Library, name: str) -> dict:
    """Category fields: keypoint names, 1-based skeleton, symmetries as keypoint permutations."""
    template = library.template(name)
    names = library.nominal_geometry(name).keypoint_names
    edges = object_geometry.keypoint_skeleton(template, names)
    return {
        "keypoints": names,
        "skeleton": [[names.index(a) + 1, names.index(b) + 1] for a, b in edges],
        "symmetries": library.symmetry_permutations(name),
    }


def superquadric_schema(library: Library, name: str) -> dict:
    """Category fields: canonical parts of the nominal instance and how well they fit its mesh."""
    dims = object_geometry.nominal_dimensions(library.template(name))
    parts = library.superquadrics(name, dims)
    return {"superquadrics": [canonical(p).to_record() for p in parts],
            "superquadric_fit": fit_quality(library.mesh(name, dims), parts)}


def category_record(library: Library, name: str) -> dict:
    template = library.template(name)
    record = {"id": template.category_id, "name": template.name, "supercategory": template.supercategory,
              **keypoint_schema(library, name), **superquadric_schema(library, name)}
    if template.mesh is not None:
        record["model_source"] = template.mesh.file if template.mesh.file.startswith("ycb:") else Path(template.mesh.file).name
        record["model_frame_origin_m"] = library.frame_offset(name)
    return record


def categories(library: Library, class_names: list[str]) -> list[dict]:
    """The config's classes, by category id (``library.resolve`` checks that the ids are unique)."""
    chosen = sorted(class_names, key=lambda name: library.template(name).category_id)
    return [category_record(library, name) for name in chosen]


def dataset(images: list[dict], annotations: list[dict], info: dict, categories: list[dict]) -> dict:
    return {"info": info, "images": images, "annotations": annotations, "categories": categories}
