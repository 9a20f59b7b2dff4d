"""Appearance: exposure and view transform, textured meshes, the KLT bin (real bpy and Cycles)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from generator import exposure
from generator.config import validate
from generator.io.images import read_depth_exr, read_instance_png, read_rgb_png
from tests.conftest import TINY_CONFIG, generate_dataset

# One scene, two views; lit brightly enough that a fixed EV 0 clips (as the demo did).
EXPOSURE_CONFIG = {**TINY_CONFIG, "dataset": {**TINY_CONFIG["dataset"], "scenes": 1},
                   "lighting": {"area_lights": [2, 2], "area_power_w": [60, 60], "hdri": ["interior"],
                                "intensity_ev": [0, 0]},
                   "render": {"samples": 2, "denoiser": "none", "max_bounces": 2}}


def srgb_to_linear(srgb8: np.ndarray) -> np.ndarray:
    c = srgb8.astype(np.float64) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _dataset(tmp_path_factory, name: str, camera: dict) -> Path:
    raw = json.loads(json.dumps(EXPOSURE_CONFIG))
    raw["camera"].update(camera)
    out = tmp_path_factory.mktemp(name) / "dataset"
    generate_dataset(validate(raw, name), out)
    return out


@pytest.fixture(scope="module")
def exposures(tmp_path_factory) -> dict[str, Path]:
    return {name: _dataset(tmp_path_factory, name, camera) for name, camera in {
        "ev0": {"exposure": 0.0}, "ev-1": {"exposure": -1.0}, "auto": {"exposure": "auto"},
        "agx": {"exposure": -1.0, "view_transform": "agx"}}.items()}


def _views(dataset: Path):
    coco = json.loads((dataset / "annotations.json").read_text())
    for image in coco["images"]:
        yield (image, read_rgb_png(dataset / image["file_name"]), read_instance_png(dataset / image["instance_file"]),
               read_depth_exr(dataset / image["depth_file"]))


def test_auto_exposure_meters_mid_grey_and_keeps_highlights_below_clipping():
    region = np.ones((40, 50), bool)
    grey = np.full((40, 50, 3), 0.5)
    assert exposure.auto_exposure_ev(grey, region) == round(np.log2(0.18 / 0.5), 2)
    bright = grey.copy()
    bright[:1] = 8.0  # a small bright part (2.5%): the highlight limit, not the mean, sets the EV
    ev = exposure.auto_exposure_ev(bright, region)
    assert ev == round(np.log2(exposure.HIGHLIGHT_LEVEL / 8.0), 2)
    assert (bright * 2.0 ** ev).max() < 1.0
    outside = region.copy()
    outside[:1] = False  # metered only where the region is, the bright rows do not count
    assert exposure.auto_exposure_ev(bright, outside) == round(np.log2(0.18 / 0.5), 2)


def test_metering_region_is_the_projected_bin_interior():
    # Straight down from 1 m onto a 0.4 x 0.2 m opening at z = 0: a 0.4 f x 0.2 f pixel rectangle.
    K = np.array([[100.0, 0, 80], [0, 100.0, 60], [0, 0, 1]])
    T_cam_from_world = np.diag([1.0, -1.0, -1.0, 1.0])
    T_cam_from_world[2, 3] = 1.0
    corners = np.array([(sx * 0.2, sy * 0.1, 0.0) for sx in (-1, 1) for sy in (-1, 1)])
    mask = exposure.metering_mask(corners, K, T_cam_from_world, 160, 120)
    assert mask[50:70, 60:100].all()  # every pixel whose centre lies inside ...
    outside = mask.copy()
    outside[49:71, 59:101] = False
    assert not outside.any()  # ... and at most a one-pixel rim (the fill is inclusive) besides


def test_exposure_scales_colour_only_and_is_recorded(exposures):
    ev0, ev1 = list(_views(exposures["ev0"])), list(_views(exposures["ev-1"]))
    for (image0, rgb0, inst0, depth0), (image1, rgb1, inst1, depth1) in zip(ev0, ev1):
        assert image0["camera"]["exposure_ev"] == 0.0 and image1["camera"]["exposure_ev"] == -1.0
        assert image0["camera"]["view_transform"] == "standard"
        assert np.array_equal(inst0, inst1) and np.array_equal(depth0, depth1)
        # Where neither image is clipped or near black, one stop less is half the linear light.
        usable = (rgb0.max(axis=2) < 250) & (rgb1.min(axis=2) > 20)
        ratio = srgb_to_linear(rgb1[usable]).sum() / srgb_to_linear(rgb0[usable]).sum()
        assert usable.sum() > 100 and abs(ratio - 0.5) < 0.01, (usable.sum(), ratio)
    coco0 = json.loads((exposures["ev0"] / "annotations.json").read_text())
    coco1 = json.loads((exposures["ev-1"] / "annotations.json").read_text())
    assert coco0["annotations"] == coco1["annotations"]


def test_auto_exposure_removes_clipping_that_a_fixed_exposure_shows(exposures):
    for fixed, auto in zip(_views(exposures["ev0"]), _views(exposures["auto"])):
        assert np.array_equal(fixed[2], auto[2])
        objects = fixed[2] > 0
        clipped_fixed = (fixed[1][objects] == 255).any(axis=1).mean()
        clipped_auto = (auto[1][objects] == 255).any(axis=1).mean()
        assert clipped_fixed > 0.2 and clipped_auto < 0.05
        assert auto[0]["camera"]["exposure_ev"] < 0


def test_agx_rolls_highlights_off_and_keeps_the_order_of_brightness(exposures):
    for standard, agx in zip(_views(exposures["ev-1"]), _views(exposures["agx"])):
        assert agx[0]["camera"]["view_transform"] == "agx" and agx[0]["camera"]["exposure_ev"] == -1.0
        assert np.array_equal(standard[2], agx[2])
        grey_standard, grey_agx = standard[1].mean(axis=2), agx[1].mean(axis=2)
        clipped = (standard[1] == 255).all(axis=2)
        # AgX compresses what Standard clips: only light far above white reaches 255 there
        assert clipped.sum() > 50 and (agx[1][clipped] == 255).all(axis=1).mean() < 0.05
        # A tone curve is monotonic: pixels grouped by their Standard grey level (the same light) are
        # brighter on average in AgX from group to group (per pixel, AgX's hue handling and 2-sample
        # noise blur the order).
        groups = np.digitize(grey_standard[~clipped], np.linspace(0, 255, 9)[1:-1])
        means = [grey_agx[~clipped][groups == k].mean() for k in np.unique(groups)]
        assert len(means) >= 5 and np.all(np.diff(means) > 0), means


# --- textured meshes -------------------------------------------------------------------------------

BOX_HALF = np.array([0.045, 0.035, 0.025])
# Opposite faces share a colour: +-x red, +-y green, +-z blue, in three bands of the texture.
FACE_COLOURS = {0: (230, 25, 25), 1: (25, 200, 25), 2: (25, 25, 230)}


def _box_with_face_corners():
    """A box whose 6 sides have their own 4 vertices, so each side can have its own UVs and colours:
    (vertices, faces, per-vertex UV, per-vertex colour, axis of each face's normal)."""
    vertices, faces, uvs, colours, axes = [], [], [], [], []
    for axis in range(3):
        u_axis, v_axis = [a for a in range(3) if a != axis]
        for sign in (-1, 1):
            base = len(vertices)
            for du, dv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = np.zeros(3)
                p[axis], p[u_axis], p[v_axis] = sign * BOX_HALF[axis], du * BOX_HALF[u_axis], dv * BOX_HALF[v_axis]
                vertices.append(p)
                # inside band `axis` of the texture, away from its edges (no filtering across bands)
                uvs.append(((axis + 0.5 + 0.3 * du) / 3, 0.5 + 0.3 * dv))
                colours.append((*FACE_COLOURS[axis], 255))
            quad = [(0, 1, 2), (0, 2, 3)] if sign > 0 else [(0, 2, 1), (0, 3, 2)]
            quad = quad if axis != 1 else [tuple(reversed(t)) for t in quad]  # y: u x v points along -y
            faces += [[base + i for i in t] for t in quad]
            axes += [axis, axis]
    return np.array(vertices), np.array(faces), np.array(uvs), np.array(colours, np.uint8), np.array(axes)


def _band_texture():
    from PIL import Image

    pixels = np.zeros((16, 48, 3), np.uint8)
    for axis, colour in FACE_COLOURS.items():
        pixels[:, 16 * axis:16 * (axis + 1)] = colour
    return Image.fromarray(pixels)


def write_textured_box(folder: Path, kind: str) -> Path:
    import trimesh
    from PIL import Image

    vertices, faces, uvs, colours, _ = _box_with_face_corners()
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    assert trimesh.Trimesh(vertices, faces).is_volume  # merged, the winding above is closed and outward
    if kind == "ply":
        mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=colours)
    else:
        # flat normal, bump and metallic-roughness maps: the whole material path runs, the colours stay
        flat = {"normal": (128, 128, 255), "grey": (128, 128, 128), "rough": (0, 153, 0)}
        maps = {k: Image.new("RGB", (8, 8), v) for k, v in flat.items()}
        material = (trimesh.visual.material.SimpleMaterial(image=_band_texture()) if kind == "obj" else
                    trimesh.visual.material.PBRMaterial(baseColorTexture=_band_texture(), metallicFactor=0.0,
                                                        baseColorFactor=[230, 230, 230, 255],  # texture x factor
                                                        roughnessFactor=1.0, normalTexture=maps["normal"],
                                                        metallicRoughnessTexture=maps["rough"]))
        mesh.visual = trimesh.visual.TextureVisuals(uv=uvs, material=material)
    path = folder / f"textured_box.{'glb' if kind == 'glb' else kind}"
    mesh.export(path)
    if kind == "obj":  # trimesh writes only the colour map; add a bump map as YCB-style MTLs may have
        maps["grey"].save(folder / "bump.png")
        mtl = next(folder.glob("*.mtl"))
        mtl.write_text(mtl.read_text().rstrip("\n") + "\nmap_Bump -bm 1.0 bump.png\n")
    return path


def test_repair_keeps_texture_coordinates_with_their_faces(tmp_path):
    import trimesh

    from generator.geometry import meshes

    vertices, faces, uvs, _, _ = _box_with_face_corners()
    material = trimesh.visual.material.SimpleMaterial(image=_band_texture())

    def load(name, face_list):
        mesh = trimesh.Trimesh(vertices, face_list, process=False)
        mesh.visual = trimesh.visual.TextureVisuals(uv=uvs, material=material)
        mesh.export(tmp_path / f"{name}.obj")
        with pytest.warns(meshes.MeshRepairWarning) as warned:
            repaired = meshes.load_object_mesh(tmp_path / f"{name}.obj")
        return repaired, " ".join(str(w.message) for w in warned)

    broken = faces.copy()
    broken[3] = broken[3][::-1]  # a flipped face, and a degenerate one
    repaired, message = load("flipped", np.vstack([broken, [[0, 1, 1]]]))
    assert "made normals consistent" in message and "degenerate" in message
    found = meshes.appearance(repaired)
    assert repaired.is_watertight and len(repaired.faces) == 12 and found.corner_uvs.shape == (12, 3, 2)
    # Each repaired corner keeps the UV the file gave that position on that side of the box.
    side_of = {(tuple(np.round(vertices[v], 6)), tuple(np.round(trimesh.Trimesh(vertices, faces).face_normals[f]))): uvs[v]
               for f in range(len(faces)) for v in faces[f]}
    for f, face in enumerate(repaired.faces):
        side = tuple(np.round(repaired.face_normals[f]))
        for j, v in enumerate(face):
            assert np.allclose(found.corner_uvs[f, j], side_of[(tuple(np.round(repaired.vertices[v], 6)), side)])
    assert found.base_color_texture.shape == (16, 48, 4)
    _, message = load("holed", faces[:-1])  # a hole: its patch gets no texture coordinates of its own
    assert "no texture coordinates" in message


@pytest.mark.parametrize("kind", ["obj", "glb", "ply"])
def test_textured_mesh_renders_its_colours_where_pose_and_k_put_them(tmp_path, kind):
    path = write_textured_box(tmp_path, kind)
    raw = json.loads(json.dumps(EXPOSURE_CONFIG))
    raw["objects"] = {"count": [1, 1], "classes": {"textured_box": 1}, "mesh_paths": [str(path)]}
    raw["camera"].update({"elevation_deg": [50, 70], "distance_m": [0.45, 0.5]})
    raw["render"] = {"samples": 4, "max_bounces": 2}
    generate_dataset(validate(raw, "textured"), tmp_path / "dataset")
    dataset = tmp_path / "dataset"
    scene = json.loads(next(dataset.glob("scenes/*/scene.json")).read_text())
    T_world_from_object = np.array(scene["objects"][0]["T_world_from_object"])
    checked = 0
    for image, rgb, instance, depth in _views(dataset):
        K, T_cam_from_world = np.array(image["camera"]["K"]), np.array(image["camera"]["T_cam_from_world"])
        T = T_cam_from_world @ T_world_from_object
        for axis in range(3):
            for sign in (-1, 1):
                normal = np.zeros(3)
                normal[axis] = sign
                centre = T[:3, :3] @ (normal * BOX_HALF) + T[:3, 3]
                facing = -(T[:3, :3] @ normal) @ (centre / np.linalg.norm(centre))
                # Faces seen edge-on or from behind are skipped, and so are those turned away from the
                # overhead lights: lit mainly by the red bin, their colour is the bin's as much as theirs.
                if facing < 0.3 or (T_world_from_object[:3, :3] @ normal)[2] < 0.3:
                    continue
                u, v = (K @ centre)[:2] / centre[2]
                row, col = int(v), int(u)  # pixel edges at integers (K's convention)
                patch = (slice(row - 1, row + 2), slice(col - 1, col + 2))
                # the face centre is on the object and at its depth (within the patch's depth range)
                assert (instance[patch] == 1).all()
                assert depth[patch].min() - 0.002 < centre[2] < depth[patch].max() + 0.002
                colour = rgb[patch].reshape(-1, 3).mean(axis=0)
                # Shading scales the colour: the texture's channel must clearly dominate, whatever the level.
                others = np.delete(colour, axis)
                assert colour[axis] > 1.3 * others.max(), (kind, axis, colour)
                checked += 1
    assert checked >= 2


# --- the KLT bin ----------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["3147", "4147", "4280", "6147", "6280"])
def test_klt_has_its_size_closed_pieces_open_handles_and_exact_inner_walls(name):
    import trimesh

    from generator.geometry import bins
    from generator.recipe.bin_params import BinParams

    config = validate({"bin": {"klt": name}}, "klt")
    b = BinParams(**config.bin.model_dump())
    size = bins.KLT_SIZES[name]
    mesh = b.mesh()
    assert np.allclose(mesh.bounds, [[-size.length_m / 2, -size.width_m / 2, 0], [size.length_m / 2, size.width_m / 2,
                                                                                  size.height_m]])
    assert all(piece.is_volume for piece in mesh.split(only_watertight=False))
    ray = trimesh.ray.ray_triangle.RayMeshIntersector(mesh)

    def first_hit(origin, direction):
        hits, _, _ = ray.intersects_location([origin], [direction], multiple_hits=True)
        return hits[np.argmin(np.linalg.norm(hits - origin, axis=1))] if len(hits) else None

    handle_z = size.height_m - bins.KLT_HANDLE_TOP_BELOW_RIM_M - bins.KLT_HANDLE_HEIGHT_M / 2
    # through both handle openings along x: nothing in the way; beside the openings, the walls
    assert first_hit([1.0, 0.0, handle_z], [-1.0, 0.0, 0.0]) is None
    assert first_hit([1.0, 0.5 * size.width_m - 0.04, handle_z], [-1.0, 0.0, 0.0]) is not None
    # from the inside the walls are where BinParams says (the spawn area and the in-bin test use it)
    tan = np.tan(np.radians(b.draft_angle_deg))
    hx, hy = b.inner_rim_half_extents()
    z = size.height_m - 0.005
    for direction, expected in (([1, 0, 0], hx), ([0, 1, 0], hy), ([-1, 0, 0], hx), ([0, -1, 0], hy)):
        hit = first_hit([0.0, 0.0, z], direction)
        assert abs(abs(hit[:2]).max() - (expected - (size.height_m - z) * tan)) < 1e-6
    fx, fy = b.inner_floor_half_extents()
    hit = first_hit([0.0, 0.0, z], [0, 0, -1])
    assert abs(hit[2] - b.floor_z()) < 1e-9
    hit = first_hit([0.0, 0.0, b.floor_z() + 1e-4], [1, 0, 0])
    assert abs(hit[0] - fx) < 1e-3  # the floor rectangle, up to the 0.1 mm above the floor


def test_objects_drop_into_a_klt_and_are_labelled(tmp_path):
    raw = json.loads(json.dumps(EXPOSURE_CONFIG))
    raw["bin"] = {"klt": "4147"}
    raw["objects"] = {"count": [6, 6]}
    generate_dataset(validate(raw, "klt"), tmp_path / "dataset")
    scene = json.loads(next((tmp_path / "dataset").glob("scenes/*/scene.json")).read_text())
    assert scene["recipe"]["bin"]["klt"] == "4147" and not scene["removed"]
    assert len(scene["objects"]) == 6
    for image, rgb, instance, _ in _views(tmp_path / "dataset"):
        assert len(set(np.unique(instance)) - {0}) >= 4


# --- materials and lighting --------------------------------------------------------------------------

def _recipe(raw: dict, scene_id: int = 0):
    from generator.library import resolve
    from generator.recipe import sample_scene_recipe

    config = validate(raw, "appearance")
    return sample_scene_recipe(config, resolve(config), scene_id)


def test_finishes_surfaces_and_lights_leave_poses_and_views_alone():
    from generator.materials import FAMILIES
    from generator.recipe.finishes import RANDOM_TEXTURES

    classes = {"glass_jar": 1, "clear_bottle": 1, "fruit": 1, "can": 1, "carton": 1, "ball": 1, "036_wood_block": 1}
    base = {"objects": {"count": [10, 10], "classes": classes}}
    plain = _recipe(base)
    for variant in ({"lighting": {"presets": ["hall_led"]}}, {"lighting": {"presets": ["window"]}},
                    {"render": {"random_textures": True}}):
        other = _recipe({**base, **variant})
        assert [(o.template, o.spawn_offset, o.spawn_quaternion, o.dimensions) for o in plain.objects] == \
               [(o.template, o.spawn_offset, o.spawn_quaternion, o.dimensions) for o in other.objects]
        assert all(np.array_equal(a.T_world_from_cam, b.T_world_from_cam) for a, b in zip(plain.views, other.views))
    for instance in plain.objects:
        m = instance.material
        for key, (lo, hi) in FAMILIES[m.family].finish.items():
            assert lo <= getattr(m, key) <= hi
    families = {o.template: o.material.family for o in plain.objects}
    assert families.get("glass_jar", "glass") == "glass" and families.get("fruit", "fruit") == "fruit"
    assert plain.to_dict() == _recipe(base).to_dict()  # seeded: the same draws every time
    textured = _recipe({**base, "render": {"random_textures": True}})
    for surface, plain_surface in ((textured.bin.surface, plain.bin.surface),
                                   (textured.bin.table_surface, plain.bin.table_surface)):
        assert surface.pattern in RANDOM_TEXTURES and surface.base_color != plain_surface.base_color
    assert plain.bin.surface.pattern == "plain"  # moulded polypropylene, its colour drawn near bin.color
    assert np.allclose(plain.bin.surface.base_color, validate({}, "x").bin.color, atol=0.15)


@pytest.mark.parametrize("preset", ["hall_led", "ring_light", "window", "hdri"])
def test_lighting_presets_render_exposed_views(tmp_path, preset):
    raw = json.loads(json.dumps(EXPOSURE_CONFIG))
    raw["lighting"] = {"presets": [preset], "intensity_ev": [-2, 2]}
    raw["bin"] = {"klt": "6147", "color": [0.4, 0.42, 0.45]}
    generate_dataset(validate(raw, preset), tmp_path / "dataset")
    scene = json.loads(next((tmp_path / "dataset").glob("scenes/*/scene.json")).read_text())
    lighting = scene["recipe"]["lighting"]
    assert lighting["preset"] == preset and (lighting["camera_light"] is not None) == (preset == "ring_light")
    for image, rgb, instance, _ in _views(tmp_path / "dataset"):
        objects = rgb[instance > 0].astype(float)
        # auto exposure brings each set-up to a usable level: neither dark nor clipped
        assert 40 < objects.mean() < 200 and (objects == 255).all(axis=1).mean() < 0.01, (preset, objects.mean())


def test_ring_light_follows_the_camera_and_finishes_reach_the_shader(tmp_path):
    import bpy

    from generator.blender import backend
    from generator.blender.scene import CAMERA_LIGHT
    from generator.library import resolve
    from generator.materials import object_material
    from generator.recipe import sample_scene_recipe

    raw = json.loads(json.dumps(EXPOSURE_CONFIG))
    raw["lighting"] = {"presets": ["ring_light"]}
    raw["objects"] = {"count": [4, 4], "classes": {"glass_jar": 1, "fruit": 1, "can": 1}}
    config = validate(raw, "ring")
    library = resolve(config)
    recipe = sample_scene_recipe(config, library, 0)
    scene, physics, _ = backend.build_and_drop(recipe, config, library)
    for instance in recipe.objects:
        if instance.instance_id not in physics.poses:
            continue
        bsdf = bpy.data.materials[object_material(instance.instance_id)].node_tree.nodes["Principled BSDF"]
        m = instance.material
        assert bsdf.inputs["Transmission Weight"].default_value == pytest.approx(m.transmission, abs=1e-6)
        assert bsdf.inputs["IOR"].default_value == pytest.approx(m.ior, abs=1e-6)
        assert bsdf.inputs["Subsurface Weight"].default_value == pytest.approx(m.subsurface, abs=1e-6)
    offset = recipe.lighting.camera_light.position
    for view, rendered in zip(recipe.views, backend.render_views(scene, recipe, config, str(tmp_path))):
        light = np.array(scene.objects[CAMERA_LIGHT].matrix_world)
        # the light sits on the optical axis, offset_m behind the lens (OpenCV z forward), facing the same way
        expected = view.T_world_from_cam[:3, 3] - offset[2] * view.T_world_from_cam[:3, 2]
        assert np.allclose(light[:3, 3], expected, atol=1e-6)
        assert np.allclose(-light[:3, 2], view.T_world_from_cam[:3, 2], atol=1e-6)
        assert rendered.rgb.mean() > 20


def test_a_ycb_download_folder_gives_textured_classes(tmp_path):
    from generator.geometry import meshes
    from generator.library import resolve

    obj = write_textured_box(tmp_path, "obj")
    folder = tmp_path / "ycb" / "900_test_box" / "google_16k"
    folder.mkdir(parents=True)
    for path in tmp_path.iterdir():  # textured.obj with its MTL and texture, as the download has them
        if path.is_file():
            (folder / ("textured.obj" if path == obj else path.name)).write_bytes(path.read_bytes())
    config = validate({"objects": {"classes": {"900_test_box": 1}, "mesh_paths": [str(tmp_path / "ycb")]}}, "ycb")
    found = meshes.appearance(resolve(config).mesh("900_test_box", {"scale": 1.0}))
    assert found is not None and found.base_color_texture.shape == (16, 48, 4)
    assert found.bump_texture.shape == (8, 8, 4)  # the MTL's bump map
    assert found.roughness == round((2 / (1 + 2)) ** 0.25, 6)  # Ns 1 as a Blinn-Phong exponent (trimesh writes it)
    assert found.corner_uvs.shape == (12, 3, 2)
