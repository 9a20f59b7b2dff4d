"""Keypoints in COCO form and 6D poses per annotation, from geometry and the render
(docs/labels.md, "Keypoints" and "Poses")."""

from __future__ import annotations

import numpy as np

from generator.errors import ConfigError
from generator.geometry.camera import project
from generator.io.jsonfile import rounded


def keypoint_triplets(points_world: np.ndarray, K: np.ndarray, T_cam_from_world: np.ndarray, depth: np.ndarray,
                      instance_map: np.ndarray, instance_id: int, depth_tol_m: float,
                      dist: np.ndarray | None = None) -> tuple[list[float], int]:
    """([x1, y1, v1, ...], num_keypoints) in continuous pixel coordinates.

    v = 0 (and x = y = 0): outside the image or behind the camera; v = 2: the pixel shows this
    object at the keypoint's depth (within ``depth_tol_m``); v = 1: inside the image but hidden.
    ``dist``: the lens distortion the image was taken with (generator.geometry.lens).
    """
    height, width = depth.shape
    uv, z = project(K, T_cam_from_world, points_world, dist)
    triplets: list[float] = []
    for (u, v), zk in zip(uv, z):
        if zk <= 0 or not (0 <= u < width and 0 <= v < height):
            triplets += [0.0, 0.0, 0]
            continue
        col, row = int(u), int(v)
        seen = instance_map[row, col] == instance_id and abs(float(depth[row, col]) - zk) <= depth_tol_m
        triplets += [round(float(u), 3), round(float(v), 3), 2 if seen else 1]
    return triplets, sum(1 for k in triplets[2::3] if k > 0)


def pose_record(T_cam_from_world: np.ndarray, T_world_from_object: np.ndarray) -> dict:
    """Model-to-camera rotation and translation (metres; docs/labels.md, "Poses")."""
    T = T_cam_from_world @ T_world_from_object
    return {"R": rounded(T[:3, :3]), "t": rounded(T[:3, 3])}


KEYPOINT_ON_VERTEX_M = 1e-9  # a deformable's keypoints are rest-mesh vertices (docs/labels.md, "Deformable items")


def keypoint_vertices(rest_vertices: np.ndarray, keypoints: np.ndarray, template: str) -> np.ndarray:
    """The index of the rest-mesh vertex each keypoint of a deformable sits on, so that it follows
    the sheet; a keypoint on no vertex is an error naming the template."""
    rest = np.asarray(rest_vertices, float)
    found = []
    for k, point in enumerate(np.asarray(keypoints, float)):
        distance = np.linalg.norm(rest - point, axis=1)
        nearest = int(np.argmin(distance)) if len(rest) else -1
        if nearest < 0 or distance[nearest] > KEYPOINT_ON_VERTEX_M:
            raise ConfigError(f"template {template!r}: keypoint {k} at {np.round(point, 6).tolist()} lies on no vertex "
                              f"of its rest mesh (a deformable's keypoints must be vertices)")
        found.append(nearest)
    return np.asarray(found, dtype=np.int64)
