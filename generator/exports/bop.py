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
from pycocotools import mask as mask_utils
from scipy.spatial import ConvexHull
from scipy.spatial.distance import pdist

from generator.errors import DatasetError
from generator.exports.common import depth_note, export_into_new_dir
from generator.geometry.meshes import appearance
from generator.geometry.raster import rasterize_depth
from generator.io import atomic
from generator.io.images import encode_png, read_depth_exr, read_rgb_png, write_rgb_png
from generator.library import object_geometry
from generator.library.templates import ObjectTemplate
from generator.reader import DatasetReader, ImageCamera

DEPTH_SCALE_MM = 0.1  # uint16 depth in 0.1 mm: up to 6.5 m
SPLIT = "train_pbr"
JPG_QUALITY = 95  # the BOP toolkit's default for JPG images
COCO_IGNORE_VISIB_FRACT = 0.1  # the toolkit's calc_gt_coco marks ground truth under this as 'ignore'
EMPTY_BBOX = [-1, -1, -1, -1]

PER_INSTANCE_BASE = 1_000_000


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
    header = "\n".join([
        "ply", "format ascii 1.0",
        "comment binsynth model: millimetres, origin at the centre of the 3D bounding box",
        *([f"comment TextureFile {texture_name}"] if textured else []),
        f"element vertex {len(vertices)}",
        *(f"property float {name}" for name in ("x", "y", "z", "nx", "ny", "nz")),
        *(f"property uchar {name}" for name in ("red", "green", "blue")),
        *(f"property float {name}" for name in (("texture_u", "texture_v") if textured else ())),
        f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header", ""])
    body = io.StringIO()
    np.savetxt(body, np.hstack(columns), fmt=["%.6f"] * 6 + ["%d"] * 3 + ["%.6f"] * (2 if textured else 0))
    np.savetxt(body, np.hstack([np.full((len(faces), 1), 3), faces]), fmt="%d")
    return (header + body.getvalue()).encode("ascii"), vertices, texture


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
    """An object of a scene as BOP sees it: its model id, its mesh in binsynth's object frame, and
    the model frame in that frame (shifted to the bounding-box centre)."""

    recipe: dict  # the object's entry in the scene's recipe
    obj_id: int
    mesh: trimesh.Trimesh
    object_from_model: np.ndarray


def _write_bop(dataset: DatasetReader, out: Path, depths: dict[int, Path], source: str) -> dict:
    (out / "models").mkdir(parents=True, exist_ok=True)
    models_info = {}
    for scene_id in dataset.scene_ids():
        objects = _scene_objects(dataset, scene_id)
        for obj in objects.values():
            if str(obj.obj_id) not in models_info:  # a class model serves every instance of its class
                models_info[str(obj.obj_id)] = _write_model(dataset, obj, out / "models")
        _write_scene(dataset, scene_id, out / SPLIT / f"{scene_id:06d}", depths, objects)
    views = [image for scene_id in dataset.scene_ids() for image in dataset.scene_images(scene_id)]
    atomic.write_json(out / "models" / "models_info.json", models_info)
    # BOP keeps one camera (here the last view's); per-image K is in scene_camera
    atomic.write_json(out / "camera.json", _camera(dataset.camera(views[-1])) if views else {})
    atomic.write_json(out / "dataset_info.json", {**DATASET_INFO, "depth_source": source,
                                                  "depth_source_note": depth_note(dataset.config, source)})
    return {"scenes": len(dataset.scene_ids()), "images": len(dataset.images), "models": len(models_info)}


def _scene_objects(dataset: DatasetReader, scene_id: int) -> dict[int, _SceneObject]:
    objects = {}
    for (instance_id, obj), mesh in zip(dataset.objects(scene_id).items(), dataset.object_meshes(scene_id).values()):
        object_from_model = np.eye(4)
        object_from_model[:3, 3] = bbox_centre(mesh)
        obj_id = bop_object_id(dataset.library.template(obj["template"]), obj["category_id"], scene_id, instance_id)
        objects[instance_id] = _SceneObject(obj, obj_id, mesh, object_from_model)
    return objects


def _write_model(dataset: DatasetReader, placed: _SceneObject, models_dir: Path) -> dict:
    """Write the object's model files (PLY, texture); returns its models_info entry."""
    obj = placed.recipe
    template = dataset.library.template(obj["template"])
    obj_id, origin = placed.obj_id, bbox_centre(placed.mesh)
    # a class model serves every instance: its colour is the class's first palette colour
    color = obj["material"]["base_color"] if obj_id >= PER_INSTANCE_BASE else template.material.palette[0]
    ply, vertices, texture = _model(dataset.library.render_mesh(obj["template"], obj["dimensions"]), origin, color,
                                    f"obj_{obj_id:06d}.png")
    atomic.write_bytes(models_dir / f"obj_{obj_id:06d}.ply", ply)
    if texture is not None:
        write_rgb_png(models_dir / f"obj_{obj_id:06d}.png", texture)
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


def _write_scene(dataset: DatasetReader, scene_id: int, scene_dir: Path, depths: dict[int, Path],
                 objects: dict[int, _SceneObject]) -> None:
    """One scene's images, masks and its four ground-truth files."""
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
        depth = _write_view_images(dataset, image, scene_dir, depths[image["id"]])
        stem = f"{image['view_id']:06d}"
        scene_coco["images"].append({"id": image["view_id"], "file_name": f"rgb/{stem}.jpg",
                                     "width": camera.width, "height": camera.height})
        scene_gt[view], scene_gt_info[view] = [], []
        for gt_id, ann in enumerate(sorted(dataset.annotations_by_image.get(image["id"], []), key=lambda a: a["id"])):
            visible = mask_utils.decode(ann["segmentation"]).astype(bool)
            amodal = mask_utils.decode(ann["amodal_segmentation"]).astype(bool)
            gt, info, coco_annotation = _ground_truth(camera, objects[ann["instance_id"]], poses[ann["instance_id"]],
                                                      visible, amodal, depth)
            _png(scene_dir / "mask" / f"{stem}_{gt_id:06d}.png", amodal.astype(np.uint8) * 255)
            _png(scene_dir / "mask_visib" / f"{stem}_{gt_id:06d}.png", visible.astype(np.uint8) * 255)
            scene_gt[view].append(gt)
            scene_gt_info[view].append(info)
            if coco_annotation is not None:
                scene_coco["annotations"].append({"id": len(scene_coco["annotations"]) + 1, "image_id": image["view_id"],
                                                  **coco_annotation})
    scene_coco["categories"] = [{"id": i, "name": str(i), "supercategory": "binsynth"}
                                for i in sorted({obj.obj_id for obj in objects.values()})]
    atomic.write_json(scene_dir / "scene_camera.json", scene_camera)
    atomic.write_json(scene_dir / "scene_gt.json", scene_gt)
    atomic.write_json(scene_dir / "scene_gt_info.json", scene_gt_info)
    atomic.write_json(scene_dir / "scene_gt_coco.json", scene_coco)


def _camera(camera: ImageCamera) -> dict:
    """BOP's camera.json entry."""
    K = camera.K
    return {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
            "width": camera.width, "height": camera.height, "depth_scale": DEPTH_SCALE_MM}


def _write_view_images(dataset: DatasetReader, image: dict, scene_dir: Path, depth_file: Path) -> np.ndarray:
    """The view's JPG and depth PNG; returns its depth (metres)."""
    w, h = image["width"], image["height"]
    stem = f"{image['view_id']:06d}"
    rgb_file, _, _ = dataset.image_files(image)
    _jpg(scene_dir / "rgb" / f"{stem}.jpg", read_rgb_png(rgb_file))
    depth = read_depth_exr(depth_file)
    if depth.shape != (h, w):
        raise DatasetError(f"{depth_file}: image size differs from its record ({w}x{h})")
    _png(scene_dir / "depth" / f"{stem}.png", np.clip(np.round(depth * 1000.0 / DEPTH_SCALE_MM), 0, 65535).astype(np.uint16))
    return depth


def _ground_truth(camera: ImageCamera, obj: _SceneObject, T_world_from_object: np.ndarray, visible: np.ndarray,
                  amodal: np.ndarray, depth: np.ndarray) -> tuple[dict, dict, dict | None]:
    """One annotation's scene_gt and scene_gt_info entries and the fields of its scene_gt_coco
    annotation (None when nothing of it is visible), from its visible and amodal masks."""
    K, T, w, h = camera.K, camera.T_cam_from_world, camera.width, camera.height
    cam_from_object = T @ T_world_from_object
    pose = cam_from_object @ obj.object_from_model
    # enlarged canvas (3x) so px_count_all and bbox_obj include what the image border cuts off
    K_big = K.copy()
    K_big[0, 2] += w
    K_big[1, 2] += h
    cam = obj.mesh.vertices @ cam_from_object[:3, :3].T + cam_from_object[:3, 3]
    canvas = np.isfinite(rasterize_depth(cam, obj.mesh.faces, K_big, 3 * w, 3 * h))
    canvas[h:2 * h, w:2 * w] |= amodal  # the amodal mask also holds V's rare off-centre pixels
    gt = {"obj_id": obj.obj_id, "cam_R_m2c": pose[:3, :3].reshape(-1).tolist(), "cam_t_m2c": (pose[:3, 3] * 1000).tolist()}
    count_all = int(canvas.sum())
    seen = bool(visible.any())  # the toolkit gives both boxes only to objects with a visible pixel
    info = {
        "bbox_obj": _bbox(canvas, w, h) if seen else EMPTY_BBOX,
        "bbox_visib": _bbox(visible) if seen else EMPTY_BBOX,
        "px_count_all": count_all, "px_count_valid": int((amodal & (depth > 0)).sum()),
        "px_count_visib": int(visible.sum()),
        "visib_fract": float(visible.sum() / count_all) if count_all else 0.0,
    }
    if not (seen and amodal.any()):
        return gt, info, None
    return gt, info, {"category_id": obj.obj_id, "iscrowd": 0, "area": int(visible.sum()),
                      "bbox": _coco_bbox(amodal), "segmentation": _uncompressed_rle(visible), "width": w, "height": h,
                      "ignore": info["visib_fract"] < COCO_IGNORE_VISIB_FRACT}
