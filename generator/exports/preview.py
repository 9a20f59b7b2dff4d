"""Previews a person can check labels with: per view an overlay PNG (masks coloured by layer,
occlusion % on each object, occlusion edges as arrows occluder -> occluded, grasps; a deformable
item's keypoints on its settled sheet, whose placement is its label in place of a pose), and a
contact sheet."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from pycocotools import mask as mask_utils

from generator.geometry.camera import project_camera
from generator.io import dataset_files
from generator.io.images import read_rgb_png, write_rgb_png
from generator.reader import DatasetReader

CONTACT_SHEET = "contact_sheet.png"
MARKER = ".binsynth-preview"  # a folder holding it was made by preview, which may replace it

LAYER_COLORS_RGB = {0: (40, 200, 60), 1: (250, 220, 40), 2: (250, 130, 20), 3: (230, 40, 40)}
SHEET_TILE_WIDTH = 320
SHEET_COLUMNS = 4


def overlay(rgb: np.ndarray, image: dict, annotations: list[dict], superquadrics: bool = False) -> np.ndarray:
    """Draw one view's labels on its RGB image (returns a new RGB uint8 image); optionally the
    superquadric parts as wireframes."""
    scale = max(1, int(round(640 / rgb.shape[1])))  # keep text legible on tiny images
    canvas = cv2.resize(rgb, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST).astype(np.float32)
    centres = {}
    for ann in annotations:
        mask = mask_utils.decode(ann["segmentation"]).astype(bool)
        mask = cv2.resize(mask.astype(np.uint8), None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST) > 0
        color = np.array(LAYER_COLORS_RGB[ann["layer"]], np.float32)
        canvas[mask] = 0.45 * canvas[mask] + 0.55 * color
        ys, xs = np.nonzero(mask)
        centres[ann["id"]] = (int(xs.mean()), int(ys.mean()))
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(canvas, contours, -1, tuple(float(c) for c in color), 1)
    canvas = np.clip(canvas, 0, 255).astype(np.uint8)
    if superquadrics:
        K = np.asarray(image["camera"]["K"]) * [[scale], [scale], [1]]
        dist = np.asarray(image["camera"].get("dist", [0.0] * 5), dtype=float)  # records before lens support have none
        for ann in annotations:
            for part in ann.get("superquadrics", []):
                _draw_superquadric(canvas, part, K, dist)
    for edge in image.get("occlusion_edges", []):
        if edge["occluder"] in centres and edge["occluded"] in centres:
            cv2.arrowedLine(canvas, centres[edge["occluder"]], centres[edge["occluded"]], (255, 255, 255), 2,
                            cv2.LINE_AA, tipLength=0.15)
    for ann in annotations:
        if "grasps" in ann:
            _draw_grasps(canvas, ann["grasps"], scale)
        if ann.get("deformable"):
            _draw_keypoints(canvas, ann["keypoints"], scale)
    for ann in annotations:
        x, y = centres[ann["id"]]
        text = f"{100 * ann['occlusion']:.0f}%"
        for color, thickness in (((0, 0, 0), 3), ((255, 255, 255), 1)):
            cv2.putText(canvas, text, (x - 12, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.45, color, thickness, cv2.LINE_AA)
    header = f"scene {image['scene_id']} view {image['view_id']}  difficulty {image.get('difficulty', '-')}"
    cv2.putText(canvas, header, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(canvas, header, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    return canvas


def _draw_grasps(canvas: np.ndarray, grasps: dict, scale: int) -> None:
    """An annotation's best grasps: jaw rectangles (the closing sides bold) and suction dots,
    coloured from red (score 0) to green (score 1)."""
    from generator.grasps.views import rectangle_corners

    def color(score: float) -> tuple:
        return (float(255 * (1 - score)), float(80 + 175 * score), 40.0)

    for g in grasps.get("best_parallel_jaw", []):
        corners = np.round(rectangle_corners(g["rect"]) * scale).astype(np.int32)
        cv2.polylines(canvas, [corners], True, color(g["score"]), 1, cv2.LINE_AA)
        for a, b in ((0, 3), (1, 2)):  # the finger sides, across the closing axis
            cv2.line(canvas, tuple(int(c) for c in corners[a]), tuple(int(c) for c in corners[b]), color(g["score"]), 2,
                     cv2.LINE_AA)
    for g in grasps.get("best_suction", []):
        centre = tuple(int(round(c * scale)) for c in g["pixel"])
        cv2.circle(canvas, centre, 4, (0, 0, 0), -1, cv2.LINE_AA)
        cv2.circle(canvas, centre, 3, color(g["score"]), -1, cv2.LINE_AA)


def _draw_keypoints(canvas: np.ndarray, keypoints: list, scale: int) -> None:
    """COCO keypoint triplets: a filled magenta dot where visible (v = 2), a ring where hidden (v = 1)."""
    for x, y, v in zip(keypoints[0::3], keypoints[1::3], keypoints[2::3]):
        if v:
            centre = (int(round(x * scale)), int(round(y * scale)))
            cv2.circle(canvas, centre, 4, (0, 0, 0), -1 if v == 2 else 2, cv2.LINE_AA)
            cv2.circle(canvas, centre, 3, (230, 40, 230), -1 if v == 2 else 1, cv2.LINE_AA)


def _draw_superquadric(canvas: np.ndarray, part: dict, K: np.ndarray, dist: np.ndarray) -> None:
    """Project a camera-frame superquadric's latitude and longitude lines as a thin wireframe, through
    the image's lens distortion."""
    from generator.geometry.superquadrics import Superquadric

    sq = Superquadric(part["eps1"], part["eps2"], tuple(part["scale"]), np.asarray(part["R"]), np.asarray(part["t"]))
    rings, segments = 6, 24
    grid = sq.surface_grid(rings, segments)
    for line in list(grid) + [grid[:, j] for j in range(0, segments, 4)]:
        if (line[:, 2] <= 0).any():
            continue
        uv = project_camera(K, line, dist=dist)
        if not np.isfinite(uv).all():  # beyond the radius where the lens model folds back
            continue
        cv2.polylines(canvas, [np.round(uv).astype(np.int32)], isClosed=len(line) == segments, color=(80, 200, 255),
                      thickness=1, lineType=cv2.LINE_AA)


def contact_sheet(tiles: list[np.ndarray]) -> np.ndarray:
    resized = [cv2.resize(t, (SHEET_TILE_WIDTH, int(round(t.shape[0] * SHEET_TILE_WIDTH / t.shape[1]))),
                          interpolation=cv2.INTER_AREA) for t in tiles]
    height = max(t.shape[0] for t in resized)
    rows = []
    for start in range(0, len(resized), SHEET_COLUMNS):
        row = resized[start:start + SHEET_COLUMNS]
        row += [np.zeros((height, SHEET_TILE_WIDTH, 3), np.uint8)] * (SHEET_COLUMNS - len(row))
        rows.append(np.hstack([np.pad(t, ((0, height - t.shape[0]), (0, 0), (0, 0))) for t in row]))
    return np.vstack(rows)


def write_previews(dataset: DatasetReader, out_dir: Path, images: list[dict] | None = None,
                   max_sheet_views: int = 24, superquadrics: bool = False) -> list[Path]:
    """Overlay per view (of ``images``, default every image) into ``out_dir`` plus
    ``contact_sheet.png``; returns the written paths. The folder appears (or replaces an earlier
    folder of previews, one holding ``MARKER``) only when every file is written; it may lie
    directly in the dataset (the default ``DATASET/previews``), nowhere else inside it."""
    with dataset_files.new_output_dir(out_dir, [dataset.root], marker=MARKER, may_lie_in=dataset.root) as staging:
        written = write_preview_files(dataset, dataset.images if images is None else images, staging,
                                      max_sheet_views, superquadrics)
    return [out_dir / path.name for path in written]


def write_preview_files(dataset: DatasetReader, images: list[dict], out_dir: Path, max_sheet_views: int,
                        superquadrics: bool) -> list[Path]:
    """The overlays and contact sheet of ``images``, written into the existing folder ``out_dir``."""
    written, tiles = [], []
    for image in images:
        rgb_file, _, _ = dataset.image_files(image)
        picture = overlay(read_rgb_png(rgb_file), image, dataset.annotations_by_image.get(image["id"], []), superquadrics)
        path = out_dir / f"overlay_{image['scene_id']:06d}_{image['view_id']:03d}.png"
        write_rgb_png(path, picture)
        written.append(path)
        if len(tiles) < max_sheet_views:
            tiles.append(picture)
    if tiles:
        sheet = out_dir / CONTACT_SHEET
        write_rgb_png(sheet, contact_sheet(tiles))
        written.append(sheet)
    return written
