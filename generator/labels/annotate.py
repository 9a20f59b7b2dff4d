"""All labels of one view from its instance map and the masks of objects alone."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from generator.config import LabelsConfig
from generator.labels import layout
from generator.labels.instances import VisibleInstance, coco_bbox, encode_rle, visible_instances
from generator.labels.masks import ObjectMasks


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


@dataclass(frozen=True)
class ViewLabels:
    objects: list[ObjectLabels]  # annotated objects, by increasing instance_id
    edges: list[layout.OcclusionEdge]  # indices into objects
    relation_matrix: np.ndarray
    difficulty: int


def label_view(instance_map: np.ndarray, masks: dict[int, ObjectMasks], category_of: dict[int, int],
               min_visible_pixels: int, cfg: LabelsConfig) -> ViewLabels:
    visible = visible_instances(instance_map, min_visible_pixels)
    chosen = [masks[v.instance_id] for v in visible]
    edges = layout.occlusion_edges([m.visible for m in chosen], [m.unoccluded for m in chosen],
                                   [m.alone_depth for m in chosen], cfg.relation_min_pixels)
    layer_of = layout.layers(len(chosen), edges)
    objects = []
    for v, m, layer in zip(visible, chosen, layer_of):
        pieces = layout.fragments(m.visible, cfg.fragment_min_pixels, cfg.fragment_min_fraction)
        objects.append(ObjectLabels(
            visible=v, amodal_rle=encode_rle(m.amodal), amodal_bbox=coco_bbox(m.amodal),
            occlusion=round(layout.occlusion(m.visible, m.unoccluded), 6),
            visib_fract=round(float(m.visible.sum() / m.amodal.sum()), 6),
            layer=layer, complete=pieces <= 1, num_fragments=pieces, truncated=m.truncated,
        ))
    level = layout.difficulty(layer_of, [o.occlusion for o in objects], [o.complete for o in objects],
                              [category_of[v.instance_id] for v in visible], cfg.level1_layer_limit)
    return ViewLabels(objects, edges, layout.relation_matrix(len(chosen), edges), level)
