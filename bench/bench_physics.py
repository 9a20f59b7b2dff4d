"""Benchmark: the rigid-body drop of dense piles; prints one JSON line.

``curve``: piles of about 10, 20, 40, 80 and 120 objects of the default classes at fill 0.4. The
euro container's height is kept and its footprint scaled with the count (the objects of a
120-pile do not fit into one 600 x 400 mm bin below the rim). Per point, over ``--scenes``
scenes: objects, physics seconds (each scene; wall and the process's CPU seconds: Bullet runs on
one thread, so on a loaded machine the CPU seconds are the fair figure), settle rate (share of
scenes whose every wave settled, re-drops allowed), share of the dropped objects that left the
bin, waves and re-drops, the deepest penetration between settled meshes, and from one 320x240 top
view per scene the occlusion histogram and layer counts.

``fill_0.6``: the euro container at fill 0.6 (``--scenes`` scenes): the same figures, and the
kept objects whose centre ended above the rim.

``ablation``: physics seconds of bench_generate's 20-object scene (seed 2024, count 20) and of a
fill-0.4 euro bin with each speed-up turned off in turn (``--repeat`` runs each).

``--presets``: occlusion histogram and layer counts of the default and YCB presets (two scenes
each, their own views, at 320x240 and 1 sample: the labels do not depend on the samples).

    .venv/bin/python bench/bench_physics.py [--scenes 2] [--repeat 2] [--presets] [--skip-curve] [--skip-fill]
        [--skip-ablation]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
import yaml  # noqa: E402

from bench_output import emit  # noqa: E402

from generator.config import validate  # noqa: E402
from generator.datasets import deepest_penetration  # noqa: E402
from generator.reader import placements, posed_meshes  # noqa: E402

CURVE = (10, 20, 40, 80, 120)
FILL = 0.4
LABEL_VIEW = {"width": 320, "height": 240, "elevation_deg": [85, 90], "distance_m": [1.0, 1.1]}
FAST_RENDER = {"samples": 1, "denoiser": "none", "max_bounces": 2}
OCCLUSION_BINS = (0.0, 0.05, 0.25, 0.5, 0.75, 1.0001)


def scaled_bin(objects: int) -> dict:
    """A euro container (600 x 400 x 175 mm) whose footprint holds ``objects`` default objects at FILL."""
    mean_hull_m3 = 0.00042  # the six default classes' mean convex-hull volume (sampled)
    area = objects * mean_hull_m3 / FILL / (0.175 - 0.006) / (0.588 * 0.388)  # share of the euro footprint
    scale = math.sqrt(area)
    return {"outer_length_m": round(0.6 * scale, 4), "outer_width_m": round(0.4 * scale, 4)}


def label_stats(annotations: list[dict]) -> dict:
    occlusion = [a["occlusion"] for a in annotations]
    counts, _ = np.histogram(occlusion, bins=OCCLUSION_BINS)
    names = [f"{lo:g}-{min(hi, 1):g}" for lo, hi in zip(OCCLUSION_BINS, OCCLUSION_BINS[1:])]
    return {"annotations": len(annotations), "occlusion_histogram": dict(zip(names, counts.tolist())),
            "layers": {str(layer): sum(a["layer"] == layer for a in annotations) for layer in range(4)}}


@contextlib.contextmanager
def cpu_timed_drop():
    """Within it, each drop's CPU seconds (of this process) are appended to the list it yields."""
    from generator.blender import backend

    drop, cpu_seconds = backend.drop, []

    def timed_drop(*args):
        started = time.process_time()
        try:
            return drop(*args)
        finally:
            cpu_seconds.append(round(time.process_time() - started, 2))

    backend.drop = timed_drop
    try:
        yield cpu_seconds
    finally:
        backend.drop = drop


def run_dataset(config_dict: dict, out: Path) -> dict:
    from generator import pipeline
    from generator.blender import backend
    from generator.library import resolve

    config = validate(config_dict, "bench")
    with cpu_timed_drop() as cpu_seconds:
        summary = pipeline.generate(config, resolve(config), out, backend=backend)
    manifest = json.loads((out / "manifest.json").read_text())
    coco = json.loads((out / "annotations.json").read_text())
    scenes = [json.loads(p.read_text()) for p in sorted((out / "scenes").glob("*/scene.json"))]
    timings = [json.loads(p.read_text())["physics_s"] for p in sorted((out / "scenes").glob("*/timing.json"))]
    return {"manifest": manifest, "coco": coco, "scenes": scenes, "physics_s": timings, "physics_cpu_s": cpu_seconds,
            "summary": summary, "library": resolve(config)}


def pile_point(config: dict, scenes: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        result = run_dataset(config, Path(tmp) / "ds")
    settle = result["manifest"]["settle"]
    return {"objects": [len(s["recipe"]["objects"]) for s in result["scenes"]],
            "physics_s": [round(t, 2) for t in result["physics_s"]], "physics_cpu_s": result["physics_cpu_s"],
            "settle_rate": round(1 - len(settle["skipped_scenes"]) / scenes, 3),
            "left_share": settle["left_bin_share"], "waves": settle["waves"], "redrops": settle["redrops"],
            "frames_total": settle["frames_total"],
            "max_penetration_mm": round(1000 * max(deepest_penetration(posed_meshes(placements(s), result["library"]))[0]
                                                  for s in result["scenes"]), 2),
            "above_rim": [int(sum(pose[2, 3] > s["recipe"]["bin"]["height_m"] for _, _, pose in placements(s)))
                          for s in result["scenes"]],
            **label_stats(result["coco"]["annotations"])}


def curve_point(objects: int, scenes: int, seed: int) -> dict:
    config = {"dataset": {"scenes": scenes, "views_per_scene": 1, "seed": seed, "min_visible_pixels": 20},
              "camera": LABEL_VIEW, "bin": scaled_bin(objects), "objects": {"fill": FILL}, "render": FAST_RENDER}
    return {"target_objects": objects, "bin": config["bin"], **pile_point(config, scenes)}


def physics_seconds(config_dict: dict, repeat: int) -> list[dict]:
    from generator.blender import backend
    from generator.library import resolve
    from generator.recipe import sample_scene_recipe

    config = validate(config_dict, "bench")
    library = resolve(config)
    seconds = []
    for _ in range(repeat):
        with cpu_timed_drop() as cpu_seconds:
            _, result, _ = backend.build_and_drop(sample_scene_recipe(config, library, 0), config, library)
        seconds.append({"wall": round(result.seconds, 2), "cpu": cpu_seconds[0]})
    return seconds


def ablation(repeat: int) -> dict:
    """Each speed-up off in turn; 'none' is all off (the drop as it was before the dense-pile work)."""
    from generator.blender import physics

    twenty = {"dataset": {"seed": 2024}, "objects": {"count": [20, 20]}}
    filled = {"dataset": {"seed": 2024}, "objects": {"fill": FILL}}
    hull_points, substeps_for = physics.MAX_HULL_POINTS, physics.substeps_for

    def fixed_substeps(cfg, thinnest, speed):
        return cfg.substeps_per_frame

    variants = {
        "all_on": ({}, {}),
        "no_deactivation": ({"physics": {"deactivation": False}}, {}),
        "no_hull_reduction": ({}, {"MAX_HULL_POINTS": 10 ** 6}),
        "fixed_substeps": ({}, {"substeps_for": fixed_substeps}),
        "no_freezing": ({"physics": {"freeze_settled_waves": False}}, {}),
        "none": ({"physics": {"deactivation": False, "freeze_settled_waves": False}},
                 {"MAX_HULL_POINTS": 10 ** 6, "substeps_for": fixed_substeps}),
    }
    report = {}
    for name, (overrides, patches) in variants.items():
        for key, value in patches.items():
            setattr(physics, key, value)
        try:
            for label, base in (("20_objects", twenty), ("fill_0.4", filled)):
                if name == "no_freezing" and label == "20_objects":
                    continue  # one wave: nothing to freeze
                merged = json.loads(json.dumps(base))
                for section, values in overrides.items():
                    merged.setdefault(section, {}).update(values)
                report[f"{label}/{name}"] = physics_seconds(merged, repeat)
        finally:
            physics.MAX_HULL_POINTS, physics.substeps_for = hull_points, substeps_for
    return report


HUNDRED_BIN = scaled_bin(100)
RELEASE_FRAMES = 60


def release_drift(scene, poses: dict, objects: dict, bodies: dict, passive: dict, cfg) -> dict:
    """The settled pile released from rest for RELEASE_FRAMES frames (every kept object active):
    how far its bodies move, in mm (largest, 95th percentile) and how many move more than 5 mm.
    A settled pile should hardly move; Bullet piles creep a little."""
    from generator.blender import physics

    kept = [objects[i] for i in poses]
    world = physics.DropWorld(scene, bodies, passive, cfg)
    world.start(kept, [])
    for frame in range(2, RELEASE_FRAMES + 2):
        scene.frame_set(frame)
    moved = np.array([np.linalg.norm(np.array(o.matrix_world)[:3, 3] - poses[i][:3, 3]) for i, o in zip(poses, kept)])
    world.close()
    return {"max_mm": round(1000 * float(moved.max()), 1), "p95_mm": round(1000 * float(np.percentile(moved, 95)), 1),
            "over_5mm": int((moved > 0.005).sum())}


def drop_figures(result, recipe, library, cpu_s: float) -> dict:
    """A binsynth drop's seconds (wall, CPU), frames, what left the bin and the deepest penetration
    between the settled meshes."""
    templates = {o.instance_id: (o.template, o.dimensions) for o in recipe.objects}
    meshes = posed_meshes([(*templates[i], pose) for i, pose in result.poses.items()], library)
    return {"wall_s": round(result.seconds, 2), "cpu_s": cpu_s, "frames": sum(w["frames"] for w in result.waves),
            "left_the_bin": len(result.removed), "max_penetration_mm": round(1000 * deepest_penetration(meshes)[0], 2)}


def hundred_objects(seeds: list[int]) -> list[dict]:
    """The 100-object target: fill 0.4 of the bin the curve uses for 100 objects, one scene per seed;
    physics seconds, frames, what left, the deepest penetration, and the pile released for 1 s."""
    import bpy

    from generator.blender import backend, compat
    from generator.library import resolve
    from generator.recipe import sample_scene_recipe

    points = []
    for seed in seeds:
        config = validate({"dataset": {"seed": seed}, "bin": HUNDRED_BIN, "objects": {"fill": FILL}}, "bench")
        library = resolve(config)
        recipe = sample_scene_recipe(config, library, 0)
        compat.reset_to_empty_scene()
        scene = bpy.context.scene
        built = backend.build_scene(recipe, library)
        passive, bodies = backend.bodies_of(built, recipe, library)
        with cpu_timed_drop() as cpu_seconds:
            result = backend.drop(scene, built, recipe, config, library)
        objects = {i: built.objects[i] for i in result.poses}  # the removed ones are deleted
        points.append({"seed": seed, "objects": len(recipe.objects),
                       **drop_figures(result, recipe, library, cpu_seconds[0]), "waves": len(result.waves), "redrops": sum(w["redrops"] for w in result.waves),
                       "released_1s": release_drift(scene, result.poses, objects, bodies, passive, config.physics)})
    return points


# BlenderProc's settle loop as its documentation gives it (simulate_physics_and_fix_final_poses with
# its defaults): Blender's default 24 fps, 10 substeps a frame, 10 solver iterations, no split
# impulse; simulate 4 s, then every 2 s stop once no body has moved 1 cm or turned 0.1 rad over the
# last second; at most 40 s.
BLENDERPROC_LOOP = {"fps": 24, "substeps_per_frame": 10, "solver_iterations": 10, "first_check_s": 4.0,
                    "check_every_s": 2.0, "max_s": 40.0, "moved_m": 0.01, "turned_rad": 0.1}


def blenderproc_loop(config_dict: dict) -> dict:
    """The config's first scene (one wave) dropped from binsynth's spawn poses with binsynth's bodies
    (collision shapes, masses, friction, damping, margin) and BlenderProc's loop; the drop's seconds
    (wall and CPU, from the collision proxies to the final poses), frames, and the pile it left."""
    import bpy

    from generator.blender import backend, compat, physics
    from generator.library import resolve
    from generator.recipe import sample_scene_recipe

    config = validate(config_dict, "bench")
    library = resolve(config)
    recipe = sample_scene_recipe(config, library, 0)
    if len({i.wave for i in recipe.objects}) != 1:
        raise SystemExit("bench_physics: the BlenderProc loop drops a single wave")
    compat.reset_to_empty_scene()
    scene = bpy.context.scene
    built = backend.build_scene(recipe, library)
    backend.place_wave(built.objects, {i.instance_id: (i.spawn_offset, i.spawn_quaternion) for i in recipe.objects},
                       backend.spawn_base_z(recipe, []))
    objects = [built.objects[i.instance_id] for i in recipe.objects]
    passive, bodies = backend.bodies_of(built, recipe, library)

    loop = BLENDERPROC_LOOP
    fps = loop["fps"]
    started, cpu_started = time.perf_counter(), time.process_time()
    for obj in objects:
        physics.add_hull_proxy(obj)
    cfg = config.physics.model_copy(update={"fps": fps, "substeps_per_frame": loop["substeps_per_frame"],
                                            "solver_iterations": loop["solver_iterations"], "deactivation": False,
                                            "max_frames": int(loop["max_s"] * fps)})
    drop_world = physics.DropWorld(scene, bodies, passive, cfg)
    drop_world.start(objects, []).use_split_impulse = False

    def poses() -> np.ndarray:
        return np.array([np.array(o.matrix_world) for o in objects])

    frame, check_s = 1, loop["first_check_s"]  # start() left the scene at frame 1
    while True:
        check = int(check_s * fps)
        for frame in range(frame + 1, check + 1):
            scene.frame_set(frame)
            if frame == check - fps:
                second_before = poses()
        now = poses()
        moved = float(np.linalg.norm(now[:, :3, 3] - second_before[:, :3, 3], axis=1).max())
        turned = float(physics.rotation_angles(second_before[:, :3, :3], now[:, :3, :3]).max())
        stopped = moved < loop["moved_m"] and turned < loop["turned_rad"]
        if stopped or check_s + loop["check_every_s"] >= loop["max_s"]:
            break
        check_s += loop["check_every_s"]
    drop_world.close()
    seconds, cpu = time.perf_counter() - started, time.process_time() - cpu_started

    outside = sum(backend.outside_bin_reason(pose[:3, 3], recipe) is not None for pose in now)
    meshes = posed_meshes([(i.template, i.dimensions, pose) for i, pose in zip(recipe.objects, now)], library)
    return {"wall_s": round(seconds, 2), "cpu_s": round(cpu, 2), "frames": check, "simulated_s": check_s,
            "stopped": stopped, "left_the_bin": outside,
            "max_penetration_mm": round(1000 * deepest_penetration(meshes)[0], 2)}


def versus_blenderproc(repeat: int) -> dict:
    """bench_generate's 20-object scene dropped by binsynth and by BlenderProc's loop, alternately."""
    from generator.blender import backend
    from generator.library import resolve
    from generator.recipe import sample_scene_recipe

    twenty = {"dataset": {"seed": 2024}, "objects": {"count": [20, 20]}}
    config = validate(twenty, "bench")
    library = resolve(config)
    runs: dict[str, list] = {"binsynth": [], "blenderproc_loop": []}
    for _ in range(repeat):
        recipe = sample_scene_recipe(config, library, 0)
        with cpu_timed_drop() as cpu_seconds:
            _, result, _ = backend.build_and_drop(recipe, config, library)
        runs["binsynth"].append(drop_figures(result, recipe, library, cpu_seconds[0]))
        runs["blenderproc_loop"].append(blenderproc_loop(twenty))
    ratio = np.median([r["cpu_s"] for r in runs["blenderproc_loop"]]) / np.median([r["cpu_s"] for r in runs["binsynth"]])
    return {**runs, "blenderproc_over_binsynth_cpu": round(float(ratio), 2)}


def presets(scenes: int) -> dict:
    report = {}
    for name in ("default", "ycb"):
        config = yaml.safe_load((REPO / "render_configs" / f"{name}.yaml").read_text())
        config["dataset"]["scenes"] = scenes
        config["camera"].update({"width": 320, "height": 240})
        config["render"] = FAST_RENDER
        with tempfile.TemporaryDirectory() as tmp:
            result = run_dataset(config, Path(tmp) / "ds")
        report[name] = {"scenes": scenes, "views": len(result["coco"]["images"]),
                        "objects": [len(s["recipe"]["objects"]) for s in result["scenes"]],
                        "physics_s": [round(t, 2) for t in result["physics_s"]],
                        "left_share": result["manifest"]["settle"]["left_bin_share"],
                        "skipped": len(result["manifest"]["settle"]["skipped_scenes"]),
                        **label_stats(result["coco"]["annotations"])}
    return report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=2, help="scenes per curve point")
    parser.add_argument("--repeat", type=int, default=2, help="runs per ablation variant")
    parser.add_argument("--seed", type=int, default=2024)
    parser.add_argument("--presets", action="store_true", help="also the label statistics of the presets")
    parser.add_argument("--skip-blenderproc", action="store_true", help="leave out the BlenderProc loop comparison")
    parser.add_argument("--hundred-seeds", type=int, nargs="*", default=[2024, 7, 11, 3, 5],
                        help="seeds of the 100-object scenes (none: leave them out)")
    parser.add_argument("--skip-curve", action="store_true")
    parser.add_argument("--skip-ablation", action="store_true")
    parser.add_argument("--skip-fill", action="store_true", help="leave out the fill-0.6 euro container")
    parser.add_argument("--out", type=Path, help="also write the JSON here")
    args = parser.parse_args()
    started = time.perf_counter()
    result: dict = {}
    if not args.skip_curve:
        result["curve"] = [curve_point(n, args.scenes, args.seed) for n in CURVE]
    if not args.skip_fill:
        result["fill_0.6"] = pile_point({"dataset": {"scenes": args.scenes, "views_per_scene": 1, "seed": args.seed,
                                                     "min_visible_pixels": 20},
                                         "camera": LABEL_VIEW, "objects": {"fill": 0.6}, "render": FAST_RENDER},
                                        args.scenes)
    if not args.skip_ablation:
        result["ablation_physics_s"] = ablation(args.repeat)
    if args.hundred_seeds:
        result["hundred_objects"] = hundred_objects(args.hundred_seeds)
    if not args.skip_blenderproc:
        result["versus_blenderproc"] = versus_blenderproc(args.repeat)
    if args.presets:
        result["presets"] = presets(2)
    result["bench_s"] = round(time.perf_counter() - started, 1)
    emit(result, args.out, sort_keys=True)


if __name__ == "__main__":
    main()
