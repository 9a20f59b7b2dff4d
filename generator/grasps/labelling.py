"""The grasp labels of a scene and of its views, as the pipeline writes them.

Files (docs/labels.md, "Grasps"): ``scenes/<id>/grasps.json`` holds every candidate of the scene
in the world frame with its reach and what blocked it; ``scenes/<id>/grasps_<view>.json`` the
kept grasps of each annotated object projected into that view. ``scene.json`` ``grasps`` and
each annotation's ``grasps`` carry counts (and the annotation its best few grasps)."""

from __future__ import annotations

import numpy as np

from generator.geometry import meshes
from generator.labels import deformed
from generator.grasps.candidates import SamplingSettings, object_grasps, sheet_grasps
from generator.grasps.scene import PlacedObject, SceneGrasps, mesh_bvh, scene_grasps
from generator.grasps.views import annotation_summary, view_grasps, world_record

SCENE_FILE = "grasps.json"
KINDS = ("suction", "parallel_jaw")


def view_file(view_id: int) -> str:
    return f"grasps_{view_id:03d}.json"


def label_scene(recipe, physics, library, bin_mesh, cfg, world_meshes: dict) -> SceneGrasps:
    """Candidates per object (memoised by the library by mesh content), moved to the settled poses
    and checked. A deformable's are found on its settled sheet, per scene (``world_meshes``:
    instance_id -> world mesh, as ``pipeline.scene_geometry`` builds them)."""
    settings = SamplingSettings.from_config(cfg)
    placed = []
    for inst in recipe.objects:
        if inst.instance_id not in physics.poses:
            continue
        pose = physics.poses[inst.instance_id]
        mass = library.mass_kg(inst.template, inst.dimensions)
        if inst.instance_id in physics.deformed:
            rest = library.mesh(inst.template, inst.dimensions)
            sheet = world_meshes[inst.instance_id]
            # its frame is the world's; the weight hangs at the film's centre of mass
            placed.append(PlacedObject(inst.instance_id, np.eye(4), mass, sheet, sheet_grasps(sheet, rest, settings),
                                       centre_of_mass=deformed.centre_of_mass(sheet)))
            continue
        geometry = library.geometry(inst.template, inst.dimensions)
        digest = meshes.mesh_digest(geometry.mesh)
        bvh = library.memoised("grasp_bvh", digest, lambda: mesh_bvh(geometry.mesh))  # a mesh class recurs
        # mesh classes recur in every scene: their candidates are worth a file in the user cache
        on_disk = library.template(inst.template).mesh is not None
        candidates = library.memoised("grasp_candidates", (digest, settings),
                                      lambda: object_grasps(geometry.mesh, settings, on_disk))
        placed.append(PlacedObject(inst.instance_id, pose, mass, geometry.mesh, candidates, bvh))
    return scene_grasps(placed, bin_mesh, cfg)


def scene_file_record(scene_id: int, grasps: SceneGrasps) -> dict:
    return {"scene_id": scene_id, "frame": "world",
            **{kind: world_record(getattr(grasps, kind), kind) for kind in KINDS}}


def scene_summary(scene_id: int, grasps: SceneGrasps) -> dict:
    """scene.json ``grasps``: where the grasps are and how many survived each check, per type."""
    summary = {"file": f"scenes/{scene_id:06d}/{SCENE_FILE}"}
    for kind in KINDS:
        table = getattr(grasps, kind)
        checked = [b for b in table.blocked_by if b is not None]
        summary[kind] = {"candidates": len(table.score), "reachable": int(table.reachable.sum()),
                         "collision_free": sum(1 for b in checked if not b),
                         "kept_per_object": {str(i): int(np.sum(table.kept & (table.instance_id == i)))
                                             for i in sorted(set(table.instance_id.tolist()))}}
    return summary


def label_view(grasps: SceneGrasps, scene_id: int, view_id: int, image_id: int, annotation_ids: dict[int, int],
               K, T_cam_from_world, instance_map, depth, cfg, depth_tol: float,
               dist=None) -> tuple[dict, dict[int, dict]]:
    """(the view's grasp file record, instance_id -> the annotation's ``grasps`` summary) for the
    annotated objects (``annotation_ids``: instance_id -> annotation id); ``dist``: the lens distortion."""
    per_object = view_grasps(grasps, sorted(annotation_ids), K, T_cam_from_world, instance_map, depth, cfg, depth_tol,
                             dist)
    record = {"scene_id": scene_id, "view_id": view_id, "image_id": image_id,
              "objects": [{"annotation_id": annotation_ids[i], "instance_id": i, **per_object[i]}
                          for i in sorted(annotation_ids)]}
    return record, {i: annotation_summary(per_object[i], cfg.per_annotation) for i in annotation_ids}
