"""Benchmark: BlenderProc 2.8's bin-picking recipe through its own API, as a user writes it; one JSON line.

The peer side of issue 30's ratio: a plain open box on a floor, 20 random primitives (cubes, cylinders,
spheres, cones of 3-8 cm, random principled colours) placed above it with ``bproc.object.sample_poses`` and
dropped with ``bproc.object.simulate_physics_and_fix_final_poses`` (its defaults), one area light over the
bin, a camera about 1 m above it, 640x480. Rendered with BlenderProc's defaults (``bproc.init()``) except
the recipe's 64 samples, fixed (``set_max_amount_of_samples(64)``, ``set_noise_threshold(0)``); the denoiser
is its default, OpenImageDenoise in the compositor; the depth output is on, as BlenderProc users have it.
Each view is one ``bproc.renderer.render()`` call, timed whole (path tracing, denoising, the PNG and EXR
it writes and reads back). ``--default-settings`` leaves DefaultConfig's sampling as it is (1024 samples,
adaptive threshold 0.01) and renders one view.

The settings in effect are read back from Cycles and checked against bench/blenderproc_settings.py;
a mismatch is printed, put in the JSON, and the exit status is 1.

Runs only in the bench environment (bpy 4.2.0, blenderproc 2.8.0), never in .venv:

    make bench-blenderproc
    .venv-blenderproc/bin/python bench/bench_blenderproc.py [--views 3] [--seed 2024] [--default-settings]
        [--cpu] [--width 640 --height 480] [--hdf5 DIR] [--out bench/results/blenderproc.json]
"""

from __future__ import annotations

import argparse
import importlib
import os
import random
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench_output import cpu_seconds, emit
from blenderproc_settings import DEFAULT, RECIPE, RENDER, COMPOSITOR_DENOISE, VIEW_TRANSFORM, mismatches

API_MODULES = ("camera", "material", "math", "object", "renderer", "sampler", "types", "utility", "writer")
SHAPES = ("CUBE", "CYLINDER", "SPHERE", "CONE")
BIN_INNER_M = (0.40, 0.30, 0.15)  # length, width, height
WALL_M = 0.01


def import_blenderproc(frames_dir: str):
    """``blenderproc`` with its API bound as ``bproc.<module>``, on the bpy module of this environment.

    BlenderProc 2.8.0 binds its API only inside the Blender it downloads (``blenderproc run``), where its
    package ``__init__`` first pip-installs its requirements into that Blender; its external-bpy mode
    (``USE_EXTERNAL_BPY_MODULE``) came after 2.8.0. So this binds the same public API modules itself, and
    the requirements are pinned in bench/requirements-blenderproc.txt instead."""
    # Tells 2.8.0's __init__ that it is being run by its own launcher, so it binds nothing and raises nothing.
    os.environ["OUTSIDE_OF_THE_INTERNAL_BLENDER_PYTHON_ENVIRONMENT_BUT_IN_RUN_SCRIPT"] = "1"
    import blenderproc as bproc
    from blenderproc.python.utility.SetupUtility import SetupUtility

    SetupUtility.setup_utility_paths(frames_dir)  # where render() writes the frames it reads back and deletes
    for name in API_MODULES:
        setattr(bproc, name, importlib.import_module(f"blenderproc.api.{name}"))
    return bproc


def init(bproc, bpy) -> None:
    """``bproc.init()`` of 2.8.0 (python/utility/Initializer.py:16-58) less its language step.

    That step sets the interface language to en_US, which the pip bpy cannot (it has only DEFAULT) and
    which no render reads; BlenderProc's own later external-bpy mode skips it too. The rest are init's own
    calls, in its order, so DefaultConfig is applied exactly as init applies it."""
    from blenderproc.python.utility.GlobalStorage import GlobalStorage
    from blenderproc.python.utility.Initializer import _Initializer, clean_up

    clean_up(clean_up_camera=True)
    bpy.context.scene.render.engine = "CYCLES"
    bproc.renderer.set_render_devices()
    _Initializer.set_default_parameters()
    GlobalStorage.add("bproc_init_complete", True)


def build_bin(bproc) -> list:
    """A floor and an open box of five thin cubes, passive in the simulation; grey plastic."""
    length, width, height = BIN_INNER_M
    half_l, half_w, half_t = length / 2 + WALL_M, width / 2 + WALL_M, WALL_M / 2
    parts = [  # (location, half extents): the cube primitive spans -1..1, so its scale is the half extent
        ((0, 0, half_t), (half_l, half_w, half_t)),
        ((half_l - half_t, 0, height / 2 + WALL_M), (half_t, half_w, height / 2)),
        ((-half_l + half_t, 0, height / 2 + WALL_M), (half_t, half_w, height / 2)),
        ((0, half_w - half_t, height / 2 + WALL_M), (half_l, half_t, height / 2)),
        ((0, -half_w + half_t, height / 2 + WALL_M), (half_l, half_t, height / 2)),
    ]
    plastic = bproc.material.create("bin")
    plastic.set_principled_shader_value("Base Color", [0.25, 0.3, 0.35, 1.0])
    plastic.set_principled_shader_value("Roughness", 0.6)
    box = []
    for location, half in parts:
        part = bproc.object.create_primitive("CUBE", location=location, scale=half)
        part.replace_materials(plastic)
        box.append(part)
    floor = bproc.object.create_primitive("PLANE", scale=[2, 2, 1])
    concrete = bproc.material.create("floor")
    concrete.set_principled_shader_value("Base Color", [0.4, 0.4, 0.4, 1.0])
    concrete.set_principled_shader_value("Roughness", 0.9)
    floor.replace_materials(concrete)
    for part in [floor, *box]:
        part.enable_rigidbody(active=False, collision_shape="BOX")
    return box


def add_objects(bproc, count: int) -> list:
    """``count`` primitives of 3-8 cm with random colours, roughness and metallic, active in the simulation."""
    objects = []
    for i in range(count):
        shape = SHAPES[i % len(SHAPES)]
        size = np.random.uniform(0.03, 0.08)
        scale = [size / 2] * 3 if shape in ("CUBE", "SPHERE") else [size / 2.5, size / 2.5, size / 2]
        obj = bproc.object.create_primitive(shape, scale=scale)
        material = bproc.material.create(f"object_{i}")
        material.set_principled_shader_value("Base Color", [*np.random.uniform(0.05, 1.0, 3), 1.0])
        material.set_principled_shader_value("Roughness", np.random.uniform(0.2, 1.0))
        material.set_principled_shader_value("Metallic", float(np.random.rand() < 0.2))
        obj.replace_materials(material)
        obj.enable_rigidbody(active=True)
        objects.append(obj)
    return objects


def place_above_bin(bproc, objects: list) -> None:
    length, width, height = BIN_INNER_M

    def sample_pose(obj) -> None:
        obj.set_location(np.random.uniform([-length / 2.5, -width / 2.5, height + 0.05],
                                           [length / 2.5, width / 2.5, height + 0.35]))
        obj.set_rotation_euler(bproc.sampler.uniformSO3())

    bproc.object.sample_poses(objects, sample_pose_func=sample_pose)


def camera_poses(bproc, objects: list, views: int) -> list:
    """``views`` poses about 1 m above the bin, each looking at BlenderProc's point of interest of the pile."""
    poi = bproc.object.compute_poi(objects)
    poses = []
    for _ in range(views):
        location = bproc.sampler.shell(center=[0, 0, BIN_INNER_M[2] / 2], radius_min=0.95, radius_max=1.05,
                                       elevation_min=65, elevation_max=88)
        rotation = bproc.camera.rotation_from_forward_vec(poi - location,
                                                          inplane_rot=np.random.uniform(-0.7854, 0.7854))
        poses.append(bproc.math.build_transformation_mat(location, rotation))
    return poses


def settings_in_effect(bpy, tables: dict) -> dict:
    """What Cycles, the render settings and the compositor hold now, for the entries the tables name."""
    scene = bpy.context.scene
    denoise = [node for node in scene.node_tree.nodes if node.bl_idname == COMPOSITOR_DENOISE["node"]]
    fed = {link.to_socket.name: link.from_socket.name for node in denoise for link in scene.node_tree.links
           if link.to_node == node}
    return {
        "cycles": {name: getattr(scene.cycles, name) for name in tables["cycles"]},
        "render": {name: getattr(scene.render, name) for name in tables["render"]},
        "view_transform": scene.view_settings.view_transform,
        "compositor_denoise": {
            "node": denoise[0].bl_idname if len(denoise) == 1 else f"{len(denoise)} denoise nodes",
            "albedo_pass": fed.get("Albedo"),
            "normal_pass": fed.get("Normal"),
            "prefilter": denoise[0].prefilter if denoise else None,
            "use_hdr": denoise[0].use_hdr if denoise else None,
        },
        "device": scene.cycles.device,
        "compute_device_type": bpy.context.preferences.addons["cycles"].preferences.compute_device_type,
    }


def settings_mismatches(bpy, tables: dict, in_effect: dict) -> dict:
    scene = bpy.context.scene
    found = {f"cycles.{k}": v for k, v in mismatches(tables["cycles"], scene.cycles).items()}
    found.update({f"render.{k}": v for k, v in mismatches(tables["render"], scene.render).items()})
    if in_effect["view_transform"] != VIEW_TRANSFORM:
        found["view_transform"] = [VIEW_TRANSFORM, in_effect["view_transform"]]
    found.update({f"compositor_denoise.{k}": [want, in_effect["compositor_denoise"][k]]
                  for k, want in COMPOSITOR_DENOISE.items() if in_effect["compositor_denoise"][k] != want})
    return found


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=int, default=3)
    parser.add_argument("--objects", type=int, default=20)
    parser.add_argument("--seed", type=int, default=2024)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--default-settings", action="store_true",
                        help="DefaultConfig's sampling (1024 samples, adaptive 0.01), one view")
    parser.add_argument("--cpu", action="store_true", help="render on the CPU even where Cycles lists a GPU")
    parser.add_argument("--hdf5", type=Path, help="write each view's colours and depth here with "
                        "bproc.writer.write_hdf5, as BlenderProc users do (not timed)")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    if args.views < 1 or args.objects < 1 or args.width < 1 or args.height < 1:
        parser.error("--views, --objects, --width and --height must be at least 1")
    with tempfile.TemporaryDirectory(prefix="bench-blenderproc-") as scratch:
        return run(args, scratch)


def run(args: argparse.Namespace, frames_dir: str) -> int:
    views = 1 if args.default_settings else args.views
    load_start = os.getloadavg()
    started = time.perf_counter()
    bproc = import_blenderproc(frames_dir)
    import bpy

    random.seed(args.seed)
    np.random.seed(args.seed)  # BlenderProc's samplers draw from numpy's global generator
    init(bproc, bpy)
    if args.cpu:
        bproc.renderer.set_render_devices(use_only_cpu=True)
    if not args.default_settings:
        bproc.renderer.set_max_amount_of_samples(64)
        bproc.renderer.set_noise_threshold(0)
    bproc.renderer.enable_depth_output(activate_antialiasing=False)
    bproc.camera.set_resolution(args.width, args.height)
    tables = {"cycles": DEFAULT if args.default_settings else RECIPE, "render": RENDER}

    bin_parts = build_bin(bproc)
    objects = add_objects(bproc, args.objects)
    light = bproc.types.Light(light_type="AREA")
    light.set_location([0.1, -0.1, 1.2])
    light.set_energy(50)
    t0 = time.perf_counter()
    place_above_bin(bproc, objects)
    placement_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    bproc.object.simulate_physics_and_fix_final_poses()
    physics_s = time.perf_counter() - t0
    half_inner = np.array(BIN_INNER_M[:2]) / 2
    inside = sum(bool(np.all(np.abs(obj.get_location()[:2]) <= half_inner)) for obj in objects)

    for pose in camera_poses(bproc, objects, views):
        bproc.camera.add_camera_pose(pose)
    setup_s = time.perf_counter() - started
    view_s, view_cpu_s = [], []
    for frame in range(views):
        bproc.utility.set_keyframe_render_interval(frame_start=frame, frame_end=frame + 1)
        t0, cpu0 = time.perf_counter(), cpu_seconds()
        data = bproc.renderer.render()
        view_s.append(time.perf_counter() - t0)
        view_cpu_s.append(cpu_seconds() - cpu0)
        colors, depth = data["colors"][0], data["depth"][0]
        if colors.shape[:2] != (args.height, args.width) or depth.shape != (args.height, args.width):
            print(f"bench_blenderproc: render returned {colors.shape} colours and {depth.shape} depth, "
                  f"expected {args.height}x{args.width}", file=sys.stderr)
            return 1
        if args.hdf5:
            bproc.writer.write_hdf5(str(args.hdf5), data, append_to_existing_output=True)

    in_effect = settings_in_effect(bpy, tables)
    wrong = settings_mismatches(bpy, tables, in_effect)
    result = {
        "bench": "blenderproc",
        "mode": "default_settings" if args.default_settings else "recipe_64spp",
        "blenderproc": bproc.__version__,
        "blender": bpy.app.version_string,
        "resolution": [args.width, args.height],
        "objects": args.objects,
        "objects_in_bin": inside,
        "bin_parts": len(bin_parts),
        "seed": args.seed,
        "views": views,
        "s_per_view": round(sum(view_s) / views, 3),
        "first_view_s": round(view_s[0], 3),
        "later_views_mean_s": round(sum(view_s[1:]) / (views - 1), 3) if views > 1 else None,
        "view_s": [round(s, 3) for s in view_s],
        "cpu_s_per_view": round(sum(view_cpu_s) / views, 3),
        "view_cpu_s": [round(s, 3) for s in view_cpu_s],
        "placement_s": round(placement_s, 3),
        "physics_s": round(physics_s, 3),
        "setup_s": round(setup_s, 3),
        "settings": in_effect,
        "settings_match_table": not wrong,
        "settings_mismatches": wrong,
        "machine": {"nproc": os.cpu_count(), "cpus_usable": len(os.sched_getaffinity(0)),
                    "loadavg_start": [round(x, 2) for x in load_start],
                    "loadavg_end": [round(x, 2) for x in os.getloadavg()]},
    }
    emit(result, args.out)
    if wrong:
        print(f"bench_blenderproc: the settings in effect differ from bench/blenderproc_settings.py: {wrong}",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    status = main()
    sys.stdout.flush()
    sys.stderr.flush()
    # bpy 4.2.0's exit handlers call into the finalised interpreter (bpy_class_free from ~SpaceType) once
    # BlenderProc's modules are loaded, a segfault after all work is done: leave before they run.
    os._exit(status)
