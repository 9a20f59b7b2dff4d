"""``resolve(config) -> Library``: the object classes, scene template and fit settings a config
names, checked and loaded once, right after the config is read and before any work.

The config is a pure schema; everything it points at (user meshes, an authored scene, class
names) is resolved here. The result is passed down explicitly to the recipe, the Blender side,
the labels and the writers; nothing module-level is registered or changed.

The Library owns every memo of geometry (class meshes, instances, fits, and what upper layers
derive from them, see ``memoised``): one library per run, so its memos live as long as the run.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import replace
from pathlib import Path
from types import MappingProxyType
from typing import Callable, Hashable, Mapping, TypeVar

import numpy as np
import trimesh

from generator.geometry import meshes
from generator.library import object_geometry
from generator.errors import ConfigError
from generator.config import Config
from generator.io.user_files import read_yaml
from generator.geometry.superquadric_fit import FitSettings, MeshFit, cached_mesh_fit
from generator.geometry.superquadrics import EPS_RANGE, canonical
from generator.library.object_geometry import ClassGeometry, Geometry
from generator.library.authored_scene import AuthoredScene, load_authored_scene
from generator.library.templates import ObjectTemplate, parse_template, shipped_templates

USER_CATEGORY_BASE = 1000  # user classes without a category_id get 1000, 1001, ... in name order
DEFAULT_USER_MATERIAL = {"palette": [[0.55, 0.55, 0.58], [0.15, 0.15, 0.17], [0.75, 0.6, 0.2], [0.2, 0.35, 0.6]],
                         "roughness": [0.3, 0.6]}
YCB_LAYOUT = ("google_16k/textured.obj", "tsdf/textured.obj", "poisson/textured.ply", "google_16k/nontextured.ply")
CONCAVE_SOLIDITY = 0.9  # a user mesh under this share of its hull's volume collides as its convex decomposition
INSTANCE_MEMO_SIZE = 64  # a scene's objects are asked for by recipe, physics and labels: bounded for long runs
DERIVED_MEMO_SIZE = 256  # per kind of ``Library.memoised`` (instances of a few scenes)

T = TypeVar("T")


class Memo:
    """Values by key, built on first use; the least recently used goes first beyond ``size``."""

    def __init__(self, size: int | None = None):
        self._size = size
        self._values: OrderedDict = OrderedDict()

    def get(self, key: Hashable, build: Callable[[], T]) -> T:
        if key in self._values:
            self._values.move_to_end(key)
            return self._values[key]
        value = self._values[key] = build()
        if self._size is not None and len(self._values) > self._size:
            self._values.popitem(last=False)
        return value


class Library:
    """What a config's classes are: templates by name, their geometry (memoised per library),
    the authored scene template (or None) and the superquadric fit settings.

    What it hands out never changes what it keeps: ``mesh``, ``render_mesh`` and ``keypoints``
    are copies, the caller's to change; a ``Geometry`` is immutable (its mesh a new object over
    read-only arrays: it can be moved, not edited in place), cheap for the many calls that only read."""

    def __init__(self, templates: Mapping[str, ObjectTemplate], user_classes: tuple[str, ...],
                 authored_scene: AuthoredScene | None, fit_settings: FitSettings):
        self.templates = MappingProxyType(dict(templates))
        self.user_classes = user_classes
        self.authored_scene = authored_scene
        self.fit_settings = fit_settings
        # the templates are fixed for the library's life, so per-class memos are keyed by class name
        self._class_meshes, self._render_meshes, self._classes, self._fits = Memo(), Memo(), Memo(), Memo()
        self._instances = Memo(INSTANCE_MEMO_SIZE)
        self._derived: dict[str, Memo] = {}

    def template(self, name: str) -> ObjectTemplate:
        try:
            return self.templates[name]
        except KeyError:
            raise ConfigError(f"unknown template {name!r} (known: {', '.join(sorted(self.templates))})") from None

    def memoised(self, kind: str, key: Hashable, build: Callable[[], T]) -> T:
        """What an upper layer derives from an instance's geometry (grasp candidates, hulls),
        memoised here under ``kind`` and ``key`` so that it lives as long as the geometry does.
        The value is shared: treat it as read-only."""
        return self._derived.setdefault(kind, Memo(DERIVED_MEMO_SIZE)).get(key, build)

    # --- per instance (object frame, origin at the centre of mass or a deformable's area centroid, metres) ---

    def geometry(self, name: str, dimensions: dict[str, float]) -> Geometry:
        """The instance's geometry; its mesh a new mesh object, so moving it leaves the memo as it is."""
        shared = self._instance(name, dimensions)
        return replace(shared, mesh=object_geometry.frozen_copy(shared.mesh))

    def _instance(self, name: str, dimensions: dict[str, float]) -> Geometry:
        """The memoised geometry (its mesh keeps what trimesh derives, such as the volume): read here only."""
        def build() -> Geometry:
            template = self.template(name)
            if template.shape is not None:
                return object_geometry.shape_geometry(template, dimensions)
            return object_geometry.scaled_geometry(self._class_geometry(name), dimensions)

        return self._instances.get((name, tuple(sorted(dimensions.items()))), build)

    def mesh(self, name: str, dimensions: dict[str, float]) -> trimesh.Trimesh:
        """A writable copy of the instance's mesh (callers move it to their poses)."""
        return self._instance(name, dimensions).mesh.copy()

    def render_mesh(self, name: str, dimensions: dict[str, float]) -> trimesh.Trimesh:
        """What is drawn of an instance (a new mesh): its mesh, or the template's render mesh (a
        textured scan of the same object in the same frame) where it has one."""
        template = self.template(name)
        if template.render_mesh is None:
            return self.mesh(name, dimensions)
        return object_geometry.render_geometry(self._render_mesh(name), self._class_mesh(name)[1], dimensions)

    def keypoints(self, name: str, dimensions: dict[str, float]) -> tuple[list[str], np.ndarray]:
        geometry = self._instance(name, dimensions)
        return list(geometry.keypoint_names), geometry.keypoints.copy()

    def collision_parts(self, name: str, dimensions: dict[str, float]) -> list[trimesh.Trimesh]:
        """Convex collision pieces (new meshes); empty when the whole mesh's hull is used."""
        if self.template(name).collision == "convex_hull":
            return []
        return [trimesh.convex.convex_hull(points) for points in self._instance(name, dimensions).collision_parts]

    def superquadrics(self, name: str, dimensions: dict[str, float]) -> list:
        """Exact (declared) parts for procedural shapes, fitted (cached) ones for mesh classes."""
        template = self.template(name)
        fit = self.class_fit(name) if template.mesh is not None and template.kind == "rigid" else None
        return object_geometry.superquadric_parts(self._instance(name, dimensions), dimensions, fit)

    def is_deformable(self, name: str) -> bool:
        return self.template(name).kind == "deformable"

    def mass_kg(self, name: str, dimensions: dict[str, float]) -> float:
        return object_geometry.mass_kg(self.template(name), self._instance(name, dimensions), dimensions)

    # --- per class --------------------------------------------------------------------------------------

    def nominal_geometry(self, name: str) -> Geometry:
        return self.geometry(name, object_geometry.nominal_dimensions(self.template(name)))

    def symmetry_permutations(self, name: str) -> dict[str, list[int] | str]:
        nominal = self._instance(name, object_geometry.nominal_dimensions(self.template(name)))
        return object_geometry.symmetry_permutations(self.template(name), nominal)

    def frame_offset(self, name: str) -> list[float] | None:
        """For mesh classes: where the object frame's origin (centre of mass) lies in the mesh file's frame."""
        if self.template(name).mesh is None:
            return None
        return [round(float(c), 9) for c in self._class_mesh(name)[1]]

    # memoised and shared: read here, never handed out

    def _class_mesh(self, name: str) -> tuple[trimesh.Trimesh, np.ndarray]:
        """A mesh class's mesh in its file frame and its centre of mass there."""
        return self._class_meshes.get(name, lambda: object_geometry.class_mesh(self.template(name)))

    def _render_mesh(self, name: str) -> trimesh.Trimesh:
        return self._render_meshes.get(name, lambda: object_geometry.class_render_mesh(self.template(name)))

    def _class_geometry(self, name: str) -> ClassGeometry:
        return self._classes.get(name, lambda: object_geometry.class_geometry(self.template(name), *self._class_mesh(name)))

    def check_render_frame(self, name: str) -> None:
        """Refuse a render mesh that is not the class's mesh in its frame (a ConfigError of one line)."""
        object_geometry.check_render_frame(self.template(name), self._class_mesh(name)[0], self._render_mesh(name))

    def check_fit(self, name: str) -> None:
        """Refuse a mesh class whose fitted superquadrics cannot be labelled (in one line naming the file)."""
        parts = [canonical(p) for p in self.class_fit(name).parts]
        for part in parts:
            values = [part.eps1, part.eps2, *part.scale]
            if not (np.all(np.isfinite(values)) and all(EPS_RANGE[0] <= e <= EPS_RANGE[1] for e in (part.eps1, part.eps2))
                    and min(part.scale) > 0):
                raise ConfigError(f"{object_geometry.mesh_file(self.template(name))}: superquadric fit failed "
                                  f"(part eps1 {part.eps1:.3g}, eps2 {part.eps2:.3g}, scale {part.scale})")

    def class_fit(self, name: str) -> MeshFit:
        """A mesh class's fitted superquadric parts at scale 1, in its object frame."""
        def fit() -> MeshFit:
            mesh, centre = self._class_mesh(name)
            found = cached_mesh_fit(mesh, self.fit_settings)
            shift = np.eye(4)
            shift[:3, 3] = -centre
            return MeshFit([p.transformed(shift) for p in found.parts], found.quality)

        return self._fits.get(name, fit)


def resolve(config: Config, source: str = "config") -> Library:
    """The config's library; every problem is a ConfigError of one line naming ``source`` (the
    config file) and the key, or the asset file at fault."""
    shipped = shipped_templates()
    found = mesh_classes(config.objects.mesh_paths, shipped)
    user = {name: t for name, t in found.items() if name not in shipped}
    templates = {**shipped, **found}
    for name in config.objects.classes:
        if name not in templates:
            raise ConfigError(f"{source}: objects.classes: unknown template {name!r} "
                              f"(known: {', '.join(sorted(shipped) + sorted(user))})")
    ids = sorted(templates[name].category_id for name in config.objects.classes)
    repeated = sorted({i for i in ids if ids.count(i) > 1})
    if repeated:
        raise ConfigError(f"{source}: objects.classes: two classes share category_id {repeated[0]}; "
                          "give each class its own id")
    if config.bin.template_blend and config.render.distractors[1] > 0:  # they stand on the built-in table
        raise ConfigError(f"{source}: render.distractors: not with bin.template_blend (an authored scene has its own "
                          "things around the bin)")
    scene = load_authored_scene(config.bin.template_blend) if config.bin.template_blend else None
    fit = replace(FitSettings(), max_parts=config.labels.superquadric_max_parts,
                  min_volume_share=config.labels.superquadric_min_volume_share)
    library = Library(templates, tuple(user), scene, fit)
    for name in config.objects.classes:
        if templates[name].render_mesh is not None:
            library.check_render_frame(name)
    for name in user:
        library.symmetry_permutations(name)  # a symmetry that maps no keypoint onto another is an error now
    for name in sorted(n for n in set(user) & set(config.objects.classes) if not library.is_deformable(n)):
        library.check_fit(name)  # a fit that fails would otherwise surface only when annotations.json is written
    return library


# --- user meshes -------------------------------------------------------------------------------------

def _mesh_files(path: Path) -> list[tuple[str, Path, Path | None, bool]]:
    """(class name, mesh file, sidecar or None, whether a YCB class folder) for a mesh file or a
    folder of classes.

    A folder holds mesh files (``<name>.<ext>`` with an optional ``<name>.yaml``) and/or class
    folders in the YCB download layout (``<name>/google_16k/textured.obj`` and so on, with an
    optional ``<name>/binsynth.yaml``).
    """
    if path.is_file():
        sidecar = path.with_suffix(".yaml")
        return [(path.stem, path, sidecar if sidecar.is_file() else None, False)]
    if not path.is_dir():
        raise ConfigError(f"{path}: mesh path not found")
    found = []
    for entry in sorted(path.iterdir()):
        if entry.is_file() and entry.suffix.lower() in meshes.MESH_SUFFIXES:
            found.extend(_mesh_files(entry))
        elif entry.is_dir():
            for relative in YCB_LAYOUT:
                if (entry / relative).is_file():
                    sidecar = entry / "binsynth.yaml"
                    found.append((entry.name, entry / relative, sidecar if sidecar.is_file() else None, True))
                    break
    if not found:
        raise ConfigError(f"{path}: no mesh files ({', '.join(meshes.MESH_SUFFIXES)}) or YCB class folders")
    return found


def mesh_classes(paths: list[str], shipped: Mapping[str, ObjectTemplate]) -> dict[str, ObjectTemplate]:
    """User meshes as templates, by name, checked now so that a bad file fails before any scene.

    A YCB class folder named after a shipped YCB template gives that template (its labels, collision
    and mass) with the folder's mesh as its render mesh: the download's texture on the shipped
    labels. Its sidecar's fields, if any, override the template's."""
    found: dict[str, ObjectTemplate] = {}
    entries = [entry for p in paths for entry in _mesh_files(Path(p).expanduser())]
    for index, (name, mesh_file, sidecar, ycb_folder) in enumerate(entries):
        raw = read_yaml(sidecar, "sidecar") if sidecar else {}
        if not isinstance(raw, dict):
            raise ConfigError(f"{sidecar}: a sidecar is a mapping of template fields")
        raw = dict(raw)
        mesh_fields = {k: raw.pop(k) for k in ("units", "scale") if k in raw}
        where = sidecar or mesh_file
        if ycb_folder and name in shipped and shipped[name].mesh is not None:
            if name in found:
                raise ConfigError(f"{where}: two YCB folders are both called {name!r}")
            render = {"file": str(mesh_file.resolve()), **mesh_fields}
            # the fields the shipped template set (a rigid one sets no 'cloth', which only deformables take)
            found[name] = parse_template({**shipped[name].model_dump(exclude_unset=True), **raw, "name": name,
                                          "render_mesh": render},
                                         where, mesh_file.parent)
            continue
        raw.setdefault("name", name)
        raw.setdefault("category_id", USER_CATEGORY_BASE + index)
        raw.setdefault("supercategory", "user")
        raw.setdefault("material", DEFAULT_USER_MATERIAL)
        raw["mesh"] = {"file": str(mesh_file.resolve()), **mesh_fields}
        template = parse_template(raw, where, mesh_file.parent)
        if template.render_mesh is not None:  # a file the sidecar names, read from the asset's folder only
            shown, folder = object_geometry.render_file(template).resolve(), mesh_file.parent.resolve()
            if not shown.is_relative_to(folder):
                raise ConfigError(f"{where}: render_mesh.file: {template.render_mesh.file!r} lies outside the "
                                  f"mesh's folder {folder}; a sidecar may only name files in its own folder")
        if template.name in shipped:  # only a YCB download's folder of a shipped YCB class is drawn in its place
            raise ConfigError(f"{where}: class name {template.name!r} is taken by a shipped template; rename it")
        if template.name in found:
            raise ConfigError(f"{where}: two user meshes are both called {template.name!r}")
        if template.kind == "deformable":
            if template.cloth.pressure > 0 and not object_geometry.class_mesh(template)[0].is_watertight:
                raise ConfigError(f"{where}: cloth.pressure: the mesh is an open sheet; pressure needs a closed bag")
        elif "collision" not in raw:  # concave meshes collide as their convex decomposition
            mesh = object_geometry.class_mesh(template)[0]
            concave = mesh.volume / mesh.convex_hull.volume < CONCAVE_SOLIDITY
            template = parse_template({**raw, "collision": "convex_decomposition" if concave else "convex_hull"},
                                      where, mesh_file.parent)
        found[template.name] = template
    return found
