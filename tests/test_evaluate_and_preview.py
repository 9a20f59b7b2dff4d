"""Evaluation (SPEC 5) and previews on a real generated dataset."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from generator.evaluate.metrics import EvaluationError, evaluate
from tests.conftest import REPO, read_json


def as_predictions(annotations):
    return [{"image_id": a["image_id"], "category_id": a["category_id"], "segmentation": a["segmentation"],
             "bbox": a["bbox"], "score": 1.0} for a in annotations]


@pytest.fixture(scope="module")
def gt(dataset):
    return read_json(dataset / "annotations.json")


@pytest.mark.parametrize("iou_type", ["segm", "bbox"])
def test_ground_truth_as_predictions_scores_one_everywhere(gt, iou_type):
    result = evaluate(gt, as_predictions(gt["annotations"]), iou_type)
    assert result["coco"]["AP"] == pytest.approx(1.0)
    for stats in list(result["per_difficulty"].values()) + list(result["per_layer"].values()):
        assert stats["AP"] == pytest.approx(1.0)
    assert result["layout_weighted"]["score"] == pytest.approx(1.0)
    assert result["weighted_coco_ap"] == pytest.approx(1.0)


def test_missing_top_layer_predictions_lower_the_layout_score_by_the_expected_amount(gt):
    kept = [a for a in gt["annotations"] if a["layer"] != 0]
    result = evaluate(gt, as_predictions(kept), "segm")
    # expected: per view, top objects score 0 and secondary ones 1, weighted by 1 - occlusion
    per_view = []
    for image in gt["images"]:
        scored = [a for a in gt["annotations"] if a["image_id"] == image["id"] and a["layer"] in (0, 1)]
        if scored:
            weights = np.array([1 - a["occlusion"] for a in scored])
            hits = np.array([a["layer"] == 1 for a in scored], float)
            per_view.append((weights * hits).sum() / weights.sum())
    assert result["layout_weighted"]["score"] == pytest.approx(float(np.mean(per_view)))
    assert result["layout_weighted"]["score"] < 1.0
    assert result["per_layer"]["0"]["AP"] == 0.0


def test_empty_predictions_score_zero_without_nan(gt):
    result = evaluate(gt, [], "segm")
    flat = json.dumps(result)
    assert "NaN" not in flat
    assert result["coco"]["AP"] == 0.0 and result["layout_weighted"]["score"] == 0.0


def test_bad_predictions_are_refused_clearly(gt):
    good = as_predictions(gt["annotations"][:1])
    with pytest.raises(EvaluationError, match="unknown image_id 999999999"):
        evaluate(gt, [dict(good[0], image_id=999999999)], "segm")
    with pytest.raises(EvaluationError, match="unknown category_id 77"):
        evaluate(gt, [dict(good[0], category_id=77)], "segm")
    with pytest.raises(EvaluationError, match="needs image_id, category_id, score and segmentation"):
        evaluate(gt, [{"image_id": 1}], "segm")
    with pytest.raises(EvaluationError, match="JSON list"):
        evaluate(gt, {"not": "a list"}, "segm")


def test_evaluate_and_preview_commands(dataset, tmp_path, gt):
    pred = tmp_path / "pred.json"
    pred.write_text(json.dumps(as_predictions(gt["annotations"])))
    out = tmp_path / "eval.json"
    result = subprocess.run([sys.executable, "-m", "generator", "evaluate", "--gt", str(dataset / "annotations.json"),
                             "--pred", str(pred), "--out", str(out)], cwd=REPO, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    assert "layout-weighted score 1.0000" in result.stdout
    assert read_json(out)["coco"]["AP"] == pytest.approx(1.0)

    bad = tmp_path / "bad.json"
    bad.write_text("{")
    result = subprocess.run([sys.executable, "-m", "generator", "evaluate", "--gt", str(dataset / "annotations.json"),
                             "--pred", str(bad)], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert result.returncode == 1 and "is not valid JSON" in result.stderr

    previews = tmp_path / "previews"
    result = subprocess.run([sys.executable, "-m", "generator", "preview", str(dataset), "--out", str(previews)],
                            cwd=REPO, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    overlays = sorted(previews.glob("overlay_*.png"))
    assert len(overlays) == len(gt["images"])
    from generator.writers.images import read_rgb_png
    picture = read_rgb_png(overlays[0])
    original = read_rgb_png(dataset / gt["images"][0]["file_name"])
    assert picture.shape[0] > original.shape[0] and not np.array_equal(picture[::4, ::4], original)
    assert (previews / "contact_sheet.png").is_file()
