"""MetaGraspNet export of a finished dataset: the per-view files their readers open
(``Scripts/visualize_2d.py``, ``Scripts/colored_pcl.py``, the layout-weighted evaluator).

Per scene ``scene<S>/`` (S = binsynth scene id) and view V (= binsynth view id, from 0 as in
their synthetic set):

- ``<V>_rgb.png``: 8-bit sRGB;
- ``<V>.npz``: ``depth`` float32 centimetres, planar z, NaN = no hit (the render's ground truth, or
  with ``depth="sensor"`` the simulated sensor's depth, as their real-world scenes hold); ``instances_objects`` object
  id per pixel (uint16, 0 = none); ``instances_semantic`` category id per pixel (uint16, 0 =
  none); ``occlusion`` float32 per pixel, the occlusion rate p of the object seen there (0 on
  background); ``occlusion_objects`` uint8 (N, H, W), the amodal mask of object id k + 1 in
  slice k, N the largest object id of the scene;
- ``<V>_order.json``: dict keyed by every object id 1..N: ``id``, ``occlusion``, ``children``,
  ``parents`` (``id``, ``edge_size`` float pixels, ``depth_diff`` cm), ``total_covered_edge`` (sum of
  the children's edge sizes) and ``layer``; a top object has the parent ``{"id": 0, ...}``; an object
  the view does not annotate (too few or no visible pixels) has no links, layer 3 and the
  occlusion rate of its masks (``unlisted_occlusion``);
- ``<V>_order.csv``: N x N, -1 at [child - 1, parent - 1], else 0 (numpy's default text format);
- ``<V>_camera_params.json``: the keys of their simulated sample (``camera_params``), and ``cx cy``;
- ``<V>_scene.hdf5``: ``camera/poses_relative_to_world`` (4x4, cm), ``objects/object_id``,
  ``objects/categories``, ``objects/poses_relative_to_camera`` (N x 4 x 4, cm, origin at the
  centre of mass; all NaN for a deformable item, which has no rigid pose), ``objects/bbox_loose``
  (COCO ``[x, y, w, h]`` of the amodal mask), ``keypts/com`` and ``keypts/byhand``
  (``keypts_relative_to_camera`` rows ``[index, x, y, z]`` cm in the OpenCV camera frame,
  ``object_id``; a deformable's com is its sheet's, its byhand keypoints those on its settled
  sheet; byhand also
  ``occluded_keypts_relative_to_camera`` and ``occluded_object_id``); with grasp labels also
  ``non_colliding_grasps/`` and ``colliding_grasps/`` ``suctioncup`` and ``paralleljaw`` (see
  ``grasp_datasets``).

Object ids are binsynth's instance ids (1-based, stable within a scene). Category ids are binsynth's
or, with ``category_ids="metagraspnet"``, theirs (``metagraspnet_ids``). ``annotations.json`` is
binsynth's COCO file with ``file_name`` pointing at ``scene<S>/<V>_rgb.png``; its annotations
carry ``layer`` and ``occlusion``, which MetaGraspNet's evaluator reads. ``export_info.json``
records which depth the npz files hold and which category ids the files use.
"""

from __future__ import annotations

import io
import json
import math
import zipfile
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import trimesh
from pycocotools import mask as mask_utils

from generator.errors import DatasetError
from generator.exports.common import depth_note, export_into_new_dir
from generator.exports.metagraspnet_ids import metagraspnet_id
from generator.exports.undistort import undistortion_for
from generator.geometry.raster import cull_back_faces, rasterize_depth
from generator.io import atomic, dataset_files
from generator.labels.deformed import centre_of_mass
from generator.io.images import read_depth_exr, read_instance_png, read_rgb_png, write_rgb_png
from generator.reader import DatasetReader, ImageCamera

CM_PER_M = 100.0
EXPORT_RECORD = "export_info.json"
CATEGORY_IDS = ("binsynth", "metagraspnet")
FRANKA_CONTACT_DEPTH_M = 0.1121  # their colored_pcl.py: the Franka hand's origin to the finger pads' middle
# Their suction_gripper.ply (create_easy_suctioncup of their dataset code): an 11.21 cm shaft from the
# pose's origin along +z, then a 1.5 cm cup whose rim lies 12.71 cm out; the rim sits on the contact.
SUCTION_CONTACT_DEPTH_M = 0.1271
UNLISTED_LAYER = 3  # a layer their evaluator ignores: an object the view does not annotate
SEMANTIC_MAX = np.iinfo(np.uint16).max  # instances_semantic is uint16
ZIP_TIME = (1980, 1, 1, 0, 0, 0)  # fixed member times: the same dataset gives the same bytes


def scene_dir_name(scene_id: int) -> str:
    return f"scene{scene_id}"


def _npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """np.load-able compressed archive, written with fixed member times (np.savez stamps the clock)."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, array in arrays.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, np.ascontiguousarray(array), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            archive.writestr(info, member.getvalue())
    atomic.write_bytes(path, buffer.getvalue())


def _hdf5(path: Path, datasets: dict[str, np.ndarray]) -> None:
    """One file of datasets named by their group path; no modification times, so bytes repeat."""
    def write(temp: str) -> None:
        with h5py.File(temp, "w") as f:
            for name, data in datasets.items():
                f.create_dataset(name, data=data, track_times=False)

    atomic.write_via_temp(path, write)


def _link(other: int, edge: dict) -> dict:
    return {"id": other, "edge_size": float(edge["edge_size"]),
            "depth_diff": round(edge["depth_diff"] * CM_PER_M, 6)}


def order_record(objects: list[dict], unlisted: dict[int, float] | None = None) -> dict:
    """MetaGraspNet's order dict from a binsynth order record's objects and ``unlisted`` (object id ->
    occlusion rate of each object the record leaves out), keyed by every id in increasing order, as
    their sample lists them."""
    result = {}
    for obj in objects:
        parents = [_link(p["id"], p) for p in obj["parents"]] or [{"id": 0, "edge_size": 0.0, "depth_diff": 0.0}]
        children = [_link(c["id"], c) for c in obj["children"]]
        result[obj["id"]] = {
            "id": obj["id"], "occlusion": obj["occlusion"], "children": children, "parents": parents,
            "total_covered_edge": sum(c["edge_size"] for c in children), "layer": obj["layer"]}
    for i, rate in (unlisted or {}).items():
        result[i] = {"id": i, "occlusion": rate, "children": [], "parents": [], "total_covered_edge": 0,
                     "layer": UNLISTED_LAYER}
    return {str(i): result[i] for i in sorted(result)}


def unlisted_occlusion(listed: set[int], ids: list[int], instances: np.ndarray, amodal: np.ndarray) -> dict[int, float]:
    """Object id -> occlusion rate 1 - visible / amodal pixels of each object of ``ids`` not in
    ``listed`` (binsynth's definition, docs/labels.md); 1 for an object with no visible pixel."""
    rates = {}
    for i in ids:
        if i not in listed:
            seen, whole = int(np.sum(instances == i)), int(amodal[i - 1].sum())
            rates[i] = round(1.0 - seen / whole, 6) if seen and whole else 1.0
    return rates


def relation_csv(objects: list[dict], size: int) -> str:
    matrix = np.zeros((size, size))
    for obj in objects:
        for parent in obj["parents"]:
            matrix[obj["id"] - 1, parent["id"] - 1] = -1
    buffer = io.StringIO()
    np.savetxt(buffer, matrix, delimiter=",")
    return buffer.getvalue()


def _cm_poses(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    poses = np.tile(np.eye(4), (len(R), 1, 1))
    poses[:, :3, :3], poses[:, :3, 3] = R, t * CM_PER_M
    return poses


def grasp_datasets(grasps: dict, T: np.ndarray) -> dict[str, np.ndarray]:
    """``non_colliding_grasps/...`` and ``colliding_grasps/...`` of a view from the scene's grasp file
    (``grasps.json``): the kept grasps (reachable and collision-free) and the rejected ones, each in
    scene order, in the camera frame, lengths in cm.

    Their frames have columns (closing axis or tangent, third, approach); binsynth's are (approach,
    closing axis or tangent, third), the same axes cyclically moved. A contact pose sits at the
    contact: the suction contact, or the jaw's contact on the -closing side (the first of binsynth's
    two). The Franka pose lies FRANKA_CONTACT_DEPTH_M behind binsynth's jaw origin (the middle between
    the pads) along the approach, the suction pose SUCTION_CONTACT_DEPTH_M behind the contact.
    binsynth simulates no grasp and computes no wrench score for the jaw: ``score_simulation`` and
    ``score_wrench`` are NaN. The rejected grasps also carry ``reachable`` and ``blocked_by`` (per
    grasp the JSON text of what the gripper hit: instance ids, "bin", "table"; ``null`` where the
    grasp was not reachable and so not checked)."""
    out = {}
    for kind, group in (("suction", "suctioncup"), ("parallel_jaw", "paralleljaw")):
        for selected, kept in (("non_colliding_grasps", True), ("colliding_grasps", False)):
            rows = [row for row in grasps[kind] if row["kept"] == kept]
            base = f"{selected}/{group}/"
            out.update({base + name: data for name, data in _grasp_rows(kind, rows, T).items()})
            if not kept:
                out[base + "reachable"] = np.array([row["reachable"] for row in rows], bool)
                out[base + "blocked_by"] = np.array([json.dumps(row["blocked_by"]) for row in rows],
                                                    dtype=h5py.string_dtype())
    return out


def _grasp_rows(kind: str, rows: list[dict], T: np.ndarray) -> dict[str, np.ndarray]:
    """One group's datasets (see ``grasp_datasets``)."""
    R = T[:3, :3] @ np.array([row["R"] for row in rows]).reshape(-1, 3, 3)
    R = R[:, :, [1, 2, 0]]
    to_camera = lambda points: np.array(points).reshape(-1, 3) @ T[:3, :3].T + T[:3, 3]
    t = to_camera([row["position"] for row in rows])
    out = {"object_id": np.array([row["instance_id"] for row in rows], np.int64),
           "score_analytical": np.array([row["score"] for row in rows], float),
           "score_simulation": np.full(len(rows), np.nan)}
    if kind == "suction":
        out["contact_poses_relative_to_camera"] = _cm_poses(R, t)
        out["suction_poses_relative_to_camera"] = _cm_poses(R, t - SUCTION_CONTACT_DEPTH_M * R[:, :, 2])
        return out
    width = np.array([row["width_m"] for row in rows])
    out["contact_width"] = width * CM_PER_M
    out["contact_poses_relative_to_camera"] = _cm_poses(R, to_camera([row["contacts"][0] for row in rows]))
    out["franka_poses_relative_to_camera"] = _cm_poses(R, t - FRANKA_CONTACT_DEPTH_M * R[:, :, 2])
    out["score_wrench"] = np.full(len(rows), np.nan)
    return out


def _cm_pose(T: np.ndarray) -> np.ndarray:
    scaled = np.array(T, float)
    scaled[:3, 3] *= CM_PER_M
    return scaled


def export_metagraspnet(root: Path, out: Path, depth: str = "ground_truth", category_ids: str = "binsynth") -> dict:
    """Write the MetaGraspNet layout of the dataset at ``root`` into the new directory ``out`` (it
    appears only when complete), the npz ``depth`` from ``depth`` (see ``common.depth_files``), the
    category ids binsynth's or, with ``category_ids="metagraspnet"``, theirs; returns counts."""
    if category_ids not in CATEGORY_IDS:
        raise DatasetError(f"category ids must be one of {', '.join(CATEGORY_IDS)}, not {category_ids!r}")
    return export_into_new_dir(root, out, depth, lambda *args: _write(*args, category_ids))


def _write(dataset: DatasetReader, out: Path, depths: dict[int, Path], source: str, category_ids: str) -> dict:
    _check_image_ids(dataset)  # every output name is built from these: before anything is written
    table = category_table(dataset, category_ids)
    for scene_id in dataset.scene_ids():
        _write_scene(dataset, scene_id, out / scene_dir_name(scene_id), depths, table)
    atomic.write_json(out / "annotations.json", {
        **dataset.coco, "images": [_moved_image(im) for im in dataset.images],
        "annotations": [{**a, "category_id": table[a["category_id"]]} for a in dataset.annotations],
        "categories": [{**c, "id": table[c["id"]], "binsynth_category_id": c["id"]}
                       for c in dataset.coco["categories"]]})
    last = dataset.images[-1] if dataset.images else None
    undistortion = last and undistortion_for(last["camera"], last["width"], last["height"],
                                             dataset.root / dataset_files.ANNOTATIONS)
    atomic.write_json(out / EXPORT_RECORD, {
        "format": "MetaGraspNet", "depth_source": source, "depth_source_note": depth_note(dataset.config, source),
        "category_ids": category_ids,
        "categories": {c["name"]: table[c["id"]] for c in sorted(dataset.coco["categories"], key=lambda c: c["id"])},
        "units": {"depth": "cm, planar z, NaN = no hit", "lengths": "cm"},
        "lens": {**undistortion.record, "not_undistorted": "annotations.json, order files and occlusion rates: "
                 "binsynth's, of the distorted image"} if undistortion else "pinhole: the dataset has no lens distortion"})
    return {"scenes": len(dataset.scene_ids()), "images": len(dataset.images)}


def _check_image_ids(dataset: DatasetReader) -> None:
    """The scene and view ids of every image record are whole numbers >= 0 (a path-like one would
    name a file outside the export)."""
    for k, image in enumerate(dataset.images):
        for key in ("scene_id", "view_id"):
            value = image.get(key)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise DatasetError(f"{dataset.root / dataset_files.ANNOTATIONS}: images[{k}].{key}: "
                                   f"expected a whole number >= 0, not {value!r}")


def category_table(dataset: DatasetReader, category_ids: str) -> dict[int, int]:
    """binsynth category id -> the id the export writes (``metagraspnet_ids`` for theirs)."""
    categories = dataset.coco["categories"]
    if category_ids == "binsynth":
        return {c["id"]: c["id"] for c in categories}
    table = {c["id"]: metagraspnet_id(c["name"], c["id"]) for c in categories}
    for c in categories:
        if table[c["id"]] > SEMANTIC_MAX:
            raise DatasetError(f"{dataset.root / dataset_files.ANNOTATIONS}: categories: class {c['name']} would get "
                               f"the id {table[c['id']]}, more than instances_semantic (uint16) holds")
    return table


def _moved_image(image: dict) -> dict:
    """An image record as the export's annotations.json holds it: its RGB file the exported one."""
    moved = {k: v for k, v in image.items() if k not in ("depth_file", "instance_file", "sensor_depth_file")}
    moved["file_name"] = f"{scene_dir_name(image['scene_id'])}/{image['view_id']}_rgb.png"
    return moved


@dataclass(frozen=True)
class _Scene:
    """What every view of a scene draws on: its kept objects (ids sorted), their category ids (as
    the export writes them), poses, meshes and keypoints (object frame), and its grasp file (None
    without grasp labels)."""

    ids: list[int]
    categories: np.ndarray  # object id -> category id, 0 for none
    poses: dict[int, np.ndarray]
    meshes: dict[int, trimesh.Trimesh]
    keypoints: dict[int, np.ndarray]
    grasps: dict | None
    deformable: set[int]  # their poses are the world frame's (their meshes and keypoints in world coordinates)


def _scene(dataset: DatasetReader, scene_id: int, table: dict[int, int]) -> _Scene:
    objects, poses = dataset.objects(scene_id), dataset.poses(scene_id)
    ids = sorted(poses)
    meshes = dataset.object_meshes(scene_id)
    categories = np.zeros(max(ids, default=0) + 1, np.uint16)
    for i in ids:
        categories[i] = table[objects[i]["category_id"]]
    return _Scene(ids, categories, poses, {i: meshes[i] for i in ids}, dataset.keypoints(scene_id, meshes),
                  dataset.scene_grasps(scene_id), dataset.deformable_ids(scene_id))


def camera_params(camera: ImageCamera, config) -> dict:
    """``<V>_camera_params.json`` with the keys of their simulated sample (Isaac Sim's camera: fields of
    view in radians, focal length and apertures in mm, clipping range in cm), exact for the pinhole
    K: their fx = width / 2 / tan(horizontal_fov / 2) holds. The aperture is the config's sensor width;
    ``cx``, ``cy`` are added (their viewer assumes the image centre)."""
    K, w, h = camera.K, camera.width, camera.height
    fx, fy = float(K[0, 0]), float(K[1, 1])
    aperture = float(config.camera.sensor_width_mm)
    focal = fx * aperture / w
    return {"clipping_range": [config.camera.clip_start_m * CM_PER_M, config.camera.clip_end_m * CM_PER_M],
            "cx": float(K[0, 2]), "cy": float(K[1, 2]), "focal_length": focal, "fx": fx, "fy": fy,
            "horizontal_aperture": aperture, "horizontal_fov": 2 * math.atan(w / 2 / fx),
            "resolution": {"height": h, "width": w}, "vertical_aperture": focal * h / fy,
            "vertical_fov": 2 * math.atan(h / 2 / fy)}


def _write_scene(dataset: DatasetReader, scene_id: int, scene_dir: Path, depths: dict[int, Path],
                 table: dict[int, int]) -> None:
    scene = _scene(dataset, scene_id, table)
    size = len(scene.categories) - 1  # the largest object id
    scene_dir.mkdir()
    for image in dataset.scene_images(scene_id):
        view, camera = image["view_id"], dataset.camera(image)
        rgb_file, _, instance_file = dataset.image_files(image)
        rgb = read_rgb_png(rgb_file)
        depth = read_depth_exr(depths[image["id"]])
        instances = read_instance_png(instance_file).astype(np.uint16)
        for path, shape in ((instance_file, instances.shape), (depths[image["id"]], depth.shape)):
            if shape != (camera.height, camera.width):
                raise DatasetError(f"{path}: image size differs from its record ({camera.width}x{camera.height})")
        undistortion = undistortion_for(image["camera"], camera.width, camera.height,
                                        dataset.root / dataset_files.ANNOTATIONS)
        if undistortion:  # their format has no distortion: the pinhole of K (docs/exports.md, "Lens distortion")
            rgb, depth, instances = undistortion.colour(rgb), undistortion.labels(depth), undistortion.labels(instances)
        write_rgb_png(scene_dir / f"{view}_rgb.png", rgb)
        order = dataset.order_objects(image)
        annotations = {a["instance_id"]: a for a in dataset.annotations_by_image.get(image["id"], [])}
        # with a lens every amodal mask is the object rasterised at K: the annotations' are of the distorted image
        amodal = _amodal_masks(scene, camera, instances, {} if undistortion else annotations)
        unlisted = unlisted_occlusion({o["id"] for o in order}, scene.ids, instances, amodal)
        _npz(scene_dir / f"{view}.npz", _view_arrays(scene, depth, instances, amodal, order, unlisted))
        atomic.write_json(scene_dir / f"{view}_order.json", order_record(order, unlisted))
        atomic.write_text(scene_dir / f"{view}_order.csv", relation_csv(order, size))
        atomic.write_json(scene_dir / f"{view}_camera_params.json", camera_params(camera, dataset.config))
        _hdf5(scene_dir / f"{view}_scene.hdf5", _view_datasets(scene, camera, annotations, amodal))


def _amodal_masks(scene: _Scene, camera: ImageCamera, instances: np.ndarray,
                  annotations: dict[int, dict]) -> np.ndarray:
    """uint8 (N, H, W): slice k the amodal mask of object id k + 1."""
    K, T, w, h = camera.K, camera.T_cam_from_world, camera.width, camera.height
    amodal = np.zeros((len(scene.categories) - 1, h, w), np.uint8)
    for i in scene.ids:
        if i in annotations:
            amodal[i - 1] = mask_utils.decode(annotations[i]["amodal_segmentation"])
        else:  # not annotated here: the object alone, rasterised, plus what the render gave it
            cam_from_object = T @ scene.poses[i]
            cam = scene.meshes[i].vertices @ cam_from_object[:3, :3].T + cam_from_object[:3, 3]
            alone = rasterize_depth(cam, scene.meshes[i].faces, K, w, h, cull_back_faces=cull_back_faces(scene.meshes[i]))
            amodal[i - 1] = np.isfinite(alone) | (instances == i)
    return amodal


def _view_arrays(scene: _Scene, depth: np.ndarray, instances: np.ndarray, amodal: np.ndarray, order: list[dict],
                 unlisted: dict[int, float]) -> dict[str, np.ndarray]:
    """The view's npz arrays."""
    rate = np.zeros(len(scene.categories), np.float32)
    for i, p in [*unlisted.items(), *((obj["id"], obj["occlusion"]) for obj in order)]:
        rate[i] = p
    return {
        "depth": np.where(depth > 0, depth * CM_PER_M, np.nan).astype(np.float32),
        "instances_objects": instances,
        "instances_semantic": scene.categories[instances],
        "occlusion": rate[instances],
        "occlusion_objects": amodal,
    }


def loose_boxes(amodal: np.ndarray, ids: list[int]) -> np.ndarray:
    """COCO ``[x, y, w, h]`` of each object's amodal mask in the image (their ``bbox_loose``: the
    whole object, occluded parts included); zeros for an object outside the image."""
    masks = np.asfortranarray(np.moveaxis(amodal[[i - 1 for i in ids]], 0, -1))
    return mask_utils.toBbox(mask_utils.encode(masks)).reshape(-1, 4) if ids else np.zeros((0, 4))


def _view_datasets(scene: _Scene, camera: ImageCamera, annotations: dict[int, dict],
                   amodal: np.ndarray) -> dict[str, np.ndarray]:
    """The view's hdf5 datasets: camera and object poses, boxes, keypoints, grasps."""
    T, ids = camera.T_cam_from_world, scene.ids
    cam_poses = {i: _cm_pose(T @ scene.poses[i]) for i in ids}
    com = np.array([[0.0, *(cam_poses[i][:3, :3] @ centre_of_mass(scene.meshes[i]) * CM_PER_M + cam_poses[i][:3, 3]
                            if i in scene.deformable else cam_poses[i][:3, 3])] for i in ids]).reshape(-1, 4)
    seen, hidden = [], []  # (object id, [index, x, y, z]) for keypoints shown / not shown
    for i in sorted(annotations):
        points = scene.keypoints[i] @ cam_poses[i][:3, :3].T * CM_PER_M + cam_poses[i][:3, 3]
        flags = annotations[i]["keypoints"][2::3]
        for k, (point, flag) in enumerate(zip(points, flags)):
            (seen if flag == 2 else hidden).append((i, [float(k), *point]))
    return {
        "camera/poses_relative_to_world": _cm_pose(np.linalg.inv(T)),
        "objects/object_id": np.array(ids, np.int64),
        "objects/categories": scene.categories[ids].astype(np.int64),
        "objects/poses_relative_to_camera": np.array([np.full((4, 4), np.nan) if i in scene.deformable else cam_poses[i]
                                                      for i in ids]).reshape(-1, 4, 4),
        "objects/bbox_loose": loose_boxes(amodal, ids),
        "keypts/com/keypts_relative_to_camera": com,
        "keypts/com/object_id": np.array(ids, np.int64),
        "keypts/byhand/keypts_relative_to_camera": np.array([p for _, p in seen]).reshape(-1, 4),
        "keypts/byhand/object_id": np.array([i for i, _ in seen], np.int64),
        "keypts/byhand/occluded_keypts_relative_to_camera": np.array([p for _, p in hidden]).reshape(-1, 4),
        "keypts/byhand/occluded_object_id": np.array([i for i, _ in hidden], np.int64),
        **(grasp_datasets(scene.grasps, T) if scene.grasps else {}),
    }
