"""Property-based tests (hypothesis): random configs, random damage to a small dataset and random
prediction files, each through the real command in this process (``generator.cli.main``). Every
case either succeeds or ends with an exit status != 0 and exactly one ``binsynth:`` line on stderr;
never a traceback, never a file written or changed outside the command's output folder.

The dataset is made once per session on the pure-numpy FlatBackend (no Blender). The examples are
derandomized, so CI runs the same cases every time."""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import shutil
import tempfile
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, Phase, currently_in_test_context, event, given, settings, strategies as st
from pydantic import BaseModel

from generator.cli import main
from generator.config import Config, validate
from generator.errors import ConfigError
from tests.test_architecture import FlatBackend

FLAT_CONFIG = {"dataset": {"scenes": 2, "views_per_scene": 2, "seed": 3, "min_visible_pixels": 10},
               "camera": {"width": 96, "height": 72, "elevation_deg": [80, 90]},
               "objects": {"count": [4, 6], "classes": {"box": 1, "can": 1, "mug": 1}},
               "grasps": {"enabled": True}}


def bounded(examples: int):
    """Few examples, no per-example deadline (the machine is shared), the same cases on every run, and
    no shrinking: a failing case is reported as found (shrinking one took minutes)."""
    return settings(max_examples=examples, deadline=None, derandomize=True, database=None,
                    phases=[Phase.explicit, Phase.generate],
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="session")
def flat_dataset(tmp_path_factory) -> Path:
    from generator import pipeline
    from generator.library import resolve

    out = tmp_path_factory.mktemp("flat") / "dataset"
    config = validate(FLAT_CONFIG, "flat")
    pipeline.generate(config, resolve(config), out, backend=FlatBackend())
    return out


def run(*argv) -> tuple[int, str]:
    """The command's exit status and stderr (what Python wrote and what libraries wrote to file
    descriptor 2); any exception but SystemExit escapes (a traceback)."""
    stdout, stderr = io.StringIO(), io.StringIO()
    with tempfile.TemporaryFile(mode="w+") as native, contextlib.redirect_stdout(stdout), \
            contextlib.redirect_stderr(stderr):
        saved = os.dup(2)
        os.dup2(native.fileno(), 2)
        try:
            code = main([str(a) for a in argv])
        except SystemExit as exc:
            code = exc.code
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        native.seek(0)
        return code, native.read() + stderr.getvalue()


def assert_clean_outcome(code: int, stderr: str) -> None:
    if currently_in_test_context():  # --hypothesis-show-statistics: how the cases ended
        event(f"exit status {code}")
    assert "Traceback" not in stderr, stderr
    if code != 0:
        lines = stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("binsynth: "), f"exit {code}, stderr: {stderr!r}"


def snapshot(*roots: Path, leave_out: Path | None = None) -> dict:
    """Every path under the roots (links not followed) with its kind, and a file's size and
    modification time (a folder's own time changes with the output folder made in it)."""
    found = {}
    for root in roots:
        for path in [root, *root.rglob("*")]:
            if leave_out is not None and path.is_relative_to(leave_out):
                continue
            info = path.lstat()
            found[path] = (info.st_mode,) if path.is_dir() and not path.is_symlink() else \
                (info.st_mode, info.st_size, info.st_mtime_ns)
    return found


# -- configs --------------------------------------------------------------------------------------

def _key_paths(model: type[BaseModel], prefix: tuple = ()) -> list[tuple]:
    """Every field's key path in the typed config, sections recursed into."""
    paths = []
    for name, field in model.model_fields.items():
        kind = field.annotation
        if isinstance(kind, type) and issubclass(kind, BaseModel):
            paths += _key_paths(kind, prefix + (name,))
        else:
            paths.append(prefix + (name,))
    return paths


SCHEMA_PATHS = _key_paths(Config)
EDGE_NUMBERS = [0, -1, 1, 2 ** 31, 2 ** 63, -2 ** 63, 10 ** 12, 10 ** 40, math.nan, math.inf, -math.inf, 1e308,
                -1e-308, 0.5, 1e-12]
# paths a careless user or script may give: outside any folder, a folder, nothing; never a device or a
# FIFO (/dev/zero is a bomb with a test of its own; where it is not refused it fills the memory first)
EDGE_PATHS = ["", ".", "/", "..", "../../../etc/passwd", "/etc/hostname", "/proc/self/status", "missing.yaml",
              "templates/objects", "render_configs/default.yaml"]
SCALARS = st.one_of(st.integers(), st.floats(), st.sampled_from(EDGE_NUMBERS), st.text(max_size=8),
                    st.sampled_from(EDGE_PATHS), st.booleans(), st.none())
VALUES = st.one_of(SCALARS, st.lists(SCALARS, max_size=3), st.dictionaries(st.text(max_size=5), SCALARS, max_size=2))
KEY_PATHS = st.one_of(st.sampled_from(SCHEMA_PATHS), st.lists(st.text(min_size=1, max_size=6), min_size=1, max_size=3)
                      .map(tuple))
BASE_CONFIG = {"dataset": {"scenes": 2, "views_per_scene": 1, "seed": 1}, "camera": {"width": 64, "height": 48},
               "objects": {"count": [3, 4]}}


def _with(config: dict, path: tuple, value) -> dict:
    """``config`` with ``value`` at ``path``; a scalar on the way is replaced by a mapping."""
    config = json.loads(json.dumps(config))
    node = config
    for key in path[:-1]:
        if not isinstance(node.get(key), dict):
            node[key] = {}
        node = node[key]
    node[path[-1]] = value
    return config


@st.composite
def configs(draw) -> object:
    """A config near the schema (a valid one with a few fields set to random values, known or
    unknown keys) or any YAML value at all."""
    if draw(st.integers(0, 9)) == 0:
        return draw(VALUES)
    config = BASE_CONFIG
    for path, value in draw(st.lists(st.tuples(KEY_PATHS, VALUES), max_size=4)):
        config = _with(config, path, value)
    return config


def _yaml(document) -> str:
    return yaml.safe_dump(document, sort_keys=False, default_flow_style=False, allow_unicode=True)


def _generate_config(path: Path, out: Path, overrides: list[str]) -> tuple[int, str]:
    # --workers 0 is refused right after the config is loaded and resolved: a good config renders nothing
    sets = [arg for override in overrides for arg in ("--set", override)]
    return run("generate", "--config", path, "--out", out, "--workers", "0", *sets)


OVERRIDES = st.lists(st.tuples(st.one_of(st.sampled_from([".".join(p) for p in SCHEMA_PATHS]), st.text(max_size=8)),
                               VALUES).map(lambda kv: f"{kv[0]}={yaml.safe_dump(kv[1], default_flow_style=True)}"
                                           .strip().removesuffix("...").strip()),
                     max_size=2)


@bounded(60)
@given(document=configs(), raw=st.one_of(st.none(), st.text(max_size=40)), overrides=OVERRIDES)
def test_random_configs_load_or_are_refused_in_one_line(document, raw, overrides):
    try:  # the validation API: a Config or a ConfigError, nothing else
        validate(document, "random")
    except ConfigError:
        pass
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        path = folder / "config.yaml"
        path.write_text(_yaml(document) if raw is None else raw, encoding="utf-8")
        before = snapshot(folder)
        code, stderr = _generate_config(path, folder / "out", overrides)
        assert_clean_outcome(code, stderr)
        assert code != 0  # --workers 0
        assert snapshot(folder) == before  # nothing written, not even the output folder


def _block(config: dict, duplicate: tuple) -> str:
    """``config`` as block-style YAML (values in JSON, which YAML reads), with the key path
    ``duplicate`` (a section, or a section's field) written a second time at the end of its mapping."""
    text = ""
    for section, fields in config.items():
        lines = [f"  {key}: {json.dumps(value)}\n" for key, value in fields.items()]
        if len(duplicate) == 2 and duplicate[0] == section:
            lines.append(f"  {duplicate[1]}: {json.dumps(fields[duplicate[1]])}\n")
        text += f"{section}:\n" + "".join(lines)
    if len(duplicate) == 1:
        text += f"{duplicate[0]}: {json.dumps(config[duplicate[0]])}\n"
    return text


@bounded(10)
@given(duplicate=st.sampled_from([(section,) for section in BASE_CONFIG]
                                 + [(section, key) for section, fields in BASE_CONFIG.items() for key in fields]))
def test_a_config_with_a_duplicate_key_is_refused(duplicate):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "config.yaml"
        path.write_text(_block(BASE_CONFIG, ()), encoding="utf-8")
        assert _generate_config(path, Path(folder) / "out", [])[0] == 1  # accepted: refused only for --workers 0
        # the same key given twice (with the same value): YAML itself would let the last one win
        path.write_text(_block(BASE_CONFIG, duplicate), encoding="utf-8")
        code, stderr = _generate_config(path, Path(folder) / "out", [])
        assert_clean_outcome(code, stderr)
        assert code == 2 and str(path) in stderr, stderr


# -- damaged datasets -----------------------------------------------------------------------------

RECORD_FILE_KEYS = ("file_name", "depth_file", "instance_file")


def _mappings(node) -> list[dict]:
    """Every mapping in a JSON document, the document first."""
    found = [node] if isinstance(node, dict) else []
    for child in (node.values() if isinstance(node, dict) else node if isinstance(node, list) else []):
        found += _mappings(child)
    return found


def _edit_record(dataset: Path, outside: Path, name: str, data, kind: str) -> str | None:
    """``record_path``: an image record of annotations.json names a file through ``..`` or by an
    absolute path (to a copy of the file outside the dataset); ``record_value``: any field of any
    mapping in the JSON file ``name`` gets a random value. Returns what was done (None: nothing)."""
    records = dataset / ("annotations.json" if kind == "record_path" else name)
    try:
        document = json.loads(records.read_text(encoding="utf-8"))
    except (OSError, ValueError):  # not JSON, or already damaged
        return None
    if kind == "record_path":
        mappings = [im for im in document.get("images", []) if isinstance(im, dict)] if isinstance(document, dict) else []
    else:
        mappings = [m for m in _mappings(document) if m]
    if not mappings:
        return None
    mapping = mappings[data.draw(st.integers(0, len(mappings) - 1))]
    if kind == "record_path":
        key = data.draw(st.sampled_from(RECORD_FILE_KEYS))
        copy = outside / name.replace("/", "_")
        if (dataset / name).is_file():
            shutil.copyfile(dataset / name, copy)
        mapping[key] = data.draw(st.sampled_from([f"../outside/{copy.name}", str(copy), f"scenes/../../outside/{copy.name}",
                                                  "../" + name, "", "."]))
    else:
        key = data.draw(st.sampled_from(sorted(mapping)))
        mapping[key] = data.draw(VALUES)
    records.write_text(json.dumps(document), encoding="utf-8")
    return f"{records.relative_to(dataset)}: {key} = {mapping[key]!r}"


def _damage(dataset: Path, outside: Path, data) -> list[str]:
    """Applies 1-3 random kinds of damage to ``dataset``; returns what was done (for the report)."""
    files = sorted(str(p.relative_to(dataset)) for p in dataset.rglob("*") if p.is_file())
    done = []
    for kind in data.draw(st.lists(st.sampled_from(["truncate", "delete", "link_out", "dangling_link", "link_scene_out",
                                                    "record_path", "record_value"]), min_size=1, max_size=3)):
        name = data.draw(st.sampled_from(files))
        path = dataset / name
        if kind == "truncate" and path.is_file() and not path.is_symlink():
            size = data.draw(st.integers(0, max(0, path.stat().st_size - 1)))
            with open(path, "r+b") as handle:
                handle.truncate(size)
        elif kind == "delete" and (path.is_file() or path.is_symlink()):
            path.unlink()
        elif kind in ("link_out", "dangling_link") and path.is_file() and not path.is_symlink():
            # a file of the same content outside the dataset, or nothing at all, behind a link
            target = outside / name.replace("/", "_")
            if kind == "link_out":
                shutil.copyfile(path, target)
            path.unlink()
            path.symlink_to(target)
        elif kind == "link_scene_out" and path.parent.parent.name == "scenes" and not path.parent.is_symlink():
            # a whole scene folder moved outside, a link to it left in its place
            name, target = str(path.parent.relative_to(dataset)), outside / path.parent.name
            shutil.move(path.parent, target)
            path.parent.symlink_to(target, target_is_directory=True)
        elif kind == "record_path" or (kind == "record_value" and name.endswith(".json")):
            name = _edit_record(dataset, outside, name, data, kind)
            if name is None:
                continue
        else:
            continue
        done.append(f"{kind} {name}")
    return done


def _damaged_case(flat_dataset: Path, data, command) -> None:
    """``command(dataset, out, predictions)`` on a damaged copy of the dataset; ``predictions`` is
    an empty prediction file beside it."""
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        dataset, outside, out = folder / "dataset", folder / "outside", folder / "out"
        shutil.copytree(flat_dataset, dataset, symlinks=True)
        outside.mkdir()
        (folder / "predictions.json").write_text("[]", encoding="utf-8")
        damage = _damage(dataset, outside, data)
        before = snapshot(folder)
        code, stderr = run(*command(dataset, out, folder / "predictions.json"))
        assert_clean_outcome(code, stderr)
        assert snapshot(folder, leave_out=out) == before, damage
        if code != 0:  # no half-written output, no staging folder beside it
            assert sorted(p.name for p in folder.iterdir()) == ["dataset", "outside", "predictions.json"], damage


@pytest.mark.one_wheel  # validate of a Blender-free dataset: nothing in it depends on Blender's version
@bounded(30)
@given(data=st.data())
def test_validate_of_a_randomly_damaged_dataset(flat_dataset, data):
    _damaged_case(flat_dataset, data, lambda dataset, out, _: ("validate", dataset))


@pytest.mark.parametrize("fmt", ["bop", "metagraspnet"])
@bounded(10)
@given(data=st.data())
def test_export_of_a_randomly_damaged_dataset(flat_dataset, fmt, data):
    _damaged_case(flat_dataset, data, lambda dataset, out, _: ("export", dataset, out, "--format", fmt))


@bounded(10)
@given(data=st.data())
def test_the_reader_through_evaluate_poses_on_a_randomly_damaged_dataset(flat_dataset, data):
    _damaged_case(flat_dataset, data, lambda dataset, out, predictions: (
        "evaluate-poses", "--dataset", dataset, "--pred", predictions))


# -- predictions ----------------------------------------------------------------------------------

NUMBERS = st.one_of(st.integers(-10 ** 6, 10 ** 6), st.floats(), st.sampled_from(EDGE_NUMBERS))


def _field(plausible):
    """Mostly a plausible value, sometimes any value at all."""
    return st.one_of(plausible, plausible, plausible, VALUES)


@st.composite
def predictions(draw, coco: dict, kind: str):
    if draw(st.integers(0, 9)) == 0:
        return draw(VALUES)
    image_ids = st.sampled_from([im["id"] for im in coco["images"]] + [0, -1, 10 ** 12])
    records = []
    for _ in range(draw(st.integers(0, 6))):
        if kind == "coco":
            truth = draw(st.sampled_from(coco["annotations"]))
            record = {"image_id": draw(_field(image_ids)), "score": draw(_field(NUMBERS)),
                      "category_id": draw(_field(st.sampled_from([c["id"] for c in coco["categories"]] + [999]))),
                      "bbox": draw(_field(st.one_of(st.just(truth["bbox"]), st.lists(NUMBERS, min_size=4, max_size=4)))),
                      "segmentation": draw(_field(st.just(truth["segmentation"]))),
                      "keypoints": draw(_field(st.one_of(st.just(truth.get("keypoints", [])),
                                                         st.lists(NUMBERS, max_size=30))))}
        elif kind == "grasps":
            record = {"image_id": draw(_field(image_ids)), "score": draw(_field(NUMBERS)),
                      "type": draw(_field(st.sampled_from(["suction", "parallel_jaw", "other"]))),
                      "pixel": draw(_field(st.lists(NUMBERS, min_size=2, max_size=2))),
                      "rect": draw(_field(st.lists(NUMBERS, min_size=5, max_size=5)))}
        else:
            record = {"annotation_id": draw(_field(st.sampled_from([a["id"] for a in coco["annotations"]] + [0]))),
                      "R": draw(_field(st.lists(st.lists(NUMBERS, min_size=3, max_size=3), min_size=3, max_size=3))),
                      "t": draw(_field(st.lists(NUMBERS, min_size=3, max_size=3)))}
        for key in draw(st.lists(st.sampled_from(sorted(record)), max_size=2)):  # fields left out
            record.pop(key, None)
        records.append(record)
    return records


def _prediction_case(flat_dataset: Path, data, kind: str, command) -> None:
    coco = json.loads((flat_dataset / "annotations.json").read_text(encoding="utf-8"))
    document = data.draw(predictions(coco, kind))
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        pred, out = folder / "pred.json", folder / "out"
        out.mkdir()
        pred.write_text(json.dumps(document), encoding="utf-8")  # NaN and Infinity as Python writes them
        before = snapshot(folder, flat_dataset, leave_out=out)
        code, stderr = run(*command(pred, out / "result.json"))
        assert_clean_outcome(code, stderr)
        assert snapshot(folder, flat_dataset, leave_out=out) == before


@pytest.mark.parametrize("iou_type", ["segm", "bbox", "keypoints"])
@bounded(15)
@given(data=st.data())
def test_evaluate_on_random_predictions(flat_dataset, iou_type, data):
    _prediction_case(flat_dataset, data, "coco", lambda pred, out: (
        "evaluate", "--gt", flat_dataset / "annotations.json", "--pred", pred, "--iou-type", iou_type, "--out", out))


@bounded(20)
@given(data=st.data())
def test_evaluate_grasps_on_random_predictions(flat_dataset, data):
    _prediction_case(flat_dataset, data, "grasps", lambda pred, out: (
        "evaluate-grasps", "--dataset", flat_dataset, "--pred", pred, "--out", out))


@bounded(15)
@given(data=st.data())
def test_evaluate_poses_on_random_predictions(flat_dataset, data):
    _prediction_case(flat_dataset, data, "poses", lambda pred, out: (
        "evaluate-poses", "--dataset", flat_dataset, "--pred", pred, "--out", out))


# -- cases the random search found, kept as fixed cases ---------------------------------------------

@pytest.mark.parametrize("command", [("validate",), ("export", "--format", "bop"), ("export", "--format", "metagraspnet")],
                         ids=["validate", "bop", "metagraspnet"])
def test_a_depth_exr_cut_short_in_its_pixel_data_gives_one_line(flat_dataset, tmp_path, command):
    dataset = tmp_path / "dataset"
    shutil.copytree(flat_dataset, dataset)
    depth = dataset / "scenes" / "000000" / "depth_001.exr"
    with open(depth, "r+b") as handle:  # the header and the offset table stay whole: OpenEXR reads on, then fails
        handle.truncate(depth.stat().st_size * 3 // 4)
    argv = [command[0], dataset] + ([tmp_path / "out", *command[1:]] if command[0] == "export" else [])
    code, stderr = run(*argv)
    assert code == 1
    assert_clean_outcome(code, stderr)


def test_an_annotation_id_that_is_a_mapping_is_a_validate_problem_not_a_crash(flat_dataset, tmp_path):
    dataset = tmp_path / "dataset"
    shutil.copytree(flat_dataset, dataset)
    records = dataset / "annotations.json"
    document = json.loads(records.read_text(encoding="utf-8"))
    document["annotations"][0]["id"] = {"a": 1}  # unhashable: set() of the ids raised TypeError
    records.write_text(json.dumps(document), encoding="utf-8")
    code, stderr = run("validate", dataset)
    assert code == 1 and "Traceback" not in stderr
    from generator.datasets import validate_dataset

    assert "annotations: duplicate, missing or non-integer ids" in validate_dataset(dataset)
