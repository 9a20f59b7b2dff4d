"""Evaluation on a binsynth dataset: COCO AP/AR, per difficulty and layer, layout-weighted score."""
