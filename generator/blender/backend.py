"""One scene through Blender: build it, drop the objects, render every view.

Returns plain records (``generator.backend``); nothing after this touches ``bpy``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Iterator

import bpy
import numpy as np
import trimesh

from generator.blender import cloth, compat, devices, physics, render, scene as scene_build, stereo
from generator.config import Config
from generator.geometry.lens import lens_for
from generator.library import Library
from generator.recipe import SceneRecipe, redrop_spawn
from generator.recipe.difficulty import spawn_gap
from generator.recipe.waves import spawn_box
from generator.render_device import RenderDevice
from generator.backend import PhysicsResult, RemovedObject, RenderedView, SceneError, UnsettledScene
from generator.sensors import DEPTH_SENSORS

FLOOR_TOLERANCE_M = 0.01  # a centre of mass this far below the floor top has fallen through
ROLE_PROPERTY = "binsynth_role"  # set by the add-on's panel on objects of an authored scene
RGB_NOISE_STREAM = 12  # the colour sensor's noise draws from rng([seed, scene, 12, view]): nothing else moves


def outside_bin_reason(position: np.ndarray, recipe: SceneRecipe) -> str | None:
    b = recipe.bin
    template = b.authored_scene
    if template is not None:
        if not template.holds(position):  # an authored bin of any shape: what lies below the centre of mass
            return "outside the bin"
    else:
        rim_x, rim_y = b.inner_rim_half_extents()
        cx, cy = b.centre_xy()
        if abs(position[0] - cx) > rim_x or abs(position[1] - cy) > rim_y:  # centre of mass outside the inner rim
            return "outside the bin"
    if position[2] < b.floor_z() - FLOOR_TOLERANCE_M:
        return "below the bin floor"
    return None


def build_and_drop(recipe: SceneRecipe, config: Config, library: Library) -> tuple[object, PhysicsResult, float]:
    """Reset Blender, build the scene and run the drop; returns (scene, physics result, build seconds)."""
    start = time.perf_counter()
    with compat.silenced_output():  # Cycles' one-off device probing chatter
        if recipe.bin.template_blend:
            compat.open_blend(recipe.bin.template_blend)
        else:
            compat.reset_to_empty_scene()
    scene = bpy.context.scene
    built = build_scene(recipe, library)
    build_seconds = time.perf_counter() - start
    return scene, drop(scene, built, recipe, config, library), build_seconds


@dataclass
class BuiltScene:
    bin: object
    table: object | None
    objects: dict  # instance_id -> Blender object, at the origin until dropped


def tagged(scene, role: str) -> list:
    """Objects of an authored scene tagged with ``role`` in the add-on (custom property binsynth_role)."""
    return [o for o in scene.objects if o.get(ROLE_PROPERTY) == role]


def build_scene(recipe: SceneRecipe, library: Library) -> BuiltScene:
    """Bin, table, lights and the (not yet placed) objects, added to the current scene. With a scene
    template the current scene is the template: its tagged bin and table (and lights) are used."""
    template = recipe.bin.authored_scene
    if template is None:
        bin_obj, table_obj = scene_build.build_bin(recipe), scene_build.build_table(recipe)
    else:
        scene = bpy.context.scene
        bins, tables = tagged(scene, "bin"), tagged(scene, "table")
        if len(bins) != 1:
            raise SceneError(f"{template.blend}: {len(bins)} objects are tagged as bin; tag exactly one")
        bin_obj, table_obj = bins[0], (tables[0] if tables else None)
        for marker in tagged(scene, "spawn_volume"):  # a volume to spawn in, not a thing to see
            marker.hide_render = True
    if template is None or not template.has_lights:
        scene_build.build_lighting(recipe.lighting)
    return BuiltScene(bin_obj, table_obj,
                      {inst.instance_id: scene_build.build_object(inst, library) for inst in recipe.objects})


def _thinnest_piece_m(objects) -> float:
    """Thinnest convex piece the objects collide as (their collision parts or reduced hull, which
    are hull meshes already, else the hull of their mesh): its smallest width across a face
    normal (a bracket's sheet, a bowl's wall segment)."""
    widths = []
    for obj in objects:
        for piece in list(obj.children) or [obj]:
            mesh = piece.data
            points = np.empty(len(mesh.vertices) * 3)
            mesh.vertices.foreach_get("co", points)
            points = points.reshape(-1, 3)
            if piece is obj:
                hull = trimesh.convex.convex_hull(points)
                points, normals = hull.vertices, hull.face_normals
            else:
                normals = np.empty(len(mesh.polygons) * 3)
                mesh.polygons.foreach_get("normal", normals)
                normals = normals.reshape(-1, 3)
            extent = points @ normals.T
            widths.append(float((extent.max(axis=0) - extent.min(axis=0)).min()))
    return min(widths)


def _outside_mask(recipe: SceneRecipe):
    """positions (n, 3) -> bodies that have left the bin for good: outside the rim's footprint and
    below the rim (so they cannot be on their way in)."""
    rim_x, rim_y = recipe.bin.inner_rim_half_extents()
    cx, cy = recipe.bin.centre_xy()
    rim_z = recipe.bin.rim_z()

    def gone(p: np.ndarray) -> np.ndarray:
        outside = (np.abs(p[:, 0] - cx) > rim_x) | (np.abs(p[:, 1] - cy) > rim_y)
        return (outside & (p[:, 2] < rim_z)) | (p[:, 2] < recipe.bin.floor_z() - FLOOR_TOLERANCE_M)
    return gone


def _remove(obj) -> None:
    for part in list(obj.children):
        bpy.data.objects.remove(part, do_unlink=True)
    bpy.data.objects.remove(obj, do_unlink=True)


def bodies_of(built: BuiltScene, recipe: SceneRecipe, library: Library) -> tuple[dict, dict]:
    """What Bullet is told of a built scene: its passive colliders (object -> collision shape) and
    each object's body parameters (object name -> BodyParams)."""
    # Bullet's BOX is centred on the origin: right for the procedural table, not for an authored one.
    passive = {built.bin: "MESH"}
    if built.table is not None:
        passive[built.table] = "MESH" if recipe.bin.template_blend else "BOX"
    bodies = {built.objects[i.instance_id].name: physics.BodyParams(library.mass_kg(i.template, i.dimensions),
                                                                    library.template(i.template).friction)
              for i in recipe.objects}
    return passive, bodies


def drop(scene, built: BuiltScene, recipe: SceneRecipe, config: Config, library: Library) -> PhysicsResult:
    """Drop the objects wave by wave onto the pile; objects that end outside the bin are deleted
    and reported.

    A wave that does not settle within ``physics.max_frames`` is dropped again from new spawn
    poses (``recipe.redrop_spawn``, seeded by the scene and the attempt) up to
    ``physics.redrops`` times; if it still does not settle, ``UnsettledScene`` is raised, so an
    unsettled pile is never returned. With ``physics.freeze_settled_waves`` only the wave just
    dropped and the one below it move; older waves are passive colliders.
    """
    objects = built.objects
    start = time.perf_counter()
    passive, bodies = bodies_of(built, recipe, library)
    instance_ids = {obj.name: instance_id for instance_id, obj in objects.items()}
    rigid = [objects[i.instance_id] for i in recipe.objects if not library.is_deformable(i.template)]
    proxies = [p.name for p in (physics.add_hull_proxy(obj) for obj in rigid) if p is not None]
    world = physics.DropWorld(scene, bodies, passive, config.physics)
    try:
        return _drop_waves(world, objects, instance_ids, recipe, config, library, start, proxies)
    finally:  # the reduced hulls are for Bullet only: nothing after the drop sees them
        world.close()
        for name in proxies:
            if name in bpy.data.objects:  # not deleted with an object that left the bin
                bpy.data.objects.remove(bpy.data.objects[name], do_unlink=True)


def spawn_base_z(recipe: SceneRecipe, lower: list) -> float:
    """Height a wave's spawn offsets are above: the rim or the floor (``recipe.spawn_base``), or the
    top of the ``lower`` objects (the pile) once that is higher."""
    base = recipe.bin.rim_z() if recipe.spawn_base == "rim" else recipe.bin.floor_z()
    return max([base] + [float(cloth.world_vertices(o, evaluated=False)[:, 2].max()) for o in lower])


def place_wave(objects: dict, spawn: dict, base: float) -> None:
    """Put a wave's objects (instance_id -> object) at their spawn poses (instance_id -> (offset,
    quaternion)) above ``base``."""
    for instance_id, ((x, y, dz), quaternion) in spawn.items():
        scene_build.place(objects[instance_id], (x, y, base + dz), quaternion)


def _position(obj, sheets: set) -> np.ndarray:
    """Where an object is judged in or out of the bin: its centre of mass, or a frozen sheet's
    vertex centroid (its transform is the identity)."""
    if obj in sheets:
        return cloth.world_vertices(obj, evaluated=False).mean(axis=0)
    return scene_build.object_matrix_world(obj)[:3, 3]


def _drop_waves(world: physics.DropWorld, objects: dict, instance_ids: dict, recipe: SceneRecipe, config: Config,
                library: Library, start: float, proxies: list) -> PhysicsResult:
    """The waves of ``drop``; the collision proxies it makes are appended to ``proxies``."""
    cfg = config.physics
    recipe_objects = {i.instance_id: i for i in recipe.objects}
    sheets = {objects[i.instance_id] for i in recipe.objects if library.is_deformable(i.template)}
    rigid = [o for o in objects.values() if o not in sheets]
    thinnest = _thinnest_piece_m(rigid) if rigid else 0.0
    gone = _outside_mask(recipe)

    removed: list[RemovedObject] = []
    kept: dict[int, list] = {}  # wave -> its objects still in the bin
    waves: list[dict] = []
    deformed: dict[int, np.ndarray] = {}
    for wave in sorted({i.wave for i in recipe.objects}):
        # a wave's rigid members drop first, then its deformable ones drape over them
        members = [i for i in recipe.objects if i.wave == wave]
        for group in ([i for i in members if objects[i.instance_id] not in sheets],
                      [i for i in members if objects[i.instance_id] in sheets]):
            if not group:
                continue
            lower = [o for w, objs in kept.items() for o in objs]
            if objects[group[0].instance_id] in sheets:
                record = _drape_wave(world, objects, recipe, config, library, wave, group, lower, sheets, gone)
            else:
                record = _rigid_wave(world, objects, recipe, config, library, wave, group, lower, kept, sheets,
                                     thinnest, gone)
            waves.append(record)
            if not record["settled"]:
                raise UnsettledScene(f"wave {wave} did not settle within {cfg.max_frames} "
                                     f"frames in {cfg.redrops + 1} drops", waves, time.perf_counter() - start)
            # Objects that left the bin are removed now, so later waves neither wait for nor land on them.
            kept.setdefault(wave, []).extend(objects[i.instance_id] for i in group)
            for objs in kept.values():
                for obj in list(objs):
                    reason = outside_bin_reason(_position(obj, sheets), recipe)
                    if reason:
                        objs.remove(obj)
                        removed.append(RemovedObject(instance_ids[obj.name], reason))
                        world.forget(obj)
                        world.passive.pop(obj, None)
                        deformed.pop(instance_ids[obj.name], None)
                        _remove(obj)
                    elif obj in sheets and instance_ids[obj.name] not in deformed:
                        shape = deformed[instance_ids[obj.name]] = cloth.world_vertices(obj, evaluated=False)
                        # later rigid waves land on its settled shape
                        member = recipe_objects[instance_ids[obj.name]]
                        proxies += [p.name for p in physics.add_sheet_patches(
                            obj, library.mesh(member.template, member.dimensions), shape)]
                        world.passive[obj] = "COMPOUND"

    poses = {instance_ids[o.name]: scene_build.object_matrix_world(o) for objs in kept.values() for o in objs}
    if not poses:
        raise SceneError(f"scene {recipe.scene_id}: every object ended outside the bin")
    removed.sort(key=lambda r: r.instance_id)
    return PhysicsResult(dict(sorted(poses.items())), removed, waves, time.perf_counter() - start,
                         dict(sorted(deformed.items())))


def _rigid_wave(world: physics.DropWorld, objects: dict, recipe: SceneRecipe, config: Config, library: Library,
                wave: int, members: list, lower: list, kept: dict, sheets: set, thinnest: float, gone) -> dict:
    """Drop a wave's rigid ``members`` onto the pile ``lower``; frozen sheets are passive colliders of
    the world and never move again."""
    cfg = config.physics
    moving = kept.get(wave - 1, []) if cfg.freeze_settled_waves else lower
    moving = [o for o in moving if o not in sheets]
    frozen = [o for o in lower if o not in moving and o not in sheets]
    base = spawn_base_z(recipe, lower)
    before = {o.name: o.matrix_world.copy() for o in moving}
    spawn = {i.instance_id: (i.spawn_offset, i.spawn_quaternion) for i in members}
    frames = 0
    for attempt in range(cfg.redrops + 1):
        if attempt:  # the failed try may have shifted the pile below: start from it as it was
            spawn = _only(redrop_spawn(config, library, recipe, wave, attempt), members)
            for obj in moving:
                obj.matrix_world = before[obj.name]
        place_wave(objects, spawn, base)
        with compat.silenced_output():
            report = physics.simulate_wave(world, moving + [objects[i.instance_id] for i in members], frozen,
                                           wave, thinnest, gone)
        frames += report.frames
        if report.settled:
            break
    return {"wave": wave, "objects": len(members), "frames": frames, "settled": report.settled,
            "redrops": attempt, "substeps": report.substeps}


def _only(spawn: dict, members: list) -> dict:
    return {i.instance_id: spawn[i.instance_id] for i in members}


def _drape_wave(world: physics.DropWorld, objects: dict, recipe: SceneRecipe, config: Config, library: Library,
                wave: int, members: list, lower: list, frozen_sheets: set, gone) -> dict:
    """Drape a wave of deformable ``members`` over the pile ``lower`` with Blender's cloth solver, one
    sheet after another (the lowest spawn first), each frozen where it came to rest (``cloth.freeze``)
    before the next drapes over it. Two moving sheets are never simulated together: a cloth that
    collides with another moving cloth through its Collision modifier jittered and slowed each frame
    from 40 ms to 2 s (5.0.1, a mailer and a pouch), while a sheet on a frozen one is as stable as on
    a box. Bullet's bodies do not feel cloth, so the rigid world is closed meanwhile: the pile holds
    still, a collider of the sheets (one-way)."""
    cfg = config.physics
    world.close()
    sheets = [objects[i.instance_id] for i in members]
    for obj, member in zip(sheets, members):
        expected = len(library.mesh(member.template, member.dimensions).vertices)
        if len(obj.data.vertices) != expected:  # the labels read deformed[i] in the rest mesh's vertex order
            raise SceneError(f"{member.template}: its Blender mesh has {len(obj.data.vertices)} vertices, "
                             f"its rest mesh {expected}")
    colliders = [o for o in [*world.passive, *lower] if o not in sheets]
    # a collider has one friction for every sheet: the wave's mean
    friction = float(np.mean([library.template(i.template).cloth.friction for i in members]))
    for obj in colliders:
        cloth.add_collider(obj, friction)
    frames, redrops, settled = 0, 0, True
    wave_base, gap = spawn_base_z(recipe, lower), spawn_gap(config, recipe.target_difficulty)
    top = wave_base  # spawn_base_z of the pile and the sheets draped so far
    # lowest spawn first: the recipe stacked each sheet's spawn box over those below it, which drape first
    for member in sorted(members, key=lambda i: i.spawn_offset[2]):
        obj = objects[member.instance_id]
        spawn = (member.spawn_offset, member.spawn_quaternion)
        for attempt in range(cfg.redrops + 1):
            if attempt:
                spawn = redrop_spawn(config, library, recipe, wave, attempt)[member.instance_id]
            (x, y, dz), quaternion = spawn
            # its height in the recipe's stack, or just clear of the sheets draped so far once they reach higher
            lowest = float(spawn_box(library, member.template, member.dimensions, quaternion)[0][2])
            z = max(wave_base + dz, top + gap - lowest)
            cloth.remove_cloth(obj)  # a new modifier: the last try's cache is not read back
            scene_build.place(obj, (x, y, z), quaternion)
            cloth.make_cloth(obj, library.template(member.template).cloth, world.bodies[obj.name].mass_kg, cfg,
                             cfg.max_frames)
            with compat.silenced_output():
                run, settled = cloth.simulate(world.scene, obj, cfg, gone)
            frames += run
            if settled:
                break
        redrops = max(redrops, attempt)
        shape = cloth.world_vertices(obj)
        cloth.freeze(obj, shape)
        if gone(shape.mean(axis=0)[None])[0]:  # left the bin: nothing lands on it (_drop_waves removes it)
            cloth.remove_collider(obj)
        else:
            cloth.add_collider(obj, friction)  # the next sheets land on it, with the wave's friction
            top = max(top, float(cloth.world_vertices(obj, evaluated=False)[:, 2].max()))
        if not settled:
            break
    for obj in colliders:  # frozen sheets keep theirs; the rest go back to plain rigid bodies
        if obj not in frozen_sheets:
            cloth.remove_collider(obj)
    world.scene.frame_set(1)
    return {"wave": wave, "objects": len(members), "frames": frames, "settled": settled, "redrops": redrops,
            "substeps": cfg.cloth_quality, "deformable": True}


def render_views(scene, recipe: SceneRecipe, config: Config, scratch_dir: str) -> Iterator[RenderedView]:
    """Render the recipe's views one by one (persistent data keeps the scene between them); with a
    depth sensor that needs them each view's infrared pair follows its colour render."""
    with compat.silenced_output():
        device = render.configure_cycles(scene, config.render, seed=recipe.scene_id).record()
    # With lens distortion the camera renders the wider pinhole the distorted image is remapped from.
    lens = lens_for(recipe.views[0].intrinsics, config.sensor.rgb.distortion)
    rendered = lens.ideal if lens else recipe.views[0].intrinsics
    # A camera of binsynth's own, set to the config's intrinsics whatever the open scene holds
    # (the add-on reuses it across renders, after the settings may have changed).
    camera = scene.objects.get(render.RENDER_CAMERA) or render.create_camera(scene, rendered, config.camera)
    render.set_intrinsics(scene, camera, rendered, config.camera)
    for view in recipe.views:
        noise = np.random.default_rng([recipe.seed, recipe.scene_id, RGB_NOISE_STREAM, view.view_id])
        result = render.render_view(scene, camera, view, scratch_dir, config.camera, recipe.bin, lens,
                                    config.sensor.rgb, noise)
        if DEPTH_SENSORS[config.sensor.depth.model].needs_infrared:
            start = time.perf_counter()
            # the dataset seed: one projector pattern for the whole dataset, as a real sensor has one
            result.infrared = stereo.render_ir_pair(scene, camera, view, config.sensor.depth, scratch_dir,
                                                    recipe.seed)
            result.sensor_seconds = time.perf_counter() - start
        result.render_device = device
        yield result


def blender_version() -> str:
    return compat.BLENDER_VERSION_STRING


def render_device(requested: str) -> RenderDevice:
    return devices.select(requested)
