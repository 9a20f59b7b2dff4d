"""BOP export of a finished dataset (https://bop.felk.cvut.cz format, 'train_pbr'-like split).

A class whose every instance has the same shape (a mesh class at fixed scale, such as the YCB
set) is one BOP model with ``obj_id = category_id``. Procedural (or rescaled) instances each have
their own dimensions, so each is its own model: ``obj_id = 1_000_000 + scene_id * 1000 + instance_id``.
``models_info.json`` also names the binsynth category of every model.
Units follow BOP: millimetres for translations and models, depth PNGs in units of ``depth_scale`` mm.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pycocotools import mask as mask_utils

from generator import object_geometry
from generator.labels.raster import rasterize_depth
from generator.datasets import record_files
from generator.library import resolve
from generator.template_schema import ObjectTemplate
from generator.writers import atomic, layout
from generator.writers.images import encode_png, read_depth_exr, read_rgb_png, write_rgb_png

DEPTH_SCALE_MM = 0.1  # uint16 depth in 0.1 mm: up to 6.5 m
SPLIT = "train_pbr"


PER_INSTANCE_BASE = 1_000_000


def bop_object_id(template: ObjectTemplate, category_id: int, scene_id: int, instance_id: int) -> int:
    if template.mesh is not None and template.scale_range()[0] == template.scale_range()[1]:
        return category_id
    return PER_INSTANCE_BASE + scene_id * 1000 + instance_id


def _png(path: Path, image: np.ndarray) -> None:
    atomic.write_bytes(path, encode_png(image))


def _ply_mm(mesh) -> bytes:
    scaled = mesh.copy()
    scaled.apply_scale(1000.0)
    return scaled.export(file_type="ply", encoding="binary")


def _symmetries(template) -> dict:
    """BOP symmetry fields: 4x4 row-major transforms (mm) and continuous axes, about the origin."""
    result = {"symmetries_discrete": [], "symmetries_continuous": []}
    for sym in object_geometry.symmetries(template).values():
        axis = (np.asarray(sym.axis, float) / np.linalg.norm(sym.axis)).tolist()
        if sym.angle_deg is None:
            result["symmetries_continuous"].append({"axis": axis, "offset": [0, 0, 0]})
        else:
            T = np.eye(4)
            T[:3, :3] = object_geometry.rotation_about(axis, sym.angle_deg)
            result["symmetries_discrete"].append(np.round(T, 12).reshape(-1).tolist())
    return {key: value for key, value in result.items() if value}


def _bbox(mask: np.ndarray, dx: int = 0, dy: int = 0) -> list[int]:
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return [-1, -1, 0, 0]
    return [int(xs.min()) - dx, int(ys.min()) - dy, int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)]


def export_bop(root: Path, out: Path) -> dict:
    """Write the BOP layout of the dataset at ``root`` into the new directory ``out`` (it appears
    only when complete); returns counts."""
    with layout.new_output_dir(out) as staging:
        return _write_bop(root, staging)


def _write_bop(root: Path, out: Path) -> dict:
    library = resolve(layout.load_dataset_config(root), str(root / layout.CONFIG))
    coco = layout.read_json(root / layout.ANNOTATIONS)
    categories = {c["id"]: c for c in coco["categories"]}
    by_image: dict[int, list] = {}
    for ann in coco["annotations"]:
        by_image.setdefault(ann["image_id"], []).append(ann)
    (out / "models").mkdir(parents=True, exist_ok=True)
    models_info, camera = {}, {}
    scenes = sorted({im["scene_id"] for im in coco["images"]})
    for scene_id in scenes:
        record = layout.read_scene_record(root, scene_id)
        recipe_objects = {o["instance_id"]: o for o in record["recipe"]["objects"]}
        poses = {o["instance_id"]: np.array(o["T_world_from_object"]) for o in record["objects"]}
        meshes, obj_ids = {}, {}
        for instance_id in poses:
            obj = recipe_objects[instance_id]
            template = library.template(obj["template"])
            mesh = library.mesh(obj["template"], obj["dimensions"])
            meshes[instance_id] = mesh
            obj_id = obj_ids[instance_id] = bop_object_id(template, obj["category_id"], scene_id, instance_id)
            if str(obj_id) in models_info:
                continue
            atomic.write_bytes(out / "models" / f"obj_{obj_id:06d}.ply", _ply_mm(mesh))
            lo, hi = mesh.bounds * 1000.0
            models_info[str(obj_id)] = {
                "diameter": float(np.linalg.norm(hi - lo)),  # bounding-box diagonal, mm
                "min_x": float(lo[0]), "min_y": float(lo[1]), "min_z": float(lo[2]),
                "size_x": float(hi[0] - lo[0]), "size_y": float(hi[1] - lo[1]), "size_z": float(hi[2] - lo[2]),
                "binsynth_category": categories[obj["category_id"]]["name"],
                **_symmetries(template),
            }

        scene_dir = out / SPLIT / f"{scene_id:06d}"
        for sub in ("rgb", "depth", "mask", "mask_visib"):
            (scene_dir / sub).mkdir(parents=True, exist_ok=True)
        scene_camera, scene_gt, scene_gt_info = {}, {}, {}
        for image in [im for im in coco["images"] if im["scene_id"] == scene_id]:
            view = str(image["view_id"])
            K = np.array(image["camera"]["K"])
            T = np.array(image["camera"]["T_cam_from_world"])
            w, h = image["width"], image["height"]
            camera = {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
                      "width": w, "height": h, "depth_scale": DEPTH_SCALE_MM}
            scene_camera[view] = {"cam_K": K.reshape(-1).tolist(), "cam_R_w2c": T[:3, :3].reshape(-1).tolist(),
                                  "cam_t_w2c": (T[:3, 3] * 1000.0).tolist(), "depth_scale": DEPTH_SCALE_MM}
            stem = f"{image['view_id']:06d}"
            rgb_file, depth_file, _ = record_files(root, image)
            write_rgb_png(scene_dir / "rgb" / f"{stem}.png", read_rgb_png(rgb_file))
            depth = read_depth_exr(depth_file)
            _png(scene_dir / "depth" / f"{stem}.png",
                 np.clip(np.round(depth * 1000.0 / DEPTH_SCALE_MM), 0, 65535).astype(np.uint16))
            # enlarged canvas (3x) so px_count_all and bbox_obj include what the image border cuts off
            K_big = K.copy()
            K_big[0, 2] += w
            K_big[1, 2] += h
            gts, infos = [], []
            for gt_id, ann in enumerate(sorted(by_image.get(image["id"], []), key=lambda a: a["id"])):
                pose = T @ poses[ann["instance_id"]]
                mesh = meshes[ann["instance_id"]]
                cam = mesh.vertices @ pose[:3, :3].T + pose[:3, 3]
                canvas = np.isfinite(rasterize_depth(cam, mesh.faces, K_big, 3 * w, 3 * h))
                visible = mask_utils.decode(ann["segmentation"]).astype(bool)
                amodal = mask_utils.decode(ann["amodal_segmentation"]).astype(bool)
                canvas[h:2 * h, w:2 * w] |= amodal  # the amodal mask also holds V's rare off-centre pixels
                gts.append({"obj_id": obj_ids[ann["instance_id"]],
                            "cam_R_m2c": pose[:3, :3].reshape(-1).tolist(), "cam_t_m2c": (pose[:3, 3] * 1000).tolist()})
                count_all = int(canvas.sum())
                infos.append({
                    "bbox_obj": _bbox(canvas, w, h), "bbox_visib": _bbox(visible),
                    "px_count_all": count_all, "px_count_valid": int((amodal & (depth > 0)).sum()),
                    "px_count_visib": int(visible.sum()),
                    "visib_fract": float(visible.sum() / count_all) if count_all else 0.0,
                })
                _png(scene_dir / "mask" / f"{stem}_{gt_id:06d}.png", amodal.astype(np.uint8) * 255)
                _png(scene_dir / "mask_visib" / f"{stem}_{gt_id:06d}.png", visible.astype(np.uint8) * 255)
            scene_gt[view], scene_gt_info[view] = gts, infos
        atomic.write_json(scene_dir / "scene_camera.json", scene_camera)
        atomic.write_json(scene_dir / "scene_gt.json", scene_gt)
        atomic.write_json(scene_dir / "scene_gt_info.json", scene_gt_info)
    atomic.write_json(out / "models" / "models_info.json", models_info)
    atomic.write_json(out / "camera.json", camera)  # BOP keeps one camera; per-image K is in scene_camera
    return {"scenes": len(scenes), "images": len(coco["images"]), "models": len(models_info)}
