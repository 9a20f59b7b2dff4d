"""Benchmark: grasp labelling cost and yield, default preset (and a few YCB meshes).

For ``--scenes`` scenes of ``render_configs/default.yaml`` with ``grasps.enabled``: the scene is
built and dropped in Blender (no render), and the grasp labels of the settled pile are computed
(``labelling.label_scene``: every object's candidates, each procedural instance sampled afresh,
then reach and collisions). Reported per scene: the labelling seconds; per object and per class:
object-frame jaw and suction candidates, reachable and kept jaw grasps; and the share of the
top-layer objects (the gravity layout's layer 0: nothing above them) with any kept jaw grasp.
With ``--ycb`` the jaw candidates of those YCB classes (their sampling seconds, a cold cache).

``--code DIR`` runs another checkout's ``generator`` (the code before a change) with this script.
Prints one JSON line.

    .venv/bin/python bench/bench_grasps.py [--scenes 2] [--ycb 025_mug 024_bowl] [--code /work/main] [--out F]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_output import emit  # noqa: E402


def _scene(config, library, scene_id: int) -> dict:
    from generator.blender import backend
    from generator.grasps import labelling
    from generator.labels.gravity import gravity_layout
    from generator.labels.layout import LAYER_TOP
    from generator.pipeline import scene_geometry
    from generator.recipe import sample_scene_recipe

    recipe = sample_scene_recipe(config, library, scene_id)
    _, physics, _ = backend.build_and_drop(recipe, config, library)
    meshes, bin_mesh, _ = scene_geometry(recipe, physics, library)
    gravity = gravity_layout(meshes, *recipe.bin.inner_rim_half_extents(), config.labels, recipe.bin.centre_xy())
    top = {i for i, layer in zip(gravity.instance_ids, gravity.layers) if layer == LAYER_TOP}
    start = time.perf_counter()
    grasps = labelling.label_scene(recipe, physics, library, bin_mesh, config.grasps, meshes)
    seconds = time.perf_counter() - start
    jaw, suction = grasps.parallel_jaw, grasps.suction
    objects = []
    for inst in recipe.objects:
        if inst.instance_id not in physics.poses:
            continue
        i = inst.instance_id
        mine, cup = jaw.instance_id == i, suction.instance_id == i
        objects.append({"instance_id": i, "class": inst.template, "top": i in top,
                        "jaw_candidates": int(mine.sum()), "jaw_reachable": int((mine & jaw.reachable).sum()),
                        "jaw_kept": int((mine & jaw.kept).sum()),
                        "suction_candidates": int(cup.sum()), "suction_kept": int((cup & suction.kept).sum())})
    return {"scene_id": scene_id, "objects": objects, "label_s": round(seconds, 3)}


def _summary(objects: list[dict]) -> dict:
    def share(rows):
        return round(sum(r["jaw_kept"] > 0 for r in rows) / len(rows), 3) if rows else None

    per_class = defaultdict(list)
    for row in objects:
        per_class[row["class"]].append(row)
    classes = {name: {"objects": len(rows),
                      **{f"{k}_per_object": round(sum(r[k] for r in rows) / len(rows), 2)
                         for k in ("jaw_candidates", "jaw_reachable", "jaw_kept", "suction_candidates",
                                   "suction_kept")},
                      "share_with_jaw_kept": share(rows),
                      "share_of_top_with_jaw_kept": share([r for r in rows if r["top"]])}
               for name, rows in sorted(per_class.items())}
    kept = sum(r["jaw_kept"] for r in objects)
    return {"objects": len(objects), "jaw_kept": kept, "jaw_kept_per_object": round(kept / len(objects), 2),
            "share_with_jaw_kept": share(objects), "top_objects": sum(r["top"] for r in objects),
            "share_of_top_with_jaw_kept": share([r for r in objects if r["top"]]), "classes": classes}


def _ycb(names: list[str]) -> dict:
    from generator.config import load_config
    from generator.grasps.candidates import SamplingSettings, sample_grasps
    from generator.library import resolve

    config = load_config(HERE.parent / "render_configs" / "ycb.yaml", ["grasps.enabled=true"])
    library = resolve(config, "ycb.yaml")
    settings = SamplingSettings.from_config(config.grasps)
    result = {}
    for name in names:
        mesh = library.geometry(name, {}).mesh
        start = time.perf_counter()
        grasps = sample_grasps(mesh, settings, 1)
        result[name] = {"faces": len(mesh.faces), "jaw_candidates": len(grasps.jaw_widths),
                        "suction_candidates": len(grasps.suction_points),
                        "sample_s": round(time.perf_counter() - start, 3)}
    return result


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--scenes", type=int, default=2)
    parser.add_argument("--ycb", nargs="*", default=[])
    parser.add_argument("--code", type=Path, default=HERE.parent, help="checkout whose generator is measured")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    sys.path.insert(0, str(args.code.resolve()))
    os.environ["BINSYNTH_CACHE_DIR"] = tempfile.mkdtemp(prefix="binsynth-grasp-cache-")  # start cold

    import generator
    from generator.config import load_config
    from generator.library import resolve

    config = load_config(HERE.parent / "render_configs" / "default.yaml", ["grasps.enabled=true"])
    library = resolve(config, "default.yaml")
    scenes = [_scene(config, library, k) for k in range(args.scenes)]
    objects = [row for scene in scenes for row in scene["objects"]]
    result = {"bench": "grasps", "code": str(Path(generator.__file__).parent.parent), "preset": "default",
              "label_s_per_scene": [s["label_s"] for s in scenes],
              "objects_per_scene": [len(s["objects"]) for s in scenes], **_summary(objects),
              "per_object": objects, "ycb": _ycb(args.ycb)}
    emit(result, args.out)


if __name__ == "__main__":
    main()
