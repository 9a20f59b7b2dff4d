"""Labels and exports on deformable items (issue 29), without Blender: the settled sheets are
computed here (a cloth draped over a box; cans squashed and sheared into pouches by a pointwise
map) and handed to the labels as the cloth solver hands them over (``PhysicsResult.deformed``).

Checks are against independent computations: trimesh ray casts for what the camera and gravity
see, the draping map itself for where keypoints and sheets must be, BOP's and MetaGraspNet's files
read back."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from pycocotools import mask as mask_utils

from generator.config import LabelsConfig, validate as validate_config
from generator.errors import ConfigError
from generator.labels.annotate import SceneObject, annotation_fields, label_view
from generator.labels.deformed import deformed_mesh
from generator.labels.gravity import gravity_layout
from generator.labels.keypoints import keypoint_vertices
from generator.labels.layout import LAYER_SECONDARY, LAYER_TOP
from generator.labels.masks import view_masks
from tests.test_architecture import FlatBackend

pytestmark = pytest.mark.pure  # no Blender: the same on both wheels, run on one (Makefile)

# --- a cloth draped over a box, seen from above ---------------------------------------------------

BOX_HALF, BOX_TOP = 0.05, 0.05
W = H = 120
F = 150.0
K = np.array([[F, 0.0, W / 2], [0.0, F, H / 2], [0.0, 0.0, 1.0]])
CAMERA_Z = 0.6
T_CAM = np.array([[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, CAMERA_Z], [0, 0, 0, 1.0]])  # looks down -Z
CLOTH_X, CLOTH_Y = (-0.13, 0.0), (-0.1, 0.1)  # it covers the box's top up to x = 0
LIFT = 0.003  # the sheet rests this far above the box's top


def drape(points: np.ndarray) -> np.ndarray:
    """A sheet lying flat at z = 0, draped over the box: on its top inside its footprint, falling
    off at 45 degrees outside it, down to the floor."""
    outside = np.maximum(np.abs(points[:, :2]) - BOX_HALF, 0.0).max(axis=1)
    z = np.maximum(BOX_TOP + LIFT - outside, LIFT)
    return np.column_stack([points[:, :2], z])


def cloth_rest(nx: int = 33, ny: int = 41) -> trimesh.Trimesh:
    """An open grid sheet, wound so that its normals point DOWN (away from the camera): a
    back-face-culling rasteriser would lose it."""
    x, y = np.meshgrid(np.linspace(*CLOTH_X, nx), np.linspace(*CLOTH_Y, ny))
    vertices = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    faces = []
    for j in range(ny - 1):
        for i in range(nx - 1):
            a = j * nx + i
            faces += [[a, a + nx + 1, a + 1], [a, a + nx, a + nx + 1]]
    mesh = trimesh.Trimesh(vertices, np.array(faces), process=False)
    assert mesh.face_normals[:, 2].max() < 0 and not mesh.is_watertight
    return mesh


def box_mesh() -> trimesh.Trimesh:
    box = trimesh.creation.box((2 * BOX_HALF, 2 * BOX_HALF, BOX_TOP))
    box.apply_translation((0, 0, BOX_TOP / 2))
    return box


FLOOR = trimesh.creation.box((0.6, 0.6, 0.01))
FLOOR.apply_translation((0, 0, -0.005))


def pixel_rays():
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    directions_cam = np.column_stack([(u.ravel() - K[0, 2]) / F, (v.ravel() - K[1, 2]) / F, np.ones(u.size)])
    R_wc = T_CAM[:3, :3].T
    origin = -R_wc @ T_CAM[:3, 3]
    return np.tile(origin, (len(directions_cam), 1)), directions_cam @ R_wc.T


def ray_cast(meshes: dict):
    """The camera's view by trimesh ray casts (independent of the rasteriser): instance map and planar depth."""
    parts = [FLOOR] + [meshes[i] for i in sorted(meshes)]
    owner = np.concatenate([np.full(len(m.faces), k) for k, m in zip([0] + sorted(meshes), parts)])
    scene = trimesh.util.concatenate(parts)
    origins, directions = pixel_rays()
    faces = scene.ray.intersects_first(origins, directions)
    hit = faces >= 0
    locations, rays, tri = scene.ray.intersects_location(origins, directions, multiple_hits=False)
    depth = np.zeros(W * H)
    depth[rays] = (locations @ T_CAM[:3, :3].T + T_CAM[:3, 3])[:, 2]
    instance = np.where(hit, owner[np.maximum(faces, 0)], 0)
    return instance.reshape(H, W).astype(np.uint16), depth.reshape(H, W).astype(np.float32)


def alone(mesh: trimesh.Trimesh) -> np.ndarray:
    origins, directions = pixel_rays()
    return (mesh.ray.intersects_first(origins, directions) >= 0).reshape(H, W)


@pytest.fixture(scope="module")
def draped():
    rest = cloth_rest()
    cloth = deformed_mesh(rest, drape(rest.vertices))
    box = box_mesh()
    instance, depth = ray_cast({1: box, 2: cloth})
    return box, cloth, instance, depth


def test_a_cloth_over_a_box_is_on_top_and_the_box_is_occluded(draped):
    box, cloth, instance, depth = draped
    masks = view_masks(instance, {1: box, 2: cloth}, FLOOR, K, T_CAM, depth=depth)
    corner = np.array([[CLOTH_X[0], CLOTH_Y[0], 0.0]])
    objects = {1: SceneObject(1, np.eye(4), np.zeros((0, 3)), []),
               2: SceneObject(2, np.eye(4), drape(corner), [], deformable=True)}
    view = label_view(instance, depth, masks, objects, K, T_CAM, 10, LabelsConfig())
    labelled = {o.visible.instance_id: o for o in view.objects}
    assert labelled[2].layer == LAYER_TOP and labelled[1].layer == LAYER_SECONDARY
    ids = [o.visible.instance_id for o in view.objects]
    edges = {(ids[e.occluder], ids[e.occluded]) for e in view.edges}
    assert (2, 1) in edges and (1, 2) not in edges
    # the sheet's normals face away from the camera, yet its amodal mask is what rays hit of it alone
    cloth_alone, box_alone = alone(cloth), alone(box)
    amodal = mask_utils.decode(labelled[2].amodal_rle).astype(bool)
    assert (amodal ^ cloth_alone).sum() <= 0.01 * cloth_alone.sum()
    assert np.isfinite(masks[2].alone_depth[cloth_alone]).mean() > 0.99  # rasterised two-sided
    expected = 1 - (instance == 1).sum() / box_alone.sum()
    assert 0.3 < expected < 0.95 and labelled[1].occlusion == pytest.approx(expected, abs=0.02)
    # a deformable has no rigid pose; a rigid object keeps its annotation as it was
    fields = annotation_fields(labelled[2])
    assert fields["pose"] is None and fields["deformable"] is True
    assert "deformable" not in annotation_fields(labelled[1]) and annotation_fields(labelled[1])["pose"]["R"]


def test_gravity_sees_the_cloth_above_the_box():
    rest = cloth_rest()
    cloth, box = deformed_mesh(rest, drape(rest.vertices)), box_mesh()
    layout = gravity_layout({1: box, 2: cloth}, 0.2, 0.2, LabelsConfig())
    layer = dict(zip(layout.instance_ids, layout.layers))
    occlusion = dict(zip(layout.instance_ids, layout.occlusion))
    assert layer == {1: LAYER_SECONDARY, 2: LAYER_TOP}
    # seen along gravity the box's footprint is its top, which the sheet covers from x = -0.05 to 0
    covered = (CLOTH_X[1] + BOX_HALF) / (2 * BOX_HALF)
    assert occlusion[1] == pytest.approx(covered, abs=0.03) and occlusion[2] == 0.0


def test_keypoints_must_sit_on_rest_mesh_vertices():
    rest = cloth_rest()
    assert keypoint_vertices(rest.vertices, rest.vertices[[0, 40]], "cloth").tolist() == [0, 40]
    with pytest.raises(ConfigError, match="'cloth'"):
        keypoint_vertices(rest.vertices, rest.vertices[[0]] + 1e-6, "cloth")


def test_film_seals_only_where_taut():
    from generator.config import GraspsConfig
    from generator.grasps.candidates import SamplingSettings, sheet_grasps

    settings = SamplingSettings.from_config(GraspsConfig())
    rest = cloth_rest()
    sheet = deformed_mesh(rest, drape(rest.vertices))
    grasps = sheet_grasps(sheet, rest, settings)
    assert len(grasps.suction_points) > 0 and len(grasps.jaw_centres) == 0
    assert (grasps.suction_normals[:, 2] > 0).all()  # an open sheet is reached from above
    # every cup on the flat parts: the rim's deviation found on the deformed surface
    assert (grasps.suction_deviation <= settings.suction_seal_tolerance_m).all()
    # the same sheet from a rest shape 40% larger each way: slack film (half its rest area), no seal
    slack = trimesh.Trimesh(rest.vertices * 1.4, rest.faces, process=False)
    assert len(sheet_grasps(sheet, slack, settings).suction_points) == 0


# --- through the pipeline: cans squashed into pouches -------------------------------------------

def squash(points: np.ndarray, bottom: float) -> np.ndarray:
    """A pointwise, orientation-preserving, non-rigid map: flattened to 40% of the height, sheared
    along x and rippled."""
    height = points[:, 2] - bottom
    return np.column_stack([points[:, 0] + 0.3 * height, points[:, 1],
                            bottom + 0.4 * height + 0.002 * np.sin(60 * points[:, 0])])


HOVER_M = 0.02  # the first pouch lies this far above the first box's top, over its +x end


class PouchBackend(FlatBackend):
    """FlatBackend's grid of objects, every can left as a deformable: its posed rest vertices squashed,
    its pose identity (as the cloth solver's freeze leaves it), rendered two-sided. The first pouch is
    moved over the first box's +x end, HOVER_M above it, so that it hides part of the box."""

    def build_and_drop(self, recipe, config, library):
        scene, physics, build_s = super().build_and_drop(recipe, config, library)
        self.rest_keypoints, self.covered_box = {}, None
        boxes = [i.instance_id for i in recipe.objects if i.template == "box"]
        for inst in recipe.objects:
            if inst.template != "can":
                continue
            pose = physics.poses[inst.instance_id]
            posed = self.meshes[inst.instance_id].vertices
            sheet = squash(posed, posed[:, 2].min())
            keypoints = squash(library.keypoints(inst.template, inst.dimensions)[1] @ pose[:3, :3].T + pose[:3, 3],
                               posed[:, 2].min())
            if boxes and self.covered_box is None:
                self.covered_box = boxes[0]
                box = self.meshes[boxes[0]].bounds
                shift = np.array([box[1, 0], box[:, 1].mean(), box[1, 2] + HOVER_M]) - \
                    np.array([*sheet[:, :2].mean(axis=0), sheet[:, 2].min()])
                sheet, keypoints = sheet + shift, keypoints + shift
            physics.deformed[inst.instance_id], self.rest_keypoints[inst.instance_id] = sheet, keypoints
            physics.poses[inst.instance_id] = np.eye(4)
            self.meshes[inst.instance_id] = deformed_mesh(self.meshes[inst.instance_id], sheet)
        return scene, physics, build_s


POUCHES = validate_config({"dataset": {"scenes": 1, "views_per_scene": 2, "seed": 5, "min_visible_pixels": 10},
                           "camera": {"width": 96, "height": 72, "elevation_deg": [80, 90]},
                           "objects": {"count": [5, 6], "classes": {"box": 1, "can": 2}},
                           "sensor": {"depth": {"model": "structured_light"}},
                           "grasps": {"enabled": True}}, "pouches")


@pytest.fixture(scope="module")
def pouch_dataset(tmp_path_factory):
    from generator import pipeline
    from generator.library import resolve

    backend = PouchBackend()
    out = tmp_path_factory.mktemp("pouches") / "dataset"
    pipeline.generate(POUCHES, resolve(POUCHES), out, backend=backend)
    return out, backend


def _json(path):
    return json.loads(path.read_text())


def test_a_deformable_has_no_rigid_pose_and_its_keypoints_follow_the_sheet(pouch_dataset):
    from generator.reader import DatasetReader

    root, backend = pouch_dataset
    coco = _json(root / "annotations.json")
    scene = _json(root / "scenes" / "000000" / "scene.json")
    pouches = {o["instance_id"] for o in scene["objects"] if o["template"] == "can"}
    assert pouches and len(pouches) < len(scene["objects"])
    for obj in scene["objects"]:
        if obj["instance_id"] in pouches:
            assert obj["T_world_from_object"] is None and obj["deformable"] is True
        else:
            assert "deformable" not in obj and len(obj["T_world_from_object"]) == 4
    reader = DatasetReader(root)
    sheets = reader.object_meshes(0)
    for i in pouches:
        np.testing.assert_allclose(sheets[i].vertices, _expected_sheet(backend, i), atol=1e-6)
    images = {im["id"]: im for im in coco["images"]}
    seen = 0
    for ann in coco["annotations"]:
        if ann["instance_id"] not in pouches:
            assert "deformable" not in ann and ann["pose"] is not None
            continue
        assert ann["deformable"] is True and ann["pose"] is None
        camera = images[ann["image_id"]]["camera"]
        Kc, T = np.array(camera["K"]), np.array(camera["T_cam_from_world"])
        cam = backend.rest_keypoints[ann["instance_id"]] @ T[:3, :3].T + T[:3, 3]
        uv = cam[:, :2] / cam[:, 2:] * [Kc[0, 0], Kc[1, 1]] + Kc[:2, 2]
        mask = mask_utils.decode(ann["segmentation"]).astype(bool)
        for k, (x, y, v) in enumerate(zip(ann["keypoints"][0::3], ann["keypoints"][1::3], ann["keypoints"][2::3])):
            if v == 2:  # a visible keypoint lies where the draping map put its vertex, on the item's visible mask
                assert (x, y) == pytest.approx(tuple(uv[k]), abs=2e-3) and mask[int(y), int(x)]
                seen += 1
        parts = ann["superquadrics"]
        assert len(parts) == 1 and all(np.isfinite(parts[0]["t"]))
    assert seen > 0


def _expected_sheet(backend, instance_id):
    return backend.meshes[instance_id].vertices


def test_suction_grasps_lie_on_the_settled_sheet(pouch_dataset):
    root, backend = pouch_dataset
    grasps = _json(root / "scenes" / "000000" / "grasps.json")
    scene = _json(root / "scenes" / "000000" / "scene.json")
    pouches = {o["instance_id"] for o in scene["objects"] if o.get("deformable")}
    on_pouches = [g for g in grasps["suction"] if g["instance_id"] in pouches]
    assert on_pouches and not [g for g in grasps["parallel_jaw"] if g["instance_id"] in pouches]
    for g in on_pouches:
        sheet = backend.meshes[g["instance_id"]]
        _, distance, _ = trimesh.proximity.closest_point(sheet, np.array([g["position"]]))
        assert distance[0] < 1e-6


def test_validate_exports_and_evaluators_accept_deformables(pouch_dataset, tmp_path):
    import h5py

    from generator.datasets import validate_dataset
    from generator.evaluate.metrics import EvaluationError, evaluate
    from generator.evaluate.poses import model_points, pose_accuracy
    from generator.exports import EXPORTERS
    from generator.exports.preview import write_previews
    from generator.reader import DatasetReader

    root, backend = pouch_dataset
    assert validate_dataset(root) == []
    coco = _json(root / "annotations.json")
    scene = _json(root / "scenes" / "000000" / "scene.json")
    pouches = {o["instance_id"] for o in scene["objects"] if o.get("deformable")}
    rigid = [a for a in coco["annotations"] if a["instance_id"] not in pouches]

    EXPORTERS["bop"].export(root, tmp_path / "bop", "ground_truth")
    bop_scene = tmp_path / "bop" / "train_pbr" / "000000"
    gt = _json(bop_scene / "scene_gt.json")
    info = _json(bop_scene / "scene_gt_info.json")
    assert sum(len(v) for v in gt.values()) == len(rigid) == sum(len(v) for v in info.values())
    models = _json(tmp_path / "bop" / "models" / "models_info.json")
    assert not {str(1_000_000 + i) for i in pouches} & set(models)
    assert "deformables" in _json(tmp_path / "bop" / "export_info.json")
    # the pouch over the box stays in depth/: BOP's visibility of the box agrees with binsynth's exact one
    covered = [a for a in rigid if a["instance_id"] == backend.covered_box]
    assert covered and max(a["visib_fract"] for a in covered) < 0.9
    for ann in covered:
        image = next(im for im in coco["images"] if im["id"] == ann["image_id"])
        order = sorted(a["id"] for a in rigid if a["image_id"] == ann["image_id"])
        entry = info[str(image["view_id"])][order.index(ann["id"])]
        assert entry["visib_fract"] == pytest.approx(ann["visib_fract"], abs=0.05)

    EXPORTERS["metagraspnet"].export(root, tmp_path / "mgn", "ground_truth")
    with h5py.File(tmp_path / "mgn" / "scene0" / "0_scene.hdf5") as f:
        ids = f["objects/object_id"][()].tolist()
        poses = f["objects/poses_relative_to_camera"][()]
        for i, pose in zip(ids, poses):
            assert np.isnan(pose).all() == (i in pouches)

    result = evaluate(coco, [{"image_id": a["image_id"], "category_id": a["category_id"],
                              "segmentation": a["segmentation"], "score": 1.0} for a in coco["annotations"]])
    assert result["coco"]["AP"] == pytest.approx(1.0)
    reader = DatasetReader(root)
    perfect = [{"annotation_id": a["id"], "R": a["pose"]["R"], "t": a["pose"]["t"]} for a in rigid]
    scores = pose_accuracy(coco, perfect, model_points(reader))
    assert scores["ADD_accuracy_0.1d"] == 1.0 and scores["objects"] == len(rigid)
    pouch_annotation = next(a for a in coco["annotations"] if a["instance_id"] in pouches)
    with pytest.raises(EvaluationError, match="deformable"):
        pose_accuracy(coco, perfect + [{"annotation_id": pouch_annotation["id"], "R": np.eye(3).tolist(),
                                        "t": [0.0, 0.0, 0.5]}], model_points(reader))
    # the preview draws a deformable's visible keypoints (magenta dots) where the annotation puts them
    from generator.io.images import read_rgb_png

    write_previews(reader, tmp_path / "previews")
    dots = 0
    for ann in coco["annotations"]:
        if ann["instance_id"] not in pouches:
            continue
        image = next(im for im in coco["images"] if im["id"] == ann["image_id"])
        picture = read_rgb_png(tmp_path / "previews" / f"overlay_{image['scene_id']:06d}_{image['view_id']:03d}.png")
        scale = picture.shape[1] // image["width"]
        for x, y, v in zip(ann["keypoints"][0::3], ann["keypoints"][1::3], ann["keypoints"][2::3]):
            if v == 2:
                pixel = picture[int(round(y * scale)), int(round(x * scale))].astype(int)
                dots += int(np.abs(pixel - [230, 40, 230]).max() <= 30)
    assert dots > 0


def test_validate_names_a_damaged_sheet(pouch_dataset, tmp_path):
    import shutil

    from generator.datasets import validate_dataset

    root, _ = pouch_dataset
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    sheet = sorted((copy / "scenes" / "000000").glob("deformed_*.ply"))[0]
    sheet.write_bytes(sheet.read_bytes()[:200])
    problems = validate_dataset(copy)
    assert len(problems) == 1 and sheet.name in problems[0], problems  # once, though the grasp check reads it too


def test_labels_on_deformables_are_the_same_bytes_in_a_fresh_process(pouch_dataset, tmp_path):
    """Sheets, per-scene superquadric fits and suction candidates are seeded by content: the same
    inputs give the same files in another process."""
    import subprocess
    import sys

    from tests.conftest import REPO

    root, _ = pouch_dataset
    script = ("import sys\nfrom pathlib import Path\nfrom generator import pipeline\n"
              "from generator.library import resolve\nfrom tests.test_deformables_labels import PouchBackend, POUCHES\n"
              "pipeline.generate(POUCHES, resolve(POUCHES), Path(sys.argv[1]), backend=PouchBackend())\n")
    result = subprocess.run([sys.executable, "-c", script, str(tmp_path / "again")], cwd=REPO, capture_output=True,
                            text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    files = [p for p in sorted(root.rglob("*")) if p.is_file() and p.name not in ("manifest.json", "timing.json")]
    assert any(p.suffix == ".ply" for p in files)
    for path in files:
        assert path.read_bytes() == (tmp_path / "again" / path.relative_to(root)).read_bytes(), path


def test_a_deformable_whose_keypoint_is_on_no_vertex_is_refused_naming_its_template():
    from generator import pipeline
    from generator.library import resolve
    from generator.recipe import sample_scene_recipe

    config = validate_config({"objects": {"count": [1, 1], "classes": {"box": 1}}}, "boxes")
    library = resolve(config)
    recipe = sample_scene_recipe(config, library, 0)
    backend = FlatBackend()
    _, physics, _ = backend.build_and_drop(recipe, config, library)
    box = recipe.objects[0].instance_id
    physics.deformed[box] = backend.meshes[box].vertices  # a box's top_center keypoint is no vertex of its mesh
    physics.poses[box] = np.eye(4)
    with pytest.raises(ConfigError, match="'box'.*no vertex"):
        pipeline.scene_geometry(recipe, physics, library)


def test_a_cloth_blocks_the_cups_on_the_box_it_covers_and_takes_cups_itself():
    from generator.config import GraspsConfig
    from generator.grasps.candidates import SamplingSettings, object_grasps, sheet_grasps
    from generator.grasps.scene import PlacedObject, scene_grasps
    from generator.labels.deformed import centre_of_mass

    cfg = GraspsConfig()
    settings = SamplingSettings.from_config(cfg)
    rest = cloth_rest()
    cloth = deformed_mesh(rest, drape(rest.vertices))
    box = trimesh.creation.box((2 * BOX_HALF, 2 * BOX_HALF, BOX_TOP))  # object frame: origin at its centre
    pose = np.eye(4)
    pose[2, 3] = BOX_TOP / 2
    grasps = scene_grasps([PlacedObject(1, pose, 0.3, box, object_grasps(box, settings, False)),
                           PlacedObject(2, np.eye(4), 0.05, cloth, sheet_grasps(cloth, rest, settings),
                                        centre_of_mass=centre_of_mass(cloth))], FLOOR, cfg)
    suction = grasps.suction
    on_top = suction.reachable & (suction.position[:, 2] > BOX_TOP - 1e-6)
    box_top = on_top & (suction.instance_id == 1)
    under = box_top & (suction.position[:, 0] < CLOTH_X[1] - cfg.suction_radius_m)
    clear = box_top & (suction.position[:, 0] > CLOTH_X[1] + cfg.suction_radius_m)
    assert under.any() and clear.any()
    assert all(2 in suction.blocked_by[k] for k in np.flatnonzero(under))  # the cloth lies on them
    assert not any(2 in suction.blocked_by[k] for k in np.flatnonzero(clear))
    # cups on the cloth over the box's top: held by nothing but the cloth, and kept
    cloth_top = on_top & (suction.instance_id == 2) & (np.abs(suction.position[:, :2]) < BOX_HALF - 0.015).all(axis=1) \
        & (suction.position[:, 0] < CLOTH_X[1] - 0.015)
    assert cloth_top.any() and suction.kept[cloth_top].all()
