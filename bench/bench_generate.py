"""Benchmark: one fixed 640x480 scene, 20 objects, 4 views; prints one JSON line.

Stages (seconds): startup, scene build, physics, render per view (wall time, and the CPU time of
all the process's threads, which a loaded machine changes far less), labels per view, writing per
view; peak RSS; PSNR of each view against a reference of the same view (REFERENCE_SAMPLES whatever the preset,
adaptive sampling off, generous bounce limits: REFERENCE_BOUNCES; cached in bench/.cache). Each
render is profiled stage by stage (RenderProfile: sync and BVH, kernels and shaders, the world's
importance map, path tracing, the EXR write and read-back, exposure metering), and the views are
rendered once more without the denoiser to give its share. ``--blenderproc`` renders the same views
with BlenderProc 2.8's Cycles settings (bench/blenderproc_settings.py) against the same reference;
``--hd`` adds the preset at 1280x720 (its own reference). ``--sweep`` adds the time-vs-PSNR curve
over render settings that was used to choose the defaults. ``--render-preset`` takes the render
section of a config in render_configs/ (default, fast), ``--lighting`` one lighting preset. Each
view's reference is rendered at the exposure that view got (auto exposure meters each render, and a
different EV would count as noise). The full comparison in one command:

    .venv/bin/python bench/bench_generate.py --blenderproc --hd --out bench/results/latest.json
    .venv/bin/python bench/bench_generate.py [--sweep] [--render-preset fast] [--lighting hall_led]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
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

from bench_output import cpu_seconds, emit  # noqa: E402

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
    {"samples": 10, "max_bounces": 4},
    {"samples": 10, "caustics": False},
    {"samples": 10, "clamp_indirect": 0.0},
]
# One reference for every preset and setting (16x the default's former 10 samples), so that their dB
# compare: a reference at a multiple of a 2-sample preset's samples would itself be noisy.
REFERENCE_SAMPLES = 160
# The reference's bounce limits: generous, so that a preset's (or BlenderProc's) limits count as error.
REFERENCE_BOUNCES = {"max_bounces": 32, "diffuse_bounces": 16, "glossy_bounces": 16, "transmission_bounces": 32,
                     "transparent_max_bounces": 32, "volume_bounces": 4}
HD = {"width": 1280, "height": 720}  # MetaGraspNet's resolution


# Cycles' status strings (bpy.app.handlers.render_stats, which fires in background mode on 4.5 and 5.0)
# mapped to the profile's stages; a status lasts until the next one. First match wins.
STATUS_STAGES = [
    ("Importance map", "world_importance_map"),
    ("Computing distribution", "world_importance_map"),
    ("Sample ", "path_tracing"),
    ("Loading render kernels", "kernels_and_shaders"),
    ("Loading denoising kernels", "kernels_and_shaders"),
    ("Updating Shaders", "kernels_and_shaders"),
    ("Loading ", "images"),  # image textures and the world HDRI
    ("BVH", "sync_and_bvh"),
    ("Synchronizing", "sync_and_bvh"),
    ("Updating", "sync_and_bvh"),
]
SAVING = re.compile(r"Saving: (?:(\d+):)?(\d+(?:\.\d+)?)")


class RenderProfile:
    """Seconds per stage of each rendered view, for the bench only: Cycles' status strings are
    timestamped by a render_stats handler, and Python timers wrap the EXR read-back and the exposure
    metering in this process (the production path carries no recorder). A view starts at each
    render_to_multilayer_exr call; ``python_other`` is the rest of render_view (camera, tone map)."""

    def __init__(self):
        self.views: list[dict] = []
        self._events: list[tuple[float, str]] = []
        self._installed: list[tuple[object, str, object]] = []
        self._in_view = False

    def __enter__(self):
        import bpy
        from generator import exposure
        from generator.blender import compat, render

        # persistent: each scene starts from factory settings, which drops other handlers
        self._handler = bpy.app.handlers.persistent(lambda status: self._events.append((time.perf_counter(), status)))
        bpy.app.handlers.render_stats.append(self._handler)
        self._wrap(compat, "render_to_multilayer_exr", self._timed_render)
        self._wrap(compat, "read_exr_passes", self._stage("exr_read"))
        self._wrap(exposure, "exposure_ev", self._stage("exposure_metering"))
        self._wrap(render, "render_view", self._timed_view)
        return self

    def __exit__(self, *exc):
        import bpy

        bpy.app.handlers.render_stats.remove(self._handler)
        for module, name, original in reversed(self._installed):
            setattr(module, name, original)
        self._installed.clear()

    def _wrap(self, module, name, make):
        original = getattr(module, name)
        self._installed.append((module, name, original))
        setattr(module, name, make(original))

    def _stage(self, stage: str):
        def make(original):
            def timed(*args, **kwargs):
                start = time.perf_counter()
                try:
                    return original(*args, **kwargs)
                finally:
                    self._add({stage: time.perf_counter() - start})
            return timed
        return make

    def _add(self, stages: dict) -> None:
        """Into the current view; a render or read-back after it (a depth sensor's infrared pair,
        rendered by the backend after render_view) counts as that view's sensor_renders."""
        view = self.views[-1]
        if not self._in_view:
            stages = {"sensor_renders": sum(stages.values())}
        for stage, seconds in stages.items():
            view[stage] = view.get(stage, 0.0) + seconds

    def _timed_view(self, original):
        def timed(*args, **kwargs):
            self.views.append({})
            self._in_view = True
            cpu = cpu_seconds()
            try:
                rendered = original(*args, **kwargs)
            finally:
                self._in_view = False
            view = self.views[-1]
            view["python_other"] = rendered.render_seconds - sum(view.values())
            view["total"] = rendered.render_seconds
            view["cpu_s"] = cpu_seconds() - cpu  # not a stage: the CPU time (all threads) of the whole view
            return rendered
        return timed

    def _timed_render(self, original):
        def timed(*args, **kwargs):
            self._events.clear()
            start = time.perf_counter()
            original(*args, **kwargs)
            end = time.perf_counter()
            stages = {"blender_before_cycles": (self._events[0][0] if self._events else end) - start}
            saving = 0.0
            for (at, status), (until, _) in zip(self._events, self._events[1:] + [(end, "")]):
                stage = next((s for key, s in STATUS_STAGES if key in status), "cycles_other")
                stages[stage] = stages.get(stage, 0.0) + until - at
                found = SAVING.search(status)
                if found:
                    saving = 60 * float(found.group(1) or 0) + float(found.group(2))
            # Blender writes the EXR after Cycles' "Finished" and then shows the write's time in its
            # last status: that time moves out of the "Finished" span
            stages["cycles_other"] = stages.get("cycles_other", 0.0) - saving
            stages["exr_write"] = saving
            self._add(stages)
        return timed

    def report(self, last: int | None = None) -> list[dict]:
        """The stages of every view profiled, or of the ``last`` ones."""
        views = self.views[-last:] if last else self.views
        return [{stage: round(seconds, 3) for stage, seconds in view.items()} for view in views]


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else float(10 * np.log10(255.0 ** 2 / mse))


def with_render(config_dict: dict, render: dict, camera: dict | None = None):
    merged = json.loads(json.dumps(config_dict))
    merged.setdefault("render", {}).update(render)
    merged["camera"].update(camera or {})
    return validate(merged, "bench")


def reference_images(scene, recipe, bench_config: dict, config, exposures: list[float], cache_dir: Path,
                     blender_version: str) -> list[np.ndarray]:
    """Each view near converged: REFERENCE_SAMPLES, adaptive sampling off, the preset's
    denoiser and clamp, and the generous REFERENCE_BOUNCES in place of the preset's limits."""
    samples = REFERENCE_SAMPLES
    ref_config = with_render(bench_config, {"samples": samples, "adaptive_threshold": 0.0},
                             {"width": config.camera.width, "height": config.camera.height})
    # The scene's look depends on the Blender-side code too: any change there renders a new reference.
    sources = b"".join(p.read_bytes() for p in sorted((REPO / "generator" / "blender").glob("*.py")))
    key = hashlib.sha256(json.dumps([ref_config.to_dict(), blender_version, exposures, REFERENCE_BOUNCES],
                                    sort_keys=True).encode() + sources).hexdigest()[:16]
    path = cache_dir / f"reference_{key}.npz"
    if path.is_file():
        return list(np.load(path)["rgb"])
    images = [v.rgb for v in render_at(scene, recipe, ref_config, exposures, REFERENCE_BOUNCES)]
    cache_dir.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, rgb=np.stack(images))
    return images


def render_at(scene, recipe, config, exposures: list[float] | None, cycles: dict | None = None) -> list:
    """The recipe's views rendered with ``config``, each at the given fixed EV (None: as the config
    meters it), with ``cycles`` set on scene.cycles over what configure_cycles sets (then restored:
    configure_cycles leaves the per-type bounce limits alone)."""
    from generator.blender import render

    render.configure_cycles(scene, config.render, seed=recipe.scene_id)
    saved = {name: getattr(scene.cycles, name) for name in cycles or {}}
    for name, value in (cycles or {}).items():
        setattr(scene.cycles, name, value)
    camera = scene.objects.get(render.RENDER_CAMERA) or render.create_camera(scene, recipe.views[0].intrinsics, config.camera)
    render.set_intrinsics(scene, camera, recipe.views[0].intrinsics, config.camera)
    cameras = [config.camera if ev is None else config.camera.model_copy(update={"exposure": ev})
               for ev in exposures or [None] * len(recipe.views)]
    try:
        with tempfile.TemporaryDirectory() as scratch:
            return [render.render_view(scene, camera, view, scratch, cam, recipe.bin)
                    for view, cam in zip(recipe.views, cameras)]
    finally:
        for name, value in saved.items():
            setattr(scene.cycles, name, value)


def row(views: list, reference: list[np.ndarray], stages: list[dict]) -> dict:
    """Seconds and PSNR per view of one rendered variant, and its views' stages."""
    seconds = [v.render_seconds for v in views]
    return {
        "s_per_view": [round(t, 3) for t in seconds],
        "mean_s_per_view": round(float(np.mean(seconds)), 3),
        "first_view_over_rest": round(seconds[0] / float(np.mean(seconds[1:])), 3) if len(seconds) > 1 else None,
        "psnr_db": [round(psnr(v.rgb, r), 2) for v, r in zip(views, reference)],
        "psnr_mean_db": round(float(np.mean([psnr(v.rgb, r) for v, r in zip(views, reference)])), 2),
        "cpu_s_per_view": [s["cpu_s"] for s in stages],
        "mean_cpu_s_per_view": round(float(np.mean([s["cpu_s"] for s in stages])), 3),
        "stages": stages,
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sweep", action="store_true", help="also measure the time-vs-PSNR curve")
    parser.add_argument("--settings", type=json.loads, help="JSON list of render overrides to sweep instead")
    parser.add_argument("--render-preset", default="default", help="render section of render_configs/<name>.yaml")
    parser.add_argument("--lighting", help="one lighting preset (studio, hall_led, ring_light, window, hdri)")
    parser.add_argument("--views", type=int, default=4, help="the first N of the scene's 4 views (the same viewpoints)")
    parser.add_argument("--blenderproc", action="store_true",
                        help="also render the scene with BlenderProc 2.8's settings (bench/blenderproc_settings.py)")
    parser.add_argument("--hd", action="store_true", help="also render the scene at 1280x720 with the preset")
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
    profile = RenderProfile()
    with profile, tempfile.TemporaryDirectory() as tmp:
        summary = pipeline.generate(config, library, Path(tmp) / "dataset", backend=backend)
        times = summary.times
        manifest = json.loads((Path(tmp) / "dataset" / "manifest.json").read_text())
        rendered = [read_rgb_png(p) for p in sorted((Path(tmp) / "dataset" / "scenes").glob("*/rgb_*.png"))]
        images = json.loads((Path(tmp) / "dataset" / "annotations.json").read_text())["images"]
        exposures = [image["camera"]["exposure_ev"] for image in sorted(images, key=lambda i: i["view_id"])]
    generate_stages = profile.report()

    from generator.recipe import sample_scene_recipe

    recipe = sample_scene_recipe(config, library, 0)
    scene, _, _ = backend.build_and_drop(recipe, config, library)
    cache = REPO / "bench" / ".cache"
    reference = reference_images(scene, recipe, bench_config, config, exposures, cache, manifest["blender_version"])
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
        "reference": {"samples": REFERENCE_SAMPLES, "adaptive": False, "cycles": REFERENCE_BOUNCES},
        "objects_kept": len(recipe.objects) - summary.removed_objects,
        # Instance ids and depth are passes of the colour render (no render of their own); sensor_renders
        # is a depth sensor's infrared pair, none in this bench's config.
        "stages_per_view": generate_stages,
    }
    result["psnr_mean_db"] = round(float(np.mean(result["psnr_db"])), 2)
    result["render_mean_s_per_view"] = round(float(np.mean(times.render_per_view)), 3)
    result["render_cpu_s_per_view"] = [s["cpu_s"] for s in generate_stages]
    result["render_mean_cpu_s_per_view"] = round(float(np.mean(result["render_cpu_s_per_view"])), 3)
    later = times.render_per_view[1:]
    result["first_view_over_rest"] = round(times.render_per_view[0] / float(np.mean(later)), 3) if later else None

    with profile:
        # Cycles reports denoising inside its last "Sample" status: the same views without the
        # denoiser, at the same EVs, give path tracing alone; the difference is the denoiser's.
        plain = render_at(scene, recipe, with_render(bench_config, {"denoiser": "none"}), exposures)
        plain = row(plain, reference, profile.report(len(plain)))
        result["denoising_s_per_view"] = [
            round(d["path_tracing"] - p["path_tracing"], 3) for d, p in zip(generate_stages, plain["stages"])]
        result["denoising_cpu_s_per_view"] = [
            round(d["cpu_s"] - p["cpu_s"], 3) for d, p in zip(generate_stages, plain["stages"])]
        result["no_denoiser"] = plain
        if args.blenderproc:
            from blenderproc_settings import DENOISE_IN_CYCLES, RECIPE

            # BlenderProc's settings over the preset's, on this scene, against the same reference; its
            # compositor OIDN node is stood in for by Cycles' OIDN with the same guides and prefilter
            settings = {**RECIPE, **DENOISE_IN_CYCLES}
            bp = render_at(scene, recipe, config, exposures, settings)
            bp = row(bp, reference, profile.report(len(bp)))
            result["blenderproc_settings"] = {"cycles": settings, **bp}
            result["ratio_to_blenderproc_settings"] = round(result["render_mean_s_per_view"] / bp["mean_s_per_view"], 3)
        if args.hd:
            hd_config = with_render(bench_config, {}, HD)
            hd_recipe = sample_scene_recipe(hd_config, library, 0)
            if hd_recipe.objects != recipe.objects:
                sys.exit("bench: the 1280x720 recipe samples other objects than the 640x480 one")
            hd_views = render_at(scene, hd_recipe, hd_config, None)
            hd_stages = profile.report(len(hd_views))
            hd_reference = reference_images(scene, hd_recipe, bench_config, hd_config,
                                            [v.exposure_ev for v in hd_views], cache, manifest["blender_version"])
            result["hd_1280x720"] = row(hd_views, hd_reference, hd_stages)

    if args.sweep or args.settings:
        curve = []
        for setting in args.settings or SWEEP:
            with profile:
                views_out = render_at(scene, recipe, with_render(bench_config, setting), exposures)
            cpu = [stage["cpu_s"] for stage in profile.report(len(views_out))]
            # the first view after a settings change pays a re-sync; report the mean of the rest too
            curve.append({
                "setting": setting,
                "s_per_view": round(float(np.mean([v.render_seconds for v in views_out])), 3),
                "s_per_view_excl_first": round(float(np.mean([v.render_seconds for v in views_out[1:]])), 3),
                "cpu_s_per_view": round(float(np.mean(cpu)), 3),
                "psnr_db": round(float(np.mean([psnr(v.rgb, r) for v, r in zip(views_out, reference)])), 2),
            })
        result["sweep"] = curve
    result["load_average_1_5_15"] = [round(x, 2) for x in os.getloadavg()]  # the machine's load at the end
    result["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)

    emit(result, args.out, sort_keys=True)


if __name__ == "__main__":
    main()
