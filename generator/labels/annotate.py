"""All labels of one view from its instance map and the masks of objects alone.

The occlusion graph and the layers are computed over every object seen in the view, annotated or
not (an object under ``min_visible_pixels`` still lies on top of others); the relation matrix, the
image's edge list and the difficulty cover the annotated objects (docs/labels.md, "Occlusion graph").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from generator.config import LabelsConfig
from generator.labels import layout
from generator.labels.keypoints import keypoint_triplets, pose_record
from generator.geometry.superquadrics import canonical
from generator.labels.instances import VisibleInstance, coco_bbox, encode_rle, visible_instances
from generator.labels.masks import ObjectMasks


@dataclass(frozen=True)
class SceneObject:
    """What the labels need of one settled object."""

    category_id: int
    T_world_from_object: np.ndarray
    keypoints: np.ndarray  # (K, 3) in the object frame
    superquadrics: list  # Superquadric parts in the object frame
    # a deformable item: its frame is the world (identity pose), its keypoints and parts those of
    # its settled sheet (generator.labels.deformed); it has no rigid pose
    deformable: bool = False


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
    pose: dict | None  # None for a deformable item
    superquadrics: list[dict]  # canonical parts in the camera frame
    deformable: bool = False


def annotation_fields(labels: ObjectLabels) -> dict:
    """The object's labels as its COCO annotation holds them, after the COCO core (docs/labels.md)."""
    return {
        "amodal_segmentation": labels.amodal_rle,
        "amodal_bbox": list(labels.amodal_bbox),
        "truncated": labels.truncated,
        "occlusion": labels.occlusion,
        "visib_fract": labels.visib_fract,
        "layer": labels.layer,
        "complete": labels.complete,
        "num_fragments": labels.num_fragments,
        "keypoints": labels.keypoints,
        "num_keypoints": labels.num_keypoints,
        **({"deformable": True} if labels.deformable else {}),  # rigid annotations stay as they were
        "pose": labels.pose,
        "superquadrics": labels.superquadrics,
    }


@dataclass(frozen=True)
class ViewGraph:
    """The occlusion graph over every object with a visible pixel, annotated or not."""

    instance_ids: list[int]  # by increasing instance_id
    occlusion: list[float]
    layers: list[int]
    edges: list[layout.OcclusionEdge]  # indices into instance_ids


@dataclass(frozen=True)
class ViewLabels:
    objects: list[ObjectLabels]  # annotated objects, by increasing instance_id
    edges: list[layout.OcclusionEdge]  # between annotated objects, indices into objects
    relation_matrix: np.ndarray
    difficulty: int
    graph: ViewGraph


def label_view(instance_map: np.ndarray, depth: np.ndarray, masks: dict[int, ObjectMasks],
               objects: dict[int, SceneObject], K: np.ndarray, T_cam_from_world: np.ndarray,
               min_visible_pixels: int, cfg: LabelsConfig, dist: np.ndarray | None = None) -> ViewLabels:
    """Labels of one view; ``masks`` holds every object of the scene (the graph needs the hidden ones).
    ``dist``: the lens distortion of the image (keypoints are projected through it)."""
    visible = visible_instances(instance_map, min_visible_pixels)
    seen = [i for i in sorted(masks) if masks[i].visible.any()]
    nodes = [masks[i] for i in seen]
    graph_edges = layout.occlusion_edges([m.visible for m in nodes], [m.unoccluded for m in nodes],
                                         [m.alone_depth for m in nodes], depth, cfg.relation_min_pixels)
    graph_layers = layout.layers(len(nodes), graph_edges)
    graph = ViewGraph(seen, [round(layout.occlusion(m.visible, m.unoccluded), 6) for m in nodes], graph_layers,
                      graph_edges)
    # The annotated objects as a sub-list of the graph's nodes, and the edges between them.
    node_of = {instance_id: k for k, instance_id in enumerate(seen)}
    chosen_nodes = [node_of[v.instance_id] for v in visible]
    index_of = {node: k for k, node in enumerate(chosen_nodes)}
    edges = [layout.OcclusionEdge(index_of[e.occluder], index_of[e.occluded], e.pixels, e.depth_diff)
             for e in graph_edges if e.occluder in index_of and e.occluded in index_of]
    layer_of = [graph_layers[node] for node in chosen_nodes]
    labelled = []
    for v, node, layer in zip(visible, chosen_nodes, layer_of):
        m = nodes[node]
        pieces = layout.fragments(m.visible, cfg.fragment_min_pixels, cfg.fragment_min_fraction)
        obj = objects[v.instance_id]
        T_world_from_object = obj.T_world_from_object
        keypoints_world = obj.keypoints @ T_world_from_object[:3, :3].T + T_world_from_object[:3, 3]
        T_cam_from_object = T_cam_from_world @ T_world_from_object
        triplets, count = keypoint_triplets(keypoints_world, K, T_cam_from_world, depth, instance_map,
                                            v.instance_id, cfg.keypoint_depth_tol_m, dist)
        labelled.append(ObjectLabels(
            visible=v, amodal_rle=encode_rle(m.amodal), amodal_bbox=coco_bbox(m.amodal),
            occlusion=graph.occlusion[node],
            visib_fract=round(float(m.visible.sum() / m.amodal.sum()), 6),
            layer=layer, complete=pieces <= 1, num_fragments=pieces, truncated=m.truncated,
            keypoints=triplets, num_keypoints=count,
            pose=None if obj.deformable else pose_record(T_cam_from_world, T_world_from_object),
            superquadrics=[canonical(p.transformed(T_cam_from_object)).to_record() for p in obj.superquadrics],
            deformable=obj.deformable,
        ))
    level = layout.difficulty(layer_of, [o.occlusion for o in labelled], [o.complete for o in labelled],
                              [objects[v.instance_id].category_id for v in visible], cfg.level1_layer_limit)
    return ViewLabels(labelled, edges, layout.relation_matrix(len(labelled), edges), level, graph)
