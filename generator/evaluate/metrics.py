"""Detection metrics on top of pycocotools (docs/labels.md, "Evaluation").

- plain COCO AP/AR (pycocotools), overall, per difficulty level and per layer (the other layers'
  ground truths are marked crowd, i.e. ignored: detecting them is neither a hit nor a false alarm);
- the layout-weighted score: per view, sum of w_i v_i over layers 0-2 divided by sum of w_i,
  w_i = 1 - occlusion, v_i = IoU of the greedily matched prediction (0 if none);
- weighted COCO AP: true positives count (1 - occlusion) and layer-3 ground truths are ignored;
  MetaGraspNet's recall divides by the count of ground truths, the normalised one by their weights.

A figure over an empty subset is ABSENT (-1, pycocotools' convention), never a score.
"""

from __future__ import annotations

import contextlib
import copy
import io

import numpy as np
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

MATCH_IOU = 0.5
ABSENT = -1.0  # pycocotools' value for a figure with no ground truth to score
DIGITS = 6  # figures are rounded, so that a perfect score reads 1.0 and not 0.9999999999999998
SCORED_LAYERS = (0, 1, 2)  # MetaGraspNet's combined score counts top, secondary and interlock
STAT_NAMES = ["AP", "AP50", "AP75", "AP_small", "AP_medium", "AP_large",
              "AR1", "AR10", "AR100", "AR_small", "AR_medium", "AR_large"]


class EvaluationError(ValueError):
    """Predictions that cannot be evaluated against this ground truth."""


def _quiet():
    return contextlib.redirect_stdout(io.StringIO())


def load_ground_truth(dataset: dict) -> COCO:
    with _quiet():
        gt = COCO()
        gt.dataset = copy.deepcopy(dataset)
        gt.createIndex()
    return gt


def _finite_numbers(value, count: int | None = None) -> bool:
    """A list of finite numbers (booleans are not numbers here), of ``count`` items when given."""
    return (isinstance(value, list) and (count is None or len(value) == count)
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in value))


def _compressed_counts(text: str) -> list[int] | None:
    """The run lengths of a COCO compressed RLE string (6-bit characters from '0', 5 value bits
    and a continuation bit each, deltas from the run two back after the second), or None."""
    counts: list[int] = []
    position = 0
    while position < len(text):
        value, shift, more = 0, 0, True
        while more:
            if position >= len(text):
                return None
            chunk = ord(text[position]) - 48
            if not 0 <= chunk < 64:
                return None
            value |= (chunk & 0x1F) << (5 * shift)
            more = bool(chunk & 0x20)
            position += 1
            shift += 1
            if not more and chunk & 0x10:
                value |= -1 << (5 * shift)
        if len(counts) > 2:
            value += counts[-2]
        counts.append(value)
    return counts


def _field_problem(gt: COCO, p: dict, iou_type: str) -> str | None:
    """What is wrong with one prediction's geometry, or None."""
    image = gt.imgs[p["image_id"]]
    if iou_type == "segm":
        rle = p["segmentation"]
        if isinstance(rle, list):  # polygons
            if not rle or not all(_finite_numbers(poly) and len(poly) >= 6 and len(poly) % 2 == 0 for poly in rle):
                return "segmentation polygons must be lists of at least 3 finite x, y pairs"
            return None
        if not isinstance(rle, dict) or set(rle) != {"size", "counts"} or not isinstance(rle["counts"], (str, list)):
            return "segmentation must be an RLE {size, counts} or polygons"
        if rle["size"] != [image["height"], image["width"]]:
            return f"segmentation size {rle['size']} is not the image's [{image['height']}, {image['width']}]"
        counts = rle["counts"] if isinstance(rle["counts"], list) else _compressed_counts(rle["counts"])
        # pycocotools' C decoder trusts the counts: runs that do not tile the image exactly would
        # write past its buffer, so they are refused here
        if counts is None or not _finite_numbers(counts) or min(counts, default=0) < 0 \
                or sum(counts) != image["height"] * image["width"]:
            return "segmentation RLE counts do not cover the image exactly"
        return None
    if iou_type == "bbox":
        box = p["bbox"]
        if not _finite_numbers(box, 4) or box[2] < 0 or box[3] < 0:
            return "bbox must be 4 finite numbers [x, y, w, h] with w, h >= 0"
        return None
    count = len(gt.cats[p["category_id"]].get("keypoints", []))
    if not _finite_numbers(p["keypoints"], 3 * count):
        return f"keypoints must be {3 * count} finite numbers (x, y, v per keypoint of its category)"
    return None


def check_predictions(gt: COCO, predictions, iou_type: str) -> None:
    """Refuse, in one line naming the first bad prediction, anything pycocotools would score wrongly
    or crash on: unknown ids, non-finite scores, malformed masks, boxes or keypoints."""
    if not isinstance(predictions, list):
        raise EvaluationError("predictions must be a JSON list in the COCO results format")
    images, categories = set(gt.getImgIds()), set(gt.getCatIds())
    field = {"segm": "segmentation", "bbox": "bbox", "keypoints": "keypoints"}[iou_type]
    for k, p in enumerate(predictions):
        if not isinstance(p, dict) or not {"image_id", "category_id", "score", field} <= set(p):
            raise EvaluationError(f"prediction {k}: needs image_id, category_id, score and {field}")
        if not isinstance(p["image_id"], int) or p["image_id"] not in images:
            raise EvaluationError(f"prediction {k}: unknown image_id {p['image_id']!r}")
        if not isinstance(p["category_id"], int) or p["category_id"] not in categories:
            raise EvaluationError(f"prediction {k}: unknown category_id {p['category_id']!r}")
        if not _finite_numbers([p["score"]]):
            raise EvaluationError(f"prediction {k}: score must be a finite number, got {p['score']!r}")
        problem = _field_problem(gt, p, iou_type)
        if problem:
            raise EvaluationError(f"prediction {k}: {problem}")


def _results(gt: COCO, predictions: list) -> COCO:
    """The predictions as a COCO object; pycocotools' loadRes cannot take an empty list."""
    if predictions:
        return gt.loadRes(copy.deepcopy(predictions))
    with _quiet():
        empty = COCO()
        empty.dataset = {"images": gt.dataset["images"], "categories": gt.dataset["categories"], "annotations": []}
        empty.createIndex()
    return empty


def _coco_stats(gt: COCO, predictions: list, iou_type: str, image_ids=None) -> dict:
    with _quiet():
        evaluator = COCOeval(gt, _results(gt, predictions), iou_type)
        if image_ids is not None:
            evaluator.params.imgIds = sorted(image_ids)
        evaluator.evaluate()
        evaluator.accumulate()
        evaluator.summarize()
    # pycocotools gives -1 (ABSENT) where a subset has no ground truth.
    return {name: round(float(v), DIGITS) if v >= 0 else ABSENT for name, v in zip(STAT_NAMES, evaluator.stats)}


def _with_ignored(dataset: dict, ignore) -> COCO:
    """A copy of the ground truth in which annotations for which ``ignore(ann)`` holds are crowd."""
    changed = copy.deepcopy(dataset)
    for ann in changed["annotations"]:
        if ignore(ann):
            ann["iscrowd"] = 1
    return load_ground_truth(changed)


def _iou_matrix(dts: list, gts: list, iou_type: str) -> np.ndarray:
    if not dts or not gts:
        return np.zeros((len(dts), len(gts)))
    field = "segmentation" if iou_type == "segm" else "bbox"
    return np.asarray(mask_utils.iou([d[field] for d in dts], [g[field] for g in gts], [0] * len(gts)))


def layout_weighted_score(dataset: dict, predictions: list, iou_type: str) -> dict:
    """Mean of V_S over the views with objects in layers 0-2; ABSENT when there is none."""
    gts_by_image, dts_by_image = {}, {}
    for ann in dataset["annotations"]:
        gts_by_image.setdefault(ann["image_id"], []).append(ann)
    for p in predictions:
        dts_by_image.setdefault(p["image_id"], []).append(p)
    view_scores = {}
    for image in dataset["images"]:
        gts = gts_by_image.get(image["id"], [])
        scored = [j for j, g in enumerate(gts) if g["layer"] in SCORED_LAYERS]
        if not scored:
            continue
        dts = sorted(dts_by_image.get(image["id"], []), key=lambda d: -d["score"])
        ious = _iou_matrix(dts, gts, iou_type)
        matched = {}
        for k, d in enumerate(dts):
            candidates = [(ious[k, j], j) for j, g in enumerate(gts)
                          if j not in matched and g["category_id"] == d["category_id"] and ious[k, j] >= MATCH_IOU]
            if candidates:
                iou, j = max(candidates)
                matched[j] = float(iou)
        # An annotated object has a visible pixel, so p < 1 and every weight is positive.
        weights = np.array([1.0 - gts[j]["occlusion"] for j in scored])
        values = np.array([matched.get(j, 0.0) for j in scored])
        view_scores[image["id"]] = float((weights * values).sum() / weights.sum())
    score = round(float(np.mean(list(view_scores.values()))), DIGITS) if view_scores else ABSENT
    return {"score": score, "views": len(view_scores)}


def weighted_ap(dataset: dict, predictions: list, iou_type: str, recall_over: str = "count") -> float:
    """COCO-style AP (IoU 0.50:0.95, 101 recall points) where a hit on ground truth i counts 1 - p_i
    and layer-3 ground truths are ignored.

    ``recall_over="count"`` divides the weighted hits by the number of ground truths
    (MetaGraspNet's evaluator: perfect predictions score below 1 once anything is occluded);
    ``"weights"`` divides by the sum of their weights (perfect predictions score 1).
    ABSENT when no category has a ground truth to score.
    """
    gt = _with_ignored(dataset, lambda a: a["layer"] == 3)
    occlusion = {a["id"]: a["occlusion"] for a in dataset["annotations"]}
    with _quiet():
        evaluator = COCOeval(gt, _results(gt, predictions), iou_type)
        evaluator.params.areaRng = [evaluator.params.areaRng[0]]
        evaluator.params.areaRngLbl = ["all"]
        evaluator.evaluate()
    params = evaluator.params
    recall_points = np.linspace(0, 1, 101)
    per_threshold = []
    for t in range(len(params.iouThrs)):
        per_category = []
        for cat in params.catIds:
            records = [e for e in evaluator.evalImgs if e is not None and e["category_id"] == cat]
            scored = [g for e in records for g, ignored in zip(e["gtIds"], e["gtIgnore"]) if not ignored]
            if not scored:
                continue
            denominator = len(scored) if recall_over == "count" else sum(1.0 - occlusion[g] for g in scored)
            scores, gains, false = [], [], []
            for e in records:
                for d, score in enumerate(e["dtScores"]):
                    if e["dtIgnore"][t, d]:
                        continue
                    match = int(e["dtMatches"][t, d])
                    scores.append(score)
                    gains.append(1.0 - occlusion[match] if match else 0.0)
                    false.append(0.0 if match else 1.0)
            order = np.argsort(-np.asarray(scores), kind="mergesort")
            tp = np.cumsum(np.asarray(gains)[order]) if scores else np.zeros(0)
            fp = np.cumsum(np.asarray(false)[order]) if scores else np.zeros(0)
            recall = tp / denominator
            precision = np.divide(tp, tp + fp, out=np.zeros_like(tp), where=(tp + fp) > 0)
            precision = np.maximum.accumulate(precision[::-1])[::-1] if len(precision) else precision
            sampled = [precision[np.searchsorted(recall, r, side="left")] if np.searchsorted(recall, r, side="left")
                       < len(recall) else 0.0 for r in recall_points]
            per_category.append(float(np.mean(sampled)))
        if per_category:
            per_threshold.append(float(np.mean(per_category)))
    return round(float(np.mean(per_threshold)), DIGITS) if per_threshold else ABSENT


def evaluate(dataset: dict, predictions: list, iou_type: str = "segm") -> dict:
    if iou_type not in ("segm", "bbox"):
        raise EvaluationError(f"iou type must be segm or bbox, got {iou_type!r}")
    gt = load_ground_truth(dataset)
    check_predictions(gt, predictions, iou_type)
    result = {"iou_type": iou_type, "predictions": len(predictions), "coco": _coco_stats(gt, predictions, iou_type)}
    by_level = {}
    for image in dataset["images"]:
        by_level.setdefault(image.get("difficulty"), []).append(image["id"])
    result["per_difficulty"] = {
        str(level): {"images": len(ids), **_coco_stats(gt, predictions, iou_type, ids)}
        for level, ids in sorted(by_level.items(), key=lambda kv: (kv[0] is None, kv[0])) if level is not None
    }
    result["per_layer"] = {}
    for layer in sorted({a["layer"] for a in dataset["annotations"]}):
        layer_gt = _with_ignored(dataset, lambda a, layer=layer: a["layer"] != layer)
        stats = _coco_stats(layer_gt, predictions, iou_type)
        result["per_layer"][str(layer)] = {"objects": sum(a["layer"] == layer for a in dataset["annotations"]),
                                           **stats}
    result["layout_weighted"] = layout_weighted_score(dataset, predictions, iou_type)
    result["weighted_ap_metagraspnet"] = weighted_ap(dataset, predictions, iou_type, "count")
    # What perfect predictions score on MetaGraspNet's definition, to read that figure against.
    result["weighted_ap_metagraspnet_ceiling"] = weighted_ap(dataset, _perfect(dataset, iou_type), iou_type, "count")
    result["weighted_ap_normalised"] = weighted_ap(dataset, predictions, iou_type, "weights")
    return result


def _perfect(dataset: dict, iou_type: str) -> list:
    field = "segmentation" if iou_type == "segm" else "bbox"
    return [{"image_id": a["image_id"], "category_id": a["category_id"], field: a[field], "score": 1.0}
            for a in dataset["annotations"]]


def _figure(value: float) -> str:
    return "       -" if value == ABSENT else f"{value:>8.3f}"


def format_table(result: dict) -> str:
    """The printed summary; "-" marks a figure with nothing to score."""
    def row(name: str, n: int, stats: dict) -> str:
        return f"{name:<16}{n:>7}" + "".join(_figure(stats[k]) for k in ("AP", "AP50", "AR100"))

    lines = [f"{'split':<16}{'n':>7}{'AP':>8}{'AP50':>8}{'AR100':>8}", row("all", result["predictions"], result["coco"])]
    lines += [row(f"difficulty {level}", stats["images"], stats) for level, stats in result["per_difficulty"].items()]
    lines += [row(f"layer {layer}", stats["objects"], stats) for layer, stats in result["per_layer"].items()]
    layout_score = result["layout_weighted"]
    lines.append(f"layout-weighted score{_figure(layout_score['score'])} over {layout_score['views']} views")
    lines.append(f"weighted AP, normalised{_figure(result['weighted_ap_normalised'])}")
    lines.append(f"weighted AP, MetaGraspNet{_figure(result['weighted_ap_metagraspnet'])} "
                 f"(perfect predictions:{_figure(result['weighted_ap_metagraspnet_ceiling']).strip():>6})")
    return "\n".join(lines)
