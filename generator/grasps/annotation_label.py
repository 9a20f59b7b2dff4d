"""Grasps as a per-annotation label (an entry of ``generator.annotations.ANNOTATION_LABELS``): the
candidates of each scene, and per view each annotated object's grasp summary (its annotation's
``grasps``) with the view's grasp file; ``labelling`` computes them (docs/labels.md, "Grasps")."""

from __future__ import annotations

from generator.grasps import labelling


def enabled(config) -> bool:
    return config.grasps.enabled


def label_scene(scene):
    """``scene``: ``generator.annotations.SceneInputs``."""
    return labelling.label_scene(scene.recipe, scene.physics, scene.library, scene.bin_mesh, scene.config.grasps,
                                 scene.meshes)


def label_view(grasps, view) -> tuple[dict[int, dict], dict[str, dict]]:
    """``view``: ``generator.annotations.ViewInputs``."""
    camera = view.view
    record, summaries = labelling.label_view(
        grasps, view.recipe.scene_id, camera.view_id, view.image_id, view.annotation_ids, camera.intrinsics.K,
        camera.T_cam_from_world, view.rendered.instance_map, view.rendered.depth, view.config.grasps,
        view.config.labels.keypoint_depth_tol_m, view.dist)
    return ({instance_id: {"grasps": summary} for instance_id, summary in summaries.items()},
            {labelling.view_file(camera.view_id): record})


def scene_files(grasps, scene_id: int) -> dict[str, dict]:
    return {labelling.SCENE_FILE: labelling.scene_file_record(scene_id, grasps)}


def scene_summary(grasps, scene_id: int) -> dict:
    return labelling.scene_summary(scene_id, grasps)
