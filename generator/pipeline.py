"""Dataset generation: config -> recipes -> Blender -> labels -> files on disk.

Each scene is written into ``scenes/<id>.partial`` and renamed into place only when every one of
its files is on disk, so a crash never leaves a scene that looks finished.
"""

from __future__ import annotations

import platform
import resource
import shutil
import tempfile
import time
import warnings
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np
import trimesh
import yaml

import generator
from generator.config import Config
from generator.labels import deformed as deformed_sheets
from generator.labels.annotate import SceneObject, ViewLabels, label_view
from generator.labels.keypoints import keypoint_vertices
from generator.labels.gravity import GravityLayout, gravity_layout
from generator.labels.layout import DIFFICULTY_EMPTY
from generator.labels.masks import view_masks
from generator.geometry.lens import Lens, lens_for
from generator.library import Library
from generator.materials import MIRRORING, SEE_THROUGH
from generator.recipe import SceneRecipe, sample_scene_recipe
from generator.backend import Backend, PhysicsResult, RenderedView, SceneSkippedWarning, UnsettledScene
from generator.io.jsonfile import rounded
from generator.sensors import DEPTH_SENSORS, stereo
from generator.sensors.measurement import INFRARED_FILES, SensorView
from generator.io import atomic, images, dataset_files
from generator import annotations as annotation_labels
from generator.annotations import coco, order

SENSOR_STREAM = 11  # the depth sensor draws from rng([seed, scene, view, 11]): nothing else moves


@dataclass
class StageTimes:
    """Seconds per stage, summed over the run (per-view figures are divided by the view count)."""

    startup: float = 0.0
    scene_build: float = 0.0
    physics: float = 0.0
    render: float = 0.0
    sensor: float = 0.0  # the depth sensor: its own renders (stereo) and its model
    labels: float = 0.0
    writing: float = 0.0
    views: int = 0
    scenes: int = 0
    render_per_view: list[float] = field(default_factory=list)
    labels_per_view: list[float] = field(default_factory=list)


@dataclass
class GenerationSummary:
    out_dir: Path
    scenes: int
    images: int
    annotations: int
    removed_objects: int
    times: StageTimes


def _gravity_record(gravity: GravityLayout) -> dict:
    return {"objects": order.order_objects(gravity.instance_ids, gravity.occlusion, gravity.layers, gravity.edges)}


def _order_record(recipe: SceneRecipe, view_id: int, labels: ViewLabels) -> dict:
    image = coco.image_id(recipe.scene_id, view_id)
    ids = [o.visible.instance_id for o in labels.objects]
    extra = [{"annotation_id": coco.annotation_id(image, i)} for i in ids]
    return {"scene_id": recipe.scene_id, "view_id": view_id, "image_id": image, "difficulty": labels.difficulty,
            "objects": order.order_objects(ids, [o.occlusion for o in labels.objects],
                                           [o.layer for o in labels.objects], labels.edges, extra)}


def deformed_mesh_file(scene_id: int, instance_id: int) -> str:
    """A deformable's settled sheet (PLY, world frame, metres, the rest mesh's faces), relative to the dataset root."""
    return f"{dataset_files.SCENES}/{dataset_files.scene_dir_name(scene_id)}/deformed_{instance_id:03d}.ply"


def _object_record(recipe: SceneRecipe, inst, physics: PhysicsResult) -> dict:
    """A kept object of the scene record: its rigid pose, or for a deformable none (null) and the
    file of its settled sheet (rigid records stay as they were)."""
    record = {"instance_id": inst.instance_id, "template": inst.template, "category_id": inst.category_id}
    if inst.instance_id not in physics.deformed:
        return {**record, "T_world_from_object": rounded(physics.poses[inst.instance_id])}
    return {**record, "T_world_from_object": None, "deformable": True,
            "deformed_mesh": deformed_mesh_file(recipe.scene_id, inst.instance_id)}


def _scene_record(recipe: SceneRecipe, physics: PhysicsResult, gravity: GravityLayout, image_records: list,
                  annotation_records: list, label_summaries: dict) -> dict:
    return {
        "scene_id": recipe.scene_id,
        "recipe": recipe.to_dict(),
        "objects": [_object_record(recipe, i, physics) for i in recipe.objects if i.instance_id in physics.poses],
        "removed": [asdict(r) for r in physics.removed],
        "physics": {"waves": physics.waves},
        "gravity_layout": _gravity_record(gravity),
        **label_summaries,  # those of the enabled annotation labels (grasps): other records stay as they were
        "images": image_records,
        "annotations": annotation_records,
    }


def scene_geometry(recipe: SceneRecipe, physics: PhysicsResult, library: Library) -> tuple[dict, object, dict]:
    """What the labels need of a settled scene: (world meshes, bin mesh, objects), keyed by instance_id.

    A deformable (its id in ``physics.deformed``) is its settled sheet: the rest mesh's faces on the
    deformed vertices, an identity pose, its keypoints the deformed positions of the rest-mesh
    vertices they sit on, and superquadrics fitted to the sheet here, per scene (the library's
    are of the rest shape)."""
    meshes, objects = {}, {}
    for inst in recipe.objects:
        if inst.instance_id not in physics.poses:
            continue
        pose = physics.poses[inst.instance_id]
        mesh = library.mesh(inst.template, inst.dimensions)
        keypoints = library.keypoints(inst.template, inst.dimensions)[1]
        if inst.instance_id in physics.deformed:
            on = keypoint_vertices(mesh.vertices, keypoints, inst.template)
            mesh = deformed_sheets.deformed_mesh(mesh, physics.deformed[inst.instance_id])
            objects[inst.instance_id] = SceneObject(inst.category_id, np.eye(4), mesh.vertices[on],
                                                    deformed_sheets.superquadrics(mesh, library.fit_settings), True)
        else:
            mesh.apply_transform(pose)
            objects[inst.instance_id] = SceneObject(inst.category_id, pose, keypoints,
                                                    library.superquadrics(inst.template, inst.dimensions))
        meshes[inst.instance_id] = mesh
    return meshes, recipe.bin.mesh(), objects


def _surface_ids(recipe: SceneRecipe, families: tuple[str, ...]) -> list[int]:
    return [i.instance_id for i in recipe.objects if i.material.family in families]


def _sensor_depth(rendered: RenderedView, recipe: SceneRecipe, meshes: dict, bin_mesh, config: Config):
    """What the configured depth sensor measures of a view (None for one that measures nothing), on
    the pinhole the view was rendered with."""
    cfg = config.sensor.depth
    measure = DEPTH_SENSORS[cfg.model].measure
    if measure is None:
        return None
    view = recipe.views[rendered.view_id]
    pinhole = rendered.pinhole
    depth, instance_map, K = ((pinhole.depth, pinhole.instance_map, pinhole.K) if pinhole else
                              (rendered.depth, rendered.instance_map, view.intrinsics.K))
    rng = np.random.default_rng([recipe.seed, recipe.scene_id, view.view_id, SENSOR_STREAM])
    return measure(SensorView(depth, instance_map, K, view.T_cam_from_world, meshes, bin_mesh,
                              _surface_ids(recipe, SEE_THROUGH), _surface_ids(recipe, MIRRORING),
                              rendered.infrared, rng), cfg)


def _infrared_camera(rendered: RenderedView, view) -> tuple | None:
    """(K, width, height) of the depth sensor's infrared pair: the pinhole the view was rendered with."""
    if rendered.infrared is None:
        return None
    height, width = rendered.infrared[0].shape
    return (rendered.pinhole.K if rendered.pinhole else view.intrinsics.K), width, height


def _write_view(scene_dir: Path, recipe: SceneRecipe, geometry: tuple, rendered: RenderedView, config: Config,
                times: StageTimes, lens: Lens | None, label_states: dict) -> tuple[dict, list]:
    view = recipe.views[rendered.view_id]
    start = time.perf_counter()
    meshes, bin_mesh, objects = geometry
    dist = lens.dist if lens else None
    masks = view_masks(rendered.instance_map, meshes, bin_mesh, view.intrinsics.K, view.T_cam_from_world,
                       depth=rendered.depth, lens=lens)
    labels = label_view(rendered.instance_map, rendered.depth, masks, objects, view.intrinsics.K,
                        view.T_cam_from_world, config.dataset.min_visible_pixels, config.labels, dist)
    files = dataset_files.view_files(recipe.scene_id, view.view_id, DEPTH_SENSORS[config.sensor.depth.model].view_files)
    image = coco.image_record(recipe, view, files, labels, rendered.exposure_ev, config.camera.view_transform,
                              config.sensor, _infrared_camera(rendered, view), rendered.render_device)
    annotated = {o.visible.instance_id: coco.annotation_id(image["id"], o.visible.instance_id) for o in labels.objects}
    fields, label_files = annotation_labels.label_view(label_states, annotation_labels.ViewInputs(
        recipe, view, image["id"], annotated, labels, rendered, config, dist))
    annotations = coco.annotation_records(recipe, view, labels, fields)
    labels_s = time.perf_counter() - start

    start = time.perf_counter()
    measured = _sensor_depth(rendered, recipe, meshes, bin_mesh, config)
    if measured is not None and lens is not None:  # registered to the colour image, through its lens
        measured = lens.remap_labels(measured)
    sensor_s = time.perf_counter() - start + rendered.sensor_seconds

    start = time.perf_counter()
    # Records name files relative to the dataset root; they are written into the partial scene dir.
    images.write_rgb_png(scene_dir / Path(files["rgb"]).name, rendered.rgb)
    images.write_depth_exr(scene_dir / Path(files["depth"]).name, rendered.depth)
    images.write_instance_png(scene_dir / Path(files["instance"]).name, rendered.instance_map)
    atomic.write_json(scene_dir / Path(files["order"]).name, _order_record(recipe, view.view_id, labels))
    for name, record in label_files.items():
        atomic.write_json(scene_dir / name, record)
    if measured is not None:
        images.write_depth_exr(scene_dir / Path(files["sensor_depth"]).name, measured)
    if rendered.infrared is not None:
        for key, grey in zip(INFRARED_FILES, stereo.to_ir8(*rendered.infrared)):
            images.write_grey_png(scene_dir / Path(files[key]).name, grey)
    writing_s = time.perf_counter() - start

    times.render += rendered.render_seconds
    times.sensor += sensor_s
    times.labels += labels_s
    times.writing += writing_s
    times.render_per_view.append(rendered.render_seconds)
    times.labels_per_view.append(labels_s)
    times.views += 1
    return image, annotations


def _generate_scene(scene_id: int, config: Config, library: Library, backend: Backend, scenes_root: Path, scratch: str,
                    times: StageTimes, on_view) -> None:
    """Build, drop, render and label one scene; it appears under its final name only when complete."""
    recipe = sample_scene_recipe(config, library, scene_id)
    try:
        scene, physics, build_s = backend.build_and_drop(recipe, config, library)
    except UnsettledScene as exc:
        _write_skipped_scene(recipe, exc, scenes_root, times)
        warnings.warn(f"scene {scene_id} skipped: {exc}", SceneSkippedWarning, stacklevel=2)
        if on_view:  # its views are accounted for, as on a resumed run
            for view in recipe.views:
                on_view(scene_id, view.view_id)
        return
    _write_scene(recipe, scene, physics, build_s, config, library, backend, scenes_root, scratch, times, on_view)


def _write_skipped_scene(recipe: SceneRecipe, exc: UnsettledScene, scenes_root: Path, times: StageTimes) -> None:
    """A scene whose pile would not settle: a finished scene directory with no views, whose record
    says why (so a resumed run keeps it, merge and validate see a complete scene, and the
    manifest reports it)."""
    final_dir = scenes_root / dataset_files.scene_dir_name(recipe.scene_id)
    partial = final_dir.with_name(final_dir.name + dataset_files.PARTIAL_SUFFIX)
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    times.physics += exc.seconds
    atomic.write_json(partial / dataset_files.SCENE_TIMING, {"build_s": 0.0, "physics_s": round(exc.seconds, 4),
                                                      "render_s_per_view": [], "labels_s_per_view": []})
    atomic.write_json(partial / dataset_files.SCENE_RECORD, {
        "scene_id": recipe.scene_id, "recipe": recipe.to_dict(), "skipped": str(exc), "objects": [], "removed": [],
        "physics": {"waves": exc.waves}, "images": [], "annotations": []})
    atomic.fsync_dir(partial)
    partial.rename(final_dir)
    atomic.fsync_dir(scenes_root)


def _write_scene(recipe: SceneRecipe, scene, physics: PhysicsResult, build_s: float, config: Config, library: Library,
                 backend: Backend, scenes_root: Path, scratch: str, times: StageTimes, on_view) -> None:
    """Render and label the recipe's views of a dropped scene; the scene directory appears under
    its final name only when complete."""
    scene_id = recipe.scene_id
    final_dir = scenes_root / dataset_files.scene_dir_name(scene_id)
    partial = final_dir.with_name(final_dir.name + dataset_files.PARTIAL_SUFFIX)
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    times.scene_build += build_s
    times.physics += physics.seconds
    first_view = times.views
    image_records, annotation_records = [], []
    geometry = scene_geometry(recipe, physics, library)
    meshes = geometry[0]
    lens = lens_for(recipe.views[0].intrinsics, config.sensor.rgb.distortion)
    start = time.perf_counter()
    gravity = gravity_layout(meshes, *recipe.bin.inner_rim_half_extents(), config.labels, recipe.bin.centre_xy())
    label_states = annotation_labels.label_scene(
        annotation_labels.SceneInputs(recipe, physics, library, meshes, geometry[1], config))
    times.labels += time.perf_counter() - start
    for rendered in backend.render_views(scene, recipe, config, scratch):
        image, annotations = _write_view(partial, recipe, geometry, rendered, config, times, lens, label_states)
        image_records.append(image)
        annotation_records += annotations
        if on_view:
            on_view(scene_id, rendered.view_id)

    start = time.perf_counter()
    # Timings vary from run to run, so they live apart from the deterministic scene record.
    atomic.write_json(partial / dataset_files.SCENE_TIMING, {
        "build_s": round(build_s, 4), "physics_s": round(physics.seconds, 4),
        "render_s_per_view": [round(t, 4) for t in times.render_per_view[first_view:]],
        "labels_s_per_view": [round(t, 4) for t in times.labels_per_view[first_view:]],
    })
    for name, record in annotation_labels.scene_files(label_states, scene_id).items():
        atomic.write_json(partial / name, record)
    for instance_id in sorted(physics.deformed):
        if instance_id in meshes:
            atomic.write_bytes(partial / Path(deformed_mesh_file(scene_id, instance_id)).name,
                               trimesh.exchange.ply.export_ply(meshes[instance_id], encoding="binary",
                                                               include_attributes=False))
    atomic.write_json(partial / dataset_files.SCENE_RECORD,
                      _scene_record(recipe, physics, gravity, image_records, annotation_records,
                                    annotation_labels.scene_summaries(label_states, scene_id)))
    atomic.fsync_dir(partial)
    partial.rename(final_dir)
    atomic.fsync_dir(scenes_root)
    times.writing += time.perf_counter() - start
    times.scenes += 1


def generate(config: Config, library: Library, out_dir: Path, *, backend: Backend, overwrite: bool = False,
             shard: dataset_files.Shard = dataset_files.Shard(0, 1), workers: int = 1,
             on_view: Callable[[int, int], None] | None = None) -> GenerationSummary:
    """Generate the scenes of ``shard`` of the dataset described by ``config`` (resolved to
    ``library``) into ``out_dir``.

    ``backend`` builds, drops and renders the scenes: ``generator.blender.backend``, or any
    ``Backend``. With ``workers`` > 1 the scenes are shared among that many Blender processes
    instead, each with the Blender backend (any other backend is refused). Running it again on an
    interrupted output directory (same config and shard) keeps the finished scenes, redoes the
    partial one and finishes the run; the result equals an uninterrupted run. The output is locked
    for the run, and ``overwrite`` builds the new dataset beside the old one and swaps it in at the
    end (``dataset_files.dataset_output_dir``). ``on_view(scene_id, view_id)`` is called for every
    view on disk.
    """
    out_dir = Path(out_dir)
    if workers > 1:  # before the output folder is touched
        from generator import workers as worker_pool

        worker_pool.check_backend(backend)
    device = backend.render_device(config.render.device)  # a GPU that is not there: refused before any output
    times = StageTimes()
    start = time.perf_counter()
    run = dataset_files.run_record(config.to_dict(), shard, generator.__version__, device and device.run_record())
    with dataset_files.dataset_output_dir(out_dir, overwrite, run) as target:
        atomic.write_text(target / dataset_files.CONFIG, yaml.safe_dump(config.to_dict(), sort_keys=False))
        scene_ids = shard.scene_ids(config.dataset.scenes)
        todo = []
        for scene_id in scene_ids:
            if not dataset_files.scene_complete(target, scene_id):
                todo.append(scene_id)
            elif on_view:
                for view_id in range(config.dataset.views_per_scene):
                    on_view(scene_id, view_id)
        times.startup = time.perf_counter() - start
        if workers > 1:
            blender_version = worker_pool.run_workers(target, todo, workers, on_view)
        else:
            generate_scenes(config, library, backend, target, todo, times, on_view)
            blender_version = backend.blender_version()

        start = time.perf_counter()
        records = [dataset_files.read_scene_record(target, i) for i in scene_ids]
        summary = finalize(target, config, library, records, blender_version, times, shard)
    times.writing += time.perf_counter() - start
    return replace(summary, out_dir=out_dir)  # ``target`` was a folder beside it with --overwrite


def generate_open_scene(config: Config, library: Library, recipe: SceneRecipe, scene, physics: PhysicsResult,
                        out_dir: Path, *, backend: Backend, overwrite: bool = False) -> GenerationSummary:
    """Render and label an already built and dropped scene of ``backend`` (the add-on's open
    scene) as a one-scene dataset: the same writers and layout as ``generate``."""
    out_dir = Path(out_dir)
    times = StageTimes()
    shard = dataset_files.Shard(0, 1)
    device = backend.render_device(config.render.device)
    run = dataset_files.run_record(config.to_dict(), shard, generator.__version__, device and device.run_record())
    with dataset_files.dataset_output_dir(out_dir, overwrite, run) as target:
        atomic.write_text(target / dataset_files.CONFIG, yaml.safe_dump(config.to_dict(), sort_keys=False))
        with tempfile.TemporaryDirectory(prefix="binsynth-") as scratch:
            _write_scene(recipe, scene, physics, 0.0, config, library, backend, target / dataset_files.SCENES, scratch,
                         times, None)
        summary = finalize(target, config, library, [dataset_files.read_scene_record(target, recipe.scene_id)],
                           backend.blender_version(), times, shard)
    return replace(summary, out_dir=out_dir)


def generate_scenes(config: Config, library: Library, backend: Backend, out_dir: Path, scene_ids: list[int],
                    times: StageTimes, on_view: Callable[[int, int], None] | None = None) -> None:
    """Generate the given scenes into a prepared output directory (one backend, in this process)."""
    with tempfile.TemporaryDirectory(prefix="binsynth-") as scratch:
        for scene_id in scene_ids:
            _generate_scene(scene_id, config, library, backend, out_dir / dataset_files.SCENES, scratch, times, on_view)


def finalize(out_dir: Path, config: Config, library: Library, records: list[dict], blender_version: str,
             times: StageTimes, shard: dataset_files.Shard, extra: dict | None = None) -> GenerationSummary:
    """Write annotations.json and manifest.json from the scenes' own records (generate and merge)."""
    images = [im for r in records for im in r["images"]]
    annotations = [a for r in records for a in r["annotations"]]
    removed = sum(len(r["removed"]) for r in records)
    info = {"description": "binsynth synthetic bin-picking dataset", "version": generator.__version__,
            "seed": config.dataset.seed}
    atomic.write_json(out_dir / dataset_files.ANNOTATIONS,
                      coco.dataset(images, annotations, info, coco.categories(library, sorted(config.objects.classes))))
    manifest = _manifest(config, blender_version, times, removed)
    manifest.update({"scenes": len(records), "views": len(images), "shard": shard.text(),
                     "scene_ids": [r["scene_id"] for r in records]})
    manifest["settle"] = _settle_report(records)
    manifest["difficulty"] = _difficulty_report(config, [r["recipe"]["target_difficulty"] for r in records],
                                                [im["difficulty"] for im in images])
    manifest.update(extra or {})
    atomic.write_json(out_dir / dataset_files.MANIFEST, manifest)
    return GenerationSummary(out_dir, len(records), len(images), len(annotations), removed, times)


def _manifest(config: Config, blender_version: str, times: StageTimes, removed: int) -> dict:
    return {
        "binsynth_version": generator.__version__,
        "blender_version": blender_version,
        "python_version": platform.python_version(),
        "seed": config.dataset.seed,
        "config": config.to_dict(),
        "scenes": times.scenes,
        "views": times.views,
        "removed_objects": removed,
        "timings_s": {k: round(v, 4) for k, v in asdict(times).items() if isinstance(v, float)},
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }


def _settle_report(records: list[dict]) -> dict:
    """Frames, re-drops and substeps over all waves of the scenes, and the scenes skipped unsettled."""
    waves = [w for r in records for w in r["physics"]["waves"]]
    frames = [w["frames"] for w in waves]
    dropped = sum(len(r["recipe"]["objects"]) for r in records)
    return {
        "waves": len(waves),
        "frames_total": sum(frames),
        "frames_per_wave_max": max(frames, default=0),
        "redrops": sum(w.get("redrops", 0) for w in waves),
        "objects_dropped": dropped,
        "left_bin_share": round(sum(len(r["removed"]) for r in records) / max(dropped, 1), 4),
        "skipped_scenes": [{"scene_id": r["scene_id"], "reason": r["skipped"]} for r in records if "skipped" in r],
    }


def _difficulty_report(config: Config, targets: list, achieved: list[int]) -> dict:
    """The mix asked for (if any), the scenes steered to each level, and the views' achieved levels."""
    views_levels = range(DIFFICULTY_EMPTY, 6)  # a view with nothing annotated is level 0, so the shares sum to 1

    def shares(values) -> dict:
        counts = {level: values.count(level) for level in views_levels}
        total = max(1, len(values))
        return {str(level): round(n / total, 4) for level, n in counts.items()}

    mix = config.objects.difficulty_mix
    report = {"achieved_views": {str(level): achieved.count(level) for level in views_levels},
              "achieved_share": shares(achieved)}
    if mix:
        total = sum(mix.values())
        report["target_share"] = {str(level): round(mix.get(level, 0.0) / total, 4) for level in range(1, 6)}
        report["scenes_steered"] = {str(level): targets.count(level) for level in range(1, 6)}
    return report

