"""Per-object masks of one view (SPEC 2): visible V, unoccluded-by-objects U, amodal A.

V comes from the render's instance map. A and U come from rasterising each object's mesh alone
(and the bin), with the same K and pose; they agree with Cycles' first-sample object index to the
pixel, and V is added to U and U to A so that V ⊆ U ⊆ A holds exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from generator.camera import project
from generator.labels.raster import mesh_depth_in_camera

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
        alone = mesh_depth_in_camera(mesh.vertices, mesh.faces, K, T_cam_from_world, width, height)
        visible = instance_map == instance_id
        amodal = np.isfinite(alone) | visible
        unoccluded = (amodal & ~(bin_depth < alone - BIN_IN_FRONT_TOLERANCE_M)) | visible
        uv, _ = project(K, T_cam_from_world, mesh.vertices)
        truncated = bool((uv[:, 0] < 0).any() or (uv[:, 0] > width).any() or (uv[:, 1] < 0).any()
                         or (uv[:, 1] > height).any())
        result[instance_id] = ObjectMasks(instance_id, visible, unoccluded, amodal, alone, truncated)
    return result
