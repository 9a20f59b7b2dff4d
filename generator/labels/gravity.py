"""Gravity layout (docs/labels.md, "Gravity layout"): the occlusion graph seen along gravity, so the
pick order does not depend on the viewpoint. An orthographic view looks down -Z over the bin's rim
footprint."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from generator.config import LabelsConfig
from generator.labels import layout
from generator.geometry.raster import cull_back_faces, rasterize_depth

GRAVITY_PIXEL_M = 0.002  # 2 mm per pixel over the bin footprint


@dataclass(frozen=True)
class GravityLayout:
    instance_ids: list[int]  # objects seen from above, by increasing instance_id
    occlusion: list[float]
    layers: list[int]
    edges: list[layout.OcclusionEdge]  # indices into instance_ids


def gravity_layout(meshes: dict[int, object], half_x: float, half_y: float, cfg: LabelsConfig,
                   centre: tuple[float, float] = (0.0, 0.0)) -> GravityLayout:
    """Top-down layout of world-frame meshes keyed by instance_id over the rectangle of the given
    half extents around ``centre`` (x, y)."""
    width, height = int(np.ceil(2 * half_x / GRAVITY_PIXEL_M)), int(np.ceil(2 * half_y / GRAVITY_PIXEL_M))
    f = 1.0 / GRAVITY_PIXEL_M
    K = np.array([[f, 0.0, width / 2 - f * centre[0]], [0.0, f, height / 2 + f * centre[1]], [0.0, 0.0, 1.0]])
    # Camera frame looking down: x = world x, y = -world y (image rows grow towards -y), depth = -z.
    flip = np.diag([1.0, -1.0, -1.0])
    ids = sorted(meshes)
    if not ids:  # every object left the bin
        return GravityLayout([], [], [], [])
    alone = [rasterize_depth(meshes[i].vertices @ flip.T, meshes[i].faces, K, width, height, orthographic=True,
                             cull_back_faces=cull_back_faces(meshes[i])) for i in ids]
    stack = np.stack(alone)
    nearest = np.argmin(stack, axis=0)
    seen_depth = stack.min(axis=0)
    seen = np.isfinite(seen_depth)
    visible = [(nearest == k) & seen for k in range(len(ids))]
    footprints = [np.isfinite(d) for d in alone]
    keep = [k for k in range(len(ids)) if footprints[k].any()]
    visible, footprints, alone = [visible[k] for k in keep], [footprints[k] for k in keep], [alone[k] for k in keep]
    edges = layout.occlusion_edges(visible, footprints, alone, seen_depth, cfg.relation_min_pixels)
    return GravityLayout(
        instance_ids=[ids[k] for k in keep],
        occlusion=[round(layout.occlusion(v, u), 6) for v, u in zip(visible, footprints)],
        layers=layout.layers(len(keep), edges),
        edges=edges,
    )
