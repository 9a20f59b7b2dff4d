"""Building the Blender scene of a SceneRecipe: bin, table, objects, materials, lights, world."""

from __future__ import annotations

import bpy
import numpy as np
from mathutils import Matrix, Quaternion, Vector

from generator.blender import compat
from generator.camera import T_CV_FROM_BLENDER, look_at
from generator.library import Library
from generator.recipe import Lighting, MaterialParams, ObjectInstance, SceneRecipe

TABLE_HALF_SIZE_M = 1.5
TABLE_THICKNESS_M = 0.04


def mesh_object(name: str, vertices: np.ndarray, faces: np.ndarray, pass_index: int = 0):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(np.asarray(vertices, float).tolist(), [], np.asarray(faces, int).tolist())
    mesh.validate()
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    obj.pass_index = pass_index
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _principled(name: str, base_color, roughness: float, metallic: float):
    mat = bpy.data.materials.new(name)
    compat.ensure_node_tree(mat)
    bsdf = mat.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (*base_color, 1.0)
    bsdf.inputs["Roughness"].default_value = roughness
    bsdf.inputs["Metallic"].default_value = metallic
    return mat, bsdf


def _add_colour_variation(mat, bsdf, scale: float, variation: float) -> None:
    """Low-frequency procedural mottling, so a flat table does not look synthetic.

    Sub-pixel relief (bump noise) was tried and dropped: at these resolutions it only adds noise
    that few samples cannot resolve (it cost time and PSNR in the benchmark).
    """
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    base = tuple(bsdf.inputs["Base Color"].default_value)
    ramp = nodes.new("ShaderNodeValToRGB")
    ramp.color_ramp.elements[0].color = tuple(c * (1 - variation) for c in base[:3]) + (1.0,)
    ramp.color_ramp.elements[1].color = tuple(min(1.0, c * (1 + variation)) for c in base[:3]) + (1.0,)
    noise = nodes.new("ShaderNodeTexNoise")
    noise.inputs["Scale"].default_value = scale
    links.new(noise.outputs["Fac"], ramp.inputs["Fac"])
    links.new(ramp.outputs["Color"], bsdf.inputs["Base Color"])


def _add_pattern(mat, bsdf, m: MaterialParams) -> None:
    """A procedural surface look in the object's own coordinates (it moves with the object):
    printed-label blocks, stripes, speckles, mottling or wood grain between two colours."""
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    coords = nodes.new("ShaderNodeTexCoord")
    mapping = nodes.new("ShaderNodeMapping")
    mapping.inputs["Location"].default_value = (m.pattern_seed, 0.37 * m.pattern_seed, 0.0)
    links.new(coords.outputs["Object"], mapping.inputs["Vector"])
    mix = nodes.new("ShaderNodeValToRGB")
    mix.color_ramp.elements[0].color = (*m.base_color, 1.0)
    mix.color_ramp.elements[1].color = (*m.pattern_color, 1.0)
    if m.pattern == "mottled":  # the base colour, darker and lighter in soft blobs
        texture = nodes.new("ShaderNodeTexNoise")
        texture.inputs["Scale"].default_value = m.pattern_scale
        mix.color_ramp.elements[0].color = (*(0.75 * c for c in m.base_color), 1.0)
        mix.color_ramp.elements[1].color = (*(min(1.0, 1.2 * c) for c in m.base_color), 1.0)
        factor = texture.outputs["Fac"]
    elif m.pattern == "label":  # rows of blocks of varying shade read as print at bin distance
        texture = nodes.new("ShaderNodeTexBrick")
        texture.inputs["Scale"].default_value = m.pattern_scale
        texture.inputs["Mortar Size"].default_value = 0.015
        texture.inputs["Color1"].default_value = (0.0, 0.0, 0.0, 1.0)
        texture.inputs["Color2"].default_value = (0.6, 0.6, 0.6, 1.0)
        texture.inputs["Mortar"].default_value = (1.0, 1.0, 1.0, 1.0)
        factor = texture.outputs["Color"]
    elif m.pattern == "stripes":
        texture = nodes.new("ShaderNodeTexWave")
        texture.bands_direction = "Z"
        texture.inputs["Scale"].default_value = m.pattern_scale
        mix.color_ramp.interpolation = "CONSTANT"
        mix.color_ramp.elements[1].position = 0.5
        factor = texture.outputs["Fac"]
    elif m.pattern == "speckled":
        texture = nodes.new("ShaderNodeTexNoise")
        texture.inputs["Scale"].default_value = m.pattern_scale
        mix.color_ramp.interpolation = "CONSTANT"
        mix.color_ramp.elements[1].position = 0.62
        factor = texture.outputs["Fac"]
    else:  # wood: distorted rings
        texture = nodes.new("ShaderNodeTexWave")
        texture.wave_type = "RINGS"
        texture.inputs["Scale"].default_value = m.pattern_scale
        texture.inputs["Distortion"].default_value = 4.0
        factor = texture.outputs["Fac"]
    links.new(mapping.outputs["Vector"], texture.inputs["Vector"])
    links.new(factor, mix.inputs["Fac"])
    links.new(mix.outputs["Color"], bsdf.inputs["Base Color"])


def build_bin(recipe: SceneRecipe):
    mesh = recipe.bin.mesh()
    obj = mesh_object("bin", mesh.vertices, mesh.faces)
    mat, _ = _principled("bin_polypropylene", recipe.bin.color, recipe.bin.roughness, 0.0)
    obj.data.materials.append(mat)
    return obj


def build_table(recipe: SceneRecipe):
    h, t = TABLE_HALF_SIZE_M, TABLE_THICKNESS_M
    verts = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-t / 2, t / 2)])
    faces = np.array([(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)])
    obj = mesh_object("table", verts, faces)
    # Bullet's BOX shape is centred on the object origin, so the origin must be the box centre.
    obj.location = (0.0, 0.0, -t / 2)
    mat, bsdf = _principled("table", recipe.table_color, 0.6, 0.0)
    _add_colour_variation(mat, bsdf, scale=2.0, variation=0.15)
    obj.data.materials.append(mat)
    return obj


def build_object(instance: ObjectInstance, library: Library):
    mesh = library.mesh(instance.template, instance.dimensions)
    obj = mesh_object(f"object_{instance.instance_id:03d}_{instance.template}", mesh.vertices, mesh.faces,
                      pass_index=instance.instance_id)
    # Smooth shading split at sharp edges keeps curved templates round and boxes crisp.
    obj.data.polygons.foreach_set("use_smooth", [True] * len(obj.data.polygons))
    obj.data.set_sharp_from_angle(angle=np.radians(35.0))
    m = instance.material
    mat, bsdf = _principled(f"mat_{instance.instance_id:03d}", m.base_color, m.roughness, m.metallic)
    if m.pattern != "plain":
        _add_pattern(mat, bsdf, m)
    obj.data.materials.append(mat)
    obj.rotation_mode = "QUATERNION"
    for k, part in enumerate(library.collision_parts(instance.template, instance.dimensions)):
        child = mesh_object(f"{obj.name}_collision_{k:02d}", part.vertices, part.faces)
        child.parent = obj
        child.hide_render = True
        child.display_type = "WIRE"
    return obj


def place(obj, position, quaternion_wxyz) -> None:
    obj.matrix_world = Matrix.LocRotScale(Vector(position), Quaternion(quaternion_wxyz), Vector((1, 1, 1)))


def build_lighting(lighting: Lighting) -> None:
    for i, light in enumerate(lighting.area_lights):
        data = bpy.data.lights.new(f"area_{i}", type="AREA")
        data.size = light.size_m
        data.energy = light.power_w
        obj = bpy.data.objects.new(f"area_{i}", data)
        bpy.context.scene.collection.objects.link(obj)
        # Lights, like cameras, emit along their local -Z: the OpenCV look-at flipped into Blender.
        obj.matrix_world = Matrix((look_at(np.array(light.position), np.zeros(3)) @ T_CV_FROM_BLENDER).tolist())

    world = bpy.data.worlds.new("world")
    bpy.context.scene.world = world
    compat.ensure_node_tree(world)
    nodes, links = world.node_tree.nodes, world.node_tree.links
    background = nodes["Background"]
    background.inputs["Strength"].default_value = lighting.hdri_strength
    env = nodes.new("ShaderNodeTexEnvironment")
    env.image = bpy.data.images.load(compat.studio_world_hdri_path(lighting.hdri), check_existing=True)
    mapping = nodes.new("ShaderNodeMapping")
    mapping.inputs["Rotation"].default_value = (0.0, 0.0, lighting.hdri_rotation_rad)
    coords = nodes.new("ShaderNodeTexCoord")
    links.new(coords.outputs["Generated"], mapping.inputs["Vector"])
    links.new(mapping.outputs["Vector"], env.inputs["Vector"])
    links.new(env.outputs["Color"], background.inputs["Color"])


def object_matrix_world(obj) -> np.ndarray:
    return np.array(obj.matrix_world, dtype=float)
