"""Per-object masks of one view (docs/labels.md, "Masks"): visible V, unoccluded-by-objects U,
amodal A.

V comes from the render's instance map. A comes from rasterising each object's mesh alone at
pixel centres, with the same K and pose. U is A minus the pixels where the scene (not an object)
lies in front of the object: the bin, rasterised two-sided since an authored bin may be open,
single-sided or face inwards, and, from the render, any untagged scene part (handles modelled
apart, a table edge) seen in front of the object. Cycles' jittered first sample can still hit a
rare silhouette pixel the centre misses, so V is added to U and U to A: V ⊆ U ⊆ A exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from generator.geometry.camera import project_camera
from generator.geometry.raster import (cull_back_faces, mesh_depth_in_camera, projected_window, rasterize_depth,
                                      to_camera)

SCENE_IN_FRONT_TOLERANCE_M = 1e-4  # a surface touching the object (floor contact) does not hide it


@dataclass
class ObjectMasks:
    instance_id: int
    visible: np.ndarray  # (H, W) bool
    unoccluded: np.ndarray
    amodal: np.ndarray
    alone_depth: np.ndarray  # (H, W) planar z of the object alone, inf elsewhere
    truncated: bool  # its projection leaves the image


def view_masks(instance_map: np.ndarray, meshes: dict[int, object], bin_mesh, K: np.ndarray,
               T_cam_from_world: np.ndarray, depth: np.ndarray | None = None, lens=None) -> dict[int, ObjectMasks]:
    """Masks of every object in ``meshes`` (world-frame trimeshes keyed by instance_id).

    ``depth`` is the rendered depth (0 = no hit); with it, background pixels (instance 0) nearer
    than the object count as scene in front of it, whatever mesh the render saw there. With a
    ``lens`` (generator.geometry.lens) the meshes are rasterised on its pinhole canvas and remapped into the
    distorted image, as the render was.
    """
    height, width = instance_map.shape
    raster_K, raster_w, raster_h = (lens.ideal.K, lens.ideal.width, lens.ideal.height) if lens else (K, width, height)
    to_image = lens.remap_labels if lens else (lambda image: image)
    scene_depth = to_image(mesh_depth_in_camera(bin_mesh.vertices, bin_mesh.faces, raster_K, T_cam_from_world,
                                                raster_w, raster_h, cull_back_faces=False))
    if depth is not None:
        background = (instance_map == 0) & (depth > 0)
        scene_depth = np.where(background, np.minimum(scene_depth, depth), scene_depth)
    result = {}
    for instance_id, mesh in meshes.items():
        cam = to_camera(mesh.vertices, T_cam_from_world)
        visible = instance_map == instance_id
        amodal, unoccluded = visible.copy(), visible.copy()
        # Rasterise inside the object's projected window on the canvas the render used; full-size
        # arrays are only filled there (with a lens, the remapped canvas covers the whole image).
        alone = np.full((raster_h, raster_w), np.inf, dtype=np.float32)
        window = projected_window(cam, raster_K, raster_w, raster_h)
        if window is not None:
            crop = rasterize_depth(cam, mesh.faces, raster_K, raster_w, raster_h, window=window,
                                   cull_back_faces=cull_back_faces(mesh))
            alone[window[0]:window[1], window[2]:window[3]] = crop
        if lens:
            alone = lens.remap_labels(alone)
            if window is not None:
                crop, window = alone, (0, height, 0, width)
        if window is not None:
            y0, y1, x0, x1 = window
            amodal[y0:y1, x0:x1] |= np.isfinite(crop)
            scene_in_front = scene_depth[y0:y1, x0:x1] < crop - SCENE_IN_FRONT_TOLERANCE_M
            unoccluded[y0:y1, x0:x1] |= np.isfinite(crop) & ~scene_in_front
        uv = project_camera(K, cam, dist=lens.dist if lens else None)
        truncated = bool((cam[:, 2] <= 0).any() or not np.isfinite(uv).all() or (uv < 0).any()
                         or (uv[:, 0] > width).any() or (uv[:, 1] > height).any())
        result[instance_id] = ObjectMasks(instance_id, visible, unoccluded, amodal, alone, truncated)
    return result
