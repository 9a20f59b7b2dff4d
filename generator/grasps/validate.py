"""What ``validate`` checks of a scene's grasp files (docs/labels.md, "Grasps"): their schema, ids,
instance ids of the scene's objects, contacts on their object's drawn surface, the scene record's
counts, and per view grasps that are kept rows of the annotated object they are listed under."""

from __future__ import annotations

from typing import Literal, Optional

import numpy as np
import trimesh
from pydantic import BaseModel, ConfigDict, StrictBool, StrictFloat, StrictInt, ValidationError

from generator.errors import DatasetError
from generator.grasps.labelling import KINDS, view_file
from generator.io import dataset_files
from generator.io.jsonfile import read_json

CONTACT_TOL_M = 1e-4  # the files round to 1 um; the candidates lie on the mesh's triangles
ROTATION_TOL = 1e-5  # R is rounded to 6 decimals

Vector = tuple[StrictFloat, StrictFloat, StrictFloat]  # JSON numbers: an int is a float, a string is not
Matrix = tuple[Vector, Vector, Vector]


class _Record(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class _Row(_Record):
    id: StrictInt
    instance_id: StrictInt
    position: Vector
    R: Matrix
    score: StrictFloat
    reachable: StrictBool
    blocked_by: Optional[list[StrictInt | Literal["bin", "table"]]]
    kept: StrictBool


class SuctionRow(_Row):
    seal_deviation_m: StrictFloat


class JawRow(_Row):
    width_m: StrictFloat
    contacts: tuple[Vector, Vector]
    min_friction: StrictFloat


class SceneGraspFile(_Record):
    scene_id: StrictInt
    frame: Literal["world"]
    suction: list[SuctionRow]
    parallel_jaw: list[JawRow]


class _ViewGrasp(BaseModel):
    model_config = ConfigDict(extra="allow")  # the projected fields are the view's (docs/labels.md)
    id: StrictInt
    score: StrictFloat


class _ViewObject(_Record):
    annotation_id: StrictInt
    instance_id: StrictInt
    suction: list[_ViewGrasp]
    parallel_jaw: list[_ViewGrasp]


class ViewGraspFile(_Record):
    scene_id: StrictInt
    view_id: StrictInt
    image_id: StrictInt
    objects: list[_ViewObject]


def _parsed(model, data, where: str):
    """(the model, None) or (None, one line naming the first field that is wrong)."""
    try:
        return model.model_validate(data), None
    except ValidationError as exc:
        first = exc.errors()[0]
        field = ".".join(str(p) for p in first["loc"]) or "(top level)"
        return None, f"{where}: {field}: {first['msg']}"


def _row_problems(where: str, kind: str, rows: list, objects: set[int]) -> list[str]:
    problems = []
    for k, row in enumerate(rows):
        label = f"{where}: {kind} {k}"
        if row.id != k:
            problems.append(f"{label}: id {row.id}, expected its index {k}")
        if row.instance_id not in objects:
            problems.append(f"{label}: instance_id {row.instance_id} is not an object of the scene")
        R = np.asarray(row.R)
        if not np.allclose(R.T @ R, np.eye(3), atol=ROTATION_TOL) or np.linalg.det(R) < 0:
            problems.append(f"{label}: R is not a rotation")
        if not 0.0 <= row.score <= 1.0:
            problems.append(f"{label}: score {row.score} outside [0, 1]")
        if (row.blocked_by is None) == row.reachable:
            problems.append(f"{label}: blocked_by must be null exactly where the grasp is not reachable")
        if row.kept != (row.reachable and row.blocked_by == []):
            problems.append(f"{label}: kept must be reachable and blocked by nothing")
        for name in ("seal_deviation_m", "width_m", "min_friction"):
            if getattr(row, name, 0.0) < 0:
                problems.append(f"{label}: {name} is negative")
    return problems


def _off_surface(where: str, table: SceneGraspFile, meshes: dict[int, trimesh.Trimesh]) -> list[str]:
    """Contacts (the suction position, the jaw's two contacts) farther than CONTACT_TOL_M from
    their object's drawn surface, the first of each object and type named."""
    problems = []
    for kind in KINDS:
        for instance_id, mesh in meshes.items():
            rows = [r for r in getattr(table, kind) if r.instance_id == instance_id]
            if not rows:
                continue
            points = np.array([[r.position] if kind == "suction" else r.contacts for r in rows]).reshape(-1, 3)
            _, distance, _ = trimesh.proximity.closest_point(mesh, points)
            far = np.flatnonzero(distance > CONTACT_TOL_M)
            if len(far):
                row = rows[far[0] // (1 if kind == "suction" else 2)]
                problems.append(f"{where}: {kind} {row.id}: contact {distance[far[0]] * 1000:.3f} mm from the "
                                f"surface of object {instance_id} ({len(far)} of its contacts beyond "
                                f"{CONTACT_TOL_M * 1000} mm)")
    return problems


def _summary_problems(where: str, summary: dict, table: SceneGraspFile) -> list[str]:
    problems = []
    for kind in KINDS:
        rows = getattr(table, kind)
        expected = {"candidates": len(rows), "reachable": sum(r.reachable for r in rows),
                    "collision_free": sum(r.blocked_by == [] for r in rows),
                    "kept_per_object": {str(i): sum(r.kept and r.instance_id == i for r in rows)
                                        for i in sorted({r.instance_id for r in rows})}}
        counts = summary.get(kind)
        stated = {k: counts.get(k) for k in expected} if isinstance(counts, dict) else {}
        for key in expected:
            if stated[key] != expected[key]:
                problems.append(f"{where}: grasps.{kind}.{key} differs from {summary.get('file')}")
    return problems


def _view_problems(dataset, scene_id: int, image: dict, table: SceneGraspFile) -> list[str]:
    name = view_file(image["view_id"])
    where = f"scene {scene_id}: {name}"
    try:
        view, problem = _parsed(ViewGraspFile, read_json(dataset.scene_file(scene_id, name)), where)
    except DatasetError as exc:
        return [f"{where}: {exc}"]
    if problem:
        return [problem]
    problems = []
    if (view.scene_id, view.view_id, view.image_id) != (scene_id, image["view_id"], image["id"]):
        problems.append(f"{where}: scene_id, view_id, image_id differ from the image record")
    annotations = {a["id"]: a for a in dataset.annotations_by_image.get(image["id"], [])}
    if sorted(o.annotation_id for o in view.objects) != sorted(annotations):
        problems.append(f"{where}: objects differ from the image's annotations")
    for obj in view.objects:
        annotation = annotations.get(obj.annotation_id)
        if not isinstance(annotation, dict):
            continue  # reported above: not an annotation of the image
        if annotation.get("instance_id") != obj.instance_id:
            problems.append(f"{where}: annotation {obj.annotation_id} is not of instance {obj.instance_id}")
        for kind in KINDS:
            rows = getattr(table, kind)
            for grasp in getattr(obj, kind):
                row = rows[grasp.id] if 0 <= grasp.id < len(rows) else None
                if row is None or not row.kept or row.instance_id != obj.instance_id:
                    problems.append(f"{where}: {kind} grasp {grasp.id} of instance {obj.instance_id} is not a kept "
                                    f"grasp of that object in the scene's file")
            counts = annotation.get("grasps")
            if not isinstance(counts, dict) or counts.get(kind) != len(getattr(obj, kind)):
                problems.append(f"{where}: annotation {obj.annotation_id} grasps.{kind} differs from the view's list")
    return problems


def check_scene(dataset, scene_id: int) -> list[str]:
    """Every problem of the scene's grasp files ([] when the scene has none: generated without grasps)."""
    summary = dataset.scene(scene_id).get("grasps")
    if not summary:
        return []
    name = summary.get("file") if isinstance(summary, dict) else None
    where = f"scene {scene_id}: {name}"
    if not isinstance(name, str):
        return [f"scene {scene_id}: {dataset_files.SCENE_RECORD}: grasps.file: expected the grasp file's path"]
    try:
        table, problem = _parsed(SceneGraspFile, read_json(dataset.file(name)), where)
    except DatasetError as exc:
        return [f"{where}: {exc}"]
    if problem:
        return [problem]
    if table.scene_id != scene_id:
        return [f"{where}: scene_id {table.scene_id}, expected {scene_id}"]
    objects = set(dataset.poses(scene_id))
    problems = [p for kind in KINDS for p in _row_problems(where, kind, getattr(table, kind), objects)]
    problems += _summary_problems(f"scene {scene_id}: {dataset_files.SCENE_RECORD}", summary, table)
    recipes = dataset.objects(scene_id)
    if all(isinstance(o.get("template"), str) and isinstance(o.get("dimensions"), dict) for o in recipes.values()):
        problems += _off_surface(where, table, dataset.world_meshes(scene_id))
    else:
        problems.append(f"scene {scene_id}: {dataset_files.SCENE_RECORD}: recipe.objects: expected a template name "
                        f"and dimensions per object (the contacts were not checked)")
    for image in dataset.scene_images(scene_id):
        problems += _view_problems(dataset, scene_id, image, table)
    return problems
