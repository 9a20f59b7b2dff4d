"""End-to-end: real bpy, real Cycles, tiny resolution. Labels are checked against geometry."""

from __future__ import annotations

import contextlib
import io

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from generator.geometry.camera import backproject
from generator.config import Config
from generator.reader import placements, posed_meshes
from generator.library import resolve
from generator.io.images import read_depth_exr, read_instance_png, read_rgb_png
from tests.conftest import generate_dataset, read_json

SHIPPED = resolve(Config())  # the test datasets use shipped classes only


def scene_records(dataset):
    return [read_json(p) for p in sorted((dataset / "scenes").glob("*/scene.json"))]


def world_meshes(scene):
    return dict(zip((o["instance_id"] for o in scene["objects"]), posed_meshes(placements(scene), SHIPPED)))


def bin_mesh(scene):
    from generator.geometry.bins import bin_mesh as make
    b = scene["recipe"]["bin"]
    return make(b["outer_length_m"], b["outer_width_m"], b["height_m"], b["wall_thickness_m"],
                b["floor_thickness_m"], b["draft_angle_deg"], b["corner_radius_m"])


def test_layout_and_files(dataset):
    coco = read_json(dataset / "annotations.json")
    manifest = read_json(dataset / "manifest.json")
    assert manifest["scenes"] == 2 and manifest["views"] == 4
    import bpy

    assert manifest["blender_version"] == bpy.app.version_string  # 5.0 or 4.5 LTS: CI runs both
    assert manifest["config"]["dataset"]["seed"] == 7
    assert (dataset / "config.yaml").is_file()
    assert not list(dataset.rglob("*.partial")) and not list(dataset.rglob("*.tmp*"))
    assert len(coco["images"]) == 4
    for image in coco["images"]:
        rgb = read_rgb_png(dataset / image["file_name"])
        depth = read_depth_exr(dataset / image["depth_file"])
        instance = read_instance_png(dataset / image["instance_file"])
        assert rgb.shape == (120, 160, 3) and rgb.dtype == np.uint8 and 20 < rgb.mean() < 235
        assert depth.shape == (120, 160) and depth.dtype == np.float32
        assert instance.shape == (120, 160) and instance.dtype == np.uint16
        assert 0.3 < depth[depth > 0].min() and depth.max() < 3.0


def test_rle_equals_instance_map_and_bbox_equals_mask_extent(any_dataset):
    coco = read_json(any_dataset / "annotations.json")
    images = {im["id"]: im for im in coco["images"]}
    assert coco["annotations"]
    seen = set()
    for ann in coco["annotations"]:
        image = images[ann["image_id"]]
        instance = read_instance_png(any_dataset / image["instance_file"])
        expected = instance == ann["instance_id"]
        decoded = mask_utils.decode(ann["segmentation"]).astype(bool)
        assert np.array_equal(decoded, expected)
        assert ann["area"] == int(expected.sum())
        ys, xs = np.nonzero(expected)
        assert ann["bbox"] == [xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1]
        assert ann["iscrowd"] == 0
        seen.add((ann["image_id"], ann["instance_id"]))
    # every instance above the visibility threshold is annotated, none below it
    for image in coco["images"]:
        ids, counts = np.unique(read_instance_png(any_dataset / image["instance_file"]), return_counts=True)
        for instance_id, count in zip(ids, counts):
            if instance_id:
                assert ((image["id"], int(instance_id)) in seen) == (count >= 10)


def test_ground_truth_as_detections_scores_ap_one(dataset):
    gt_path = dataset / "annotations.json"
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(str(gt_path))
        detections = [{"image_id": a["image_id"], "category_id": a["category_id"], "segmentation": a["segmentation"],
                       "bbox": a["bbox"], "score": 1.0} for a in gt.dataset["annotations"]]
        for kind in ("segm", "bbox"):
            evaluator = COCOeval(gt, gt.loadRes(detections), kind)
            evaluator.evaluate()
            evaluator.accumulate()
            evaluator.summarize()
            assert evaluator.stats[0] == pytest.approx(1.0)


def test_camera_record_and_floor_depth_back_project_to_the_floor_plane(dataset):
    coco = read_json(dataset / "annotations.json")
    scenes = {s["scene_id"]: s for s in scene_records(dataset)}
    checked = 0
    for image in coco["images"]:
        scene = scenes[image["scene_id"]]
        b = scene["recipe"]["bin"]
        K = np.array(image["camera"]["K"])
        T_world_from_cam = np.linalg.inv(np.array(image["camera"]["T_cam_from_world"]))
        depth = read_depth_exr(dataset / image["depth_file"])
        instance = read_instance_png(dataset / image["instance_file"])
        points = backproject(depth, K, T_world_from_cam)
        hx = b["outer_length_m"] / 2 - b["wall_thickness_m"] - b["height_m"] * np.tan(np.radians(b["draft_angle_deg"]))
        hy = b["outer_width_m"] / 2 - b["wall_thickness_m"] - b["height_m"] * np.tan(np.radians(b["draft_angle_deg"]))
        # background pixels whose surface lies over the inner floor, away from the walls
        floor = (instance == 0) & (depth > 0) & (np.abs(points[..., 0]) < hx - 0.03) & \
                (np.abs(points[..., 1]) < hy - 0.03) & (points[..., 2] < b["height_m"] / 2)
        assert floor.sum() > 200
        heights = points[floor][:, 2]
        assert np.abs(heights - b["floor_thickness_m"]).max() < 0.002
        checked += 1
    assert checked == 4


def test_object_pixels_back_project_onto_that_objects_surface(dataset):
    """Depth, instance map, K and poses agree: no pixel offset between masks and geometry."""
    coco = read_json(dataset / "annotations.json")
    scenes = {s["scene_id"]: s for s in scene_records(dataset)}
    for image in coco["images"]:
        meshes = world_meshes(scenes[image["scene_id"]])
        K = np.array(image["camera"]["K"])
        T_world_from_cam = np.linalg.inv(np.array(image["camera"]["T_cam_from_world"]))
        depth = read_depth_exr(dataset / image["depth_file"])
        instance = read_instance_png(dataset / image["instance_file"])
        points = backproject(depth, K, T_world_from_cam)
        for instance_id, mesh in meshes.items():
            pixels = points[instance == instance_id]
            if len(pixels) < 10:
                continue
            distance = np.abs(trimesh.proximity.signed_distance(mesh, pixels))
            assert np.median(distance) < 0.001 and np.percentile(distance, 95) < 0.003


def test_objects_rest_inside_the_bin_without_floating_or_interpenetrating(any_dataset):
    for scene in scene_records(any_dataset):
        meshes = world_meshes(scene)
        container = bin_mesh(scene)
        b = scene["recipe"]["bin"]
        assert meshes, "every object left the bin"
        assert len(meshes) + len(scene["removed"]) == len(scene["recipe"]["objects"])
        assert all(w["settled"] for w in scene["physics"]["waves"])
        for instance_id, mesh in meshes.items():
            centre = mesh.center_mass
            assert abs(centre[0]) < b["outer_length_m"] / 2 and abs(centre[1]) < b["outer_width_m"] / 2
            assert centre[2] > b["floor_thickness_m"]
            # at most 400 vertices (signed distances to 16k-face scans are slow) plus surface samples
            vertices = mesh.vertices[np.random.default_rng(instance_id).permutation(len(mesh.vertices))[:400]]
            samples = np.vstack([vertices, mesh.sample(300, seed=instance_id)])
            near = [m for i, m in meshes.items() if i != instance_id
                    and np.all(m.bounds[0] < mesh.bounds[1] + 0.01) and np.all(mesh.bounds[0] < m.bounds[1] + 0.01)]
            # (depth inside, distance to the surface) of this object's points against each body it may touch
            contacts = [depth_and_gap(other, samples, reach=0.003) for other in [container] + near]
            # no interpenetration: no point of this object lies more than 3 mm inside another body
            depth_inside = max(depth for depth, _ in contacts)
            assert depth_inside < 0.003, (scene["scene_id"], instance_id, depth_inside)
            # no floating: something touches it (within 2 mm) — the bin or another object
            gap = min(gap for _, gap in contacts)
            assert gap < 0.002, (scene["scene_id"], instance_id, gap)


def depth_and_gap(body: trimesh.Trimesh, points: np.ndarray, reach: float) -> tuple[float, float]:
    """The deepest of ``points`` inside ``body`` and the smallest distance of one to its surface, both exact
    up to ``reach``; beyond it they are lower bounds. trimesh's signed distance is slow for points far from
    a 16k-face scan, and only near ones decide: no surface point is nearer to a point than its nearest
    vertex less the longest edge."""
    lower = cKDTree(body.vertices).query(points)[0] - body.edges_unique_length.max()
    near = lower <= reach
    signed = trimesh.proximity.signed_distance(body, points[near]) if near.any() else np.empty(0)  # > 0 inside
    far_inside = body.contains(points[~near]) if (~near).any() else np.zeros(0, bool)
    depth = float(np.max(np.concatenate([signed, lower[~near][far_inside]]), initial=-np.inf))
    gap = float(np.abs(signed).min()) if len(signed) else float(lower.min())
    return depth, gap


def test_same_config_and_seed_give_identical_labels_across_processes(dataset, dataset_via_cli):
    assert (dataset / "annotations.json").read_bytes() == (dataset_via_cli / "annotations.json").read_bytes()
    for a, b in zip(sorted((dataset / "scenes").glob("*/scene.json")),
                    sorted((dataset_via_cli / "scenes").glob("*/scene.json"))):
        assert a.read_bytes() == b.read_bytes()
    for a, b in zip(sorted((dataset / "scenes").glob("*/instance_*.png")),
                    sorted((dataset_via_cli / "scenes").glob("*/instance_*.png"))):
        assert a.read_bytes() == b.read_bytes()


def test_masks_nest_and_layout_labels_are_consistent(dataset):
    coco = read_json(dataset / "annotations.json")
    by_image = {}
    for ann in coco["annotations"]:
        by_image.setdefault(ann["image_id"], []).append(ann)
    scenes = {s["scene_id"]: s for s in scene_records(dataset)}
    for image in coco["images"]:
        anns = sorted(by_image.get(image["id"], []), key=lambda a: a["id"])
        assert image["annotation_ids"] == [a["id"] for a in anns]
        assert (1 <= image["difficulty"] <= 5) if anns else image["difficulty"] == 0
        meshes = world_meshes(scenes[image["scene_id"]])
        K = np.array(image["camera"]["K"])
        T_world_from_cam = np.linalg.inv(np.array(image["camera"]["T_cam_from_world"]))
        for ann in anns:
            visible = mask_utils.decode(ann["segmentation"]).astype(bool)
            amodal = mask_utils.decode(ann["amodal_segmentation"]).astype(bool)
            assert 0.0 <= ann["occlusion"] <= 1.0 and 0.0 < ann["visib_fract"] <= 1.0
            assert ann["visib_fract"] == pytest.approx(visible.sum() / amodal.sum(), abs=1e-6)
            assert ann["layer"] in (0, 1, 2, 3) and ann["complete"] == (ann["num_fragments"] <= 1)
            # independent check of the amodal mask: rays through its pixels hit the object's mesh
            ys, xs = np.nonzero(amodal)
            dirs = np.linalg.inv(K) @ np.vstack([xs + 0.5, ys + 0.5, np.ones_like(xs)])
            dirs = (T_world_from_cam[:3, :3] @ dirs).T
            origins = np.repeat(T_world_from_cam[None, :3, 3], len(xs), axis=0)
            hit = meshes[ann["instance_id"]].ray.intersects_any(origins, dirs)
            assert hit.mean() > 0.97
            # truncated: an amodal mask that reaches the image border belongs to a truncated object
            border = amodal[0].any() or amodal[-1].any() or amodal[:, 0].any() or amodal[:, -1].any()
            assert ann["truncated"] or not border
        # the relation matrix is antisymmetric and agrees with the edge list
        matrix = np.array(image["relation_matrix"]).reshape(len(anns), len(anns))
        assert np.array_equal(matrix, -matrix.T)
        index = {a: i for i, a in enumerate(image["annotation_ids"])}
        pairs = {(e["occluder"], e["occluded"]): e["pixels"] for e in image["occlusion_edges"]}
        for (a, b), pixels in pairs.items():
            reverse = pairs.get((b, a), 0)
            # the larger count covers; on a tie the earlier annotation does
            expected = 1 if pixels > reverse or (pixels == reverse and index[a] < index[b]) else -1
            assert matrix[index[a], index[b]] == expected
            assert pixels >= 20
        for a, i in index.items():
            for b, j in index.items():
                if matrix[i, j] == 1:
                    assert (a, b) in pairs
        # an object with no annotated parent is top, unless an unannotated object covers it; either
        # way each other object hides fewer than relation_min_pixels of it
        occluded = {b for _, b in pairs}
        instance = read_instance_png(dataset / image["instance_file"])
        ids, counts = np.unique(instance[instance > 0], return_counts=True)
        small = {int(i) for i, c in zip(ids, counts) if c < 10}
        for ann in anns:
            if ann["id"] not in occluded:
                assert ann["layer"] == 0 or small
                unoccluded = ann["area"] / (1 - ann["occlusion"])
                assert unoccluded - ann["area"] < 20 * (len(ids) - 1) + 1e-6


def test_an_object_alone_in_the_bin_has_zero_occlusion(tmp_path):
    from generator.config import validate

    config = validate({
        "dataset": {"scenes": 1, "views_per_scene": 2, "seed": 5, "min_visible_pixels": 5},
        "camera": {"width": 96, "height": 72, "elevation_deg": [85, 90]},
        "objects": {"count": [1, 1], "classes": {"box": 1}},
        "render": {"samples": 1, "denoiser": "none"},
    }, "inline")
    generate_dataset(config, tmp_path / "ds")
    coco = read_json(tmp_path / "ds" / "annotations.json")
    assert len(coco["annotations"]) == 2
    for ann, image in zip(coco["annotations"], coco["images"]):
        assert ann["occlusion"] == 0.0 and ann["layer"] == 0 and ann["complete"]
        assert image["occlusion_edges"] == [] and image["relation_matrix"] == [[0]]
        assert image["difficulty"] == 1


def pixel_rays(K: np.ndarray, T_cam_from_world: np.ndarray, width: int, height: int):
    """World origins and directions of the rays through every pixel centre, row by row."""
    T_world_from_cam = np.linalg.inv(T_cam_from_world)
    ys, xs = np.mgrid[0:height, 0:width].reshape(2, -1)
    rays = (T_world_from_cam[:3, :3] @ (np.linalg.inv(K) @ np.vstack([xs + 0.5, ys + 0.5, np.ones_like(xs)]))).T
    return np.repeat(T_world_from_cam[None, :3, 3], len(rays), axis=0), rays


def first_z(mesh, origins, rays, pick, T_cam_from_world):
    """Planar depth of the first hit on ``mesh`` through the picked pixels (inf on a miss)."""
    z = np.full(int(pick.sum()), np.inf)
    points, index, _ = mesh.ray.intersects_location(origins[pick], rays[pick], multiple_hits=False)
    z[index] = (points.reshape(-1, 3) @ T_cam_from_world[:3, :3].T + T_cam_from_world[:3, 3])[:, 2]  # (0,) on no hit
    return z


def test_amodal_and_unoccluded_masks_agree_with_ray_casting_and_the_render(any_dataset):
    """A against rays through the pixel centres; p against the bin hit first along the ray (U) and
    the render showing another object on the hidden pixels. No label code is used."""
    coco = read_json(any_dataset / "annotations.json")
    scenes = {s["scene_id"]: s for s in scene_records(any_dataset)}
    by_image = {}
    for ann in coco["annotations"]:
        by_image.setdefault(ann["image_id"], []).append(ann)
    checked = 0
    for image in coco["images"]:
        scene = scenes[image["scene_id"]]
        meshes, container = world_meshes(scene), bin_mesh(scene)
        T = np.array(image["camera"]["T_cam_from_world"])
        instance = read_instance_png(any_dataset / image["instance_file"])
        height, width = instance.shape
        origins, rays = pixel_rays(np.array(image["camera"]["K"]), T, width, height)

        for ann in by_image.get(image["id"], []):
            visible = mask_utils.decode(ann["segmentation"]).astype(bool).reshape(-1)
            amodal = mask_utils.decode(ann["amodal_segmentation"]).astype(bool).reshape(-1)
            # A: the object's own rays, in and outside its mask (its silhouette pixels may differ)
            grown = cv2_dilate(amodal.reshape(height, width)).reshape(-1)
            pick = grown.copy()
            own = first_z(meshes[ann["instance_id"]], origins, rays, pick, T)
            hits = np.zeros_like(amodal)
            hits[pick] = np.isfinite(own)
            assert (hits != amodal).sum() <= 0.05 * amodal.sum() + 2
            # U: the object's hit pixels where the bin is not hit first; p = 1 - |V| / |U|
            bin_z = first_z(container, origins, rays, pick, T)
            in_u = np.zeros_like(amodal)
            in_u[pick] = np.isfinite(own) & ~(bin_z < own - 1e-4)
            in_u |= visible
            expected = 1 - visible.sum() / in_u.sum()
            assert ann["occlusion"] == pytest.approx(expected, abs=0.02 + 2 / in_u.sum())
            # what objects hide (U outside V) shows another object in the render
            hidden = in_u & ~visible
            others = (instance.reshape(-1) != 0) & (instance.reshape(-1) != ann["instance_id"])
            if hidden.sum() >= 10:
                assert others[hidden].mean() > 0.9
            checked += 1
    assert checked


def cv2_dilate(mask: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)


def test_rasteriser_depth_matches_the_render_on_visible_pixels(any_dataset):
    """The label rasteriser (A, U, edge depths) against Cycles: on an object's visible pixels its
    own raster covers the pixel and has the rendered depth (no pixel offset). Cycles' first sample
    is jittered inside the pixel, so a rare silhouette pixel is missed at the centre, and where the
    object's own surface jumps in depth within a pixel (a mug's rim before its inside) the sample
    can land on the far side: those pixels are compared only for coverage."""
    from generator.geometry.raster import mesh_depth_in_camera

    coco = read_json(any_dataset / "annotations.json")
    scenes = {s["scene_id"]: s for s in scene_records(any_dataset)}
    visible_total = covered_total = compared_total = 0
    for image in coco["images"]:
        meshes = world_meshes(scenes[image["scene_id"]])
        K, T = np.array(image["camera"]["K"]), np.array(image["camera"]["T_cam_from_world"])
        instance = read_instance_png(any_dataset / image["instance_file"])
        depth = read_depth_exr(any_dataset / image["depth_file"])
        for instance_id, mesh in meshes.items():
            visible = instance == instance_id
            own = mesh_depth_in_camera(mesh.vertices, mesh.faces, K, T, image["width"], image["height"])
            covered = visible & np.isfinite(own)
            padded = np.pad(own, 1, constant_values=np.inf)
            rows, cols = own.shape
            neighbours = np.stack([padded[1 + dr:1 + dr + rows, 1 + dc:1 + dc + cols]
                                   for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc])
            with np.errstate(invalid="ignore"):  # a neighbour off the object (inf) is no jump
                jump = (np.isfinite(neighbours) & (np.abs(neighbours - own) > 0.05)).any(axis=0)
            compared = covered & ~jump
            visible_total += int(visible.sum())
            covered_total += int(covered.sum())
            compared_total += int(compared.sum())
            if compared.any():
                assert np.abs(depth[compared] - own[compared]).max() < 0.002
    assert covered_total >= 0.99 * visible_total > 0
    assert compared_total >= 0.95 * covered_total, (compared_total, covered_total)  # bowl and mug rims


def test_order_records_hold_the_occlusions_rays_through_the_pixels_find(tmp_path):
    """Each view's order record of a pile against geometry: its objects are those the instance map
    shows on min_visible_pixels or more; a is a parent of b, and b a child of a, where the pixels
    showing a have b behind them (a ray through the pixel centre meets b, and not the bin first) on
    about edge_size pixels, depth_diff (b's depth there less the rendered depth) further. No label
    code is used."""
    from generator.config import validate

    dataset = tmp_path / "pile"
    generate_dataset(validate({
        "dataset": {"scenes": 1, "views_per_scene": 2, "seed": 3, "min_visible_pixels": 10},
        "camera": {"width": 160, "height": 120, "elevation_deg": [60, 80], "distance_m": [0.8, 0.9]},
        "objects": {"count": [14, 14], "waves": 2, "classes": {"box": 1, "can": 1, "fruit": 1, "carton": 1}},
        "render": {"samples": 1, "denoiser": "none", "max_bounces": 2},
    }, "pile"), dataset)
    config = read_json(dataset / "manifest.json")["config"]
    min_visible, min_pixels = config["dataset"]["min_visible_pixels"], config["labels"]["relation_min_pixels"]
    scenes = {s["scene_id"]: s for s in scene_records(dataset)}
    edges_checked = 0
    for image in read_json(dataset / "annotations.json")["images"]:
        scene = scenes[image["scene_id"]]
        record = read_json(dataset / f"scenes/{image['scene_id']:06d}/order_{image['view_id']:03d}.json")
        assert record["image_id"] == image["id"]
        instance = read_instance_png(dataset / image["instance_file"])
        height, width = instance.shape
        instance, depth = instance.reshape(-1), read_depth_exr(dataset / image["depth_file"]).reshape(-1)
        ids, counts = np.unique(instance[instance > 0], return_counts=True)
        annotated = [int(i) for i, c in zip(ids, counts) if c >= min_visible]
        assert [o["id"] for o in record["objects"]] == annotated

        T = np.array(image["camera"]["T_cam_from_world"])
        origins, rays = pixel_rays(np.array(image["camera"]["K"]), T, width, height)
        meshes, container = world_meshes(scene), bin_mesh(scene)
        behind = {}  # (a, b) -> (pixels showing a with b behind them, depth of b there less the rendered depth)
        for b in annotated:
            pick = (instance != 0) & (instance != b)
            z = first_z(meshes[b], origins, rays, pick, T)
            hidden = np.isfinite(z) & ~(first_z(container, origins, rays, pick, T) < z - 1e-4)
            for a in annotated:
                shared = hidden & (instance[pick] == a)
                if shared.any():
                    behind[a, b] = (int(shared.sum()), float(np.median(z[shared] - depth[pick][shared])))

        parents = {(p["id"], o["id"]): (p["edge_size"], p["depth_diff"]) for o in record["objects"] for p in o["parents"]}
        children = {(o["id"], c["id"]): (c["edge_size"], c["depth_diff"]) for o in record["objects"] for c in o["children"]}
        for recorded in (parents, children):
            for pair, (pixels, depth_diff) in recorded.items():
                assert pair in behind, pair
                assert abs(pixels - behind[pair][0]) <= 0.05 * behind[pair][0] + 2, (pair, pixels, behind[pair])
                assert depth_diff > 0 and abs(depth_diff - behind[pair][1]) < 0.002, (pair, depth_diff, behind[pair])
            # every pair clearly over the edge threshold is an edge (silhouette pixels may tip one near it)
            assert {pair for pair, (pixels, _) in behind.items() if pixels > 1.05 * min_pixels + 2} <= set(recorded)
        edges_checked += len(parents)
    assert edges_checked >= 4  # 14 objects in two waves: some lie on others


def test_gravity_layout_agrees_with_vertical_rays(dataset):
    """An edge a -> b of the gravity layout: some ray straight down meets a before b."""
    for scene in scene_records(dataset):
        meshes = world_meshes(scene)
        gravity = {o["id"]: o for o in scene["gravity_layout"]["objects"]}
        assert set(gravity) <= set(meshes)
        for instance_id, obj in gravity.items():
            assert (obj["layer"] == 0) == (not obj["parents"])
            for child in obj["children"]:
                a, b = meshes[instance_id], meshes[child["id"]]
                lo = np.maximum(a.bounds[0], b.bounds[0])[:2]
                hi = np.minimum(a.bounds[1], b.bounds[1])[:2]
                xs, ys = np.meshgrid(np.arange(lo[0], hi[0], 0.002) + 0.001, np.arange(lo[1], hi[1], 0.002) + 0.001)
                origins = np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, 2.0)])
                down = np.tile([0.0, 0.0, -1.0], (len(origins), 1))

                def top(mesh):
                    z = np.full(len(origins), -np.inf)
                    points, index, _ = mesh.ray.intersects_location(origins, down, multiple_hits=False)
                    z[index] = points[:, 2]
                    return z

                za, zb = top(a), top(b)
                above = np.isfinite(za) & np.isfinite(zb) & (za > zb)
                # 2 mm rays, as the layout's 2 mm pixels: a is above b on at least the edge's
                # pixels (more where a third object lies above both), up to the silhouettes
                assert above.sum() >= 0.8 * child["edge_size"] - 10


def test_timing_records_fit_the_clock_between_the_files(dataset):
    """Each scene's recorded stage times against the files' modification times: what a view took to
    render and label fits between the previous file and its colour image and takes most of that
    time; a scene's build, drop and first view fit after the scene before it (or the run's start)."""
    views = read_json(dataset / "manifest.json")["config"]["dataset"]["views_per_scene"]
    previous_end = (dataset / "config.yaml").stat().st_mtime  # written before the first scene starts
    slack = 0.05  # file times come from a coarser clock than perf_counter
    for scene_dir in sorted(p for p in (dataset / "scenes").iterdir() if p.is_dir()):
        timing = read_json(scene_dir / "timing.json")
        assert len(timing["render_s_per_view"]) == len(timing["labels_s_per_view"]) == views
        colour_written = [(scene_dir / f"rgb_{v:03d}.png").stat().st_mtime for v in range(views)]
        order_written = [(scene_dir / f"order_{v:03d}.json").stat().st_mtime for v in range(views)]
        first = timing["build_s"] + timing["physics_s"] + timing["render_s_per_view"][0] + timing["labels_s_per_view"][0]
        assert 0 < first <= colour_written[0] - previous_end + slack
        for v in range(1, views):
            recorded = timing["render_s_per_view"][v] + timing["labels_s_per_view"][v]
            elapsed = colour_written[v] - order_written[v - 1]
            assert 0.5 * elapsed <= recorded <= elapsed + slack, (scene_dir.name, v, recorded, elapsed)
        previous_end = (scene_dir / "scene.json").stat().st_mtime


def test_difficulty_mix_is_steered_and_reported(tmp_path):
    from generator.config import validate

    config = validate({
        "dataset": {"scenes": 5, "views_per_scene": 1, "seed": 1, "min_visible_pixels": 5},
        "camera": {"width": 64, "height": 48, "elevation_deg": [80, 90]},
        "objects": {"difficulty_mix": {1: 1, 2: 1, 3: 1, 4: 1, 5: 1}},
        "render": {"samples": 1, "denoiser": "none"},
    }, "inline")
    generate_dataset(config, tmp_path / "ds")
    manifest = read_json(tmp_path / "ds" / "manifest.json")
    coco = read_json(tmp_path / "ds" / "annotations.json")
    report = manifest["difficulty"]
    assert report["scenes_steered"] == {"1": 1, "2": 1, "3": 1, "4": 1, "5": 1}
    assert report["target_share"]["3"] == pytest.approx(0.2)
    levels = [im["difficulty"] for im in coco["images"]]
    assert report["achieved_views"] == {str(k): levels.count(k) for k in range(0, 6)}
    assert sum(report["achieved_share"].values()) == pytest.approx(1.0, abs=1e-3)
    for image in coco["images"]:
        scene = read_json(tmp_path / "ds" / "scenes" / f"{image['scene_id']:06d}" / "scene.json")
        categories = [a["category_id"] for a in coco["annotations"] if a["image_id"] == image["id"]]
        # docs/labels.md, "Difficulty": levels 4-5 exactly when an annotated class repeats
        assert (image["difficulty"] >= 4) == (len(set(categories)) < len(categories))
        if scene["recipe"]["target_difficulty"] <= 3:  # steered to unique classes
            assert image["difficulty"] <= 3


def test_pose_and_keypoints_agree_with_the_render(any_dataset):
    from generator.geometry.raster import rasterize_depth

    coco = read_json(any_dataset / "annotations.json")
    categories = {c["id"]: c for c in coco["categories"]}
    images = {im["id"]: im for im in coco["images"]}
    scenes = {s["scene_id"]: s for s in scene_records(any_dataset)}
    counts = {0: 0, 1: 0, 2: 0}
    behind = hidden_on_own_surface = 0
    for ann in coco["annotations"]:
        image = images[ann["image_id"]]
        scene = scenes[image["scene_id"]]
        recipe_obj = next(o for o in scene["recipe"]["objects"] if o["instance_id"] == ann["instance_id"])
        names, points = SHIPPED.keypoints(recipe_obj["template"], recipe_obj["dimensions"])
        assert categories[ann["category_id"]]["keypoints"] == names
        K = np.array(image["camera"]["K"])
        R, t = np.array(ann["pose"]["R"]), np.array(ann["pose"]["t"])
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-6)
        # the pose puts the model where the amodal mask is
        mesh = SHIPPED.mesh(recipe_obj["template"], recipe_obj["dimensions"])
        silhouette = np.isfinite(rasterize_depth(mesh.vertices @ R.T + t, mesh.faces, K, image["width"],
                                                 image["height"]))
        amodal = mask_utils.decode(ann["amodal_segmentation"]).astype(bool)
        assert (silhouette & amodal).sum() / (silhouette | amodal).sum() > 0.98
        # keypoints: projected with pose and K; v=2 lies on the visible mask at the rendered depth
        depth = read_depth_exr(any_dataset / image["depth_file"])
        instance = read_instance_png(any_dataset / image["instance_file"])
        cam = points @ R.T + t
        on_surface = np.abs(trimesh.proximity.signed_distance(mesh, points)) < 1e-3
        triplets = np.array(ann["keypoints"]).reshape(-1, 3)
        assert ann["num_keypoints"] == int((triplets[:, 2] > 0).sum())
        for (x, y, v), p, surface in zip(triplets, cam, on_surface):
            counts[int(v)] += 1
            if v == 0:
                assert x == 0 and y == 0
                continue
            u = K[0, 0] * p[0] / p[2] + K[0, 2]
            w = K[1, 1] * p[1] / p[2] + K[1, 2]
            assert abs(u - x) < 1e-2 and abs(w - y) < 1e-2
            row, col = int(y), int(x)
            if v == 2:
                assert instance[row, col] == ann["instance_id"] and abs(depth[row, col] - p[2]) <= 0.01
            else:  # hidden: another object is seen there, or a surface nearer than the point
                assert instance[row, col] != ann["instance_id"] or abs(depth[row, col] - p[2]) > 0.01
                if surface and instance[row, col] == ann["instance_id"]:
                    behind += depth[row, col] < p[2]
                    hidden_on_own_surface += 1
    assert counts[2] > 0 and counts[1] > 0
    assert behind >= 0.9 * hidden_on_own_surface  # self-occluded points lie behind the visible surface


def test_superquadric_labels_follow_the_object_into_the_camera_frame(any_dataset):
    import cv2

    from generator.geometry.superquadrics import Superquadric

    coco = read_json(any_dataset / "annotations.json")
    images = {im["id"]: im for im in coco["images"]}
    scenes = {s["scene_id"]: s for s in scene_records(any_dataset)}
    exact = {c["id"] for c in coco["categories"] if c["name"] in ("box", "can", "fruit")}
    checked = 0
    for ann in coco["annotations"]:
        image = images[ann["image_id"]]
        obj = next(o for o in scenes[image["scene_id"]]["recipe"]["objects"] if o["instance_id"] == ann["instance_id"])
        R, t = np.array(ann["pose"]["R"]), np.array(ann["pose"]["t"])
        points = SHIPPED.mesh(obj["template"], obj["dimensions"]).sample(1000, seed=0) @ R.T + t
        parts = [Superquadric(p["eps1"], p["eps2"], tuple(p["scale"]), np.array(p["R"]), np.array(p["t"]))
                 for p in ann["superquadrics"]]
        distance = np.min([np.abs(p.radial_distance(points)) for p in parts], axis=0)
        # exact templates within 1.5 mm; approximate and fitted parts (the bowls are worst) within 12 mm
        assert np.median(distance) < (0.0015 if ann["category_id"] in exact else 0.012)
        # canonical: exponents in [0.1, 2], and eps2 <= 1 wherever the duality applies (a_x ~ a_y)
        assert all(0.1 <= p.eps1 <= 2 and 0.1 <= p.eps2 <= 2 for p in parts)
        assert all(p.eps2 <= 1 for p in parts if abs(p.scale[0] - p.scale[1]) <= 0.02 * max(p.scale[:2]))
        # the camera-frame parts reproject inside the object's amodal mask (grown by 2 px for the
        # rasterised edge); approximate and fitted parts may bulge a little past the silhouette
        K = np.array(image["camera"]["K"])
        amodal = cv2.dilate(mask_utils.decode(ann["amodal_segmentation"]), np.ones((5, 5), np.uint8)).astype(bool)
        surface = np.vstack([p.sample_surface(400, seed=0) for p in parts])
        u = np.round(K[0, 0] * surface[:, 0] / surface[:, 2] + K[0, 2] - 0.5).astype(int)
        v = np.round(K[1, 1] * surface[:, 1] / surface[:, 2] + K[1, 2] - 0.5).astype(int)
        inside = (u >= 0) & (u < image["width"]) & (v >= 0) & (v < image["height"])
        share = amodal[v[inside], u[inside]].mean()
        assert share > (0.99 if ann["category_id"] in exact else 0.85), (ann["category_id"], share)
        checked += 1
    assert checked
