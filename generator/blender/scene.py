"""Building the Blender scene of a SceneRecipe: bin, table, objects, materials, lights, world."""

from __future__ import annotations

import hashlib
from dataclasses import replace

import bpy
import numpy as np
from mathutils import Matrix, Quaternion, Vector

from generator.geometry import meshes
from generator.blender import compat
from generator.geometry.camera import T_CV_FROM_BLENDER, look_at
from generator.library import Library
from generator.materials import BIN_MATERIAL, FAMILIES, TABLE_MATERIAL, distractor_material, object_material
from generator.recipe import ObjectInstance, SceneRecipe
from generator.recipe.distractors import Distractor
from generator.recipe.finishes import MaterialParams
from generator.recipe.lighting import AreaLight, Lighting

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


def _finished(name: str, m: MaterialParams):
    """A Principled BSDF material of ``m``: colour, gloss, its family's finish and its pattern.

    Sub-pixel relief (bump noise) was tried and dropped: at these resolutions it only adds noise
    that few samples cannot resolve (it cost time and PSNR in the benchmark).
    """
    mat, bsdf = _principled(name, m.base_color, m.roughness, m.metallic)
    inputs = bsdf.inputs
    inputs["IOR"].default_value = m.ior
    inputs["Specular IOR Level"].default_value = m.specular
    inputs["Coat Weight"].default_value = m.coat
    inputs["Anisotropic"].default_value = m.anisotropic
    inputs["Anisotropic Rotation"].default_value = m.anisotropic_rotation
    inputs["Sheen Weight"].default_value = m.sheen
    inputs["Transmission Weight"].default_value = m.transmission
    if m.subsurface > 0:  # scattering under the skin takes on the skin's colour
        # a diffusion profile (Christensen-Burley) rather than random-walk tracing: cheaper per sample,
        # and over a fruit skin's few millimetres seen from a metre the two look alike
        bsdf.subsurface_method = "BURLEY"
        inputs["Subsurface Weight"].default_value = m.subsurface
        inputs["Subsurface Scale"].default_value = m.subsurface_scale_m
        inputs["Subsurface Radius"].default_value = (1.0, 0.45, 0.25)  # red light travels furthest in tissue
    if m.anisotropic > 0:  # brushing runs round the object's own z axis (turned and brushed parts), whatever its pose
        tangent = mat.node_tree.nodes.new("ShaderNodeTangent")
        tangent.direction_type = "RADIAL"
        tangent.axis = "Z"
        mat.node_tree.links.new(tangent.outputs["Tangent"], inputs["Tangent"])
    if m.pattern != "plain":
        _add_pattern(mat, bsdf, m)
    if FAMILIES[m.family].thin:
        _thin_wall(mat, bsdf, m)
    return mat, bsdf


def _thin_wall(mat, bsdf, m: MaterialParams) -> None:
    """A film: each face a sheet a few micrometres thick, not the surface of a solid of the film's
    IOR (a closed bag of Principled glass would be a lens the size of the bag).

    The Principled BSDF transmits at IOR 1 (light goes through each face unbent, and the material's
    roughness blurs it like crinkled film) and reflects nothing of its own; a glossy layer reflects
    by the Fresnel law of the film's IOR, seen from either side (Cycles' Fresnel node inverts the
    IOR on back faces: the inside of a bag's far face is film, not glass's total internal
    reflection). Shadow rays pass straight through, tinted, so the film casts the faint shadow it
    does; camera rays still stop at it, so the depth and object-index passes see the film."""
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    bsdf.inputs["IOR"].default_value = 1.0
    bsdf.inputs["Specular IOR Level"].default_value = 0.0
    geometry = nodes.new("ShaderNodeNewGeometry")
    ior = nodes.new("ShaderNodeMix")  # the IOR on front faces, its inverse on back faces
    ior.data_type = "FLOAT"  # its float sockets: Factor 0, A 2, B 3, Result 0 (names repeat per data type)
    links.new(geometry.outputs["Backfacing"], ior.inputs[0])
    ior.inputs[2].default_value, ior.inputs[3].default_value = m.ior, 1.0 / m.ior
    fresnel = nodes.new("ShaderNodeFresnel")
    links.new(ior.outputs[0], fresnel.inputs["IOR"])
    glossy = nodes.new("ShaderNodeBsdfGlossy")
    glossy.inputs["Roughness"].default_value = m.roughness
    film = nodes.new("ShaderNodeMixShader")
    links.new(fresnel.outputs["Fac"], film.inputs[0])
    links.new(bsdf.outputs["BSDF"], film.inputs[1])
    links.new(glossy.outputs["BSDF"], film.inputs[2])
    shadow = nodes.new("ShaderNodeBsdfTransparent")
    shadow.inputs["Color"].default_value = (*(m.transmission * c for c in m.base_color), 1.0)
    path = nodes.new("ShaderNodeLightPath")
    surface = nodes.new("ShaderNodeMixShader")
    links.new(path.outputs["Is Shadow Ray"], surface.inputs[0])
    links.new(film.outputs["Shader"], surface.inputs[1])
    links.new(shadow.outputs["BSDF"], surface.inputs[2])
    links.new(surface.outputs["Shader"], nodes["Material Output"].inputs["Surface"])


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
    elif m.pattern == "checker":
        texture = nodes.new("ShaderNodeTexChecker")
        texture.inputs["Scale"].default_value = m.pattern_scale
        factor = texture.outputs["Fac"]
    elif m.pattern == "voronoi":
        texture = nodes.new("ShaderNodeTexVoronoi")
        texture.inputs["Scale"].default_value = m.pattern_scale
        factor = texture.outputs["Distance"]
    elif m.pattern == "wave":
        texture = nodes.new("ShaderNodeTexWave")
        texture.inputs["Scale"].default_value = m.pattern_scale
        texture.inputs["Distortion"].default_value = 8.0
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


def _image(pixels: np.ndarray, data: bool):
    """A Blender image of (H, W, 4) uint8 pixels (first row at the top); equal pixels share one image."""
    name = "tex_" + hashlib.sha1(pixels.tobytes()).hexdigest()[:16] + ("_data" if data else "")
    image = bpy.data.images.get(name)
    if image is None:
        height, width = pixels.shape[:2]
        image = bpy.data.images.new(name, width, height, alpha=True)
        image.colorspace_settings.name = "Non-Color" if data else "sRGB"
        image.pixels.foreach_set((pixels[::-1].astype(np.float32) / 255.0).ravel())  # Blender's rows go up
    return image


def _image_node(mat, pixels: np.ndarray, data: bool):
    node = mat.node_tree.nodes.new("ShaderNodeTexImage")
    node.image = _image(pixels, data)
    node.interpolation = "Linear"
    return node


def _multiply(mat, color_socket, factor, bsdf_input) -> None:
    """bsdf_input = texture colour x constant colour factor (glTF's rule)."""
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    if all(abs(c - 1.0) < 1e-9 for c in factor[:3]):
        links.new(color_socket, bsdf_input)
        return
    mix = nodes.new("ShaderNodeMix")
    mix.data_type, mix.blend_type = "RGBA", "MULTIPLY"
    mix.inputs["Factor"].default_value = 1.0
    links.new(color_socket, mix.inputs[6])  # the RGBA "A" input (names repeat per data type)
    mix.inputs[7].default_value = (*factor[:3], 1.0)
    links.new(mix.outputs[2], bsdf_input)


def _apply_appearance(obj, mat, bsdf, found: meshes.Appearance) -> None:
    """UVs or vertex colours on the Blender mesh, and the file's textures and factors in the material."""
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    mesh = obj.data
    if found.corner_colors is not None:
        colors = mesh.color_attributes.new("binsynth_color", "BYTE_COLOR", "CORNER")
        colors.data.foreach_set("color_srgb", found.corner_colors.astype(np.float32).ravel())
        attribute = nodes.new("ShaderNodeVertexColor")
        attribute.layer_name = colors.name
        links.new(attribute.outputs["Color"], bsdf.inputs["Base Color"])
    if found.corner_uvs is None:
        return
    mesh.uv_layers.new(name="UVMap").data.foreach_set("uv", found.corner_uvs.astype(np.float32).ravel())
    bsdf.inputs["Base Color"].default_value = found.base_color
    if found.base_color_texture is not None:
        _multiply(mat, _image_node(mat, found.base_color_texture, False).outputs["Color"], found.base_color,
                  bsdf.inputs["Base Color"])
    if found.metallic is not None:
        bsdf.inputs["Metallic"].default_value = found.metallic
    if found.roughness is not None:
        bsdf.inputs["Roughness"].default_value = found.roughness
    if found.metallic_roughness_texture is not None:
        split = nodes.new("ShaderNodeSeparateColor")
        links.new(_image_node(mat, found.metallic_roughness_texture, True).outputs["Color"], split.inputs["Color"])
        for channel, name, factor in ((1, "Roughness", found.roughness), (2, "Metallic", found.metallic)):
            scale = nodes.new("ShaderNodeMath")
            scale.operation = "MULTIPLY"
            scale.inputs[1].default_value = 1.0 if factor is None else factor
            links.new(split.outputs[channel], scale.inputs[0])
            links.new(scale.outputs["Value"], bsdf.inputs[name])
    if found.normal_texture is not None:
        normal = nodes.new("ShaderNodeNormalMap")
        links.new(_image_node(mat, found.normal_texture, True).outputs["Color"], normal.inputs["Color"])
        links.new(normal.outputs["Normal"], bsdf.inputs["Normal"])
    elif found.bump_texture is not None:
        bump = nodes.new("ShaderNodeBump")
        bump.inputs["Distance"].default_value = 0.001
        links.new(_image_node(mat, found.bump_texture, True).outputs["Color"], bump.inputs["Height"])
        links.new(bump.outputs["Normal"], bsdf.inputs["Normal"])
    if found.emissive_texture is not None or max(found.emissive) > 0:
        bsdf.inputs["Emission Strength"].default_value = 1.0
        if found.emissive_texture is not None:
            _multiply(mat, _image_node(mat, found.emissive_texture, False).outputs["Color"], (*found.emissive, 1.0),
                      bsdf.inputs["Emission Color"])
        else:
            bsdf.inputs["Emission Color"].default_value = (*found.emissive, 1.0)


def build_bin(recipe: SceneRecipe):
    mesh = recipe.bin.mesh()
    obj = mesh_object("bin", mesh.vertices, mesh.faces)
    mat, _ = _finished(BIN_MATERIAL, recipe.bin.surface)
    obj.data.materials.append(mat)
    return obj


def build_table(recipe: SceneRecipe):
    """The table, and the distractors standing on it."""
    h, t = TABLE_HALF_SIZE_M, TABLE_THICKNESS_M
    verts = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-t / 2, t / 2)])
    faces = np.array([(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)])
    obj = mesh_object("table", verts, faces)
    # Bullet's BOX shape is centred on the object origin, so the origin must be the box centre.
    obj.location = (0.0, 0.0, -t / 2)
    mat, _ = _finished(TABLE_MATERIAL, recipe.bin.table_surface)
    obj.data.materials.append(mat)
    for k, distractor in enumerate(recipe.distractors):
        build_distractor(k, distractor)
    return obj


def build_distractor(k: int, distractor: Distractor):
    """Pass index 0: to the labels a distractor is scene, like the table; it gets no rigid body."""
    mesh = distractor.mesh()
    obj = mesh_object(f"distractor_{k:02d}_{distractor.shape}", mesh.vertices, mesh.faces)
    _shade_smooth(obj)
    mat, _ = _finished(distractor_material(k), distractor.material)
    obj.data.materials.append(mat)
    half = distractor.yaw_rad / 2
    place(obj, distractor.position, (float(np.cos(half)), 0.0, 0.0, float(np.sin(half))))
    return obj


def _shade_smooth(obj) -> None:
    # Smooth shading split at sharp edges keeps curved shapes round and boxes crisp.
    obj.data.polygons.foreach_set("use_smooth", [True] * len(obj.data.polygons))
    obj.data.set_sharp_from_angle(angle=np.radians(35.0))


def build_object(instance: ObjectInstance, library: Library):
    mesh = library.render_mesh(instance.template, instance.dimensions)
    obj = mesh_object(f"object_{instance.instance_id:03d}_{instance.template}", mesh.vertices, mesh.faces,
                      pass_index=instance.instance_id)
    _shade_smooth(obj)
    m = instance.material
    found = meshes.appearance(mesh)
    if found is not None:  # the file's own surface (textures, factors, vertex colours) replaces palette and pattern
        mat, bsdf = _finished(object_material(instance.instance_id), replace(m, pattern="plain"))
        _apply_appearance(obj, mat, bsdf, found)
    else:
        mat, _ = _finished(object_material(instance.instance_id), m)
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


CAMERA_LIGHT = "binsynth_camera_light"  # moved to each view's camera by generator.blender.render


def _area_light(name: str, light: AreaLight, scale: float):
    data = bpy.data.lights.new(name, type="AREA")
    data.shape = light.shape
    data.size = light.size_m
    if light.shape == "RECTANGLE":
        data.size_y = light.size_y_m
    data.energy = light.power_w * scale
    data.use_temperature = True  # Blender's blackbody colour for the lamp's temperature
    data.temperature = light.temperature_k
    obj = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def build_lighting(lighting: Lighting) -> None:
    scale = 2.0 ** lighting.intensity_ev
    for i, light in enumerate(lighting.area_lights):
        obj = _area_light(f"area_{i}", light, scale)
        # Lights, like cameras, emit along their local -Z: the OpenCV look-at flipped into Blender.
        T = look_at(np.array(light.position), np.array(light.target))
        obj.matrix_world = Matrix((T @ T_CV_FROM_BLENDER).tolist())
    if lighting.camera_light is not None:
        _area_light(CAMERA_LIGHT, lighting.camera_light, scale)["offset_m"] = lighting.camera_light.position

    world = bpy.data.worlds.new("world")
    bpy.context.scene.world = world
    compat.ensure_node_tree(world)
    nodes, links = world.node_tree.nodes, world.node_tree.links
    background = nodes["Background"]
    background.inputs["Strength"].default_value = lighting.hdri_strength * scale
    env = nodes.new("ShaderNodeTexEnvironment")
    env.image = bpy.data.images.load(compat.studio_world_hdri_path(lighting.hdri), check_existing=True)
    # Cycles' automatic importance map renders like a manual one at 4x the HDRI's width (4096 for the
    # bundled 1024 x 512): 2.2 s of a scene's first view on 2 cores (5.0.1), 0.55 s at 2x. The map
    # steers sampling only; on bench view 0 it gave 43.2 dB at 2x, 43.1 automatic, 42.7 at 1x.
    world.cycles.sampling_method = "MANUAL"
    world.cycles.sample_map_resolution = 2 * env.image.size[0]
    mapping = nodes.new("ShaderNodeMapping")
    mapping.inputs["Rotation"].default_value = (0.0, 0.0, lighting.hdri_rotation_rad)
    coords = nodes.new("ShaderNodeTexCoord")
    links.new(coords.outputs["Generated"], mapping.inputs["Vector"])
    links.new(mapping.outputs["Vector"], env.inputs["Vector"])
    links.new(env.outputs["Color"], background.inputs["Color"])


def object_matrix_world(obj) -> np.ndarray:
    return np.array(obj.matrix_world, dtype=float)
