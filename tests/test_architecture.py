"""The package's shape: no import cycle between modules or between the package's layers, every module
importable alone, Blender's modules loaded only by generator.blender and blender_addon, no global
state changed by reading a config, and the pipeline runs on any backend (here a pure-numpy one, no
Blender)."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

from tests.conftest import REPO, read_json

PACKAGES = ("generator", "blender_addon")
BLENDER_MODULES = ("bpy", "mathutils")  # what only the Blender side may import
BLENDER_SIDE = ("generator.blender", "blender_addon")


def _modules() -> dict[str, Path]:
    found = {}
    for package in PACKAGES:
        for path in sorted((REPO / package).rglob("*.py")):
            name = ".".join(path.relative_to(REPO).with_suffix("").parts)
            found[name.removesuffix(".__init__")] = path
    return found


def _own_package(name: str, path: Path) -> str:
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


def _imported(path: Path, package: str | None) -> set[str]:
    """Every module named by an import anywhere in the file (function-local ones too), with the
    packages above it, which Python imports first."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from . import x, from .batch import y
                base = ".".join([*package.split(".")[: len(package.split(".")) - node.level + 1], base]).strip(".")
            names.add(base)
            names.update(f"{base}.{alias.name}" for alias in node.names)
    return names | {name.rsplit(".", k)[0] for name in names for k in range(1, name.count(".") + 1)}


def test_no_import_cycle_even_through_function_local_imports():
    modules = _modules()
    graph = nx.DiGraph()
    for name, path in modules.items():
        graph.add_node(name)
        # a submodule's own packages are imported before it, by Python itself: not an edge of a cycle
        own_packages = {".".join(name.split(".")[:k]) for k in range(1, name.count(".") + 1)}
        graph.add_edges_from((name, target) for target in _imported(path, _own_package(name, path))
                             if target in modules and target != name and target not in own_packages)
    cycles = list(nx.simple_cycles(graph))
    assert not cycles, cycles[:5]


def _layer(module: str) -> str:
    """The unit of the layering a module belongs to: a package of generator (generator.io, ...), a
    top-level module (generator.config, ...), the package itself, or the add-on."""
    parts = module.split(".")
    return ".".join(parts[:2]) if parts[0] == "generator" else parts[0]


def test_no_import_cycle_between_layers():
    """Packages and top-level modules of generator as units, function-local imports counted: the
    layers stack bottom to top, so a cycle shows a lower layer reaching up."""
    modules = _modules()
    graph = nx.DiGraph()
    for name, path in modules.items():
        for target in _imported(path, _own_package(name, path)) & modules.keys():
            if _layer(target) != _layer(name):
                graph.add_edge(_layer(name), _layer(target))
                graph.edges[_layer(name), _layer(target)].setdefault("because", f"{name} imports {target}")
    cycle = next(iter(nx.simple_cycles(graph)), None)
    assert cycle is None, " -> ".join(cycle + cycle[:1]) + ": " + "; ".join(
        graph.edges[a, b]["because"] for a, b in zip(cycle, cycle[1:] + cycle[:1]))


def _json_lines_of(script: str) -> list:
    """What a Python script run in a fresh interpreter prints, one JSON value a line."""
    result = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    return [json.loads(line) for line in result.stdout.splitlines()]


def test_only_the_blender_side_imports_blender_modules():
    """No import of bpy or mathutils in a pure module, even inside a function; and importing every pure
    module, one after another in a fresh interpreter, loads neither (checked after each import)."""
    modules = _modules()
    pure = sorted(name for name in modules if not name.startswith(BLENDER_SIDE))
    named = {name: sorted(target for target in _imported(modules[name], _own_package(name, modules[name]))
                          if target.split(".")[0] in BLENDER_MODULES) for name in pure}
    assert not {name: targets for name, targets in named.items() if targets}
    script = (f"import importlib, json, sys\n"
              f"for name in {[name for name in pure if not name.endswith('__main__')]!r}:\n"
              f"    importlib.import_module(name)\n"
              f"    loaded = [m for m in {BLENDER_MODULES!r} if m in sys.modules]\n"
              f"    if loaded:\n"
              f"        print(json.dumps([name, loaded]))\n"
              f"        break\n"
              f"print(json.dumps(len(sys.modules)))\n")
    *loaded, module_count = _json_lines_of(script)
    assert not loaded, f"importing {loaded[0][0]} loaded {loaded[0][1]}"
    assert module_count > len(pure)  # the modules were imported, with what they import


def test_every_module_imports_on_its_own_in_a_fresh_interpreter():
    """Each module imported first, in a process where none of the package is loaded. One interpreter
    loads the third-party libraries the package names (none of ours), then forks a child per module:
    a fresh interpreter as far as our modules go, without paying numpy's and scipy's import each time."""
    modules = _modules()
    names = sorted(name for name in modules if not name.endswith("__main__"))
    ours = PACKAGES + BLENDER_MODULES
    third_party = sorted({target.split(".")[0] for name in names
                          for target in _imported(modules[name], _own_package(name, modules[name]))
                          if target and target.split(".")[0] not in ours})
    script = (f"import importlib, json, os, sys\n"
              f"for library in {third_party!r}:\n"
              f"    try:\n"
              f"        importlib.import_module(library)\n"
              f"    except ImportError:\n"
              f"        pass  # optional (ray): the child meets the same ImportError, or none\n"
              f"assert not [m for m in sys.modules if m.split('.')[0] in {ours!r}], 'ours preloaded'\n"
              f"for name in {names!r}:\n"
              f"    read_end, write_end = os.pipe()\n"
              f"    pid = os.fork()\n"
              f"    if pid == 0:\n"
              f"        os.close(read_end)\n"
              f"        try:\n"
              f"            importlib.import_module(name)\n"
              f"        except BaseException as error:\n"
              f"            os.write(write_end, f'{{type(error).__name__}}: {{error}}'.encode()[:4000])\n"
              f"            os._exit(1)\n"
              f"        os._exit(0)\n"
              f"    os.close(write_end)\n"
              f"    with os.fdopen(read_end, 'rb') as pipe:\n"
              f"        message = pipe.read().decode(errors='replace')\n"
              f"    status = os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])\n"
              f"    print(json.dumps([name, status, message]))\n")
    outcomes = _json_lines_of(script)
    assert [name for name, _, _ in outcomes] == names
    failed = [outcome for outcome in outcomes if outcome[1] != 0]
    assert not failed, failed


def _module_state() -> dict[str, str]:
    """repr of every module-level dict, list and set in the package (what a registry would be)."""
    state = {}
    for name, module in list(sys.modules.items()):
        if name.split(".")[0] in PACKAGES:
            for attr, value in vars(module).items():
                if isinstance(value, (dict, list, set)) and not attr.startswith("__"):
                    state[f"{name}.{attr}"] = repr(value)
    return state


def test_reading_and_resolving_configs_changes_no_module_state(tmp_path):
    import trimesh

    from generator.errors import ConfigError
    from generator.config import Config, validate
    from generator.library import resolve
    from generator.recipe import sample_scene_recipe

    trimesh.creation.box(extents=(0.06, 0.04, 0.03)).export(tmp_path / "widget.stl")
    with_mesh = validate({"objects": {"mesh_paths": [str(tmp_path / "widget.stl")], "classes": {"widget": 1}},
                          "labels": {"superquadric_max_parts": 2}}, "with mesh")
    resolve(Config())  # everything imported and warmed up
    before = _module_state()
    library = resolve(with_mesh, "with mesh")
    sample_scene_recipe(with_mesh, library, 0)
    assert library.fit_settings.max_parts == 2
    assert _module_state() == before
    # the user class lives in that library only: a config naming it without its mesh path is refused
    with pytest.raises(ConfigError, match="objects.classes: unknown template 'widget'"):
        resolve(validate({"objects": {"classes": {"widget": 1}}}, "without mesh"), "without mesh")
    assert resolve(Config()).fit_settings.max_parts == Config().labels.superquadric_max_parts


class FlatBackend:
    """A backend without Blender: objects laid on the bin floor in a grid, views rasterised with
    the label code's own z-buffer (depth, instance map, grey shading by depth)."""

    def build_and_drop(self, recipe, config, library):
        from generator.backend import PhysicsResult

        poses, spacing = {}, 0.11
        for k, inst in enumerate(recipe.objects):
            lowest = float(library.geometry(inst.template, inst.dimensions).mesh.vertices[:, 2].min())
            pose = np.eye(4)
            pose[:3, 3] = (spacing * (k % 4 - 1.5), spacing * (k // 4 - 1), recipe.bin.floor_z() - lowest)
            poses[inst.instance_id] = pose
        self.meshes = {}
        for inst in recipe.objects:
            mesh = library.mesh(inst.template, inst.dimensions)
            mesh.apply_transform(poses[inst.instance_id])
            self.meshes[inst.instance_id] = mesh
        return None, PhysicsResult(poses, [], [{"wave": 0, "frames": 0, "settled": True}], 0.0), 0.0

    def render_views(self, scene, recipe, config, scratch_dir):
        from generator.geometry.raster import rasterize_depth, to_camera
        from generator.backend import RenderedView

        for view in recipe.views:
            w, h, K = view.intrinsics.width, view.intrinsics.height, view.intrinsics.K
            depth = np.full((h, w), np.inf)
            instance = np.zeros((h, w), np.uint16)
            for instance_id, mesh in self.meshes.items():
                z = rasterize_depth(to_camera(mesh.vertices, view.T_cam_from_world), mesh.faces, K, w, h)
                nearer = z < depth
                depth[nearer], instance[nearer] = z[nearer], instance_id
            grey = np.where(np.isfinite(depth), 255 - np.clip((depth - 0.8) * 400, 0, 200), 30).astype(np.uint8)
            yield RenderedView(view.view_id, np.repeat(grey[..., None], 3, axis=2),
                               np.where(np.isfinite(depth), depth, 0).astype(np.float32), instance, 0.0)

    def blender_version(self) -> str:
        return "none (flat test backend)"

    def render_device(self, requested: str) -> None:
        return None  # no Cycles


def test_the_pipeline_runs_on_a_backend_without_blender(tmp_path):
    from pycocotools import mask as mask_utils

    from generator import pipeline
    from generator.config import validate
    from generator.datasets import validate_dataset
    from generator.library import resolve
    from generator.io.images import read_instance_png

    config = validate({"dataset": {"scenes": 2, "views_per_scene": 2, "seed": 3, "min_visible_pixels": 10},
                       "camera": {"width": 96, "height": 72, "elevation_deg": [80, 90]},
                       "objects": {"count": [4, 6], "classes": {"box": 1, "can": 1, "mug": 1}}}, "flat")
    library = resolve(config)
    runs = []
    for name in ("a", "b"):
        summary = pipeline.generate(config, library, tmp_path / name, backend=FlatBackend())
        assert summary.scenes == 2 and summary.images == 4 and summary.annotations > 0
        runs.append(tmp_path / name)
    assert validate_dataset(runs[0]) == []
    coco = read_json(runs[0] / "annotations.json")
    assert read_json(runs[0] / "manifest.json")["blender_version"] == "none (flat test backend)"
    images = {im["id"]: im for im in coco["images"]}
    for ann in coco["annotations"]:
        instance = read_instance_png(runs[0] / images[ann["image_id"]]["instance_file"])
        assert np.array_equal(mask_utils.decode(ann["segmentation"]).astype(bool), instance == ann["instance_id"])
    # the same config and seed, the same bytes, on any backend that is itself deterministic
    for path in sorted(runs[0].rglob("*")):
        if path.is_file() and path.name not in ("manifest.json", "timing.json"):
            assert path.read_bytes() == (runs[1] / path.relative_to(runs[0])).read_bytes(), path


# What runs Blender in a test: these modules, the fixtures that generate with the Blender backend,
# and the CLI commands that do (generate and its worker).
BLENDER_TEST_FIXTURES = {"dataset", "ycb_dataset", "any_dataset", "dataset_via_cli", "small_dataset", "addon",
                         "generate_dataset"}
BLENDER_CLI_COMMANDS = {"generate", "worker"}


def _marked_pure(tree: ast.Module) -> bool:
    return any(isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "pytestmark" for t in node.targets)
               and ast.unparse(node.value) == "pytest.mark.pure" for node in tree.body)


def test_a_test_module_marked_pure_uses_no_blender():
    """`make test45` leaves the modules marked pure to the 5.0 run, which is sound only if they
    touch no Blender: no import of it, no Blender fixture, no CLI command that renders."""
    marked = []
    for path in sorted((REPO / "tests").glob("test_*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        if not _marked_pure(tree):
            continue
        marked.append(path.name)
        imported = {name.split(".")[0] if name.split(".")[0] in BLENDER_MODULES else name
                    for name in _imported(path, "tests")}
        assert not {n for n in imported if n in BLENDER_MODULES or n.startswith(BLENDER_SIDE)}, path.name
        # fixtures are asked for by parameter name; the helper is imported from the conftest
        names = {arg.arg for node in ast.walk(tree) if isinstance(node, ast.FunctionDef)
                 and not node.name.startswith("_") for arg in node.args.args}
        names |= {alias.asname or alias.name for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)
                  for alias in node.names}
        assert not names & BLENDER_TEST_FIXTURES, (path.name, names & BLENDER_TEST_FIXTURES)
        strings = {node.value for node in ast.walk(tree) if isinstance(node, ast.Constant)}
        assert not strings & BLENDER_CLI_COMMANDS, (path.name, strings & BLENDER_CLI_COMMANDS)
    assert "test_superquadrics.py" in marked  # the marker is spelled as this test reads it
