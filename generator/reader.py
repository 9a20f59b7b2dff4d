"""Reading a generated dataset back: every command that reads one opens it through a DatasetReader,
so that each file a record names is found through one containment check."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import trimesh

from generator.config import load_config
from generator.errors import DatasetError
from generator.io import atomic, dataset_files
from generator.io.jsonfile import read_json
from generator.labels.deformed import deformed_mesh
from generator.labels.keypoints import keypoint_vertices
from generator.library import resolve


def is_deformable(obj) -> bool:
    """Whether a scene record's object entry is a deformable item's (no rigid pose). Anything but a
    mapping is not, so a damaged entry fails where its fields are read, as a malformed record."""
    return isinstance(obj, dict) and obj.get("deformable") is True


def placements(record: dict) -> list[tuple[str, dict, np.ndarray]]:
    """(template, dimensions, T_world_from_object) of a scene record's kept rigid objects (a
    deformable has no pose: ``DatasetReader.object_meshes`` reads its settled sheet)."""
    dimensions = {o["instance_id"]: o["dimensions"] for o in record["recipe"]["objects"]}
    return [(o["template"], dimensions[o["instance_id"]], np.asarray(o["T_world_from_object"], dtype=float))
            for o in record["objects"] if not is_deformable(o)]


def read_sheet(path: Path, rest: trimesh.Trimesh) -> trimesh.Trimesh:
    """A deformable's settled sheet from its PLY (world frame), checked against its rest mesh's faces."""
    try:
        loaded = trimesh.load(path, file_type="ply", process=False)
    except Exception as exc:  # trimesh raises many kinds on a damaged file
        raise DatasetError(f"{path}: not a readable PLY mesh ({type(exc).__name__})") from exc
    if not isinstance(loaded, trimesh.Trimesh) or loaded.faces.shape != rest.faces.shape or \
            not np.array_equal(loaded.faces, rest.faces) or not np.isfinite(loaded.vertices).all():
        raise DatasetError(f"{path}: not the settled sheet of its template's rest mesh (its faces differ or "
                           f"its vertices are not finite)")
    return deformed_mesh(rest, loaded.vertices)


def posed_meshes(placed: list[tuple[str, dict, np.ndarray]], library) -> list:
    """The objects' meshes posed in the world frame, as rendered."""
    meshes = []
    for template, dimensions, pose in placed:
        mesh = library.mesh(template, dimensions)
        mesh.apply_transform(pose)
        meshes.append(mesh)
    return meshes


@dataclass(frozen=True)
class ImageCamera:
    """An image's camera as its record states it (OpenCV frame, metres, pixels)."""

    K: np.ndarray
    T_cam_from_world: np.ndarray
    width: int
    height: int


class DatasetReader:
    """A dataset folder opened once: its config, library, COCO file, scene records and files, each
    read when first asked for. The files it hands out are those its records name, refused when
    they lie outside the dataset (``dataset_files.dataset_file``)."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self._scenes: dict[int, dict] = {}

    def file(self, relative) -> Path:
        """The file a record names, relative to the dataset root."""
        return dataset_files.dataset_file(self.root, relative)

    def scene_file(self, scene_id: int, name: str) -> Path:
        return self.file(f"{dataset_files.SCENES}/{dataset_files.scene_dir_name(scene_id)}/{name}")

    def scene_files(self, scene_id: int) -> list[Path]:
        """Every file of a finished scene's folder (merge copies them): each a regular file inside
        the dataset, temp files of a killed writer left out."""
        files = []
        for entry in sorted(self.scene_file(scene_id, ".").iterdir()):
            if entry.match(atomic.TEMP_GLOB):
                continue
            path = self.scene_file(scene_id, entry.name)
            if not path.is_file():
                raise DatasetError(f"{path}: not a regular file (a scene folder holds only files)")
            files.append(path)
        return files

    # --- the dataset ----------------------------------------------------------------------------

    @cached_property
    def config(self):
        """The saved config: tools that rebuild meshes from the recipes resolve it to its library."""
        return load_config(self.file(dataset_files.CONFIG))

    @cached_property
    def library(self):
        return resolve(self.config, str(self.root / dataset_files.CONFIG))

    @cached_property
    def coco(self) -> dict:
        return read_json(self.file(dataset_files.ANNOTATIONS))

    @cached_property
    def manifest(self) -> dict:
        return read_json(self.file(dataset_files.MANIFEST))

    @property
    def images(self) -> list[dict]:
        return self.coco["images"]

    @property
    def annotations(self) -> list[dict]:
        return self.coco["annotations"]

    @cached_property
    def categories(self) -> dict[int, dict]:
        return {c["id"]: c for c in self.coco["categories"]}

    @cached_property
    def annotations_by_image(self) -> dict[int, list[dict]]:
        """Image id -> its annotations, in file order (an image without any is absent)."""
        grouped: dict[int, list] = {}
        for ann in self.annotations:
            grouped.setdefault(ann["image_id"], []).append(ann)
        return grouped

    @cached_property
    def _images_by_scene(self) -> dict[int, list[dict]]:
        grouped: dict[int, list] = {}
        for image in self.images:
            grouped.setdefault(image["scene_id"], []).append(image)
        return grouped

    def scene_ids(self) -> list[int]:
        """The scenes annotations.json has images of, in order."""
        return sorted(self._images_by_scene)

    # --- per scene ------------------------------------------------------------------------------

    def scene(self, scene_id: int) -> dict:
        """The scene's record (``scene.json``)."""
        if scene_id not in self._scenes:
            self._scenes[scene_id] = read_json(self.scene_file(scene_id, dataset_files.SCENE_RECORD))
        return self._scenes[scene_id]

    def scene_images(self, scene_id: int) -> list[dict]:
        """The scene's images in annotations.json, in file order (grouped once: an export asks per scene)."""
        return self._images_by_scene.get(scene_id, [])

    def objects(self, scene_id: int) -> dict[int, dict]:
        """Instance id -> recipe entry (template, dimensions, category, material) of each object
        kept in the bin, in the scene record's order."""
        record = self.scene(scene_id)
        recipe = {o["instance_id"]: o for o in record["recipe"]["objects"]}
        return {o["instance_id"]: recipe[o["instance_id"]] for o in record["objects"]}

    def deformable_ids(self, scene_id: int) -> set[int]:
        """The scene's deformable items (no rigid pose: docs/labels.md, "Deformable items")."""
        return {o["instance_id"] for o in self.scene(scene_id)["objects"] if is_deformable(o)}

    def poses(self, scene_id: int) -> dict[int, np.ndarray]:
        """Instance id -> T_world_from_object of each object kept in the bin; a deformable's frame is
        the world's (identity: its mesh, ``object_meshes``, is its settled sheet in world coordinates)."""
        return {o["instance_id"]: np.eye(4) if is_deformable(o) else np.array(o["T_world_from_object"])
                for o in self.scene(scene_id)["objects"]}

    def object_meshes(self, scene_id: int) -> dict[int, trimesh.Trimesh]:
        """Instance id -> the object's mesh in its own frame (a copy); a deformable's settled sheet
        (world frame), read from the file its record names."""
        sheets = {o["instance_id"]: o["deformed_mesh"] for o in self.scene(scene_id)["objects"] if is_deformable(o)}
        meshes = {}
        for i, o in self.objects(scene_id).items():
            mesh = self.library.mesh(o["template"], o["dimensions"])
            meshes[i] = read_sheet(self.file(sheets[i]), mesh) if i in sheets else mesh
        return meshes

    def world_meshes(self, scene_id: int) -> dict[int, trimesh.Trimesh]:
        """Instance id -> the object's mesh where it settled (world frame), rigid or deformable."""
        poses = self.poses(scene_id)
        return {i: mesh.apply_transform(poses[i]) for i, mesh in self.object_meshes(scene_id).items()}

    def keypoints(self, scene_id: int, meshes: dict[int, trimesh.Trimesh] | None = None) -> dict[int, np.ndarray]:
        """Instance id -> (K, 3) keypoints in the object's frame (``meshes``: ``object_meshes``, read
        when None); a deformable's are the positions of the rest-mesh vertices they sit on, on its sheet."""
        meshes = self.object_meshes(scene_id) if meshes is None else meshes
        deformable = self.deformable_ids(scene_id)
        found = {}
        for i, o in self.objects(scene_id).items():
            points = self.library.keypoints(o["template"], o["dimensions"])[1]
            if i in deformable:
                rest = self.library.mesh(o["template"], o["dimensions"]).vertices
                points = meshes[i].vertices[keypoint_vertices(rest, points, o["template"])]
            found[i] = points
        return found

    def scene_grasps(self, scene_id: int) -> dict | None:
        """The scene's grasp file (``grasps.json``), None when generated without grasp labels."""
        record = self.scene(scene_id)
        return read_json(self.file(record["grasps"]["file"])) if record.get("grasps") else None

    def scene_timing(self, scene_id: int) -> dict | None:
        path = self.scene_file(scene_id, dataset_files.SCENE_TIMING)
        return read_json(path) if path.is_file() else None

    # --- per image ------------------------------------------------------------------------------

    @staticmethod
    def camera(image: dict) -> ImageCamera:
        camera = image["camera"]
        return ImageCamera(np.array(camera["K"]), np.array(camera["T_cam_from_world"]), image["width"], image["height"])

    def image_files(self, image: dict) -> tuple[Path, Path, Path]:
        """(rgb, depth, instance) files of an image record."""
        return tuple(self.file(image.get(key)) for key in ("file_name", "depth_file", "instance_file"))

    def order_objects(self, image: dict) -> list[dict]:
        """The objects of the view's order record (``order_VVV.json``)."""
        name = dataset_files.view_files(image["scene_id"], image["view_id"])["order"]
        return read_json(self.file(name))["objects"]
