"""All labels of one view from its instance map and the masks of objects alone."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from generator.config import LabelsConfig
from generator.labels import layout
from generator.labels.keypoints import keypoint_triplets, pose_record
from generator.labels.superquadrics import canonical
from generator.labels.instances import VisibleInstance, coco_bbox, encode_rle, visible_instances
from generator.labels.masks import ObjectMasks


@dataclass(frozen=True)
class SceneObject:
    """What the labels need of one settled object."""

    category_id: int
    T_world_from_object: np.ndarray
    keypoints: np.ndarray  # (K, 3) in the object frame
    superquadrics: list  # Superquadric parts in the object frame


@dataclass(frozen=True)
class ObjectLabels:
    visible: VisibleInstance
    amodal_rle: dict
    amodal_bbox: tuple[int, int, int, int]
    occlusion: float
    visib_fract: float
    layer: int
    complete: bool
    num_fragments: int
    truncated: bool
    keypoints: list[float]
    num_keypoints: int
    pose: dict
    superquadrics: list[dict]  # canonical parts in the camera frame


@dataclass(frozen=True)
class ViewLabels:
    objects: list[ObjectLabels]  # annotated objects, by increasing instance_id
    edges: list[layout.OcclusionEdge]  # indices into objects
    relation_matrix: np.ndarray
    difficulty: int


def label_view(instance_map: np.ndarray, depth: np.ndarray, masks: dict[int, ObjectMasks],
               objects: dict[int, SceneObject], K: np.ndarray, T_cam_from_world: np.ndarray,
               min_visible_pixels: int, cfg: LabelsConfig) -> ViewLabels:
    visible = visible_instances(instance_map, min_visible_pixels)
    chosen = [masks[v.instance_id] for v in visible]
    edges = layout.occlusion_edges([m.visible for m in chosen], [m.unoccluded for m in chosen],
                                   [m.alone_depth for m in chosen], cfg.relation_min_pixels)
    layer_of = layout.layers(len(chosen), edges)
    labelled = []
    for v, m, layer in zip(visible, chosen, layer_of):
        pieces = layout.fragments(m.visible, cfg.fragment_min_pixels, cfg.fragment_min_fraction)
        obj = objects[v.instance_id]
        T_world_from_object = obj.T_world_from_object
        keypoints_world = obj.keypoints @ T_world_from_object[:3, :3].T + T_world_from_object[:3, 3]
        T_cam_from_object = T_cam_from_world @ T_world_from_object
        triplets, count = keypoint_triplets(keypoints_world, K, T_cam_from_world, depth, instance_map,
                                            v.instance_id, cfg.keypoint_depth_tol_m)
        labelled.append(ObjectLabels(
            visible=v, amodal_rle=encode_rle(m.amodal), amodal_bbox=coco_bbox(m.amodal),
            occlusion=round(layout.occlusion(m.visible, m.unoccluded), 6),
            visib_fract=round(float(m.visible.sum() / m.amodal.sum()), 6),
            layer=layer, complete=pieces <= 1, num_fragments=pieces, truncated=m.truncated,
            keypoints=triplets, num_keypoints=count, pose=pose_record(T_cam_from_world, T_world_from_object),
            superquadrics=[canonical(p.transformed(T_cam_from_object)).to_record() for p in obj.superquadrics],
        ))
    level = layout.difficulty(layer_of, [o.occlusion for o in labelled], [o.complete for o in labelled],
                              [objects[v.instance_id].category_id for v in visible], cfg.level1_layer_limit)
    return ViewLabels(labelled, edges, layout.relation_matrix(len(chosen), edges), level)
