"""Per-object masks of one view (SPEC 2): visible V, unoccluded-by-objects U, amodal A.

V comes from the render's instance map. A and U come from rasterising each object's mesh alone
(and the bin) at pixel centres, with the same K and pose; Cycles' jittered first sample can still
hit a rare silhouette pixel the centre misses, so V is added to U and U to A: V ⊆ U ⊆ A exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from generator.labels.raster import mesh_depth_in_camera, projected_window, rasterize_depth, to_camera

BIN_IN_FRONT_TOLERANCE_M = 1e-4


@dataclass
class ObjectMasks:
    instance_id: int
    visible: np.ndarray  # (H, W) bool
    unoccluded: np.ndarray
    amodal: np.ndarray
    alone_depth: np.ndarray  # (H, W) planar z of the object alone, inf elsewhere
    truncated: bool  # its projection leaves the image


def view_masks(instance_map: np.ndarray, meshes: dict[int, object], bin_mesh, K: np.ndarray,
               T_cam_from_world: np.ndarray) -> dict[int, ObjectMasks]:
    """Masks of every object in ``meshes`` (world-frame trimeshes keyed by instance_id)."""
    height, width = instance_map.shape
    bin_depth = mesh_depth_in_camera(bin_mesh.vertices, bin_mesh.faces, K, T_cam_from_world, width, height)
    result = {}
    for instance_id, mesh in meshes.items():
        # Work inside the object's projected window; full-image arrays are only filled there.
        cam = to_camera(mesh.vertices, T_cam_from_world)
        window = projected_window(cam, K, width, height)
        visible = instance_map == instance_id
        amodal, unoccluded = visible.copy(), visible.copy()
        alone = np.full((height, width), np.inf, dtype=np.float32)
        if window is not None:
            y0, y1, x0, x1 = window
            crop = rasterize_depth(cam, mesh.faces, K, width, height, window=window)
            amodal[y0:y1, x0:x1] |= np.isfinite(crop)
            unoccluded[y0:y1, x0:x1] |= np.isfinite(crop) & ~(bin_depth[y0:y1, x0:x1] < crop - BIN_IN_FRONT_TOLERANCE_M)
            alone[y0:y1, x0:x1] = crop
        uv = cam[:, :2] / cam[:, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
        truncated = bool((cam[:, 2] <= 0).any() or (uv < 0).any() or (uv[:, 0] > width).any()
                         or (uv[:, 1] > height).any())
        result[instance_id] = ObjectMasks(instance_id, visible, unoccluded, amodal, alone, truncated)
    return result
