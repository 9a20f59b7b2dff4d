"""Benchmark: one fixed 640x480 scene, 20 objects, 4 views; prints one JSON line.

Stages (seconds): startup, scene build, physics, render per view, labels per view, writing per
view; peak RSS; PSNR of each view against a high-sample reference of the same view (16x the
default samples, adaptive sampling off, cached in bench/.cache). ``--sweep`` adds the
time-vs-PSNR curve over render settings that was used to choose the defaults. ``--render-preset``
takes the render section of a config in render_configs/ (default, fast), ``--lighting`` one
lighting preset. Each view's reference is rendered at the exposure that view got (auto exposure
meters each render, and a different EV would count as noise).

    .venv/bin/python bench/bench_generate.py [--sweep] [--render-preset fast] [--lighting hall_led]
        [--out bench/results/latest.json]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

START = time.perf_counter()
REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
import yaml  # noqa: E402

from bench_output import emit  # noqa: E402

from generator.config import validate  # noqa: E402

BENCH_CONFIG = {
    "dataset": {"scenes": 1, "views_per_scene": 4, "seed": 2024},
    "camera": {"width": 640, "height": 480},
    "objects": {"count": [20, 20]},
    "lighting": {"area_lights": [1, 1], "hdri": ["interior"]},
}
SWEEP = [
    {"samples": 1, "denoiser": "none"},
    {"samples": 1},
    {"samples": 2},
    {"samples": 4},
    {"samples": 8},
    {"samples": 16},
    {"samples": 4, "denoise_quality": "balanced"},
    {"samples": 8, "denoise_quality": "balanced"},
    {"samples": 8, "denoise_prefilter": "fast"},
    {"samples": 8, "light_tree": True},
    {"samples": 8, "denoiser": "none"},
]


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else float(10 * np.log10(255.0 ** 2 / mse))


def with_render(config_dict: dict, render: dict):
    merged = json.loads(json.dumps(config_dict))
    merged.setdefault("render", {}).update(render)
    return validate(merged, "bench")


def reference_images(scene, recipe, bench_config: dict, config, exposures: list[float], cache_dir: Path,
                     blender_version: str) -> list[np.ndarray]:
    samples = 16 * config.render.samples
    ref_config = with_render(bench_config, {"samples": samples, "adaptive_threshold": 0.0})
    # The scene's look depends on the Blender-side code too: any change there renders a new reference.
    sources = b"".join(p.read_bytes() for p in sorted((REPO / "generator" / "blender").glob("*.py")))
    key = hashlib.sha256(json.dumps([ref_config.to_dict(), blender_version, exposures], sort_keys=True).encode()
                         + sources).hexdigest()[:16]
    path = cache_dir / f"reference_{key}.npz"
    if path.is_file():
        return list(np.load(path)["rgb"])
    images = [v.rgb for v in render_at(scene, recipe, ref_config, exposures)]
    cache_dir.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, rgb=np.stack(images))
    return images


def render_at(scene, recipe, config, exposures: list[float]) -> list:
    """The recipe's views rendered with ``config``, each at the given fixed EV."""
    from generator.blender import render

    render.configure_cycles(scene, config.render, seed=recipe.scene_id)
    camera = scene.objects.get(render.RENDER_CAMERA) or render.create_camera(scene, recipe.views[0].intrinsics, config.camera)
    with tempfile.TemporaryDirectory() as scratch:
        return [render.render_view(scene, camera, view, scratch, config.camera.model_copy(update={"exposure": ev}),
                                   recipe.bin) for view, ev in zip(recipe.views, exposures)]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sweep", action="store_true", help="also measure the time-vs-PSNR curve")
    parser.add_argument("--settings", type=json.loads, help="JSON list of render overrides to sweep instead")
    parser.add_argument("--render-preset", default="default", help="render section of render_configs/<name>.yaml")
    parser.add_argument("--lighting", help="one lighting preset (studio, hall_led, ring_light, window, hdri)")
    parser.add_argument("--views", type=int, default=4, help="the first N of the scene's 4 views (the same viewpoints)")
    parser.add_argument("--out", type=Path, help="also write the JSON here")
    args = parser.parse_args()
    bench_config = json.loads(json.dumps(BENCH_CONFIG))
    preset = yaml.safe_load((REPO / "render_configs" / f"{args.render_preset}.yaml").read_text())
    bench_config["render"] = preset.get("render", {})
    bench_config["dataset"]["views_per_scene"] = args.views
    if args.lighting:
        bench_config["lighting"]["presets"] = [args.lighting]

    from generator import pipeline
    from generator.blender import backend
    from generator.library import resolve
    from generator.io.images import read_rgb_png

    config = validate(bench_config, "bench")
    library = resolve(config, "bench")
    with tempfile.TemporaryDirectory() as tmp:
        summary = pipeline.generate(config, library, Path(tmp) / "dataset", backend=backend)
        times = summary.times
        manifest = json.loads((Path(tmp) / "dataset" / "manifest.json").read_text())
        rendered = [read_rgb_png(p) for p in sorted((Path(tmp) / "dataset" / "scenes").glob("*/rgb_*.png"))]
        images = json.loads((Path(tmp) / "dataset" / "annotations.json").read_text())["images"]
        exposures = [image["camera"]["exposure_ev"] for image in sorted(images, key=lambda i: i["view_id"])]

    from generator.recipe import sample_scene_recipe

    recipe = sample_scene_recipe(config, library, 0)
    scene, _, _ = backend.build_and_drop(recipe, config, library)
    reference = reference_images(scene, recipe, bench_config, config, exposures, REPO / "bench" / ".cache",
                                 manifest["blender_version"])
    views = times.views
    result = {
        "bench": f"generate_640x480_20obj_{args.views}views",
        "render_preset": args.render_preset,
        "lighting_preset": args.lighting or "studio",
        "exposure_ev": exposures,
        "blender_version": manifest["blender_version"],
        "render_settings": config.render.model_dump(mode="json"),
        "startup_s": round(times.startup, 3),
        "scene_build_s": round(times.scene_build, 3),
        "physics_s": round(times.physics, 3),
        "render_s_per_view": [round(t, 3) for t in times.render_per_view],
        "labels_s_per_view": [round(t, 4) for t in times.labels_per_view],
        "writing_s_per_view": round((times.writing) / views, 4),
        "labels_and_writing_share_of_render": round((times.labels + times.writing) / times.render, 4),
        "psnr_db": [round(psnr(a, b), 2) for a, b in zip(rendered, reference)],
        "reference_samples": 16 * config.render.samples,
        "objects_kept": len(recipe.objects) - summary.removed_objects,
        "total_s": round(time.perf_counter() - START, 2),
    }
    result["psnr_mean_db"] = round(float(np.mean(result["psnr_db"])), 2)
    result["render_mean_s_per_view"] = round(float(np.mean(times.render_per_view)), 3)

    if args.sweep or args.settings:
        curve = []
        for setting in args.settings or SWEEP:
            views_out = render_at(scene, recipe, with_render(bench_config, setting), exposures)
            # the first view after a settings change pays a re-sync; report the mean of the rest too
            curve.append({
                "setting": setting,
                "s_per_view": round(float(np.mean([v.render_seconds for v in views_out])), 3),
                "s_per_view_excl_first": round(float(np.mean([v.render_seconds for v in views_out[1:]])), 3),
                "psnr_db": round(float(np.mean([psnr(v.rgb, r) for v, r in zip(views_out, reference)])), 2),
            })
        result["sweep"] = curve
    result["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)

    emit(result, args.out, sort_keys=True)


if __name__ == "__main__":
    main()
