"""BOP export of a finished dataset (https://bop.felk.cvut.cz format, 'train_pbr'-like split).

Conventions are BOP's (docs/bop_datasets_format.md of the BOP toolkit):

- Models are ASCII PLY in millimetres with vertex normals, vertex colours and, when the mesh file
  has a colour texture, per-vertex texture coordinates and the texture; the model origin is
  the centre of the model's 3D bounding box, so every pose is shifted from binsynth's object frame
  (origin at the centre of mass) by that centre. ``models_info.json`` keeps where the centre of mass
  lies in the model frame (``binsynth_centre_of_mass``).
- ``diameter`` is the largest distance between two model vertices; ``bbox_obj``/``bbox_visib`` are
  ``[x, y, max - min, max - min]`` on pixel indices, ``[-1, -1, -1, -1]`` without a visible pixel.
- ``train_pbr`` colour images are JPG; each scene has ``scene_gt_coco.json``; the dataset has
  ``dataset_info.json`` stating frames, units, the object ids and which depth fills ``depth/``
  (``depth_source``: the ground truth, or the simulated sensor's depth as a real BOP set holds).

A class whose every instance has the same shape (a mesh class at fixed scale, such as the YCB
set) is one BOP model with ``obj_id = category_id``. Procedural (or rescaled) instances each have
their own dimensions, so each is its own model: ``obj_id = 1_000_000 + scene_id * 1000 + instance_id``.
Units follow BOP: millimetres for translations and models, depth PNGs in units of ``depth_scale`` mm.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import trimesh
from scipy.spatial import ConvexHull
from scipy.spatial.distance import pdist

from generator.errors import DatasetError
from generator.exports.common import depth_note, export_into_new_dir
from generator.exports.undistort import undistortion_for
from generator.geometry.meshes import appearance
from generator.geometry.raster import rasterize_depth
from generator.io import atomic, dataset_files
from generator.io.images import encode_png, read_depth_exr, read_rgb_png, write_rgb_png
from generator.library import object_geometry
from generator.library.templates import ObjectTemplate
from generator.reader import DatasetReader, ImageCamera

DEPTH_SCALE_MM = 0.1  # uint16 depth in 0.1 mm: up to 6.5 m
SPLIT = "train_pbr"
JPG_QUALITY = 95  # the BOP toolkit's default for JPG images
COCO_IGNORE_VISIB_FRACT = 0.1  # the toolkit's calc_gt_coco marks ground truth under this as 'ignore'
EMPTY_BBOX = [-1, -1, -1, -1]
VISIB_DELTA_MM = 15.0  # calc_gt_info's and calc_gt_masks' delta, and the VSD delta the toolkit uses for most sets
BOP_TARGET_VISIB_FRACT = 0.1  # enumerate_test_targets' min_visib_fract
TARGETS_FILE = "test_targets_bop19.json"  # the targets file the toolkit's evaluators read by default
DATASET_NAME = "binsynth"  # the name the toolkit's tables need an entry for (docs/exports.md)
EVAL_EDGE_FRACTION = 0.1  # models_eval: no edge longer than a tenth of the diameter ...
EVAL_MAX_SUBDIVISIONS = 10  # ... reached in at most 10 halvings (a 1000x longer edge)

PER_INSTANCE_BASE = 1_000_000
DEFORMABLES_NOTE = ("deformable items (polybags, pouches, cloth) have no rigid model or 6D pose: they are left out of "
                    "models/, scene_gt.json, scene_gt_info.json, scene_gt_coco.json, the masks and the targets; their "
                    "pixels stay in depth/ and rgb/, so they occlude the rigid objects' mask_visib and visib_fract "
                    "in the toolkit's visibility test (within its 15 mm delta a sheet lying on an object hides "
                    "nothing of it); their masks, keypoints and settled sheets are in the dataset "
                    "(annotations.json, scenes/*/deformed_*.ply)")


def bop_object_id(template: ObjectTemplate, category_id: int, scene_id: int, instance_id: int) -> int:
    if template.mesh is not None and template.scale_range()[0] == template.scale_range()[1]:
        return category_id
    return PER_INSTANCE_BASE + scene_id * 1000 + instance_id


def _png(path: Path, image: np.ndarray) -> None:
    atomic.write_bytes(path, encode_png(image))


def _jpg(path: Path, rgb: np.ndarray) -> None:
    ok, data = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, JPG_QUALITY])
    if not ok:
        raise RuntimeError("JPG encoding failed")
    atomic.write_bytes(path, data.tobytes())


def _linear_to_srgb8(color) -> np.ndarray:
    c = np.clip(np.asarray(color, float)[:3], 0, 1)
    srgb = np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)
    return np.round(srgb * 255).astype(np.uint8)


def _vertex_colors(mesh, found, base_color_linear) -> np.ndarray:
    """Per-vertex sRGB 8-bit colours: the mesh file's own corner colours averaged per vertex when it
    has them, else the material's base colour."""
    if found is not None and found.corner_colors is not None:
        sums = np.zeros((len(mesh.vertices), 3))
        counts = np.zeros(len(mesh.vertices))
        np.add.at(sums, mesh.faces.reshape(-1), found.corner_colors[..., :3].reshape(-1, 3))
        np.add.at(counts, mesh.faces.reshape(-1), 1)
        return np.round(np.clip(sums / np.maximum(counts, 1)[:, None], 0, 1) * 255).astype(np.uint8)
    return np.tile(_linear_to_srgb8(base_color_linear), (len(mesh.vertices), 1))


def bbox_centre(mesh) -> np.ndarray:
    """The BOP model origin in binsynth's object frame (metres)."""
    lo, hi = mesh.bounds
    return (lo + hi) / 2.0


def _model(mesh, origin: np.ndarray, base_color_linear, texture_name: str) -> tuple[bytes, np.ndarray, np.ndarray | None]:
    """ASCII PLY bytes of the model (mm, origin at ``origin``: the bounding-box centre of the object's
    mesh), its vertices as written, and its colour texture (RGB, first row at the top) when the mesh
    file has one. ``mesh`` is what binsynth draws: a YCB download's textured scan where the class has one.

    BOP's renderers take one texture coordinate per vertex, so a textured model has a vertex for
    every distinct (vertex, uv) pair: vertices split along texture seams, keeping their normals."""
    found = appearance(mesh)
    vertices = np.round((mesh.vertices - origin) * 1000.0, 6)
    normals = np.round(mesh.vertex_normals, 6)  # trimesh weights face normals by their corner angles, as MeshLab
    colors = _vertex_colors(mesh, found, base_color_linear)
    faces, columns, texture = mesh.faces, [vertices, normals, colors], None
    textured = found is not None and found.textured and found.base_color_texture is not None
    if textured:
        corners = np.column_stack([faces.reshape(-1), found.corner_uvs.reshape(-1, 2)])
        pairs, inverse = np.unique(corners, axis=0, return_inverse=True)
        source = pairs[:, 0].astype(np.int64)
        vertices, faces = vertices[source], inverse.reshape(-1, 3)
        columns = [vertices, normals[source], colors[source], np.round(pairs[:, 1:], 6)]
        texture = np.ascontiguousarray(found.base_color_texture[..., :3])
    names = ("x", "y", "z", "nx", "ny", "nz", "red", "green", "blue", *(("texture_u", "texture_v") if textured else ()))
    ply = _ply(columns, faces, names, ["%.6f"] * 6 + ["%d"] * 3 + ["%.6f"] * (2 if textured else 0),
               "binsynth model: millimetres, origin at the centre of the 3D bounding box",
               *([f"TextureFile {texture_name}"] if textured else []))
    return ply, vertices, texture


def _ply(columns: list[np.ndarray], faces: np.ndarray, names, formats: list[str], *comments: str) -> bytes:
    """ASCII PLY of triangles with the vertex properties ``names`` (colours uchar, the rest float)."""
    kinds = {"red": "uchar", "green": "uchar", "blue": "uchar"}
    header = "\n".join([
        "ply", "format ascii 1.0", *(f"comment {c}" for c in comments),
        f"element vertex {len(columns[0])}", *(f"property {kinds.get(n, 'float')} {n}" for n in names),
        f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header", ""])
    body = io.StringIO()
    np.savetxt(body, np.hstack(columns), fmt=formats)
    np.savetxt(body, np.hstack([np.full((len(faces), 1), 3), faces]), fmt="%d")
    return (header + body.getvalue()).encode("ascii")


def diameter(points: np.ndarray) -> float:
    """Largest distance between two points: it is reached between vertices of their convex hull."""
    hull = points[ConvexHull(points).vertices]
    return float(pdist(hull).max())


def _symmetries(template, centre_mm: np.ndarray) -> dict:
    """BOP symmetry fields about the model origin: binsynth's symmetries turn about axes through
    the centre of mass, which lies at ``-centre_mm`` in the model frame."""
    result = {"symmetries_discrete": [], "symmetries_continuous": []}
    for sym in object_geometry.symmetries(template).values():
        axis = (np.asarray(sym.axis, float) / np.linalg.norm(sym.axis)).tolist()
        if sym.angle_deg is None:
            result["symmetries_continuous"].append({"axis": axis, "offset": np.round(-centre_mm, 6).tolist()})
        else:
            T = np.eye(4)
            T[:3, :3] = object_geometry.rotation_about(axis, sym.angle_deg)
            T[:3, 3] = T[:3, :3] @ centre_mm - centre_mm
            result["symmetries_discrete"].append(np.round(T, 9).reshape(-1).tolist())
    return {key: value for key, value in result.items() if value}


def _bbox(mask: np.ndarray, dx: int = 0, dy: int = 0) -> list[int]:
    """BOP's box: top-left corner and max - min of the pixel indices (one less than the pixel count)."""
    ys, xs = np.nonzero(mask)
    return [int(xs.min()) - dx, int(ys.min()) - dy, int(xs.max() - xs.min()), int(ys.max() - ys.min())]


def _coco_bbox(mask: np.ndarray) -> list[int]:
    """COCO's box (the toolkit's scene_gt_coco): width and height count pixels."""
    ys, xs = np.nonzero(mask)
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)]


def _uncompressed_rle(mask: np.ndarray) -> dict:
    """COCO RLE with a list of run lengths (column-major, starting with a run of zeros), as the
    toolkit writes scene_gt_coco.json."""
    flat = mask.ravel(order="F").astype(np.int8)
    changes = np.flatnonzero(np.diff(flat)) + 1
    edges = np.concatenate([[0], changes, [flat.size]])
    counts = np.diff(edges).tolist()
    if flat.size and flat[0]:
        counts = [0] + counts
    return {"counts": counts, "size": [int(mask.shape[0]), int(mask.shape[1])]}


DATASET_INFO = {
    "name": "binsynth",
    "split": SPLIT,
    "format": "BOP scenewise",
    "units": {"models": "mm", "translations": "mm", "depth": "depth PNG value x depth_scale = mm, 0 = no hit"},
    "model_frame": "origin at the centre of the model's 3D bounding box; axes those of binsynth's object frame; "
                   "the centre of mass (binsynth's object origin) lies at models_info binsynth_centre_of_mass",
    "camera_frame": "OpenCV: x right, y down, z forward",
    "world_frame": "binsynth world: Z up (cam_R_w2c, cam_t_w2c in mm)",
    "rgb": "JPG, 8-bit sRGB",
    "obj_ids": "a mesh class at fixed scale: obj_id = category_id; procedural or rescaled instances: "
               "obj_id = 1000000 + scene_id * 1000 + instance_id",
}



def export_bop(root: Path, out: Path, depth: str = "ground_truth") -> dict:
    """Write the BOP layout of the dataset at ``root`` into the new directory ``out`` (it appears
    only when complete), its depth PNGs from ``depth`` (see ``common.depth_files``); returns counts."""
    return export_into_new_dir(root, out, depth, _write_bop)


@dataclass(frozen=True)
class _SceneObject:
    """An object of a scene as BOP sees it: its model id, its mesh in binsynth's object frame, the
    model frame in that frame (shifted to the bounding-box centre), and the model as drawn (the
    exported PLY's geometry, in binsynth's object frame)."""

    recipe: dict  # the object's entry in the scene's recipe
    obj_id: int
    mesh: trimesh.Trimesh
    object_from_model: np.ndarray
    model: trimesh.Trimesh


def _write_bop(dataset: DatasetReader, out: Path, depths: dict[int, Path], source: str) -> dict:
    for sub in ("models", "models_eval"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    models_info, class_models, targets = {}, {}, []
    for scene_id in dataset.scene_ids():
        objects = _scene_objects(dataset, scene_id, class_models)
        for obj in objects.values():
            if str(obj.obj_id) not in models_info:  # a class model serves every instance of its class
                models_info[str(obj.obj_id)] = _write_model(dataset, obj, out)
        scene_gt, scene_gt_info = _write_scene(dataset, scene_id, out / SPLIT / f"{scene_id:06d}", depths, objects)
        targets += _targets(scene_id, scene_gt, scene_gt_info)
    views = [image for scene_id in dataset.scene_ids() for image in dataset.scene_images(scene_id)]
    for sub in ("models", "models_eval"):  # the same figures: models_eval has the same surface
        atomic.write_json(out / sub / "models_info.json", models_info)
    # BOP keeps one camera (here the last view's); per-image K is in scene_camera
    atomic.write_json(out / "camera.json", _camera(dataset.camera(views[-1])) if views else {})
    atomic.write_json(out / "dataset_info.json", {**DATASET_INFO, "depth_source": source,
                                                  "depth_source_note": depth_note(dataset.config, source)})
    undistortion = undistortion_for(views[-1]["camera"], views[-1]["width"], views[-1]["height"],
                                    dataset.root / dataset_files.ANNOTATIONS) if views else None
    atomic.write_json(out / "export_info.json", {
        "format": "BOP", "split": SPLIT, "depth_source": source,
        "scene_gt_info": f"the BOP toolkit's calc_gt_info (visibility: rendered model depth against depth/, "
                         f"delta {VISIB_DELTA_MM:g} mm, bop19 mode); mask/ and mask_visib/ as its calc_gt_masks",
        "binsynth_visibility": "binsynth's exact visible masks and fractions stay in the dataset's annotations.json",
        **({"deformables": DEFORMABLES_NOTE} if any(dataset.deformable_ids(i) for i in dataset.scene_ids()) else {}),
        "lens": undistortion.record if undistortion else "pinhole: the dataset has no lens distortion",
        "toolkit_registration": _registration(dataset, models_info, views)})
    atomic.write_json(out / TARGETS_FILE, targets)
    return {"scenes": len(dataset.scene_ids()), "images": len(dataset.images), "models": len(models_info)}


def _scene_objects(dataset: DatasetReader, scene_id: int,
                   class_models: dict[int, trimesh.Trimesh]) -> dict[int, _SceneObject]:
    """The scene's objects; ``class_models`` (obj_id -> drawn mesh) keeps each class's model loaded
    once for the whole export (a per-instance model serves its own scene only)."""
    objects, models = {}, dict(class_models)
    deformable = dataset.deformable_ids(scene_id)  # no model and no pose in BOP: left out (their pixels stay in depth/)
    rigid = {i: o for i, o in dataset.objects(scene_id).items() if i not in deformable}
    for instance_id, obj in rigid.items():
        mesh = dataset.library.mesh(obj["template"], obj["dimensions"])
        object_from_model = np.eye(4)
        object_from_model[:3, 3] = bbox_centre(mesh)
        obj_id = bop_object_id(dataset.library.template(obj["template"]), obj["category_id"], scene_id, instance_id)
        if obj_id not in models:
            models[obj_id] = dataset.library.render_mesh(obj["template"], obj["dimensions"])
            if obj_id < PER_INSTANCE_BASE:
                class_models[obj_id] = models[obj_id]
        objects[instance_id] = _SceneObject(obj, obj_id, mesh, object_from_model, models[obj_id])
    return objects


def _write_model(dataset: DatasetReader, placed: _SceneObject, out: Path) -> dict:
    """Write the object's model files (PLY and texture in models/, the evaluation PLY in
    models_eval/); returns its models_info entry."""
    obj = placed.recipe
    template = dataset.library.template(obj["template"])
    obj_id, origin = placed.obj_id, bbox_centre(placed.mesh)
    # a class model serves every instance: its colour is the class's first palette colour
    color = obj["material"]["base_color"] if obj_id >= PER_INSTANCE_BASE else template.material.palette[0]
    ply, vertices, texture = _model(placed.model, origin, color, f"obj_{obj_id:06d}.png")
    atomic.write_bytes(out / "models" / f"obj_{obj_id:06d}.ply", ply)
    if texture is not None:
        write_rgb_png(out / "models" / f"obj_{obj_id:06d}.png", texture)
    atomic.write_bytes(out / "models_eval" / f"obj_{obj_id:06d}.ply", _eval_model(placed.model, origin, vertices))
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    centre_mm = origin * 1000.0
    return {
        "diameter": diameter(vertices),
        "min_x": float(lo[0]), "min_y": float(lo[1]), "min_z": float(lo[2]),
        "size_x": float(hi[0] - lo[0]), "size_y": float(hi[1] - lo[1]), "size_z": float(hi[2] - lo[2]),
        "binsynth_category": dataset.categories[obj["category_id"]]["name"],
        "binsynth_centre_of_mass": np.round(-centre_mm, 6).tolist(),
        **_symmetries(template, centre_mm),
    }


def _eval_model(mesh, origin: np.ndarray, vertices_mm: np.ndarray) -> bytes:
    """The models_eval PLY (mm, same origin): the model's surface with its faces subdivided until no
    edge is longer than EVAL_EDGE_FRACTION of the diameter, so the evaluators' vertex-based errors
    (ADD, MSSD, MSPD) sample the whole surface evenly, as BOP's resampled models_eval do."""
    max_edge = EVAL_EDGE_FRACTION * diameter(vertices_mm)
    points, faces = trimesh.remesh.subdivide_to_size(np.round((mesh.vertices - origin) * 1000.0, 6), mesh.faces,
                                                     max_edge=max_edge, max_iter=EVAL_MAX_SUBDIVISIONS)
    fine = trimesh.Trimesh(points, faces, process=True)  # merges the vertices edges share
    return _ply([np.round(fine.vertices, 6), np.round(fine.vertex_normals, 6)], fine.faces,
                ("x", "y", "z", "nx", "ny", "nz"), ["%.6f"] * 6,
                "binsynth evaluation model: millimetres, origin at the centre of the 3D bounding box")


def _write_scene(dataset: DatasetReader, scene_id: int, scene_dir: Path, depths: dict[int, Path],
                 objects: dict[int, _SceneObject]) -> tuple[dict, dict]:
    """One scene's images, masks and its four ground-truth files; returns its scene_gt and scene_gt_info."""
    for sub in ("rgb", "depth", "mask", "mask_visib"):
        (scene_dir / sub).mkdir(parents=True, exist_ok=True)
    scene_camera, scene_gt, scene_gt_info = {}, {}, {}
    scene_coco = {"info": {"description": f"binsynth_{SPLIT}", "version": "0.1.0"}, "licenses": [],
                  "categories": [], "images": [], "annotations": []}
    poses = dataset.poses(scene_id)
    for image in dataset.scene_images(scene_id):
        view, camera = str(image["view_id"]), dataset.camera(image)
        K, T = camera.K, camera.T_cam_from_world
        scene_camera[view] = {"cam_K": K.reshape(-1).tolist(), "cam_R_w2c": T[:3, :3].reshape(-1).tolist(),
                              "cam_t_w2c": (T[:3, 3] * 1000.0).tolist(), "depth_scale": DEPTH_SCALE_MM}
        depth_mm = _write_view_images(dataset, image, scene_dir, depths[image["id"]])
        stem = f"{image['view_id']:06d}"
        scene_coco["images"].append({"id": image["view_id"], "file_name": f"rgb/{stem}.jpg",
                                     "width": camera.width, "height": camera.height})
        scene_gt[view], scene_gt_info[view] = [], []
        annotations = [a for a in dataset.annotations_by_image.get(image["id"], []) if a["instance_id"] in objects]
        for gt_id, ann in enumerate(sorted(annotations, key=lambda a: a["id"])):
            obj = objects[ann["instance_id"]]
            cam_from_object = T @ poses[ann["instance_id"]]
            pose = cam_from_object @ obj.object_from_model
            scene_gt[view].append({"obj_id": obj.obj_id, "cam_R_m2c": pose[:3, :3].reshape(-1).tolist(),
                                   "cam_t_m2c": (pose[:3, 3] * 1000).tolist()})
            model_depth = _model_depth_mm(obj.model, cam_from_object, K, camera.width, camera.height)
            info, amodal, visible = gt_info(model_depth, depth_mm, K)
            _png(scene_dir / "mask" / f"{stem}_{gt_id:06d}.png", amodal.astype(np.uint8) * 255)
            _png(scene_dir / "mask_visib" / f"{stem}_{gt_id:06d}.png", visible.astype(np.uint8) * 255)
            scene_gt_info[view].append(info)
            if visible.any():  # calc_gt_coco skips ground truth without a visible pixel
                scene_coco["annotations"].append({
                    "id": len(scene_coco["annotations"]) + 1, "image_id": image["view_id"], "category_id": obj.obj_id,
                    "iscrowd": 0, "area": int(visible.sum()), "bbox": _coco_bbox(amodal),
                    "segmentation": _uncompressed_rle(visible), "width": camera.width, "height": camera.height,
                    "ignore": info["visib_fract"] < COCO_IGNORE_VISIB_FRACT})
    scene_coco["categories"] = [{"id": i, "name": str(i), "supercategory": "binsynth"}
                                for i in sorted({obj.obj_id for obj in objects.values()})]
    atomic.write_json(scene_dir / "scene_camera.json", scene_camera)
    atomic.write_json(scene_dir / "scene_gt.json", scene_gt)
    atomic.write_json(scene_dir / "scene_gt_info.json", scene_gt_info)
    atomic.write_json(scene_dir / "scene_gt_coco.json", scene_coco)
    return scene_gt, scene_gt_info


def _camera(camera: ImageCamera) -> dict:
    """BOP's camera.json entry."""
    K = camera.K
    return {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
            "width": camera.width, "height": camera.height, "depth_scale": DEPTH_SCALE_MM}


def _write_view_images(dataset: DatasetReader, image: dict, scene_dir: Path, depth_file: Path) -> np.ndarray:
    """The view's JPG and depth PNG, undistorted to the pinhole of K when the view has lens
    distortion; returns the depth as the toolkit reads it back (float32 mm, 0 = none)."""
    w, h = image["width"], image["height"]
    stem = f"{image['view_id']:06d}"
    rgb_file, _, _ = dataset.image_files(image)
    rgb, depth = read_rgb_png(rgb_file), read_depth_exr(depth_file)
    if depth.shape != (h, w) or rgb.shape[:2] != (h, w):
        raise DatasetError(f"{depth_file if depth.shape != (h, w) else rgb_file}: image size differs from its record "
                           f"({w}x{h})")
    undistortion = undistortion_for(image["camera"], w, h, dataset.root / dataset_files.ANNOTATIONS)
    if undistortion:
        rgb, depth = undistortion.colour(rgb), undistortion.labels(depth)
    _jpg(scene_dir / "rgb" / f"{stem}.jpg", rgb)
    png = np.clip(np.round(depth * 1000.0 / DEPTH_SCALE_MM), 0, 65535).astype(np.uint16)
    _png(scene_dir / "depth" / f"{stem}.png", png)
    return png.astype(np.float32) * np.float32(DEPTH_SCALE_MM)


def _model_depth_mm(model, cam_from_object: np.ndarray, K: np.ndarray, w: int, h: int) -> np.ndarray:
    """The model's planar depth (float32 mm, 0 = none) at its pose on calc_gt_info's canvas: three
    times the image, the image in its middle, so what the border cuts off still counts. Both faces
    are drawn, as the toolkit's renderer draws them."""
    K_big = K.copy()
    K_big[0, 2] += w
    K_big[1, 2] += h
    cam = model.vertices @ cam_from_object[:3, :3].T + cam_from_object[:3, 3]
    depth = rasterize_depth(cam, model.faces, K_big, 3 * w, 3 * h, cull_back_faces=False)
    return np.where(np.isfinite(depth), depth * 1000.0, 0).astype(np.float32)


def _distance(depth_mm: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Planar depth -> distance from the camera centre, on pixel indices as the toolkit takes them."""
    xs, ys = np.meshgrid(np.arange(depth_mm.shape[1]), np.arange(depth_mm.shape[0]))
    x, y = (xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1]
    return np.sqrt((x * depth_mm) ** 2 + (y * depth_mm) ** 2 + depth_mm.astype(np.float64) ** 2)


def gt_info(model_depth_large: np.ndarray, depth_mm: np.ndarray, K: np.ndarray) -> tuple[dict, np.ndarray, np.ndarray]:
    """One ground truth's scene_gt_info entry, its mask and its visible mask, as the BOP toolkit's
    calc_gt_info and calc_gt_masks define them (docs/exports.md, "BOP"): the model's rendered depth on
    the 3x canvas (mm, 0 = none) against the image's depth (mm, 0 = none); a model pixel is visible
    where its distance is at most VISIB_DELTA_MM behind the image's, or the image has no depth there."""
    h, w = depth_mm.shape
    large = model_depth_large > 0
    model_dist = _distance(model_depth_large[h:2 * h, w:2 * w], K)
    image_dist = _distance(depth_mm, K)
    amodal = model_dist > 0
    behind = model_dist.astype(np.float32) - image_dist.astype(np.float32)
    visible = ((behind <= VISIB_DELTA_MM) | (image_dist == 0)) & amodal
    count_all, count_visib = int(large.sum()), int(visible.sum())
    seen = count_visib > 0  # the toolkit gives both boxes only to objects with a visible pixel
    info = {
        "px_count_all": count_all, "px_count_valid": int((image_dist[amodal] > 0).sum()),
        "px_count_visib": count_visib, "visib_fract": count_visib / count_all if count_all else 0.0,
        "bbox_obj": _bbox(large, w, h) if seen else EMPTY_BBOX,
        "bbox_visib": _bbox(visible) if seen else EMPTY_BBOX,
    }
    return info, amodal, visible


def _targets(scene_id: int, scene_gt: dict, scene_gt_info: dict) -> list[dict]:
    """A scene's entries of test_targets_bop19.json, as the toolkit's enumerate_test_targets writes
    them: per image, the objects with visib_fract at least BOP_TARGET_VISIB_FRACT and how many
    instances of each."""
    targets = []
    for im_id in sorted(scene_gt, key=int):
        counts: dict[int, int] = {}
        for gt, info in zip(scene_gt[im_id], scene_gt_info[im_id]):
            if info["visib_fract"] >= BOP_TARGET_VISIB_FRACT:
                counts[gt["obj_id"]] = counts.get(gt["obj_id"], 0) + 1
        targets += [{"scene_id": scene_id, "im_id": int(im_id), "obj_id": obj_id, "inst_count": n}
                    for obj_id, n in counts.items()]
    return targets


def _registration(dataset: DatasetReader, models_info: dict, views: list[dict]) -> dict:
    """What the toolkit's bop_toolkit_lib/dataset_params.py and eval_bop19_pose.py need to know of
    this dataset under the name DATASET_NAME (docs/exports.md, "The BOP toolkit on an export")."""
    sizes = sorted({(im["width"], im["height"]) for im in views})
    return {
        "dataset_name": DATASET_NAME, "split": "train", "split_type": "pbr",
        "obj_ids": sorted(int(i) for i in models_info),
        "symmetric_obj_ids": sorted(int(i) for i, m in models_info.items()
                                    if "symmetries_discrete" in m or "symmetries_continuous" in m),
        "scene_ids": list(dataset.scene_ids()), "im_size": list(sizes[0]) if len(sizes) == 1 else None,
        "vsd_delta": VISIB_DELTA_MM,
    }
