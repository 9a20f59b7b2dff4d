"""Benchmark: the cost of deformable waves (Blender's cloth solver); prints one JSON line.

``curve``: one wave of 1, 2, 4 and 6 shipped pouches dropped into the empty euro container: cloth seconds
(wall and CPU of this process), frames (summed over the sheets, which drape one after another) and
seconds per sheet-frame.

``logistics``: 20 rigid parts (boxes, cans, bottles; waves 0 and 2) and 6 deformables (polybags,
pouches, mailers; wave 1) against the same scene with each deformable replaced by a rigid box of its
rest mesh's size, at the same spawn poses: the drop's seconds (wall and CPU), frames per wave, and
their ratio (target: at most 2).

    .venv/bin/python bench/bench_deformables.py [--scenes 2] [--skip-curve] [--skip-logistics] [--redrops 2] [--out FILE]
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from dataclasses import replace
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


from bench_output import emit  # noqa: E402

from generator.config import validate  # noqa: E402
from generator.library import resolve  # noqa: E402
from generator.recipe import sample_scene_recipe  # noqa: E402

RIGID_CLASSES = {"box": 1, "can": 1, "bottle": 1}
DEFORMABLE_CLASSES = {"polybag": 1, "pouch": 1, "mailer": 1}
CURVE = (1, 2, 4, 6)


REDROPS = {"redrops": 2}  # --redrops sets it


def scene_config(classes: dict, count: int, waves: int, seed: int):
    return validate({"dataset": {"scenes": 1, "seed": seed}, "physics": REDROPS,
                     "objects": {"classes": classes, "count": [count, count], "waves": waves}}, "bench")


@contextlib.contextmanager
def timed_cloth():
    """Within it, each cloth run's (wall, CPU) seconds are appended to the list it yields."""
    from generator.blender import cloth

    simulate, runs = cloth.simulate, []

    def timed(*args):
        wall, cpu = time.perf_counter(), time.process_time()
        try:
            return simulate(*args)
        finally:
            runs.append((time.perf_counter() - wall, time.process_time() - cpu))
    cloth.simulate = timed
    try:
        yield runs
    finally:
        cloth.simulate = simulate


def drop(recipe, config, library) -> dict:
    """The drop's figures; a scene that does not settle gives its settle record up to that wave."""
    from generator.backend import UnsettledScene
    from generator.blender import backend

    with timed_cloth() as runs:
        wall, cpu = time.perf_counter(), time.process_time()
        try:
            _, result, _ = backend.build_and_drop(recipe, config, library)
            waves, kept = result.waves, {"kept": len(result.poses), "deformed": len(result.deformed)}
        except UnsettledScene as unsettled:
            waves, kept = unsettled.waves, {"unsettled": str(unsettled)}
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    return {"seconds": round(wall, 2), "cpu_seconds": round(cpu, 2),
            "cloth_seconds": round(sum(w for w, _ in runs), 2), "cloth_cpu_seconds": round(sum(c for _, c in runs), 2),
            "waves": [{k: w[k] for k in ("wave", "objects", "frames", "settled", "redrops")}
                      | {"deformable": w.get("deformable", False)} for w in waves], **kept}


def curve(seed: int) -> list[dict]:
    points = []
    for n in CURVE:
        config = scene_config({"pouch": 1}, n, 1, seed)
        library = resolve(config)
        figures = drop(sample_scene_recipe(config, library, 0), config, library)
        frames = figures["waves"][0]["frames"]
        points.append({"pouches": n, "frames": frames, "settled": figures["waves"][0]["settled"],
                       "redrops": figures["waves"][0]["redrops"], "cloth_seconds": figures["cloth_seconds"],
                       "cloth_cpu_seconds": figures["cloth_cpu_seconds"],
                       "seconds_per_sheet_frame": round(figures["cloth_seconds"] / frames, 4)})
    return points


def logistics_recipes(seed: int):
    """(config, library, recipe with 6 deformables, the same with 6 rigid boxes in their place)."""
    config = scene_config({**RIGID_CLASSES, **DEFORMABLE_CLASSES}, 26, 3, seed)
    library = resolve(config)
    rigid = sample_scene_recipe(scene_config(RIGID_CLASSES, 20, 2, seed), library, 0)
    bags = sample_scene_recipe(scene_config(DEFORMABLE_CLASSES, 6, 1, seed), library, 0).objects
    boxes = sample_scene_recipe(scene_config({"box": 1}, 6, 1, seed), library, 0).objects
    parts = [replace(o, wave=2 * o.wave) for o in rigid.objects]  # waves 0 and 2
    bags = [replace(b, instance_id=21 + k, wave=1) for k, b in enumerate(bags)]
    # a box of each bag's rest extents (in the bag's frame), at the bag's spawn pose
    stand_ins = [replace(box, instance_id=bag.instance_id, wave=1, spawn_offset=bag.spawn_offset,
                         spawn_quaternion=bag.spawn_quaternion,
                         dimensions=dict(zip(("length_m", "width_m", "height_m"),
                                             library.mesh(bag.template, bag.dimensions).extents.tolist())))
                 for box, bag in zip(boxes, bags)]
    return config, library, replace(rigid, objects=parts + bags), replace(rigid, objects=parts + stand_ins)


def logistics(scenes: int) -> list[dict]:
    rows = []
    for seed in range(scenes):
        config, library, with_bags, with_boxes = logistics_recipes(seed)
        bags, boxes = drop(with_bags, config, library), drop(with_boxes, config, library)
        rows.append({"seed": seed, "deformable": bags, "rigid_boxes": boxes,
                     "ratio": round(bags["seconds"] / boxes["seconds"], 2),
                     "cpu_ratio": round(bags["cpu_seconds"] / boxes["cpu_seconds"], 2)})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=2)
    parser.add_argument("--skip-curve", action="store_true")
    parser.add_argument("--skip-logistics", action="store_true")
    parser.add_argument("--redrops", type=int, default=2, help="physics.redrops (fewer bound the bench's time)")
    parser.add_argument("--out", type=Path, help="also write the JSON line here")
    args = parser.parse_args()
    REDROPS["redrops"] = args.redrops
    report: dict = {"bench": "deformables", "redrops": args.redrops}
    if not args.skip_curve:
        report["curve"] = curve(1)
    if not args.skip_logistics:
        report["logistics"] = logistics(args.scenes)
    emit(report, args.out)


if __name__ == "__main__":
    main()
