"""The records a dataset stores, and the one route of a per-annotation label (docs/labels.md).

``ANNOTATION_LABELS`` lists every label a COCO annotation carries after its COCO core (id, image_id,
category_id, instance_id, bbox, segmentation, area, iscrowd), in the order of their fields. A new label
is a file of its own (its functions) plus an entry here: per scene it may compute a state
(``label_scene``), per view it gives each annotated object its fields and may write files into the
scene folder (``label_view``), and per scene it may write files and a field of ``scene.json``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from generator.backend import PhysicsResult, RenderedView
from generator.config import Config
from generator.grasps import annotation_label as grasp_label
from generator.labels import annotate
from generator.library import Library
from generator.recipe import SceneRecipe, View


@dataclass(frozen=True)
class SceneInputs:
    """What a label may read of a settled scene."""

    recipe: SceneRecipe
    physics: PhysicsResult
    library: Library
    meshes: dict  # instance_id -> world-frame mesh of each object in the bin
    bin_mesh: object
    config: Config


@dataclass(frozen=True)
class ViewInputs:
    """What a label may read of one rendered view."""

    recipe: SceneRecipe
    view: View
    image_id: int
    annotation_ids: dict[int, int]  # instance_id -> annotation id, of the annotated objects
    labels: annotate.ViewLabels
    rendered: RenderedView
    config: Config
    dist: np.ndarray | None  # the lens distortion of the image


@dataclass(frozen=True)
class AnnotationLabel:
    """One entry of the table: its functions (a file of their own)."""

    enabled: Callable[[Config], bool]
    # (its scene state, ViewInputs) -> (instance_id -> the fields it adds to that annotation,
    #                                   file name in the scene folder -> JSON record)
    label_view: Callable[[Any, ViewInputs], tuple[dict[int, dict], dict[str, dict]]]
    label_scene: Callable[[SceneInputs], Any] | None = None  # its scene state; None: none
    scene_files: Callable[[Any, int], dict[str, dict]] | None = None  # (state, scene_id) -> file name -> record
    scene_summary: Callable[[Any, int], dict] | None = None  # (state, scene_id) -> scene.json's field of its name


def _always(config: Config) -> bool:
    return True


def _object_labels(_, view: ViewInputs) -> tuple[dict[int, dict], dict[str, dict]]:
    """Each object's own labels: ``labels.annotate.label_view`` (the pipeline computes them before the
    table, as the image record and the order file need them too)."""
    return {o.visible.instance_id: annotate.annotation_fields(o) for o in view.labels.objects}, {}


ANNOTATION_LABELS = {
    "object": AnnotationLabel(_always, _object_labels),
    "grasps": AnnotationLabel(grasp_label.enabled, grasp_label.label_view, grasp_label.label_scene,
                              grasp_label.scene_files, grasp_label.scene_summary),
}


def label_scene(scene: SceneInputs) -> dict[str, Any]:
    """The scene state of each label the config enables, by name."""
    return {name: label.label_scene(scene) if label.label_scene else None
            for name, label in ANNOTATION_LABELS.items() if label.enabled(scene.config)}


def label_view(states: dict[str, Any], view: ViewInputs) -> tuple[dict[int, dict], dict[str, dict]]:
    """(instance_id -> every enabled label's fields of that annotation, in table order; the files the
    labels write into the scene folder: name -> JSON record)."""
    fields: dict[int, dict] = {instance_id: {} for instance_id in view.annotation_ids}
    files: dict[str, dict] = {}
    for name, state in states.items():
        per_annotation, label_files = ANNOTATION_LABELS[name].label_view(state, view)
        for instance_id, extra in per_annotation.items():
            fields[instance_id].update(extra)
        files.update(label_files)
    return fields, files


def scene_files(states: dict[str, Any], scene_id: int) -> dict[str, dict]:
    """The files the enabled labels write into the scene folder: name -> JSON record."""
    files: dict[str, dict] = {}
    for name, state in states.items():
        if ANNOTATION_LABELS[name].scene_files:
            files.update(ANNOTATION_LABELS[name].scene_files(state, scene_id))
    return files


def scene_summaries(states: dict[str, Any], scene_id: int) -> dict[str, dict]:
    """The fields of ``scene.json`` the enabled labels add, each named after its label."""
    return {name: ANNOTATION_LABELS[name].scene_summary(state, scene_id)
            for name, state in states.items() if ANNOTATION_LABELS[name].scene_summary}
