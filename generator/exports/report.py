"""Dataset report: one HTML page with PNG plots of what a dataset holds."""

from __future__ import annotations

import html
from collections import Counter
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, never a window
import matplotlib.pyplot as plt  # noqa: E402

from generator.io import atomic, dataset_files  # noqa: E402
from generator.exports.preview import write_previews  # noqa: E402
from generator.io.jsonfile import read_json

LAYER_NAMES = {0: "top", 1: "secondary", 2: "interlock", 3: "others"}
PAGE = "index.html"


def _bar(path: Path, labels: list[str], values: list[float], title: str, ylabel: str) -> None:
    figure, axes = plt.subplots(figsize=(6, 3.2), dpi=100)
    axes.bar(labels, values, color="#c0392b")
    axes.set_title(title)
    axes.set_ylabel(ylabel)
    axes.tick_params(axis="x", labelrotation=30)
    figure.tight_layout()
    figure.savefig(path)
    plt.close(figure)


def _histogram(path: Path, values: list[float], bins, title: str, xlabel: str) -> None:
    figure, axes = plt.subplots(figsize=(6, 3.2), dpi=100)
    axes.hist(values, bins=bins, color="#2c7fb8")
    axes.set_title(title)
    axes.set_xlabel(xlabel)
    axes.set_ylabel("count")
    figure.tight_layout()
    figure.savefig(path)
    plt.close(figure)


def write_report(root: Path, out: Path | None = None) -> Path:
    """Write ``report/index.html`` (and its PNGs) for the dataset at ``root``; returns the page path.
    The folder appears (or replaces an earlier report) only when every file is written."""
    out = out or root / "report"
    with dataset_files.new_output_dir(out, replaces=PAGE) as staging:
        _write_report(root, staging)
    return out / PAGE


def _write_report(root: Path, out: Path) -> None:
    coco = read_json(root / dataset_files.ANNOTATIONS)
    manifest = read_json(root / dataset_files.MANIFEST)
    names = {c["id"]: c["name"] for c in coco["categories"]}
    annotations, images = coco["annotations"], coco["images"]
    scenes = sorted({im["scene_id"] for im in images})

    objects_per_class = Counter()
    for scene_id in scenes:
        for obj in dataset_files.read_scene_record(root, scene_id)["objects"]:
            objects_per_class[names.get(obj["category_id"], str(obj["category_id"]))] += 1
    classes = sorted(objects_per_class)
    _bar(out / "objects_per_class.png", classes, [objects_per_class[c] for c in classes],
         "Objects per class (kept in the bin)", "objects")
    levels = Counter(im.get("difficulty") for im in images)
    _bar(out / "difficulty.png", ["0 (empty)"] + [str(k) for k in range(1, 6)], [levels.get(k, 0) for k in range(6)],
         "Views per difficulty level", "views")
    _histogram(out / "occlusion.png", [a["occlusion"] for a in annotations], [i / 20 for i in range(21)],
               "Occlusion of annotated objects", "occlusion p = 1 - |V|/|U|")
    layers = Counter(a["layer"] for a in annotations)
    _bar(out / "layers.png", [LAYER_NAMES[k] for k in range(4)], [layers.get(k, 0) for k in range(4)],
         "Annotations per layer", "annotations")
    render_times = []
    for scene_id in scenes:
        timing = root / dataset_files.SCENES / dataset_files.scene_dir_name(scene_id) / dataset_files.SCENE_TIMING
        if timing.is_file():
            render_times += read_json(timing)["render_s_per_view"]
    if render_times:
        _histogram(out / "render_time.png", render_times, 20, "Render time per view", "seconds")
    write_previews(root, {**coco, "images": images[:12]}, out / "previews")

    keypoint_rates = "not available: this dataset has no keypoint labels yet"
    if any("keypoints" in a for a in annotations):
        visible = sum(a["keypoints"][2::3].count(2) for a in annotations)
        total = sum(len(a["keypoints"]) // 3 for a in annotations)
        keypoint_rates = f"{visible / max(1, total):.1%} of keypoints visible (v = 2)"
    summary = [
        ("images", len(images)), ("scenes", len(scenes)), ("annotations", len(annotations)),
        ("objects removed (left the bin)", manifest.get("removed_objects", 0)),
        ("binsynth / Blender", f"{manifest.get('binsynth_version')} / {manifest.get('blender_version')}"),
        ("seed", manifest.get("seed")), ("keypoint visibility", keypoint_rates),
    ]
    rows = "\n".join(f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(str(v))}</td></tr>" for k, v in summary)
    plots = ["objects_per_class.png", "difficulty.png", "occlusion.png", "layers.png"]
    if render_times:
        plots.append("render_time.png")
    figures = "\n".join(f'<img src="{p}" alt="{p[:-4]}">' for p in plots)
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>binsynth dataset report</title>
<style>body{{font-family:sans-serif;margin:2em}} img{{max-width:48%;margin:0.5%}}
table{{border-collapse:collapse}} th,td{{padding:2px 12px;text-align:left;border-bottom:1px solid #ddd}}</style>
</head><body>
<h1>binsynth dataset report</h1>
<p>{html.escape(str(root))}</p>
<table>{rows}</table>
<h2>Distributions</h2>
{figures}
<h2>Label previews</h2>
<p>Masks coloured by layer (green top, yellow secondary, orange interlock, red others), occlusion
percentage per object, arrows from occluder to occluded.</p>
<img src="previews/contact_sheet.png" alt="contact sheet" style="max-width:100%">
</body></html>
"""
    atomic.write_text(out / PAGE, page)
