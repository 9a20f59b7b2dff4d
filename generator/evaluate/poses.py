"""Keypoint OKS AP (pycocotools, per-class sigmas) and 6D pose ADD / ADD-S accuracy
(docs/labels.md, "Keypoints" and "Evaluation")."""

from __future__ import annotations

import numpy as np
from pycocotools.cocoeval import COCOeval
from scipy.spatial import cKDTree

from generator.evaluate.metrics import ABSENT, EvaluationError, _finite_numbers, _quiet, _results, check_predictions, load_ground_truth
from generator.reader import DatasetReader

DEFAULT_KEYPOINT_SIGMA = 0.05  # per keypoint; COCO's 17 person sigmas do not apply to objects
ADD_THRESHOLDS = [round(0.01 * k, 2) for k in range(1, 21)]  # fractions of the object diameter


def keypoint_sigmas(dataset: dict, overrides: dict | None = None) -> dict[int, np.ndarray]:
    """Category id -> sigma per keypoint: ``overrides`` maps a class name to one value or a list."""
    sigmas = {}
    for category in dataset["categories"]:
        count = len(category.get("keypoints", []))
        value = (overrides or {}).get(category["name"], DEFAULT_KEYPOINT_SIGMA)
        array = np.full(count, float(value)) if np.isscalar(value) else np.asarray(value, dtype=float)
        if array.shape != (count,):
            raise EvaluationError(f"sigmas for {category['name']!r}: need {count} values, got {array.size}")
        if not (np.isfinite(array) & (array > 0)).all():  # OKS divides by sigma: 0 or below scores nothing
            raise EvaluationError(f"--kpt-sigmas: {category['name']}: a sigma is a finite number > 0, got {array.tolist()}")
        sigmas[category["id"]] = array
    return sigmas


def keypoint_ap(dataset: dict, predictions: list, sigmas: dict[int, np.ndarray]) -> dict:
    """OKS AP per category (each has its own keypoint count and sigmas) and their mean.

    Only categories with a ground truth showing a keypoint are scored (pycocotools ignores the
    others); the mean is ABSENT when there is none.
    """
    gt = load_ground_truth(dataset)
    check_predictions(gt, predictions, "keypoints")
    per_category = {}
    for category in dataset["categories"]:
        cat = category["id"]
        if not sigmas[cat].size or not any(a["num_keypoints"] > 0 for a in gt.loadAnns(gt.getAnnIds(catIds=[cat]))):
            continue
        mine = [p for p in predictions if p["category_id"] == cat]
        with _quiet():
            evaluator = COCOeval(gt, _results(gt, mine), "keypoints")
            evaluator.params.catIds = [cat]
            evaluator.params.kpt_oks_sigmas = sigmas[cat]
            evaluator.evaluate()
            evaluator.accumulate()
            evaluator.summarize()
        per_category[category["name"]] = float(evaluator.stats[0])
    mean = float(np.mean(list(per_category.values()))) if per_category else ABSENT
    return {"AP": mean, "per_category": per_category}


def oks(gt_keypoints: list[float], pred_keypoints: list[float], area: float, sigmas: np.ndarray) -> float:
    """Mean over labelled keypoints of exp(-d^2 / (2 s^2 k^2)), s^2 = object area, k = 2 sigma."""
    g = np.asarray(gt_keypoints, float).reshape(-1, 3)
    p = np.asarray(pred_keypoints, float).reshape(-1, 3)
    labelled = g[:, 2] > 0
    if not labelled.any():
        return 0.0
    d2 = ((g[:, :2] - p[:, :2]) ** 2).sum(axis=1)
    k2 = (2 * sigmas) ** 2
    return float(np.exp(-d2[labelled] / (2 * area * k2[labelled])).mean())


def add_scores(points: np.ndarray, R_gt, t_gt, R_pred, t_pred) -> tuple[float, float]:
    """(ADD, ADD-S) in metres for model points (N, 3)."""
    gt = points @ np.asarray(R_gt).T + np.asarray(t_gt)
    pred = points @ np.asarray(R_pred).T + np.asarray(t_pred)
    add = float(np.linalg.norm(gt - pred, axis=1).mean())
    add_s = float(cKDTree(pred).query(gt)[0].mean())
    return add, add_s


def model_points(dataset: DatasetReader) -> dict[int, np.ndarray]:
    """Annotation id -> its object's mesh vertices in the object frame (for ADD / ADD-S), for every
    annotation with a pose (a deformable item has none)."""
    images = {im["id"]: im for im in dataset.images}
    objects = {scene_id: dataset.objects(scene_id) for scene_id in dataset.scene_ids()}
    points = {}
    for ann in dataset.annotations:
        if ann.get("pose") is None:
            continue
        obj = objects[images[ann["image_id"]]["scene_id"]][ann["instance_id"]]
        points[ann["id"]] = np.asarray(dataset.library.geometry(obj["template"], obj["dimensions"]).mesh.vertices)
    return points


def pose_accuracy(dataset: dict, predictions: list, model_points: dict[int, np.ndarray]) -> dict:
    """Accuracy of ADD and ADD-S below k x diameter, k in ADD_THRESHOLDS; unmatched ground truth fails.
    Deformable items (``pose`` null) are no pose targets: a prediction for one is refused.

    predictions: [{annotation_id, R, t}] (one pose per ground-truth annotation);
    model_points: annotation id -> (N, 3) model points in the object frame.
    """
    by_annotation = {}
    for k, p in enumerate(predictions):
        if not isinstance(p, dict) or not {"annotation_id", "R", "t"} <= set(p):
            raise EvaluationError(f"pose prediction {k}: needs annotation_id, R and t")
        if not (isinstance(p["R"], list) and len(p["R"]) == 3 and all(_finite_numbers(row, 3) for row in p["R"])
                and _finite_numbers(p["t"], 3)):
            raise EvaluationError(f"pose prediction {k}: R must be 3x3 and t 3 finite numbers")
        by_annotation[p["annotation_id"]] = p
    known = {a["id"] for a in dataset["annotations"]}
    unknown = sorted(set(by_annotation) - known)
    if unknown:
        raise EvaluationError(f"pose prediction for unknown annotation_id {unknown[0]}")
    posed = [a for a in dataset["annotations"] if a.get("pose") is not None]
    deformable = sorted(set(by_annotation) - {a["id"] for a in posed})
    if deformable:
        raise EvaluationError(f"pose prediction for annotation_id {deformable[0]}: a deformable item, "
                              f"which has no pose")
    ratios_add, ratios_adds = [], []
    for ann in posed:
        points = model_points[ann["id"]]
        diameter = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
        prediction = by_annotation.get(ann["id"])
        if prediction is None:
            ratios_add.append(np.inf)
            ratios_adds.append(np.inf)
            continue
        add, add_s = add_scores(points, ann["pose"]["R"], ann["pose"]["t"], prediction["R"], prediction["t"])
        ratios_add.append(add / diameter)
        ratios_adds.append(add_s / diameter)
    ratios_add, ratios_adds = np.asarray(ratios_add), np.asarray(ratios_adds)
    return {"ADD_accuracy_0.1d": _share_below(ratios_add, 0.1), "ADD-S_accuracy_0.1d": _share_below(ratios_adds, 0.1),
            "ADD_curve": {str(k): _share_below(ratios_add, k) for k in ADD_THRESHOLDS},
            "ADD-S_curve": {str(k): _share_below(ratios_adds, k) for k in ADD_THRESHOLDS},
            "objects": len(ratios_add)}


def _share_below(ratios: np.ndarray, threshold: float) -> float:
    return float((ratios < threshold).mean()) if len(ratios) else ABSENT
