"""Grasps of one view: the scene's kept grasps of each annotated object projected into the image.

Suction: the contact's pixel and depth, the approach in the camera frame, and whether the
render shows the contact. Parallel jaw: the oriented rectangle of the Cornell / Jacquard
convention (centre, angle, width, height in pixels), the 6-DoF gripper pose in the camera
frame, and whether each contact is seen."""

from __future__ import annotations

import numpy as np

from generator.geometry.camera import project
from generator.grasps.scene import SceneGrasps, WorldGrasps

DIGITS = 6


def _seen(uv: np.ndarray, z: np.ndarray, instance_id: int, instance_map: np.ndarray, depth: np.ndarray,
          tol: float) -> np.ndarray:
    """The pixel holding each point shows this object at the point's depth (the keypoint rule)."""
    h, w = instance_map.shape
    cols, rows = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    inside = (z > 0) & (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
    seen = np.zeros(len(uv), bool)
    r, c = rows[inside], cols[inside]
    seen[inside] = (instance_map[r, c] == instance_id) & (np.abs(depth[r, c] - z[inside]) <= tol)
    return seen


def jaw_rectangles(K: np.ndarray, T_cam_from_world: np.ndarray, centres: np.ndarray, rotations: np.ndarray,
                   widths: np.ndarray, finger_width: float, dist: np.ndarray | None = None) -> np.ndarray:
    """(N, 5) rectangles [cx, cy, angle_deg, width, height]: the centre's pixel; the angle and
    width of the segment between the projected contacts (centre -/+ width/2 along the closing
    axis), angle in (-90, 90] degrees from the image x axis towards y (down); the height is the
    projected length of the fingers' width (along the gripper's third axis)."""
    closing, third = rotations[:, :, 1], rotations[:, :, 2]
    ends = [centres - closing * widths[:, None] / 2, centres + closing * widths[:, None] / 2,
            centres - third * finger_width / 2, centres + third * finger_width / 2]
    uv = [project(K, T_cam_from_world, e, dist)[0] if len(e) else np.zeros((0, 2)) for e in [centres, *ends]]
    along = uv[2] - uv[1]
    angle = np.degrees(np.arctan2(along[:, 1], along[:, 0]))
    angle = np.where(angle <= -90, angle + 180, np.where(angle > 90, angle - 180, angle))
    return np.column_stack([uv[0], angle, np.linalg.norm(along, axis=1), np.linalg.norm(uv[4] - uv[3], axis=1)])


def rectangle_corners(rect) -> np.ndarray:
    """(4, 2) corners of a [cx, cy, angle_deg, width, height] rectangle."""
    cx, cy, angle, width, height = rect
    a = np.radians(angle)
    along, across = np.array([np.cos(a), np.sin(a)]), np.array([-np.sin(a), np.cos(a)])
    return np.array([[cx, cy] + sa * width / 2 * along + sb * height / 2 * across
                     for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1))])


def _r(values):
    """Rounded for JSON; a point the lens model cannot image (camera.project_camera: NaN) is null."""
    rounded = np.round(np.asarray(values, float), DIGITS)
    if not np.isnan(rounded).any():
        return rounded.tolist()
    if rounded.ndim > 1:
        return [_r(row) for row in rounded]
    return [None if np.isnan(v) else float(v) for v in rounded]


def view_grasps(grasps: SceneGrasps, instance_ids: list[int], K: np.ndarray, T_cam_from_world: np.ndarray,
                instance_map: np.ndarray, depth: np.ndarray, cfg, depth_tol: float,
                dist: np.ndarray | None = None) -> dict[int, dict]:
    """instance_id -> {"suction": [...], "parallel_jaw": [...]}, the kept grasps of each listed
    object in this view, best score first (ties by grasp id); ``id`` indexes the scene's grasp list."""
    R_cw = T_cam_from_world[:3, :3]
    out = {i: {"suction": [], "parallel_jaw": []} for i in instance_ids}
    for kind, table in (("suction", grasps.suction), ("parallel_jaw", grasps.parallel_jaw)):
        chosen = np.flatnonzero(table.kept & np.isin(table.instance_id, instance_ids))
        chosen = chosen[np.lexsort((chosen, -table.score[chosen]))]
        if not len(chosen):
            continue
        uv, z = project(K, T_cam_from_world, table.position[chosen], dist)
        rects = jaw_rectangles(K, T_cam_from_world, table.position[chosen], table.rotation[chosen],
                               table.width[chosen], cfg.jaw_finger_width_m, dist)
        contacts = table.contacts[chosen].reshape(-1, 3)
        cuv, cz = project(K, T_cam_from_world, contacts, dist)
        for k, g in enumerate(chosen):
            iid = int(table.instance_id[g])
            seen = _seen(cuv[2 * k:2 * k + 2], cz[2 * k:2 * k + 2], iid, instance_map, depth, depth_tol)
            record = {"id": int(g), "score": round(float(table.score[g]), DIGITS)}
            if kind == "suction":
                record.update(pixel=_r(uv[k]), depth=round(float(z[k]), DIGITS), approach=_r(R_cw @ table.approach[g]),
                              visible=bool(seen[0] and z[k] > 0))
            else:
                record.update(rect=_r(rects[k]), width_m=round(float(table.width[g]), DIGITS),
                              min_friction=round(float(table.quality[g]), DIGITS),
                              pose={"R": _r(R_cw @ table.rotation[g]),
                                    "t": _r(R_cw @ table.position[g] + T_cam_from_world[:3, 3])},
                              contacts=_r(cuv[2 * k:2 * k + 2]), contacts_visible=[bool(v) for v in seen])
            out[iid][kind].append(record)
    return out


def annotation_summary(per_object: dict, best: int) -> dict:
    """What an annotation carries: counts and the ``best`` grasps of each type (for previews)."""
    return {"suction": len(per_object["suction"]), "parallel_jaw": len(per_object["parallel_jaw"]),
            "best_suction": [{k: g[k] for k in ("id", "pixel", "score", "visible")} for g in per_object["suction"][:best]],
            "best_parallel_jaw": [{k: g[k] for k in ("id", "rect", "score")} for g in per_object["parallel_jaw"][:best]]}


def world_record(table: WorldGrasps, kind: str) -> list[dict]:
    """The scene file's rows of one type: every candidate with its reach and what blocked it."""
    rows = []
    for k in range(len(table.score)):
        row = {"id": k, "instance_id": int(table.instance_id[k]), "position": _r(table.position[k]),
               "R": _r(table.rotation[k]), "score": round(float(table.score[k]), DIGITS),
               "reachable": bool(table.reachable[k]), "blocked_by": table.blocked_by[k],
               "kept": bool(table.kept[k])}
        if kind == "parallel_jaw":
            row.update(width_m=round(float(table.width[k]), DIGITS), contacts=_r(table.contacts[k]),
                       min_friction=round(float(table.quality[k]), DIGITS))
        else:
            row["seal_deviation_m"] = round(float(table.quality[k]), DIGITS)
        rows.append(row)
    return rows
